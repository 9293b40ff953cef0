"""Train an unmodified stable-baselines3 algorithm on EditWM-Env, then evaluate it in closed loop beside the planners.

    python -m benchmarks.rl --algo ppo --timesteps 20000 --eval-seeds 20 --out runs/rl/ppo          # the recipe
    python -m benchmarks.rl --algo dqn --timesteps 20000 --eval-seeds 20 --out runs/rl/dqn
    python -m benchmarks.rl --algo ppo --action-mode trajectory_params --out runs/rl/ppo_traj
    python -m benchmarks.compare runs/rl/ppo/eval --pairs 'sb3_ppo-keep_lane'   # paired with the baselines

Top to bottom (CleanRL style): seed, a vector env with one worker process per core (``SubprocVecEnv``,
``--workers``; ``DummyVecEnv`` for 1) of the scenario with kinematics observations and no privileged info (the
reward's fast path: only the executed plan is scored), observations normalised by ``VecNormalize`` (statistics
saved beside the model; rewards are EPDMS in [0, 1] and stay as they are), the algorithm with the default recipe
below, a callback that logs every finished episode's EPDMS components and outcomes through SB3's logger (under
``episode/``; CSV always, TensorBoard when ``tensorboard`` is installed) and to ``episodes.csv``, the model, a
learning curve (``learning_curve.png``: per-episode EPDMS and its running mean against timesteps), the training
throughput, then ``benchmarks.closed_loop`` on the held-out seeds (10000 ...) with the trained policy as the agent
``agents.adapters.sb3:SB3Agent?model=<out>`` next to the expert and keep-lane baselines (``<out>/eval``, which
``benchmarks.compare`` reads like any closed-loop run).

Default recipe (highway-env's documented SB3 settings for its highway tasks, at this env's 2 Hz decisions):
PPO ``MultiInputPolicy`` [256, 256], n_steps 128 per worker, batch 64, 10 epochs, lr 3e-4, gamma 0.8; DQN
``MultiInputPolicy`` [256, 256], lr 5e-4, buffer 15 000, learning starts 200, batch 32, gamma 0.8, target update
every 50 steps, exploration over 70 % of training. Kinematics table of the 10 nearest road users.

Writes to ``--out``: ``model.zip``, ``vecnormalize.pkl``, ``rl_config.json`` (algo, recipe, env config, args),
``progress.csv`` (SB3's logger), ``episodes.csv``, ``learning_curve.png``, ``train_stats.json`` (steps/s) and
``eval/`` (closed-loop rows and summary).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import editwm_env  # noqa: F401  (registers the environments)
from agents.adapters.sb3 import MODEL_FILE, NORMALISER_FILE, RL_CONFIG
from agents.cli import dataclass_cli, parse_config, run_cli
from editwm_env.io import write_json
from editwm_env.metrics import COMPONENTS
from editwm_env.scenarios import ENV_ID_BY_NAME
from editwm_env.wrappers import RecordEpisodeMetrics

try:
    from stable_baselines3.common.callbacks import BaseCallback
except ImportError as e:  # pragma: no cover
    raise ImportError('benchmarks.rl needs stable-baselines3: pip install -e ".[rl]"') from e

__all__ = ["Args", "RECIPES", "EPISODE_KEYS", "env_config", "make_vec_env", "EpisodeMetricsCallback", "main"]

SCENARIO_IDS = ENV_ID_BY_NAME  # name -> Gymnasium id, a live view of the scenario registry
EPISODE_KEYS = ("EPDMS", *COMPONENTS, "collision", "collision_at_fault", "progress", "offroad_time", "decisions")
"""Episode metrics (editwm_env.wrappers.RecordEpisodeMetrics) logged under ``episode/`` per finished episode."""

RECIPES = {
    "ppo": dict(n_steps=128, batch_size=64, n_epochs=10, learning_rate=3e-4, gamma=0.8,
                policy_kwargs=dict(net_arch=[256, 256])),
    "dqn": dict(learning_rate=5e-4, buffer_size=15_000, learning_starts=200, batch_size=32, gamma=0.8,
                train_freq=1, gradient_steps=1, target_update_interval=50, exploration_fraction=0.7,
                policy_kwargs=dict(net_arch=[256, 256])),
}
"""The default hyper-parameters of each algorithm (``--recipe`` JSON overrides them key by key)."""


@dataclass
class Args:
    """Train and evaluate an SB3 agent on EditWM-Env."""

    algo: str = "ppo"
    """ppo or dqn (stable-baselines3, unmodified)."""
    timesteps: int = 20_000
    """Environment steps (decisions, 0.5 s each) to train for, over all workers."""
    eval_seeds: int = 20
    """Held-out closed-loop episodes (seeds 10000 ...) to evaluate on after training; 0 skips the evaluation."""
    out: str = "runs/rl/ppo"
    """Output directory (model, logs, curve, evaluation)."""
    scenario: str = "highway"
    """Scenario to train and evaluate on (a registered one: highway, merge, two_way, cut_in, sudden_brake, ...)."""
    action_mode: str = "candidate"
    """candidate (Discrete(96): PPO and DQN) or trajectory_params (Box(-1, 1, (8, 2)): PPO only)."""
    workers: int = 2
    """Vector-env worker processes (one per core; 1 runs the env in this process)."""
    config: str = "{}"
    """JSON overrides of the env config, e.g. '{"scene": {"duration": 10}}'."""
    recipe: str = "{}"
    """JSON overrides of the algorithm's hyper-parameters (RECIPES), e.g. '{"n_steps": 64}'."""
    vehicles_count: int = 10
    """Rows of the kinematics observation (nearest road users)."""
    seed: int = 0
    """Seed of the algorithm and of the training episodes (worker i's env gets seed + i)."""
    eval_workers: int = 1
    """Worker processes of the closed-loop evaluation."""


