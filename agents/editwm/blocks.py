"""The Transformer pieces of the world model (agents/editwm/world_model.py; docs/DESIGN.md section 5): self- and
cross-attention, the pre-LN block, the two-layer MLP and the small-init embedding. They know nothing of scenes,
tokens or candidates; the world model composes them."""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

__all__ = ["EXPLICIT_BF16_ATTENTION", "attention_bf16", "SelfAttention", "CrossAttention", "Block", "mlp", "embedding"]

EXPLICIT_BF16_ATTENTION = True
"""Whether bfloat16 self-attention runs :func:`attention_bf16` (True) or SDPA (False: the reference that
``benchmarks.world_model_speed`` times side by side with it)."""


def attention_bf16(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``softmax(q k^T / sqrt(dh)) v`` for bfloat16 ``(b, h, T, dh)`` tensors as two batched matmuls around a
    softmax. At the world model's sizes (dh = 16, T = 65, b = 4 heads x 96 candidates) this is about 2x faster per
    call than SDPA's CPU flash kernel, 0.8x for a whole bf16 Normal + correction call (``python -m
    benchmarks.world_model_speed`` prints the two side by side); its error against float32 is a bf16 rounding of
    the logits (tests/test_world_model.py), and the test MSE moves by 0.01 % (``agents.train.wm_eval --bf16``).
    float32 keeps SDPA, bit for bit as before."""
    logits = torch.matmul(q, k.transpose(-2, -1)) * (q.shape[-1] ** -0.5)
    return torch.matmul(torch.softmax(logits, dim=-1).to(v.dtype), v)


class SelfAttention(nn.Module):
    """Multi-head self-attention over the tokens of x (..., T, d)."""

    def __init__(self, d: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv, self.out = nn.Linear(d, 3 * d), nn.Linear(d, d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        *lead, T, d = x.shape
        qkv = self.qkv(x).reshape(-1, T, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)  # (3, b, h, T, dh)
        explicit = qkv.dtype == torch.bfloat16 and EXPLICIT_BF16_ATTENTION
        attend = attention_bf16 if explicit else F.scaled_dot_product_attention
        y = attend(qkv[0], qkv[1], qkv[2])  # (b, h, T, dh)
        return self.out(y.transpose(1, 2).reshape(*lead, T, d))  # (..., T, d)


class CrossAttention(nn.Module):
    """Attention of each candidate's queries x (B, K, N, d) over a memory of per-scene tokens (B, S, d), shared by
    the K candidates, followed by the candidate's own tokens (B, K, O, d): one softmax over all S + O keys.

    The shared keys/values are projected once per scene and only then repeated for the K candidates (the history is
    most of the memory: S = L x N = 256 against O = H + 1 = 9)."""

    def __init__(self, d: int, heads: int):
        super().__init__()
        self.heads = heads
        self.q, self.kv, self.out = nn.Linear(d, d), nn.Linear(d, 2 * d), nn.Linear(d, d)

    def forward(self, x: torch.Tensor, shared: torch.Tensor, own: torch.Tensor) -> torch.Tensor:
        B, K, N, d = x.shape
        kv_shared = self.kv(shared)[:, None].expand(B, K, *shared.shape[1:-1], 2 * d)  # (B, K, S, 2d), once a scene
        kv = torch.cat([kv_shared, self.kv(own)], dim=2)  # (B, K, S + O, 2d)
        k, v = kv.reshape(B * K, -1, 2, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)  # (BK, h, S + O, dh)
        q = self.q(x).reshape(B * K, N, self.heads, d // self.heads).transpose(1, 2)  # (BK, h, N, dh)
        y = F.scaled_dot_product_attention(q, k, v)  # (BK, h, N, dh)
        return self.out(y.transpose(1, 2).reshape(B, K, N, d))  # (B, K, N, d)


class Block(nn.Module):
    """Pre-LN Transformer layer: self-attention, optional cross-attention to a memory (shared, own), MLP."""

    def __init__(self, d: int, heads: int, mlp_ratio: int, cross: bool = False):
        super().__init__()
        self.ln1, self.attn = nn.LayerNorm(d), SelfAttention(d, heads)
        self.ln2, self.cross = (nn.LayerNorm(d), CrossAttention(d, heads)) if cross else (None, None)
        self.ln3 = nn.LayerNorm(d)
        self.mlp = nn.Sequential(nn.Linear(d, mlp_ratio * d), nn.GELU(), nn.Linear(mlp_ratio * d, d))

    def forward(self, x: torch.Tensor, memory: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        x = x + self.attn(self.ln1(x))  # (..., T, d)
        if self.cross is not None:
            x = x + self.cross(self.ln2(x), *memory)  # memory: (B, S, d) shared, (B, K, O, d) own
        return x + self.mlp(self.ln3(x))


def mlp(d_in: int, d: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, d), nn.GELU(), nn.Linear(d, d))


def embedding(*shape: int) -> nn.Parameter:
    return nn.Parameter(0.02 * torch.randn(*shape))
