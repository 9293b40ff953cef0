"""Known-answer scenes for every proxy-EPDMS component: small hand-built roads where the answer is obvious.

Roads: highway-env's straight road (lanes at y = 0, 4, 8, 4 m wide) and its two-way road (("a","b",0) at y = 0
lying on the oncoming ("b","a",0), ("a","b",1) at y = 4). World y points to the driver's right; plans are in the
ego frame (y left), so "left by 4 m" moves from world y = 4 to y = 0.
"""

from __future__ import annotations

import numpy as np
import pytest
from metrics_reference import (
    expert_states_from_plan,
    history_for,
    lateral_plan,
    make_forecast,
    straight_network,
    straight_states,
    two_way_network,
    vehicle,
)

from editwm_env.core.frames import pose_ego_to_world
from editwm_env.metrics import INDEX, MetricConfig, score_plans
from editwm_env.metrics.collision import contacts, no_at_fault_collision
from editwm_env.metrics.direction import driving_direction_compliance, oncoming_distance
from editwm_env.metrics.drivable import drivable_area_compliance
from editwm_env.metrics.geometry import box_corners, centre_on_map, ego_areas
from editwm_env.metrics.progress import ego_progress
from editwm_env.metrics.ttc import time_to_collision
from editwm_env.core.roadmap import RoadMap
from editwm_env.core.tracker import DENSE_STEPS, SIM_DT, TrackerConfig, densify_plan, rollout

CFG = MetricConfig()
STRAIGHT = RoadMap.from_network(straight_network(3))
TWO_WAY = RoadMap.from_network(two_way_network())


def score(plans, ego, objects=(), expert_plan=None, roadmap=STRAIGHT, prev_states=None, extra=None, history=None):
    """score_plans on a hand-built scene; the expert keeps its lane at constant speed unless told otherwise."""
    ego = np.asarray(ego, dtype=np.float64)
    expert_plan = lateral_plan(ego[3]) if expert_plan is None else expert_plan
    forecast = make_forecast(list(objects), expert_states_from_plan(ego, expert_plan))
    return score_plans(
        np.asarray(plans, dtype=np.float64).reshape(-1, 8, 3),
        ego,
        history_for(ego) if history is None else history,
        forecast,
        roadmap,
        prev_states=prev_states,
        extra_plans_ego=extra,
    )


def col(name):
    return INDEX[name]


def simulate(plan_ego, ego):
    """(41, 4) tracker states of one ego-frame plan."""
    ego = np.asarray(ego, dtype=np.float64)
    ref = densify_plan(pose_ego_to_world(plan_ego, ego[:2], ego[2])[None], ego[:3], ego[3])
    return rollout(TrackerConfig(), ego[None], ref)[0][0]


# ---------------------------------------------------------------------------------------------------------------- NC
def test_nc_rear_ending_a_stopped_car_is_zero():
    ego = [100.0, 4.0, 0.0, 15.0]
    out = score(lateral_plan(15.0), ego, [vehicle(130.0, 4.0, 0.0)], expert_plan=lateral_plan(15.0, accel=-6.0))
    assert out.raw[0, col("NC")] == 0.0
    assert 0 < out.details.collision_index[0] < DENSE_STEPS and out.details.collision_object[0] == 0
    assert out.expert_raw[col("NC")] == 1.0  # the braking expert stops in time, so no filter
    assert out.filtered[0, col("NC")] == 0.0 and out.epdms[0] == 0.0


def test_nc_being_rear_ended_while_stopped_is_one():
    ego = np.array([100.0, 4.0, 0.0, 0.0])
    stay = np.zeros((8, 3))
    out = score(stay, ego, [vehicle(85.0, 4.0, 10.0)])
    assert out.raw[0, col("NC")] == 1.0
    assert contacts(out.states, make_forecast([vehicle(85.0, 4.0, 10.0)], out.states[0]), CFG).any()  # it is hit
    assert out.raw[0, col("TTC")] == 1.0  # TTC skips states where the ego is stopped


def test_nc_being_rear_ended_while_moving_is_one():
    ego = [100.0, 4.0, 0.0, 5.0]
    out = score(lateral_plan(5.0), ego, [vehicle(88.0, 4.0, 15.0)])
    forecast = make_forecast([vehicle(88.0, 4.0, 15.0)], out.expert_states)
    assert contacts(out.states, forecast, CFG).any()
    assert out.raw[0, col("NC")] == 1.0 and out.details.collision_index[0] == -1


