"""EditWM/Roundabout-v0: highway-env's two-lane roundabout with a routed ego (editwm_env.scenarios.roundabout).

Same seed same episode (Gymnasium's checker runs on every id in tests/test_env.py), the network and traffic of
highway-env (its IDM constants untouched), the driving command per exit, candidates along the route, the expert
through the roundabout without an at-fault collision, and the accelerated forecast on the RegulatedRoad bit for bit.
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
from editwm_env.core.candidates import LATERAL_MODES, junction_profile_names
from editwm_env.core.frames import pose_ego_to_world
from editwm_env.core.route import COMMANDS, route_command
from editwm_env.core.scene import ego_state_of
from editwm_env.env import SCENARIO_DEFAULTS
from editwm_env.forecast import run_forecast
from editwm_env.scenarios import SceneWorld
from editwm_env.scenarios.roundabout import DESTINATIONS, make_network

ENV_ID = "EditWM/Roundabout-v0"
KEEP = LATERAL_MODES.index("keep")
FAST = {"observation": {"type": "kinematics"}, "render_cameras": False, "action_mode": "trajectory"}
THROUGH = {20002: "exr", 20007: "nxr", 20006: "wxr"}
"""Tuning seeds of the default scene whose expert leaves the roundabout in 15 s, one per exit."""


def make(config=None, base=SMALL_CONFIG):
    return gym.make(ENV_ID, config=merge_config(base, config))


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


def test_network_and_traffic_are_highway_envs():
    """The network is highway-env's RoundaboutGenericEnv's (lane for lane, the ring's priority added); traffic has
    routes to exit roads; IDMVehicle's constants are untouched."""
    from highway_env.envs.roundabout_env import RoundaboutGenericEnv
    from highway_env.road.regulation import RegulatedRoad

    from editwm_env.scenarios.regulation import EntryYieldRoad

    before = (IDMVehicle.DISTANCE_WANTED, IDMVehicle.COMFORT_ACC_MAX, IDMVehicle.COMFORT_ACC_MIN)
    ref = RoundaboutGenericEnv()
    ref.reset(seed=0)
    ours = make_network()
    ref_net = ref.road.network
    assert {(a, b, len(t[b])) for a, t in ours.graph.items() for b in t} == \
        {(a, b, len(t[b])) for a, t in ref_net.graph.items() for b in t}
    for a, tos in ref_net.graph.items():
        for b, lanes in tos.items():
            for i, lane in enumerate(lanes):
                mine = ours.get_lane((a, b, i))
                for s in np.linspace(0.0, lane.length, 7):
                    np.testing.assert_allclose(mine.position(s, 0.0), lane.position(s, 0.0), atol=1e-9)
                assert mine.priority == (1 if a in "se ex ee nx ne wx we sx".split() and
                                         b in "se ex ee nx ne wx we sx".split() else 0)
    ref.close()
    env = make(FAST)
    env.reset(seed=20001)
    world = env.unwrapped.world
    assert type(world.road) is EntryYieldRoad and issubclass(EntryYieldRoad, RegulatedRoad)
    others = [v for v in world.road.vehicles if v is not world.ego]
    assert others and all(v.route and v.route[-1][1].endswith("xr") for v in others)
    assert (IDMVehicle.DISTANCE_WANTED, IDMVehicle.COMFORT_ACC_MAX, IDMVehicle.COMFORT_ACC_MIN) == before
    env.close()


def seed_for(destination: str, start: int = 20000) -> int:
    for seed in range(start, start + 100):
        env = gym.make(ENV_ID, config=merge_config(SMALL_CONFIG, FAST))
        env.reset(seed=seed)
        found = env.unwrapped.world.ego_route[-1][1] == destination
        env.close()
        if found:
            return seed
    raise AssertionError(f"no seed in 100 has destination {destination}")


@pytest.mark.parametrize("destination", sorted(DESTINATIONS))
def test_command_matches_the_exit(destination):
    """First exit right, second straight, third left, until the ego has left the ring."""
    env = make(FAST)
    obs, _ = env.reset(seed=seed_for(destination))
    route = env.unwrapped.world.ego_route
    assert route[0] == ("ser", "ses", 0) and route[-1][1] == destination
    want = np.zeros(len(COMMANDS), dtype=np.float32)
    want[COMMANDS.index(DESTINATIONS[destination])] = 1.0
    np.testing.assert_array_equal(obs["ego"][4:8], want)
    path = env.unwrapped.roadmap.route_path
    entry, leave = path.junction_span
    assert route_command(path, (entry + leave) / 2) == DESTINATIONS[destination]
    assert route_command(path, leave + 1.0) == "straight"
    env.close()


def _profile(name: str) -> int:
    from editwm_env.config import CandidateConfig

    return junction_profile_names(CandidateConfig()).index(name)


@pytest.mark.parametrize("seed", sorted(THROUGH))  # right, straight, left
def test_expert_drives_through_on_the_route(seed):
    """The expert's 15 s episode to each exit (one episode checks both halves; each costs ~7 s):

    * it leaves the roundabout without a collision (the episode reaches its time limit), never off the drivable
      area nor against traffic (DAC, DDC 1);
    * on the way, keep-mode go plans end on the route, yield plans stop before the ring while the ego approaches
      it, every plan is one of 96."""
    env = gym.make(ENV_ID, config=FAST)
    obs, info = env.reset(seed=seed)
    assert env.unwrapped.world.ego_route[-1][1] == THROUGH[seed]
    go = KEEP * 16 + _profile("go+3.0")
    yield_1m = KEEP * 16 + _profile("yield@1.0m")
    checked_yield = on_ring = False
    ddc, dac = [], []
    u = env.unwrapped
    path = u.roadmap.route_path
    while True:
        state = ego_state_of(u.world.ego)
        assert obs["candidates"].shape == (96, 8, 3)
        world = pose_ego_to_world(obs["candidates"].astype(np.float64), state[:2], state[2])
        s_end, r_end = path.local_coordinates(world[go, -1, :2])
        assert abs(r_end) < 0.3, f"the go plan ends {r_end:.2f} m off the route"
        entry, leave = path.junction_span
        on_ring |= bool(entry < s_end < leave)
        s0 = float(path.local_coordinates(state[:2])[0])
        v = state[3]
        if entry - 1.0 - (s0 + 2.5) >= v**2 / 8.0 + 0.5 * v and v > 1.0:
            s_yield = path.local_coordinates(world[yield_1m, :, :2])[0]
            assert s_yield.max() + 2.5 <= entry - 1.0 + 0.3, "a yield plan enters the ring"
            checked_yield = True
        obs, _, term, trunc, info = env.step(info["expert_plan"])
        ddc.append(info["metrics"]["DDC"])
        dac.append(info["metrics"]["DAC"])
        if term or trunc:
            break
    assert checked_yield and on_ring
    assert info["termination"] == "time_limit", info["collision"]
    s_end = float(path.local_coordinates(u.world.ego.position)[0])
    assert s_end > path.junction_span[1], "the expert did not leave the roundabout"
    assert min(ddc) == 1.0 and min(dac) == 1.0
    env.close()


def test_reactive_forecast_is_refused():
    with pytest.raises(ConfigError, match="'reactive' is not available on scenario 'roundabout'.*expert, exact"):
        make({"forecast": "reactive", **FAST})


def _world(seed: int, vehicles: int = 8) -> SceneWorld:
    world = SceneWorld(from_dict(SceneConfig, {**SCENARIO_DEFAULTS["roundabout"], "vehicles": vehicles}))
    world.reset(seed=seed)
    return world


@pytest.mark.parametrize("seed", [20000, 20001])
def test_accelerated_forecast_is_highway_envs_bit_for_bit(seed):
    """The accelerated copy of the roundabout's RegulatedRoad rolls exactly highway-env's loop on a deep copy."""
    world = _world(seed)
    sc = world.scene
    intent = None
    for _ in range(4):
        for _ in range(10):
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


def test_prediction_on_the_outer_ring_lane():
    """highway-env's constant-speed prediction fails on the outer ring lane before a one-lane exit (IndexError);
    the scene's vehicles predict along their exit."""
    from editwm_env.scenarios import roundabout

    world = _world(20000)
    v = roundabout.RoundaboutVehicle.make_on_lane(world.road, ("se", "ex", 1), longitudinal=10.0, speed=10.0)
    v.plan_route_to("exr")
    pos, _ = v.predict_trajectory_constant_speed(np.arange(0.25, 3.0, 0.25))
    lane = world.road.network.get_lane(("ex", "exs", 0))
    assert lane.distance(pos[-1]) < 1e-6
    world.close()


def test_flares_pave_the_kinks_not_the_islands():
    """A car's outer corner beyond the ring's edge just after the south entry / before the east exit is drivable
    (the flares); the island between the south entry and exit, and the middle of the ring, are not."""
    from editwm_env.core.roadmap import RoadMap
    from editwm_env.scenarios.roundabout import FLARES

    net = make_network()
    lanes_only, paved = RoadMap.from_network(net), RoadMap.from_network(net, areas=FLARES)
    kinks = np.array([[12.2, 23.5], [14.2, 21.9], [23.6, 12.4], [12.7, -22.7], [-24.6, -11.9]])
    assert not lanes_only.drivable(kinks).any() and paved.drivable(kinks).all()
    grass = np.array([[0.0, 27.5], [0.0, 0.0], [0.0, 35.0]])  # the south island, the ring's centre, between roads
    assert not paved.drivable(grass).any()


def _entry_scene(road_cls, ring_lane, ring_s):
    """A yielder stopped on the south entry (its centre 6 m before the ring) with its desired speed 8 m/s, and a
    ring car at 12 m/s on the outer ring lane at ``ring_lane``/``ring_s``, routed past the entry to the east exit."""
    from editwm_env.scenarios import roundabout

    net = make_network()
    road = road_cls(network=net, np_random=np.random.default_rng(0), record_history=False,
                    neighbour_vehicles_connected_lanes=True)
    entry = net.get_lane(("ses", "se", 0))
    yielder = roundabout.RoundaboutVehicle.make_on_lane(road, ("ses", "se", 0), longitudinal=entry.length - 6.0,
                                                        speed=0.0)
    yielder.plan_route_to("nxr")
    yielder.yield_resume_speed, yielder.target_speed, yielder.color = 8.0, 0, None
    yielder.is_yielding, yielder.yield_timer = True, 0
    ring = roundabout.RoundaboutVehicle.make_on_lane(road, ring_lane, longitudinal=ring_s, speed=12.0)
    ring.plan_route_to("exr")
    road.vehicles += [yielder, ring]
    return road, yielder


def test_a_stopped_yielder_waits_until_the_ring_car_has_passed():
    """Known answer, one rule check: a yielder stopped at the entry with a ring car 16 m (1.3 s) before the entry.
    highway-env's RegulatedRoad predicts the yielder standing, sees no conflict and releases it (desired speed: the
    lane's 20 m/s limit), so it would accelerate into the ring in front of the car; the EntryYieldRoad predicts it
    going (0 -> 8 m/s at 3 m/s^2) and keeps it yielding. Once the ring car is 8 m past the entry the yielder is
    released to its own 8 m/s."""
    from highway_env.road.regulation import RegulatedRoad

    from editwm_env.scenarios.regulation import EntryYieldRoad

    road, yielder = _entry_scene(RegulatedRoad, ("sx", "se", 1), 4.0)
    road.enforce_road_rules()
    assert not yielder.is_yielding and yielder.target_speed == 20.0
    road, yielder = _entry_scene(EntryYieldRoad, ("sx", "se", 1), 4.0)
    road.enforce_road_rules()
    assert yielder.is_yielding and yielder.target_speed == 0
    road, yielder = _entry_scene(EntryYieldRoad, ("se", "ex", 1), 8.0)
    road.enforce_road_rules()
    assert not yielder.is_yielding and yielder.target_speed == 8.0


def test_go_distances():
    from editwm_env.scenarios.regulation import go_distances

    t = np.array([0.5, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(go_distances(0.0, 8.0, 2.0, t), [0.25, 1.0, 4.0, 9.0])
    np.testing.assert_allclose(go_distances(6.0, 8.0, 2.0, t), [3.25, 7.0, 15.0, 23.0])  # 8 m/s from t = 1 s
    np.testing.assert_array_equal(go_distances(9.0, 8.0, 2.0, t), 9.0 * t)  # faster than its go speed: constant


def test_expert_yields_to_the_ring_car_on_seed_20016():
    """Known answer (tuning seed 20016): with highway-env's yield the expert came on at 7-8 m/s and hit the ring car
    passing the entry at 12.7 m/s (at fault, t = 3.3 s). Now it stops before the ring and lets it pass."""
    env = gym.make(ENV_ID, config=FAST)
    obs, info = env.reset(seed=20016)
    for _ in range(12):  # 6 s
        obs, _, term, trunc, info = env.step(info["expert_plan"])
        assert not env.unwrapped.world.ego.crashed, info.get("collision")
        if term or trunc:
            break
    env.close()
