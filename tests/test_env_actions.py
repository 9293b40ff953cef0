"""EditWMEnv's actions: candidate indices, raw trajectories and their validation, stepping outside an episode."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest

from editwm_env.env import EditWMEnv, InvalidActionError
from conftest import SMALL_CONFIG
from test_env import assert_tree_equal, nearest_to_expert, rollout



@pytest.mark.parametrize("action", [15, np.int64(15), np.int32(15), np.uint8(15), np.int16(15), np.array(15)])
def test_candidate_mode_accepts_integers(make_env, action):
    env = make_env("EditWM/Highway-v0", {"render_cameras": False})
    obs, _ = env.reset(seed=3)
    reference = copy.deepcopy(env.unwrapped)
    got = env.step(action)
    assert_tree_equal(got, reference.step(15))
    np.testing.assert_array_equal(got[4]["executed_plan"], obs["candidates"][15])


@pytest.mark.parametrize(
    "action, words",
    [
        (-1, ["[0, 96)", "-1"]),
        (96, ["[0, 96)", "96"]),
        (10**12, ["[0, 96)"]),
        (np.int64(-5), ["[0, 96)", "-5"]),
        (3.0, ["integer", "3.0"]),
        (np.float32(2.0), ["integer"]),
        (True, ["integer", "True"]),
        (np.bool_(False), ["integer", "False"]),
        (np.array([1, 2]), ["integer", "trajectory"]),
        (np.array([[4]]), ["integer"]),
        (np.zeros((8, 3), np.float32), ["integer", "trajectory"]),
        ("3", ["integer"]),
        (None, ["integer"]),
    ],
)
def test_candidate_mode_rejects_invalid_actions(make_env, action, words):
    env = make_env("EditWM/Highway-v0", {"render_cameras": False})
    obs, info = env.reset(seed=3)
    reference = copy.deepcopy(env.unwrapped)
    with pytest.raises(InvalidActionError) as err:
        env.unwrapped.step(action)
    for w in words:
        assert w in str(err.value), f"{w!r} missing from: {err.value}"
    assert isinstance(err.value, ValueError)
    # the rejected action left the episode untouched
    a = nearest_to_expert(obs, info)
    assert_tree_equal(env.unwrapped.step(a), reference.step(a))


def straight_plan(speed: float, n: int = 8) -> np.ndarray:
    t = np.arange(1, n + 1) * 0.5
    return np.stack([speed * t, np.zeros(n), np.zeros(n)], axis=-1)


def bad_plans() -> list:
    plan = straight_plan(20.0)
    nan, inf, ninf = plan.copy(), plan.copy(), plan.copy()
    nan[3, 1] = np.nan
    inf[5, 0] = np.inf
    ninf[0, 2] = -np.inf
    reverse = straight_plan(-4.0)  # 2 m backwards every 0.5 s
    back_late = plan.copy()
    back_late[6:, 0] = plan[4, 0]  # stops, then jumps back 10 m
    too_fast = straight_plan(100.0)
    jump = plan.copy()
    jump[4, 1] = 25.0  # 25 m sideways in 0.5 s: 50+ m/s
    side = np.stack([np.arange(1, 9) * 4.0, np.linspace(4.0, 32.0, 8), np.zeros(8)], -1)
    turn = plan.copy()
    turn[-1, 2] = 2.0
    return [
        (straight_plan(20.0, 7), ["shape", "(8, 3)", "(7, 3)"]),
        (plan[:, :2], ["shape", "(8, 2)"]),
        (plan.ravel(), ["shape"]),
        (plan[None], ["shape"]),
        (7, ["shape"]),
        (nan, ["non-finite", "pose 3"]),
        (inf, ["non-finite", "pose 5"]),
        (ninf, ["non-finite"]),
        (reverse, ["reverses"]),
        (back_late, ["reverses"]),
        (too_fast, ["m/s"]),
        (jump, ["m/s"]),
        (side, ["sideways"]),
        (turn, ["90 degrees"]),
        (np.full((8, 3), "a"), ["numeric"]),
    ]


def test_trajectory_mode(make_env):
    env = make_env("EditWM/Merge-v0", {"action_mode": "trajectory", "render_cameras": False})
    assert isinstance(env.action_space, gym.spaces.Box) and env.action_space.shape == (8, 3)
    obs, info = env.reset(seed=2)
    reference = copy.deepcopy(env.unwrapped)
    # rejected plans raise a helpful error and leave the episode untouched
    for plan, words in bad_plans():
        with pytest.raises(InvalidActionError) as err:
            env.unwrapped.step(plan)
        for w in words:
            assert w in str(err.value), f"{w!r} missing from: {err.value}"
    # the expert plan is accepted, as float32 (as given in info), float64 or nested lists alike
    plan = info["expert_plan"]
    assert plan.dtype == np.float32 and plan.shape == (8, 3)
    got = env.step(plan)
    assert_tree_equal(got, reference.step(plan))
    clone = copy.deepcopy(env.unwrapped)
    plan = got[4]["expert_plan"]
    a = env.step(plan.astype(np.float64))
    b = clone.step(plan.tolist())
    assert_tree_equal(a, b)
    np.testing.assert_array_equal(a[4]["executed_plan"], plan)


def test_trajectory_mode_candidate_rows_are_valid_plans(make_env):
    # every candidate of the pool passes the trajectory validator (a planner may return any of them)
    env = make_env("EditWM/TwoWay-v0", {"action_mode": "trajectory", "render_cameras": False})
    obs, _ = env.reset(seed=5)
    base = env.unwrapped
    for i in (0, 20, 40, 63, 95):
        clone = copy.deepcopy(base)
        _, reward, _, _, info = clone.step(obs["candidates"][i])
        assert 0.0 <= reward <= 1.0 and info["executed_plan"].shape == (8, 3)


def test_step_before_reset_raises():
    env = EditWMEnv("highway", config=SMALL_CONFIG)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.close()
    env = gym.make("EditWM/TwoWay-v0", config=SMALL_CONFIG)
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(0)
    env.close()


def test_step_after_the_end_raises(make_env):
    env = make_env("EditWM/Highway-v0", {"scene": {"duration": 1.0}, "render_cameras": False})
    run = rollout(env, 0)
    assert len(run["steps"]) == 2 and run["steps"][-1][3]
    obs, info = run["steps"][-1][0], run["steps"][-1][4]
    with pytest.raises(RuntimeError, match="reset"):
        env.step(nearest_to_expert(obs, info))
    # and a reset starts a fresh episode
    obs, info = env.reset(seed=1)
    _, _, terminated, truncated, info = env.step(nearest_to_expert(obs, info))
    assert info["decision"] == 1 and not (terminated or truncated)


# -- vector envs, pickling, copies --------------------------------------------------------------------------------
