"""Paired comparison of closed-loop results, episode by episode.

Two modes:

    # one result directory holding several agents (benchmarks.closed_loop --agents a,b,c ...)
    python -m benchmarks.compare runs/x --agents editwm,normal_only,nofuture,constant_velocity \
        --pairs editwm-normal_only,editwm-nofuture --out runs/x/compare

    # two result directories (or their episodes.json files), one agent from each
    python -m benchmarks.compare runs/a runs/b [--metrics EPDMS] [--agent-a normal --agent-b editwm]

One directory: per scenario and over all scenarios, a table per agent of EPDMS and the nine components (mean over
episodes with a 95 % percentile-bootstrap CI); for every pair ``A-B`` the paired per-episode difference A - B (paired
by scenario + seed) of EPDMS and every component with its 95 % bootstrap CI; and, where an ``oracle`` or ``expert``
agent is in the rows, the reference gap (reference EPDMS - agent EPDMS, paired the same way). With ``--out`` it
writes ``compare.json`` (every number printed, plus provenance), ``agents.png`` (per-agent bars with CI whiskers,
one panel per metric, grouped by scenario) and ``pair_<A>_vs_<B>.png`` (per-episode scatter, x = B's EPDMS, y = A's,
the y = x line, coloured by scenario). Failed episodes (``failed`` rows) are counted per agent and left out.

Two directories: the mean of each side, the paired difference B - A with a 95 % bootstrap CI, and how many pairs
were found and missing (``--out`` also writes ``compare.json``).

Both modes refuse to put numbers from different metric versions in one table, rows of different env configs
(``summary.json``'s resolved configs, else the rows' ``--config``), two different rows of one episode (an exact
duplicate is dropped with a warning) and a metric no row holds; two directories must hold the same episodes
(scenario, seed) of the two agents.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from agents.cli import parse_list, run_cli
from benchmarks.results import check_metrics, checked_rows, run_config
from benchmarks.stats import bootstrap_ci, bootstrap_means, paired_bootstrap
from editwm_env.io import JSONFileError, read_json, write_json
from editwm_env.metrics import COMPONENTS

__all__ = ["load_rows", "bootstrap_ci", "bootstrap_means", "paired_bootstrap", "compare", "agent_table", "paired_stats",
           "reference_gaps", "compare_agents", "plot_agents", "plot_pair", "parse_pairs", "main", "REFERENCES",
           "ALL"]

REFERENCES = ("oracle", "expert")  # privileged agents: the gap of every planner to them is reported
ALL = "all"  # the scenario label of statistics over every scenario
DEFAULT_METRICS = ("EPDMS", *COMPONENTS)


def load_rows(path: str | Path) -> tuple[list[dict], str]:
    """Rows and metric version of a result directory (episodes.json + summary.json) or an episodes.json file."""
    p = Path(path)
    rows_path = p / "episodes.json" if p.is_dir() else p
    if not rows_path.exists():
        raise SystemExit(f"{rows_path} not found: expected a closed-loop output directory or its episodes.json")
    try:
        rows = checked_rows(read_json(rows_path), rows_path)
    except JSONFileError as e:
        raise SystemExit(str(e)) from None
    if not rows:
        raise SystemExit(f"{rows_path} holds no episodes")
    versions = {r.get("metric_version") for r in rows}
    if len(versions) != 1 or None in versions:
        raise SystemExit(f"{rows_path} mixes or lacks metric versions: {sorted(map(str, versions))}")
    return rows, versions.pop()


def _index(rows: list[dict], agent: str) -> dict[tuple, dict]:
    """Non-failed episodes of ``agent`` by (scenario, seed)."""
    return {(r["scenario"], r["seed"]): r for r in rows if r["agent"] == agent and not r.get("failed")}


def _values(index: dict[tuple, dict], keys: list[tuple], metric: str) -> np.ndarray:
    return np.array([_number(index[k], metric) for k in keys], dtype=np.float64)


def _number(row: dict, metric: str) -> float:
    """``row[metric]`` as a float; NaN where it is missing or null (result files write non-finite numbers as
    null, editwm_env.io)."""
    value = row.get(metric)
    return float("nan") if value is None else float(value)


def _paired(a: dict[tuple, dict], b: dict[tuple, dict], keys: list[tuple], metric: str, n_boot: int) -> dict:
    """Means of both sides and the paired difference ``b - a`` of ``metric`` over ``keys`` (pairs where either side
    is non-finite are left out and counted)."""
    va, vb = _values(a, keys, metric), _values(b, keys, metric)
    ok = np.isfinite(va) & np.isfinite(vb)
    va, vb = va[ok], vb[ok]
    diff = vb - va
    lo, hi = bootstrap_ci(diff, n_boot)
    nan = float("nan")
    return {"pairs": int(ok.sum()), "nonfinite": int((~ok).sum()), "a": float(va.mean()) if len(va) else nan,
            "b": float(vb.mean()) if len(vb) else nan, "diff": float(diff.mean()) if len(diff) else nan,
            "ci_low": lo, "ci_high": hi}


def compare(rows_a: list[dict], rows_b: list[dict], agent_a: str, agent_b: str, metrics: list[str]) -> list[dict]:
    """Paired statistics per scenario and metric for ``agent_b - agent_a`` (the two-directory mode)."""
    def index(rows, agent):
        return {(r["scenario"], r["seed"]): r for r in rows if r["agent"] == agent}

    a, b = index(rows_a, agent_a), index(rows_b, agent_b)
    if not a or not b:
        raise SystemExit(f"no episodes of agent {agent_a if not a else agent_b!r} found")
    out = []
    for scenario in sorted({k[0] for k in a} | {k[0] for k in b}):
        keys = sorted(k for k in a if k[0] == scenario and k in b)
        missing = len({k for k in a if k[0] == scenario} ^ {k for k in b if k[0] == scenario})
        for m in metrics:
            if not keys:
                continue
            s = _paired(a, b, keys, m, 10_000)
            out.append({"scenario": scenario, "metric": m, "pairs": s["pairs"], "unpaired": missing,
                        "a": s["a"], "b": s["b"], "diff": s["diff"], "ci_low": s["ci_low"], "ci_high": s["ci_high"]})
    return out


# ------------------------------------------------------------------------------------------- one directory, N agents
def _scenarios(rows: list[dict]) -> list[str]:
    return sorted({r["scenario"] for r in rows})


def agent_table(rows: list[dict], agents: list[str], metrics: list[str], n_boot: int = 10_000) -> list[dict]:
    """Per (scenario, agent), scenario ``'all'`` last: episodes, failed, and per metric {mean, ci_low, ci_high}
    over the agent's non-failed episodes (95 % percentile bootstrap of the mean)."""
    out = []
    for scenario in [*_scenarios(rows), ALL]:
        for agent in agents:
            rs = [r for r in rows if r["agent"] == agent and scenario in (ALL, r["scenario"])]
            ok = [r for r in rs if not r.get("failed")]
            entry = {"scenario": scenario, "agent": agent, "episodes": len(ok), "failed": len(rs) - len(ok)}
            for m in metrics:
                v = np.array([_number(r, m) for r in ok], dtype=np.float64)
                v = v[np.isfinite(v)]
                lo, hi = bootstrap_ci(v, n_boot)
                entry[m] = {"mean": float(v.mean()) if len(v) else float("nan"), "ci_low": lo, "ci_high": hi,
                            "n": int(len(v))}
            out.append(entry)
    return out


