"""DDC -- driving direction compliance (NAVSIM v2).

The ego centre is *oncoming* where it lies in a lane whose direction is opposed to the ego heading
(:meth:`editwm_env.core.roadmap.RoadMap.opposite_direction_cover`); on highway-env's two-way road that is the oncoming
lane even where a same-direction overtaking lane overlaps it. The distance driven by the centre while oncoming is
summed over every window of 1 s (10 displacement increments); the worst window decides: < 2 m -> 1,
< 6 m -> 0.5, else 0.
"""

from __future__ import annotations

import numpy as np

from editwm_env.metrics.config import MetricConfig
from editwm_env.core.roadmap import RoadMap

__all__ = ["oncoming_distance", "driving_direction_compliance"]


def oncoming_distance(
    states: np.ndarray,
    oncoming: np.ndarray | None = None,
    roadmap: RoadMap | None = None,
    cfg: MetricConfig = MetricConfig(),
) -> np.ndarray:
    """Largest distance driven in the oncoming region within any ``cfg.ddc_window``.

    Args:
        states: (K, T, 4) ego states at ``cfg.dt``.
        oncoming: (K, T) bool, the centre is in the oncoming region (see
            :func:`editwm_env.metrics.geometry.centre_on_map`); if None it is asked of ``roadmap``.

    Returns:
        (K,) distance [m].
    """
    K, T, _ = states.shape
    if oncoming is None:
        if roadmap is None:
            raise ValueError("oncoming_distance needs either the oncoming mask or the roadmap")
        oncoming = roadmap.opposite_direction_cover(states[..., :2], states[..., 2])  # (K, T)
    step = np.hypot(*np.moveaxis(np.diff(states[..., :2], axis=1), -1, 0))  # (K, T-1) [m]
    step = np.where(oncoming[:, 1:], step, 0.0)  # increment i -> i+1 counts when the centre ends oncoming
    w = min(cfg.ddc_window_steps, T - 1)
    if w < 1:
        return np.zeros(K)
    cum = np.concatenate([np.zeros((K, 1)), np.cumsum(step, axis=1)], axis=1)  # (K, T)
    return np.max(cum[:, w:] - cum[:, :-w], axis=1)


def driving_direction_compliance(distance: np.ndarray, cfg: MetricConfig = MetricConfig()) -> np.ndarray:
    """``distance (K,)`` from :func:`oncoming_distance` -> ``(K,)`` in {0, 0.5, 1}."""
    return np.where(
        distance < cfg.ddc_compliance_threshold, 1.0, np.where(distance < cfg.ddc_violation_threshold, 0.5, 0.0)
    )
