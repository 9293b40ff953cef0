"""benchmarks.rl with tiny sizes: the real command trains unmodified SB3 PPO / DQN, writes its files, and the saved
model loads as an agent that drives the closed-loop runner. No learning threshold here (a few dozen steps)."""

from __future__ import annotations

import csv
import json

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.env_checker import check_env as sb3_check_env  # noqa: E402

import editwm_env  # noqa: E402,F401
from agents.adapters.sb3 import SB3Agent  # noqa: E402
from benchmarks import rl  # noqa: E402
from editwm_env.metrics import COMPONENTS  # noqa: E402

TINY = json.dumps({"scene": {"duration": 2, "vehicles": 8, "warmup": 1.5}})  # 4 decisions per episode


def _train(tmp_path, name: str, *extra: str) -> tuple[dict, object]:
    out = tmp_path / name
    result = rl.main(["--timesteps", "32", "--config", TINY, "--out", str(out), *extra])
    return result, out


def test_ppo_candidates_trains_saves_logs_and_evaluates(tmp_path):
    recipe = json.dumps({"n_steps": 16, "batch_size": 16, "n_epochs": 1})
    result, out = _train(tmp_path, "ppo", "--algo", "ppo", "--workers", "2", "--recipe", recipe, "--eval-seeds", "1")
    for name in ("model.zip", "vecnormalize.pkl", "rl_config.json", "progress.csv", "episodes.csv",
                 "learning_curve.png", "train_stats.json", "eval/episodes.csv", "eval/summary.json"):
        assert (out / name).exists(), name
    assert result["train"]["timesteps"] >= 32 and result["train"]["workers"] == 2
    with (out / "episodes.csv").open() as fh:
        episodes = list(csv.DictReader(fh))
    assert episodes and all(0.0 <= float(e["EPDMS"]) <= 1.0 for e in episodes)
    with (out / "progress.csv").open() as fh:  # the episode metrics reached SB3's logger
        header = next(csv.reader(fh))
    assert {f"episode/{k}" for k in ("EPDMS", *COMPONENTS)} <= set(header)
    rows = json.loads((out / "eval" / "episodes.json").read_text())
    agents = {r["agent"] for r in rows}
    assert any("SB3Agent" in a for a in agents) and "keep_lane" in agents and not any(r["failed"] for r in rows)


def test_dqn_and_trajectory_params_ppo_models_load_and_act(tmp_path):
    dqn_recipe = json.dumps({"learning_starts": 8, "buffer_size": 200, "batch_size": 8})
    _, dqn_out = _train(tmp_path, "dqn", "--algo", "dqn", "--workers", "1", "--recipe", dqn_recipe,
                        "--eval-seeds", "0")
    ppo_recipe = json.dumps({"n_steps": 16, "batch_size": 16, "n_epochs": 1})
    _, traj_out = _train(tmp_path, "traj", "--algo", "ppo", "--action-mode", "trajectory_params", "--workers", "1",
                         "--recipe", ppo_recipe, "--eval-seeds", "0")
    for out, mode in ((dqn_out, "candidate"), (traj_out, "trajectory_params")):
        agent = SB3Agent(str(out / "model.zip"))
        assert agent.action_mode == mode and agent.env_config()["observation"]["type"] == "kinematics"
        env = gym.make("EditWM/Highway-v0", config={**json.loads(TINY), **agent.env_config()})
        obs, info = env.reset(seed=10_000)
        a = agent.act(obs, info)
        assert env.action_space.contains(a if mode == "candidate" else np.asarray(a, np.float32))
        env.step(a)
        env.close()


def test_sb3_env_checker_passes_in_trajectory_params_mode():
    env = gym.make("EditWM/Highway-v0", config={**json.loads(TINY), "action_mode": "trajectory_params",
                                               "observation": {"type": "kinematics"}})
    sb3_check_env(env.unwrapped, warn=False)
    env.close()


def test_rl_command_rejects_bad_combinations(tmp_path):
    with pytest.raises(SystemExit, match="discrete"):
        rl.main(["--algo", "dqn", "--action-mode", "trajectory_params", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="may not set 'observation'"):
        rl.main(["--config", '{"observation": {"type": "cameras"}}', "--out", str(tmp_path)])
