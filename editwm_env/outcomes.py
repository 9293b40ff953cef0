"""What actually happened in closed loop, sub-step by sub-step (as opposed to what a plan was *scored* to do).

The environment calls :func:`substep_outcomes` on the 0.1 s sub-steps of every decision; :mod:`editwm_env.wrappers`
adds the results up over an episode. World frame throughout.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from editwm_env.forecast import Forecast
from editwm_env.metrics.collision import no_at_fault_collision
from editwm_env.metrics.config import MetricConfig
from editwm_env.metrics.geometry import box_corners, ego_areas
from editwm_env.core.roadmap import RoadMap
from editwm_env.core.scene import Boxes

__all__ = ["SubstepOutcome", "substep_outcome", "substep_outcomes", "time_to_collision_ahead", "classify_collision"]


@dataclass(frozen=True)
class SubstepOutcome:
    """One realised 0.1 s sub-step."""

    offroad: bool  # some ego corner outside every lane strip
    oncoming_distance: float  # [m] driven with the centre in a lane of opposite direction
    progress: float  # [m] displacement along the local lane direction
    ttc: float  # [s] time to collision with the nearest closing vehicle ahead in the ego's corridor (inf: none)

    def as_dict(self) -> dict:
        return asdict(self)


def time_to_collision_ahead(ego: np.ndarray, boxes: Boxes, ego_length: float = 5.0, ego_width: float = 2.0) -> float:
    """Constant-velocity time to collision [s] with vehicles ahead whose box overlaps the ego's lateral corridor.

    Args:
        ego: (4,) world (x, y, heading, speed).
        boxes: other road users now.
    """
    if len(boxes) == 0:
        return float("inf")
    c, s = np.cos(ego[2]), np.sin(ego[2])
    d = boxes.xy - ego[:2]
    along = d[:, 0] * c + d[:, 1] * s  # (M,)
    lateral = -d[:, 0] * s + d[:, 1] * c
    rel_heading = boxes.heading - ego[2]
    other_along_speed = boxes.speed * np.cos(rel_heading)
    half_extent = 0.5 * (np.abs(boxes.length * np.sin(rel_heading)) + np.abs(boxes.width * np.cos(rel_heading)))
    in_corridor = np.abs(lateral) < ego_width / 2 + half_extent
    gap = along - ego_length / 2 - 0.5 * (np.abs(boxes.length * np.cos(rel_heading))
                                          + np.abs(boxes.width * np.sin(rel_heading)))
    closing = ego[3] - other_along_speed
    ok = in_corridor & (along > 0) & (closing > 1e-6)
    if not ok.any():
        return float("inf")
    return float(np.min(np.maximum(gap[ok], 0.0) / closing[ok]))


def substep_outcome(prev: np.ndarray, ego: np.ndarray, boxes: Boxes, roadmap: RoadMap,
                    ego_length: float = 5.0, ego_width: float = 2.0) -> SubstepOutcome:
    """Outcome of the sub-step that took the ego from state ``prev`` to ``ego`` (both (4,) world)."""
    return substep_outcomes(np.asarray(prev)[None], np.asarray(ego)[None], [boxes], roadmap, ego_length,
                            ego_width)[0]


def substep_outcomes(prev: np.ndarray, ego: np.ndarray, boxes: list[Boxes], roadmap: RoadMap,
                     ego_length: float = 5.0, ego_width: float = 2.0) -> list[SubstepOutcome]:
    """:func:`substep_outcome` of S sub-steps at once (the road map queried once for all): ``prev`` and ``ego``
    (S, 4) world, ``boxes`` the other road users after each sub-step."""
    prev, ego = np.asarray(prev, dtype=np.float64), np.asarray(ego, dtype=np.float64)
    corners = box_corners(ego[:, :2], ego[:, 2], ego_length, ego_width)  # (S, 4, 2)
    offroad = ~roadmap.drivable(corners).all(axis=-1)  # (S,)
    step = ego[:, :2] - prev[:, :2]
    oncoming = roadmap.opposite_direction_cover(ego[:, :2], ego[:, 2])  # (S,)
    # local lane direction: a same-direction lane under the ego, else the ego's own heading
    inside = roadmap.inside_mask(ego[:, :2])  # (lanes, S)
    headings = roadmap.lane_headings(ego[:, :2])
    same = inside & (np.cos(headings - ego[None, :, 2]) > 0)
    out = []
    for k in range(len(ego)):
        lanes = np.flatnonzero(same[:, k])
        h = float(headings[lanes[0], k]) if lanes.size else float(ego[k, 2])
        dist = float(np.hypot(step[k, 0], step[k, 1]))
        progress = float(step[k, 0] * np.cos(h) + step[k, 1] * np.sin(h))
        out.append(SubstepOutcome(bool(offroad[k]), dist if oncoming[k] else 0.0, progress,
                                  time_to_collision_ahead(ego[k], boxes[k], ego_length, ego_width)))
    return out


def classify_collision(ego: np.ndarray, boxes: Boxes, roadmap: RoadMap, cfg: MetricConfig = MetricConfig(),
                       window: float = 0.1, prev: tuple[np.ndarray, Boxes] | None = None) -> tuple[bool, int]:
    """Was a real (highway-env) collision the ego's fault? NC's rules (nuPlan's classification, and NC's contact
    rule ``cfg.contact_rule``) applied to the actual state: ego and objects are extrapolated at constant velocity
    over ``window`` [s] and the first contact is classified.

    highway-env reports a crash when two boxes overlap, or -- one sub-step later -- when its look-ahead found at
    the previous sub-step that they *will* intersect within 0.1 s (it then pushes them apart). Under the
    'highway_env' contact rule that previous state, ``prev``, is classified first, since that is where the
    simulator's own test fired.

    Args:
        ego: (4,) world state at the crash; boxes: the other road users then.
        prev: optional (ego state (4,), boxes) one sub-step (0.1 s) before the crash.

    Returns:
        (at_fault, index of the object in ``boxes``; -1 when no contact is found, which counts as at fault).
    """
    looks = [(ego, boxes)]
    if prev is not None and cfg.contact_rule == "highway_env":
        looks.insert(0, prev)
    for state, objects in looks:
        found = _first_contact(np.asarray(state, dtype=np.float64), objects, roadmap, cfg, window)
        if found is not None:
            return found
    return True, -1


def _first_contact(ego: np.ndarray, boxes: Boxes, roadmap: RoadMap, cfg: MetricConfig,
                   window: float) -> tuple[bool, int] | None:
    """(at_fault, object) of the first contact within ``window`` [s] of ``ego (4,)`` at constant velocity, or None."""
    if len(boxes) == 0:
        return None
    T = 41
    tau = np.linspace(0.0, window, T)  # (T,)
    ego_dir = np.array([np.cos(ego[2]), np.sin(ego[2])])
    states = np.empty((1, T, 4))
    states[0, :, :2] = ego[:2] + tau[:, None] * ego[3] * ego_dir
    states[0, :, 2], states[0, :, 3] = ego[2], ego[3]
    obj_dir = np.stack([np.cos(boxes.heading), np.sin(boxes.heading)], axis=-1)  # (M, 2)
    xy = boxes.xy[None] + tau[:, None, None] * (boxes.speed[:, None] * obj_dir)[None]  # (T, M, 2)
    forecast = Forecast(xy=xy, heading=np.repeat(boxes.heading[None], T, 0), speed=np.repeat(boxes.speed[None], T, 0),
                        length=boxes.length, width=boxes.width, kind=boxes.kind, expert_states=states[0])
    corners = box_corners(states[..., :2], states[..., 2], cfg.ego_length, cfg.ego_width)  # (1, T, 4, 2)
    result = no_at_fault_collision(states, forecast, ego_areas(corners, roadmap), cfg)
    if result.object_index[0] >= 0:
        return True, int(result.object_index[0])
    touched = np.flatnonzero(result.ignore_from[0] < T)
    if touched.size:  # a contact, not at fault (stopped ego, hit from behind, lateral hit inside the lane)
        return False, int(touched[0])
    return None
