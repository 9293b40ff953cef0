"""editwm_env.config: frozen typed dataclasses built from user dicts, with errors that name what went wrong."""

from __future__ import annotations

import dataclasses
import json

import pytest

from editwm_env.render.cameras import CameraConfig
from editwm_env.config import CandidateConfig, ConfigError, EnvConfig, SceneConfig, from_dict, highway_config, to_dict
from editwm_env.core.tracker import TrackerConfig

ENV_KEYS = sorted(f.name for f in dataclasses.fields(EnvConfig))
SCENE_KEYS = sorted(f.name for f in dataclasses.fields(SceneConfig))


def test_defaults():
    cfg = from_dict(EnvConfig, None)
    assert cfg == EnvConfig()
    assert cfg.action_mode == "candidate" and cfg.scene.scenario == "highway"
    assert cfg.scene.decisions == int(round(cfg.scene.duration * cfg.scene.policy_frequency))


def test_nested_overrides_change_only_what_is_named():
    cfg = from_dict(EnvConfig, {"scene": {"vehicles": 5, "duration": 7.5}, "camera": {"height": 16},
                                "tracker": {"max_accel": 3.0}, "action_mode": "trajectory"})
    assert cfg.scene.vehicles == 5 and cfg.scene.duration == 7.5
    assert cfg.camera.height == 16
    assert cfg.tracker.max_accel == 3.0
    assert cfg.action_mode == "trajectory"
    # everything else keeps its default
    assert dataclasses.replace(cfg.scene, vehicles=SceneConfig().vehicles, duration=SceneConfig().duration) \
        == SceneConfig()
    assert dataclasses.replace(cfg.camera, height=CameraConfig().height) == CameraConfig()
    assert dataclasses.replace(cfg.tracker, max_accel=TrackerConfig().max_accel) == TrackerConfig()
    assert cfg.candidates == CandidateConfig()
    assert cfg.scene.decisions == 15


def test_overrides_start_from_the_base():
    base = from_dict(EnvConfig, {"scene": {"scenario": "merge", "lanes": 2}})
    cfg = from_dict(EnvConfig, {"scene": {"vehicles": 4}}, base)
    assert (cfg.scene.scenario, cfg.scene.lanes, cfg.scene.vehicles) == ("merge", 2, 4)
    assert base.scene.vehicles == SceneConfig().vehicles  # the base itself is untouched


def test_lists_become_tuples():
    cfg = from_dict(EnvConfig, {"scene": {"ego_speed": [10.0, 12.0]}})
    assert cfg.scene.ego_speed == (10.0, 12.0) and isinstance(cfg.scene.ego_speed, tuple)
    hash(cfg)  # a frozen config with tuple fields stays hashable


def test_a_dataclass_section_is_accepted():
    cfg = from_dict(EnvConfig, {"camera": CameraConfig(height=20, width=30)})
    assert (cfg.camera.height, cfg.camera.width) == (20, 30)


def test_unknown_top_level_key():
    with pytest.raises(ConfigError) as err:
        from_dict(EnvConfig, {"scnee": {"vehicles": 3}})
    msg = str(err.value)
    assert "'scnee'" in msg
    for key in ENV_KEYS:
        assert key in msg, f"valid key {key!r} not listed in: {msg}"


def test_unknown_nested_key():
    with pytest.raises(ConfigError) as err:
        from_dict(EnvConfig, {"scene": {"vehicle_count": 3}})
    msg = str(err.value)
    assert "'vehicle_count'" in msg and "scene" in msg
    for key in SCENE_KEYS:
        assert key in msg, f"valid key {key!r} not listed in: {msg}"
    with pytest.raises(ConfigError, match="'focal'.*fov_deg"):
        from_dict(EnvConfig, {"camera": {"focal": 3}})


def test_a_section_must_be_a_dict():
    with pytest.raises(ConfigError, match="scene"):
        from_dict(EnvConfig, {"scene": "merge"})
    with pytest.raises(ConfigError):
        from_dict(EnvConfig, ["scene"])


@pytest.mark.parametrize(
    "data, words",
    [
        ({"scene": {"scenario": "ring"}}, ["scenario", "ring"]),
        ({"scene": {"lanes": 0}}, ["lanes", "0"]),
        ({"scene": {"lanes": 7}}, ["lanes", "7"]),
        ({"scene": {"duration": 0.0}}, ["duration"]),
        ({"scene": {"duration": -5.0}}, ["duration", "-5"]),
        ({"scene": {"vehicles": -1}}, ["vehicles"]),
        ({"scene": {"warmup": 0.5}}, ["warmup"]),
        ({"scene": {"behind_fraction": 1.5}}, ["behind_fraction"]),
        ({"scene": {"ego_speed": (30.0, 20.0)}}, ["ego_speed"]),
        ({"scene": {"simulation_frequency": 15}}, ["simulation_frequency"]),
        ({"action_mode": "continuous"}, ["action_mode", "continuous", "candidate", "trajectory"]),
        ({"reward": "progress"}, ["reward", "progress"]),
        ({"candidates": {"speed_deltas": (0.0, 1.0)}}, ["16"]),
        ({"candidates": {"stop_decels": (8.0, 5.0, 3.0, -1.5)}}, ["> 0"]),
    ],
)
def test_validation_errors(data, words):
    with pytest.raises(ConfigError) as err:
        from_dict(EnvConfig, data)
    for w in words:
        assert w in str(err.value), f"{w!r} missing from: {err.value}"


