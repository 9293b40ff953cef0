"""The vectorised look-ahead (editwm_env/forecast/vector_road.py) is the accelerated road's, bit for bit where
numpy's array math is its scalar math (probed; otherwise within rounding), on every road it applies to, crashes,
lane ends and ties included; everywhere else it declines and the accelerated road rolls; the world is untouched.

The accelerated road is itself checked against highway-env's own loop in test_forecast.py, so equality here is
equality with highway-env."""

from __future__ import annotations

import numpy as np
import pytest

import editwm_env  # noqa: F401
from editwm_env.config import SceneConfig, from_dict
from editwm_env.env import SCENARIO_DEFAULTS
from editwm_env.forecast import run_forecast
from editwm_env.forecast import rollout as rollout_module
from editwm_env.forecast.vector_road import _rollout, array_math_is_scalar_math, supports, vector_forecast
from editwm_env.scenarios import SceneWorld
from test_forecast import assert_same_snapshot, bitwise_equal, world_snapshot

VECTOR_SCENARIOS = ("highway", "merge", "two_way", "cut_in", "sudden_brake")


def world_of(scenario: str, seed: int, vehicles: int = 30, **scene) -> SceneWorld:
    cfg = from_dict(SceneConfig, {**SCENARIO_DEFAULTS[scenario], "vehicles": vehicles, **scene})
    world = SceneWorld(cfg)
    world.reset(seed=seed)
    return world


def args_of(world, intent=None) -> tuple:
    sc = world.scene
    return (world, world.ego, sc.expert_target_speed, sc.lane_change_expert, intent)


def assert_same(accelerated, vectorised, label: str) -> None:
    f_acc, i_acc = accelerated
    assert vectorised is not None, f"{label}: the vectorised rollout declined a road it supports"
    f_vec, i_vec = vectorised
    if array_math_is_scalar_math():
        assert bitwise_equal(f_acc, f_vec), f"{label}: vectorised forecast differs from the accelerated road's"
    else:  # this CPU's SIMD math rounds differently in the last bit: the same forecast up to rounding
        for k in ("xy", "heading", "speed", "expert_states"):
            np.testing.assert_allclose(getattr(f_vec, k), getattr(f_acc, k), rtol=0, atol=1e-6, err_msg=label)
    assert i_vec == i_acc, f"{label}: expert intent {i_vec} != {i_acc}"


def rolls_as_accelerated(world, label: str):
    """Assert the vectorised rollout of ``world``'s expert forecast is the accelerated road's; returns its final
    traffic arrays (crash flags, contact counts)."""
    args = args_of(world)
    done = _rollout(*args)
    assert_same(run_forecast(*args, prune_margin=None, vectorised=False), done and done[:2], label)
    return done[2]


@pytest.mark.parametrize("scenario", VECTOR_SCENARIOS)
def test_vectorised_forecast_is_the_accelerated_roads(scenario):
    """Every 1 s of two dense worlds per scenario (the ego on highway-env's own loop in between, the intent
    carried): vectorised == accelerated, and the world is not modified."""
    checked = 0
    for seed in (0, 1):
        world = world_of(scenario, seed)
        assert supports(world, world.ego)
        intent = None
        for t in range(5):
            for _ in range(10):
                world.road.act()
                world.road.step(0.1)
            args = args_of(world, intent)
            before = world_snapshot(world)
            acc = run_forecast(*args, prune_margin=None, vectorised=False)
            vec = vector_forecast(*args)
            assert_same_snapshot(before, world_snapshot(world))
            assert_same(acc, vec, f"{scenario} seed {seed} t {t + 1} s")
            intent = acc[1]
            checked += 1
        world.close()
    assert checked == 10


def test_lane_ends_and_u_turns_match():
    """TwoWay's oncoming lane ends at x = 0, where highway-env's follow_road sends a vehicle onto the other road
    (a U-turn): a vehicle placed 3 m before that end, and one before the far end, roll as on the accelerated road."""
    world = world_of("two_way", seed=3, vehicles=8)
    road = world.road
    oncoming = [v for v in road.vehicles if v is not world.ego and v.lane_index[:2] == ("b", "a")]
    forward = [v for v in road.vehicles if v is not world.ego and v.lane_index[:2] == ("a", "b")]
    assert oncoming and forward
    oncoming[0].position = np.array([3.0, 0.0])
    forward[0].position = np.array([road.network.get_lane(forward[0].lane_index).length - 4.0,
                                    forward[0].position[1]])
    for v in (oncoming[0], forward[0]):
        v.on_state_update()
    rolls_as_accelerated(world, "lane ends")