def test_nc_static_obstacle_is_half():
    ego = [100.0, 4.0, 0.0, 15.0]
    obstacle = vehicle(125.0, 4.0, 0.0, kind=1, length=2.0, width=2.0)
    out = score(lateral_plan(15.0), ego, [obstacle], expert_plan=lateral_plan(15.0, accel=-8.0))
    assert out.raw[0, col("NC")] == 0.5
    assert out.raw[0, col("TTC")] == 1.0  # TTC counts vehicles only


def _side_swipe(ego_y: float) -> float:
    """NC of an ego driving straight at world y = ego_y while a car 1 m behind its centre cuts in from the right."""
    states = straight_states(100.0, ego_y, 10.0)  # (41, 4)
    t = np.arange(DENSE_STEPS) * SIM_DT
    xy = np.stack([99.0 + 10.0 * t, ego_y + 4.5 - 1.5 * t], -1)  # reaches the ego's side after ~1.7 s
    car = dict(xy=xy, heading=np.full(DENSE_STEPS, -0.15), speed=np.full(DENSE_STEPS, 10.0))
    forecast = make_forecast([car], states)
    areas = ego_areas(box_corners(states[None, :, :2], states[None, :, 2], 5.0, 2.0), STRAIGHT)
    assert contacts(states[None], forecast, CFG).any()
    return float(no_at_fault_collision(states[None], forecast, areas, CFG).score[0])


def test_nc_lateral_hit_is_at_fault_only_while_straddling_lanes():
    assert _side_swipe(4.0) == 1.0  # in its lane: the other driver's fault
    assert _side_swipe(6.0) == 0.0  # straddling lanes 1 and 2: at fault


# --------------------------------------------------------------------------------------------------------------- DAC
def test_dac_one_corner_past_the_outer_edge_is_zero():
    states = straight_states(100.0, -0.9, 10.0)  # lane 0's outer edge is y = -2
    assert (
        drivable_area_compliance(ego_areas(box_corners(states[None, :, :2], states[None, :, 2], 5.0, 2.0), STRAIGHT))
        == 1.0
    )
    states[20, 2] = -0.05  # yaw towards the edge at one state: the front-left corner pokes out
    corners = box_corners(states[:, :2], states[:, 2], 5.0, 2.0)
    assert (~STRAIGHT.drivable(corners)).sum() == 1  # exactly one corner of one state is outside
    areas = ego_areas(corners[None], STRAIGHT)
    assert drivable_area_compliance(areas)[0] == 0.0


def test_dac_driving_off_the_road_through_score_plans():
    ego = [100.0, 8.0, 0.0, 15.0]  # the rightmost lane; the edge is at y = 10
    out = score([lateral_plan(15.0), lateral_plan(15.0, lateral=-3.0)], ego)
    assert out.raw[:, col("DAC")].tolist() == [1.0, 0.0]
    assert out.epdms[1] == 0.0


# --------------------------------------------------------------------------------------------------------------- DDC
def _ddc(speed: float, states_oncoming: int) -> float:
    states = straight_states(100.0, 4.0, speed)
    states[:states_oncoming, 1] = 1.0  # centre in the overtaking lane = on the oncoming lane, then back
    onc = centre_on_map(states[None], TWO_WAY).oncoming
    assert onc[0].sum() == states_oncoming
    return float(driving_direction_compliance(oncoming_distance(states[None], onc, cfg=CFG), CFG)[0])


def test_ddc_short_excursion_into_the_oncoming_lane_is_half():
    assert _ddc(5.0, 7) == 0.5  # 6 increments x 0.5 m = 3 m in the worst 1 s window


def test_ddc_long_excursion_into_the_oncoming_lane_is_zero():
    assert _ddc(10.0, 25) == 0.0  # 10 m in every 1 s window


def test_ddc_brief_excursion_is_one():
    assert _ddc(5.0, 4) == 1.0  # 1.5 m


def test_ddc_overtaking_lane_counts_as_oncoming_through_score_plans():
    ego = [100.0, 4.0, 0.0, 10.0]
    out = score([lateral_plan(10.0), lateral_plan(10.0, lateral=4.0, duration=2.0)], ego, roadmap=TWO_WAY)
    assert out.raw[:, col("DDC")].tolist() == [1.0, 0.0]
    assert out.details.oncoming_distance[1] >= 6.0


