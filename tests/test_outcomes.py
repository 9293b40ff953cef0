"""Realised closed-loop outcomes: collision fault, time to collision, sub-step bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest
from highway_env.road.road import RoadNetwork

from editwm_env.outcomes import classify_collision, substep_outcome, time_to_collision_ahead
from editwm_env.core.roadmap import RoadMap
from editwm_env.core.scene import Boxes

ROADMAP = RoadMap.from_network(RoadNetwork.straight_road_network(3, length=1000.0))


def boxes(*objs):
    """objs: (x, y, heading, speed[, kind])."""
    a = np.array([o[:4] for o in objs], dtype=float)
    kind = np.array([o[4] if len(o) > 4 else 0 for o in objs])
    return Boxes(a[:, :2], a[:, 2], np.full(len(objs), 5.0), np.full(len(objs), 2.0), a[:, 3], kind)


def test_rear_ending_is_at_fault():
    at_fault, j = classify_collision(np.array([100.0, 4.0, 0.0, 20.0]), boxes((105.0, 4.0, 0.0, 5.0)), ROADMAP)
    assert at_fault and j == 0


def test_being_rear_ended_is_not_at_fault():
    at_fault, j = classify_collision(np.array([100.0, 4.0, 0.0, 10.0]), boxes((95.05, 4.0, 0.0, 25.0)), ROADMAP)
    assert not at_fault and j == 0


def test_stopped_ego_is_not_at_fault():
    at_fault, _ = classify_collision(np.array([100.0, 4.0, 0.0, 0.0]), boxes((104.9, 4.0, 0.0, 0.0)), ROADMAP)
    assert not at_fault


def test_side_swipe_is_at_fault_only_while_straddling_lanes():
    # a car merging into the ego from the side while the ego keeps its lane: not the ego's fault
    in_lane, _ = classify_collision(np.array([100.0, 4.0, 0.0, 20.0]), boxes((98.0, 6.0, 0.0, 20.0)), ROADMAP)
    # the same touch while the ego straddles two lanes (centre on the lane line): the ego's fault
    straddling, _ = classify_collision(np.array([100.0, 2.0, 0.0, 20.0]), boxes((98.0, 4.0, 0.0, 20.0)), ROADMAP)
    assert not in_lane and straddling


def test_time_to_collision_ahead():
    ego = np.array([0.0, 4.0, 0.0, 20.0])
    # 25 m centre to centre = 20 m gap, closing at 10 m/s -> 2 s
    assert time_to_collision_ahead(ego, boxes((25.0, 4.0, 0.0, 10.0))) == pytest.approx(2.0)
    assert time_to_collision_ahead(ego, boxes((25.0, 8.0, 0.0, 0.0))) == float("inf")  # the next lane
    assert time_to_collision_ahead(ego, boxes((25.0, 4.0, 0.0, 30.0))) == float("inf")  # pulling away
    assert time_to_collision_ahead(ego, boxes((-25.0, 4.0, 0.0, 0.0))) == float("inf")  # behind


def test_substep_outcome_off_road_wrong_way_and_progress():
    two_way = RoadNetwork()
    from highway_env.road.lane import StraightLane

    two_way.add_lane("a", "b", StraightLane([0, 0], [500, 0]))
    two_way.add_lane("a", "b", StraightLane([0, 4], [500, 4]))
    two_way.add_lane("b", "a", StraightLane([500, 0], [0, 0]))
    rm = RoadMap.from_network(two_way)
    empty = Boxes.empty()
    own = substep_outcome(np.array([100.0, 4.0, 0.0, 20.0]), np.array([102.0, 4.0, 0.0, 20.0]), empty, rm)
    assert own.progress == pytest.approx(2.0) and own.oncoming_distance == 0.0 and not own.offroad
    wrong = substep_outcome(np.array([100.0, 0.0, 0.0, 20.0]), np.array([102.0, 0.0, 0.0, 20.0]), empty, rm)
    assert wrong.oncoming_distance == pytest.approx(2.0)
    off = substep_outcome(np.array([100.0, 6.5, 0.0, 20.0]), np.array([102.0, 6.5, 0.0, 20.0]), empty, rm)
    assert off.offroad


def test_substep_outcomes_of_several_sub_steps_are_those_one_by_one():
    """The batched road-map queries give each sub-step what it gives alone: off-road, on the oncoming side, along
    the lane, and against its own boxes (exactly where numpy's array math is its scalar math)."""
    from editwm_env.forecast.vector_road import array_math_is_scalar_math
    from editwm_env.outcomes import substep_outcomes

    rng = np.random.default_rng(0)
    ego = np.column_stack([rng.uniform(0, 900, 12), rng.uniform(-3, 14, 12), rng.uniform(-0.5, 3.5, 12),
                           rng.uniform(0, 30, 12)])  # some off the road, some facing backwards
    prev = ego - np.column_stack([rng.uniform(0, 3, 12), rng.uniform(-0.3, 0.3, 12), np.zeros(12), np.zeros(12)])
    others = [boxes((x + 20.0, 4.0, 0.0, 10.0), (x - 15.0, 0.0, 0.0, 30.0)) for x in ego[:, 0]]
    batched = substep_outcomes(prev, ego, others, ROADMAP)
    alone = [substep_outcome(p, e, b, ROADMAP) for p, e, b in zip(prev, ego, others)]
    assert {o.offroad for o in batched} == {True, False} and any(o.progress < 0 for o in batched)
    if array_math_is_scalar_math():
        assert batched == alone
    else:
        for a, b in zip(batched, alone):
            assert a.offroad == b.offroad and a.ttc == pytest.approx(b.ttc, rel=1e-12)
            assert a.progress == pytest.approx(b.progress, rel=1e-12, abs=1e-12)
