"""The per-plan forecasters: ``reactive`` (numpy IDM / MOBIL reacting to each plan's ego) and ``exact`` (a highway-env
copy rolled per plan, the ground truth), on hand-built highway-env scenes with known answers, and in the env.

* a follower brakes for a plan that brakes in front of it, not for one that accelerates away (reactive and exact
  agree on how much);
* a vehicle far from the ego keeps the shared future exactly, in every plan;
* MOBIL sees the ego: a vehicle does not change lanes in front of the ego (highway-env refuses a change whose new
  follower is the ego), although it does in the expert's shared future; a change that follows an aborted try is
  decided where the try left the lane; a try that never crosses is vetoed, then made when MOBIL fires again; an
  abort is the expert's only where it was the nearest follower and no one else would brake too hard;
* lane changes a plan triggers: the ego cuts in ahead of a faster car, which changes lanes as in highway-env;
* the exact rollout's ego is the metrics' simulated plan; per-plan shapes; the env runs with both modes;
* the fidelity benchmark's smoke run.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from highway_env.road.road import Road, RoadNetwork

from editwm_env.core.scene import ego_state_of
from editwm_env.core.tracker import DENSE_STEPS, TrackerConfig, densify_plan, rollout
from editwm_env.forecast import FORECASTERS, ExpertPlanner, make_forecaster
from editwm_env.forecast.exact import ExactForecaster, rollout_plan
from editwm_env.forecast.reactive import ReactiveForecaster
from editwm_env.scenarios.world import EgoVehicle, TrafficVehicle


class _World:
    """The part of a highway-env env the forecasters read: ``road``."""

    def __init__(self, road):
        self.road = road


def scene(others: list[tuple[float, int, float, float]], ego_x: float = 100.0, ego_lane: int = 1,
          ego_speed: float = 20.0, lanes: int = 3):
    """A straight road (lanes at y = 4 i), the ego, and ``others`` = [(x, lane, speed, target speed)], each a
    TrafficVehicle."""
    net = RoadNetwork.straight_road_network(lanes=lanes, length=2000.0)
    road = Road(network=net, np_random=np.random.RandomState(0))
    ego = EgoVehicle(road, net.get_lane(("0", "1", ego_lane)).position(ego_x, 0), heading=0.0, speed=ego_speed)
    road.vehicles.append(ego)
    for x, lane, speed, target in others:
        v = TrafficVehicle(road, net.get_lane(("0", "1", lane)).position(x, 0), heading=0.0, speed=speed,
                           target_lane_index=("0", "1", lane), target_speed=target)
        road.vehicles.append(v)
    return _World(road), ego


def straight_plan(ego, accel: float, dy: float = 0.0) -> np.ndarray:
    """(8, 3) world poses: constant acceleration from the ego's speed (never reversing), ``dy`` sideways by 4 s."""
    t = np.arange(1, 9) * 0.5
    v0 = float(ego.speed)
    t_stop = np.inf if accel >= 0 else v0 / -accel
    tt = np.minimum(t, t_stop)
    x = ego.position[0] + v0 * tt + 0.5 * accel * tt**2
    y = ego.position[1] + dy * np.clip(t / 3.0, 0, 1) ** 2 * (3 - 2 * np.clip(t / 3.0, 0, 1))
    return np.stack([x, y, np.zeros(8)], axis=1)


def traffic_params(M: int, target_speed: float):
    """TrafficParams of M identical TrafficVehicles with highway-env's IDM / MOBIL / steering constants."""
    from editwm_env.forecast.lane_model import TrafficParams

    one = lambda x: np.full(M, x)  # noqa: E731
    return TrafficParams(idm=one(True), abort=one(True), target_speed=one(target_speed), acc_max=one(6.0),
                         comfort_max=one(3.0), comfort_min=one(-5.0), distance_wanted=one(10.0),
                         time_wanted=one(1.5), delta=one(4.0), min_gain=one(0.2), lc_delay=one(1.0),
                         tau_back=one(0.8), mobil=one(True), timer=one(0.0), max_braking=one(2.0),
                         kp_lateral=one(1 / 0.6), kp_heading=one(1 / 0.2), max_steering=one(np.pi / 3),
                         scripted=one(False))