def env_config(args: Args) -> dict:
    """The env config of training and evaluation: kinematics observations, no privileged info, ``--config``."""
    cfg = parse_config(args.config)
    for key in ("action_mode", "observation", "privileged_info"):
        if key in cfg:
            raise SystemExit(f"--config may not set {key!r}: benchmarks.rl sets it (use --action-mode, "
                             "--vehicles-count)")
    cfg.update(action_mode=args.action_mode, privileged_info=False,
               observation={"type": "kinematics", "vehicles_count": args.vehicles_count})
    return cfg


def _make_one(env_id: str, cfg: dict):
    import gymnasium as gym

    return RecordEpisodeMetrics(gym.make(env_id, config=cfg))


def make_vec_env(env_id: str, cfg: dict, workers: int, seed: int):
    """``workers`` Monitor-wrapped envs (SB3's episode return / length) recording the EPDMS episode metrics."""
    from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    return sb3_make_vec_env(_make_one, n_envs=workers, seed=seed, env_kwargs={"env_id": env_id, "cfg": cfg},
                            vec_env_cls=SubprocVecEnv if workers > 1 else DummyVecEnv)


class EpisodeMetricsCallback(BaseCallback):
    """Logs every finished episode's ``info["episode_metrics"]`` through SB3's logger (means per dump, under
    ``episode/``) and keeps the rows (timesteps at the episode's end, the metrics) for ``episodes.csv``."""

    def __init__(self):
        super().__init__()
        self.rows: list[dict] = []

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            m = info.get("episode_metrics")
            if m is None:
                continue
            row = {"timesteps": int(self.num_timesteps), **{k: float(m[k]) for k in EPISODE_KEYS}}
            self.rows.append(row)
            for k in EPISODE_KEYS:
                self.logger.record_mean(f"episode/{k}", row[k])
        return True


