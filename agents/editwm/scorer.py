"""The nine-head trajectory scorer of docs/DESIGN.md section 5, with candidate-specific future attention.

For one scene (current tokens ``Z_t (N, d)``, ego state ``e``) and K candidate plans ``tau_i (8, 3)``::

    c_i  = Interact_K( a_i + CrossAttn(LN(a_i), Z_t) ),  a_i = E_tau(tau_i) + E_e(e)  candidate features (K, d)
    V_i  = LN(Z_i) + P_delta(Z_i - Z_t) + B_V                                         future memory (N, d)
    v_i  = CrossAttn(LN(c_i), V_i, V_i)          each candidate attends to its own future only
    c~_i = c_i + P_f(v_i + FFN(v_i))             P_f zero-initialised
    l_i  = h(tau_i, c~_i)                        nine logits, order NC, DAC, DDC, TL, EP, TTC, LK, HC, EC
    s_i  = prod sigma(l_NC, l_DAC, l_DDC, l_TL) * (5 sigma(l_TTC) + 5 sigma(l_EP) + 2 sigma(l_LK)
                                                  + 2 sigma(l_HC) + 2 sigma(l_EC)) / 16

Without futures (the NoFuture agent) ``c~_i = c_i``: the future branch is skipped entirely. Because ``P_f`` starts
at zero, a scorer adapted from pretrained no-future weights (:meth:`Scorer.from_pretrained_no_future`) starts as
exactly that no-future scorer, whatever futures it is given (Normal or EditWM).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from agents.editwm import checkpoint
from agents.editwm.presets import Preset
from editwm_env.metrics.config import MetricConfig
from editwm_env.metrics.epdms import COMPONENTS, INDEX, MULTIPLIERS, WEIGHTED

__all__ = ["ScorerConfig", "Scorer", "FutureAttention", "score", "scorer_loss", "COMPONENTS"]

PLAN_STEPS = 8  # poses at 0.5 .. 4 s
POSE_SCALE = (40.0, 4.0, 0.2)  # x [m] (~ 4 s at 10 m/s), y [m] (~ a lane width), heading [rad]: poses -> O(1)
EGO_SCALE = (30.0, 3.0, 3.0, 0.3, 1.0, 1.0, 1.0, 1.0)  # speed [m/s], a_lon, a_lat [m/s2], yaw rate [rad/s], command
FUTURE_PREFIX = "future."  # state-dict keys of the future branch (everything a no-future checkpoint lacks)


@dataclass(frozen=True)
class ScorerConfig:
    """Sizes of the scorer; saved with every checkpoint."""

    d: int = 128
    """Token width (the encoder's d)."""
    heads: int = 4
    """Attention heads."""
    layers: int = 2
    """Layers of the candidate-interaction Transformer encoder."""
    tokens: int = 64
    """N: scene tokens per frame (the learned biases B_V and the scene position embedding are (N, d))."""
    ego_dim: int = 8
    """Width of the ego vector (editwm_env.env.EGO_FIELDS)."""
    dropout: float = 0.0
    """Dropout in the attention and FFN blocks (0: training is deterministic given the seed)."""

    def __post_init__(self) -> None:
        if self.d <= 0 or self.d % self.heads != 0:
            raise ValueError(f"ScorerConfig.d must be a positive multiple of heads={self.heads}, got d={self.d}")
        if self.layers < 0 or self.tokens <= 0:
            raise ValueError(f"ScorerConfig needs layers >= 0 and tokens > 0, got {self.layers}, {self.tokens}")
        if len(EGO_SCALE) != self.ego_dim:
            raise ValueError(f"ScorerConfig.ego_dim must be {len(EGO_SCALE)} (EGO_FIELDS), got {self.ego_dim}")

    @classmethod
    def from_preset(cls, preset: Preset, **overrides: Any) -> ScorerConfig:
        return cls(**{"d": preset.d, "heads": preset.heads, "layers": preset.scorer_layers,
                      "tokens": preset.tokens, **overrides})


def _as_config(config: ScorerConfig | dict[str, Any]) -> ScorerConfig:
    return config if isinstance(config, ScorerConfig) else ScorerConfig(**config)


def _mlp(d_in: int, d_hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, d_hidden), nn.GELU(), nn.Linear(d_hidden, d_out))


