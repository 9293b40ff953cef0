"""The frozen visual encoder (DINOv2 stand-in): cameras -> N = 64 slot tokens of width d per frame.

Per camera (docs/DESIGN.md section 5)::

    image (H, W, 3) uint8 -> patch encoder -> patch tokens (P, d) + view embedding -> slot pooling -> (16, d)
    4 cameras -> tokens Z (64, d), token n = view * 16 + slot, views in editwm_env.render.cameras.VIEW_NAMES order

The patch encoder is shared by the four cameras: a strided conv stem (patch = H / 8 px, P = (H/p) x (W/p) = 128
patches) with learned position embeddings and ``preset.encoder_layers`` Transformer layers. Camera identity
enters once, as a learned view embedding added to the patch tokens before pooling, so slots may specialise per
view; no camera embedding is added to the output tokens (later stages add their own camera/slot embeddings).
Slot pooling (:class:`SlotPool`): 16 learned queries cross-attend to the patch tokens (one pre-norm attention +
MLP block) and are layer-normalised.

Stage 0 trains :class:`SlotAutoencoder` (encoder + a small decoder that reconstructs each view from its 16 slots,
MSE on normalised pixels); afterwards :class:`FrozenEncoder` is used: eval mode, no parameter requires grad,
``encode`` runs under ``torch.no_grad``. :class:`DinoV2Encoder` swaps the patch encoder for a Hugging Face DINOv2
model loaded from a local directory, with the same pooling head.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from agents.editwm import checkpoint
from agents.editwm.presets import NUM_VIEWS, SLOTS_PER_VIEW, Preset

__all__ = ["encoder_config", "build_encoder", "SlotEncoder", "SlotPool", "PatchEncoder", "DinoV2Backbone",
           "DinoV2Encoder", "SlotDecoder", "FactHead", "SlotAutoencoder", "FrozenEncoder", "to_pixels", "from_pixels"]

_MEAN, _STD = 0.5, 0.25  # pixel normalisation of the patch encoder and of the reconstruction target


def to_pixels(images: torch.Tensor) -> torch.Tensor:
    """uint8 (B, H, W, 3) -> normalised float (B, 3, H, W)."""
    return (images.permute(0, 3, 1, 2).float() / 255.0 - _MEAN) / _STD


def from_pixels(x: torch.Tensor) -> torch.Tensor:
    """Normalised float (B, 3, H, W) -> float (B, H, W, 3) in [0, 1]."""
    return (x * _STD + _MEAN).clamp(0, 1).permute(0, 2, 3, 1)


def encoder_camera(config: dict) -> dict:
    """The env ``camera`` section an encoder checkpoint's frames were rendered with: its image size, and the fields
    its training data set away from CameraConfig's defaults (``config["camera"]``, recorded by
    agents.train.encoder; absent in checkpoints of the default rig)."""
    enc = config["encoder"]
    return {"height": int(enc["height"]), "width": int(enc["width"]), **config.get("camera", {})}


def encoder_config(preset: Preset, dinov2_dir: str | None = None) -> dict:
    """The JSON config that rebuilds an encoder (stored in its checkpoint)."""
    return {"kind": "dinov2" if dinov2_dir else "patch", "d": preset.d, "layers": preset.encoder_layers,
            "heads": preset.heads, "height": preset.image_height, "width": preset.image_width,
            "patch": preset.image_height // 8, "slots": SLOTS_PER_VIEW, "views": NUM_VIEWS,
            "dinov2_dir": str(dinov2_dir) if dinov2_dir else None}


class PatchEncoder(nn.Module):
    """Normalised images (B, 3, H, W) -> patch tokens (B, P, d), P = (H / patch) * (W / patch)."""

    def __init__(self, d: int, layers: int, heads: int, height: int, width: int, patch: int):
        super().__init__()
        if patch < 2 or patch & (patch - 1) or height % patch or width % patch:
            raise ValueError(f"patch must be a power of two >= 2 dividing the image ({height} x {width}), got {patch}")
        stages = int(math.log2(patch))
        chans = [3] + [max(d >> (stages - 1 - i), 8) for i in range(stages)]
        stem = []
        for i in range(stages):  # each stage halves the resolution
            stem += [nn.Conv2d(chans[i], chans[i + 1], 3, stride=2, padding=1), nn.GELU()]
        self.stem = nn.Sequential(*stem[:-1], nn.Conv2d(chans[-1], d, 1))
        self.pos = nn.Parameter(torch.randn((height // patch) * (width // patch), d) * 0.02)
        layer = nn.TransformerEncoderLayer(d, heads, 2 * d, dropout=0.0, activation="gelu", batch_first=True,
                                           norm_first=True)
        self.blocks = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        t = self.stem(x).flatten(2).transpose(1, 2)  # (B, P, d)
        return self.norm(self.blocks(t + self.pos))


class SlotPool(nn.Module):
    """Attention pooling: S learned queries attend to tokens (B, P, d) -> slots (B, S, d)."""

    def __init__(self, d: int, heads: int, slots: int = SLOTS_PER_VIEW):
        super().__init__()
        self.queries = nn.Parameter(torch.randn(slots, d) * 0.5)  # distinct enough to break symmetry
        self.norm_q, self.norm_kv, self.norm_mlp, self.norm_out = (nn.LayerNorm(d) for _ in range(4))
        self.attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(d, 2 * d), nn.GELU(), nn.Linear(2 * d, d))

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        q = self.queries.expand(tokens.shape[0], -1, -1)  # (B, S, d)
        kv = self.norm_kv(tokens)
        s = q + self.attn(self.norm_q(q), kv, kv, need_weights=False)[0]
        s = s + self.mlp(self.norm_mlp(s))
        return self.norm_out(s)  # (B, S, d)


class SlotEncoder(nn.Module):
    """Cameras uint8 (..., V, H, W, 3) -> tokens (..., V * S, d) (see the module docstring)."""

    def __init__(self, config: dict, backbone: nn.Module | None = None):
        super().__init__()
        c = self.config = dict(config)
        self.backbone = backbone if backbone is not None else PatchEncoder(
            c["d"], c["layers"], c["heads"], c["height"], c["width"], c["patch"])
        self.view_embed = nn.Parameter(torch.randn(c["views"], c["d"]) * 0.02)
        self.pool = SlotPool(c["d"], c["heads"], c["slots"])

    @property
    def d(self) -> int:
        return self.config["d"]

    @property
    def tokens(self) -> int:
        return self.config["views"] * self.config["slots"]

    def check(self, images: torch.Tensor) -> None:
        c = self.config
        if images.dtype != torch.uint8 or images.dim() < 4 or tuple(images.shape[-4:]) != (
                c["views"], c["height"], c["width"], 3):
            raise ValueError(f"encoder expects uint8 cameras (..., {c['views']}, {c['height']}, {c['width']}, 3); got "
                             f"{images.dtype} {tuple(images.shape)} (collect with the preset's camera size)")

    def slots(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 (B, V, H, W, 3) -> per-view slots (B, V, S, d)."""
        B, V = images.shape[:2]
        t = self.backbone(to_pixels(images.reshape(B * V, *images.shape[2:])))  # (B V, P, d)
        t = t + self.view_embed.repeat(B, 1)[:, None, :]  # view embedding of each (b, v) row
        return self.pool(t).reshape(B, V, -1, self.d)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        self.check(images)
        lead = images.shape[:-4]
        z = self.slots(images.reshape(-1, *images.shape[-4:]))  # (B, V, S, d)
        return z.reshape(*lead, self.tokens, self.d)  # (..., N, d)