# --------------------------------------------------------------------------------------------------------------- TTC
def test_ttc_stopped_car_12m_ahead_at_20mps_is_zero():
    out = score(lateral_plan(20.0), [100.0, 4.0, 0.0, 20.0], [vehicle(112.0, 4.0, 0.0)])
    assert out.raw[0, col("TTC")] == 0.0
    assert out.details.ttc_index[0] == 0 and out.details.ttc_horizon[0] == pytest.approx(0.6)


def test_ttc_same_car_at_the_ego_speed_is_one():
    out = score(lateral_plan(20.0), [100.0, 4.0, 0.0, 20.0], [vehicle(112.0, 4.0, 20.0)])
    assert out.raw[0, col("TTC")] == 1.0 and out.raw[0, col("NC")] == 1.0


def test_ttc_ignores_a_vehicle_from_its_not_at_fault_contact_on():
    states = straight_states(100.0, 4.0, 20.0)[None]  # (1, 41, 4)
    forecast = make_forecast([vehicle(112.0, 4.0, 0.0)], states[0])
    areas = ego_areas(box_corners(states[..., :2], states[..., 2], 5.0, 2.0), STRAIGHT)
    never, from_start = np.full((1, 1), DENSE_STEPS), np.zeros((1, 1), dtype=int)
    assert time_to_collision(states, forecast, areas, never, CFG).score[0] == 0.0
    assert time_to_collision(states, forecast, areas, from_start, CFG).score[0] == 1.0
    late = np.full((1, 1), 5)  # ignored from state 5 on: the overlaps at states 0..4 still count
    assert time_to_collision(states, forecast, areas, late, CFG).score[0] == 0.0


def test_ttc_car_in_the_next_lane_is_ignored_unless_straddling():
    # a slower car in the lane to the left (world y = 0), 12 m ahead: overlaps projections only while merging
    objects = [vehicle(112.0, 0.0, 10.0)]
    out = score([lateral_plan(20.0), lateral_plan(20.0, lateral=2.0, duration=1.0)], [100.0, 4.0, 0.0, 20.0], objects)
    assert out.raw[0, col("TTC")] == 1.0
    assert out.raw[1, col("TTC")] == 0.0


# ---------------------------------------------------------------------------------------------------------------- LK
def test_lk_completed_lane_change_is_zero():
    ego = [100.0, 4.0, 0.0, 15.0]
    change = lateral_plan(15.0, lateral=4.0, duration=4.0)
    out = score([lateral_plan(15.0), change], ego)
    assert out.states[1, -1, 1] == pytest.approx(0.0, abs=0.2)  # it ends in the next lane
    assert out.raw[:, col("LK")].tolist() == [1.0, 0.0]
    assert out.filtered[:, col("LK")].tolist() == [1.0, 0.0]


def test_lk_lane_change_is_filtered_when_the_expert_changes_lane_too():
    ego = [100.0, 4.0, 0.0, 15.0]
    change = lateral_plan(15.0, lateral=4.0, duration=4.0)
    out = score([lateral_plan(15.0), change], ego, expert_plan=change)
    assert out.expert_raw[col("LK")] == 0.0
    assert out.raw[1, col("LK")] == 0.0 and out.filtered[1, col("LK")] == 1.0
    assert out.expert_filtered[col("LK")] == 1.0 and out.expert_epdms == pytest.approx(out.epdms[1])


# ---------------------------------------------------------------------------------------------------------------- HC
def test_hc_harsh_braking_is_zero():
    out = score(
        [lateral_plan(20.0), lateral_plan(20.0, accel=-1.0), lateral_plan(20.0, accel=-7.0)], [100.0, 4.0, 0.0, 20.0]
    )
    assert out.raw[:, col("HC")].tolist() == [1.0, 1.0, 0.0]


def test_hc_counts_the_history():
    ego = np.array([100.0, 4.0, 0.0, 20.0])
    calm = score(lateral_plan(20.0), ego)
    harsh_past = score(lateral_plan(20.0), ego, history=history_for(ego, accel=-6.0))  # it was braking hard
    assert calm.raw[0, col("HC")] == 1.0 and harsh_past.raw[0, col("HC")] == 0.0


