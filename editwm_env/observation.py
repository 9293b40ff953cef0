"""Observation types of the EditWM environment, highway-env style (``config={"observation": {"type": ...}}``).

* ``"cameras"`` (default): ``{"cameras", "ego", "candidates"}`` -- the four camera views with history, the ego
  vector and the 96 candidate plans. With ``render_cameras=False`` the ``cameras`` key is not in the space at all
  (no black frames).
* ``"kinematics"``: ``{"vehicles", "ego", "candidates"}`` -- a table of the nearest road users in the ego frame
  instead of the cameras (what an RL policy can learn from cheaply; nothing is rendered).

Every array here is in NAVSIM's ego frame at the decision (x forward, y left, heading counter-clockwise), SI units.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from editwm_env.core.frames import world_to_ego
from editwm_env.core.scene import Boxes

__all__ = ["KINEMATICS_FIELDS", "OBSERVATION_TYPES", "observation_space", "kinematics_table", "has_cameras"]

OBSERVATION_TYPES = ("cameras", "kinematics")

KINEMATICS_FIELDS = (
    "presence",  # 1 for a real row, 0 for padding (every other field is 0 there)
    "x",  # [m] forward of the ego centre
    "y",  # [m] left of the ego centre
    "vx",  # [m/s] velocity, ego frame (absolute, not relative to the ego)
    "vy",  # [m/s]
    "cos_h",  # heading relative to the ego's (counter-clockwise), as cos and sin (no wrap-around jump)
    "sin_h",
    "length",  # [m]
    "width",  # [m]
    "obstacle",  # 1 for a static obstacle (the end of a merge ramp), 0 for a vehicle
)


def has_cameras(obs_type: str, render_cameras: bool) -> bool:
    """Whether the observation space holds ``cameras``: only the 'cameras' type with the cameras rendered."""
    return obs_type == "cameras" and bool(render_cameras)


def observation_space(obs_type: str, render_cameras: bool, camera_shape: tuple[int, ...], ego_size: int,
                      candidates_shape: tuple[int, ...], vehicles_count: int) -> spaces.Dict:
    """The Dict space of an observation type.

    Args:
        obs_type: one of :data:`OBSERVATION_TYPES`.
        render_cameras: False drops ``cameras`` from a 'cameras' space.
        camera_shape: (L, V, H, W, 3) uint8 camera history.
        ego_size: length of the ego vector (8).
        candidates_shape: (K, 8, 3) candidate plans.
        vehicles_count: N rows of the kinematics table.
    """
    if obs_type not in OBSERVATION_TYPES:
        raise ValueError(f"observation.type must be one of {OBSERVATION_TYPES}, got {obs_type!r}")
    d: dict[str, spaces.Space] = {}
    if has_cameras(obs_type, render_cameras):
        d["cameras"] = spaces.Box(0, 255, tuple(camera_shape), np.uint8)
    if obs_type == "kinematics":
        d["vehicles"] = spaces.Box(-np.inf, np.inf, (vehicles_count, len(KINEMATICS_FIELDS)), np.float32)
    d["ego"] = spaces.Box(-np.inf, np.inf, (ego_size,), np.float32)
    d["candidates"] = spaces.Box(-np.inf, np.inf, tuple(candidates_shape), np.float32)
    return spaces.Dict(d)


def kinematics_table(boxes: Boxes, ego_state: np.ndarray, count: int) -> np.ndarray:
    """The ``count`` road users nearest to the ego (centre distance; ties keep the road's order), ego frame.

    Args:
        boxes: M road users (not the ego), highway-env world frame.
        ego_state: (4,) ego world state (x, y, heading, speed).
        count: N rows; fewer users are padded with zero rows (presence 0).

    Returns:
        (N, len(KINEMATICS_FIELDS)) float32, nearest first.
    """
    out = np.zeros((count, len(KINEMATICS_FIELDS)), np.float32)
    if len(boxes) == 0 or count == 0:
        return out
    ego_xy, ego_h = np.asarray(ego_state[:2], np.float64), float(ego_state[2])
    order = np.argsort(np.linalg.norm(boxes.xy - ego_xy, axis=1), kind="stable")[:count]
    xy, h = world_to_ego(boxes.xy[order], boxes.heading[order], ego_xy, ego_h)  # (n, 2), (n,)
    vel_world = boxes.speed[order, None] * np.stack([np.cos(boxes.heading[order]), np.sin(boxes.heading[order])], 1)
    vel, _ = world_to_ego(ego_xy + vel_world, 0.0, ego_xy, ego_h)  # rotation (and mirror) only  (n, 2)
    n = len(order)
    out[:n] = np.column_stack([np.ones(n), xy, vel, np.cos(h), np.sin(h), boxes.length[order], boxes.width[order],
                               (boxes.kind[order] == 1).astype(np.float64)])
    return out
