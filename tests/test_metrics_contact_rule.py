"""NC's contact rule 'highway_env': highway-env's own crash criterion (boxes that *will* intersect within 0.1 s at
constant velocity) against the forecast, checked against highway-env's code and on hand-built scenes.

World frame as in highway-env: y points to the driver's right, heading clockwise; lanes of the straight road at
y = 0, 4, 8 (4 m wide). Every constant below is written out by hand; the expected answers follow from the
geometry in the comments, not from the code under test.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from highway_env.vehicle.kinematics import Vehicle
from metrics_reference import (_corners, convex_overlap, expert_states_from_plan, history_for, lateral_plan,
                                make_forecast, straight_network, straight_states, vehicle)

from editwm_env.core.roadmap import RoadMap
from editwm_env.core.scene import Boxes
from editwm_env.metrics import INDEX, MetricConfig, score_plans
from editwm_env.metrics.collision import contacts, no_at_fault_collision
from editwm_env.metrics.geometry import box_corners, ego_areas, overlap_triples
from editwm_env.outcomes import classify_collision

OVERLAP = MetricConfig(contact_rule="overlap")
HIGHWAY_ENV = MetricConfig(contact_rule="highway_env")
STRAIGHT = RoadMap.from_network(straight_network(3))

# The seed-10013 pass of issue 13, rounded: the ego at 33.5 m/s, its nose 0.04 rad away from a car at 19.9 m/s in
# the lane to its right, 0.80 m behind that car's rear with its front-right corner. Per 0.1 s the ego gains
# 33.5 cos(0.04) - 19.9 = 13.573 m/s x 0.1 = 1.357 m on the car and drifts 33.5 sin(0.04) x 0.1 = 0.134 m left, so
# its front-right corner (x 102.538, y 3.0592) reaches the car's rear (x 103.34) at y = 3.0592 - 0.802 x
# 0.134 / 1.357 = 2.980: it passes 2 cm left of the car's left edge (y = 3.0). The boxes never touch; highway-env's
# swept test projects on the four box axes only, and on each of them the stretched intervals meet: a crash.
EGO_Y, EGO_H, EGO_V = 2.16, -0.04, 33.5
CAR_X, CAR_Y, CAR_V = 105.84, 4.0, 19.9


def _pass_scene():
    ego = straight_states(100.0, EGO_Y, EGO_V, heading=EGO_H)  # (41, 4) constant velocity
    return ego, make_forecast([vehicle(CAR_X, CAR_Y, CAR_V)], ego)


def _nc(states, forecast, cfg):
    areas = ego_areas(box_corners(states[None, :, :2], states[None, :, 2], cfg.ego_length, cfg.ego_width), STRAIGHT)
    return no_at_fault_collision(states[None], forecast, areas, cfg)


def _he_vehicle(x, y, heading, speed, length=5.0, width=2.0):
    v = Vehicle(None, [x, y], heading, speed)
    v.LENGTH, v.WIDTH = length, width
    v.diagonal = math.hypot(length, width)
    return v


def test_the_2cm_pass_is_a_miss_at_every_instant():
    """Independent of the metric code: the boxes, sampled every 1 ms, never overlap, and the gap is 2 cm."""
    for t in np.arange(0.0, 0.3, 0.001):
        ego = _corners(100.0 + EGO_V * math.cos(EGO_H) * t, EGO_Y + EGO_V * math.sin(EGO_H) * t, EGO_H, 5.0, 2.0)
        car = _corners(CAR_X + CAR_V * t, CAR_Y, 0.0, 5.0, 2.0)
        assert not convex_overlap(ego, car)
    front_right_y = EGO_Y + 2.5 * math.sin(EGO_H) + math.cos(EGO_H)  # 3.0592
    behind = CAR_X - 2.5 - (100.0 + 2.5 * math.cos(EGO_H) - math.sin(EGO_H))  # 0.802 m
    drift = EGO_V * math.sin(-EGO_H) / (EGO_V * math.cos(EGO_H) - CAR_V)  # left per metre gained on the car
    gap = 3.0 - (front_right_y - behind * drift)  # the corner's distance from the car's left edge at its rear
    assert gap == pytest.approx(0.02, abs=0.002)


def test_the_2cm_pass_is_a_crash_for_highway_env_itself():
    ego = _he_vehicle(100.0, EGO_Y, EGO_H, EGO_V)
    car = _he_vehicle(CAR_X, CAR_Y, 0.0, CAR_V)
    intersecting, will_intersect, _ = ego._is_colliding(car, 0.1)
    assert not intersecting and will_intersect


def test_nc_of_the_2cm_pass_overlap_rule_1_highway_env_rule_0():
    states, forecast = _pass_scene()
    assert not contacts(states[None], forecast, OVERLAP).any()
    assert _nc(states, forecast, OVERLAP).score[0] == 1.0
    swept = contacts(states[None], forecast, HIGHWAY_ENV)
    assert swept[0, 0, 0] and swept[0].any(axis=1).sum() >= 1
    nc = _nc(states, forecast, HIGHWAY_ENV)
    # at fault: the ego is moving, the car is ahead (bearing ~20 deg) and the ego's swept front edge meets it
    assert nc.score[0] == 0.0 and nc.time_index[0] == 0 and nc.object_index[0] == 0


def test_parallel_pass_2cm_apart_is_no_contact_under_either_rule():
    # equal headings: the relative motion is along x only, so no axis closes the 2 cm lateral gap
    states = straight_states(100.0, 4.0, 30.0)
    forecast = make_forecast([vehicle(103.0, 6.02, 20.0)], states)
    for cfg in (OVERLAP, HIGHWAY_ENV):
        assert not contacts(states[None], forecast, cfg).any()
        assert _nc(states, forecast, cfg).score[0] == 1.0


def test_rear_end_counts_one_state_earlier_under_the_highway_env_rule():
    # 20 vs 10 m/s, 0.5 m bumper gap: the gap closes 1.0 m per 0.1 s, so the boxes overlap from state 1 on, and
    # highway-env's look-ahead already fires at state 0
    states = straight_states(100.0, 4.0, 20.0)
    forecast = make_forecast([vehicle(105.5, 4.0, 10.0)], states)
    assert _nc(states, forecast, OVERLAP).time_index[0] == 1
    nc = _nc(states, forecast, HIGHWAY_ENV)
    assert nc.score[0] == 0.0 and nc.time_index[0] == 0


def test_static_obstacle_under_the_highway_env_rule_is_half():
    # 10 m/s, 0.6 m from a 2 x 2 m obstacle: the ego covers 1.0 m per 0.1 s
    states = straight_states(100.0, 4.0, 10.0)
    forecast = make_forecast([vehicle(104.1, 4.0, 0.0, kind=1, length=2.0, width=2.0)], states)
    nc = _nc(states, forecast, HIGHWAY_ENV)
    assert nc.score[0] == 0.5 and nc.time_index[0] == 0
    assert _nc(states, forecast, OVERLAP).time_index[0] == 1


def test_swept_test_agrees_with_highway_env_on_random_pairs():
    """overlap_triples with sweeps == highway-env's ``_is_colliding(other, 0.1)[1]`` (pre-check included) on
    random close pairs; the ego is highway-env's ``self``, as in the env (it is the first vehicle on the road)."""
    rng = np.random.default_rng(13)
    n, agree, fired = 3000, 0, 0
    for _ in range(n):
        ex, ey, eh, ev = 0.0, 0.0, rng.uniform(-0.3, 0.3), rng.uniform(0.0, 35.0)
        ox, oy = rng.uniform(-9.0, 9.0), rng.uniform(-3.5, 3.5)
        oh, ov = rng.uniform(-0.3, 0.3) + (np.pi if rng.random() < 0.1 else 0.0), rng.uniform(0.0, 35.0)
        ol, ow = rng.choice([5.0, 2.0]), 2.0
        want = _he_vehicle(ex, ey, eh, ev)._is_colliding(_he_vehicle(ox, oy, oh, ov, ol, ow), 0.1)[1]
        k, _, _ = overlap_triples(
            np.array([[[ex, ey]]]), np.array([[eh]]), 5.0, 2.0, np.array([[[ox, oy]]]), np.array([[oh]]),
            np.array([ol]), np.array([ow]),
            ego_sweep=0.1 * ev * np.array([[[math.cos(eh), math.sin(eh)]]]),
            obj_sweep=0.1 * ov * np.array([[[math.cos(oh), math.sin(oh)]]]),
        )
        agree += (k.size == 1) == bool(want)
        fired += bool(want)
    assert agree == n and 0.2 * n < fired < 0.8 * n  # both outcomes well represented


