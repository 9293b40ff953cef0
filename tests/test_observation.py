"""Observation types, the trajectory-params action space, the reward's fast path and the Gymnasium conventions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import editwm_env  # noqa: F401
from editwm_env.actions import TrajectoryParams, params_to_plan
from editwm_env.core.scene import Boxes
from editwm_env.env import EditWMEnv, InvalidActionError, validate_plan
from editwm_env.observation import KINEMATICS_FIELDS, kinematics_table


HIGHWAY = "EditWM/Highway-v0"
KIN = {"observation": {"type": "kinematics", "vehicles_count": 6}}
F = {name: i for i, name in enumerate(KINEMATICS_FIELDS)}


# -- the kinematics table on a hand-built scene ---------------------------------------------------------------------
def test_kinematics_table_known_answers():
    # ego at (100, 8) heading +x at 20 m/s; world y is to the driver's right, so world y 4 is ego-frame y +4 (left)
    boxes = Boxes(xy=np.array([[150.0, 8.0], [90.0, 4.0], [300.0, 8.0]]), heading=np.array([0.0, 0.1, 0.0]),
                  length=np.array([5.0, 5.0, 1.0]), width=np.array([2.0, 2.0, 1.0]),
                  speed=np.array([25.0, 10.0, 0.0]), kind=np.array([0, 0, 1]))
    table = kinematics_table(boxes, np.array([100.0, 8.0, 0.0, 20.0]), count=4)
    assert table.shape == (4, len(KINEMATICS_FIELDS)) and table.dtype == np.float32
    behind, ahead, obstacle, pad = table  # nearest first: 10.8 m, 50 m, 200 m, padding
    assert behind[[F["x"], F["y"]]] == pytest.approx([-10.0, 4.0])
    assert behind[[F["vx"], F["vy"]]] == pytest.approx([10 * np.cos(0.1), -10 * np.sin(0.1)], abs=1e-6)  # CW -> right
    assert behind[[F["cos_h"], F["sin_h"]]] == pytest.approx([np.cos(0.1), -np.sin(0.1)], abs=1e-6)
    assert ahead[[F["presence"], F["x"], F["y"], F["vx"], F["length"]]] == pytest.approx([1, 50, 0, 25, 5])
    assert obstacle[F["obstacle"]] == 1 and obstacle[F["x"]] == pytest.approx(200)
    assert not pad.any()  # presence 0 and zeros
    assert kinematics_table(Boxes.empty(), np.zeros(4), 3).shape == (3, len(KINEMATICS_FIELDS))


# -- spaces of every observation type ----------------------------------------------------------------------------
@pytest.mark.parametrize("extra, keys", [
    ({}, {"cameras", "ego", "candidates"}),
    ({"render_cameras": False}, {"ego", "candidates"}),
    (KIN, {"vehicles", "ego", "candidates"}),
])
def test_observation_keys_match_the_space(make_env, extra, keys):
    env = make_env(HIGHWAY, extra)
    obs, _ = env.reset(seed=3)
    assert set(env.observation_space.spaces) == keys and set(obs) == keys
    assert env.observation_space.contains(obs)
    if "vehicles" in obs:
        assert obs["vehicles"].shape == (6, len(KINEMATICS_FIELDS)) and obs["vehicles"][:, 0].sum() == 6


# -- the reward's fast path --------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id, mode", [("EditWM/Highway-v0", "candidate"), ("EditWM/Merge-v0", "candidate"),
                                          ("EditWM/Highway-v0", "trajectory_params")])
def test_fast_reward_equals_the_full_computation(make_env, env_id, mode):
    """Kinematics without privileged info scores only the executed plan; rewards and every component equal the
    full 96-candidate computation (privileged_info=True) step by step, and the episodes are identical."""
    cfg = {**KIN, "action_mode": mode}
    fast, full = make_env(env_id, cfg), make_env(env_id, {**cfg, "privileged_info": True})
    assert not fast.unwrapped._score_every_candidate and full.unwrapped._score_every_candidate
    rng = np.random.default_rng(0)
    (o1, _), (o2, i2) = fast.reset(seed=11), full.reset(seed=11)
    steps = 0
    while True:
        # a mix of the oracle and random choices visits low- and high-scoring rows
        if mode == "candidate":
            a = int(np.argmax(i2["candidate_epdms"])) if rng.random() < 0.6 else int(rng.integers(96))
        else:
            a = rng.uniform(-1, 1, (8, 2)).astype(np.float32)
        o1, r1, t1, u1, i1 = fast.step(a)
        o2, r2, t2, u2, i2 = full.step(a)
        steps += 1
        assert r1 == pytest.approx(r2, abs=1e-12)
        for key in ("metrics", "metrics_raw"):
            assert i1[key] == pytest.approx(i2[key], abs=1e-12)
        np.testing.assert_array_equal(o1["vehicles"], o2["vehicles"])
        assert (t1, u1) == (t2, u2)
        if t1 or u1:
            break
    assert steps >= 3


# -- trajectory parametrisation: every sample is a valid plan ------------------------------------------------------
@settings(max_examples=300, deadline=None)
@given(arrays(np.float64, (8, 2), elements=st.floats(-1.5, 1.5)), st.floats(0.0, 45.0))
def test_every_params_action_is_a_valid_plan(u, speed):
    plan = params_to_plan(u, speed)
    validate_plan(plan)  # raises InvalidActionError otherwise
    lim = TrajectoryParams()
    assert np.all(np.diff(np.concatenate([[0.0], plan[:, 0]])) >= 0)  # never backwards
    assert np.abs(plan[:, 1]).max() <= lim.max_offset + 1e-12 and np.abs(plan[:, 2]).max() <= lim.max_heading + 1e-12


def test_params_known_answers():
    keep = params_to_plan(np.zeros((8, 2)), 20.0)  # the zero action keeps the lane and the speed
    np.testing.assert_allclose(keep, np.stack([10.0 * np.arange(1, 9), np.zeros(8), np.zeros(8)], 1))
    brake = params_to_plan(np.tile([-1.0, 0.0], (8, 1)), 6.0)  # 6 m/s^2 from 6 m/s: stopped after 1 s
    np.testing.assert_allclose(brake[:, 0], [2.25, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0])
    left = params_to_plan(np.tile([0.0, 1.0], (8, 1)), 10.0)
    assert left[0, 1] == pytest.approx(5.0 * np.tan(0.25)) and np.all(np.diff(left[:, 1]) >= 0)
    assert left[-1, 1] == 8.0 and left[-1, 2] == 0.0  # held at max_offset, heading back to the lane's
    with pytest.raises(ValueError, match=r"shape \(8, 2\)"):
        params_to_plan(np.zeros((8, 3)), 10.0)


def test_params_mode_rejects_bad_actions(make_env):
    env = make_env(HIGHWAY, {**KIN, "action_mode": "trajectory_params"})
    env.reset(seed=0)
    with pytest.raises(InvalidActionError, match=r"shape \(8, 2\)"):
        env.step(np.zeros((8, 3), np.float32))
    with pytest.raises(InvalidActionError, match="finite"):
        env.step(np.full((8, 2), np.nan, np.float32))


# -- conventions -------------------------------------------------------------------------------------------------
def test_default_config_round_trips(make_env):
    cfg = EditWMEnv.default_config()
    assert isinstance(cfg, dict) and cfg["observation"]["type"] == "cameras" and cfg["action_mode"] == "candidate"
    cfg["scene"].update(vehicles=8, duration=2.0)
    cfg["observation"]["type"] = "kinematics"
    env = make_env(HIGHWAY, cfg, small=False)
    obs, _ = env.reset(seed=0)
    assert "vehicles" in obs and env.unwrapped.config.scene.vehicles == 8


def test_reset_options_and_crashed_flag(make_env):
    env = make_env(HIGHWAY, KIN)
    env.reset(seed=0, options=None)
    env.reset(seed=0, options={})
    with pytest.raises(ValueError, match="'config'"):
        env.reset(seed=0, options={"config": {"scene": {"vehicles": 3}}})
    _, _, terminated, _, info = env.step(0)  # the hardest brake-to-stop: nobody crashes in 0.5 s here
    assert info["crashed"] is (info["collision"] is not None) and info["crashed"] is terminated
