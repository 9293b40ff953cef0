"""The EditWM Gymnasium environment: the Env contract, observations, privileged info, config (determinism:
tests/test_env_determinism.py; traffic and the expert: tests/test_env_traffic.py; actions: tests/test_env_actions.py).

Most tests use the small config of ``conftest.py`` (8 vehicles, 5 s = 10 decisions, 32 x 64 cameras): none of
the properties here depends on the scene size, and a small step is ~3x cheaper than a default one.
"""

from __future__ import annotations

import dataclasses
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import editwm_env
from editwm_env.render.cameras import VIEW_NAMES
from editwm_env.config import ConfigError, EnvConfig
from editwm_env.env import EGO_FIELDS, HISTORY_FRAMES, EditWMEnv
from editwm_env.metrics import COMPONENTS

from conftest import SMALL_CONFIG, merge_config
from envtools import assert_tree_equal, nearest_to_expert, rollout, trajectory

ENV_IDS = editwm_env.ENV_IDS
# the scenarios on roads (platoons ahead of and behind the ego); the junctions spawn highway-env's way instead
# (tests/test_intersection.py, tests/test_roundabout.py check their traffic)
ROAD_IDS = tuple(i for i in ENV_IDS if i not in ("EditWM/Intersection-v0", "EditWM/Roundabout-v0"))
OBS_KEYS = {"cameras", "ego", "candidates"}
H, W = SMALL_CONFIG["camera"]["height"], SMALL_CONFIG["camera"]["width"]
DECISIONS = int(round(SMALL_CONFIG["scene"]["duration"] * 2))  # 10


# -- the Env contract ---------------------------------------------------------------------------------------------
# check_env warns (it does not fail) on a Box observation space with infinite bounds. 'ego' (accelerations, yaw
# rate) and 'candidates' (ego-frame poses) are deliberately unbounded: no finite bound is physically meaningful
# and a made-up one would be a lie that normalising wrappers act on. These two messages are the only ones allowed,
# and the test checks that only those two sub-spaces are unbounded.
ALLOWED_CHECK_ENV_WARNINGS = (
    re.compile(r"A Box observation space minimum value is -infinity"),
    re.compile(r"A Box observation space maximum value is infinity"),
)


OBSERVATION_VARIANTS = {"cameras": {}, "no_cameras": {"render_cameras": False},
                        "kinematics": {"observation": {"type": "kinematics"}}}


ACTION_MODES = ("candidate", "trajectory", "trajectory_params")
# The spaces do not depend on the scenario; what a scenario changes is what fills them. So: on Highway every action
# mode (with cameras) and every observation type (with candidates), and rgb_array rendering; on every id the RL
# setting (trajectory_params + kinematics: the vehicle table is the scenario's). Every id's default observation
# (cameras, candidates) is checked against its space over a whole episode in test_observations_every_step. (The
# full product, 27 checks per id, costs minutes and adds nothing; one check_env is 13 resets, ~7-15 s here.)
CHECK_ENV_CASES = sorted({(i, None, "trajectory_params", "kinematics") for i in ENV_IDS}
                         | {("EditWM/Highway-v0", None, a, "cameras") for a in ACTION_MODES}
                         | {("EditWM/Highway-v0", None, "candidate", o) for o in OBSERVATION_VARIANTS},
                         key=str) + [("EditWM/Highway-v0", "rgb_array", "candidate", "cameras")]


@pytest.mark.parametrize("env_id, render_mode, action_mode, observation", CHECK_ENV_CASES)
def test_check_env(make_env, env_id, render_mode, action_mode, observation):
    """Every registered id, every action mode and every observation type (raw 'trajectory' samples valid plans)."""
    env = make_env(env_id, {"action_mode": action_mode, **OBSERVATION_VARIANTS[observation]}, render_mode=render_mode)
    unbounded = {k for k, s in env.observation_space.spaces.items()
                 if not (np.all(np.isfinite(s.low)) and np.all(np.isfinite(s.high)))}
    assert unbounded == ({"ego", "candidates", "vehicles"} if observation == "kinematics" else {"ego", "candidates"})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    unexplained = [str(w.message) for w in caught
                   if not any(p.search(str(w.message)) for p in ALLOWED_CHECK_ENV_WARNINGS)]
    assert not unexplained, f"check_env warned: {unexplained}"