def forecasts(world, ego, plans, *, exact: bool = True):
    expert = ExpertPlanner(target_speed=20.0, enable_lane_change=False).plan(world, ego)
    reactive = ReactiveForecaster().forecast(world, ego, plans, expert)
    truth = ExactForecaster().forecast(world, ego, plans, expert) if exact else None
    return expert.world_future, reactive, truth


# -- car-following ---------------------------------------------------------------------------------------------------
def test_a_follower_brakes_for_a_plan_that_brakes_in_front_of_it_and_not_for_one_that_accelerates_away():
    # one lane (no overtaking): the follower 45 m behind the ego, both at 20 m/s
    world, ego = scene([(55.0, 0, 20.0, 20.0), (900.0, 0, 20.0, 20.0)], ego_lane=0, lanes=1)
    plans = np.stack([straight_plan(ego, -4.0), straight_plan(ego, 2.0)])
    shared, reactive, exact = forecasts(world, ego, plans)
    follower = 0
    v_shared = shared.speed[-1, follower]  # behind the expert, which holds about 20 m/s
    v_brake, v_away = reactive.speed[0, -1, follower], reactive.speed[1, -1, follower]
    assert reactive.per_plan and reactive.num_plans == 2
    assert v_brake < v_shared - 5.0  # brakes hard behind a plan that stops from 20 m/s at 4 m/s^2 within 5 s
    assert v_away > v_shared + 1.0 and v_away > 19.0  # nothing to brake for: back to its 20 m/s
    # as much as highway-env itself (the exact rollouts): on a straight lane the same IDM, to rounding
    assert exact.speed[0, -1, follower] < v_shared - 5.0 and exact.speed[1, -1, follower] > 19.0
    np.testing.assert_allclose(reactive.xy[:, :, follower], exact.xy[:, :, follower], atol=1e-6)
    np.testing.assert_allclose(reactive.speed[:, :, follower], exact.speed[:, :, follower], atol=1e-6)


def test_vehicles_far_from_the_ego_keep_the_shared_future_exactly():
    world, ego = scene([(75.0, 1, 20.0, 20.0), (900.0, 0, 20.0, 20.0), (1500.0, 2, 25.0, 25.0)])
    plans = np.stack([straight_plan(ego, -4.0), straight_plan(ego, 2.0), straight_plan(ego, 0.0, dy=-4.0)])
    shared, reactive, _ = forecasts(world, ego, plans, exact=False)
    for m in (1, 2):
        for r in range(len(plans)):
            np.testing.assert_array_equal(reactive.xy[r, :, m], shared.xy[:, m])
            np.testing.assert_array_equal(reactive.speed[r, :, m], shared.speed[:, m])
            np.testing.assert_array_equal(reactive.heading[r, :, m], shared.heading[:, m])


def test_per_plan_shapes_and_the_objects_are_the_shared_ones():
    world, ego = scene([(75.0, 1, 20.0, 20.0), (130.0, 2, 18.0, 25.0)])
    plans = np.stack([straight_plan(ego, a) for a in (-3.0, -1.0, 0.0, 1.0, 2.0)])
    shared, reactive, exact = forecasts(world, ego, plans)
    M = shared.num_objects
    for f in (reactive, exact):
        assert f.per_plan and f.num_plans == 5
        assert f.xy.shape == (5, DENSE_STEPS, M, 2) and f.speed.shape == f.heading.shape == (5, DENSE_STEPS, M)
        np.testing.assert_array_equal(f.length, shared.length)
        np.testing.assert_array_equal(f.kind, shared.kind)
        np.testing.assert_array_equal(f.expert_states, shared.expert_states)
        np.testing.assert_array_equal(f.xy[:, 0], np.repeat(shared.xy[None, 0], 5, axis=0))  # now is now
    with pytest.raises(ValueError, match=r"plans_world \(R, 8, 3\)"):
        ReactiveForecaster().forecast(world, ego, None, ExpertPlanner(20.0, False).plan(world, ego))