def test_sweeps_come_in_pairs():
    z = np.zeros((1, 1, 2))
    with pytest.raises(ValueError, match="both ego_sweep"):
        overlap_triples(z, np.zeros((1, 1)), 5.0, 2.0, z, np.zeros((1, 1)), np.ones(1), np.ones(1), ego_sweep=z)


def test_unknown_contact_rule_is_refused():
    with pytest.raises(ValueError, match="contact_rule"):
        MetricConfig(contact_rule="swept")


def test_classify_collision_looks_at_the_substep_where_highway_env_fired():
    """The seed-10013 crash: highway-env's look-ahead fired at the pass, then its impact pushed the boxes apart;
    from the pushed state the boxes drift apart, so only the previous sub-step shows the contact."""
    prev = np.array([100.0, EGO_Y, EGO_H, EGO_V])
    car_prev = Boxes(np.array([[CAR_X, CAR_Y]]), np.zeros(1), np.full(1, 5.0), np.full(1, 2.0), np.full(1, CAR_V),
                     np.zeros(1, dtype=np.int64))
    # one sub-step later, pushed 0.15 m further apart sideways (ego left = -y, car right = +y)
    now = prev + np.array([EGO_V * math.cos(EGO_H) * 0.1, EGO_V * math.sin(EGO_H) * 0.1 - 0.075, 0.0, 0.0])
    car_now = dataclasses.replace(car_prev, xy=car_prev.xy + np.array([[CAR_V * 0.1, 0.075]]))
    assert classify_collision(now, car_now, STRAIGHT, OVERLAP, prev=(prev, car_prev)) == (True, -1)  # old rule
    assert classify_collision(now, car_now, STRAIGHT, HIGHWAY_ENV) == (True, -1)  # nothing ahead of `now`
    assert classify_collision(now, car_now, STRAIGHT, HIGHWAY_ENV, prev=(prev, car_prev)) == (True, 0)


