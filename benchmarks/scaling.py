"""Scaling out on this machine: closed-loop episodes and collected scenes at 1 and 2 workers, projected to paper scale.

    python -m benchmarks.scaling                                   # 8 closed-loop + 4 collected episodes of 30 s
    python -m benchmarks.scaling --episodes 2 --duration 3 --collect-episodes 2 --collect-duration 5 \
        --out /tmp/scaling.json                                    # a smoke run (seconds of simulation)

In one run, on the same seeds for every worker count:

* **closed loop**: ``--episodes`` episodes of ``--agent`` (default constant_velocity: no checkpoints needed) with the
  cameras rendered, through :func:`benchmarks.closed_loop.run_jobs` (1 worker: in this process; N: N spawned
  processes, as ``benchmarks.closed_loop --workers N``);
* **collection**: ``--collect-episodes`` expert episodes through :func:`agents.data.collect.main` (``--preset``'s
  cameras, privileged labels) into a temporary directory, deleted afterwards.

Two rates per run. *End to end*: units / wall time of the whole call, worker start-up (spawning, imports, envs)
included; a short run pays that start-up in full, a long one amortises it. *Busy*: units / (the summed time inside
the episodes / workers), i.e. perfectly packed workers with start-up excluded (closed loop: each episode's wall time;
collection: each episode's CPU time, which is what agents.data.collect records and which does not see a core shared with
other jobs). The speed-up at 2 workers is printed for both, against the goal of 1.8x. A machine whose cores are
shared with other jobs (see the load average printed with the figures) shows less than its real wall-clock
speed-up: compare runs from the same machine state only.

The projection to the paper's scale assumes linear scaling from this machine's per-worker rate (the 1-worker end-to-
end rate, per decision), one core per worker, no cluster overhead (scheduling, data transfer, stragglers) and
episodes of 60 decisions (30 s):

* collection: 103,288 labelled scenes; a 60-decision episode gives 53 scenes (agents.data.collect), so 1,949 episodes;
* closed-loop scoring of the test set: 12,146 scenes x 5 agents, each scene scored as one decision (NAVSIM's
  open-loop-style scoring), packed 60 decisions to an episode: 5 x 203 = 1,015 episodes; and, for comparison, one
  full 60-decision episode per scene and agent (60,730 episodes).

Short episodes overstate the per-decision cost (the warm-up and reset of every episode is shared by fewer
decisions): use the default 30 s episodes for numbers to report. Writes the figures, the assumptions and the
provenance (editwm_env.provenance) to ``--out``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from agents.cli import dataclass_cli, merge_nested, parse_config, parse_list, run_cli
from editwm_env.io import read_json, write_json
from agents.editwm.presets import HISTORY_FRAMES

__all__ = ["Args", "PAPER", "closed_loop_run", "collect_run", "project", "main"]

GOAL_SPEEDUP = 1.8  # at 2 workers
PROJECT_WORKERS = (8, 64, 512)
DECISIONS_PER_EPISODE = 60  # 30 s at 2 Hz
SCENES_PER_EPISODE = DECISIONS_PER_EPISODE - 7  # agents.data.collect: a scene needs its 4 s future (8 more decisions)
PAPER = {"labelled_scenes": 103_288, "test_scenes": 12_146, "agents": 5}


@dataclass
class Args:
    """Closed-loop and collection throughput at 1 and 2 workers on this machine, projected to paper scale."""

    episodes: int = 8
    """Closed-loop episodes per worker count (seeds --seed-start ...)."""
    duration: float = 30.0
    """Closed-loop episode duration [s] (scene.duration; 2 decisions per second)."""
    agent: str = "constant_velocity"
    """Closed-loop agent (agents.BASELINES; one that needs no checkpoints)."""
    cameras: bool = True
    """Render the cameras in the closed loop (the learned agents need them)."""
    collect_episodes: int = 4
    """Collected episodes per worker count (fit seeds 0 ...)."""
    collect_duration: float = 30.0
    """Collected episode duration [s]; at least 4.5 s, or an episode yields no scene."""
    preset: str = "default"
    """agents.data.collect preset (camera size of the collected frames)."""
    scenario: str = "highway"
    """highway | merge | two_way."""
    config: str = "{}"
    """JSON env overrides for both, e.g. '{"scene": {"vehicles": 10}}' (the durations above are set on top)."""
    workers: str = "1,2"
    """Comma-separated worker counts to measure (must include 1); the speed-up compares the largest with 1."""
    seed_start: int = 10_000
    """First closed-loop seed (the benchmark range)."""
    out: str = "runs/scaling.json"
    """JSON output (figures, assumptions, provenance)."""


def _overrides(args: Args, duration: float) -> dict:
    return merge_nested(parse_config(args.config), {"scene": {"duration": duration}})


def closed_loop_run(args: Args, workers: int) -> dict:
    """``args.episodes`` closed-loop episodes on ``workers`` workers: counts, wall time and both rates."""
    from benchmarks import closed_loop

    jobs = [(args.scenario, args.agent, args.seed_start + i) for i in range(args.episodes)]
    t0 = time.perf_counter()
    rows = list(closed_loop.run_jobs(jobs, _overrides(args, args.duration), args.cameras, workers))
    wall = time.perf_counter() - t0
    failed = [r for r in rows if r.get("failed")]
    if failed:
        raise RuntimeError(f"{len(failed)} closed-loop episodes failed, e.g. {failed[0]['error']}")
    decisions = sum(int(r["decisions"]) for r in rows)
    busy = sum(r["wall_time"] for r in rows) / workers  # [s] perfectly packed workers, start-up excluded
    return {"workers": workers, "episodes": len(rows), "decisions": decisions, "wall_s": wall, "busy_s": busy,
            "busy_basis": "episode wall time",
            "episodes_per_min": 60 * len(rows) / wall, "busy_episodes_per_min": 60 * len(rows) / busy,
            "decisions_per_s": decisions / wall, "busy_decisions_per_s": decisions / busy}


def collect_run(args: Args, workers: int) -> dict:
    """``args.collect_episodes`` expert episodes collected on ``workers`` workers into a temporary directory."""
    from agents.data import collect

    with tempfile.TemporaryDirectory(prefix="editwm-scaling-") as tmp:
        argv = ["--preset", args.preset, "--out", tmp, "--scenarios", args.scenario,
                "--fit-episodes", str(args.collect_episodes), "--val-episodes", "0", "--test-episodes", "0",
                "--config", json.dumps(_overrides(args, args.collect_duration)), "--workers", str(workers)]
        manifest = collect.main(argv)
        stats = read_json(Path(tmp) / "collect_stats.json")
    decisions = sum(s["frames"] - HISTORY_FRAMES for s in manifest["shards"])
    scenes, wall, busy = manifest["scenes"], stats["wall_s"], stats["cpu_s"] / workers
    return {"workers": workers, "episodes": len(manifest["shards"]), "scenes": scenes, "decisions": decisions,
            "wall_s": wall, "busy_s": busy, "busy_basis": "episode CPU time", "scenes_per_s": scenes / wall,
            "busy_scenes_per_s": scenes / busy, "decisions_per_s": decisions / wall,
            "busy_decisions_per_s": decisions / busy}


def _speedup(runs: list[dict], rate: str) -> dict:
    base, top = runs[0], runs[-1]
    return {"workers": top["workers"], "end_to_end": top[rate] / base[rate],
            "busy": top[f"busy_{rate}"] / base[f"busy_{rate}"]}


def project(per_worker_decisions_per_s: dict[str, float], workers=PROJECT_WORKERS) -> dict:
    """Wall hours of the paper-scale jobs at each worker count, linear in workers (see the module docstring)."""
    collect_episodes = math.ceil(PAPER["labelled_scenes"] / SCENES_PER_EPISODE)
    packed = PAPER["agents"] * math.ceil(PAPER["test_scenes"] / DECISIONS_PER_EPISODE)
    jobs = {
        "collect": {"what": f"{PAPER['labelled_scenes']:,} labelled scenes = {collect_episodes:,} episodes of "
                            f"{DECISIONS_PER_EPISODE} decisions ({SCENES_PER_EPISODE} scenes each)",
                    "rate": "collect", "decisions": collect_episodes * DECISIONS_PER_EPISODE},
        "closed_loop": {"what": f"{PAPER['test_scenes']:,} test scenes x {PAPER['agents']} agents, one scored decision "
                                f"per scene, {DECISIONS_PER_EPISODE} to an episode = {packed:,} episodes",
                        "rate": "closed_loop", "decisions": packed * DECISIONS_PER_EPISODE},
        "closed_loop_episode_per_scene": {
            "what": f"one {DECISIONS_PER_EPISODE}-decision episode per test scene and agent = "
                    f"{PAPER['test_scenes'] * PAPER['agents']:,} episodes",
            "rate": "closed_loop", "decisions": PAPER["test_scenes"] * PAPER["agents"] * DECISIONS_PER_EPISODE},
    }
    for job in jobs.values():
        rate = per_worker_decisions_per_s[job["rate"]]
        job["per_worker_decisions_per_s"] = rate
        job["hours"] = {str(w): job["decisions"] / (rate * w) / 3600 for w in workers}
    return jobs


ASSUMPTIONS = [
    "linear scaling in workers from this machine's 1-worker end-to-end rate per decision",
    "one core per worker; no cluster overhead (scheduling, start-up, data transfer, stragglers)",
    f"episodes of {DECISIONS_PER_EPISODE} decisions (30 s); a collected episode yields {SCENES_PER_EPISODE} scenes",
    f"closed-loop scoring: {PAPER['test_scenes']:,} test scenes x {PAPER['agents']} agents, each scene one scored "
    "decision (NAVSIM's open-loop-style scoring), packed into full episodes; the per-scene-episode line runs a "
    "full episode from every scene instead",
    "the measured per-decision cost includes each episode's reset and warm-up, shared by the measured episode's "
    "decisions: shorter measured episodes overstate the cost",
]


def _fmt_hours(h: float) -> str:
    return f"{h * 60:.1f} min" if h < 1 else f"{h:.1f} h" if h < 48 else f"{h / 24:.1f} d"


def _verdict(x: float) -> str:
    return "PASS" if x >= GOAL_SPEEDUP else f"MISS ({x / GOAL_SPEEDUP:.2f} of the goal)"


def print_report(result: dict) -> None:
    load = result["load_average"]
    print(f"\nScaling on this machine: {result['cpus']} CPUs, load average {load['start']:.2f} at the start, "
          f"{load['end']:.2f} at the end (above the CPU count: other jobs shared the cores)")
    head = f"{'':12s} {'workers':>7s} {'episodes':>8s} {'units':>8s} {'wall[s]':>8s} {'end to end':>16s} " \
           f"{'busy':>16s}"
    print(head)
    print("-" * len(head))
    for r in result["closed_loop"]["runs"]:
        print(f"{'closed loop':12s} {r['workers']:>7d} {r['episodes']:>8d} {r['decisions']:>6d} d {r['wall_s']:>8.1f} "
              f"{r['episodes_per_min']:>9.2f} ep/min {r['busy_episodes_per_min']:>9.2f} ep/min")
    for r in result["collect"]["runs"]:
        print(f"{'collect':12s} {r['workers']:>7d} {r['episodes']:>8d} {r['scenes']:>6d} s {r['wall_s']:>8.1f} "
              f"{r['scenes_per_s']:>8.2f} scenes/s {r['busy_scenes_per_s']:>8.2f} scenes/s")
    print("end to end: worker start-up included; busy: summed in-episode time / workers (closed loop: wall time; "
          "collect: CPU time, blind to shared cores)")
    for name in ("closed_loop", "collect"):
        s = result[name]["speedup"]
        if s["workers"] > 1:
            print(f"speed-up of {name.replace('_', ' ')} at {s['workers']} workers (goal {GOAL_SPEEDUP}x at 2): "
                  f"end to end {s['end_to_end']:.2f}x {_verdict(s['end_to_end'])}, "
                  f"busy {s['busy']:.2f}x {_verdict(s['busy'])}")
    print("\nProjected wall time at the paper's scale (assumptions: " + "; ".join(result["assumptions"]) + ")")
    for name, job in result["projection"].items():
        hours = ", ".join(f"{w} workers {_fmt_hours(h)}" for w, h in job["hours"].items())
        print(f"  {name}: {job['what']} at {job['per_worker_decisions_per_s']:.2f} decisions/s per worker: {hours}")


def main(argv=None) -> dict:
    args = dataclass_cli(Args, argv)
    from editwm_env.provenance import provenance

    from agents import BASELINES
    from benchmarks.closed_loop import SCENARIO_IDS

    if args.agent not in BASELINES:
        raise SystemExit(f"unknown agent {args.agent!r}; available: {', '.join(BASELINES)}")
    if args.scenario not in SCENARIO_IDS:
        raise SystemExit(f"unknown scenario {args.scenario!r}; available: {', '.join(SCENARIO_IDS)}")
    counts = sorted(set(parse_list(args.workers, "--workers", int)))
    if not counts or counts[0] != 1:
        raise SystemExit(f"--workers must include 1 (the reference), got {args.workers!r}")
    if args.episodes < 1 or args.collect_episodes < 1:
        raise SystemExit("--episodes and --collect-episodes must be >= 1")
    if args.collect_duration < 4.5:
        raise SystemExit(f"--collect-duration {args.collect_duration} s yields no scene: a scene needs 8 more "
                         "decisions (4 s) after it; use at least 4.5")
    load0 = os.getloadavg()[0]
    closed = [closed_loop_run(args, w) for w in counts]
    collected = [collect_run(args, w) for w in counts]
    result = {
        "cpus": os.cpu_count(), "load_average": {"start": load0, "end": os.getloadavg()[0]},
        "goal_speedup_at_2": GOAL_SPEEDUP,
        "closed_loop": {"agent": args.agent, "scenario": args.scenario, "duration_s": args.duration,
                        "cameras": args.cameras, "runs": closed, "speedup": _speedup(closed, "episodes_per_min")},
        "collect": {"preset": args.preset, "scenario": args.scenario, "duration_s": args.collect_duration,
                    "runs": collected, "speedup": _speedup(collected, "scenes_per_s")},
        "paper": PAPER, "assumptions": ASSUMPTIONS,
        "projection": project({"closed_loop": closed[0]["decisions_per_s"],
                               "collect": collected[0]["decisions_per_s"]}),
    }
    seeds = {"closed_loop": list(range(args.seed_start, args.seed_start + args.episodes)),
             "collect": list(range(args.collect_episodes))}
    result = {**provenance(config={"args": dataclasses.asdict(args)}, seeds=seeds), **result}
    print_report(result)
    if args.out:
        out = write_json(args.out, result, indent=1)
        print(f"\nwrote {out}")
    return result


if __name__ == "__main__":
    run_cli(main)
