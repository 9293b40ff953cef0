"""The real world's sub-steps three ways, side by side in one process: highway-env's own ``road.act();
road.step()``, the same on the accelerated classes (``editwm_env.forecast.fast_road.step_road``), and on arrays
written back into highway-env's objects (``editwm_env.forecast.vector_world``, the env's default where it applies).

    python -m benchmarks.fast_world --scenarios highway,merge --steps 40 --repeats 3

For each scenario and setting (``kinematics``: kinematics observations, no privileged info -- the RL setting;
``privileged``: cameras and every candidate scored), the same episodes (seed 0, reset with the next seed where one
ends) are driven by the candidate nearest the expert plan, the loops alternating ``--repeats`` times; printed are
the best env steps/s of each and the mean time of the 5 tracked sub-steps per step. The episodes are the same bit
for bit (tests/test_env_fast_world.py), so only the time differs. Where the arrays do not apply (the junctions, the
event scenarios' step hooks, a CPU whose numpy array math rounds differently from its scalar math) the third loop
is the second. Timings are wall clock: compare within one run.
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
    """Time the env's real sub-steps three ways: on arrays, on the accelerated classes, on highway-env's loop."""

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
    from editwm_env.forecast import fast_road, vector_world  # importing the package registers the ids
    from editwm_env.scenarios import ENV_ID_BY_NAME

    ids = [ENV_ID_BY_NAME[name] for name in parse_scenarios(args.scenarios)]
    # (vectorised where it applies, the objects' sub-step)
    loops = {"highway-env loop": (False, fast_road.plain_step_road),
             "accelerated classes": (False, fast_road.step_road), "arrays": (True, fast_road.step_road)}
    out = {}
    step_road, vectorised = fast_road.step_road, vector_world.VECTORISED
    try:
        for env_id in ids:
            for setting in settings:
                runs = {name: [] for name in loops}
                for _ in range(args.repeats):
                    for name, (arrays, substep) in loops.items():
                        vector_world.VECTORISED, fast_road.step_road = arrays, substep
                        runs[name].append(timed_run(env_id, SETTINGS[setting], args.steps))
                best = {name: (max(r[0] for r in rs), min(r[1] for r in rs)) for name, rs in runs.items()}
                plain = best["highway-env loop"]
                out[f"{env_id}/{setting}"] = {name: {"steps_per_s": sps, "substeps_ms": ms}
                                              for name, (sps, ms) in best.items()}
                print(f"{env_id} {setting}: " + "; ".join(
                    f"{name} {sps:.1f} steps/s ({sps / plain[0]:.2f}x), sub-steps {ms:.1f} ms"
                    for name, (sps, ms) in best.items()), flush=True)
    finally:
        fast_road.step_road, vector_world.VECTORISED = step_road, vectorised
    return out

if __name__ == "__main__":
    run_cli(main)
