"""The EditWM Gymnasium environment: the Env contract, determinism, privileged info, scenes (actions:
tests/test_env_actions.py).

Most tests use the small config of ``conftest.py`` (8 vehicles, 5 s = 10 decisions, 32 x 64 cameras): none of
the properties here depends on the scene size, and a small step is ~3x cheaper than a default one.
"""

from __future__ import annotations

import copy
import dataclasses
import pickle
import re
import warnings
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import editwm_env
from editwm_env.render.cameras import VIEW_NAMES
from editwm_env.config import ConfigError, EnvConfig
from editwm_env.env import EGO_FIELDS, HISTORY_FRAMES, EditWMEnv
from editwm_env.forecast import run_forecast
from editwm_env.core.frames import wrap_angle
from editwm_env.metrics import COMPONENTS

from conftest import SMALL_CONFIG, merge_config

ENV_IDS = editwm_env.ENV_IDS
# the scenarios on roads (platoons ahead of and behind the ego); the junctions spawn highway-env's way instead
# (tests/test_intersection.py, tests/test_roundabout.py check their traffic)
ROAD_IDS = tuple(i for i in ENV_IDS if i not in ("EditWM/Intersection-v0", "EditWM/Roundabout-v0"))
OBS_KEYS = {"cameras", "ego", "candidates"}
H, W = SMALL_CONFIG["camera"]["height"], SMALL_CONFIG["camera"]["width"]
DECISIONS = int(round(SMALL_CONFIG["scene"]["duration"] * 2))  # 10


# -- helpers ------------------------------------------------------------------------------------------------------
def assert_tree_equal(a: Any, b: Any, path: str = "") -> None:
    """Exact, recursive equality of dicts / lists / tuples / numpy arrays / scalars (NaN equals NaN)."""
    where = path or "<root>"
    if isinstance(a, dict):
        assert isinstance(b, dict), f"{where}: dict vs {type(b).__name__}"
        assert a.keys() == b.keys(), f"{where}: keys {sorted(a)} vs {sorted(b)}"
        for k in a:
            assert_tree_equal(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b), f"{where}: {type(a).__name__}[{len(a)}] vs {b!r}"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_tree_equal(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), f"{where}: ndarray vs {type(b).__name__}"
        assert a.dtype == b.dtype and a.shape == b.shape, f"{where}: {a.dtype}{a.shape} vs {b.dtype}{b.shape}"
        assert np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"), f"{where}: arrays differ"
    elif isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        pass
    else:
        assert type(a) is type(b), f"{where}: {type(a).__name__} vs {type(b).__name__}"
        assert a == b, f"{where}: {a!r} != {b!r}"


def nearest_to_expert(obs: dict, info: dict) -> int:
    """The candidate closest to the expert plan (a policy that depends on the observation and keeps driving)."""
    d = np.linalg.norm(obs["candidates"][..., :2] - info["expert_plan"][None, :, :2], axis=-1).sum(axis=1)
    return int(np.argmin(d))


Policy = Callable[[dict, dict], Any]


def rollout(env: gym.Env, seed: int | None, policy: Policy = nearest_to_expert, max_steps: int = 1000,
            render: bool = False) -> dict:
    """Reset with ``seed`` and play ``policy`` to the end (or ``max_steps``). Records everything returned."""
    obs, info = env.reset(seed=seed)
    out: dict = {"reset": (obs, info), "actions": [], "steps": [], "renders": []}
    if render:
        out["renders"].append(env.render())
    for _ in range(max_steps):
        action = policy(obs, info)
        obs, reward, terminated, truncated, info = env.step(action)
        out["actions"].append(action)
        out["steps"].append((obs, reward, terminated, truncated, info))
        if render:
            out["renders"].append(env.render())
        if terminated or truncated:
            break
    return out


def trajectory(out: dict) -> dict:
    """The parts of a rollout two runs must agree on."""
    return {"reset": out["reset"], "actions": out["actions"], "steps": out["steps"]}


