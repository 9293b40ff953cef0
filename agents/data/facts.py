"""Traffic facts: what a planner needs to know about the other vehicles at one instant, read from the simulator.

Per view (front / left / right / rear): whether a vehicle's centre lies within the view's horizontal field of view
and ``max_range`` metres of the ego (``<view>_present``), the distance to the nearest such vehicle
(``<view>_distance``, centre to centre) and its closing speed (``<view>_closing``, > 0 when approaching); front
view, the ego's own lane (``|y| <`` half a lane width): the bumper gap to the nearest vehicle ahead within range
(``ahead_gap``) and its closing speed (``ahead_closing``), rear view the same behind (``behind_gap``,
``behind_closing``); front view, **lane occupancy**: a vehicle ahead within 40 m in the left / ego / right lane band
(``occupied_left``, ``occupied_ego``, ``occupied_right``). Ego frame, vehicles only (obstacles excluded).

Two users: :mod:`agents.train.probe` (linear probes from frozen tokens to these facts on held-out frames) and the
collection's ``--facts`` (:mod:`agents.data.episode`: every frame's facts, the targets of the encoder's auxiliary
fact objective, ``agents.train.encoder --fact-weight``). docs/DESIGN.md, "Encoder".
"""

from __future__ import annotations

import numpy as np

__all__ = ["VIEWS", "FACTS", "FACT_NAMES", "FACT_RANGE", "SINGLE_FRAME_FACTS", "traffic_facts", "world_facts",
           "fact_vector"]

FACT_RANGE = 60.0  # [m] default range: a vehicle farther than this counts as absent

VIEWS = ("front", "left", "right", "rear")
LANE_WIDTH = 4.0  # [m] highway-env's StraightLane.DEFAULT_WIDTH: the lane bands of the ego-lane facts
OCCUPANCY_RANGE = 40.0  # [m] ahead, for the lane-occupancy facts
DEFAULT_FOV_DEG = (90.0, 90.0, 90.0, 90.0)  # each view's horizontal field of view at the default camera config
VIEW_AXES = np.radians([0.0, 90.0, -90.0, 180.0])  # ego-frame yaw of each view, as editwm_env.render.cameras

# fact -> (view whose tokens it is probed from, kind: "value" (R^2) or "binary" (ROC AUC))
FACTS: dict[str, tuple[str, str]] = {
    "ahead_gap": ("front", "value"), "ahead_closing": ("front", "value"),
    "occupied_left": ("front", "binary"), "occupied_ego": ("front", "binary"), "occupied_right": ("front", "binary"),
    "behind_gap": ("rear", "value"), "behind_closing": ("rear", "value"),
    **{f"{v}_{what}": (v, kind) for v in VIEWS
       for what, kind in (("present", "binary"), ("distance", "value"), ("closing", "value"))},
}
FACT_NAMES = tuple(FACTS)  # the column order of a collection's ``facts`` array
SINGLE_FRAME_FACTS = tuple(f for f in FACTS if not f.endswith("_closing"))  # one frame shows no closing speed


def traffic_facts(ego: np.ndarray, ego_length: float, boxes, max_range: float = FACT_RANGE,
                  fov_deg: tuple[float, ...] = DEFAULT_FOV_DEG) -> dict[str, float]:
    """The traffic facts of one instant (see the module docstring; NaN where a value fact does not exist).

    Args:
        ego: (4,) ego world state (x, y, heading, speed).
        ego_length: the ego's length [m] (for bumper gaps).
        boxes: the other road users (:class:`editwm_env.core.scene.Boxes`, world frame); only ``kind == 0``
            (vehicles) count.
        max_range: [m] beyond this a vehicle is absent.
        fov_deg: each view's horizontal field of view [deg] (editwm_env.render.cameras.view_fov_deg): a view's
            facts count the vehicles whose centre lies within it.
    """
    from editwm_env.core.frames import world_to_ego

    keep = np.asarray(boxes.kind) == 0
    xy, rel_heading = world_to_ego(boxes.xy[keep], boxes.heading[keep], ego[:2], float(ego[2]))
    length = boxes.length[keep]
    # velocities in the ego frame (x forward, y left); the ego moves at (speed, 0)
    vel = boxes.speed[keep, None] * np.stack([np.cos(rel_heading), np.sin(rel_heading)], -1)
    rel_vel = vel - np.array([ego[3], 0.0])
    dist = np.hypot(xy[:, 0], xy[:, 1])
    closing = -(xy * rel_vel).sum(-1) / np.maximum(dist, 1e-9)  # > 0: approaching
    nan = float("nan")
    facts: dict[str, float] = {}
    bearing = np.arctan2(xy[:, 1], xy[:, 0])
    for view, axis, fov in zip(VIEWS, VIEW_AXES, fov_deg):
        off = np.abs((bearing - axis + np.pi) % (2 * np.pi) - np.pi)
        seen = (off <= np.radians(fov) / 2) & (dist <= max_range)
        facts[f"{view}_present"] = float(seen.any())
        k = np.flatnonzero(seen)
        j = k[np.argmin(dist[k])] if len(k) else None
        facts[f"{view}_distance"] = float(dist[j]) if j is not None else nan
        facts[f"{view}_closing"] = float(closing[j]) if j is not None else nan
    half = LANE_WIDTH / 2
    in_lane = np.abs(xy[:, 1]) < half
    gap = np.abs(xy[:, 0]) - (length + ego_length) / 2  # bumper to bumper along the ego's heading
    for name, side in (("ahead", 1.0), ("behind", -1.0)):
        k = np.flatnonzero(in_lane & (side * xy[:, 0] > 0) & (gap <= max_range))
        j = k[np.argmin(gap[k])] if len(k) else None
        facts[f"{name}_gap"] = float(gap[j]) if j is not None else nan
        # ahead: ego speed minus the leader's; behind: the follower's minus the ego's (> 0: the gap shrinks)
        facts[f"{name}_closing"] = float(-side * rel_vel[j, 0]) if j is not None else nan
    ahead = (xy[:, 0] > 0) & (gap <= OCCUPANCY_RANGE)
    facts["occupied_ego"] = float((ahead & in_lane).any())
    facts["occupied_left"] = float((ahead & (xy[:, 1] >= half) & (xy[:, 1] < 3 * half)).any())
    facts["occupied_right"] = float((ahead & (xy[:, 1] <= -half) & (xy[:, 1] > -3 * half)).any())
    return facts


def world_facts(world, fov_deg: tuple[float, ...], max_range: float = FACT_RANGE) -> dict[str, float]:
    """:func:`traffic_facts` of a highway-env world's ego at this instant (``fov_deg``: the rig's views,
    editwm_env.render.cameras.view_fov_deg)."""
    from editwm_env.core.scene import boxes_from_road, ego_state_of

    ego = world.vehicle
    return traffic_facts(ego_state_of(ego), float(ego.LENGTH), boxes_from_road(world.road, exclude=ego),
                         max_range, fov_deg)


def fact_vector(facts: dict[str, float]) -> np.ndarray:
    """float32 (len(FACT_NAMES),) in :data:`FACT_NAMES` order (NaN where a value fact does not exist)."""
    return np.array([facts[f] for f in FACT_NAMES], np.float32)
