"""The EditWM env's scenes: the expert drives without at-fault collisions, traffic ahead of and behind the ego,
oncoming traffic on TwoWay, the forecast leaves the world untouched. Small config of ``conftest.py``."""

from __future__ import annotations

import copy
import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import editwm_env
from editwm_env.forecast import run_forecast
from editwm_env.core.frames import wrap_angle

from conftest import SMALL_CONFIG
from envtools import assert_tree_equal, nearest_to_expert, rollout

ENV_IDS = editwm_env.ENV_IDS
# the scenarios on roads (platoons ahead of and behind the ego); the junctions spawn highway-env's way instead
# (tests/test_intersection.py, tests/test_roundabout.py check their traffic)
ROAD_IDS = tuple(i for i in ENV_IDS if i not in ("EditWM/Intersection-v0", "EditWM/Roundabout-v0"))
DECISIONS = int(round(SMALL_CONFIG["scene"]["duration"] * 2))  # 10


def play_expert(obs, info):
    return info["expert_plan"]


@pytest.mark.parametrize("env_id", ["EditWM/Highway-v0", "EditWM/Merge-v0"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_expert_has_no_at_fault_collision(make_env, env_id, seed):
    # the default traffic density (20 vehicles): the expert must cope with the real scene
    env = make_env(env_id, {"action_mode": "trajectory", "render_cameras": False, "scene": {"vehicles": 20}})
    run = rollout(env, seed, play_expert)
    for _, _, terminated, _, info in run["steps"]:
        c = info["collision"]
        assert c is None or not c["at_fault"], f"at-fault collision at t = {c['time']:.1f} s: {c}"
        assert info["termination"] != "collision_at_fault"
    assert len(run["steps"]) == DECISIONS or run["steps"][-1][2]


# -- configuration through gym.make -------------------------------------------------------------------------------
def relative_traffic(env: gym.Env) -> tuple[np.ndarray, np.ndarray]:
    """Every other vehicle's longitudinal offset along the ego heading [m] and heading relative to it [rad]."""
    base = env.unwrapped
    ego = base.world.ego
    others = [v for v in base.world.road.vehicles if v is not ego]
    fwd = np.array([np.cos(ego.heading), np.sin(ego.heading)])
    along = np.array([(v.position - ego.position) @ fwd for v in others])
    rel_h = np.array([wrap_angle(v.heading - ego.heading) for v in others])
    return along, rel_h


@pytest.mark.parametrize("vehicles", [8, 20])
@pytest.mark.parametrize("env_id", ROAD_IDS)
def test_traffic_ahead_and_behind(make_env, env_id, vehicles):
    env = make_env(env_id, {"scene": {"vehicles": vehicles}, "render_cameras": False})
    for seed in (0, 1):
        env.reset(seed=seed)
        along, rel_h = relative_traffic(env)
        assert len(along) == vehicles
        same = np.abs(rel_h) < np.pi / 4
        assert (same & (along < -5.0)).any(), f"seed {seed}: no traffic behind the ego"
        assert (same & (along > 5.0)).any(), f"seed {seed}: no traffic ahead of the ego"


def test_two_way_has_oncoming_traffic(make_env):
    env = make_env("EditWM/TwoWay-v0", {"render_cameras": False})
    for seed in (0, 1, 2):
        env.reset(seed=seed)
        along, rel_h = relative_traffic(env)
        oncoming = np.abs(wrap_angle(rel_h - np.pi)) < 0.2
        assert (oncoming & (along > 0)).any(), f"seed {seed}: no oncoming vehicle ahead"
        assert np.all(np.isclose(np.abs(rel_h[~oncoming]), 0.0, atol=0.3)), "traffic that is neither way"
    for env_id in ("EditWM/Highway-v0", "EditWM/Merge-v0"):  # ... and only there
        e = make_env(env_id, {"render_cameras": False})
        e.reset(seed=0)
        _, rel_h = relative_traffic(e)
        assert np.all(np.abs(rel_h) < np.pi / 2)


# -- the forecast ---------------------------------------------------------------------------------------------
def world_snapshot(world) -> dict:
    """Everything of a highway-env world that a forecast could change."""
    def vehicle_state(v):
        d = {"id": id(v), "type": type(v).__name__, "position": np.array(v.position, dtype=np.float64),
             "heading": float(v.heading), "speed": float(v.speed), "crashed": bool(getattr(v, "crashed", False)),
             "lane_index": v.lane_index, "road": v.road is road}
        for attr in ("target_lane_index", "target_speed", "timer", "action", "collidable", "LENGTH", "WIDTH"):
            if hasattr(v, attr):
                val = getattr(v, attr)
                d[attr] = copy.deepcopy(dict(val)) if isinstance(val, dict) else val
        return d

    road = world.road
    network = road.network
    lanes = [(a, b, i, np.array(lane.position(0.0, 0.0)), np.array(lane.position(lane.length, 0.0)),
              float(lane.width_at(0.0)), tuple(lane.line_types), bool(lane.forbidden))
             for a, tos in network.graph.items() for b, ids in tos.items() for i, lane in enumerate(ids)]
    return {
        "road": (id(road), type(road).__name__, sorted(vars(road)), id(network), sorted(vars(network))),
        "lanes": lanes,
        "vehicles": [vehicle_state(v) for v in road.vehicles],
        "objects": [(id(o), np.array(o.position, dtype=np.float64)) for o in road.objects],
        "time": world.time, "steps": world.steps,
        "rng_world": copy.deepcopy(world.np_random.bit_generator.state),
        "rng_road": copy.deepcopy(road.np_random.bit_generator.state),
        "controlled": [id(v) for v in world.controlled_vehicles],
    }


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_forecast_does_not_touch_the_world(make_env, env_id):
    env = make_env(env_id, {"render_cameras": False})
    obs, info = env.reset(seed=6)
    env.step(nearest_to_expert(obs, info))
    base = env.unwrapped
    world, ego = base.world, base.world.ego
    before = world_snapshot(world)
    sc = base.config.scene
    f1, _ = run_forecast(world, ego, sc.expert_target_speed, sc.lane_change_expert, base._intent)
    assert_tree_equal(world_snapshot(world), before)
    f2, _ = run_forecast(world, ego, sc.expert_target_speed, sc.lane_change_expert, base._intent)
    assert_tree_equal(world_snapshot(world), before)
    # and it is a pure function of the world: the same forecast twice, starting from the present
    assert_tree_equal(dataclasses.asdict(f1), dataclasses.asdict(f2))
    np.testing.assert_allclose(f1.expert_states[0], [*ego.position, ego.heading, ego.speed], atol=1e-12)
    # the world still steps exactly like an untouched copy
    twin = copy.deepcopy(base)
    assert_tree_equal(env.step(15), twin.step(15))