class _FFN(nn.Module):
    """Pre-norm feed-forward block ``FFN(x) = W_2 GELU(W_1 LN(x))`` (4 d hidden)."""

    def __init__(self, d: int, dropout: float):
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, 4 * d), nn.GELU(), nn.Dropout(dropout),
                                 nn.Linear(4 * d, d))

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class FutureAttention(nn.Module):
    """``c~_i = c_i + P_f(v_i + FFN(v_i))``, ``v_i = CrossAttn(LN(c_i), V_i, V_i)``,
    ``V_i = LN(Z_i) + P_delta(Z_i - Z_t) + B_V``; each candidate reads its own future only."""

    def __init__(self, cfg: ScorerConfig):
        super().__init__()
        d = cfg.d
        self.ln_z = nn.LayerNorm(d)
        self.p_delta = nn.Linear(d, d)
        self.b_v = nn.Parameter(torch.zeros(cfg.tokens, d))  # B_V (N, d): also tells the tokens apart (camera, slot)
        self.ln_c = nn.LayerNorm(d)
        self.attn = nn.MultiheadAttention(d, cfg.heads, dropout=cfg.dropout, batch_first=True)
        self.ffn = _FFN(d, cfg.dropout)
        self.p_f = nn.Linear(d, d)
        self._init_special()

    def reset_parameters(self) -> None:
        """Fresh initialisation of the whole branch (P_f zero), as at construction."""
        for m in self.modules():
            if isinstance(m, (nn.Linear, nn.LayerNorm)):
                m.reset_parameters()
        self.attn._reset_parameters()  # in-projection Xavier, biases zero (as nn.MultiheadAttention.__init__)
        self._init_special()

    def _init_special(self) -> None:
        nn.init.normal_(self.b_v, std=0.02)
        # P_f = 0: the branch adds exactly nothing at first, so the adapted scorer starts exactly as the pretrained
        # no-future scorer (and gradients still reach P_f, since its input v_i + FFN(v_i) is non-zero).
        nn.init.zeros_(self.p_f.weight)
        nn.init.zeros_(self.p_f.bias)

    def memory(self, futures: Tensor, z_t: Tensor) -> Tensor:
        """``V_i = LN(Z_i) + P_delta(Z_i - Z_t) + B_V``. futures (B, K, N, d), z_t (B, N, d) -> (B, K, N, d)."""
        return self.ln_z(futures) + self.p_delta(futures - z_t[:, None]) + self.b_v

    def forward(self, c: Tensor, futures: Tensor, z_t: Tensor) -> Tensor:
        """c (B, K, d), futures (B, K, N, d), z_t (B, N, d) -> c~ (B, K, d)."""
        B, K, N, d = futures.shape
        mem = self.memory(futures, z_t).reshape(B * K, N, d)  # (B*K, N, d): one memory per candidate
        q = self.ln_c(c).reshape(B * K, 1, d)  # (B*K, 1, d): one query per candidate -> attends to its own memory
        v, _ = self.attn(q, mem, mem, need_weights=False)  # (B*K, 1, d)
        v = v.reshape(B, K, d)
        return c + self.p_f(v + self.ffn(v))  # (B, K, d)


