"""The real world's sub-steps on the accelerated classes (``editwm_env.forecast.fast_road.step_road``) against
highway-env's own ``road.act(); road.step()``, side by side in one process.

    python -m benchmarks.fast_world --scenarios highway,merge --steps 40 --repeats 3

For each scenario and setting (``kinematics``: kinematics observations, no privileged info -- the RL setting;
``privileged``: cameras and every candidate scored), the same episodes (seed 0, reset with the next seed where one
ends) are driven by the candidate nearest the expert plan, alternating the two loops ``--repeats`` times; printed
are the best env steps/s of each and the mean time of the 5 tracked sub-steps per step. The episodes are the same
bit for bit (tests/test_env_fast_world.py), so only the time differs. Timings are wall clock: compare within one
run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from agents.cli import dataclass_parser, parse_list, parse_scenarios, run_cli

SETTINGS = {"kinematics": {"observation": {"type": "kinematics"}}, "privileged": {"privileged_info": True}}


@dataclass
class Args:
    """Time the env with the real world's sub-steps on the accelerated classes against highway-env's own loop."""

    scenarios: str = "highway,merge"
    """Comma-separated registered scenarios."""
    settings: str = "kinematics,privileged"
    """Comma-separated: kinematics (the RL setting), privileged (cameras, every candidate scored)."""
    steps: int = 40
    """Env steps per timed run."""
    repeats: int = 3
    """Alternating runs of each loop (the best is printed)."""


def timed_run(env_id: str, config: dict, steps: int) -> tuple[float, float]:
    """(env steps/s, mean ms of the tracked sub-steps per step) over ``steps`` steps of the expert-nearest
    candidate from seed 0."""
    env = gym.make(env_id, config=config)
    u = env.unwrapped
    simulate, sim = u._simulate, [0.0]

    def timed_simulate(*a, **k):
        t0 = time.perf_counter()
        try:
            return simulate(*a, **k)
        finally:
            sim[0] += time.perf_counter() - t0

    u._simulate = timed_simulate
    obs, info = env.reset(seed=0)
    spent = in_steps = 0.0
    for k in range(steps):
        d = np.linalg.norm(obs["candidates"][..., :2] - info["expert_plan"][None, :, :2], axis=-1).sum(axis=1)
        before, t0 = sim[0], time.perf_counter()
        obs, _, terminated, truncated, info = env.step(int(np.argmin(d)))
        spent += time.perf_counter() - t0
        in_steps += sim[0] - before  # the sub-steps of env.step only (not of the resets' warm-up)
        if terminated or truncated:
            obs, info = env.reset(seed=k + 1)
    env.close()
    return steps / spent, 1e3 * in_steps / steps


def main(argv=None) -> dict:
    p = dataclass_parser(Args)
    args = Args(**vars(p.parse_args(argv)))
    if args.steps < 1 or args.repeats < 1:
        p.error(f"--steps and --repeats must be >= 1, got {args.steps} and {args.repeats}")
    settings = parse_list(args.settings, "--settings", str, choices=sorted(SETTINGS), item="setting")
    from editwm_env import env as env_module  # importing the package registers the ids
    from editwm_env.scenarios import ENV_ID_BY_NAME
    from editwm_env.forecast import fast_road

    ids = [ENV_ID_BY_NAME[name] for name in parse_scenarios(args.scenarios)]
    loops = {"highway-env loop": fast_road.plain_step_road, "step_road": fast_road.step_road}
    out = {}
    try:
        for env_id in ids:
            for setting in settings:
                runs = {name: [] for name in loops}
                for _ in range(args.repeats):
                    for name, fn in loops.items():
                        env_module.step_road = fn
                        runs[name].append(timed_run(env_id, SETTINGS[setting], args.steps))
                best = {name: (max(r[0] for r in rs), min(r[1] for r in rs)) for name, rs in runs.items()}
                (p_sps, p_ms), (f_sps, f_ms) = best["highway-env loop"], best["step_road"]
                out[f"{env_id}/{setting}"] = {"plain_steps_per_s": p_sps, "fast_steps_per_s": f_sps,
                                              "plain_substeps_ms": p_ms, "fast_substeps_ms": f_ms}
                print(f"{env_id} {setting}: steps/s highway-env loop {p_sps:.1f}, step_road {f_sps:.1f} "
                      f"({f_sps / p_sps:.2f}x); the 5 sub-steps {p_ms:.1f} -> {f_ms:.1f} ms per step", flush=True)
    finally:
        env_module.step_road = fast_road.step_road
    return out


if __name__ == "__main__":
    run_cli(main)
