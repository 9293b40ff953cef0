"""The EPDMS formula: component names, the human filter, and ``multipliers x weighted mean`` in two named steps.

Every ``(..., 9)`` array of sub-scores is in the paper's order :data:`COMPONENTS`.
"""

from __future__ import annotations

import numpy as np

from editwm_env.metrics.config import MetricConfig

__all__ = [
    "COMPONENTS",
    "MULTIPLIERS",
    "WEIGHTED",
    "FILTERED",
    "INDEX",
    "multiplier_product",
    "weighted_mean",
    "epdms",
    "human_filter",
]

COMPONENTS: tuple[str, ...] = ("NC", "DAC", "DDC", "TL", "EP", "TTC", "LK", "HC", "EC")
"""The nine sub-scores, in the order used everywhere (info, datasets, scorer heads, tables)."""
MULTIPLIERS: tuple[str, ...] = ("NC", "DAC", "DDC", "TL")
"""Components that multiply the score."""
WEIGHTED: tuple[str, ...] = ("EP", "TTC", "LK", "HC", "EC")
"""Components of the weighted mean, in the order of :attr:`MetricConfig.weights`."""
FILTERED: tuple[str, ...] = ("NC", "DAC", "DDC", "TL", "TTC", "LK")
"""Components the human filter may raise to 1 (EP, HC and EC are never filtered)."""
INDEX: dict[str, int] = {name: i for i, name in enumerate(COMPONENTS)}
"""Column of each component."""

_MUL = np.array([INDEX[n] for n in MULTIPLIERS])
_WGT = np.array([INDEX[n] for n in WEIGHTED])
_FLT = np.zeros(len(COMPONENTS), dtype=bool)
_FLT[[INDEX[n] for n in FILTERED]] = True


def _check(sub: np.ndarray, name: str = "sub") -> np.ndarray:
    sub = np.asarray(sub, dtype=np.float64)
    if sub.ndim < 1 or sub.shape[-1] != len(COMPONENTS):
        raise ValueError(f"{name} must have shape (..., {len(COMPONENTS)}) in the order {COMPONENTS}, got {sub.shape}")
    return sub


def multiplier_product(sub: np.ndarray) -> np.ndarray:
    """``NC * DAC * DDC * TL``. ``sub (..., 9)`` -> ``(...)``."""
    return np.prod(_check(sub)[..., _MUL], axis=-1)


def weighted_mean(sub: np.ndarray, cfg: MetricConfig = MetricConfig()) -> np.ndarray:
    """``(5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16`` with :attr:`MetricConfig.weights`. ``(..., 9)`` -> ``(...)``."""
    w = np.asarray(cfg.weights, dtype=np.float64)  # (5,)
    return (_check(sub)[..., _WGT] @ w) / w.sum()


def epdms(sub: np.ndarray, cfg: MetricConfig = MetricConfig()) -> np.ndarray:
    """EPDMS = multiplier product x weighted mean. ``sub (..., 9)`` -> ``(...)`` in [0, 1]."""
    return multiplier_product(sub) * weighted_mean(sub, cfg)


def human_filter(sub: np.ndarray, expert: np.ndarray) -> np.ndarray:
    """NAVSIM v2's human filter: where the expert scores exactly 0 on NC, DAC, DDC, TL, TTC or LK, the candidates'
    value is set to 1 (a rule the human breaks as well is not held against the planner).

    Args:
        sub: (K, 9) candidate sub-scores (any leading shape works).
        expert: (9,) the expert's sub-scores, computed the same way.

    Returns:
        (K, 9) filtered sub-scores (a new array; never lower than ``sub``).
    """
    sub = _check(sub)
    expert = _check(expert, "expert")
    if expert.shape != (len(COMPONENTS),):
        raise ValueError(f"expert must have shape ({len(COMPONENTS)},), got {expert.shape}")
    lift = _FLT & (expert == 0.0)  # (9,)
    return np.where(lift, 1.0, sub)