# -- MOBIL sees the ego ----------------------------------------------------------------------------------------------
def test_no_lane_change_in_front_of_the_ego_although_the_shared_future_has_one():
    # V (lane 2 at y = 8, 20 m/s, wants 30) is behind a slow car (12 m/s) and moves into lane 1 (y = 4) 70 m ahead
    # of the ego: the expert (an IDM driver) lets it in, but highway-env's MOBIL refuses a change whose new
    # follower is the ego (a plain Vehicle, no desired speed). Plan 0 keeps lane 1: V stays in lane 2. Plan 1
    # leaves for lane 0: V's next MOBIL check (1 s later) finds lane 1 free and V changes then.
    world, ego = scene([(170.0, 2, 20.0, 30.0), (205.0, 2, 12.0, 12.0)], ego_speed=20.0)
    plans = np.stack([straight_plan(ego, 0.0), straight_plan(ego, 0.0, dy=-4.0)])
    shared, reactive, exact = forecasts(world, ego, plans)
    v = 0
    assert shared.xy[-1, v, 1] < 4.5, "the shared future has V change into the ego's lane (y = 4)"
    assert exact.xy[0, -1, v, 1] == pytest.approx(8.0, abs=0.1), "highway-env: no change in front of the ego"
    assert reactive.xy[0, -1, v, 1] == pytest.approx(8.0, abs=0.1)
    assert exact.xy[1, -1, v, 1] < 5.0 and reactive.xy[1, -1, v, 1] < 5.0  # changed, later than in the shared
    assert reactive.xy[1, 20, v, 1] > shared.xy[20, v, 1] + 2.0
    np.testing.assert_allclose(reactive.xy[:, -1, v], exact.xy[:, -1, v], atol=1.0)


def test_a_lane_change_after_an_aborted_try_is_decided_where_the_try_left_the_lane():
    # the expert's future: V (lane 0, y = 0) leaves its lane at state 6 (0.2 m per state), aborts at 13 (1.4 m out),
    # turns back until 17 (0.6 m: not settled) and crosses into lane 1 (y = 4) at the second try. MOBIL decided at
    # state 6, so a plan whose ego is V's new follower on lane 1 from the start vetoes the change there; the plan
    # whose ego stays on lane 0 vetoes nothing
    from types import SimpleNamespace

    from editwm_env.forecast.lane_model import lane_changes

    T = DENSE_STEPS
    up = lambda n: np.full(n, 0.2)  # noqa: E731
    offset = np.concatenate([[0.0], np.cumsum(np.concatenate([np.zeros(6), up(7), -up(4), up(T - 18)]))])
    assert offset[6] == 0 and offset[13] == pytest.approx(1.4) and offset[17] == pytest.approx(0.6)
    lane = (offset > 2.0).astype(np.int64)[:, None]  # (T, 1): lane 1 once past the middle
    Rl = np.stack([offset, offset - 4.0])[:, :, None]  # (L, T, M): lateral position on each lane
    S = np.broadcast_to((50.0 + 2.0 * np.arange(T))[None, :, None], (2, T, 1)).copy()
    s_ego = 20.0 + 2.0 * np.arange(T)  # 30 m behind V
    Se = np.broadcast_to(s_ego, (2, 2, T)).copy()  # (L, R, T)
    Re = np.stack([np.stack([np.full(T, -4.0), np.zeros(T)]),  # plan 0: on lane 1
                   np.stack([np.zeros(T), np.full(T, 4.0)])], axis=1)  # plan 1: on lane 0
    params = traffic_params(1, target_speed=25.0)
    lanes = SimpleNamespace(half=np.array([3.0, 3.0]), segment=np.array([0, 0]))
    tgt, events, vetoes = lane_changes(lane, S, Rl, Se, Re, np.array([0]), params, lanes)
    assert [e[:4] for e in events] == [(0, 0, 1, 6)] and events[0][4] == 17  # first decision, the crossing try
    assert len(vetoes) == 1 and vetoes[0][:2] == (0, 0)
    assert vetoes[0][2].tolist() == [6, -1]
    assert (tgt[17:np.flatnonzero(lane[:, 0])[0], 0] == 1).all()  # steering to lane 1 during the crossing try
    # no aborted try: V arrives from the far side of lane 0 (a change from lane -1 settling, 2 m out), settles on
    # the centreline by state 10 and leaves for lane 1 at state 20: MOBIL decided there
    offset = np.concatenate([np.linspace(-2.0, 0.0, 11), np.zeros(9), 0.2 * np.arange(1, T - 19)])
    lane = (offset > 2.0).astype(np.int64)[:, None]
    Rl = np.stack([offset, offset - 4.0])[:, :, None]
    _, events, vetoes = lane_changes(lane, S, Rl, Se, Re, np.array([0]), params, lanes)
    assert [e[3:5] + e[6:] for e in events] == [(19, 19, True)] and vetoes[0][2].tolist() == [19, -1]


