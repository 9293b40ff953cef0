"""Closed-loop evaluation: agents x scenarios x seeds, the same seeds for every agent.

    python -m benchmarks.closed_loop --agents expert,oracle,constant_velocity,random --num-seeds 20

Scaling out (the rows are the same whatever the backend or worker count; episodes are independent):

    # one machine, many cores: a pool of spawned worker processes
    python -m benchmarks.closed_loop --num-seeds 200 --workers 8
    # a local Ray started by the command with --workers CPUs (pip install -e ".[ray]")
    python -m benchmarks.closed_loop --num-seeds 200 --backend ray --workers 8
    # an existing Ray cluster (`ray start --head` on the head node, `ray start --address <head>:6379` on the others;
    # every node needs this repo: installed there, `pip install -e ".[ray]"`, or checked out at the driver's path)
    python -m benchmarks.closed_loop --num-seeds 2000 --backend ray --address auto

With ``--backend ray`` every episode is a Ray task (one CPU each); a worker that dies mid-episode has its episode
retried by Ray (twice), an episode whose retries are exhausted is written as a failed row (retried by the next
rerun), and no episode is written twice.

Writes one row per episode to ``<out>/episodes.jsonl`` as each episode ends (an episode that raises or scores NaN is
counted, reported and makes the run exit non-zero beyond ``--max-failure-rate``), then ``episodes.csv``,
``episodes.json`` and ``summary.json``, and prints a table per scenario and agent: the NAVSIM-style means of the
nine components and EPDMS (after the human filter), and the realised outcomes. ``progress_ratio`` is an episode's
progress over the expert's on the same seed (the expert is run for every seed where it is not among the agents).

Resumable (benchmarks.results): a rerun with the same ``--out`` reuses a finished row only if its ``setup`` key
matches - the agent env's resolved config, the metric and source versions, the agent and its options, the content
hashes of the checkpoint files it loads - and runs the rest (failed rows included); ``summary.json``'s ``resume``
lists the reused rows. A torn last line (a kill mid-write) is skipped with a warning and repaired. ``--fresh`` moves
the earlier files aside (``episodes.<UTC time>.jsonl`` ...). Ctrl-C (SIGINT) stops within seconds: the workers are
terminated and every finished episode is already on disk.

Agents come from the registry (agents.registry): a registered name, or your own agent as
``package.module:Attribute`` with options (``--agents 'my_pkg.mod:MyAgent?speed=20'``; the module must be importable
by the worker processes too: put its folder on ``PYTHONPATH``). Each agent's env is made with the config the agent
states (``Agent.env_config``: action mode, privileged info, a learned planner's cameras) merged with ``--config``;
a contradiction stops the run before any episode.

Learned planners (``nofuture``, ``normal_only``, ``editwm``; agents.editwm.agent) load their weights from
``--checkpoints`` (``--bf16`` for a bfloat16 world model), get the cameras at the encoder's image size, and add
``decision_ms_mean`` / ``decision_ms_p90`` (the agent's own per-decision latency, from its ``latency_summary``) to
their rows; their rows also record the resolved checkpoint directory and bf16::

    python -m benchmarks.closed_loop --agents editwm,normal_only,nofuture,oracle --checkpoints checkpoints/default
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import editwm_env  # noqa: F401  (registers the environments)
from agents import Agent, AgentError, agent_spec, env_config_for, make_agent
from agents.cli import dataclass_cli, parse_config, parse_list, parse_scenarios, run_cli
from agents import backends
from benchmarks.results import ROWS, check_run_args, move_aside, read_rows, row_setups
from editwm_env.env import without_privileged
from editwm_env.io import dumps, write_json
from editwm_env.metrics import COMPONENTS, METRIC_VERSION
from editwm_env.provenance import provenance
from editwm_env.scenarios import ENV_ID_BY_NAME, scenario_names
from editwm_env.wrappers import RecordEpisodeMetrics

SCENARIO_IDS = ENV_ID_BY_NAME  # name -> Gymnasium id, a live view of the scenario registry
OUTCOMES = ("collision", "collision_at_fault", "offroad_time", "oncoming_distance", "progress", "progress_ratio",
            "comfort_violation_time", "min_ttc")


@dataclass
class Args:
    """Closed-loop evaluation of agents on the same episodes."""

    agents: str = "expert,oracle,constant_velocity,keep_lane,random"
    """Comma-separated agents: registered names (agents.available_agents(): the baselines and nofuture,
    normal_only, editwm) or your own as package.module:Attribute[?key=value&...] (agents.registry)."""
    scenarios: str = ",".join(scenario_names())
    """Comma-separated registered scenarios (editwm_env.scenarios), or 'all'."""
    num_seeds: int = 20
    """Episodes per scenario and agent."""
    seed_start: int = 10_000
    """First episode seed (held-out range: training data uses seeds below 10 000)."""
    out: str = "runs/closed_loop"
    """Output directory; rows already in its episodes.jsonl are not run again."""
    config: str = "{}"
    """JSON overrides of the environment config, e.g. '{"scene": {"duration": 10}}'."""
    cameras: bool = True
    """Render the cameras (baselines do not look at them; turning them off changes no score)."""
    fresh: bool = False
    """Run every episode again; the earlier files are moved aside (episodes.<UTC time>.jsonl, ...), never deleted."""
    workers: int = 1
    """Parallel worker processes (episodes are independent: the rows do not depend on this number)."""
    max_failure_rate: float = 0.0
    """Exit with status 1 when a larger share of episodes failed (raised, or produced a non-finite score)."""
    backend: str = "local"
    """Where episodes run: local (this process, or --workers spawned processes) or ray (Ray tasks)."""
    address: str = ""
    """Ray only: empty starts a local Ray with --workers CPUs; 'auto' or host:port connects to a running cluster."""
    checkpoints: str = "checkpoints/default"
    """Learned agents only: checkpoint root with encoder/, world_model/ and scorer/ (agents.editwm.planner)."""
    bf16: bool = False
    """Learned agents only: bfloat16 autocast in the world model."""


def parse_args(argv=None) -> Args:
    return dataclass_cli(Args, argv)


def episode(env: gym.Env, agent: Agent, seed: int, watch=None) -> dict:
    """Run one episode; returns the wrapper's episode metrics plus wall time. An agent that is not privileged gets
    ``info`` without the privileged keys (editwm_env.env.without_privileged). ``watch(action, info)``, if given, sees
    every decision's action and the env's full info of that decision before the step (benchmarks.audit)."""
    t0 = time.perf_counter()
    agent.reset(seed)
    obs, info = env.reset(seed=seed)
    while True:
        action = agent.act(obs, info if agent.privileged else without_privileged(info))
        if watch is not None:
            watch(action, info)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    row = dict(info["episode_metrics"])
    row["wall_time"] = time.perf_counter() - t0
    return row


def make_env(scenario: str, agent: Agent, overrides: dict, cameras: bool) -> gym.Env:
    """``agent``'s env of ``scenario``: the config the agent states merged with ``overrides`` (and
    ``render_cameras=cameras`` where ``overrides`` does not say); EnvConfigConflict on a contradiction."""
    cfg = env_config_for(agent, {"render_cameras": cameras, **overrides}, source="--config / --cameras")
    return RecordEpisodeMetrics(gym.make(SCENARIO_IDS[scenario], config=cfg))


_WORKER_ENVS: dict = {}


def run_job(job: tuple, overrides: dict, cameras: bool, agent_kwargs: dict | None = None) -> dict:
    """One (scenario, agent, seed) episode; envs and agents are cached per process (keyed by everything they are
    built from). Also the worker-process entry point. ``agent_kwargs`` (checkpoints, bf16) go to the agents whose
    spec takes them (the learned planners); rows of agents with ``latency_summary`` get ``decision_ms_mean`` /
    ``decision_ms_p90``."""
    scenario, name, seed = job
    kwargs = agent_spec(name).select(agent_kwargs or {})
    key = (scenario, name, json.dumps(overrides, sort_keys=True), bool(cameras), json.dumps(kwargs, sort_keys=True))
    try:
        if key not in _WORKER_ENVS:
            agent = make_agent(name, **kwargs)
            _WORKER_ENVS[key] = (make_env(scenario, agent, overrides, cameras), agent)
        env, agent = _WORKER_ENVS[key]
        row = episode(env, agent, seed)
        bad = [k for k in (*COMPONENTS, "EPDMS") if not np.isfinite(row[k])]
        row["failed"] = bool(bad)
        row["error"] = f"non-finite {', '.join(bad)}" if bad else ""
        if hasattr(agent, "latency_summary"):
            total = agent.latency_summary()["total"]
            row["decision_ms_mean"], row["decision_ms_p90"] = total["mean"], total["p90"]
    except Exception as e:  # counted and reported, never silently dropped (see --max-failure-rate)
        row = {"failed": True, "error": f"{type(e).__name__}: {e}", "wall_time": float("nan")}
        _WORKER_ENVS.pop(key, None)  # a fresh env for the next episode
    row.update(scenario=scenario, agent=name, seed=seed)
    return row


def run_jobs(todo: list[tuple], overrides: dict, cameras: bool, workers: int, agent_kwargs: dict | None = None):
    """Yield finished rows, in completion order, from ``workers`` processes (or this one): agents.backends'
    process pool (SIGINT stops it within a second, keeping the rows that finished)."""
    return backends.run_local(run_job, todo, workers, (overrides, cameras, agent_kwargs))


def _ray_task(job: tuple, overrides: dict, cameras: bool, agent_kwargs: dict | None = None) -> dict:
    """The body of one Ray task: one episode on one core (envs are cached per Ray worker process)."""
    import torch

    torch.set_num_threads(1)
    return run_job(job, overrides, cameras, agent_kwargs)


def run_jobs_ray(todo: list[tuple], overrides: dict, cameras: bool, workers: int, address: str | None = None,
                 task=_ray_task, agent_kwargs: dict | None = None):
    """Yield finished rows, in completion order, from one Ray task per episode (agents.backends.run_ray: a
    local Ray without ``address``, a running cluster with 'auto' or host:port). An episode whose task failed for
    good comes back as a failed row, never dropped. ``agent_kwargs`` (learned agents' checkpoints / bf16) is passed
    to ``task`` as a 4th argument only when given, so a ``task(job, overrides, cameras)`` keeps working."""
    extra = (overrides, cameras, *((agent_kwargs,) if agent_kwargs else ()))
    results = backends.run_ray(task, todo, workers, address, extra)
    try:
        for job, row in results:
            if isinstance(row, BaseException):  # the worker died on every try: counted as a failed episode
                scenario, name, seed = job
                first = (str(row).splitlines() or [""])[0][:300]
                row = {"failed": True, "error": f"ray: {type(row).__name__}: {first}", "wall_time": float("nan"),
                       "scenario": scenario, "agent": name, "seed": seed}
            yield row
    finally:
        results.close()  # shuts down the Ray it started, also when this generator is closed early


def summarise(rows: list[dict]) -> list[dict]:
    """Mean of every component / outcome per (scenario, agent); rates for booleans; median min TTC."""
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["agent"]), []).append(r)
    out = []
    for (scenario, agent), rs in sorted(groups.items()):
        ok = [r for r in rs if not r.get("failed")]
        s = {"scenario": scenario, "agent": agent, "episodes": len(ok), "failed": len(rs) - len(ok)}
        for k in (*COMPONENTS, "EPDMS", "raw_EPDMS", *OUTCOMES):
            vals = np.array([float(r[k]) for r in ok if r.get(k) is not None], dtype=float)
            if k == "min_ttc":
                s[k] = float(np.median(vals)) if len(vals) else float("nan")
            else:
                s[k] = float(np.nanmean(vals)) if len(vals) else float("nan")
        out.append(s)
    return out


def print_table(summary: list[dict]) -> None:
    cols = [("EPDMS", "EPDMS", 6), *[(c, c, 5) for c in COMPONENTS], ("coll", "collision_at_fault", 5),
            ("offrd[s]", "offroad_time", 8), ("wrong[m]", "oncoming_distance", 8), ("prog%", "progress_ratio", 6),
            ("cmf[s]", "comfort_violation_time", 6), ("ttc[s]", "min_ttc", 6)]
    print("\nClosed loop (per-step scores after the human filter, averaged per episode, then over episodes;"
          " coll = at-fault collision rate; prog% = progress / expert's on the same seed; ttc = median of"
          " per-episode minimum)")
    head = f"{'scenario':9s} {'agent':18s} {'n':>3s} {'fail':>4s} " + " ".join(f"{h:>{w}s}" for h, _, w in cols)
    print(head)
    print("-" * len(head))
    for s in summary:
        cells = []
        for _, k, w in cols:
            v = s[k]
            cells.append(f"{v * 100 if k == 'progress_ratio' else v:>{w}.{1 if k in ('progress_ratio',) or w >= 8 else 3}f}"
                         if np.isfinite(v) else f"{'inf' if v > 0 else 'nan':>{w}s}")
        print(f"{s['scenario']:9s} {s['agent']:18s} {s['episodes']:>3d} {s['failed']:>4d} " + " ".join(cells))


def _restored(row: dict) -> dict:
    """A row read back from episodes.jsonl: the files write a non-finite number as null (editwm_env.io), so null
    becomes the float it was: +inf for ``min_ttc`` (no vehicle ever closing in), NaN elsewhere (e.g.
    ``collision_time`` of an episode without a collision). Older logs' NaN tokens are read as they are."""
    return {k: (math.inf if k == "min_ttc" else math.nan) if v is None else v for k, v in row.items()}


def _check_agents(agents: list[str], overrides: dict, args: Args) -> tuple[dict, dict]:
    """Clear errors before any episode: every agent is made once here (unknown names, your own agent's import or
    options, learned planners' missing or mismatched checkpoints) and its env config merged with ``--config`` /
    ``--cameras`` (a contradiction, e.g. --no-cameras or another camera size for a learned planner). Returns the
    runner-wide agent options (the checkpoint root resolved to an absolute path, so worker processes and Ray
    workers find it whatever their working directory, and bf16; each agent gets those its spec takes) and the
    agents made, by name (the resume keys are computed from them)."""
    runner = {"checkpoints": str(Path(args.checkpoints).resolve()), "bf16": bool(args.bf16)}
    made = {}
    for name in agents:
        try:
            spec = agent_spec(name)
            made[name] = make_agent(spec, **spec.select(runner))
            env_config_for(made[name], {"render_cameras": args.cameras, **overrides}, source="--config / --cameras")
        except (AgentError, FileNotFoundError, ValueError, RuntimeError, TypeError) as e:
            raise SystemExit(f"agent {name}: {e}") from e
    return runner, made


def main(argv=None) -> list[dict]:
    args = parse_args(argv)
    agents = parse_list(args.agents, "--agents")
    scenarios = parse_scenarios(args.scenarios)
    for a in agents:
        try:
            agent_spec(a)
        except AgentError as e:
            raise SystemExit(str(e)) from e
    if args.num_seeds < 1:
        raise SystemExit("--num-seeds must be >= 1")
    if args.workers < 1:
        raise SystemExit("--workers must be >= 1")
    backends.check_backend_args(args.backend, args.address)  # before any work (Ray missing included)
    check_run_args(args.seed_start, args.max_failure_rate, args.out)
    overrides = parse_config(args.config)
    seeds = list(range(args.seed_start, args.seed_start + args.num_seeds))
    run_agents = agents if "expert" in agents else ["expert", *agents]
    agent_kwargs, made = _check_agents(run_agents, overrides, args)
    setups, versions = row_setups(scenarios, made, lambda s, agent: make_env(s, agent, overrides, args.cameras),
                                  args.config, agent_kwargs, args.cameras)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = out / ROWS
    config_key = json.dumps(overrides, sort_keys=True)
    done = {}
    if args.fresh:
        for moved in move_aside(out):
            print(f"--fresh: kept the previous results as {moved}")
    for r in map(_restored, read_rows(log)):
        key = (r["scenario"], r["agent"], r["seed"])
        # reused only if made with the same setup (resume key); failed episodes are run again
        if setups.get(key[:2]) == r.get("setup") and not r.get("failed"):
            done[key] = r
    reused = sorted(done)

    jobs = [(s, a, seed) for s in scenarios for a in run_agents for seed in seeds]
    todo = [j for j in jobs if j not in done]
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="episodes", unit="ep")
    if args.backend == "ray":
        results = run_jobs_ray(todo, overrides, args.cameras, args.workers, args.address or None,
                               agent_kwargs=agent_kwargs)
    else:
        results = run_jobs(todo, overrides, args.cameras, args.workers, agent_kwargs)
    written = set()
    try:
        _write_rows(log, results, written, done, setups, config_key, agent_kwargs, bar)
    except KeyboardInterrupt:
        results.close()  # terminates the workers now (a no-op when the interrupt arrived inside the generator)
        bar.close()
        raise SystemExit(f"interrupted: {len(written)} episodes finished in this run are kept in {log} (no summary "
                         "written); rerun the same command to continue") from None
    bar.close()
    return _summarise_run(args, agents, scenarios, seeds, jobs, done, reused, versions, overrides, out)