@pytest.mark.parametrize("cfg", [OVERLAP, HIGHWAY_ENV], ids=["overlap", "highway_env"])
def test_tailgating_at_equal_speed_is_not_penalised(cfg):
    """As in NAVSIM (a documented deviation from what a safety metric would want): a 0.3 m bumper gap at equal
    speed is no contact, and TTC's constant-velocity projection moves the ego as far as the lead car moves."""
    ego = np.array([100.0, 4.0, 0.0, 20.0])
    forecast = make_forecast([vehicle(105.3, 4.0, 20.0)], expert_states_from_plan(ego, lateral_plan(20.0)))
    out = score_plans(lateral_plan(20.0)[None], ego, history_for(ego), forecast, STRAIGHT, cfg=cfg)
    assert out.raw[0, INDEX["NC"]] == 1.0 and out.raw[0, INDEX["TTC"]] == 1.0


@pytest.mark.parametrize("seed", range(4))
def test_score_plans_matches_the_reference_under_the_highway_env_rule(seed):
    """The vectorised rule agrees with the per-plan reference loop (tests/metrics_reference.py) on random scenes."""
    from metrics_reference import random_scene, reference_scores

    scene = random_scene(seed)
    network = scene.pop("network")
    ref = reference_scores(network=network, cfg=HIGHWAY_ENV, **scene)
    out = score_plans(roadmap=RoadMap.from_network(network), cfg=HIGHWAY_ENV, **scene)
    raw = np.concatenate([out.raw, out.expert_raw[None], out.extra_raw])
    for name in ("NC", "TTC"):
        np.testing.assert_array_equal(raw[:, INDEX[name]], ref["raw"][:, INDEX[name]], err_msg=f"{name} seed {seed}")