def test_a_plan_that_cuts_in_front_of_a_faster_car_makes_it_change_lanes_as_in_highway_env():
    # V (lane 0, y = 0, 25 m/s, wants 30) is 40 m behind the ego (lane 1, 20 m/s). In the expert's future the ego
    # keeps lane 1 and V keeps its free lane. Plans 1 and 2 move the ego into lane 0 in front of V: V's MOBIL, firing
    # every second on its own timer, then finds lane 1 free and better, and V changes to it (highway-env's exact
    # rollouts: y about 3.6 m at 4 s); the reactive futures must change it too, at the same time and as fast
    world, ego = scene([(60.0, 0, 25.0, 30.0)], ego_speed=20.0)
    plans = np.stack([straight_plan(ego, 0.0), straight_plan(ego, 0.0, dy=-4.0), straight_plan(ego, -1.0, dy=-4.0)])
    shared, reactive, exact = forecasts(world, ego, plans)
    v = 0
    assert np.abs(shared.xy[:, v, 1]).max() < 1e-9  # the shared future: V stays on lane 0
    np.testing.assert_array_equal(reactive.xy[0, :, v], shared.xy[:, v])  # plan 0 keeps the expert's lane
    for r in (1, 2):
        assert exact.xy[r, -1, v, 1] > 3.0, "highway-env: V changes to lane 1 behind the cut-in"
        moved = np.flatnonzero(np.abs(exact.xy[r, :, v, 1]) > 1e-6)[0]  # the state after MOBIL decided
        assert np.flatnonzero(np.abs(reactive.xy[r, :, v, 1]) > 1e-6)[0] == moved
        np.testing.assert_allclose(reactive.xy[r, :, v, 1], exact.xy[r, :, v, 1], atol=0.05)  # the steering's path
        np.testing.assert_allclose(reactive.xy[r, :, v, 0], exact.xy[r, :, v, 0], atol=0.3)
        np.testing.assert_allclose(reactive.heading[r, :, v], exact.heading[r, :, v], atol=0.02)  # constant v


def test_a_try_that_never_crosses_is_vetoed_then_made_when_mobil_fires_again_as_in_highway_env():
    # V (lane 0, 16 m/s, wants 30) is stuck behind a 10 m/s car; the expert (lane 1, 26 m/s, 90 m behind V) keeps
    # its lane. In the expert's future V starts into lane 1 and turns back 1.1 m out: a try that never crosses.
    # Plan 1 leaves lane 1 for lane 2: highway-env (exact) makes no try while that plan's ego is V's new follower,
    # and changes V into lane 1 when its MOBIL timer fires after the ego has gone (11 states later: a 1 s delay on
    # a timer advanced 0.1 s a sub-step); plan 0 keeps lane 1 and V stays. The reactive futures must do the same.
    world, ego = scene([(190.0, 0, 16.0, 30.0), (210.0, 0, 10.0, 10.0)], ego_speed=26.0)
    expert = ExpertPlanner(target_speed=30.0, enable_lane_change=False).plan(world, ego)
    plans = np.stack([straight_plan(ego, 0.0), straight_plan(ego, 0.0, dy=4.0)])
    shared = expert.world_future
    reactive = ReactiveForecaster().forecast(world, ego, plans, expert)
    exact = ExactForecaster().forecast(world, ego, plans, expert)
    v, y = 0, shared.xy[:, 0, 1]
    assert 0.5 < y.max() < 2.0 and y[-1] < 0.1, "the shared future: a try that turns back"
    for f in (exact, reactive):
        assert np.abs(f.xy[0, :, v, 1]).max() < 0.1  # plan 0: V stays on lane 0 (no excursion either)
        assert np.abs(f.xy[1, :20, v, 1]).max() < 1e-6 and f.xy[1, -1, v, 1] > 3.0  # plan 1: no try, then across
    start = [np.flatnonzero(f.xy[1, :, v, 1] > 1e-6)[0] for f in (exact, reactive)]
    assert start[0] == start[1]
    np.testing.assert_allclose(reactive.xy[1, :, v], exact.xy[1, :, v], atol=0.25)


