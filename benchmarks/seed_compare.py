"""Paired closed-loop comparison over training seeds: is a difference between two planners bigger than what
retraining them changes?

    # one closed-loop directory per training seed, each holding every agent trained with that seed
    python -m benchmarks.seed_compare runs/seed0/closed_loop runs/seed1/closed_loop runs/seed2/closed_loop \
        --pairs editwm-normal_only,editwm-nofuture --half-width 0.01 --out runs/seed_compare

For every pair ``A-B`` and scenario (and over all of them): the per-episode difference A - B paired by (scenario,
seed) within each training seed's directory, on the episodes every directory holds for both agents, as an (S seeds x
P episodes) matrix. Reported: its grand mean with the **hierarchical** 95 % interval (training seeds and episodes
both resampled, the episodes shared by the seeds: benchmarks.stats.hierarchical_bootstrap), the episode-only interval
(seeds held fixed) beside it, the two-way variance components (between seeds, between episodes, residual:
benchmarks.stats.variance_components), and **the episodes that would give a half-width of ``--half-width``** with
these S seeds (benchmarks.stats.episodes_for_half_width; "more seeds" where the seed variance alone exceeds it; with
one directory the seed variance is unknown and the count a lower bound). ``--out`` writes ``seed_compare.json`` and its plot
``seed_compare.png``.

The directories must share the metric version and env config (as benchmarks.compare checks).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from agents.cli import run_cli
from benchmarks.compare import ALL, _HelpFormatter, _index, _number, _same_setting, load_rows, parse_pairs
from benchmarks.stats import (LEVEL, episodes_for_half_width, hierarchical_bootstrap, scene_bootstrap,
                              variance_components)
from editwm_env.io import write_json

__all__ = ["difference_matrix", "seed_pair_stats", "main"]


def difference_matrix(runs: list[list[dict]], agent_a: str, agent_b: str, metric: str, scenario: str = ALL
                      ) -> tuple[np.ndarray, list[tuple]]:
    """(S, P) matrix of ``agent_a - agent_b`` per training seed (one list of rows each) and episode, on the episodes
    (scenario, seed) every run holds finite values of for both agents; and those episodes' keys."""
    per_run = []
    for rows in runs:
        a, b = _index(rows, agent_a), _index(rows, agent_b)
        vals = {k: _number(a[k], metric) - _number(b[k], metric) for k in a.keys() & b.keys()
                if scenario in (ALL, k[0])}
        per_run.append({k: v for k, v in vals.items() if np.isfinite(v)})
    keys = sorted(set.intersection(*(set(d) for d in per_run))) if per_run else []
    return np.array([[d[k] for k in keys] for d in per_run], dtype=np.float64).reshape(len(runs), len(keys)), keys


def seed_pair_stats(runs: list[list[dict]], agent_a: str, agent_b: str, metric: str, half_width: float,
                    n_boot: int = 10_000) -> list[dict]:
    """Per scenario (``'all'`` last): seeds, episodes, the mean difference, its hierarchical and episode-only 95 %
    intervals, the variance components and the episodes needed for ``half_width``."""
    scenarios = sorted({r["scenario"] for rows in runs for r in rows})
    out = []
    for scenario in [*scenarios, ALL]:
        x, keys = difference_matrix(runs, agent_a, agent_b, metric, scenario)
        if not keys:
            continue
        comps = variance_components(x)
        hier = hierarchical_bootstrap(x, n_boot) if len(runs) > 1 else (float("nan"), float("nan"))
        out.append({"scenario": scenario, "seeds": len(runs), "episodes": len(keys), "diff": float(x.mean()),
                    "per_seed": x.mean(1).tolist(), "ci_hierarchical": list(hier),
                    "ci_episodes": list(scene_bootstrap(x, n_boot)), "components": comps,
                    "episodes_needed": episodes_for_half_width(comps, len(runs), half_width)})
    return out


def _print(name: str, stats: list[dict], half_width: float) -> None:
    print(f"\n{name}, per-episode differences within each training seed; 95 % intervals")
    print(f"{'scenario':9s} {'seeds':>5s} {'eps':>5s} {'A-B':>8s} {'hierarchical':>19s} {'episodes only':>19s} "
          f"{'sd seed':>8s} {'sd ep':>7s} {'sd res':>7s}  episodes for +-{half_width:g}")
    for s in stats:
        c, (hl, hh), (el, eh) = s["components"], s["ci_hierarchical"], s["ci_episodes"]
        need = s["episodes_needed"]
        need_text = "more seeds" if not np.isfinite(need) else f"{need:.0f}"
        if np.isnan(c["seed"]):
            need_text += " (seed variance unknown: a lower bound)"
        hier = f"[{hl:+.4f}, {hh:+.4f}]" if np.isfinite(hl) else f"{'n/a (one seed)':>19s}"
        sd_seed = f"{np.sqrt(c['seed']):8.4f}" if np.isfinite(c["seed"]) else f"{'n/a':>8s}"
        print(f"{s['scenario']:9s} {s['seeds']:>5d} {s['episodes']:>5d} {s['diff']:>+8.4f} {hier} "
              f"[{el:+.4f}, {eh:+.4f}] {sd_seed} {np.sqrt(c['episode']):7.4f} "
              f"{np.sqrt(c['residual']):7.4f}  {need_text}")