class SlotDecoder(nn.Module):
    """Slots of one view (B, S, d) -> normalised image (B, C, H, W): patch-position queries attend to the slots
    (pre-norm Transformer decoder layers) and a linear head paints each patch's pixels (C = 3: RGB; 4: RGB and
    the road users' inverse depth, :class:`SlotAutoencoder`'s ``depth_weight``)."""

    def __init__(self, d: int, layers: int, heads: int, height: int, width: int, patch: int, channels: int = 3):
        super().__init__()
        self.grid, self.patch, self.channels = (height // patch, width // patch), patch, channels
        self.pos = nn.Parameter(torch.randn(self.grid[0] * self.grid[1], d) * 0.02)
        layer = nn.TransformerDecoderLayer(d, heads, 2 * d, dropout=0.0, activation="gelu", batch_first=True,
                                           norm_first=True)
        self.blocks = nn.TransformerDecoder(layer, layers)
        self.norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, channels * patch * patch)

    def forward(self, slots: torch.Tensor) -> torch.Tensor:
        B, p, (gh, gw) = slots.shape[0], self.patch, self.grid
        u = self.blocks(self.pos.expand(B, -1, -1), slots)  # (B, P, d)
        C = self.channels
        x = self.head(self.norm(u))  # (B, P, C p p)
        x = x.reshape(B, gh, gw, C, p, p).permute(0, 3, 1, 4, 2, 5)  # (B, C, gh, p, gw, p)
        return x.reshape(B, C, gh * p, gw * p)


