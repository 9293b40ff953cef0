"""Geometry under the metrics: box overlap against a corner-projection reference, lane queries against RoadMap,
Savitzky-Golay matrices against point-by-point polynomial fits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from metrics_reference import convex_overlap, savgol_reference, straight_network, straight_states, two_way_network

from editwm_env.metrics import MetricConfig
from editwm_env.metrics.comfort import comfort_signals, savgol_matrix
from editwm_env.metrics.geometry import (
    box_corners,
    boxes_overlap,
    centre_on_map,
    ego_areas,
    lane_frames,
    lanes_near,
    overlap_triples,
    pairwise_overlaps,
)
from editwm_env.core.roadmap import RoadMap

box = st.tuples(st.floats(-6, 6), st.floats(-6, 6), st.floats(-math.pi, math.pi), st.floats(0.5, 6), st.floats(0.5, 3))


@settings(max_examples=300, deadline=None)
@given(box, box)
def test_boxes_overlap_matches_the_corner_projection_reference(a, b):
    (xa, ya, ha, la, wa), (xb, yb, hb, lb, wb) = a, b
    got = bool(boxes_overlap(np.array([xb - xa, yb - ya]), ha, la / 2, wa / 2, hb, lb / 2, wb / 2))
    pa = [tuple(p) for p in box_corners(np.array([xa, ya]), ha, la, wa)]
    pb = [tuple(p) for p in box_corners(np.array([xb, yb]), hb, lb, wb)]
    assert got == convex_overlap(pa, pb)


def test_boxes_overlap_known_cases():
    d = lambda x, y: np.array([x, y])  # noqa: E731
    assert boxes_overlap(d(4.9, 0), 0.0, 2.5, 1.0, 0.0, 2.5, 1.0)  # 0.1 m bumper overlap
    assert not boxes_overlap(d(5.1, 0), 0.0, 2.5, 1.0, 0.0, 2.5, 1.0)
    assert boxes_overlap(d(5.0, 0), 0.0, 2.5, 1.0, 0.0, 2.5, 1.0)  # touching counts
    assert not boxes_overlap(d(3.6, 3.6), 0.0, 2.5, 1.0, math.pi / 4, 2.5, 1.0)
    # a segment (half length 0): the ego's front edge (at x = 2.5) against a box centred at x = 4
    assert boxes_overlap(d(1.5, 0), 0.0, 0.0, 1.0, 0.0, 1.6, 1.0)
    assert not boxes_overlap(d(1.5, 0), 0.0, 0.0, 1.0, 0.0, 1.4, 1.0)


def test_pairwise_overlaps_matches_a_dense_test():
    rng = np.random.default_rng(1)
    K, N, M = 7, 11, 9
    ego_xy = rng.uniform(0, 30, (K, N, 2))
    ego_h = rng.uniform(-np.pi, np.pi, (K, N))
    obj_xy = rng.uniform(0, 30, (N, M, 2))
    obj_h = rng.uniform(-np.pi, np.pi, (N, M))
    length, width = rng.uniform(1, 6, M), rng.uniform(1, 3, M)
    got = pairwise_overlaps(ego_xy, ego_h, 5.0, 2.0, obj_xy, obj_h, length, width)
    dense = boxes_overlap(
        obj_xy[None] - ego_xy[:, :, None], ego_h[:, :, None], 2.5, 1.0, obj_h[None], length / 2, width / 2
    )
    assert got.any() and not got.all()
    np.testing.assert_array_equal(got, dense)
    active = rng.random((N, M)) < 0.5
    np.testing.assert_array_equal(
        pairwise_overlaps(ego_xy, ego_h, 5.0, 2.0, obj_xy, obj_h, length, width, active), dense & active[None]
    )


@pytest.mark.parametrize("swept", [False, True])
def test_per_plan_objects_and_slot_maps_give_the_triples_of_one_plan_at_a_time(swept):
    """Per-plan objects (K futures) with a slot map: exactly the triples of scoring each plan alone against its own
    future, gathered at the mapped rows, in (k, n, m) order (the per-plan culls are looser, never different)."""
    rng = np.random.default_rng(3)
    K, N, T, M = 6, 13, 9, 8
    ego_xy, ego_h = rng.uniform(0, 25, (K, N, 2)), rng.uniform(-np.pi, np.pi, (K, N))
    obj_xy, obj_h = rng.uniform(0, 25, (K, T, M, 2)), rng.uniform(-np.pi, np.pi, (K, T, M))
    length, width = rng.uniform(1, 6, M), rng.uniform(1, 3, M)
    slot = rng.integers(0, T, N)
    active = rng.random((N, M)) < 0.8
    sweeps = {}
    if swept:
        sweeps = dict(ego_sweep=rng.normal(0, 2, (K, N, 2)), obj_sweep=rng.normal(0, 2, (K, T, M, 2)))
    k, n, m = overlap_triples(ego_xy, ego_h, 5.0, 2.0, obj_xy, obj_h, length, width, active, obj_slot=slot,
                              **sweeps)
    want = []
    for r in range(K):
        one = {} if not swept else dict(ego_sweep=sweeps["ego_sweep"][r:r + 1],
                                        obj_sweep=sweeps["obj_sweep"][r][slot])
        _, n_r, m_r = overlap_triples(ego_xy[r:r + 1], ego_h[r:r + 1], 5.0, 2.0, obj_xy[r][slot], obj_h[r][slot],
                                      length, width, active, **one)
        want += [(r, a, b) for a, b in zip(n_r.tolist(), m_r.tolist())]
    assert len(want) > 5
    assert list(zip(k.tolist(), n.tolist(), m.tolist())) == want
    with pytest.raises(ValueError, match="one future per plan"):
        overlap_triples(ego_xy[:2], ego_h[:2], 5.0, 2.0, obj_xy, obj_h, length, width, obj_slot=slot)


def test_map_queries_match_roadmap():
    rng = np.random.default_rng(2)
    for roadmap in (RoadMap.from_network(straight_network(3)), RoadMap.from_network(two_way_network())):
        states = np.stack(
            [
                rng.uniform(-20, 820, (5, 41)),
                rng.uniform(-4, 12, (5, 41)),
                rng.uniform(-np.pi, np.pi, (5, 41)),
                np.ones((5, 41)),
            ],
            -1,
        )
        s, r = lane_frames(roadmap, states[..., :2])
        s_ref, r_ref = roadmap.local_all(states[..., :2])
        np.testing.assert_allclose(s, s_ref, atol=1e-9)
        np.testing.assert_allclose(r, r_ref, atol=1e-9)
        centre = centre_on_map(states, roadmap)
        np.testing.assert_array_equal(
            centre.oncoming, roadmap.opposite_direction_cover(states[..., :2], states[..., 2])
        )
        np.testing.assert_array_equal(centre.centreline_distance, roadmap.centreline_distance(states[..., :2]))
        corners = box_corners(states[..., :2], states[..., 2], 5.0, 2.0)
        areas = ego_areas(corners, roadmap)
        np.testing.assert_array_equal(~areas.off_road, roadmap.drivable(corners).all(axis=-1))
        single = roadmap.inside_mask(corners).all(axis=-1).any(axis=0)
        np.testing.assert_array_equal(areas.straddling, ~single)


def test_straddling_known_cases():
    roadmap = RoadMap.from_network(straight_network(3))
    states = np.stack([straight_states(100.0, y, 10.0)[0] for y in (4.0, 6.0, 9.5, -1.5)])[:, None]  # (4, 1, 4)
    areas = ego_areas(box_corners(states[..., :2], states[..., 2], 5.0, 2.0), roadmap)
    assert areas.straddling[:, 0].tolist() == [False, True, True, True]
    assert areas.off_road[:, 0].tolist() == [False, False, True, True]


def test_savgol_matrix_matches_polynomial_fits():
    rng = np.random.default_rng(3)
    for T, w, order, deriv in [(56, 15, 2, 1), (56, 15, 3, 2), (36, 7, 2, 0), (41, 3, 2, 1), (9, 15, 2, 1)]:
        y = rng.normal(size=T)
        np.testing.assert_allclose(
            y @ savgol_matrix(T, w, order, deriv, 0.1).T, savgol_reference(y, w, order, deriv, 0.1), atol=1e-8
        )


def test_savgol_derivatives_are_exact_on_quadratics():
    t = np.arange(56) * 0.1
    y = 3.0 + 2.0 * t - 1.5 * t**2
    np.testing.assert_allclose(y @ savgol_matrix(56, 15, 2, 1, 0.1).T, 2.0 - 3.0 * t, atol=1e-9)
    np.testing.assert_allclose(y @ savgol_matrix(56, 15, 3, 2, 0.1).T, -3.0, atol=1e-7)


def test_comfort_signals_of_a_constant_turn():
    # 10 m/s on a circle of radius 50 m: yaw rate 0.2 rad/s, lateral acceleration 2 m/s^2, nothing else
    t = np.arange(56) * 0.1
    heading = 0.2 * t
    states = np.stack([50 * np.sin(heading), 50 * (1 - np.cos(heading)), heading, np.full(56, 10.0)], -1)
    sig = comfort_signals(states, MetricConfig())
    np.testing.assert_allclose(sig.yaw_rate, 0.2, atol=1e-9)
    np.testing.assert_allclose(sig.lat_accel, 2.0, atol=1e-9)
    np.testing.assert_allclose(sig.lon_accel, 0.0, atol=1e-9)
    np.testing.assert_allclose(sig.yaw_accel, 0.0, atol=1e-7)
    # headings that wrap around +-pi are unwrapped first
    wrapped = states.copy()
    wrapped[:, 2] = (heading + 3.0 + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(comfort_signals(wrapped, MetricConfig()).yaw_rate, 0.2, atol=1e-9)


@pytest.mark.parametrize("env_id", ["EditWM/Merge-v0", "EditWM/Intersection-v0", "EditWM/Roundabout-v0"])
def test_lanes_ruled_out_by_their_boxes_hold_no_point(env_id, monkeypatch):
    """ego_areas and centre_on_map evaluate only the lanes whose strip box meets the points' box (centre_on_map: grown
    by CENTRELINE_REACH, the others read only where a state is farther): on straight, sine and curved lanes,
    for plans on, beside and across lanes, and for corners exactly on a strip's edges, the result is the one with
    every lane evaluated at every point, bit for bit (and RoadMap's, off the edges, whose formula rounds
    differently there); and every strip point lies in its lane's box."""
    import gymnasium as gym

    from editwm_env.metrics import geometry

    env = gym.make(env_id, config={"camera": {"height": 24, "width": 48}})
    env.reset(seed=0)
    roadmap = env.unwrapped.roadmap
    env.close()
    lanes, bounds = roadmap.lanes, roadmap.strip_bounds
    for lane, (x0, y0, x1, y1) in zip(lanes, bounds):
        s = np.linspace(0.0, lane.length, 400)
        for r in (-lane.width / 2, 0.0, lane.width / 2):
            xy = lane.position(s, np.full_like(s, r))
            assert (xy[:, 0] >= x0 - 1e-9).all() and (xy[:, 0] <= x1 + 1e-9).all(), lane.index
            assert (xy[:, 1] >= y0 - 1e-9).all() and (xy[:, 1] <= y1 + 1e-9).all(), lane.index
        # a point within CENTRELINE_REACH of the strip, beside it, keeps the lane among the near ones
        for s1 in np.linspace(0.0, lane.length, 7):
            for u in (0.5, 2.0, geometry.CENTRELINE_REACH - 0.01):
                for side in (-1, 1):
                    p = lane.position(np.array(s1), np.array(side * (lane.width / 2 + u)))
                    assert roadmap.index_of[lane.index] in lanes_near(roadmap, p[None],
                                                                      grow=geometry.CENTRELINE_REACH), lane.index
    rng = np.random.default_rng(1)
    skipped = far_off = 0
    for lane_i in rng.choice(len(lanes), min(8, len(lanes)), replace=False):
        lane = lanes[lane_i]
        for r0 in (0.0, lane.width / 2 + 1.2, 6.0, 15.0):  # 15 m: beyond CENTRELINE_REACH of every near lane
            s = rng.uniform(-5.0, lane.length + 5.0, (3, 6))  # (K plans, T states)
            xy = lane.position(s, np.full_like(s, r0)) + rng.normal(0.0, 1.5, (3, 6, 2))
            heading = lane.heading_at(s) + rng.normal(0.0, 0.4, (3, 6))
            corners = box_corners(xy, heading, 5.0, 2.0)  # (3, 6, 4, 2)
            # one plan's corners put exactly on the strip's edges (inside: the bounds are inclusive)
            edge_s = np.array([0.0, lane.length, lane.length / 2, 0.0])
            corners[0, 0] = lane.position(edge_s, np.array([-1, 1, 1, -1]) * lane.width / 2)
            near = lanes_near(roadmap, corners)
            skipped += len(lanes) - len(near)
            states = np.concatenate([xy, heading[..., None], np.ones_like(heading)[..., None]], -1)  # (3, 6, 4)
            areas, centre = ego_areas(corners, roadmap), centre_on_map(states, roadmap)
            with monkeypatch.context() as m:
                m.setattr(geometry, "lanes_near", lambda *a, **k: None)
                every, centre_every = ego_areas(corners, roadmap), centre_on_map(states, roadmap)
            np.testing.assert_array_equal(areas.off_road, every.off_road)
            np.testing.assert_array_equal(areas.straddling, every.straddling)
            np.testing.assert_array_equal(centre.oncoming, centre_every.oncoming)
            np.testing.assert_array_equal(centre.centreline_distance, centre_every.centreline_distance)
            far_off += int((centre.centreline_distance > geometry.CENTRELINE_REACH).any())
            off_edges = corners[1:]
            np.testing.assert_array_equal(~areas.off_road[1:], roadmap.drivable(off_edges).all(axis=-1))
            np.testing.assert_array_equal(areas.straddling[1:],
                                          ~roadmap.inside_mask(off_edges).all(axis=-1).any(axis=0))
    assert skipped > 0 and far_off > 0  # the boxes did rule lanes out; some states needed the far lanes too
    assert lanes_near(roadmap, np.full((1, 1, 4, 2), np.nan)) is None  # not finite: every lane
