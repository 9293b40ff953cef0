"""The closed-loop proof: the oracle (argmax of the per-step EPDMS) under each forecast mode, side by side.

    # small (5 Highway episodes, expert and reactive futures)
    python -m benchmarks.oracle_modes --scenarios highway --num-seeds 5 --out runs/oracle_modes_small
    # the full run: the 60 benchmark episodes with the expert and reactive futures ...
    python -m benchmarks.oracle_modes --num-seeds 20 --workers 2 --out runs/oracle_modes
    # ... and the slow ground truth on 5 episodes per scenario (one highway-env rollout per plan and decision)
    python -m benchmarks.oracle_modes --modes exact --num-seeds 5 --workers 2 --out runs/oracle_modes

Each mode is one ``benchmarks.closed_loop`` run (``--config '{"forecast": MODE, ...}'``, agents ``oracle`` and
``expert``) in ``<out>/<mode>[_<human filter>]`` (resumable like any closed-loop run), then one table: per scenario,
mode and agent the at-fault collision rate, the NAVSIM-style means of NC, TTC, EP, HC, EC and EPDMS (after the
human filter) and the raw EPDMS. The oracle is greedy: it trades comfort (HC, EC) for progress, which is its
nature, not a defect to hide.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from agents.cli import dataclass_cli, parse_config, parse_list, parse_scenarios, run_cli
from editwm_env.scenarios import get_scenario, scenario_names

__all__ = ["Args", "main", "COLUMNS"]

COLUMNS = (("coll", "collision_at_fault"), ("NC", "NC"), ("TTC", "TTC"), ("EP", "EP"), ("HC", "HC"), ("EC", "EC"),
           ("EPDMS", "EPDMS"), ("raw", "raw_EPDMS"), ("prog%", "progress_ratio"))


@dataclass
class Args:
    """The oracle and the expert in closed loop under each forecast mode (and human-filter setting)."""

    modes: str = "expert,reactive"
    """Comma-separated forecast modes (editwm_env.forecast.FORECASTERS: expert, reactive, exact)."""
    human_filters: str = ""
    """Comma-separated human-filter settings (expert_states, always, never) to cross with the modes; empty: the env's
    default only."""
    agents: str = "oracle,expert"
    """Agents of every run."""
    scenarios: str = ",".join(scenario_names())
    """Comma-separated registered scenarios, or 'all'."""
    num_seeds: int = 20
    """Episodes per scenario, agent and mode."""
    seed_start: int = 10_000
    """First episode seed (the benchmark's held-out seeds)."""
    workers: int = 1
    """Worker processes of each closed-loop run."""
    config: str = "{}"
    """More JSON env overrides for every run (forecast / human_filter are set per run)."""
    out: str = "runs/oracle_modes"
    """Root directory: one closed-loop run per mode (and filter) below it, and summary.json."""


def runs(args: Args) -> list[tuple[str, str, dict, list[str]]]:
    """(name, mode, env overrides, scenarios) of every closed-loop run. A scenario that does not support a mode
    (``Scenario.forecasts``, e.g. the intersection under 'reactive') is left out of that mode's run, with a note;
    a mode that no listed scenario supports stops the command before any work."""
    extra = parse_config(args.config)
    modes = parse_list(args.modes, "--modes", str, distinct=True)
    filters = parse_list(args.human_filters, "--human-filters", str, distinct=True, nonempty=False) or [None]
    scenarios = parse_scenarios(args.scenarios)
    out = []
    for mode in modes:
        supported = [s for s in scenarios if get_scenario(s).supports_forecast(mode)]
        if not supported:
            raise SystemExit(f"forecast {mode!r} is supported by none of --scenarios {args.scenarios!r}")
        for s in sorted(set(scenarios) - set(supported), key=scenarios.index):
            print(f"note: scenario {s!r} is left out of forecast {mode!r} (it supports "
                  f"{', '.join(get_scenario(s).forecasts)})")
        for hf in filters:
            cfg = {**extra, "forecast": mode, **({} if hf is None else {"human_filter": hf})}
            out.append((mode if hf is None else f"{mode}_{hf}", mode, cfg, supported))
    return out


def table(rows: list[dict]) -> str:
    head = f"{'scenario':10s}{'run':24s}{'agent':8s}{'n':>4s}" + "".join(f"{h:>8s}" for h, _ in COLUMNS)
    lines = ["Closed loop per forecast mode (coll = at-fault collision rate; component means after the human filter; "
             "raw = EPDMS without it; prog% = progress / the expert's on the same seed)", head, "-" * len(head)]
    for r in sorted(rows, key=lambda r: (r["scenario"], r["run"], r["agent"])):
        cells = "".join(f"{100 * r[k] if k == 'progress_ratio' else r[k]:>8.3f}" for _, k in COLUMNS)
        lines.append(f"{r['scenario']:10s}{r['run']:24s}{r['agent']:8s}{r['episodes']:>4d}{cells}")
    return "\n".join(lines)


def main(argv=None) -> list[dict]:
    from benchmarks import closed_loop
    from editwm_env.io import write_json

    args = dataclass_cli(Args, argv)
    rows = []
    for name, mode, cfg, scenarios in runs(args):
        print(f"== forecast {mode!r}, config {json.dumps(cfg)} -> {Path(args.out) / name}")
        episodes = closed_loop.main(["--agents", args.agents, "--scenarios", ",".join(scenarios),
                                    "--num-seeds", str(args.num_seeds), "--seed-start", str(args.seed_start),
                                    "--workers", str(args.workers), "--no-cameras", "--config", json.dumps(cfg),
                                    "--out", str(Path(args.out) / name)])
        rows += [{**s, "run": name, "mode": mode} for s in closed_loop.summarise(episodes)]
    print(table(rows))
    write_json(Path(args.out) / "summary.json", {"rows": rows, "args": vars(args)}, indent=2)
    return rows


if __name__ == "__main__":
    run_cli(main)