class Scorer(nn.Module):
    """Scores K candidate plans of a scene with nine logits each; see the module docstring for the equations.

    Scene context is a cross-attention from every candidate to the N tokens of ``Z_t`` (not a pooled vector:
    which camera a nearby vehicle appears in matters to a lane change); candidates then interact through a
    Transformer encoder over the K candidate tokens (no positional encoding: permutation-equivariant in K).
    """

    def __init__(self, cfg: ScorerConfig = ScorerConfig()):
        super().__init__()
        self.cfg = cfg
        d = cfg.d
        self.register_buffer("pose_scale", torch.tensor(POSE_SCALE), persistent=False)  # (3,)
        self.register_buffer("ego_scale", torch.tensor(EGO_SCALE), persistent=False)  # (8,)
        self.e_tau = _mlp(PLAN_STEPS * 3, d, d)  # E_tau: flattened normalised poses -> d
        self.e_ego = _mlp(cfg.ego_dim, d, d)  # E_e
        self.ln_scene = nn.LayerNorm(d)
        self.scene_pos = nn.Parameter(0.02 * torch.randn(cfg.tokens, d))  # (N, d) camera/slot identity of Z_t
        self.ln_a = nn.LayerNorm(d)
        self.scene_attn = nn.MultiheadAttention(d, cfg.heads, dropout=cfg.dropout, batch_first=True)
        self.scene_ffn = _FFN(d, cfg.dropout)
        layer = nn.TransformerEncoderLayer(d, cfg.heads, 4 * d, cfg.dropout, activation="gelu", batch_first=True,
                                           norm_first=True)
        self.interact = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.future = FutureAttention(cfg)
        # h(tau_i, c~_i): one small MLP per component on [LN(c~_i); E_h(tau_i)], one logit each
        self.ln_h = nn.LayerNorm(d)
        self.e_h = _mlp(PLAN_STEPS * 3, d, d)
        self.heads = nn.ModuleDict({name: _mlp(2 * d, d, 1) for name in COMPONENTS})

    # -- the equations ------------------------------------------------------------------------------------------
    def candidate_features(self, candidates: Tensor, z_t: Tensor, ego: Tensor) -> Tensor:
        """``c_i``. candidates (B, K, 8, 3), z_t (B, N, d), ego (B, 8) -> (B, K, d)."""
        tau = self._flat_poses(candidates)  # (B, K, 24)
        a = self.e_tau(tau) + self.e_ego(ego / self.ego_scale)[:, None]  # (B, K, d)
        scene = self.ln_scene(z_t) + self.scene_pos  # (B, N, d)
        s, _ = self.scene_attn(self.ln_a(a), scene, scene, need_weights=False)  # (B, K, d)
        a = a + s
        a = a + self.scene_ffn(a)
        return self.interact(a)  # (B, K, d): every candidate sees the others

    def logits(self, candidates: Tensor, c_tilde: Tensor) -> Tensor:
        """``l_i = h(tau_i, c~_i)``. candidates (B, K, 8, 3), c~ (B, K, d) -> (B, K, 9) in :data:`COMPONENTS` order."""
        x = torch.cat([self.ln_h(c_tilde), self.e_h(self._flat_poses(candidates))], dim=-1)  # (B, K, 2d)
        return torch.cat([self.heads[name](x) for name in COMPONENTS], dim=-1)  # (B, K, 9)

    def forward(self, candidates: Tensor, z_t: Tensor, ego: Tensor, futures: Tensor | None = None) -> Tensor:
        """Nine logits per candidate.

        Args:
            candidates: (B, K, 8, 3) ego-frame plans (x forward [m], y left [m], heading [rad]) at 0.5 .. 4 s.
            z_t: (B, N, d) current scene tokens (``batch["z_hist"][:, -1]``).
            ego: (B, 8) ego state (editwm_env.env.EGO_FIELDS).
            futures: (B, K, N, d) each candidate's predicted future tokens, or None for the no-future scorer.

        Returns:
            (B, K, 9) logits in the order NC, DAC, DDC, TL, EP, TTC, LK, HC, EC.
        """
        self._check_inputs(candidates, z_t, ego, futures)
        c = self.candidate_features(candidates, z_t, ego)  # (B, K, d)
        c_tilde = c if futures is None else self.future(c, futures, z_t)  # (B, K, d)
        return self.logits(candidates, c_tilde)

    def score(self, logits: Tensor) -> Tensor:
        """Predicted EPDMS, see :func:`score`. (B, K, 9) -> (B, K)."""
        return score(logits)

    # -- checkpoints (store ``state_dict()`` with ``asdict(cfg)``, e.g. through agents.editwm.checkpoint.save) -----------
    @classmethod
    def from_state(cls, state_dict: dict[str, Tensor], config: ScorerConfig | dict[str, Any],
                   path: str | os.PathLike = "<state_dict>") -> Scorer:
        """The scorer saved as ``state_dict`` with ``config`` (a :class:`ScorerConfig` or its ``asdict``).
        Raises CheckpointError naming ``path`` (the file it came from) when names or shapes do not fit."""
        model = cls(_as_config(config))
        checkpoint.load_into(model, state_dict, path, what="scorer weights")
        return model

    @classmethod
    def from_pretrained_no_future(cls, state_dict: dict[str, Tensor], config: ScorerConfig | dict[str, Any]) -> Scorer:
        """Stage 4's starting point: the pretrained no-future weights of ``state_dict`` and a fresh future branch
        (P_f zero), so that it equals the pretrained scorer until adaptation moves it."""
        model = cls(_as_config(config))
        model.load_no_future(state_dict)
        return model

    def load_no_future(self, state_dict: dict[str, Tensor]) -> None:
        """Load every weight outside the future branch from ``state_dict`` (strictly: all must be there) and
        re-initialise the future branch (P_f zero). Future-branch keys in ``state_dict`` are ignored."""
        own = {k for k in self.state_dict() if not k.startswith(FUTURE_PREFIX)}
        given = {k: v for k, v in state_dict.items() if not k.startswith(FUTURE_PREFIX)}
        missing, unexpected = sorted(own - set(given)), sorted(set(given) - own)
        if missing or unexpected:
            raise KeyError(f"no-future state_dict does not match this Scorer ({self.cfg}): missing {missing[:5]}, "
                           f"unexpected {unexpected[:5]}; was it saved with the same ScorerConfig?")
        self.load_state_dict(given, strict=False)
        self.future.reset_parameters()

    # -- helpers --------------------------------------------------------------------------------------------------
    def _flat_poses(self, candidates: Tensor) -> Tensor:
        """(B, K, 8, 3) -> (B, K, 24) normalised poses."""
        return (candidates / self.pose_scale).flatten(-2)

    def _check_inputs(self, candidates: Tensor, z_t: Tensor, ego: Tensor, futures: Tensor | None) -> None:
        d, N = self.cfg.d, self.cfg.tokens
        if candidates.ndim != 4 or candidates.shape[-2:] != (PLAN_STEPS, 3):
            raise ValueError(f"candidates must be (B, K, {PLAN_STEPS}, 3) ego-frame plans, "
                             f"got {tuple(candidates.shape)}")
        B, K = candidates.shape[:2]
        if z_t.shape != (B, N, d):
            raise ValueError(f"z_t must be (B, N, d) = {(B, N, d)} (the newest frame, z_hist[:, -1]), "
                             f"got {tuple(z_t.shape)}")
        if ego.shape != (B, self.cfg.ego_dim):
            raise ValueError(f"ego must be (B, {self.cfg.ego_dim}) = {(B, self.cfg.ego_dim)}, got {tuple(ego.shape)}")
        if futures is not None and futures.shape != (B, K, N, d):
            raise ValueError(f"futures must be (B, K, N, d) = {(B, K, N, d)}, one future per candidate, "
                             f"got {tuple(futures.shape)}; pass futures=None for the no-future scorer")


