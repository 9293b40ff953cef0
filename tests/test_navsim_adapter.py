"""The NAVSIM-style agent adapter: the input it builds, resampling, and an agent written to NAVSIM's interface
driving a whole episode exactly like the equivalent native agent."""

from __future__ import annotations

import numpy as np
import pytest

from agents.adapters.navsim import (AgentInput, ConstantVelocityNavsimAgent, NavsimAdapter, Trajectory,
                                    TrajectorySampling, resample)
from agents.baselines import ConstantVelocityAgent
from benchmarks.closed_loop import episode
from editwm_env.wrappers import RecordEpisodeMetrics


class Recorder(ConstantVelocityNavsimAgent):
    """The constant-velocity agent, keeping every input it was given."""

    requires_cameras = True

    def __init__(self):
        super().__init__()
        self.inputs: list[AgentInput] = []

    def compute_trajectory(self, agent_input):
        self.inputs.append(agent_input)
        return super().compute_trajectory(agent_input)


def test_agent_input_has_navsim_shapes_and_frames(make_env):
    env = make_env("EditWM/Highway-v0", {"action_mode": "trajectory"})
    agent = NavsimAdapter(Recorder())
    assert agent.env_config() == {"action_mode": "trajectory", "privileged_info": False, "render_cameras": True}
    obs, info = env.reset(seed=2)
    for _ in range(3):
        seen = obs  # what the last input was built from
        obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
    inp, obs = agent.inner.inputs[-1], seen
    assert len(inp.ego_statuses) == len(inp.cameras) == 4
    now = inp.ego_statuses[-1]
    np.testing.assert_allclose(now.ego_pose, 0.0, atol=1e-9)  # the current frame is the origin
    xs = [s.ego_pose[0] for s in inp.ego_statuses]
    assert xs[0] == xs[1] < xs[2] < xs[3] == 0.0  # 3 decisions seen: the oldest is repeated, then forward motion
    assert now.ego_velocity == pytest.approx([obs["ego"][0], 0.0]) and now.driving_command.sum() == 1.0
    np.testing.assert_array_equal(inp.cameras[-1].cam_f0.image, obs["cameras"][-1][0])
    np.testing.assert_array_equal(inp.cameras[-1].cam_b0.image, obs["cameras"][-1][3])
    assert inp.cameras[-1].cam_l1.image is None
    assert inp.ego_statuses[0].ego_pose[0] < 0  # history lies behind the ego


def test_navsim_agent_drives_like_the_native_one(make_env):
    """An agent written to NAVSIM's interface, through the adapter, gives the native baseline's episode exactly."""
    rows = []
    for agent in (NavsimAdapter(ConstantVelocityNavsimAgent()), ConstantVelocityAgent()):
        env = RecordEpisodeMetrics(make_env("EditWM/Highway-v0", {"action_mode": "trajectory",
                                                                  "render_cameras": False}))
        row = episode(env, agent, seed=10_001)
        row.pop("wall_time")
        rows.append(row)
    assert rows[0].keys() == rows[1].keys()
    for k, v in rows[0].items():  # NaN (no collision time) equals NaN
        assert v == rows[1][k] or (v != v and rows[1][k] != rows[1][k]), k


def test_resample_and_trajectory_checks():
    fine = TrajectorySampling(num_poses=40, interval_length=0.1)  # a 10 Hz plan
    t = np.arange(1, 41) * 0.1
    traj = Trajectory(np.stack([20 * t, 0.5 * t, 0.01 * t], 1), fine)
    want = np.arange(1, 9) * 0.5
    np.testing.assert_allclose(resample(traj), np.stack([20 * want, 0.5 * want, 0.01 * want], 1), atol=1e-12)
    with pytest.raises(ValueError, match=r"\(8, 3\)"):
        Trajectory(np.zeros((6, 3)))
    with pytest.raises(ValueError, match="covers 2 s"):
        resample(Trajectory(np.zeros((4, 3)), TrajectorySampling(4, 0.5)))
