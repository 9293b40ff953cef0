"""The EditWM planner core: frozen world model + nine-head scorer, scoring all K candidates of a scene at once.

Three variants share one interface (docs/DESIGN.md section 5):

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

Poisoned weights never drive: loading checks every tensor (finite, SHA-256 when recorded, names and shapes against
the model the metadata describes) and that the scorer file holds the variant its name asks for, with sizes that
match its preset and the world model's preset (:class:`agents.editwm.checkpoint.CheckpointError`, naming the
file); a score that is still non-finite at run time raises :class:`NonFiniteScoresError` instead of selecting an
action (the closed-loop runner counts such an episode as failed).
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import torch
from torch import Tensor, nn

from agents.editwm import checkpoint
from agents.editwm.presets import PRESETS
from agents.editwm.scorer import Scorer, ScorerConfig
from agents.editwm.world_model import WorldModel, load_world_model

__all__ = ["VARIANTS", "Planner", "NonFiniteScoresError", "load_scorer", "scorer_path", "world_model_path",
           "encoder_path", "autocast", "DTYPES", "world_model_bf16"]

DTYPES = ("auto", "fp32", "bf16")
"""World-model dtypes a latency run can ask for: auto picks bf16 only where the CPU multiplies it natively."""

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


class NonFiniteScoresError(RuntimeError):
    """The planner's scores for a scene are NaN or inf: no action is selected from them."""


def _preset_of(config: dict) -> str | None:
    """The preset a checkpoint's config names (top level, else inside 'model'), None when unknown or custom."""
    name = config.get("preset") or (config.get("model") or {}).get("preset")
    return name if name in PRESETS else None


def load_scorer(path: str | os.PathLike, variant: str) -> tuple[Scorer, dict]:
    """The ``variant`` scorer stored at ``path`` and its config, checked: finite tensors (and their SHA-256 when
    recorded), the metadata's variant equal to ``variant``, the sizes equal to those of the preset it names, the
    tensors' names and shapes those of the model the metadata describes.

    Raises:
        CheckpointError: naming ``path`` and what does not match.
    """
    _check_variant(variant)
    path = Path(path)
    state, cfg = checkpoint.load(path)
    if not isinstance(cfg.get("scorer"), dict):
        raise checkpoint.CheckpointError(f"{path} is not a scorer checkpoint (its config has no 'scorer')")
    held = cfg.get("variant")
    if held != variant:
        named = f" (the file name asks for {path.stem!r})" if path.stem in VARIANTS else ""
        raise checkpoint.CheckpointError(
            f"{path} holds a {held!r} scorer according to its metadata, not the {variant!r} scorer that was asked "
            f"for{named}: a copied or renamed file? Train it with `python -m agents.train.scorer {variant}`")
    try:
        sizes = ScorerConfig(**cfg["scorer"])
    except (TypeError, ValueError) as e:
        raise checkpoint.CheckpointError(f"{path}: its scorer config is invalid ({type(e).__name__}: {e})") from e
    preset = _preset_of(cfg)
    if preset is not None and ScorerConfig.from_preset(PRESETS[preset]) != sizes:
        raise checkpoint.CheckpointError(
            f"{path} names preset {preset!r}, whose scorer is {ScorerConfig.from_preset(PRESETS[preset])}, but its "
            f"config holds {sizes}: the metadata was altered")
    return Scorer.from_state(state, sizes, path), cfg


def autocast(enabled: bool):
    """bfloat16 autocast on CPU when ``enabled`` (the world model's matmuls), else a no-op context."""
    return torch.autocast("cpu", dtype=torch.bfloat16) if enabled else contextlib.nullcontext()


def world_model_bf16(dtype: str) -> bool:
    """Whether the world model runs under bfloat16 autocast for ``dtype``: 'bf16' yes, 'fp32' no, 'auto' exactly
    where the CPU multiplies bfloat16 natively (:func:`editwm_env.provenance.cpu_info`: AVX512-BF16, AMX-BF16 or
    Arm BF16 in ``/proc/cpuinfo``; unknown counts as no). Read from the CPU's flags, never timed, so the choice is
    the same on every run on one machine; without native bf16 its matmuls run 7-12x slower than float32."""
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {', '.join(DTYPES)}; got {dtype!r}")
    if dtype == "auto":
        from editwm_env.provenance import cpu_info

        return cpu_info()["bf16_native"] is True
    return dtype == "bf16"


class Planner(nn.Module):
    """Scores K candidates per scene with a scorer and, for the future-reading variants, a frozen world model."""

    def __init__(self, scorer: Scorer, variant: str, world_model: WorldModel | None = None, bf16: bool = False,
                 source: str = ""):
        super().__init__()
        _check_variant(variant)
        if variant != "nofuture" and world_model is None:
            raise ValueError(f"the {variant} planner needs a world model")
        self.variant, self.bf16 = variant, bf16
        self.source = source  # where the weights came from, for error messages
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
        scorer, cfg = load_scorer(path, variant)
        wm, source = None, str(path)
        if variant != "nofuture":
            wm_file = world_model_path(root)
            if not wm_file.is_file():
                raise FileNotFoundError(f"{wm_file} not found: the {variant} planner needs the EditWM world model "
                                        "(python -m agents.train.world_model editwm)")
            wm, wm_cfg, _ = load_world_model(wm_file)
            presets = (_preset_of(cfg), _preset_of(wm_cfg))
            if None not in presets and presets[0] != presets[1]:
                raise checkpoint.CheckpointError(f"the {variant} scorer {path} was trained with preset {presets[0]!r}"
                                                 f", the world model {wm_file} with {presets[1]!r}")
            source += f" with {wm_file}"
        return cls(scorer, variant, wm, bf16=bf16, source=source)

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

        Raises:
            NonFiniteScoresError: when any score is NaN or inf (no action may be chosen from it).
        """
        if futures is None:
            futures = self.futures(z_hist, ego, candidates)
        logits = self.scorer(candidates, z_hist[:, -1], ego, futures if self.variant != "nofuture" else None)
        scores = self.scorer.score(logits)  # (B, K)
        if not bool(torch.isfinite(scores).all()):
            self._non_finite(scores, z_hist, ego, candidates, futures)
        return {"scores": scores, "logits": logits, "futures": futures}

    def _non_finite(self, scores: Tensor, *inputs: Tensor | None) -> None:
        names = ("z_hist", "ego", "candidates", "futures")
        bad_in = [n for n, x in zip(names, inputs) if x is not None and not bool(torch.isfinite(x).all())]
        cause = (f"its inputs are not finite ({', '.join(bad_in)})" if bad_in else
                 "its inputs are finite, so its weights are broken (e.g. values so large that they overflow)")
        n = int((~torch.isfinite(scores)).sum())
        raise NonFiniteScoresError(
            f"the {self.variant} planner{f' ({self.source})' if self.source else ''} scored {n} of "
            f"{scores.numel()} candidates non-finite (NaN/inf): {cause}; refusing to pick an action from them")

    forward = score