def _write_rows(log: Path, results, written: set, done: dict, setups: dict, config_key: str, agent_kwargs: dict,
                bar) -> None:
    """Append every finished row to ``log`` as it arrives (flushed: a kill keeps what finished)."""
    with log.open("a") as fh:
        for row in results:
            key = (row["scenario"], row["agent"], row["seed"])
            if key in written:  # never write an episode twice (a retried task reports once, but be sure)
                continue
            written.add(key)
            row.update(config=config_key, metric_version=METRIC_VERSION, setup=setups[key[:2]])
            row.update(agent_spec(row["agent"]).select(agent_kwargs))  # e.g. checkpoints, bf16: the resume key
            done[key] = row
            fh.write(dumps(row) + "\n")  # standard JSON: non-finite numbers as null
            fh.flush()
            bar.set_postfix(agent=row["agent"], scenario=row["scenario"],
                            EPDMS="FAILED" if row.get("failed") else f"{row['EPDMS']:.3f}")
            bar.update(1)


def _summarise_run(args: Args, agents: list[str], scenarios: list[str], seeds: list[int], jobs: list[tuple],
                   done: dict, reused: list[tuple], versions: dict, overrides: dict, out: Path) -> list[dict]:
    """episodes.csv / .json and summary.json (which says which rows were reused from earlier runs), the table."""
    rows = []
    for scenario, name, seed in jobs:
        r = dict(done[(scenario, name, seed)])
        expert = done[(scenario, "expert", seed)]
        ok = not r.get("failed") and not expert.get("failed") and expert["progress"] > 1e-6
        r["progress_ratio"] = r["progress"] / expert["progress"] if ok else float("nan")
        if name in agents:
            rows.append(r)
    failed = [r for r in rows if r.get("failed")]
    summary = summarise(rows)
    keys = list(dict.fromkeys(k for r in rows for k in r))  # failed rows have fewer fields
    tmp = out / "episodes.csv.tmp"
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, restval="")
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, out / "episodes.csv")
    write_json(out / "episodes.json", rows, indent=1)
    record = provenance(config={"overrides": overrides, "resolved": versions["resolved"],
                                "args": dataclasses.asdict(args)}, seeds=seeds)
    resume = {"source_version": versions["source_version"], "reused": len(reused), "ran": len(jobs) - len(reused),
              "reused_rows": [list(k) for k in reused]}
    write_json(out / "summary.json", {**record, "resume": resume, "summary": summary}, indent=1)
    print_table(summary)
    print(f"\nrows: {out / 'episodes.csv'}  summary: {out / 'summary.json'}")
    if failed:
        print(f"\n{len(failed)} of {len(rows)} episodes FAILED (not in the averages above; listed in the rows):")
        for r in failed[:10]:
            print(f"  {r['scenario']} {r['agent']} seed {r['seed']}: {r['error']}")
    if len(failed) > args.max_failure_rate * len(rows):
        raise SystemExit(f"{len(failed)} / {len(rows)} episodes failed, more than --max-failure-rate "
                         f"{args.max_failure_rate:.0%}")
    return rows


if __name__ == "__main__":
    run_cli(main)
