"""NC -- no at-fault collision, with nuPlan's collision classification as NAVSIM v2 uses it.

For every (plan, object) only the *first* contact is classified (NAVSIM appends an object touched without fault to
the plan's ignore list, and an at-fault contact already sets the score), in nuPlan's order:

1. ego stopped (speed <= 0.05 m/s)                      -> not at fault
2. object stopped (static obstacle, or <= 0.05 m/s)     -> at fault
3. object centre behind the ego (bearing > 150 deg)      -> not at fault (hit from behind)
4. the ego's front edge touches the object               -> at fault
5. otherwise a lateral hit                               -> at fault iff the ego straddles lanes or is off-road

An at-fault contact scores 0 with a vehicle and 0.5 with a static object; NC is the minimum over objects.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from editwm_env.forecast import Forecast
from editwm_env.metrics.config import MetricConfig
from editwm_env.metrics.geometry import (
    EgoAreas,
    boxes_overlap,
    first_per_pair,
    first_per_row,
    overlap_triples,
    pairwise_overlaps,
    relative_bearing,
)

__all__ = ["CollisionResult", "contacts", "no_at_fault_collision"]

STATIC = 1  # Forecast.kind of a static obstacle


@dataclass(frozen=True)
class CollisionResult:
    """NC of K plans against M objects.

    score: (K,) in {0, 0.5, 1}.
    time_index: (K,) state of the first at-fault contact, -1 if none.
    object_index: (K,) object of that contact, -1 if none.
    ignore_from: (K, M) state of each object's first contact when it was *not* at fault (ignored from then on,
        TTC included); T (= never) for objects not touched or touched at fault.
    """

    score: np.ndarray
    time_index: np.ndarray
    object_index: np.ndarray
    ignore_from: np.ndarray


def contacts(states: np.ndarray, forecast: Forecast, cfg: MetricConfig) -> np.ndarray:
    """Ego box vs every object box at the same time. ``states (K, T, 4)`` with T = 41 -> ``(K, T, M)`` bool."""
    return pairwise_overlaps(
        states[..., :2],
        states[..., 2],
        cfg.ego_length,
        cfg.ego_width,
        forecast.xy,
        forecast.heading,
        forecast.length,
        forecast.width,
    )


def no_at_fault_collision(
    states: np.ndarray, forecast: Forecast, areas: EgoAreas, cfg: MetricConfig = MetricConfig()
) -> CollisionResult:
    """NC of every plan.

    Args:
        states: (K, T, 4) simulated ego states (x, y, heading, speed), T = 41 at the forecast's times.
        forecast: the other objects' boxes at the same T times.
        areas: :func:`~editwm_env.metrics.geometry.ego_areas` of the same states, fields (K, T).
        cfg: thresholds.

    Returns:
        :class:`CollisionResult`.
    """
    K, T, _ = states.shape
    M = forecast.num_objects
    score = np.ones(K)
    time_index = np.full(K, -1)
    object_index = np.full(K, -1)
    ignore_from = np.full((K, M), T)
    k, t, m = overlap_triples(
        states[..., :2],
        states[..., 2],
        cfg.ego_length,
        cfg.ego_width,
        forecast.xy,
        forecast.heading,
        forecast.length,
        forecast.width,
    )  # every contact (plan, state, object)
    if k.size == 0:
        return CollisionResult(score, time_index, object_index, ignore_from)
    kk, tt, mm = first_per_pair(k, t, m)  # (Q,) the first contact of each touched (plan, object)
    ego = states[kk, tt]  # (Q, 4)
    obj_xy = forecast.xy[tt, mm]  # (Q, 2)
    obj_h = forecast.heading[tt, mm]
    static = forecast.kind[mm] == STATIC

    ego_stopped = ego[:, 3] <= cfg.stopped_speed_threshold
    obj_stopped = static | (forecast.speed[tt, mm] <= cfg.stopped_speed_threshold)
    behind = relative_bearing(ego[:, :2], ego[:, 2], obj_xy) > cfg.behind_angle
    front_centre = ego[:, :2] + (cfg.ego_length / 2) * np.stack([np.cos(ego[:, 2]), np.sin(ego[:, 2])], axis=-1)
    front = boxes_overlap(
        obj_xy - front_centre, ego[:, 2], 0.0, cfg.ego_width / 2, obj_h, forecast.length[mm] / 2, forecast.width[mm] / 2
    )
    lateral_fault = areas.straddling[kk, tt]
    at_fault = ~ego_stopped & (obj_stopped | (~behind & (front | lateral_fault)))  # (Q,)

    value = np.where(static, cfg.static_collision_value, 0.0)
    np.minimum.at(score, kk[at_fault], value[at_fault])
    ok = ~at_fault
    ignore_from[kk[ok], mm[ok]] = tt[ok]
    if at_fault.any():
        # earliest at-fault contact per plan (ties: lowest object index)
        kf, tf, pos = first_per_row(kk[at_fault], tt[at_fault])
        time_index[kf] = tf
        object_index[kf] = mm[at_fault][pos]
    return CollisionResult(score, time_index, object_index, ignore_from)
