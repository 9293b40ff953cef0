"""EditWM/Intersection-v0: highway-env's junction with a routed ego (editwm_env.scenarios.intersection).

Same seed same episode (Gymnasium's checker runs on every id in tests/test_env.py), the driving command of the
route, candidates along the route (go ends on the exit lane, yield stops before the stop line), DDC inside the
junction, the expert through the junction without an at-fault collision, and the accelerated forecast on
highway-env's RegulatedRoad bit for bit.
Seeds 20000+ (tuning); the benchmark seeds 10000-10019 are never used here.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import SMALL_CONFIG, merge_config
from highway_env.vehicle.behavior import IDMVehicle

import editwm_env  # noqa: F401  (registers the ids)
from editwm_env.config import ConfigError, SceneConfig, from_dict
from editwm_env.core.tracker import TrackerConfig
from editwm_env.core.candidates import LATERAL_MODES, junction_profile_names
from editwm_env.core.frames import pose_ego_to_world
from editwm_env.core.roadmap import RoadMap
from editwm_env.core.route import COMMANDS
from editwm_env.core.scene import ego_state_of
from editwm_env.env import SCENARIO_DEFAULTS
from editwm_env.forecast import ExpertPlanner, run_forecast
from editwm_env.forecast.reactive import ReactiveForecaster
from editwm_env.forecast.fast_road import _ForecastNetwork
from editwm_env.scenarios import SceneWorld
from editwm_env.scenarios.intersection import DESTINATIONS, make_network

ENV_ID = "EditWM/Intersection-v0"
KEEP = LATERAL_MODES.index("keep")
FAST = {"observation": {"type": "kinematics"}, "render_cameras": False, "action_mode": "trajectory"}


def make(config=None, base=SMALL_CONFIG):
    return gym.make(ENV_ID, config=merge_config(base, config))


def seed_for(destination: str, start: int = 20000) -> int:
    """The first tuning seed whose ego route ends at ``destination`` (the scene is built at reset; no step)."""
    for seed in range(start, start + 200):
        env = gym.make(ENV_ID, config=merge_config(SMALL_CONFIG, FAST))
        env.reset(seed=seed)
        found = env.unwrapped.world.ego_route[-1][1] == destination
        env.close()
        if found:
            return seed
    raise AssertionError(f"no seed in 200 has destination {destination}")


def profile(name: str) -> int:
    """Column of a junction profile (e.g. 'yield@1.0m', 'go+0.0', 'creep@2.0') among the 16."""
    from editwm_env.config import CandidateConfig

    return junction_profile_names(CandidateConfig()).index(name)


def test_same_seed_same_episode():
    runs = []
    for _ in range(2):
        env = make({"action_mode": "trajectory"})
        obs, info = env.reset(seed=20003)
        steps = [(obs, None, info["expert_plan"])]
        for _ in range(6):
            obs, reward, term, trunc, info = env.step(info["expert_plan"])
            steps.append((obs, reward, info["expert_plan"]))
            if term or trunc:
                break
        runs.append((steps, [tuple(v.position) for v in env.unwrapped.world.road.vehicles]))
        env.close()
    (a, va), (b, vb) = runs
    assert va == vb
    for (oa, ra, pa), (ob, rb, pb) in zip(a, b, strict=True):
        assert ra == rb
        np.testing.assert_array_equal(pa, pb)
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k], err_msg=k)


def test_junction_traffic_keeps_highway_envs_rules():
    """The road is highway-env's RegulatedRoad with its network; traffic comes from several approaches with routes;
    its IDM constants stay on the scene's subclass (highway-env sets them on IDMVehicle for the whole process)."""
    from highway_env.road.regulation import RegulatedRoad

    before = (IDMVehicle.DISTANCE_WANTED, IDMVehicle.COMFORT_ACC_MAX, IDMVehicle.COMFORT_ACC_MIN)
    env = make(FAST)
    env.reset(seed=20001)
    world = env.unwrapped.world
    assert type(world.road) is RegulatedRoad
    net = make_network()
    assert {(a, b) for a, t in world.road.network.graph.items() for b in t} == \
        {(a, b) for a, t in net.graph.items() for b in t}
    others = [v for v in world.road.vehicles if v is not world.ego]
    assert others and all(v.route for v in others)
    assert len({v.route[0][0] for v in others}) >= 2  # more than one approach
    assert all(v.DISTANCE_WANTED == 7.0 and v.COMFORT_ACC_MAX == 6.0 for v in others)
    assert (IDMVehicle.DISTANCE_WANTED, IDMVehicle.COMFORT_ACC_MAX, IDMVehicle.COMFORT_ACC_MIN) == before
    env.close()