def test_an_abort_is_the_experts_only_where_it_was_the_nearest_follower_and_no_one_else_brakes_too_hard():
    # V (object 0) tries for lane 1 over states 0..4 at s = 100 m; who is behind it on lane 1 decides whose the
    # abort was: the expert 20 m behind, alone -> the expert's; another car between them -> not; another car behind
    # the expert that V's cut-in would make brake hard (fast, close) -> not the expert's alone
    from types import SimpleNamespace

    from editwm_env.forecast.lane_model import aborted_by_expert

    T, w = 5, np.arange(5)
    lanes = SimpleNamespace(half=np.array([3.0, 3.0]), limit=np.array([np.inf, np.inf]))

    def case(others: list[tuple[float, float]]):  # others on lane 1: (s, speed)
        M = 1 + len(others)
        S = np.zeros((2, T, M))
        S[:, :, 0] = 100.0
        Rl = np.zeros((2, T, M))
        Rl[1, :, 0] = -3.5  # V on lane 0 (3.5 m from lane 1's centreline)
        Rl[0, :, 1:] = 4.0
        speed = np.full((T, M), 20.0)
        for j, (s_j, v_j) in enumerate(others, start=1):
            S[:, :, j], speed[:, j] = s_j, v_j
        lane = np.zeros((T, M), np.int64)
        lane[:, 1:] = 1
        params = traffic_params(M, target_speed=20.0)
        Sx, Rx = np.full((2, T), 80.0), np.zeros((2, T))
        Rx[0] = 4.0
        return aborted_by_expert(0, 1, w, lane, S, Rl, Sx, Rx, speed, np.zeros((T, M)), params, lanes)

    assert case([])  # the expert alone behind V on lane 1
    assert not case([(90.0, 20.0)])  # another car between the expert and V: its follower is not the expert
    assert case([(40.0, 20.0)])  # a slow-enough car 60 m behind: it would not brake hard
    assert not case([(70.0, 35.0)])  # a fast car 30 m behind V: it would brake hard -> V aborts anyway


def test_an_events_scripted_vehicle_brakes_for_a_plan_that_cuts_in_ahead_of_it():
    # V (lane 0, 22 m/s) is an event's ScriptedVehicle whose script holds 22 m/s but never accelerates it beyond
    # its IDM (as the CutIn and SuddenBrake scripts do: min(own, IDM)); MOBIL is off under a script. Plan 1 moves
    # the ego (lane 1, 20 m/s, 25 m ahead) into lane 0 ahead of V: highway-env brakes V for it; plan 0 keeps lane 1
    # and V keeps the shared future. Before, `reactive` kept every scripted vehicle on the shared future.
    from editwm_env.scenarios.events import Script, script_vehicle

    class Hold(Script):
        def longitudinal(self, vehicle, dt):
            return min(2.0 * (22.0 - vehicle.speed), float(vehicle.action["acceleration"]))

    world, ego = scene([(75.0, 0, 22.0, 30.0)], ego_speed=20.0)
    script_vehicle(world.road.vehicles[1], Hold(restore_target_speed=30.0, restore_lane_change=True))
    plans = np.stack([straight_plan(ego, 0.0), straight_plan(ego, -1.0, dy=-4.0)])
    shared, reactive, exact = forecasts(world, ego, plans)
    v = 0
    np.testing.assert_array_equal(reactive.xy[0, :, v], shared.xy[:, v])
    assert exact.speed[1, -1, v] < shared.speed[-1, v] - 3.0, "highway-env: V brakes behind the cut-in"
    assert reactive.speed[1, -1, v] < shared.speed[-1, v] - 3.0
    np.testing.assert_allclose(reactive.speed[1, :, v], exact.speed[1, :, v], atol=0.5)
    np.testing.assert_allclose(reactive.xy[1, :, v], exact.xy[1, :, v], atol=0.5)


