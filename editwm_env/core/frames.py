"""Coordinate frames: the one place where highway-env's world frame meets the NAVSIM-style ego frame.

Frames
------
* **world** -- highway-env's frame. x along the road, y to the driver's *right* as rendered (screen y points
  down), heading measured from +x towards +y, i.e. clockwise as seen on screen. Vehicle positions, lanes and the
  simulation live here, and so do all metric computations (they only need distances and relative angles).
* **ego** -- NAVSIM's frame at the current decision: origin at the ego centre, x forward, y to the *left*,
  heading counter-clockwise. Candidates, plans and the observation live here.

The ego frame is the world frame mirrored (y -> -y, heading -> -heading) and then moved to the ego pose. The
mirror is applied in :func:`world_to_ego` / :func:`ego_to_world` and nowhere else.

All functions are vectorised over leading dimensions: ``xy`` is ``(..., 2)`` and ``heading`` ``(...)``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["wrap_angle", "world_to_ego", "ego_to_world", "pose_world_to_ego", "pose_ego_to_world"]


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-pi, pi). Shape preserved."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def world_to_ego(
    xy: np.ndarray, heading: np.ndarray | float, ego_xy: np.ndarray, ego_heading: float
) -> tuple[np.ndarray, np.ndarray]:
    """World poses -> ego-frame poses.

    Args:
        xy: (..., 2) world positions [m].
        heading: (...) world headings [rad] (clockwise on screen).
        ego_xy: (2,) ego centre in the world frame [m].
        ego_heading: ego world heading [rad].

    Returns:
        (..., 2) ego-frame positions [m] (x forward, y left) and (...) ego-frame headings [rad] (CCW), wrapped.
    """
    d = np.asarray(xy, dtype=np.float64) - np.asarray(ego_xy, dtype=np.float64)
    c, s = np.cos(ego_heading), np.sin(ego_heading)
    # rotate into the ego's heading (world frame), then mirror y
    fwd = c * d[..., 0] + s * d[..., 1]
    right = -s * d[..., 0] + c * d[..., 1]
    out = np.stack([fwd, -right], axis=-1)
    return out, wrap_angle(-(np.asarray(heading, dtype=np.float64) - ego_heading))


def ego_to_world(
    xy: np.ndarray, heading: np.ndarray | float, ego_xy: np.ndarray, ego_heading: float
) -> tuple[np.ndarray, np.ndarray]:
    """Ego-frame poses -> world poses. Inverse of :func:`world_to_ego`; same shapes."""
    p = np.asarray(xy, dtype=np.float64)
    fwd, right = p[..., 0], -p[..., 1]
    c, s = np.cos(ego_heading), np.sin(ego_heading)
    wx = ego_xy[0] + c * fwd - s * right
    wy = ego_xy[1] + s * fwd + c * right
    return np.stack([wx, wy], axis=-1), wrap_angle(ego_heading - np.asarray(heading, dtype=np.float64))


def pose_world_to_ego(poses: np.ndarray, ego_xy: np.ndarray, ego_heading: float) -> np.ndarray:
    """(..., 3) world poses (x, y, heading) -> (..., 3) ego-frame poses."""
    xy, h = world_to_ego(poses[..., :2], poses[..., 2], ego_xy, ego_heading)
    return np.concatenate([xy, h[..., None]], axis=-1)


def pose_ego_to_world(poses: np.ndarray, ego_xy: np.ndarray, ego_heading: float) -> np.ndarray:
    """(..., 3) ego-frame poses (x, y, heading) -> (..., 3) world poses."""
    xy, h = ego_to_world(poses[..., :2], poses[..., 2], ego_xy, ego_heading)
    return np.concatenate([xy, h[..., None]], axis=-1)
