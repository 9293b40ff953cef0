"""Baseline agents act within the action space, deterministically, and rank as a sane metric predicts."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import SMALL_CONFIG, merge_config

from agents import BASELINES, KeepLaneAgent, make_agent
from agents.baselines import KEEP_LANE_SAME_SPEED
from editwm_env.core.candidates import LATERAL_MODES, NUM_CANDIDATES
from editwm_env.core.frames import pose_ego_to_world
from editwm_env.wrappers import RecordEpisodeMetrics


def _env(agent, extra=None):
    cfg = merge_config(SMALL_CONFIG, {"action_mode": agent.action_mode, "privileged_info": agent.privileged,
                                      "render_cameras": False, **(extra or {})})
    return RecordEpisodeMetrics(gym.make("EditWM/Highway-v0", config=cfg))


def _run(agent, seed, extra=None):
    env = _env(agent, extra)
    agent.reset(seed)
    obs, info = env.reset(seed=seed)
    actions = []
    while True:
        a = agent.act(obs, info)
        assert env.action_space.contains(np.asarray(a, dtype=np.float32) if agent.action_mode == "trajectory"
                                         else a), f"{agent.name} gave {a!r}"
        actions.append(np.asarray(a).copy())
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            return actions, info["episode_metrics"]


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_baselines_act_in_the_action_space_and_deterministically(name):
    a1, m1 = _run(make_agent(name), seed=3)
    a2, m2 = _run(make_agent(name), seed=3)
    assert len(a1) == len(a2)
    for x, y in zip(a1, a2):
        np.testing.assert_array_equal(x, y)
    assert m1.keys() == m2.keys()
    for k in m1:  # NaN (no collision time) equals NaN here
        assert m1[k] == m2[k] or (m1[k] != m1[k] and m2[k] != m2[k]), k


def test_keep_lane_index_is_keep_lane_at_constant_speed():
    assert KEEP_LANE_SAME_SPEED // 16 == LATERAL_MODES.index("keep")
    assert 0 <= KEEP_LANE_SAME_SPEED < NUM_CANDIDATES
    env = gym.make("EditWM/Highway-v0", config=merge_config(SMALL_CONFIG, {"render_cameras": False}))
    obs, info = env.reset(seed=0)
    plan = obs["candidates"][KeepLaneAgent().act(obs)]
    ego = info["ego_state_world"]
    world = pose_ego_to_world(plan.astype(np.float64), ego[:2], ego[2])
    lane_y = 4.0 * info["lane_index"][2]  # straight_road_network: lane i is centred at world y = 4 i
    # along the lane (world x) at about the current speed, ending on the lane centre with the lane's heading
    v = float(obs["ego"][0])
    np.testing.assert_allclose(np.diff(world[:, 0]), v * 0.5, atol=0.5)
    assert world[-1, 1] == pytest.approx(lane_y, abs=0.05)
    assert world[-1, 2] == pytest.approx(0.0, abs=0.01)


def test_oracle_needs_privileged_info():
    env = gym.make("EditWM/Highway-v0", config=merge_config(SMALL_CONFIG, {"render_cameras": False}))
    obs, info = env.reset(seed=0)
    with pytest.raises(KeyError, match="privileged_info=True"):
        make_agent("oracle").act(obs, info)


@pytest.mark.parametrize("name, mode, privileged", [
    ("expert", "trajectory", True), ("oracle", "candidate", True), ("constant_velocity", "trajectory", False),
    ("keep_lane", "candidate", False), ("random", "candidate", False)])
def test_baselines_state_the_env_config_they_need(name, mode, privileged):
    """What the runners used to set by hand: the action mode and privileged info, nothing else (no camera need)."""
    assert make_agent(name).env_config() == {"action_mode": mode, "privileged_info": privileged}
    assert make_agent("expert", action_mode="candidate").env_config()["action_mode"] == "candidate"


def test_unknown_agent():
    with pytest.raises(ValueError, match="available"):
        make_agent("nope")


def test_oracle_beats_random_and_episode_metrics_are_consistent():
    _, oracle = _run(make_agent("oracle"), seed=5)
    _, rnd = _run(make_agent("random"), seed=5)
    _, expert = _run(make_agent("expert"), seed=5)
    assert oracle["EPDMS"] > rnd["EPDMS"]
    assert expert["EPDMS"] > rnd["EPDMS"]
    for m in (oracle, rnd, expert):
        assert 0.0 <= m["EPDMS"] <= 1.0 and m["decisions"] >= 1
        assert m["duration"] == pytest.approx(0.5 * m["decisions"])
    assert expert["progress"] > 0 and not expert["collision_at_fault"]