_MUL = [INDEX[n] for n in MULTIPLIERS]  # NC, DAC, DDC, TL
_WGT = [INDEX[n] for n in WEIGHTED]  # EP, TTC, LK, HC, EC, the order of MetricConfig.weights
_WEIGHTS = MetricConfig().weights  # (5, 5, 2, 2, 2)


def score(logits: Tensor) -> Tensor:
    """``s = prod sigma(l_NC, l_DAC, l_DDC, l_TL) * (5 sigma(l_TTC) + 5 sigma(l_EP) + 2 sigma(l_LK) + 2 sigma(l_HC)
    + 2 sigma(l_EC)) / 16``: the EPDMS formula (weights from :class:`MetricConfig`) on predicted sub-scores, in two
    named steps as in editwm_env.metrics.epdms. logits (..., 9) -> (...) in [0, 1]."""
    if logits.shape[-1] != len(COMPONENTS):
        raise ValueError(f"logits must be (..., 9) in the order {COMPONENTS}, got {tuple(logits.shape)}")
    p = torch.sigmoid(logits)  # (..., 9)
    multipliers = p[..., _MUL].prod(dim=-1)  # (...)
    w = p.new_tensor(_WEIGHTS)  # (5,)
    weighted_mean = (p[..., _WGT] * w).sum(dim=-1) / w.sum()  # (...)
    return multipliers * weighted_mean


def scorer_loss(logits: Tensor, labels: Tensor, mask: Tensor | None = None) -> tuple[Tensor, dict[str, float]]:
    """Binary cross-entropy per component against each candidate's own (soft) labels, masked where missing.

    Args:
        logits: (B, K, 9) scorer output.
        labels: (B, K, 9) targets in [0, 1] (0.5 allowed for NC and DDC, EP continuous); NaN marks a missing label.
        mask: optional (B, K, 9) bool, True where the label is valid (combined with the NaN test).

    Returns:
        The mean BCE over all valid entries (a scalar with gradient; 0 when none is valid), and the mean per
        component for logging, ``{"NC": ..., ..., "EC": ...}`` (NaN for a component without valid entries).
    """
    if logits.ndim != 3 or logits.shape[-1] != len(COMPONENTS) or labels.shape != logits.shape:
        raise ValueError(f"logits and labels must both be (B, K, 9), got {tuple(logits.shape)} and "
                         f"{tuple(labels.shape)}")
    valid = ~torch.isnan(labels)  # (B, K, 9)
    if mask is not None:
        if mask.shape != logits.shape or mask.dtype != torch.bool:
            raise ValueError(f"mask must be a (B, K, 9) bool tensor, got {mask.dtype} {tuple(mask.shape)}")
        valid = valid & mask
    # zero the masked targets *before* the BCE: a NaN there would reach the gradient as NaN * 0 = NaN
    target = torch.where(valid, labels, torch.zeros_like(labels))  # (B, K, 9)
    if bool(((target < 0) | (target > 1)).any()):
        bad = target[(target < 0) | (target > 1)][:5].tolist()
        raise ValueError(f"labels must lie in [0, 1] (sub-scores) or be NaN/masked where missing, got e.g. {bad}")
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none") * valid  # (B, K, 9)
    count = valid.sum(dim=(0, 1))  # (9,)
    total = bce.sum() / count.sum().clamp(min=1)
    per = (bce.detach().sum(dim=(0, 1)) / count.clamp(min=1)).tolist()  # (9,)
    parts = {name: (per[i] if n > 0 else math.nan) for i, (name, n) in enumerate(zip(COMPONENTS, count.tolist()))}
    return total, parts