class FactHead(nn.Module):
    """The auxiliary fact objective of stage 0 (:class:`SlotAutoencoder`'s ``fact_weight``): each view's slots,
    flattened, through a one-hidden-layer MLP to that view's single-frame traffic facts (agents.data.facts:
    distances and gaps regressed standardised by the fit frames' mean and deviation, yes/no facts classified on
    logits). A frame's missing facts (NaN: no vehicle there) are left out of the loss."""

    def __init__(self, d: int, slots: int, hidden: int = 256):
        super().__init__()
        from agents.data.facts import FACT_NAMES, FACTS, SINGLE_FRAME_FACTS, VIEWS

        self.columns = [FACT_NAMES.index(f) for f in SINGLE_FRAME_FACTS]  # of the collection's facts array
        view = [VIEWS.index(FACTS[f][0]) for f in SINGLE_FRAME_FACTS]
        self.register_buffer("binary", torch.tensor([FACTS[f][1] == "binary" for f in SINGLE_FRAME_FACTS]))
        self.register_buffer("mean", torch.zeros(len(self.columns)))
        self.register_buffer("std", torch.ones(len(self.columns)))
        self.by_view = [[i for i, v in enumerate(view) if v == c] for c in range(len(VIEWS))]
        self.heads = nn.ModuleList(nn.Sequential(nn.Linear(slots * d, hidden), nn.GELU(), nn.Linear(hidden, len(k)))
                                   for k in self.by_view)

    def set_statistics(self, facts) -> None:
        """Standardise the value facts by their mean and deviation over ``facts`` (frames, F) (NaN ignored)."""
        import numpy as np

        x = np.asarray(facts, np.float64)[:, self.columns]
        ok = np.isfinite(x)
        n = np.maximum(ok.sum(0), 1)
        mean = np.where(ok, x, 0.0).sum(0) / n
        std = np.sqrt(np.where(ok, (x - mean) ** 2, 0.0).sum(0) / n)
        value = ~self.binary.numpy()
        self.mean.copy_(torch.as_tensor(np.where(value, mean, 0.0)))
        self.std.copy_(torch.as_tensor(np.where(value & (std > 1e-6), std, 1.0)))

    def predict(self, slots: torch.Tensor) -> torch.Tensor:
        """slots (B, V, S, d) -> (B, F') predictions (standardised values, logits), SINGLE_FRAME_FACTS order."""
        out = slots.new_zeros(slots.shape[0], len(self.columns))
        for c, (head, k) in enumerate(zip(self.heads, self.by_view)):
            out[:, k] = head(slots[:, c].flatten(1)).to(out.dtype)
        return out

    def loss(self, slots: torch.Tensor, facts: torch.Tensor) -> torch.Tensor:
        """Mean over the frames' existing facts of the squared error (values) or the cross-entropy (yes/no)."""
        y = facts[:, self.columns].to(slots.device).float()
        ok = torch.isfinite(y)
        pred = self.predict(slots).float()
        target = torch.where(ok, (y - self.mean) / self.std, torch.zeros_like(y))
        each = torch.where(self.binary, F.binary_cross_entropy_with_logits(pred, target, reduction="none"),
                           (pred - target) ** 2)
        return (each * ok).sum() / ok.sum().clamp(min=1)