def step_clones(envs: list, actions: list) -> list[list]:
    """Step every env with the same actions; returns per env the list of step results."""
    return [[env.step(a) for a in actions] for env in envs]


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


# -- reset ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reset_with_the_same_seed_reproduces(make_env, env_id):
    env = make_env(env_id)
    first = rollout(env, 7, max_steps=3)
    rollout(env, 8, max_steps=2)  # something else in between
    again = rollout(env, 7, max_steps=3)
    assert_tree_equal(trajectory(first), trajectory(again))
    # an unseeded reset continues the seeded generator: a new, but reproducible, episode
    env.reset(seed=7)
    o1, _ = env.reset()
    env.reset(seed=7)
    o2, _ = env.reset()
    assert_tree_equal(o1, o2)
    assert not np.array_equal(o1["candidates"], first["reset"][0]["candidates"])


# -- actions ------------------------------------------------------------------------------------------------------
def _make_small_highway() -> gym.Env:
    return gym.make("EditWM/Highway-v0", config=merge_config(SMALL_CONFIG, {"scene": {"duration": 1.5}}))


def test_async_vector_env():
    venv = gym.vector.AsyncVectorEnv([_make_small_highway] * 2)
    try:
        obs, info = venv.reset(seed=[11, 12])
        assert obs["cameras"].shape == (2, 4, 4, H, W, 3) and obs["cameras"].dtype == np.uint8
        assert obs["candidates"].shape == (2, 96, 8, 3) and obs["ego"].shape == (2, len(EGO_FIELDS))
        # each sub-env is the same as a single env with its seed (the subprocess changes nothing)
        single = _make_small_highway()
        s_obs, _ = single.reset(seed=11)
        for k in OBS_KEYS:
            np.testing.assert_array_equal(obs[k][0], s_obs[k])
        s_step = single.step(15)
        single.close()
        for t in range(4):  # the episode has 3 decisions: the 4th step is the vector env's autoreset
            obs, reward, terminated, truncated, info = venv.step(np.array([15, 30]))
            assert reward.shape == (2,) and np.all((reward >= 0) & (reward <= 1))
            assert venv.single_observation_space.contains({k: v[0] for k, v in obs.items()})
            if t == 0:
                np.testing.assert_array_equal(obs["candidates"][0], s_step[0]["candidates"])
                assert reward[0] == s_step[1]
            if t == 2:
                assert truncated.all() and not terminated.any()
    finally:
        venv.close()


@pytest.mark.parametrize("clone", ["pickle", "deepcopy"])
def test_clones_replay_identically(make_env, clone):
    env = make_env("EditWM/Merge-v0", {"privileged_info": True})
    obs, info = env.reset(seed=4)
    env.step(nearest_to_expert(obs, info))
    if clone == "pickle":
        twin = pickle.loads(pickle.dumps(env))
    else:
        twin = copy.deepcopy(env)
    actions = [15, 41, 9]
    mine, theirs = step_clones([env, twin], actions)
    assert_tree_equal(mine, theirs)
    twin.close()


# -- rendering ----------------------------------------------------------------------------------------------------
def test_render_rgb_array_does_not_change_the_episode(make_env):
    rendered = make_env("EditWM/TwoWay-v0", render_mode="rgb_array")
    plain = make_env("EditWM/TwoWay-v0")
    a = rollout(rendered, 9, max_steps=4, render=True)
    b = rollout(plain, 9, max_steps=4)
    assert_tree_equal(trajectory(a), trajectory(b))
    for img in a["renders"]:
        assert isinstance(img, np.ndarray) and img.dtype == np.uint8
        assert img.ndim == 3 and img.shape[2] == 3 and img.shape[0] > H and img.shape[1] > W
        assert img.std() > 0  # not a blank frame
    assert not np.array_equal(a["renders"][0], a["renders"][-1])
    assert plain.render() is None


# -- the expert ---------------------------------------------------------------------------------------------------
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