def paired_stats(rows: list[dict], agent_a: str, agent_b: str, metrics: list[str], n_boot: int = 10_000
                 ) -> list[dict]:
    """Paired per-episode differences ``agent_a - agent_b`` (by scenario + seed), per scenario and over all
    (scenario ``'all'`` last), for every metric: pairs, unpaired, mean of A and of B, diff, 95 % bootstrap CI."""
    a, b = _index(rows, agent_a), _index(rows, agent_b)
    out = []
    for scenario in [*_scenarios(rows), ALL]:
        ka = {k for k in a if scenario in (ALL, k[0])}
        kb = {k for k in b if scenario in (ALL, k[0])}
        keys = sorted(ka & kb)
        for m in metrics:
            s = _paired(b, a, keys, m, n_boot)  # _paired gives its second argument minus its first: A - B
            out.append({"scenario": scenario, "metric": m, "pairs": s["pairs"], "unpaired": len(ka ^ kb),
                        "nonfinite": s["nonfinite"], "mean_a": s["b"], "mean_b": s["a"], "diff": s["diff"],
                        "ci_low": s["ci_low"], "ci_high": s["ci_high"]})
    return out


def reference_gaps(rows: list[dict], agents: list[str], metric: str = "EPDMS", n_boot: int = 10_000) -> list[dict]:
    """For every reference agent (oracle, expert) present in ``rows`` and every other agent of ``agents``: the paired
    gap ``reference - agent`` of ``metric`` per scenario and over all, with its 95 % bootstrap CI."""
    present = {r["agent"] for r in rows}
    out = []
    for ref in REFERENCES:
        if ref not in present:
            continue
        for agent in agents:
            if agent == ref:
                continue
            for s in paired_stats(rows, ref, agent, [metric], n_boot):
                out.append({"reference": ref, "agent": agent, "scenario": s["scenario"], "metric": metric,
                            "pairs": s["pairs"], "reference_mean": s["mean_a"], "agent_mean": s["mean_b"],
                            "gap": s["diff"], "ci_low": s["ci_low"], "ci_high": s["ci_high"]})
    return out


