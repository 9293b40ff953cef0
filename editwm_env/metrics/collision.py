"""NC -- no at-fault collision, with nuPlan's collision classification as NAVSIM v2 uses it.

For every (plan, object) only the *first* contact is classified (NAVSIM appends an object touched without fault to
the plan's ignore list, and an at-fault contact already sets the score), in nuPlan's order:

1. ego stopped (speed <= 0.05 m/s)                      -> not at fault
2. object stopped (static obstacle, or <= 0.05 m/s)     -> at fault
3. object centre behind the ego (bearing > 150 deg)      -> not at fault (hit from behind)
4. the ego's front edge touches the object               -> at fault
5. otherwise a lateral hit                               -> at fault iff the ego straddles lanes or is off-road

An at-fault contact scores 0 with a vehicle and 0.5 with a static object; NC is the minimum over objects.

What counts as a contact is :attr:`MetricConfig.contact_rule`: ``"overlap"``, the boxes overlap at a 10 Hz state
(NAVSIM), or ``"highway_env"``, the simulator's own crash rule -- at a state, the boxes *will* intersect within the
next 0.1 s at constant velocity (``RoadObject.handle_collisions`` / ``utils.are_polygons_intersecting``, see
:func:`~editwm_env.metrics.geometry.boxes_overlap`), which also holds wherever they overlap. Under the second rule a
plan with NC = 1 is one highway-env would not call a crash against the forecast; the front-edge test of rule 4 is
swept the same way.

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
    relative_bearing,
)

__all__ = ["CollisionResult", "contacts", "contact_sweeps", "object_overlaps", "no_at_fault_collision"]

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
    ego_sweep: np.ndarray | None = None,
    obj_sweep: np.ndarray | None = None,
    obj_slot: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`~editwm_env.metrics.geometry.overlap_triples` of K ego boxes against the forecast's objects, shared
    or per plan.

    Args:
        ego_xy: (K, N, 2) ego centres; ego_heading: (K, N) [rad], at N slots.
        obj_xy: the objects, (N', M, 2) shared or (K, N', M, 2) per plan; obj_heading: (N', M) or (K, N', M). Sizes
            from ``forecast`` (M,). N' = N, or with ``obj_slot (N,)`` slot n meets the objects' row obj_slot[n].
        active: optional (N, M) bool; objects outside it are never reported.
        ego_sweep, obj_sweep: optional displacements over highway-env's look-ahead, laid out like ``ego_xy`` and
            ``obj_xy`` (:func:`contact_sweeps`): then a triple is a contact under highway-env's crash rule.

    Returns:
        k, n, m: (Q,) indices of the overlapping (plan, slot, object) triples.
    """
    return overlap_triples(ego_xy, ego_heading, cfg.ego_length, cfg.ego_width, obj_xy, obj_heading,
                           forecast.length, forecast.width, active=active, ego_sweep=ego_sweep, obj_sweep=obj_sweep,
                           obj_slot=obj_slot)


def contact_sweeps(states: np.ndarray, forecast: Forecast, cfg: MetricConfig) -> tuple:
    """The displacements of highway-env's crash look-ahead when ``cfg.contact_rule == "highway_env"``, else
    ``(None, None)``: every box moved at its velocity (speed along heading, as highway-env's ``velocity``) for
    one sub-step ``cfg.dt`` = 0.1 s (the ``dt`` of highway-env's ``Road.step``).

    Args:
        states: (K, T, 4) ego states; forecast: objects at the same T states, shared or per plan.

    Returns:
        ego (K, T, 2) and objects (T, M, 2) -- or (K, T, M, 2) per plan -- displacements [m].
    """
    if cfg.contact_rule != "highway_env":
        return None, None
    ego = (cfg.dt * states[..., 3])[..., None] * np.stack([np.cos(states[..., 2]), np.sin(states[..., 2])], -1)
    obj = (cfg.dt * forecast.speed)[..., None] * np.stack([np.cos(forecast.heading), np.sin(forecast.heading)], -1)
    return ego, obj


def contacts(states: np.ndarray, forecast: Forecast, cfg: MetricConfig) -> np.ndarray:
    """Contacts of every plan with every object under ``cfg.contact_rule``, before any classification.
    ``states (K, T, 4)`` with T = 41 -> ``(K, T, M)`` bool."""
    out = np.zeros(states.shape[:2] + (forecast.num_objects,), dtype=bool)
    out[object_overlaps(states[..., :2], states[..., 2], forecast.xy, forecast.heading, forecast, cfg,
                        None, *contact_sweeps(states, forecast, cfg))] = True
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
    ego_sweep, obj_sweep = contact_sweeps(states, forecast, cfg)
    k, t, m = object_overlaps(
        states[..., :2], states[..., 2], forecast.xy, forecast.heading, forecast, cfg, None, ego_sweep, obj_sweep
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
    sweep = None  # the front edge's displacement relative to the object's over the look-ahead (highway-env rule)
    if ego_sweep is not None:
        sweep = ego_sweep[kk, tt] - (cfg.dt * obj_v)[:, None] * np.stack([np.cos(obj_h), np.sin(obj_h)], axis=-1)
    front = boxes_overlap(
        obj_xy - front_centre, ego[:, 2], 0.0, cfg.ego_width / 2, obj_h, forecast.length[mm] / 2,
        forecast.width[mm] / 2, sweep=sweep,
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
