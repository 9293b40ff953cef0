"""NC -- no at-fault collision, with nuPlan's collision classification as NAVSIM v2 uses it.

For every (plan, object) only the *first* contact is classified (NAVSIM appends an object touched without fault to
the plan's ignore list, and an at-fault contact already sets the score), in nuPlan's order:

1. ego stopped (speed <= 0.05 m/s)                      -> not at fault
2. object stopped (static obstacle, or <= 0.05 m/s)     -> at fault
3. object centre behind the ego (bearing > 150 deg)      -> not at fault (hit from behind)
4. the ego's front edge touches the object               -> at fault
5. otherwise a lateral hit                               -> at fault iff the ego straddles lanes or is off-road

An at-fault contact scores 0 with a vehicle and 0.5 with a static object; NC is the minimum over objects.

Against a per-plan forecast (one future per plan, see :mod:`editwm_env.forecast.base`) plan k meets the objects of
future k only; against a shared one every plan meets the same objects.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from editwm_env.forecast.base import Forecast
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

__all__ = ["CollisionResult", "contacts", "object_overlaps", "no_at_fault_collision"]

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


def object_overlaps(
    ego_xy: np.ndarray,
    ego_heading: np.ndarray,
    obj_xy: np.ndarray,
    obj_heading: np.ndarray,
    forecast: Forecast,
    cfg: MetricConfig,
    active: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`~editwm_env.metrics.geometry.overlap_triples` of K ego boxes against the forecast's objects, shared
    or per plan.

    Args:
        ego_xy: (K, N, 2) ego centres; ego_heading: (K, N) [rad], at N slots.
        obj_xy: the objects at the same slots, (N, M, 2) shared or (K, N, M, 2) per plan; obj_heading: (N, M) or
            (K, N, M). Sizes from ``forecast`` (M,).
        active: optional (N, M) bool; objects outside it are never reported.

    Returns:
        k, n, m: (Q,) indices of the overlapping (plan, slot, object) triples, in no particular order.
    """
    size = (cfg.ego_length, cfg.ego_width)
    if obj_heading.ndim == 2:
        return overlap_triples(ego_xy, ego_heading, *size, obj_xy, obj_heading, forecast.length, forecast.width,
                               active=active)
    K, N = ego_heading.shape
    M = forecast.num_objects
    if obj_heading.shape != (K, N, M):
        raise ValueError(f"a per-plan forecast needs one future per scored plan: {K} plans at {N} slots, objects "
                         f"{obj_heading.shape} (expected ({K}, {N}, {M}))")
    # every (plan, slot) becomes a slot of its own, holding that plan's objects
    act = None if active is None else np.broadcast_to(active, (K, N, M)).reshape(K * N, M)
    _, n, m = overlap_triples(ego_xy.reshape(1, K * N, 2), ego_heading.reshape(1, K * N), *size,
                              obj_xy.reshape(K * N, M, 2), obj_heading.reshape(K * N, M), forecast.length,
                              forecast.width, active=act)
    return n // N, n % N, m


def contacts(states: np.ndarray, forecast: Forecast, cfg: MetricConfig) -> np.ndarray:
    """Ego box vs every object box at the same time. ``states (K, T, 4)`` with T = 41 -> ``(K, T, M)`` bool."""
    if not forecast.per_plan:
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
    out = np.zeros(states.shape[:2] + (forecast.num_objects,), dtype=bool)
    out[object_overlaps(states[..., :2], states[..., 2], forecast.xy, forecast.heading, forecast, cfg)] = True
    return out


def no_at_fault_collision(
    states: np.ndarray, forecast: Forecast, areas: EgoAreas, cfg: MetricConfig = MetricConfig()
) -> CollisionResult:
    """NC of every plan.

    Args:
        states: (K, T, 4) simulated ego states (x, y, heading, speed), T = 41 at the forecast's times.
        forecast: the other objects' boxes at the same T times; per plan: K futures, plan k against future k.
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
    k, t, m = object_overlaps(
        states[..., :2], states[..., 2], forecast.xy, forecast.heading, forecast, cfg
    )  # every contact (plan, state, object)
    if k.size == 0:
        return CollisionResult(score, time_index, object_index, ignore_from)
    kk, tt, mm = first_per_pair(k, t, m)  # (Q,) the first contact of each touched (plan, object)
    ego = states[kk, tt]  # (Q, 4)
    obj_xy, obj_h, obj_v = forecast.objects_at(kk, tt, mm)  # (Q, 2), (Q,), (Q,)
    static = forecast.kind[mm] == STATIC

    ego_stopped = ego[:, 3] <= cfg.stopped_speed_threshold
    obj_stopped = static | (obj_v <= cfg.stopped_speed_threshold)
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