def plot_curve(rows: list[dict], path: Path, title: str) -> Path:
    """Per-episode EPDMS against timesteps and its running mean over 20 episodes -> PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    if rows:
        t = np.array([r["timesteps"] for r in rows])
        y = np.array([r["EPDMS"] for r in rows])
        k = np.minimum(np.arange(1, len(y) + 1), 20)
        run = np.array([y[max(0, i + 1 - w):i + 1].mean() for i, w in enumerate(k)])
        ax.scatter(t, y, s=6, alpha=0.4, label="episode EPDMS")
        ax.plot(t, run, color="C1", label="running mean (20 episodes)")
    ax.set(xlabel="timesteps (decisions)", ylabel="EPDMS", ylim=(0, 1), title=title)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _logger(out: Path):
    from stable_baselines3.common.logger import configure

    formats = ["stdout", "csv"]
    try:
        import tensorboard  # noqa: F401

        formats.append("tensorboard")
    except ImportError:
        pass
    return configure(str(out), formats)


def main(argv=None) -> dict:
    args = dataclass_cli(Args, argv)
    if args.algo not in RECIPES:
        raise SystemExit(f"--algo must be one of {sorted(RECIPES)}, got {args.algo!r}")
    if args.action_mode not in ("candidate", "trajectory_params"):
        raise SystemExit(f"--action-mode must be candidate or trajectory_params, got {args.action_mode!r}")
    if args.algo == "dqn" and args.action_mode != "candidate":
        raise SystemExit("DQN needs a discrete action: --action-mode candidate")
    if args.scenario not in SCENARIO_IDS:
        raise SystemExit(f"--scenario must be one of {', '.join(SCENARIO_IDS)}, got {args.scenario!r}")
    if args.timesteps < 1 or args.workers < 1 or args.eval_seeds < 0:
        raise SystemExit("--timesteps and --workers must be >= 1, --eval-seeds >= 0")
    import torch
    from stable_baselines3 import DQN, PPO
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    set_random_seed(args.seed)
    torch.set_num_threads(1)  # the cores are the env workers'
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = env_config(args)
    recipe = {**RECIPES[args.algo], **parse_config(args.recipe, "--recipe")}
    env_id = SCENARIO_IDS[args.scenario]
    venv = VecNormalize(make_vec_env(env_id, cfg, args.workers, args.seed), norm_obs=True, norm_reward=False)
    algo = {"ppo": PPO, "dqn": DQN}[args.algo]
    model = algo("MultiInputPolicy", venv, seed=args.seed, device="cpu", verbose=0, **recipe)
    model.set_logger(_logger(out))
    callback = EpisodeMetricsCallback()
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.timesteps, callback=callback, progress_bar=False)
    wall = time.perf_counter() - t0
    model.save(out / MODEL_FILE)
    venv.save(str(out / NORMALISER_FILE))
    venv.close()
    meta = {"algo": args.algo, "env_id": env_id, "env_config": {**cfg, "observation": cfg["observation"]},
            "recipe": recipe, "args": dataclasses.asdict(args)}
    write_json(out / RL_CONFIG, meta)
    if callback.rows:
        with (out / "episodes.csv").open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(callback.rows[0]))
            w.writeheader()
            w.writerows(callback.rows)
    plot_curve(callback.rows, out / "learning_curve.png", f"{args.algo.upper()} on {env_id} ({args.action_mode})")
    stats = {"timesteps": int(model.num_timesteps), "wall_s": wall, "steps_per_s": model.num_timesteps / wall,
             "workers": args.workers, "episodes": len(callback.rows)}
    write_json(out / "train_stats.json", stats)
    print(f"trained {args.algo} for {model.num_timesteps} steps in {wall:.0f} s ({stats['steps_per_s']:.1f} "
          f"steps/s, {args.workers} workers, {len(callback.rows)} episodes) -> {out / MODEL_FILE}")
    result = {"train": stats, "out": str(out)}
    if args.eval_seeds:
        from benchmarks import closed_loop

        agent = f"agents.adapters.sb3:SB3Agent?model={out.resolve()}"
        rows = closed_loop.main(["--agents", f"expert,keep_lane,{agent}", "--scenarios", args.scenario,
                                 "--num-seeds", str(args.eval_seeds), "--workers", str(args.eval_workers),
                                 "--config", json.dumps({k: v for k, v in cfg.items()
                                                         if k not in ("action_mode", "observation",
                                                                      "privileged_info")}),
                                 "--no-cameras", "--out", str(out / "eval"), "--fresh"])
        result["eval_rows"] = len(rows)
    return result


if __name__ == "__main__":
    run_cli(main)
