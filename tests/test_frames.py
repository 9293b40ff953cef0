"""editwm_env.core.frames: the one place where highway-env's world frame (y to the driver's right, heading clockwise
on screen) meets the NAVSIM ego frame (x forward, y left, heading counter-clockwise)."""

from __future__ import annotations

import numpy as np
import pytest

from editwm_env.core.frames import ego_to_world, pose_ego_to_world, pose_world_to_ego, world_to_ego, wrap_angle


def world_forward_left(heading: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors of the driver's forward and left directions in highway-env's world frame.

    Forward is (cos h, sin h); the driver's right is forward turned towards +y (clockwise on screen), i.e.
    (-sin h, cos h); the left is its opposite.
    """
    return np.array([np.cos(heading), np.sin(heading)]), np.array([np.sin(heading), -np.cos(heading)])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_round_trip_random(seed):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-500, 500, (5, 7, 2))
    heading = rng.uniform(-np.pi, np.pi, (5, 7))
    ego_xy = rng.uniform(-1000, 1000, 2)
    ego_h = float(rng.uniform(-4, 4))  # deliberately outside [-pi, pi)
    exy, eh = world_to_ego(xy, heading, ego_xy, ego_h)
    assert exy.shape == (5, 7, 2) and eh.shape == (5, 7)
    wxy, wh = ego_to_world(exy, eh, ego_xy, ego_h)
    np.testing.assert_allclose(wxy, xy, atol=1e-9, rtol=0)
    np.testing.assert_allclose(wrap_angle(wh - heading), 0.0, atol=1e-9)
    # and the other way round, through the pose helpers
    poses_ego = np.concatenate([rng.uniform(-50, 50, (11, 2)), rng.uniform(-3, 3, (11, 1))], axis=1)
    back = pose_world_to_ego(pose_ego_to_world(poses_ego, ego_xy, ego_h), ego_xy, ego_h)
    np.testing.assert_allclose(back[:, :2], poses_ego[:, :2], atol=1e-9, rtol=0)
    np.testing.assert_allclose(wrap_angle(back[:, 2] - poses_ego[:, 2]), 0.0, atol=1e-9)


def test_mirror_left_is_positive_y_at_heading_zero():
    # heading 0: the driver's left is *smaller* world y (highway-env draws +y downwards, to the driver's right)
    ego_xy = np.array([200.0, 4.0])
    left_point = np.array([203.0, 2.0])  # 3 m ahead, 2 m to the driver's left
    right_point = np.array([203.0, 6.0])
    (lx, ly), _ = world_to_ego(left_point, 0.0, ego_xy, 0.0)
    (rx, ry), _ = world_to_ego(right_point, 0.0, ego_xy, 0.0)
    assert (lx, ly) == pytest.approx((3.0, 2.0), abs=1e-12)
    assert (rx, ry) == pytest.approx((3.0, -2.0), abs=1e-12)


@pytest.mark.parametrize("ego_h", [0.0, 0.3, -1.2, np.pi / 2, 2.8, -np.pi])
def test_forward_and_left_at_any_heading(ego_h):
    ego_xy = np.array([-12.0, 33.0])
    fwd, left = world_forward_left(ego_h)
    point = ego_xy + 7.0 * fwd + 1.5 * left
    xy, _ = world_to_ego(point, 0.0, ego_xy, ego_h)
    assert xy == pytest.approx([7.0, 1.5], abs=1e-12)
    # and back: ego (7, 1.5) lands on that world point
    wxy, _ = ego_to_world(np.array([7.0, 1.5]), 0.0, ego_xy, ego_h)
    assert wxy == pytest.approx(point, abs=1e-12)


@pytest.mark.parametrize("ego_h", [0.0, 0.7, -2.0])
def test_headings_are_mirrored(ego_h):
    # a world heading 0.1 rad clockwise of the ego's (on screen) is 0.1 rad to the right: -0.1 in the ego frame
    _, h = world_to_ego(np.zeros(2), ego_h + 0.1, np.zeros(2), ego_h)
    assert float(h) == pytest.approx(-0.1, abs=1e-12)
    _, h = world_to_ego(np.zeros(2), ego_h - 0.25, np.zeros(2), ego_h)
    assert float(h) == pytest.approx(0.25, abs=1e-12)
    # ego heading +0.1 (CCW, turning left) is world heading ego_h - 0.1
    _, wh = ego_to_world(np.zeros(2), 0.1, np.zeros(2), ego_h)
    assert float(wrap_angle(wh - (ego_h - 0.1))) == pytest.approx(0.0, abs=1e-12)


def test_heading_of_a_left_turning_path_is_positive():
    # consistency of positions and headings: a path bending to the driver's left has increasing ego y and a
    # positive ego heading (CCW); in the world it bends to smaller y with a negative (anticlockwise) heading
    t = np.linspace(0.0, 1.0, 6)
    world_xy = np.stack([200.0 + 10.0 * t, 4.0 - 2.0 * t**2], axis=-1)
    world_h = np.arctan2(np.gradient(world_xy[:, 1]), np.gradient(world_xy[:, 0]))
    assert np.all(world_h[1:] < 0)
    xy, h = world_to_ego(world_xy, world_h, np.array([200.0, 4.0]), 0.0)
    assert np.all(np.diff(xy[:, 1]) > 0)
    assert np.all(h[1:] > 0)


def test_wrap_angle_range():
    a = np.array([-3 * np.pi, -np.pi, -0.5, 0.0, np.pi - 1e-9, np.pi, 7.0, 100.0])
    w = wrap_angle(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-9)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-9)
    assert float(wrap_angle(np.pi)) == pytest.approx(-np.pi)