def test_validation_also_on_direct_construction():
    with pytest.raises(ConfigError):
        SceneConfig(lanes=0)
    with pytest.raises(ConfigError):
        EnvConfig(action_mode="steer")
    assert isinstance(ConfigError("x"), ValueError)  # callers catching ValueError still work


def test_to_dict_round_trip():
    cfg = from_dict(EnvConfig, {"scene": {"scenario": "two_way", "lanes": 1, "vehicles": 6, "ego_speed": [20, 21]},
                                "camera": {"height": 24, "width": 48}, "privileged_info": True,
                                "action_mode": "trajectory"})
    d = to_dict(cfg)
    assert d["scene"]["vehicles"] == 6 and d["camera"]["height"] == 24 and d["privileged_info"] is True
    assert from_dict(EnvConfig, d) == cfg


def test_json_round_trip():
    # to_dict promises a JSON-friendly dict: saving a config next to a checkpoint and loading it back must give
    # the same (equal, hashable) config
    cfg = from_dict(EnvConfig, {"scene": {"vehicles": 6}, "camera": {"height": 24}})
    loaded = from_dict(EnvConfig, json.loads(json.dumps(to_dict(cfg))))
    assert loaded == cfg
    hash(loaded)


def test_frozen():
    cfg = EnvConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.action_mode = "trajectory"  # type: ignore[misc]
    for section in (cfg.scene, cfg.camera, cfg.tracker, cfg.candidates):
        name = dataclasses.fields(section)[0].name
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(section, name, getattr(section, name))


def test_highway_config_carries_the_scene():
    scene = SceneConfig(lanes=4, vehicles=11, duration=12.0)
    hc = highway_config(scene)
    assert (hc["lanes_count"], hc["vehicles_count"], hc["duration"]) == (4, 11, 12.0)
    assert (hc["simulation_frequency"], hc["policy_frequency"]) == (10, 2)


# -- issue 14, item 1: every value type- and range-checked, the error naming the field path, value and expectation
@pytest.mark.parametrize(
    "data, path, words",
    [
        ({"privileged_info": "no"}, "privileged_info", ["bool", "'no'"]),
        ({"render_cameras": 1}, "render_cameras", ["bool", "1"]),
        ({"scene": {"vehicles": True}}, "scene.vehicles", ["int", "True"]),
        ({"scene": {"vehicles": 2.5}}, "scene.vehicles", ["int", "2.5"]),
        ({"scene": {"vehicles": 5.0}}, "scene.vehicles", ["int", "5.0"]),
        ({"scene": {"vehicles": "5"}}, "scene.vehicles", ["int", "'5'"]),
        ({"scene": {"vehicles": None}}, "scene.vehicles", ["int", "None"]),
        ({"scene": {"vehicles": 100000}}, "scene.vehicles", ["<= 200", "100000"]),
        ({"scene": {"duration": float("nan")}}, "scene.duration", ["finite", "nan"]),
        ({"scene": {"duration": float("inf")}}, "scene.duration", ["finite", "inf"]),
        ({"scene": {"duration": 0.2}}, "scene.duration", [">= 0.5", "0.2", "one 0.5 s decision"]),
        ({"scene": {"warmup": float("nan")}}, "scene.warmup", ["nan"]),
        ({"tracker": {"length": 0}}, "tracker.length", ["> 0", "0"]),
        ({"tracker": {"max_jerk": 0.0}}, "tracker.max_jerk", ["> 0"]),
        ({"tracker": {"min_accel": 1.0}}, "tracker.min_accel", ["< 0"]),
        ({"scene": {"speed_limit": 0}}, "scene.speed_limit", ["> 0"]),
        ({"scene": {"expert_target_speed": -5.0}}, "scene.expert_target_speed", ["> 0", "-5.0"]),
        ({"candidates": {"max_speed": -1}}, "candidates.max_speed", ["> 0", "-1"]),
        ({"candidates": {"jerk": 0}}, "candidates.jerk", ["> 0"]),
        ({"candidates": {"nudge": float("nan")}}, "candidates.nudge", ["nan"]),
        ({"candidates": {"speed_deltas": [0.0] * 10 + [float("nan")]}}, "candidates.speed_deltas[10]", ["nan"]),
        ({"scene": {"ego_start": 1e9}}, "scene.ego_start", ["<= 1000", "1000000000.0"]),
        ({"scene": {"ego_speed": [20.0, "25"]}}, "scene.ego_speed[1]", ["'25'"]),
        ({"scene": {"ego_speed": [20.0]}}, "scene.ego_speed", ["2 values", "1 values"]),
        ({"scene": {"expert_lane_change": "yes"}}, "scene.expert_lane_change", ["bool", "None", "'yes'"]),
        ({"camera": {"height": 100000, "width": 100000}}, "camera.height", ["<= 512", "100000"]),
        ({"camera": {"width": 64.0}}, "camera.width", ["int", "64.0"]),
        ({"camera": {"grass": [0, 0, 300]}}, "camera.grass[2]", ["<= 255", "300"]),
        ({"camera": {"light_dir": [0.0, 0.0, 0.0]}}, "camera.light_dir", ["non-zero"]),
        ({"action_mode": 0}, "action_mode", ["str", "0"]),
    ],
)
def test_values_are_type_and_range_checked(data, path, words):
    with pytest.raises(ConfigError) as err:
        from_dict(EnvConfig, data)
    msg = str(err.value)
    assert msg.startswith(path + " must be"), msg
    assert err.value.field == path
    for w in words:
        assert w in msg, f"{w!r} missing from: {msg}"