def test_registered_ids_fix_the_scenario():
    expected = {"EditWM/Highway-v0": "highway", "EditWM/Merge-v0": "merge", "EditWM/TwoWay-v0": "two_way",
                "EditWM/CutIn-v0": "cut_in", "EditWM/SuddenBrake-v0": "sudden_brake",
                "EditWM/Intersection-v0": "intersection", "EditWM/Roundabout-v0": "roundabout"}
    assert set(ENV_IDS) == set(expected)
    for env_id in ENV_IDS:
        assert env_id in gym.registry
        env = gym.make(env_id, config=SMALL_CONFIG)
        assert env.unwrapped.config.scene.scenario == expected[env_id]
        assert env.action_space == gym.spaces.Discrete(96)
        env.close()


# -- one recorded episode per id, shared by the observation / determinism / truncation / info tests ----------
@pytest.fixture(scope="module", params=ENV_IDS)
def episodes(request) -> dict:
    """Per env id: two privileged rollouts with seed 0 (separate envs), the first 3 steps of one with seed 1, and the
    env's spaces."""
    env_id = request.param
    config = merge_config(SMALL_CONFIG, {"privileged_info": True})
    envs = [gym.make(env_id, config=config) for _ in range(3)]
    runs = [rollout(envs[0], 0), rollout(envs[1], 0), rollout(envs[2], 1, max_steps=3)]
    out = {"id": env_id, "runs": runs, "observation_space": envs[0].observation_space,
           "decisions": envs[0].unwrapped.config.scene.decisions}
    for e in envs:
        e.close()
    return out


def all_observations(run: dict) -> list[dict]:
    return [run["reset"][0]] + [s[0] for s in run["steps"]]


def all_infos(run: dict) -> list[dict]:
    return [run["reset"][1]] + [s[4] for s in run["steps"]]


def test_observations_every_step(episodes):
    space = episodes["observation_space"]
    assert space["cameras"].shape == (HISTORY_FRAMES, len(VIEW_NAMES), H, W, 3) == (4, 4, H, W, 3)
    for obs, info in zip(all_observations(episodes["runs"][0]), all_infos(episodes["runs"][0])):
        assert set(obs) == OBS_KEYS  # nothing privileged, even with privileged_info=True
        assert obs["cameras"].dtype == np.uint8 and obs["cameras"].shape == (4, 4, H, W, 3)
        assert obs["ego"].dtype == np.float32 and obs["ego"].shape == (len(EGO_FIELDS),)
        assert obs["candidates"].dtype == np.float32 and obs["candidates"].shape == (96, 8, 3)
        assert space.contains(obs)
        assert np.all(np.isfinite(obs["ego"])) and np.all(np.isfinite(obs["candidates"]))
        ego = dict(zip(EGO_FIELDS, obs["ego"]))
        assert ego["speed"] == pytest.approx(info["speed"], rel=1e-6)
        command = [ego[k] for k in ("cmd_left", "cmd_straight", "cmd_right", "cmd_unknown")]
        assert sorted(command) == [0.0, 0.0, 0.0, 1.0]
        # the history holds 4 distinct frames (real warm-up history, not padded copies)
        assert all(not np.array_equal(obs["cameras"][i], obs["cameras"][i + 1]) for i in range(3))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_default_config_first_steps(env_id):
    # the full default scene (20 vehicles, 64 x 128 cameras, 30 s; the scenario's own where it sets them), for two
    # decisions
    env = gym.make(env_id)
    try:
        cfg = env.unwrapped.config
        own = editwm_env.scenarios.get_scenario(env_id).defaults
        assert cfg == dataclasses.replace(cfg, scene=dataclasses.replace(
            cfg.scene, vehicles=own.get("vehicles", 20), duration=own.get("duration", 30.0)))
        assert env.observation_space["cameras"].shape == (4, 4, 64, 128, 3)
        run = rollout(env, 0, max_steps=2)
        for obs in all_observations(run):
            assert env.observation_space.contains(obs) and obs["cameras"].shape == (4, 4, 64, 128, 3)
        if env_id in ROAD_IDS:  # the junction's count follows highway-env's spawning (test_intersection.py)
            assert len(env.unwrapped.world.road.vehicles) == 21
        assert not any(s[2] or s[3] for s in run["steps"])
    finally:
        env.close()


def test_same_seed_same_episode(episodes):
    a, b, _ = episodes["runs"]
    assert len(a["steps"]) > 1
    assert_tree_equal(trajectory(a), trajectory(b))


def test_different_seed_different_episode(episodes):
    a, _, c = episodes["runs"]
    o0, o1 = a["reset"][0], c["reset"][0]
    assert not np.array_equal(o0["candidates"], o1["candidates"])
    assert not np.array_equal(o0["cameras"], o1["cameras"])
    assert not np.array_equal(a["reset"][1]["ego_state_world"], c["reset"][1]["ego_state_world"])
    assert len(c["steps"]) == 3 and [s[1] for s in a["steps"][:3]] != [s[1] for s in c["steps"]]