def plot(result: dict, path: Path, metric: str) -> Path:
    """One panel per pair: per scenario (and over all), each training seed's mean difference (dots), the grand mean
    with its hierarchical 95 % interval (thick) and the episode-only one (thin, beside it), and the zero line."""
    from benchmarks.compare import _pyplot

    plt = _pyplot()
    fig, axes = plt.subplots(1, len(result), figsize=(4.2 * len(result) + 0.6, 3.6), squeeze=False)
    for ax, (name, stats) in zip(axes.flat, result.items()):
        x = np.arange(len(stats))
        for i, s in enumerate(stats):
            seeds = np.asarray(s["per_seed"])
            ax.scatter(np.full(len(seeds), i - 0.12), seeds, s=14, color="0.45", zorder=3,
                       label="one training seed" if i == 0 else None)
            for dx, ci, lw, label in ((0.0, s["ci_hierarchical"], 3.0, "mean, hierarchical 95 % CI"),
                                      (0.12, s["ci_episodes"], 1.2, "episodes-only 95 % CI")):
                lo, hi = ci
                if np.isfinite(lo) and np.isfinite(hi):
                    ax.errorbar(i + dx, s["diff"], yerr=[[s["diff"] - lo], [hi - s["diff"]]], fmt="o" if dx == 0 else
                                "none", color="C0" if dx == 0 else "C1", lw=lw, capsize=3, ms=5,
                                label=label if i == 0 else None)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xticks(x, [s["scenario"] for s in stats], fontsize=8)
        ax.set_title(f"{name} ({stats[-1]['seeds']} training seeds)", fontsize=10)
        ax.set_ylabel(f"{metric} difference")
    axes.flat[0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=_HelpFormatter)
    p.add_argument("dirs", nargs="+", metavar="DIR", help="closed-loop output directories, one per training seed")
    p.add_argument("--pairs", required=True, help="comma-separated A-B pairs of agents, difference A - B")
    p.add_argument("--metric", default="EPDMS", help="the row field compared")
    p.add_argument("--half-width", type=float, default=0.01,
                   help="target half-width of the 95 %% interval: the episodes needed for it are reported")
    p.add_argument("--bootstrap", type=int, default=10_000, help="bootstrap resamples (seed 0)")
    p.add_argument("--out", default=None, help="write seed_compare.json here")
    args = p.parse_args(argv)
    if args.bootstrap < 1 or not args.half_width > 0:
        raise SystemExit("--bootstrap must be >= 1 and --half-width > 0")
    if len(set(args.dirs)) != len(args.dirs):
        raise SystemExit("a directory is given twice: one per training seed")
    loaded = [load_rows(d) for d in args.dirs]
    versions = {v for _, v in loaded}
    if len(versions) != 1:
        raise SystemExit(f"refusing to mix metric versions {sorted(versions)}: rerun with the same code")
    runs = [rows for rows, _ in loaded]
    agents = sorted({r["agent"] for rows in runs for r in rows})
    pairs = parse_pairs(args.pairs, agents)
    for a, b in pairs:
        for d, rows in zip(args.dirs, runs):
            if not _index(rows, a) or not _index(rows, b):
                raise SystemExit(f"{d} holds no episodes of {a if not _index(rows, a) else b!r}")
        for d, rows in zip(args.dirs[1:], runs[1:]):
            _same_setting([args.dirs[0], d], runs[0], rows, a, a)
    result = {f"{a}-{b}": seed_pair_stats(runs, a, b, args.metric, args.half_width, args.bootstrap)
              for a, b in pairs}
    print(f"{len(runs)} training seeds ({', '.join(args.dirs)}), metric {args.metric}, version {versions.pop()}")
    for name, stats in result.items():
        _print(name, stats, args.half_width)
    if args.out:
        from editwm_env.provenance import provenance

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "seed_compare.json", {**provenance(config={"args": vars(args)}), "dirs": args.dirs,
                                               "metric": args.metric, "level": LEVEL, "half_width": args.half_width,
                                               "pairs": result}, default=float)
        print(f"\nwrote {out / 'seed_compare.json'} and {plot(result, out / 'seed_compare.png', args.metric)}")
    return result


if __name__ == "__main__":
    run_cli(lambda: main(sys.argv[1:]))