def test_crashes_and_impacts_match():
    """Vehicles placed from overlapping to just beyond highway-env's collision pre-check, around the ego and
    around each other: crashes (the expert's plan stopping where it crashed), impacts and the crashed vehicles'
    braking roll as on the accelerated road; the placements produce crashes in part of the trials only."""
    rng = np.random.default_rng(0)
    crashes = impacts = 0
    for trial in range(24):
        world = world_of("highway", seed=trial, vehicles=6)
        v = [x for x in world.road.vehicles if x is not world.ego]
        anchor = world.ego if trial % 2 == 0 else v[0]
        reach = anchor.diagonal + anchor.speed * 0.4
        angle = rng.uniform(0.0, 2 * np.pi)
        v[1].position = anchor.position + rng.uniform(1.0, reach + 2.0) * np.array([np.cos(angle), np.sin(angle)])
        v[1].heading = anchor.heading + rng.normal(0.0, 0.2)
        v[1].speed = anchor.speed + rng.uniform(-8.0, 2.0)
        v[2].position = v[1].position + rng.uniform(-7.0, 7.0, 2)
        for x in (v[1], v[2]):
            x.on_state_update()
        sim = rolls_as_accelerated(world, f"trial {trial}")
        crashes += sim.contacts["intersecting"] > 0
        impacts += sim.contacts["will_intersect"] > 0
        world.close()
    assert 3 <= crashes <= 21 and impacts >= 3, f"{crashes} of 24 trials crashed ({impacts} with an impact): " \
        "the placements miss the band"


def test_the_ramp_and_its_obstacle_match():
    """Merge: vehicles on the sine lane, one driving at the obstacle at the ramp's end (an impact that is the
    whole transition, both crashed), one placed overlapping it: as on the accelerated road."""
    crashes = 0
    for trial in range(6):
        world = world_of("merge", seed=trial, vehicles=10)
        road = world.road
        obstacle = road.objects[0]
        ramp = [v for v in road.vehicles if v is not world.ego and v.lane_index[:2] == ("j", "k")]
        assert ramp
        v = ramp[0]
        v.position = obstacle.position + np.array([-(6.0 + 3.0 * trial), 0.0])
        v.heading, v.speed = 0.0, 12.0
        v.on_state_update()
        v.target_lane_index = v.lane_index
        if trial % 2:
            w = next(x for x in road.vehicles if x is not world.ego and x is not v)
            w.position = obstacle.position + np.array([1.0, 0.5])
            w.on_state_update()
        sim = rolls_as_accelerated(world, f"merge trial {trial}")
        crashes += sim.contacts["obstacle"] > 0
        world.close()
    assert crashes >= 2, f"only {crashes} of 6 trials hit the obstacle: the placements miss"


def beside_the_ramp(seed: int = 0):
    """Merge: a driver on the main lane beside the ramp (a forbidden lane), boxed in by slower cars ahead in its own
    lane and close ahead in the one to its left, the ramp clear: MOBIL would move it onto the ramp, but highway-env's
    is_reachable_from never reaches a forbidden lane. Returns the world and the driver."""
    world = world_of("merge", seed=seed, vehicles=4)
    road, ego = world.road, world.ego
    ramp = next(ix for ix in road.network.lanes_dict() if road.network.get_lane(ix).forbidden and ix[:2] == ("b", "c"))
    beside = (ramp[0], ramp[1], ramp[2] - 1)
    mover, *slow = [v for v in road.vehicles if v is not ego][:3]
    road.vehicles = [ego, mover, *slow]
    placements = ((mover, beside, 5.0, 25.0), (slow[0], beside, 30.0, 12.0),
                  (slow[1], (beside[0], beside[1], beside[2] - 1), 10.0, 12.0))
    for v, lane, s, speed in placements:
        v.position, v.heading, v.speed = road.network.get_lane(lane).position(s, 0.0), 0.0, speed
        v.on_state_update()
        v.target_lane_index = v.lane_index
    assert mover.lane_index == beside and not road.network.get_lane(ramp).is_reachable_from(mover.position)
    mover.timer = mover.LANE_CHANGE_DELAY + 0.05  # its lane-change policy fires on the first sub-step
    ego.position = road.network.get_lane(("a", "b", 0)).position(100.0, 0.0)
    ego.on_state_update()
    return world, mover


def test_a_forbidden_lane_is_never_changed_into():
    """The ramp beside Merge's main road: the vectorised forecast keeps the boxed-in driver off it, as the
    accelerated road (highway-env's loop) does, and the driver does change lanes where a lane is allowed."""
    world, mover = beside_the_ramp()
    rolls_as_accelerated(world, "merge: a driver beside the ramp")
    world.close()


def test_ties_in_the_neighbour_search_match():
    """A vehicle exactly level with another in the next lane, and one exactly on another: highway-env's tie rules
    (the last equal front, the first equal rear) hold."""
    world = world_of("highway", seed=5, vehicles=10)
    road = world.road
    a, b, c = road.vehicles[1], road.vehicles[2], road.vehicles[3]
    b.position = a.position + np.array([0.0, 4.0])
    c.position = a.position.copy()
    for x in (b, c):
        x.on_state_update()
    rolls_as_accelerated(world, "ties")


