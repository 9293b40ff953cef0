"""EP -- ego progress (NAVSIM v2), measured along the ego's current lane (along its route where it has one).

Raw progress is the gain of the lane's longitudinal coordinate from the first to the last state (highway-env's
``local_coordinates``, which extends a lane's centreline beyond its ends), clipped at 0. It is normalised by the
best raw progress among the rows that may set it (the candidates and the expert) whose multiplier product is
non-zero, and clipped to [0, 1]; if that best is at most 5 m, every EP is 1.
"""

from __future__ import annotations

import numpy as np

from editwm_env.core.frames import wrap_angle
from editwm_env.metrics.config import MetricConfig
from editwm_env.core.roadmap import LaneGeometry, RoadMap
from editwm_env.core.route import RoutePath

__all__ = ["progress_lane", "raw_progress", "ego_progress"]


def progress_lane(roadmap: RoadMap, ego_state: np.ndarray) -> LaneGeometry | RoutePath:
    """The lane progress is measured along: among lanes of the ego's direction (within 90 deg of its heading),
    the one whose strip holds the ego centre with the smallest lateral offset; if none holds it, the one
    nearest to it (lateral offset plus the longitudinal distance outside the lane's range).

    Where the map carries the ego's route (``roadmap.route_path``, the junction scenarios), progress is measured
    along the route instead: its chained frame (:class:`editwm_env.core.route.RoutePath`) has the lane interface.

    Args:
        ego_state: (4,) world state (x, y, heading, speed).
    """
    if roadmap.route_path is not None:
        return roadmap.route_path
    xy = np.asarray(ego_state[:2], dtype=np.float64)
    s, r = roadmap.local_all(xy)  # (L,), (L,)
    length = np.array([lane.length for lane in roadmap.lanes])
    width = np.array([lane.width for lane in roadmap.lanes])
    heading = np.array([lane.heading_at(s[i]) for i, lane in enumerate(roadmap.lanes)])
    same_way = np.abs(wrap_angle(heading - ego_state[2])) < np.pi / 2
    outside = np.maximum(0.0, -s) + np.maximum(0.0, s - length)  # [m] beyond the lane's range
    cost = np.abs(r) + outside + np.where(same_way, 0.0, 1e6) + np.where(np.abs(r) <= width / 2, 0.0, 1e3)
    return roadmap.lanes[int(np.argmin(cost))]


def raw_progress(states: np.ndarray, lane: LaneGeometry) -> np.ndarray:
    """Longitudinal gain along ``lane`` from the first to the last state, clipped at 0.

    Args:
        states: (K, T, 4) ego states.

    Returns:
        (K,) progress [m].
    """
    s, _ = lane.local_coordinates(states[:, [0, -1], :2])  # (K, 2)
    return np.maximum(s[:, 1] - s[:, 0], 0.0)


def ego_progress(
    progress: np.ndarray, admissible: np.ndarray, cfg: MetricConfig = MetricConfig()
) -> tuple[np.ndarray, float]:
    """Normalised progress.

    Args:
        progress: (R,) raw progress of every row to score [m].
        admissible: (R,) bool, rows allowed to set the normaliser (candidates and expert with a non-zero
            multiplier product; extra rows are scored but never set it).

    Returns:
        (R,) EP in [0, 1], and the normaliser [m] (0 when no row is admissible).
    """
    best = float(progress[admissible].max()) if admissible.any() else 0.0
    if best <= cfg.progress_distance_threshold:
        return np.ones_like(progress, dtype=np.float64), best
    return np.clip(progress / best, 0.0, 1.0), best