def test_truncation_after_duration(episodes):
    run = episodes["runs"][0]
    n = episodes["decisions"]
    assert n == DECISIONS
    steps = run["steps"]
    assert len(steps) == n, f"episode ended after {len(steps)} of {n} decisions: {steps[-1][4]['termination']}"
    for _, _, terminated, truncated, info in steps[:-1]:
        assert not terminated and not truncated and info["termination"] is None
    _, _, terminated, truncated, info = steps[-1]
    assert truncated is True and terminated is False
    assert info["termination"] == "time_limit" and info["decision"] == n and info["time"] == pytest.approx(n * 0.5)


def test_privileged_info(episodes):
    run = episodes["runs"][0]
    infos = all_infos(run)
    for info in infos:
        assert info["candidate_scores"].shape == (96, len(COMPONENTS)) == (96, 9)
        assert info["candidate_epdms"].shape == (96,)
        assert info["expert_scores"].shape == (9,)
        for key in ("candidate_scores", "candidate_epdms", "expert_scores"):
            v = info[key]
            assert np.all(np.isfinite(v)) and v.min() >= 0.0 and v.max() <= 1.0, key
        assert 0.0 <= info["expert_epdms"] <= 1.0
    for prev, action, (_, reward, _, _, info) in zip(infos[:-1], run["actions"], run["steps"]):
        m = info["metrics"]
        assert list(m) == [*COMPONENTS, "EPDMS"]
        assert all(0.0 <= v <= 1.0 for v in m.values())
        assert reward == m["EPDMS"]
        multipliers = m["NC"] * m["DAC"] * m["DDC"] * m["TL"]
        weighted = (5 * m["EP"] + 5 * m["TTC"] + 2 * m["LK"] + 2 * m["HC"] + 2 * m["EC"]) / 16
        assert reward == pytest.approx(multipliers * weighted, abs=1e-9)
        # the executed candidate is scored exactly as it was when it was chosen
        assert reward == pytest.approx(float(prev["candidate_epdms"][action]), abs=1e-6)
        np.testing.assert_allclose([m[c] for c in COMPONENTS], prev["candidate_scores"][action], atol=1e-6)


def test_no_privileged_info_by_default(make_env):
    env = make_env("EditWM/Highway-v0", {"render_cameras": False})
    obs, info = env.reset(seed=0)
    _, _, _, _, info2 = env.step(nearest_to_expert(obs, info))
    for i in (info, info2):
        assert not {"candidate_scores", "candidate_epdms", "expert_scores", "expert_epdms"} & set(i)
    assert "expert_plan" in info and info["expert_plan"].shape == (8, 3)


def test_config_override_takes_effect(make_env):
    env = make_env("EditWM/Highway-v0", {"camera": {"height": 24, "width": 40}, "scene": {"lanes": 4}})
    assert env.observation_space["cameras"].shape == (4, 4, 24, 40, 3)
    obs, info = env.reset(seed=0)
    assert obs["cameras"].shape == (4, 4, 24, 40, 3) and obs["cameras"].any()
    off = make_env("EditWM/Highway-v0", {"render_cameras": False})
    assert "cameras" not in off.observation_space.spaces  # render_cameras=False: no cameras, not black frames
    assert "cameras" not in off.reset(seed=0)[0]
    cfg = env.unwrapped.config
    assert isinstance(cfg, EnvConfig) and cfg.scene.lanes == 4 and cfg.scene.vehicles == 8
    assert len(env.unwrapped.world.road.network.graph["0"]["1"]) == 4
    # an EnvConfig instance is accepted as well
    e2 = EditWMEnv("highway", config=dataclasses.replace(cfg, action_mode="trajectory"))
    assert isinstance(e2.action_space, gym.spaces.Box) and e2.config.scene.lanes == 4
    e2.close()


@pytest.mark.parametrize(
    "config, key, valid",
    [
        ({"cameras": {"height": 8}}, "cameras", ["camera", "scene", "tracker", "candidates", "action_mode"]),
        ({"scene": {"num_vehicles": 8}}, "num_vehicles", ["vehicles", "duration", "lanes", "scenario"]),
        ({"camera": {"fov": 60}}, "fov", ["fov_deg", "height", "width"]),
    ],
)
def test_unknown_config_key_raises(config, key, valid):
    with pytest.raises(ConfigError) as err:
        gym.make("EditWM/Highway-v0", config=config)
    msg = str(err.value)
    assert repr(key) in msg
    for v in valid:
        assert v in msg, f"valid key {v!r} not listed in: {msg}"


# -- scenes -------------------------------------------------------------------------------------------------------