@pytest.mark.parametrize("scenario", ("intersection", "roundabout"))
def test_other_roads_decline(scenario):
    """The junctions (curves, priorities, routes) are not supported: the vectorised rollout declines and
    run_forecast's default is the accelerated road's."""
    world = world_of(scenario, seed=0, vehicles=6)
    assert not supports(world, world.ego)
    args = args_of(world)
    assert vector_forecast(*args) is None
    f_def, _ = run_forecast(*args, prune_margin=None)
    f_acc, _ = run_forecast(*args, prune_margin=None, vectorised=False)
    assert bitwise_equal(f_def, f_acc)


def test_a_scripted_vehicle_declines():
    """A vehicle an event script drives (cut-in, sudden brake) reads the road in its own step: not supported."""
    from editwm_env.scenarios.events import Script, script_vehicle

    world = world_of("highway", seed=0, vehicles=6)
    script_vehicle(next(v for v in world.road.vehicles if v is not world.ego), Script(25.0, True))
    assert not supports(world, world.ego) and vector_forecast(*args_of(world)) is None


def test_default_forecast_uses_it_and_reports_nothing_pruned():
    """run_forecast's default rolls the vectorised path where it applies: unpruned, so the pruned mask is all
    False, and the forecast equals the accelerated road's unpruned one."""
    world = world_of("highway", seed=2, vehicles=12)
    args = args_of(world)
    f_def, i_def = run_forecast(*args)
    assert f_def.pruned is not None and not f_def.pruned.any()
    assert_same(run_forecast(*args, prune_margin=None, vectorised=False), (f_def, i_def), "default")


def test_env_episode_is_the_same_without_it(monkeypatch):
    """An env episode with the vectorised forecast and one with the accelerated road only (the vectorised path
    switched off): the same rewards, metrics and candidate scores, step for step."""
    import gymnasium as gym

    def episode():
        env = gym.make("EditWM/Highway-v0", config={"privileged_info": True, "render_cameras": False,
                                                     "scene": {"vehicles": 8}})
        _, info = env.reset(seed=7)
        out = []
        for _ in range(4):
            action = int(np.argmax(info["candidate_epdms"]))
            _, reward, _, _, info = env.step(action)
            out.append((reward, info["candidate_epdms"].copy(), dict(info["metrics"])))
        env.close()
        return out

    with_vector = episode()
    monkeypatch.setattr(rollout_module, "vector_forecast", lambda *a, **k: None)
    without = episode()
    for (ra, ca, ma), (rb, cb, mb) in zip(with_vector, without, strict=True):
        assert ra == rb and np.array_equal(ca, cb) and ma == mb


def test_array_math_probe_is_a_bool():
    assert isinstance(array_math_is_scalar_math(), bool)


def test_a_lane_change_decided_at_a_dead_end_hands_back():
    """A vehicle past the end of Highway's only road segment with its MOBIL timer about to fire: highway-env keeps
    its lane (no next one) and decides a lane change there, which only its own loop does; the vectorised rollout
    hands the forecast back and run_forecast's default equals the accelerated road's."""
    world = world_of("highway", seed=0, vehicles=6)
    v = next(x for x in world.road.vehicles if x is not world.ego)
    lane = world.road.network.get_lane(v.lane_index)
    v.position = lane.position(lane.length - 1.0, 0.0)
    v.on_state_update()
    v.target_lane_index, v.timer = v.lane_index, v.LANE_CHANGE_DELAY + 0.05
    args = args_of(world)
    assert supports(world, world.ego) and vector_forecast(*args) is None
    f_def, i_def = run_forecast(*args, prune_margin=None)
    f_acc, i_acc = run_forecast(*args, prune_margin=None, vectorised=False)
    assert bitwise_equal(f_def, f_acc) and i_def == i_acc


def test_the_few_pairs_bound_answers_as_the_array_bound():
    """The separating-axis pre-check on Python floats (a sub-step's usual one to eight pairs) and on arrays give the
    same answer for every pair: apart, touching, overlapping and about to touch, at every heading."""
    from editwm_env.forecast.vector_road import _Lanes, _Traffic

    world = world_of("highway", 0, vehicles=24)
    sim = _Traffic(list(world.road.vehicles), list(world.road.objects), _Lanes(world.road))
    rng = np.random.default_rng(0)
    n = sim.n
    for trial in range(30):  # packed so that every distance from overlap to clear occurs
        sim.x = rng.uniform(0.0, 12.0, n)
        sim.y = rng.uniform(0.0, 6.0, n)
        sim.h = rng.uniform(-np.pi, np.pi, n) if trial % 2 else rng.normal(0.0, 0.05, n)
        sim.v = rng.uniform(0.0, 35.0, n)
        sim._directions()
        ii, jj = np.nonzero(np.triu(np.ones((n, n), dtype=bool), 1))
        few = sim._separated_few(ii, jj, 0.1)
        assert few == sim._separated(ii, jj, 0.1).tolist()
        assert 0 < sum(few) < len(few)  # both answers occur
