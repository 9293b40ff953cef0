"""Soak: many env steps across every registered scenario with the random and oracle agents; no exception, no
memory growth.

    python -m benchmarks.soak --steps 10000            # about 25 min on one idle core, no cameras
    python -m benchmarks.soak --steps 300 --cameras    # with the four camera views rendered
    python -m benchmarks.soak --steps 30 --duration 1  # smoke test: 2-step episodes, every pair reset often

Every (scenario, agent) pair gets one env, built and reset once before the first step. A warm-up round comes
first: one full episode of every pair, in order (its steps are not part of ``--steps``); then episodes go on
round-robin over the pairs until ``--steps`` more env steps are done (the last episode is cut there). Episode k
uses seed ``seed + k``; each env is reset when its episode terminates or truncates.

The baseline of the memory check is the resident set size (RSS, ``/proc/self/statm``; ``resource.getrusage``
where there is no /proc) after the warm-up round. A pair's first episode grows memory once: its env keeps its
last step's arrays (candidate rollouts, forecast, scores: replaced at every step, freed when the env is closed),
and malloc's and Python's pools grow to that scenario's sizes; later episodes reuse both. So "after the first
episode" means after the first episode of every pair. The RSS after the very first episode (of the first pair
only) is printed too, with the growth from it, for comparison; and the RSS every ``--report-every`` steps, at the
end, and the peak (``ru_maxrss``).

Exit status 1 when the end RSS exceeds the after-warm-up baseline by more than ``--max-growth`` (5 %), or when
any step or reset raised or returned a non-finite reward (each is listed; the run goes on with that env rebuilt).
"""

from __future__ import annotations

import gc
import math
import os
import resource
import sys
import time
import traceback
from dataclasses import dataclass

import gymnasium as gym

import editwm_env  # noqa: F401  (registers the environments)
from agents import make_agent
from agents.cli import dataclass_cli, merge_nested, parse_config, parse_list, run_cli
from editwm_env.scenarios.registry import get_scenario, scenario_names

__all__ = ["Args", "rss_mib", "peak_rss_mib", "run", "main"]

MIB = 1024.0 * 1024.0


@dataclass
class Args:
    """Drive env steps over every registered scenario with baseline agents; fail on an exception or RSS growth."""

    steps: int = 10_000
    """Env steps after the warm-up round (one episode of every (scenario, agent) pair), round-robin over the pairs."""
    agents: str = "random,oracle"
    """Comma-separated baseline agents (agents.make_agent names)."""
    cameras: bool = False
    """Render the four camera views (slower; off by default)."""
    seed: int = 0
    """Seed of the first episode; episode k uses seed + k."""
    duration: float = 0.0
    """Episode length [s] (scene.duration); 0: the scene's default (30 s = 60 steps)."""
    config: str = "{}"
    """JSON overrides of every env's config, e.g. '{"scene": {"vehicles": 4}}' (--duration, where given, wins)."""
    max_growth: float = 0.05
    """Largest allowed relative growth of the RSS from after the warm-up round to the end (0.05 = 5 %)."""
    report_every: int = 1000
    """Print the RSS every this many steps after the warm-up round (0: only after the first episode, after the
    warm-up round and at the end)."""