@pytest.mark.parametrize("destination", sorted(DESTINATIONS))
def test_command_matches_the_route(destination):
    seed = seed_for(destination)
    env = make(FAST)
    obs, _ = env.reset(seed=seed)
    route = env.unwrapped.world.ego_route
    assert route[0] == ("o0", "ir0", 0) and route[-1][1] == destination
    want = np.zeros(len(COMMANDS), dtype=np.float32)
    want[COMMANDS.index(DESTINATIONS[destination])] = 1.0
    np.testing.assert_array_equal(obs["ego"][4:8], want)
    env.close()


def _route_frame(env):
    u = env.unwrapped
    return u.roadmap.route_path, ego_state_of(u.world.ego)


THROUGH = {20001: "o3", 20002: "o2", 20007: "o1"}
"""Tuning seeds of the default scene whose expert gets through the junction in 15 s, one per destination (in others
it waits behind traffic, or a wreck: highway-env's drivers do collide with each other at the junction)."""


@pytest.mark.parametrize("seed", sorted(THROUGH))  # right, straight, left
def test_expert_drives_through_on_the_route(seed):
    """The expert's 15 s episode to each destination (one episode checks both halves; each costs ~10 s):

    * it gets through the junction without a collision (the episode reaches its time limit) and never drives
      against traffic (DDC 1);
    * on the way, keep-mode go plans end on the route (the exit lane once they reach it), yield plans stop before
      the stop line while the ego approaches it, every plan is one of 96."""
    env = gym.make(ENV_ID, config={**FAST, "scene": {"duration": 15.0}})
    obs, info = env.reset(seed=seed)
    assert env.unwrapped.world.ego_route[-1][1] == THROUGH[seed]
    exit_lane = env.unwrapped.world.ego_route[-1]
    net = env.unwrapped.world.road.network
    go = KEEP * 16 + profile("go+3.0")
    yield_1m = KEEP * 16 + profile("yield@1.0m")
    reached_exit = checked_yield = False
    ddc = []
    while True:
        path, state = _route_frame(env)
        assert obs["candidates"].shape == (96, 8, 3)
        world = pose_ego_to_world(obs["candidates"].astype(np.float64), state[:2], state[2])
        s_end, r_end = path.local_coordinates(world[go, -1, :2])
        assert abs(r_end) < 0.3, f"the go plan ends {r_end:.2f} m off the route"
        entry, leave = path.junction_span
        if s_end > leave + 5.0:
            s, r = net.get_lane(exit_lane).local_coordinates(world[go, -1, :2])
            assert 0.0 <= s and abs(r) < 0.3
            reached_exit = True
        s0 = float(path.local_coordinates(state[:2])[0])
        v = state[3]
        if entry - 1.0 - (s0 + 2.5) >= v**2 / 8.0 + 0.5 * v and v > 1.0:  # approaching the line, room to stop
            s_yield = path.local_coordinates(world[yield_1m, :, :2])[0]
            assert s_yield.max() + 2.5 <= entry - 1.0 + 0.3, "a yield plan crosses the stop line"
            checked_yield = True
        obs, _, term, trunc, info = env.step(info["expert_plan"])
        ddc.append(info["metrics"]["DDC"])
        if term or trunc:
            break
    assert reached_exit and checked_yield
    assert info["termination"] == "time_limit", info["collision"]
    u = env.unwrapped
    s_end = float(u.roadmap.route_path.local_coordinates(u.world.ego.position)[0])
    assert s_end > u.roadmap.route_path.junction_span[1], "the expert did not get through the junction"
    assert min(ddc) == 1.0
    env.close()


