"""The EditWM planner core: frozen world model + nine-head scorer, scoring all K candidates of a scene at once.

Three variants share one interface (DESIGN.md section 6):

* ``nofuture``  the scorer pretrained without futures (stage 3);
* ``normal``    the scorer adapted on Normal futures ``Z^N`` (stage 4, Normal-only agent);
* ``editwm``    the scorer adapted on EditWM futures ``Z^E = Z^N + alpha g dZ`` (stage 4, EditWM agent).

Checkpoint layout under one root (``checkpoints/default`` is shipped)::

    <root>/encoder/encoder.safetensors        frozen slot encoder (agents.train.encoder)
    <root>/world_model/editwm.safetensors     Normal + correction + alpha (agents.train.world_model)
    <root>/scorer/<variant>.safetensors       scorer weights; config {"scorer": ScorerConfig, "variant", ...}

    planner = Planner.load("checkpoints/default", "editwm")
    out = planner.score(z_hist, ego, candidates)   # z_hist (B, L, N, d), ego (B, 8), candidates (B, K, 8, 3)
    out["scores"]  # (B, K) predicted EPDMS; out["logits"] (B, K, 9); out["futures"] (B, K, N, d) or None
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import torch
from torch import Tensor, nn

from agents.editwm import checkpoint
from agents.editwm.scorer import Scorer, ScorerConfig
from agents.editwm.world_model import WorldModel, load_world_model

__all__ = ["VARIANTS", "Planner", "scorer_path", "world_model_path", "encoder_path", "autocast"]

VARIANTS = ("nofuture", "normal", "editwm")
"""Planner variants: which futures the scorer reads (none, Z^N, Z^E)."""


def encoder_path(root: str | os.PathLike) -> Path:
    return Path(root) / "encoder" / "encoder.safetensors"


def world_model_path(root: str | os.PathLike) -> Path:
    return Path(root) / "world_model" / "editwm.safetensors"


def scorer_path(root: str | os.PathLike, variant: str) -> Path:
    _check_variant(variant)
    return Path(root) / "scorer" / f"{variant}.safetensors"


def _check_variant(variant: str) -> None:
    if variant not in VARIANTS:
        raise ValueError(f"planner variant must be one of {', '.join(VARIANTS)}; got {variant!r}")


def autocast(enabled: bool):
    """bfloat16 autocast on CPU when ``enabled`` (the world model's matmuls), else a no-op context."""
    return torch.autocast("cpu", dtype=torch.bfloat16) if enabled else contextlib.nullcontext()


class Planner(nn.Module):
    """Scores K candidates per scene with a scorer and, for the future-reading variants, a frozen world model."""

    def __init__(self, scorer: Scorer, variant: str, world_model: WorldModel | None = None, bf16: bool = False):
        super().__init__()
        _check_variant(variant)
        if variant != "nofuture" and world_model is None:
            raise ValueError(f"the {variant} planner needs a world model")
        self.variant, self.bf16 = variant, bf16
        self.scorer = scorer.eval()
        self.world_model = world_model.eval() if world_model is not None and variant != "nofuture" else None
        self.requires_grad_(False)

    def train(self, mode: bool = True):
        return super().train(False)  # inference only

    @classmethod
    def load(cls, root: str | os.PathLike, variant: str, bf16: bool = False) -> "Planner":
        path = scorer_path(root, variant)
        if not path.is_file():
            raise FileNotFoundError(f"{path} not found: train it with `python -m agents.train.scorer {variant} "
                                    f"--out {Path(root) / 'scorer'}` (or point --checkpoints at a directory that "
                                    "holds encoder/, world_model/ and scorer/)")
        state, cfg = checkpoint.load(path)
        if "scorer" not in cfg:
            raise checkpoint.CheckpointError(f"{path} is not a scorer checkpoint (its config has no 'scorer')")
        scorer = Scorer.from_state(state, ScorerConfig(**cfg["scorer"]))
        wm = None
        if variant != "nofuture":
            wm_file = world_model_path(root)
            if not wm_file.is_file():
                raise FileNotFoundError(f"{wm_file} not found: the {variant} planner needs the EditWM world model "
                                        "(python -m agents.train.world_model editwm)")
            wm = load_world_model(wm_file)[0]
        return cls(scorer, variant, wm, bf16=bf16)

    @torch.no_grad()
    def futures(self, z_hist: Tensor, ego: Tensor, candidates: Tensor) -> Tensor | None:
        """Each candidate's predicted future tokens (B, K, N, d): Z^N (normal), Z^E (editwm), None (nofuture)."""
        if self.world_model is None:
            return None
        with autocast(self.bf16):
            z = self.world_model.predict(z_hist, ego, candidates, corrected=self.variant == "editwm")
        return z.float()

    @torch.no_grad()
    def score(self, z_hist: Tensor, ego: Tensor, candidates: Tensor, futures: Tensor | None = None
              ) -> dict[str, Tensor | None]:
        """Scores of all candidates in one batched call.

        Args:
            z_hist: (B, L, N, d) history tokens, oldest first (the last frame is Z_t).
            ego: (B, 8) ego state.
            candidates: (B, K, 8, 3) candidate plans.
            futures: (B, K, N, d) precomputed futures (skips the world model), optional.

        Returns:
            {"scores": (B, K) predicted EPDMS, "logits": (B, K, 9), "futures": (B, K, N, d) or None}.
        """
        if futures is None:
            futures = self.futures(z_hist, ego, candidates)
        logits = self.scorer(candidates, z_hist[:, -1], ego, futures if self.variant != "nofuture" else None)
        return {"scores": self.scorer.score(logits), "logits": logits, "futures": futures}

    forward = score
