"""The EditWM env's determinism: reset with a seed reproduces, vector envs, pickled and deep-copied clones replay
identically, rendering does not change the episode. Small config of ``conftest.py``."""

from __future__ import annotations

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest

import editwm_env
from editwm_env.env import EGO_FIELDS

from conftest import SMALL_CONFIG, merge_config
from envtools import assert_tree_equal, nearest_to_expert, rollout, step_clones, trajectory

ENV_IDS = editwm_env.ENV_IDS
OBS_KEYS = {"cameras", "ego", "candidates"}
H, W = SMALL_CONFIG["camera"]["height"], SMALL_CONFIG["camera"]["width"]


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


# -- the candidate lattice ----------------------------------------------------------------------------------------
def test_continue_lateral_replan_is_reproducible_and_differs_in_mid_change(make_env):
    """``candidates.lateral_replan = "continue"`` reads the ego's yaw rate from the history: the same seed gives the
    same episode, and once the ego is moving sideways in a lane change its candidates differ from ``restart``'s."""
    left_fast = 16 * 2 + 9  # lateral mode 2 (left, fast) at a constant speed
    cont = {"candidates": {"lateral_replan": "continue"}}
    policy = lambda obs, info: left_fast  # noqa: E731
    first = rollout(make_env("EditWM/Highway-v0", cont), 3, policy, max_steps=2)
    again = rollout(make_env("EditWM/Highway-v0", cont), 3, policy, max_steps=2)
    assert_tree_equal(trajectory(first), trajectory(again))
    restart = rollout(make_env("EditWM/Highway-v0"), 3, policy, max_steps=1)
    # at this seed the warm-up leaves the ego centred and straight: both lattices are the same, so is the first step
    np.testing.assert_array_equal(first["reset"][0]["candidates"], restart["reset"][0]["candidates"])
    after_cont, after_restart = first["steps"][0][0], restart["steps"][0][0]
    np.testing.assert_array_equal(after_cont["ego"], after_restart["ego"])
    assert np.abs(after_cont["candidates"] - after_restart["candidates"]).max() > 0.1  # [m] in mid-change