class SlotAutoencoder(nn.Module):
    """Stage 0: encoder + decoder, trained to reconstruct every view from its own 16 slots; with ``depth_weight``
    > 0 the decoder also paints each view's road-user inverse depth (a fourth channel, the collection's ``--depth``
    images), an auxiliary objective that asks the slots where the vehicles are and how near; with ``fact_weight``
    > 0 a :class:`FactHead` reads the traffic facts from each view's slots (the collection's ``--facts``)."""

    def __init__(self, encoder: SlotEncoder, depth_weight: float = 0.0, fact_weight: float = 0.0):
        super().__init__()
        c = encoder.config
        self.encoder = encoder
        self.depth_weight, self.fact_weight = float(depth_weight), float(fact_weight)
        self.decoder = SlotDecoder(c["d"], max(1, c["layers"]), c["heads"], c["height"], c["width"], c["patch"],
                                   channels=4 if self.depth_weight > 0 else 3)
        self.facts = FactHead(c["d"], c["slots"]) if self.fact_weight > 0 else None

    def forward(self, images: torch.Tensor, weight: torch.Tensor | None = None, depth: torch.Tensor | None = None,
                facts: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """uint8 (B, V, H, W, 3) -> (MSE on normalised pixels (scalar), reconstruction (B, V, 3, H, W)).

        ``weight`` (B, V, H, W): per-pixel weights of the squared error (the loss is then the mean of weight x
        error over pixels and channels, so every image still adds its own share); None: the plain MSE.
        ``depth`` uint8 (B, V, H, W) depth codes (agents.data.episode.depth_code): with ``depth_weight`` the loss
        adds ``depth_weight`` x the MSE of the fourth channel against code / 255; None: the RGB loss alone.
        ``facts`` float (B, F) the frames' traffic facts (agents.data.facts.FACT_NAMES columns): with
        ``fact_weight`` the loss adds ``fact_weight`` x :meth:`FactHead.loss`."""
        self.encoder.check(images)
        B, V = images.shape[:2]
        slots = self.encoder.slots(images)  # (B, V, S, d)
        out = self.decoder(slots.reshape(B * V, *slots.shape[2:]))  # (B V, C, H, W)
        recon = out[:, :3]
        target = to_pixels(images.reshape(B * V, *images.shape[2:]))
        assert recon.shape == target.shape, (recon.shape, target.shape)
        if weight is None:
            loss = F.mse_loss(recon, target)
        else:
            w = weight.reshape(B * V, 1, *weight.shape[2:]).to(recon.dtype)
            loss = (w * (recon.float() - target) ** 2).mean()
        if depth is not None and self.depth_weight > 0:
            code = depth.reshape(B * V, 1, *depth.shape[2:]).to(out.device).float() / 255.0
            loss = loss + self.depth_weight * F.mse_loss(out[:, 3:].float(), code)
        if facts is not None and self.facts is not None:
            loss = loss + self.fact_weight * self.facts.loss(slots, facts)
        return loss, recon.reshape(B, V, *recon.shape[1:])


class DinoV2Backbone(nn.Module):
    """A frozen Hugging Face DINOv2 (from a local directory, never downloaded) + a trainable projection:
    normalised images (B, 3, H, W) -> patch tokens (B, P, d). Images are resized so the patch grid is
    (H / 8) x (W / 8), and re-normalised with ImageNet statistics."""

    def __init__(self, model, d: int, grid: tuple[int, int]):
        super().__init__()
        self.model, self.grid = model, grid
        self.model.requires_grad_(False)
        self.model.eval()
        hidden = model.config.hidden_size
        self.proj = nn.Sequential(nn.Linear(hidden, d), nn.LayerNorm(d))
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1), persistent=False)

    @staticmethod
    def _transformers():
        try:
            import transformers
        except ImportError as e:
            raise ImportError("the DINOv2 backbone needs Hugging Face transformers: pip install 'editwm-env[dinov2]' "
                              "(transformers>=4.40)") from e
        return transformers

    @classmethod
    def from_dir(cls, model_dir: str | os.PathLike, d: int, grid: tuple[int, int]) -> "DinoV2Backbone":
        tf = cls._transformers()
        p = Path(model_dir)
        if not p.is_dir():
            raise FileNotFoundError(f"DINOv2 model directory {p} does not exist (expected a local Hugging Face "
                                    "directory with config.json and model weights; nothing is downloaded)")
        if not (p / "config.json").is_file():
            raise FileNotFoundError(f"{p} has no config.json: not a Hugging Face model directory (save one with "
                                    "Dinov2Model.save_pretrained)")
        import json

        try:
            model_type = json.loads((p / "config.json").read_text()).get("model_type")
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"{p / 'config.json'} is unreadable: {e}") from e
        if model_type != "dinov2":
            raise ValueError(f"{p} holds a {model_type!r} model, not a DINOv2 one (expected model_type 'dinov2' in "
                             "its config.json)")
        try:
            model = tf.Dinov2Model.from_pretrained(str(p), local_files_only=True)
        except Exception as e:
            raise OSError(f"cannot load a DINOv2 model from {p} ({type(e).__name__}: {e}); expected config.json "
                          "with model_type 'dinov2' and model.safetensors (or pytorch_model.bin)") from e
        return cls(model, d, grid)

    @classmethod
    def from_hf_config(cls, hf_config: dict, d: int, grid: tuple[int, int]) -> "DinoV2Backbone":
        """Architecture only (weights come from an encoder checkpoint)."""
        tf = cls._transformers()
        return cls(tf.Dinov2Model(tf.Dinov2Config.from_dict(hf_config)), d, grid)

    def train(self, mode: bool = True):
        super().train(mode)
        self.model.eval()  # the backbone stays frozen
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        p = self.model.config.patch_size
        size = (self.grid[0] * p, self.grid[1] * p)
        x = (x * _STD + _MEAN - self.mean) / self.std
        if tuple(x.shape[-2:]) != size:
            x = F.interpolate(x, size=size, mode="bilinear", align_corners=False)
        with torch.no_grad():  # frozen: only the projection and the pooling head learn
            h = self.model(pixel_values=x).last_hidden_state[:, 1:]  # (B, P, hidden), CLS dropped
        return self.proj(h)  # (B, P, d)