def test_ddc_ignores_the_junction_connectors():
    """Inside the junction lanes of every direction overlap: the connectors never make the ego oncoming; on the
    exit of the other direction it is."""
    net = make_network()
    junction = [(a, b, 0) for a, t in net.graph.items() for b in t if a.startswith("ir") and b.startswith("il")]
    plain, routed = RoadMap.from_network(net), RoadMap.from_network(net, junction=junction)
    straight = net.get_lane(("ir0", "il2", 0))
    s = np.linspace(0.0, straight.length, 50)
    xy = np.array([straight.position(si, 0.0) for si in s])
    heading = np.full(len(s), straight.heading_at(0.0))
    assert plain.opposite_direction_cover(xy, heading).any()  # opposing connectors cross the straight one
    assert not routed.opposite_direction_cover(xy, heading).any()
    oncoming = net.get_lane(("il0", "o0", 0))  # beside the ego's approach, the other way
    p = oncoming.position(20.0, 0.0)[None]
    assert routed.opposite_direction_cover(p, np.array([straight.heading_at(0.0)])).all()


def test_reactive_forecast_is_refused_at_make_and_by_the_forecaster():
    with pytest.raises(ConfigError, match="'reactive' is not available on scenario 'intersection'.*expert, exact"):
        make({"forecast": "reactive", **FAST})
    # the forecaster's own guard, for a road it does not model (a scenario that did not declare its forecasts)
    world = _world(20000)
    expert = ExpertPlanner(10.0, False).plan(world, world.ego)
    plans = np.repeat(expert.plan_world()[None], 2, axis=0)
    with pytest.raises(NotImplementedError, match="RegulatedRoad"):
        ReactiveForecaster(TrackerConfig()).forecast(world, world.ego, plans, expert)


def _world(seed: int, vehicles: int = 14) -> SceneWorld:
    world = SceneWorld(from_dict(SceneConfig, {**SCENARIO_DEFAULTS["intersection"], "vehicles": vehicles}))
    world.reset(seed=seed)
    return world


@pytest.mark.parametrize("seed", [20000, 20001])
def test_accelerated_forecast_is_highway_envs_bit_for_bit(seed):
    """The accelerated copy of the RegulatedRoad (memoised conflict predictions, circle bounds) rolls exactly
    highway-env's loop on a deep copy of the world, junction rules included."""
    world = _world(seed)
    sc = world.scene
    intent = None
    for _ in range(4):
        for _ in range(10):  # 1 s of the real world (its traffic hook included)
            world.road.act()
            world.road.step(0.1)
            world.steps += 1
            world.after_substep()
        args = (world, world.ego, sc.expert_target_speed, sc.lane_change_expert, intent)
        ref, i_ref = run_forecast(*args, prune_margin=None, accelerated=False)
        acc, i_acc = run_forecast(*args, prune_margin=None)
        for k in ("xy", "heading", "speed", "expert_states"):
            assert np.array_equal(getattr(ref, k), getattr(acc, k)), k
        assert i_ref == i_acc
        intent = i_acc
    world.close()