def test_ints_are_accepted_for_floats_and_numpy_numbers_for_both():
    import numpy as np

    cfg = from_dict(EnvConfig, {"scene": {"duration": 10, "ego_speed": [20, 25], "vehicles": np.int64(4)},
                                "tracker": {"max_accel": np.float32(3.0)}, "privileged_info": np.True_})
    assert (cfg.scene.duration, cfg.scene.ego_speed, cfg.scene.vehicles) == (10, (20, 25), 4)
    assert cfg.scene.decisions == 20


def test_a_list_given_directly_is_stored_as_a_tuple():
    scene = SceneConfig(ego_speed=[20.0, 21.0])
    assert scene.ego_speed == (20.0, 21.0) and isinstance(scene.ego_speed, tuple)
    hash(scene)


def test_the_metric_config_is_checked_too():
    from editwm_env.metrics.config import MetricConfig

    for kwargs, path in [({"ego_length": float("nan")}, "MetricConfig.ego_length"),
                         ({"lane_keeping_window": 2.0}, "MetricConfig.lane_keeping_window"),
                         ({"dt": 0.05}, "MetricConfig.dt"),
                         ({"ttc_horizons": (0.0, -0.3)}, "MetricConfig.ttc_horizons[1]"),
                         ({"sg_accel_order": 7}, "MetricConfig.sg_accel_order"),
                         ({"weight_ep": 0, "weight_ttc": 0, "weight_lk": 0, "weight_hc": 0, "weight_ec": 0},
                          "MetricConfig.weight_ep")]:
        with pytest.raises(ConfigError, match=path.replace("[", r"\[").replace("]", r"\]")):
            MetricConfig(**kwargs)


def test_configs_used_in_the_tree_are_accepted():
    """The presets' data-collection / closed-loop configs, the README's example and the test configs."""
    from conftest import SMALL_CONFIG

    from agents.editwm.presets import PRESETS

    for p in PRESETS.values():
        from_dict(EnvConfig, {"camera": {"height": p.image_height, "width": p.image_width},
                              "scene": {"duration": p.episode_duration}})
    for data in (SMALL_CONFIG, {"scene": {"vehicles": 10}, "camera": {"height": 32, "width": 64}},
                 {"privileged_info": True}, {"scene": {"lanes": 1, "vehicles": 0, "duration": 3.0},
                                             "action_mode": "trajectory", "render_cameras": False},
                 {"scene": {"vehicles": 4, "duration": 1.0}, "camera": {"height": 16, "width": 32}},
                 {"scene": {"scenario": "two_way", "lanes": 1}}, {"scene": {"scenario": "merge", "lanes": 2}}):
        from_dict(EnvConfig, data)


def test_gym_make_checks_the_config_before_any_episode():
    import gymnasium as gym

    import editwm_env  # noqa: F401

    with pytest.raises(ConfigError, match=r"^scene\.vehicles must be an int"):
        gym.make("EditWM/Highway-v0", config={"scene": {"vehicles": True}})
    with pytest.raises(ConfigError, match=r"^camera\.height must be an int >= 1 and <= 512"):
        gym.make("EditWM/Merge-v0", config={"camera": {"height": 100000, "width": 100000}})