def rss_mib() -> float:
    """Current resident set size of this process [MiB] (/proc/self/statm; the peak where /proc is missing)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / MIB
    except (OSError, ValueError, IndexError):
        return peak_rss_mib()


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far [MiB] (``ru_maxrss``: KiB on Linux, bytes on macOS)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / MIB if sys.platform == "darwin" else peak / 1024.0


def _make_env(scenario: str, agent, args: Args, overrides: dict) -> gym.Env:
    cfg = {"action_mode": agent.action_mode, "privileged_info": bool(agent.privileged),
           "render_cameras": args.cameras}
    cfg = merge_nested(overrides, cfg)
    if args.duration:
        cfg = merge_nested(cfg, {"scene": {"duration": args.duration}})
    return gym.make(get_scenario(scenario).env_id, config=cfg)


def run(args: Args) -> dict:
    """The soak loop. Returns {"steps" (all, the warm-up round's included), "episodes", "warmup_steps",
    "warmup_episodes" (= the number of pairs), "errors" (list of str), "rss_first" (after the very first episode),
    "rss_warm" (after the warm-up round: the baseline), "rss_end", "rss_peak" [MiB], "growth" (relative, end vs
    rss_warm), "growth_vs_first" (end vs rss_first), "seconds"}."""
    names = parse_list(args.agents, "--agents", nonempty=False, item="agent")
    if args.steps < 1 or not names or not args.max_growth >= 0 or args.report_every < 0 or args.duration < 0:
        raise SystemExit("--steps must be >= 1, --agents non-empty, --max-growth, --report-every and --duration "
                         ">= 0")
    overrides = parse_config(args.config)  # a clear error before any work
    pairs = [(s, name) for s in scenario_names() for name in names]
    agents = {name: make_agent(name) for name in names}
    envs = {(s, name): _make_env(s, agents[name], args, overrides) for s, name in pairs}
    for env in envs.values():  # every env built and reset once before the first step
        env.reset(seed=args.seed)
    print(f"soak: a warm-up round (one episode of each of {len(pairs)} (scenario, agent) pairs: "
          f"{', '.join(f'{s}/{a}' for s, a in pairs)}), then {args.steps} steps; "
          f"cameras {'on' if args.cameras else 'off'}")
    errors: list[str] = []
    steps = episodes = 0
    rss_first = rss_warm = None
    warmup_steps = 0
    t0 = time.perf_counter()
    while rss_warm is None or steps < warmup_steps + args.steps:
        scenario, name = pairs[episodes % len(pairs)]
        seed = args.seed + episodes
        agent, env = agents[name], envs[(scenario, name)]
        try:
            agent.reset(seed)
            obs, info = env.reset(seed=seed)
            while rss_warm is None or steps < warmup_steps + args.steps:  # the warm-up episodes run to their end
                obs, reward, terminated, truncated, info = env.step(agent.act(obs, info))
                steps += 1
                if not math.isfinite(reward):
                    errors.append(f"{scenario}/{name} seed {seed} step {steps}: non-finite reward {reward}")
                if rss_warm is not None and args.report_every and (steps - warmup_steps) % args.report_every == 0:
                    print(f"  {steps - warmup_steps:>6d} steps after the warm-up, {episodes} episodes: "
                          f"RSS {rss_mib():.1f} MiB", flush=True)
                if terminated or truncated:
                    break
        except Exception as e:  # counted, reported, and the env rebuilt: the soak goes on
            errors.append(f"{scenario}/{name} seed {seed}: {type(e).__name__}: {e}\n"
                          + "".join(traceback.format_exc(limit=-3)))
            env.close()
            envs[(scenario, name)] = _make_env(scenario, agent, args, overrides)
        episodes += 1
        if rss_first is None:
            gc.collect()
            rss_first = rss_mib()
            print(f"RSS after the first episode ({scenario}/{name}, {steps} steps): {rss_first:.1f} MiB", flush=True)
        if rss_warm is None and episodes == len(pairs):
            gc.collect()
            rss_warm, warmup_steps = rss_mib(), steps
            print(f"RSS after the warm-up round (every pair's first episode: {episodes} episodes, {steps} steps): "
                  f"{rss_warm:.1f} MiB (the baseline)", flush=True)
    gc.collect()
    rss_end = rss_mib()
    for env in envs.values():
        env.close()
    growth = rss_end / rss_warm - 1.0
    out = {"steps": steps, "episodes": episodes, "warmup_steps": warmup_steps, "warmup_episodes": len(pairs),
           "errors": errors, "rss_first": rss_first, "rss_warm": rss_warm, "rss_end": rss_end,
           # ru_maxrss follows the kernel's high-water mark, which is brought up to date lazily: a reading of
           # /proc/self/statm can be above it (879.39 against 879.22 MiB once), so the peak covers the readings too
           "rss_peak": max(peak_rss_mib(), rss_first, rss_warm, rss_end), "growth": growth, "growth_vs_first": rss_end / rss_first - 1.0,
           "seconds": time.perf_counter() - t0}
    print(f"RSS at the end ({steps - warmup_steps} steps after the warm-up, {steps} in all, {episodes} episodes, "
          f"{out['seconds']:.0f} s): {rss_end:.1f} MiB ({100 * growth:+.1f} % vs after the warm-up round; limit "
          f"+{100 * args.max_growth:.0f} %; {100 * out['growth_vs_first']:+.1f} % vs after the first episode); "
          f"peak {out['rss_peak']:.1f} MiB")
    return out


def main(argv=None) -> dict:
    args = dataclass_cli(Args, argv)
    out = run(args)
    problems = []
    if out["errors"]:
        print(f"\n{len(out['errors'])} error(s):")
        for e in out["errors"][:20]:
            print("  " + e.rstrip().replace("\n", "\n    "))
        problems.append(f"{len(out['errors'])} error(s)")
    if out["growth"] > args.max_growth:
        problems.append(f"RSS grew {100 * out['growth']:.1f} % after the warm-up round "
                        f"(limit {100 * args.max_growth:.0f} %)")
    if problems:
        raise SystemExit("soak FAILED: " + "; ".join(problems))
    print("soak passed: no exception, no non-finite reward, RSS within the limit")
    return out


if __name__ == "__main__":
    run_cli(main)