def test_an_oncoming_vehicle_beyond_the_radius_brakes_for_a_plan_in_its_lane():
    # a two-way road: the ego (lane a->b, 30 m/s) and, 210 m ahead in the oncoming lane, V (b->a, 25 m/s): farther
    # than REACT_RADIUS, but they close 220 m in 4 s. Plan 1 moves the ego into V's lane: highway-env's IDM sees the
    # ego ahead of V on its lane and brakes it; the reactive future must too (before, V kept the shared future).
    from highway_env.road.lane import LineType, StraightLane

    from editwm_env.forecast.reactive import REACT_RADIUS

    net = RoadNetwork()
    net.add_lane("a", "b", StraightLane([0, 0], [2000, 0], line_types=(LineType.CONTINUOUS, LineType.STRIPED)))
    net.add_lane("b", "a", StraightLane([2000, 4], [0, 4], line_types=(LineType.NONE, LineType.CONTINUOUS)))
    road = Road(network=net, np_random=np.random.RandomState(0))
    ego = EgoVehicle(road, net.get_lane(("a", "b", 0)).position(500.0, 0), heading=0.0, speed=30.0)
    road.vehicles.append(ego)
    lane = net.get_lane(("b", "a", 0))
    v = TrafficVehicle(road, lane.position(2000.0 - 710.0, 0), heading=lane.heading_at(0.0), speed=25.0,
                       target_lane_index=("b", "a", 0), target_speed=25.0)
    road.vehicles.append(v)
    assert np.hypot(*(v.position - ego.position)) > REACT_RADIUS
    world = _World(road)
    plans = np.stack([straight_plan(ego, 0.0), straight_plan(ego, -2.0, dy=4.0)])
    shared, reactive, exact = forecasts(world, ego, plans)
    assert exact.speed[1, -1, 0] < shared.speed[-1, 0] - 3.0, "highway-env: V brakes for the ego in its lane"
    np.testing.assert_array_equal(reactive.xy[0, :, 0], shared.xy[:, 0])
    np.testing.assert_allclose(reactive.speed[1, :, 0], exact.speed[1, :, 0], atol=0.5)


# -- exact --------------------------------------------------------------------------------------------------------
def test_the_exact_rollouts_ego_is_the_metrics_simulated_plan():
    world, ego = scene([(300.0, 0, 20.0, 20.0)])
    cfg = TrackerConfig()
    plan = straight_plan(ego, 1.0, dy=-4.0)
    _, _, _, ego_states = rollout_plan(world, ego, plan, cfg, accel0=0.0)
    state = ego_state_of(ego)
    sim, _, _ = rollout(cfg, state[None], densify_plan(plan[None], state[:3], state[3]), accel0=0.0)
    np.testing.assert_allclose(ego_states, sim[0], atol=1e-9)
    assert ego_state_of(ego).tolist() == state.tolist()  # the real ego is not moved


# -- registry and env ------------------------------------------------------------------------------------------------
def test_the_registry_names_both_modes():
    assert FORECASTERS["reactive"] is ReactiveForecaster and FORECASTERS["exact"] is ExactForecaster
    assert make_forecaster("reactive").per_plan and make_forecaster("exact").per_plan


@pytest.mark.parametrize("mode", ["reactive", "exact"])
def test_the_env_scores_every_plan_against_its_own_future(mode):
    import gymnasium as gym

    import editwm_env  # noqa: F401  (registers the ids)

    env = gym.make("EditWM/Highway-v0", config={"forecast": mode, "privileged_info": True, "render_cameras": False,
                                                "scene": {"vehicles": 4}})
    _, info = env.reset(seed=3)
    u = env.unwrapped
    f = u.scoring_inputs().forecast
    assert f.per_plan and f.num_plans == 97
    _, reward, *_ = env.step(int(np.argmax(info["candidate_epdms"])))
    assert 0.0 <= reward <= 1.0 and u.scoring_inputs().forecast.num_plans == 97
    env.close()