def test_the_expert_plans_along_its_exit_beyond_the_end_of_its_route():
    """At the end of the exit road the expert follows the exit lane's extension, as the candidates do; highway-env's
    lane switch would take the leg's inbound lane from the same end node: a U-turn plan (120 deg within 4 s on
    seed 9009 of a 30 s episode, which the env refused when the expert drove)."""
    world = _world(20000, vehicles=4)
    ego, exit_index = world.ego, world.ego_route[-1]
    lane = world.road.network.get_lane(exit_index)
    ego.position = lane.position(lane.length - 3.0, 0.0)
    ego.heading, ego.speed = float(lane.heading_at(lane.length - 3.0)), 10.0
    ego.on_state_update()
    sc = world.scene
    forecast, _ = run_forecast(world, ego, sc.expert_target_speed, sc.lane_change_expert, None)
    plan = forecast.expert_plan_ego()  # (8, 3) x forward, y left, heading
    assert np.abs(plan[:, 2]).max() < np.radians(5.0), np.degrees(plan[:, 2])
    assert np.abs(plan[:, 1]).max() < 0.5 and (np.diff(plan[:, 0]) > 0).all()  # straight on, forward
    world.close()


def test_closest_lane_with_circle_bounds_matches_highway_env():
    network = make_network()
    fast = _ForecastNetwork(network)
    rng = np.random.default_rng(0)
    for lane in network.lanes_list():
        for s in rng.uniform(-5.0, lane.length + 5.0, 25):
            p = lane.position(s, float(rng.choice([-3.0, -1.0, 0.0, 1.0, 3.0])))
            for heading in (None, 0.0, np.pi / 2, float(rng.uniform(-np.pi, np.pi))):
                assert fast.get_closest_lane_index(p, heading) == network.get_closest_lane_index(p, heading)


def test_traffic_arrives_behind_and_leaves():
    """highway-env's spawning (once a second, at the start of a random approach) brings traffic behind the ego on
    its approach; a vehicle at the end of its exit leaves (highway-env's _clear_vehicles rule)."""
    from editwm_env.scenarios.intersection import Traffic

    env = gym.make(ENV_ID, config={**FAST, "scene": {"duration": 15.0}})
    obs, info = env.reset(seed=20002)
    world = env.unwrapped.world
    n_start = len(world.road.vehicles)
    behind = False
    while True:
        ego = world.ego
        for v in world.road.vehicles:
            if v is not ego and v.lane_index == ("o0", "ir0", 0):
                behind |= bool(v.position[1] > ego.position[1] + 5.0)  # the approach runs towards -y
        obs, _, term, trunc, info = env.step(info["expert_plan"])
        if term or trunc:
            break
    assert behind, "no vehicle ever came up behind the ego on its approach"
    assert len(world.road.vehicles) > n_start
    leaving = next(v for v in world.road.vehicles if v is not world.ego)
    exit_lane = world.road.network.get_lane(("il1", "o1", 0))
    leaving.position = exit_lane.position(exit_lane.length - 5.0, 0.0)
    leaving.heading = exit_lane.heading_at(exit_lane.length - 5.0)
    leaving.on_state_update()
    world.steps = 10 * (world.steps // 10 + 1)  # the hook acts once a second
    Traffic()(world)
    assert leaving not in world.road.vehicles and world.ego in world.road.vehicles
    env.close()


def test_junction_box_is_drivable_but_no_lane():
    """A right turn's inner rear corner sweeps the junction's corner, which no lane strip covers: the box makes it
    drivable (DAC, realised off-road) without making it a lane (straddling unchanged)."""
    from editwm_env.metrics.geometry import ego_areas
    from editwm_env.scenarios.intersection import JUNCTION_BOX

    net = make_network()
    corner = np.array([[[[4.9, 7.7], [4.0, 9.0], [5.5, 6.5], [6.0, 8.0]]]])  # (1, 1, 4, 2) inside the right turn
    lanes_only, boxed = RoadMap.from_network(net), RoadMap.from_network(net, areas=[JUNCTION_BOX])
    assert not lanes_only.drivable(corner[0, 0, 0]) and boxed.drivable(corner[0, 0, 0])
    a, b = ego_areas(corner, lanes_only), ego_areas(corner, boxed)
    assert a.off_road.all() and not b.off_road.any()
    np.testing.assert_array_equal(a.straddling, b.straddling)
    assert not boxed.drivable(np.array([20.0, 20.0]))  # beyond the box and the lanes: grass