def parse_pairs(text: str, agents: list[str]) -> list[tuple[str, str]]:
    """'a-b,c-d' -> [('a', 'b'), ('c', 'd')]; every name must be one of ``agents`` (names hold no '-')."""
    pairs = []
    for item in parse_list(text, "--pairs", nonempty=False):
        parts = item.split("-")
        if len(parts) != 2 or not all(parts):
            raise SystemExit(f"--pairs wants comma-separated A-B items (difference A - B), got {item!r}")
        for name in parts:
            if name not in agents:
                raise SystemExit(f"pair {item!r}: agent {name!r} is not among the compared agents {agents}")
        pairs.append((parts[0], parts[1]))
    return pairs


def default_pairs(agents: list[str]) -> list[tuple[str, str]]:
    """editwm-normal_only and editwm-nofuture where those agents are there; else the first planner against every
    other planner (references excluded)."""
    wanted = [(a, b) for a, b in (("editwm", "normal_only"), ("editwm", "nofuture")) if a in agents and b in agents]
    if wanted:
        return wanted
    planners = [a for a in agents if a not in REFERENCES]
    return [(planners[0], b) for b in planners[1:]]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_agents(table: list[dict], metrics: list[str], path: Path) -> Path:
    """One panel per metric: bars of every agent's mean, grouped by scenario (and 'all'), with 95 % CI whiskers."""
    plt = _pyplot()
    scenarios = list(dict.fromkeys(e["scenario"] for e in table))
    agents = list(dict.fromkeys(e["agent"] for e in table))
    cols = min(5, len(metrics))
    rows = -(-len(metrics) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols + 1, 3.0 * rows), squeeze=False)
    width = 0.8 / len(agents)
    x = np.arange(len(scenarios))
    for ax, m in zip(axes.flat, metrics):
        for j, agent in enumerate(agents):
            cells = [next(e for e in table if e["scenario"] == s and e["agent"] == agent)[m] for s in scenarios]
            mean = np.array([c["mean"] for c in cells])
            err = np.array([[c["mean"] - c["ci_low"] for c in cells], [c["ci_high"] - c["mean"] for c in cells]])
            ax.bar(x + (j - (len(agents) - 1) / 2) * width, mean, width, yerr=np.nan_to_num(err), capsize=2,
                   label=agent)
        ax.set_xticks(x, scenarios, fontsize=8)
        ax.set_title(m)
        ax.set_ylim(0, 1.05)
    for ax in list(axes.flat)[len(metrics):]:
        ax.axis("off")
    fig.suptitle("per-agent means over episodes, 95 % bootstrap CI")
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.legend(*axes.flat[0].get_legend_handles_labels(), loc="upper right", ncol=len(agents), fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_pair(rows: list[dict], agent_a: str, agent_b: str, path: Path, metric: str = "EPDMS") -> Path:
    """Per-episode scatter of one pair: x = B's ``metric``, y = A's, the y = x line, coloured by scenario."""
    plt = _pyplot()
    a, b = _index(rows, agent_a), _index(rows, agent_b)
    fig, ax = plt.subplots(figsize=(5, 5))
    for scenario in _scenarios(rows):
        keys = sorted(k for k in a if k in b and k[0] == scenario)
        if keys:
            ax.scatter(_values(b, keys, metric), _values(a, keys, metric), s=16, alpha=0.8, label=scenario)
    ax.plot([0, 1], [0, 1], color="k", lw=1, label="y = x")
    ax.set(xlabel=f"{agent_b} {metric}", ylabel=f"{agent_a} {metric}", xlim=(-0.02, 1.02), ylim=(-0.02, 1.02),
           title=f"{agent_a} vs {agent_b}: one point per episode")
    ax.set_aspect("equal")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def compare_agents(rows: list[dict], agents: list[str], pairs: list[tuple[str, str]], metrics: list[str],
                   n_boot: int = 10_000) -> dict:
    """Every number of the one-directory mode: {"agents": agent_table, "pairs": {"A-B": paired_stats},
    "gaps": reference_gaps}."""
    return {"agents": agent_table(rows, agents, metrics, n_boot),
            "pairs": {f"{a}-{b}": paired_stats(rows, a, b, metrics, n_boot) for a, b in pairs},
            "gaps": reference_gaps(rows, agents, n_boot=n_boot)}


def _fmt(v: float, width: int = 6) -> str:
    return f"{v:{width}.3f}" if np.isfinite(v) else f"{'nan':>{width}s}"


def print_agents(result: dict, metrics: list[str]) -> None:
    print("\nPer agent: mean over episodes [95 % bootstrap CI of the mean]")
    head = f"{metrics[0] + ' [95% CI]':>22s} " + " ".join(f"{m:>6s}" for m in metrics[1:])
    print(f"{'scenario':9s} {'agent':18s} {'n':>4s} {'fail':>4s}  {head}")
    for e in result["agents"]:
        first = e[metrics[0]]
        print(f"{e['scenario']:9s} {e['agent']:18s} {e['episodes']:>4d} {e['failed']:>4d}  "
              f"{_fmt(first['mean'])} [{_fmt(first['ci_low'])},{_fmt(first['ci_high'])}] "
              + " ".join(_fmt(e[m]["mean"]) for m in metrics[1:]))
    for name, stats in result["pairs"].items():
        a, b = name.split("-")
        print(f"\nPaired {a} - {b} by (scenario, seed), 95 % bootstrap CI")
        print(f"{'scenario':9s} {'metric':8s} {'pairs':>5s} {'A':>7s} {'B':>7s} {'A-B':>8s} {'95% CI':>19s}")
        for s in stats:
            print(f"{s['scenario']:9s} {s['metric']:8s} {s['pairs']:>5d} {_fmt(s['mean_a'], 7)} {_fmt(s['mean_b'], 7)} "
                  f"{s['diff']:>+8.4f} [{s['ci_low']:+.4f}, {s['ci_high']:+.4f}]"
                  + (f"  ({s['unpaired']} unpaired)" if s["unpaired"] else ""))
    if result["gaps"]:
        print("\nReference gap (reference - agent EPDMS), paired by (scenario, seed)")
        for g in result["gaps"]:
            print(f"{g['scenario']:9s} {g['reference']:7s} - {g['agent']:18s} {g['pairs']:>4d} pairs  "
                  f"{g['gap']:+.4f} [{g['ci_low']:+.4f}, {g['ci_high']:+.4f}]")


def _agents_in(rows: list[dict]) -> list[str]:
    return list(dict.fromkeys(r["agent"] for r in rows))


def _one_directory(args, metrics: list[str]) -> dict:
    rows, version = load_rows(args.dirs[0])
    run_config(args.dirs[0], rows)  # refuses rows of several --config values
    check_metrics(rows, metrics, args.dirs[0])
    present = _agents_in(rows)
    agents = parse_list(args.agents, "--agents") if args.agents else present
    for a in agents:
        if a not in present:
            raise SystemExit(f"agent {a!r} has no episodes in {args.dirs[0]}; present: {', '.join(present)}")
    pairs = parse_pairs(args.pairs, agents) if args.pairs else default_pairs(agents)
    result = compare_agents(rows, agents, pairs, metrics, args.bootstrap)
    print(f"{args.dirs[0]}: metric version {version}, {len(rows)} rows, agents {', '.join(agents)}")
    print_agents(result, metrics)
    if args.out:
        from editwm_env.provenance import provenance

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        plots = [plot_agents(result["agents"], metrics, out / "agents.png").name]
        for a, b in pairs:
            plots.append(plot_pair(rows, a, b, out / f"pair_{a}_vs_{b}.png").name)
        record = provenance(config={"args": vars(args)}, seeds=sorted({r["seed"] for r in rows}))
        report = {**record, "source": {"path": str(args.dirs[0]), "metric_version": version}, "metrics": metrics,
                  "pairs_order": [f"{a}-{b}" for a, b in pairs],
                  "bootstrap": {"resamples": args.bootstrap, "level": 0.95, "seed": 0}, **result, "plots": plots}
        write_json(out / "compare.json", report, default=float)
        print(f"\nwrote {out / 'compare.json'} and {', '.join(plots)}")
    return result


def _two_directories(args, metrics: list[str]) -> list[dict]:
    rows_a, va = load_rows(args.dirs[0])
    rows_b, vb = load_rows(args.dirs[1])
    if va != vb:
        raise SystemExit(f"refusing to compare metric versions {va!r} ({args.dirs[0]}) and {vb!r} ({args.dirs[1]}): "
                         "rerun one side with the same code")

    def only(rows, given, side):
        """The agent of one side: ``given`` (its name, or a part of it that names one agent, e.g. ``sb3`` for
        ``agents.adapters.sb3:SB3Agent?model=/abs/runs/rl/ppo``), or the directory's only agent."""
        agents = sorted({r["agent"] for r in rows})
        flag = f"--agent-{side.lower()}"
        if given is None:
            if len(agents) != 1:
                raise SystemExit(f"{side} has agents {agents}: choose one with {flag}")
            return agents[0]
        if given in agents:
            return given
        hits = [a for a in agents if given in a]
        if len(hits) == 1:
            return hits[0]
        raise SystemExit(f"{flag} {given!r} " + (f"is part of several agents of {side}, {hits}: give more of the name"
                                                  if hits else f"names no agent of {side}; it has {agents}"))

    agent_a, agent_b = only(rows_a, args.agent_a, "A"), only(rows_b, args.agent_b, "B")
    _same_setting(args.dirs, rows_a, rows_b, agent_a, agent_b)
    for d, rows in zip(args.dirs, (rows_a, rows_b)):
        check_metrics(rows, metrics, d)
    stats = compare(rows_a, rows_b, agent_a, agent_b, metrics)
    print(f"{agent_b} (B) - {agent_a} (A), metric version {va}, paired by (scenario, seed); 95 % bootstrap CI")
    print(f"{'scenario':9s} {'metric':8s} {'pairs':>5s} {'A':>7s} {'B':>7s} {'B-A':>8s} {'95% CI':>19s}")
    for s in stats:
        print(f"{s['scenario']:9s} {s['metric']:8s} {s['pairs']:>5d} {s['a']:>7.4f} {s['b']:>7.4f} "
              f"{s['diff']:>+8.4f} [{s['ci_low']:+.4f}, {s['ci_high']:+.4f}]"
              + (f"  ({s['unpaired']} unpaired)" if s["unpaired"] else ""))
    if args.out:
        from editwm_env.provenance import provenance

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        report = {**provenance(config={"args": vars(args)}),
                  "source": {"a": str(args.dirs[0]), "b": str(args.dirs[1]), "metric_version": va},
                  "agent_a": agent_a, "agent_b": agent_b, "stats": stats}
        write_json(out / "compare.json", report, default=float)
    return stats


def _differences(a, b, prefix: str = "") -> list[str]:
    """Dotted paths where two nested config values differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b), key=str) for d in _differences(a.get(k), b.get(k), f"{prefix}{k}.")]
    return [] if a == b else [f"{prefix[:-1]}: {a!r} vs {b!r}"]


def _same_setting(dirs: list[str], rows_a: list[dict], rows_b: list[dict], agent_a: str, agent_b: str) -> None:
    """SystemExit unless A and B were run with the same env config (on their common scenarios) and hold the same
    episodes (scenario, seed) of ``agent_a`` / ``agent_b``: a paired difference of other settings measures them."""
    ca, cb = run_config(dirs[0], rows_a), run_config(dirs[1], rows_b)
    if ("overrides" in ca) == ("overrides" in cb):
        common = sorted(set(ca) & set(cb))
        diff = _differences({k: ca[k] for k in common}, {k: cb[k] for k in common})
        if diff:
            raise SystemExit(f"refusing to pair runs made with different env configs ({dirs[0]} vs {dirs[1]}): "
                             f"{'; '.join(diff[:5])}{' ...' if len(diff) > 5 else ''}; rerun one side with the "
                             "other's --config")
    else:
        print(f"warning: only one of {dirs[0]} and {dirs[1]} has a summary.json: their env configs were not "
              "compared", file=sys.stderr)
    ka = {(r["scenario"], r["seed"]) for r in rows_a if r["agent"] == agent_a}
    kb = {(r["scenario"], r["seed"]) for r in rows_b if r["agent"] == agent_b}
    if ka and kb and ka != kb:
        only = sorted(ka ^ kb)
        raise SystemExit(f"refusing to pair different episodes: {len(ka - kb)} (scenario, seed) only in A "
                         f"({dirs[0]}), {len(kb - ka)} only in B ({dirs[1]}), e.g. {only[:3]}; run both with the "
                         "same --scenarios, --seed-start and --num-seeds")


class _HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """The module docstring's layout as the description, and every default shown."""


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=_HelpFormatter)
    p.add_argument("dirs", nargs="+", metavar="DIR",
                   help="one closed-loop output directory (or episodes.json) with several agents, or two (A and B)")
    p.add_argument("--agents", default=None,
                   help="one directory: comma-separated agents to compare (default: every agent in the rows)")
    p.add_argument("--pairs", default=None,
                   help="one directory: comma-separated A-B pairs, difference A - B (default: editwm-normal_only,"
                        "editwm-nofuture where present, else the first agent against each other planner)")
    p.add_argument("--out", default=None, help="write compare.json (and, one directory, the plots) here")
    p.add_argument("--agent-a", default=None, help="two directories: agent of A, its name or a part of it that "
                   "names one agent (e.g. sb3 for an SB3Agent?model=... row; default: the only one)")
    p.add_argument("--agent-b", default=None, help="two directories: agent of B, as --agent-a (default: the only "
                   "one)")
    p.add_argument("--metrics", default=",".join(DEFAULT_METRICS), help="comma-separated row fields")
    p.add_argument("--bootstrap", type=int, default=10_000, help="bootstrap resamples (percentile CI, seed 0)")
    args = p.parse_args(argv)
    metrics = parse_list(args.metrics, "--metrics")
    if args.bootstrap < 1:
        raise SystemExit("--bootstrap must be >= 1")
    if args.out and Path(args.out).exists() and not Path(args.out).is_dir():
        raise SystemExit(f"--out {args.out} is a file; expected a directory for compare.json (and the plots)")
    if len(args.dirs) == 1:
        if args.agent_a or args.agent_b:
            raise SystemExit("--agent-a / --agent-b are for two directories; with one, use --agents and --pairs")
        return _one_directory(args, metrics)
    if len(args.dirs) == 2:
        if args.agents or args.pairs:
            raise SystemExit("--agents / --pairs are for one directory; with two, use --agent-a and --agent-b")
        return _two_directories(args, metrics)
    raise SystemExit(f"give one result directory (several agents) or two (A and B), got {len(args.dirs)}")


if __name__ == "__main__":
    run_cli(lambda: main(sys.argv[1:]))
