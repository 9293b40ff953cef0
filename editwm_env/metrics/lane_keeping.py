"""LK -- lane keeping (NAVSIM v2): 0 if the ego centre stays more than 0.5 m from the nearest lane centreline
for 20 consecutive states (2 s at 10 Hz). Off every lane's longitudinal range the distance is infinite, so such
states deviate too (:meth:`editwm_env.core.roadmap.RoadMap.centreline_distance`)."""

from __future__ import annotations

import numpy as np

from editwm_env.metrics.config import MetricConfig

__all__ = ["longest_deviation", "lane_keeping"]


def longest_deviation(centreline_distance: np.ndarray, cfg: MetricConfig = MetricConfig()) -> np.ndarray:
    """Longest run of consecutive deviating states.

    Args:
        centreline_distance: (K, T) centre-to-nearest-centreline distance [m], e.g.
            ``RoadMap.centreline_distance(states[..., :2])``.

    Returns:
        (K,) int.
    """
    K, T = centreline_distance.shape
    dev = centreline_distance > cfg.lane_keeping_deviation_limit  # (K, T)
    # run length ending at each state: index minus the last non-deviating index before it
    idx = np.broadcast_to(np.arange(T), (K, T))
    last_ok = np.maximum.accumulate(np.where(dev, -1, idx), axis=1)
    return (idx - last_ok).max(axis=1) if T else np.zeros(K, dtype=int)


def lane_keeping(longest: np.ndarray, cfg: MetricConfig = MetricConfig()) -> np.ndarray:
    """``longest (K,)`` from :func:`longest_deviation` -> ``(K,)`` in {0, 1}."""
    return np.where(longest >= cfg.lane_keeping_window, 0.0, 1.0)