class DinoV2Encoder(SlotEncoder):
    """The real-DINOv2 path: a local Hugging Face DINOv2 backbone, pooled to 16 slots per camera by the same
    :class:`SlotPool`, output (..., 64, d). ``model_dir`` must be a local directory (``local_files_only``)."""

    def __init__(self, model_dir: str | os.PathLike, preset: Preset | None = None, config: dict | None = None,
                 backbone: DinoV2Backbone | None = None):
        if config is None:
            if preset is None:
                raise ValueError("DinoV2Encoder needs a preset (sizes) or a config")
            config = encoder_config(preset, str(model_dir))
        grid = (config["height"] // 8, config["width"] // 8)
        backbone = backbone or DinoV2Backbone.from_dir(model_dir, config["d"], grid)
        config = {**config, "kind": "dinov2", "dinov2_dir": str(model_dir),
                  "hf_config": backbone.model.config.to_dict()}
        super().__init__(config, backbone)


def build_encoder(config: dict) -> SlotEncoder:
    """An untrained encoder of a given config (weights from a checkpoint are loaded by the caller)."""
    if config.get("kind", "patch") == "patch":
        return SlotEncoder(config)
    if config["kind"] == "dinov2":
        grid = (config["height"] // 8, config["width"] // 8)
        return DinoV2Encoder(config["dinov2_dir"], config=config,
                             backbone=DinoV2Backbone.from_hf_config(config["hf_config"], config["d"], grid))
    raise ValueError(f"unknown encoder kind {config['kind']!r} (expected 'patch' or 'dinov2')")


class FrozenEncoder(nn.Module):
    """A trained encoder for every later stage: always in eval mode, no parameter requires grad, and ``encode``
    runs under ``torch.no_grad`` (so downstream losses cannot reach it)."""

    def __init__(self, encoder: SlotEncoder, config: dict | None = None):
        super().__init__()
        self.encoder = encoder
        self.config = config or {"encoder": encoder.config}
        self.requires_grad_(False)
        self.eval()

    @classmethod
    def load(cls, path: str | os.PathLike) -> "FrozenEncoder":
        """From a stage-0 checkpoint (``<out>/encoder.safetensors`` of agents.train.encoder)."""
        state, config = checkpoint.load(path)
        if "encoder" not in config:
            raise checkpoint.CheckpointError(f"{path} is not an encoder checkpoint (its config has no 'encoder')")
        enc = build_encoder(config["encoder"])
        sub = {k[len("encoder."):]: v for k, v in state.items() if k.startswith("encoder.")}
        checkpoint.load_into(enc, sub, path, what="encoder weights")  # names and shapes, or CheckpointError
        return cls(enc, config)

    def train(self, mode: bool = True):
        return super().train(False)  # frozen: a parent's .train() does not switch it back

    @property
    def d(self) -> int:
        return self.encoder.d

    @property
    def tokens(self) -> int:
        return self.encoder.tokens

    @torch.no_grad()
    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 cameras (..., V, H, W, 3) -> tokens Z (..., N = 64, d), float32, no grad."""
        return self.encoder(images)

    forward = encode
