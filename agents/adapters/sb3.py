"""A saved stable-baselines3 model (written by ``python -m benchmarks.rl``) as an :class:`agents.Agent`.

    python -m benchmarks.closed_loop --agents 'expert,keep_lane,agents.adapters.sb3:SB3Agent?model=runs/rl/ppo'

``model`` is the run directory of ``benchmarks.rl`` (or its ``model.zip``): the directory also holds
``rl_config.json`` (the algorithm and the env config the policy was trained with: action mode and observation type)
and ``vecnormalize.pkl`` (the observation normalisation statistics). The agent states that env config through
:meth:`env_config`, so the runner makes the same kind of env the policy learned on; it reads nothing privileged.
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import Agent

__all__ = ["SB3Agent", "RL_CONFIG", "MODEL_FILE", "NORMALISER_FILE", "resolve_run"]

RL_CONFIG = "rl_config.json"
MODEL_FILE = "model.zip"
NORMALISER_FILE = "vecnormalize.pkl"


def resolve_run(model: str | Path) -> Path:
    """The run directory of ``model`` (a directory, or the model.zip inside one). Raises FileNotFoundError naming
    what is missing."""
    p = Path(model)
    run = p.parent if p.suffix == ".zip" else p
    for name in (MODEL_FILE, RL_CONFIG):
        if not (run / name).exists():
            raise FileNotFoundError(f"{run / name} is missing: model= must be a run directory of benchmarks.rl "
                                    f"(holding {MODEL_FILE}, {RL_CONFIG} and {NORMALISER_FILE}) or its {MODEL_FILE}")
    return run


class SB3Agent(Agent):
    """Acts with a trained SB3 policy (PPO or DQN), deterministically by default.

    Args:
        model: a ``benchmarks.rl`` run directory or its ``model.zip``.
        deterministic: the policy's mode (True) or a sample from it (False).
    """

    name = "sb3"
    privileged = False

    def __init__(self, model: str, deterministic: bool = True):
        from stable_baselines3 import DQN, PPO

        run = resolve_run(model)
        self.run = run
        self.meta: dict = json.loads((run / RL_CONFIG).read_text())
        algo = {"ppo": PPO, "dqn": DQN}[self.meta["algo"]]
        self.model = algo.load(run / MODEL_FILE, device="cpu")
        self.action_mode = self.meta["env_config"]["action_mode"]
        self.deterministic = bool(deterministic)
        self.normaliser = None
        if (run / NORMALISER_FILE).exists():
            with open(run / NORMALISER_FILE, "rb") as fh:
                self.normaliser = pickle.load(fh)  # a VecNormalize without its venv: only its statistics are used
            self.normaliser.training = False
        self.keys = list(self.model.observation_space.spaces)
        self.name = f"sb3_{self.meta['algo']}"

    def env_config(self) -> dict:
        """The env config the policy was trained with (action mode, observation type), nothing privileged."""
        cfg = self.meta["env_config"]
        return {"action_mode": cfg["action_mode"], "privileged_info": False, "observation": cfg["observation"]}

    def act(self, obs: dict, info: dict | None = None) -> Any:
        missing = [k for k in self.keys if k not in obs]
        if missing:
            raise KeyError(f"the policy reads obs keys {self.keys}; the env gives {sorted(obs)} (missing {missing}): "
                           f"make the env with the agent's env_config() {self.env_config()}")
        x = {k: np.asarray(obs[k], np.float32)[None] for k in self.keys}  # a batch of one
        if self.normaliser is not None:
            x = self.normaliser.normalize_obs(x)
        action, _ = self.model.predict(x, deterministic=self.deterministic)
        return int(action[0]) if self.action_mode == "candidate" else np.asarray(action[0], np.float32)