def test_fidelity_benchmark_smoke(tmp_path):
    from benchmarks import forecast_fidelity

    out = tmp_path / "fidelity.json"
    tiny = json.dumps({"scene": {"vehicles": 6, "duration": 3.0, "warmup": 1.5}})  # decisions 0-5: a short drive
    s = forecast_fidelity.main(["--pairs", "4", "--plans-per-state", "2", "--states-per-episode", "1",
                                "--scenarios", "highway,merge", "--config", tiny, "--no-progress", "--json", str(out)])
    assert s["pairs"] == 4 and out.exists()
    for key in ("all/reactive", "all/expert"):
        assert 0.0 <= s[key]["nc_agreement"] <= 1.0 and 0.0 <= s[key]["ttc_agreement"] <= 1.0
        assert s[key]["err_median_m"] >= 0.0
    # the states an agent drives to: the oracle drives, the same pairs are drawn from its episodes
    s = forecast_fidelity.main(["--pairs", "2", "--plans-per-state", "2", "--states-per-episode", "1",
                                "--scenarios", "highway", "--config", tiny, "--no-progress", "--driver", "oracle"])
    assert s["pairs"] == 2 and s["driver"] == "oracle" and 0.0 <= s["all/reactive"]["nc_agreement"] <= 1.0


def test_oracle_modes_crosses_the_forecast_modes_with_the_filter_settings():
    from benchmarks.oracle_modes import Args, runs

    r = runs(Args(modes="expert,reactive", human_filters="expert_states,always", config='{"scene": {"vehicles": 5}}'))
    assert [name for name, _, _, _ in r] == ["expert_expert_states", "expert_always", "reactive_expert_states",
                                             "reactive_always"]
    assert r[1][1] == "expert" and r[1][2] == {"scene": {"vehicles": 5}, "forecast": "expert", "human_filter": "always"}
    assert [name for name, _, _, _ in runs(Args(modes="reactive"))] == ["reactive"]
    # a scenario that does not support a mode is left out of that mode's run only
    r = runs(Args(modes="expert,reactive", scenarios="highway,intersection"))
    assert [(name, scenarios) for name, _, _, scenarios in r] == [("expert", ["highway", "intersection"]),
                                                                  ("reactive", ["highway"])]
    with pytest.raises(SystemExit, match="supported by none"):
        runs(Args(modes="reactive", scenarios="intersection"))


@pytest.mark.parametrize("mode", ["reactive", "exact"])
def test_the_env_gives_its_tracker_config_to_forecasters_that_drive_the_ego(mode):
    from editwm_env.env import EditWMEnv

    env = EditWMEnv("highway", config={"forecast": mode, "tracker": {"min_lookahead": 4.0}})
    assert env._forecaster.tracker_cfg == env.config.tracker and env._forecaster.tracker_cfg.min_lookahead == 4.0
    env.close()


def test_no_lane_change_onto_a_forbidden_lane():
    # V (lane 1, 20 m/s, wants 30) is boxed in behind a slow car, lane 0 blocked close ahead; lane 2 is forbidden
    # (as Merge's ramp beside the main road), with the ego well ahead in it: highway-env's is_reachable_from never
    # reaches a forbidden lane, so V stays in lane 1 (y = 4) under every plan, as in the exact rollouts
    world, ego = scene([(170.0, 1, 20.0, 30.0), (200.0, 1, 12.0, 12.0), (176.0, 0, 12.0, 12.0)], ego_x=215.0,
                       ego_lane=2, ego_speed=25.0)
    world.road.network.get_lane(("0", "1", 2)).forbidden = True
    plans = np.stack([straight_plan(ego, 0.0), straight_plan(ego, 1.0), straight_plan(ego, -2.0)])
    shared, reactive, exact = forecasts(world, ego, plans)
    v = 0
    assert shared.xy[-1, v, 1] == pytest.approx(4.0, abs=0.1)
    for r in range(len(plans)):
        assert exact.xy[r, -1, v, 1] == pytest.approx(4.0, abs=0.1), "highway-env: no change onto the lane"
        assert reactive.xy[r, -1, v, 1] == pytest.approx(4.0, abs=0.1), r
