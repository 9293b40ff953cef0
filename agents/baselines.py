"""Reference and naive agents: expert, oracle, constant velocity, keep lane, random (registered by name in
agents.registry)."""

from __future__ import annotations

import numpy as np

from agents.base import Agent
from editwm_env.core.candidates import LATERAL_MODES
from editwm_env.core.tracker import PLAN_DT, PLAN_STEPS

__all__ = ["ExpertAgent", "OracleAgent", "ConstantVelocityAgent", "KeepLaneAgent", "RandomAgent",
           "KEEP_LANE_SAME_SPEED"]

# candidate index = 16 * lateral mode + profile; profiles: 4 brake-to-stop, 11 speed deltas, 1 follow
KEEP_LANE_SAME_SPEED = 16 * LATERAL_MODES.index("keep") + 4 + 5  # keep lane, speed delta 0


def _need(info: dict | None, key: str, agent: str) -> np.ndarray:
    if info is None or key not in info:
        hint = " (make the env with privileged_info=True)" if key == "candidate_epdms" else ""
        raise KeyError(f"{agent} needs info[{key!r}]{hint}")
    return info[key]


class ExpertAgent(Agent):
    """Plays the IDM/MOBIL expert's 4 s plan (privileged: it comes from the forecast). In candidate mode it
    picks the candidate nearest to that plan (mean pose distance)."""

    name = "expert"
    privileged = True

    def __init__(self, action_mode: str = "trajectory"):
        if action_mode not in ("trajectory", "candidate"):
            raise ValueError(f"action_mode must be 'trajectory' or 'candidate', got {action_mode!r}")
        self.action_mode = action_mode

    def act(self, obs, info=None):
        plan = np.asarray(_need(info, "expert_plan", self.name), dtype=np.float32)
        if self.action_mode == "trajectory":
            return plan
        d = np.linalg.norm(obs["candidates"][:, :, :2] - plan[None, :, :2], axis=-1).mean(axis=1)
        return int(np.argmin(d))


class OracleAgent(Agent):
    """Picks the candidate with the highest true EPDMS (privileged): the ceiling of the candidate pool."""

    name = "oracle"
    privileged = True

    def act(self, obs, info=None):
        return int(np.argmax(_need(info, "candidate_epdms", self.name)))


class ConstantVelocityAgent(Agent):
    """Drives straight ahead at its current speed: the plan x = v t, y = 0, heading 0 (ego frame)."""

    name = "constant_velocity"
    action_mode = "trajectory"

    def act(self, obs, info=None):
        v = max(float(obs["ego"][0]), 0.0)
        t = np.arange(1, PLAN_STEPS + 1) * PLAN_DT
        return np.stack([v * t, np.zeros_like(t), np.zeros_like(t)], axis=1).astype(np.float32)


class KeepLaneAgent(Agent):
    """Always the keep-lane, same-speed candidate: follows the lane at constant speed, never reacts."""

    name = "keep_lane"

    def act(self, obs, info=None):
        return KEEP_LANE_SAME_SPEED


class RandomAgent(Agent):
    """A uniformly random candidate, from its own generator (seeded by :meth:`reset`)."""

    name = "random"

    def __init__(self):
        self.rng = np.random.default_rng(0)

    def reset(self, seed=None):
        self.rng = np.random.default_rng(seed)

    def act(self, obs, info=None):
        return int(self.rng.integers(len(obs["candidates"])))