# ---------------------------------------------------------------------------------------------------------------- EC
def test_ec_plan_that_flips_from_the_previous_one_is_zero():
    ego = np.array([100.0, 4.0, 0.0, 15.0])
    history = history_for(ego)
    before = history[10]  # the state 0.5 s ago
    prev = simulate(lateral_plan(15.0), before)  # it planned to cruise
    out = score(
        [lateral_plan(15.0), lateral_plan(15.0, accel=-3.0), lateral_plan(15.0, lateral=3.0, duration=2.0)],
        ego,
        prev_states=prev,
        history=history,
    )
    assert out.raw[:, col("EC")].tolist() == [1.0, 0.0, 0.0]
    assert out.details.ec_rms[0].max() < 0.05
    first = score(lateral_plan(15.0, accel=-3.0), ego, prev_states=None, history=history)
    assert first.raw[0, col("EC")] == 1.0  # no previous decision: EC = 1


# ---------------------------------------------------------------------------------------------------------------- EP
def test_ep_ratio_and_clipping():
    progress = np.array([10.0, 20.0, 40.0])
    ep, best = ego_progress(progress, np.array([True, True, True]), CFG)
    assert best == 40.0 and ep.tolist() == [0.25, 0.5, 1.0]
    ep, best = ego_progress(progress, np.array([True, True, False]), CFG)  # the fastest row is not admissible
    assert best == 20.0 and ep.tolist() == [0.5, 1.0, 1.0]


def test_ep_5m_rule():
    ep, _ = ego_progress(np.array([0.0, 2.0, 5.0]), np.array([True, True, True]), CFG)
    assert ep.tolist() == [1.0, 1.0, 1.0]
    ep, _ = ego_progress(np.array([1.0, 30.0]), np.array([True, False]), CFG)  # best admissible is 1 m
    assert ep.tolist() == [1.0, 1.0]


def test_ep_through_score_plans():
    ego = [100.0, 4.0, 0.0, 10.0]
    plans = [lateral_plan(10.0, accel=a) for a in (0.0, -2.0, 1.0)]
    out = score(plans, ego)
    progress = out.details.progress
    assert progress[0] == pytest.approx(40.0, abs=0.5)
    best = progress[:4].max()  # candidates and expert
    assert out.progress_normaliser == best
    np.testing.assert_allclose(out.raw[:, col("EP")], np.clip(progress[:3] / best, 0, 1))
    # an extra, faster plan is scored with the same normaliser and does not enter it
    with_extra = score(plans, ego, extra=lateral_plan(10.0, accel=2.5)[None])
    np.testing.assert_array_equal(with_extra.raw, out.raw)
    assert with_extra.extra_raw[0, col("EP")] == 1.0
    # a crawling ego cannot progress 5 m: every EP is 1
    slow = score([lateral_plan(0.5), np.zeros((8, 3))], [100.0, 4.0, 0.0, 0.5])
    assert slow.raw[:, col("EP")].tolist() == [1.0, 1.0]


def test_ep_normaliser_skips_rows_with_a_zero_multiplier():
    ego = [100.0, 4.0, 0.0, 15.0]
    fast_into_car = lateral_plan(15.0, accel=2.0)
    out = score(
        [lateral_plan(15.0, accel=-3.0), fast_into_car],
        ego,
        [vehicle(140.0, 4.0, 3.0)],
        expert_plan=lateral_plan(15.0, accel=-3.0),
    )
    assert out.raw[1, col("NC")] == 0.0
    assert out.progress_normaliser < out.details.progress[1]
    assert out.filtered[0, col("EP")] == 1.0  # the best admissible row


# ------------------------------------------------------------------------------------------------- human filter / EPDMS
def test_human_filter_through_score_plans_raises_what_the_expert_breaks():
    ego = [100.0, 4.0, 0.0, 15.0]
    car = vehicle(135.0, 4.0, 0.0)
    out = score([lateral_plan(15.0), lateral_plan(15.0, accel=-7.0)], ego, [car])  # the expert rear-ends it too
    assert out.expert_raw[col("NC")] == 0.0
    assert out.raw[0, col("NC")] == 0.0 and out.filtered[0, col("NC")] == 1.0
    assert out.filtered[1, col("NC")] == 1.0
    # HC is never filtered: the harsh braker keeps its 0 although the expert's value is irrelevant
    assert out.filtered[1, col("HC")] == out.raw[1, col("HC")] == 0.0
