"""The scenario registry: the built-in entries, lookups and errors, and a scenario added from outside the package.

The added scenario ('test_straight', defined below: a 2-lane straight road, 3 vehicles, expert keeps its lane) is
registered by a module fixture and unregistered after. It goes through the env (``gym.make`` of its id, a few
steps, ``check_env``), the data collector and the closed-loop runner. Both runners get ``--workers 1``: they then
run in this process; spawned worker processes would start fresh interpreters that never registered it.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from safetensors.numpy import load_file

import editwm_env
from agents.data.collect import main as collect
from benchmarks import closed_loop
from editwm_env.config import ConfigError, SceneConfig
from editwm_env.env import SCENARIO_DEFAULTS, EditWMEnv
from editwm_env.scenarios import (
    ENV_ID_BY_NAME,
    SCENE_DEFAULTS_BY_NAME,
    SceneWorld,
    UnknownScenarioError,
    env_ids,
    get_scenario,
    register_scenario,
    scenario_names,
    unregister_scenario,
)

NAME, ENV_ID, LABEL = "test_straight", "EditWMTest/Straight-v0", 7
INTERSECTION_DEFAULTS = {"lanes": 1, "vehicles": 10, "ego_speed": (7.0, 9.0), "traffic_speed": (7.0, 9.0),
                         "speed_limit": 10.0, "expert_target_speed": 10.0, "duration": 15.0}
ROUNDABOUT_DEFAULTS = {"lanes": 1, "vehicles": 5, "ego_speed": (7.0, 9.0), "traffic_speed": (12.0, 16.0),
                       "speed_limit": 20.0, "expert_target_speed": 8.0, "duration": 15.0}
BUILTIN = (("highway", "EditWM/Highway-v0", 0, {"lanes": 3}, True),
           ("merge", "EditWM/Merge-v0", 1, {"lanes": 2}, True),
           ("two_way", "EditWM/TwoWay-v0", 2, {"lanes": 1}, False),
           ("cut_in", "EditWM/CutIn-v0", 3, {"lanes": 3}, True),
           ("sudden_brake", "EditWM/SuddenBrake-v0", 4, {"lanes": 3}, True),
           ("intersection", "EditWM/Intersection-v0", 5, INTERSECTION_DEFAULTS, False),
           ("roundabout", "EditWM/Roundabout-v0", 6, ROUNDABOUT_DEFAULTS, False))
# name, id, data label, scene defaults, expert changes lanes
ROAD_LENGTH = 2000.0  # [m]
CHECK_ENV_WARNINGS = (re.compile(r"A Box observation space (minimum|maximum) value is -?infinity"),)  # see test_env


def build_straight(world: SceneWorld) -> None:
    """A straight road of ``scene.lanes`` lanes; the ego on the right-most lane at ``scene.ego_start`` [m]."""
    from highway_env.road.road import RoadNetwork

    sc = world.scene
    world.road = world.make_road(RoadNetwork.straight_road_network(sc.lanes, length=ROAD_LENGTH,
                                                                   speed_limit=sc.speed_limit))
    lanes = [("0", "1", i) for i in range(sc.lanes)]
    world.place_ego(lanes[-1], sc.ego_start)
    world.populate(lanes, lanes[-1], sc.ego_start, sc.vehicles)


@pytest.fixture(scope="module")
def straight():
    scenario = register_scenario(NAME, env_id=ENV_ID, label=LABEL, builder=build_straight,
                                 defaults={"lanes": 2, "vehicles": 3}, expert_lane_change=False,
                                 description="test: 2-lane straight road")
    yield scenario
    unregister_scenario(NAME)


# -- the built-in scenarios -------------------------------------------------------------------------------------
def test_builtin_entries_keep_their_ids_labels_and_defaults():
    assert editwm_env.ENV_IDS == tuple(b[1] for b in BUILTIN)
    assert scenario_names()[:len(BUILTIN)] == tuple(b[0] for b in BUILTIN)
    for name, env_id, label, defaults, lane_change in BUILTIN:
        s = get_scenario(name)
        assert (s.env_id, s.label, dict(s.defaults), s.expert_lane_change) == (env_id, label, defaults, lane_change)
        assert get_scenario(env_id) is s and get_scenario(label) is s
        assert gym.registry[env_id].kwargs == {"scenario": name}
        assert SCENARIO_DEFAULTS[name] == {"scenario": name, **defaults} == SCENE_DEFAULTS_BY_NAME[name]
        assert SceneConfig(scenario=name).lane_change_expert is lane_change
        assert SceneConfig(scenario=name, expert_lane_change=not lane_change).lane_change_expert is not lane_change


def test_lookups_and_registrations_fail_clearly():
    for key in ("ring", "EditWM/Ring-v0", 99, None):
        with pytest.raises(UnknownScenarioError, match=r"unknown scenario .*registered: highway \(EditWM/Highway-v0"):
            get_scenario(key)
    with pytest.raises(ConfigError, match="registered scenario.*'ring'"):
        SceneConfig(scenario="ring")
    with pytest.raises(ConfigError, match="unknown scenario 'ring'"):
        EditWMEnv(scenario="ring")
    ok = {"env_id": "EditWMTest/Other-v0", "label": 50, "builder": build_straight}
    for changes, message in (({"name": "highway"}, "name 'highway' is taken"),
                             ({"env_id": "EditWM/Merge-v0"}, "env_id 'EditWM/Merge-v0' is taken"),
                             ({"label": 2}, "label 2 is taken by the registered scenario 'two_way'"),
                             ({"env_id": "CartPole-v1"}, "already registered"),
                             ({"name": "a,b"}, "without commas"),
                             ({"env_id": "not an id!"}, "Gymnasium id"),
                             ({"label": -1}, "int >= 0"),
                             ({"builder": "build_straight"}, "builder must be a function"),
                             ({"defaults": {"scenario": "merge"}}, "other than 'scenario'"),
                             ({"fixed": ("scenario",)}, "fixed must be a tuple of SceneConfig field names"),
                             ({"fixed": "lanes"}, "fixed must be a tuple")):
        kwargs = {"name": "test_other", **ok, **changes}
        with pytest.raises(ValueError, match=message):
            register_scenario(kwargs.pop("name"), **kwargs)
    assert "test_other" not in scenario_names() and "EditWMTest/Other-v0" not in gym.registry


@pytest.mark.parametrize("env_id", ["EditWM/Intersection-v0", "EditWM/Roundabout-v0"])
def test_fields_a_scenario_does_not_read_are_refused_not_ignored(env_id):
    """The junctions' road and traffic are highway-env's: a traffic speed, speed limit, lane count, traffic split or
    ego start of the user's would be silently ignored, so gym.make refuses it (naming the field, the default and the
    value); the default itself, given explicitly, is accepted, and other scenarios read these fields."""
    spec = get_scenario(env_id)
    assert set(spec.fixed) == {"lanes", "behind_fraction", "ego_start", "traffic_speed", "speed_limit"}
    for field_name, value in (("traffic_speed", [20.0, 25.0]), ("speed_limit", 30.0), ("lanes", 2),
                              ("behind_fraction", 0.5), ("ego_start", 100.0)):
        with pytest.raises(ConfigError, match=rf"scene\.{field_name}': scenario '{spec.name}' .* does not read it.*"
                                              rf"default .*; got"):
            gym.make(env_id, config={"scene": {field_name: value}})
    default = dict(spec.defaults)
    gym.make(env_id, config={"scene": {"traffic_speed": list(default["traffic_speed"]),
                                       "speed_limit": default["speed_limit"]}}).close()
    gym.make("EditWM/Highway-v0", config={"scene": {"traffic_speed": [20.0, 25.0], "speed_limit": 30.0}}).close()


def test_importing_the_package_registers_without_highway_env():
    code = ("import sys, gymnasium, editwm_env; assert 'EditWM/TwoWay-v0' in gymnasium.registry; "
            "print('highway_env' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# -- a scenario added from outside the package ------------------------------------------------------------------
def test_registering_lists_it_everywhere_and_unregistering_removes_it(straight):
    assert get_scenario(ENV_ID) is straight and get_scenario(LABEL) is straight
    assert scenario_names()[-1] == NAME and env_ids()[-1] == ENV_ID and ENV_ID_BY_NAME[NAME] == ENV_ID
    assert SCENARIO_DEFAULTS[NAME] == {"scenario": NAME, "lanes": 2, "vehicles": 3}
    assert gym.registry[ENV_ID].kwargs == {"scenario": NAME}
    assert editwm_env.ENV_IDS == tuple(b[1] for b in BUILTIN)  # the built-in ids only
    register_scenario("test_gone", env_id="EditWMTest/Gone-v0", label=51, builder=build_straight)
    assert "EditWMTest/Gone-v0" in gym.registry
    unregister_scenario("test_gone")
    assert "test_gone" not in scenario_names() and "EditWMTest/Gone-v0" not in gym.registry


def test_env_builds_and_steps_the_added_scenario(straight):
    config = {"scene": {"duration": 2.0}, "camera": {"height": 16, "width": 32}}
    env = gym.make(ENV_ID, config=config)
    scene = env.unwrapped.config.scene
    assert (scene.scenario, scene.lanes, scene.vehicles, scene.lane_change_expert) == (NAME, 2, 3, False)
    obs, info = env.reset(seed=3)
    u = env.unwrapped
    assert len(u.world.road.network.lanes_list()) == 2 and len(u.world.road.vehicles) == 1 + 3
    assert u.world.road.network.get_lane(("0", "1", 0)).length == ROAD_LENGTH
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert 0.0 <= reward <= 1.0 and obs["candidates"].shape == (96, 8, 3)
    again = gym.make(ENV_ID, config=config)
    np.testing.assert_array_equal(again.reset(seed=3)[0]["ego"], env.reset(seed=3)[0]["ego"])  # same seed, same scene
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(again.unwrapped)
    unexplained = [str(w.message) for w in caught if not any(p.search(str(w.message)) for p in CHECK_ENV_WARNINGS)]
    assert not unexplained, f"check_env warned: {unexplained}"
    with pytest.raises(ConfigError, match="contradicts"):
        gym.make(ENV_ID, config={"scene": {"scenario": "highway"}})
    env.close()
    again.close()


def test_collector_labels_the_added_scenario(straight, tmp_path):
    out = tmp_path / "data"
    collect(["--preset", "debug", "--scenarios", NAME, "--fit-episodes", "1", "--val-episodes", "0",
             "--test-episodes", "0", "--workers", "1", "--out", str(out),
             "--config", json.dumps({"scene": {"duration": 5.0}})])
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["env_config"][NAME]["scene"]["scenario"] == NAME
    assert manifest["env_config"][NAME]["scene"]["lanes"] == 2
    shards = sorted((out / "fit").glob("*.safetensors"))
    assert [p.name for p in shards] == [f"{NAME}-00000.safetensors"]
    arrays = load_file(str(shards[0]))
    assert len(arrays["scenario"]) > 0 and set(arrays["scenario"].tolist()) == {LABEL}


def test_closed_loop_runs_the_added_scenario(straight, tmp_path):
    rows = closed_loop.main(["--agents", "keep_lane", "--scenarios", NAME, "--num-seeds", "1", "--workers", "1",
                             "--config", json.dumps({"scene": {"duration": 2}}), "--no-cameras",
                             "--out", str(tmp_path)])
    assert [(r["scenario"], r["agent"], r["seed"]) for r in rows] == [(NAME, "keep_lane", 10_000)]
    assert 0.0 <= rows[0]["EPDMS"] <= 1.0
    summary = json.loads((tmp_path / "summary.json").read_text())
    resolved = summary["config"]["resolved"][NAME]["scene"]
    assert (resolved["scenario"], resolved["lanes"], resolved["duration"]) == (NAME, 2, 2)

