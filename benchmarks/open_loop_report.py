"""The tables of :mod:`benchmarks.open_loop`, derived from its scene rows (``scenes.json``): Table 2 overall, per
scenario and on the hard split, the exploratory 2 x 3 table, the paired differences with episode-bootstrap
intervals, the plot, the printout and ``open_loop.json``. Pure functions of the rows (the models are not needed:
``--from-scenes`` re-derives everything here from an earlier run). See ``benchmarks/open_loop.py`` for what each
table means."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from agents.registry import variants
from benchmarks.stats import bootstrap_ci, bootstrap_means, cluster_bootstrap_ci
from editwm_env.io import write_json
from editwm_env.metrics import COMPONENTS

__all__ = ["AGENTS", "PLANNERS", "LABELS", "OUTCOMES", "PAIRS", "HARD_BY", "DERIVED", "summarise", "hard_split",
           "exploratory", "paired", "plot", "print_tables", "print_paired", "earlier_run", "report"]

PLANNERS = variants()  # agent name -> Planner variant, from the agent registry
AGENTS = (*PLANNERS, "keep_lane", "expert", "oracle")
LABELS = {"nofuture": "NoFuture", "normal_only": "Normal-only", "editwm": "EditWM", "keep_lane": "Keep lane",
          "expert": "Expert", "oracle": "Oracle"}
HARD_BY = ("nofuture", "keep_lane")  # whose pick defines the hard split: the scene-only planner, or a fixed baseline
OUTCOMES = ("better", "tie", "worse")  # EditWM's selection against Normal-only's, by true EPDMS
PAIRS = (("editwm", "normal_only"), ("editwm", "nofuture"), ("normal_only", "nofuture"))  # a - b, paired by scene
TIE_TOLERANCE = 1e-6

# ---------------------------------------------------------------------------------------------------- summaries
def summarise(rows: list[dict]) -> dict:
    """Per agent: scenes, mean EPDMS, mean filtered and raw components, the oracle gap; overall and per scenario."""
    def table(rs):
        t = {}
        for agent in AGENTS:
            e = [r["agents"][agent] for r in rs]
            t[agent] = {"scenes": len(e), "EPDMS": float(np.mean([x["EPDMS"] for x in e])),
                        "components": {c: float(np.mean([x["components"][c] for x in e])) for c in COMPONENTS},
                        "components_raw": {c: float(np.mean([x["components_raw"][c] for x in e])) for c in COMPONENTS}}
            if agent == "expert":
                t[agent]["nearest_EPDMS"] = float(np.mean([x["nearest_EPDMS"] for x in e]))
        for agent in AGENTS:
            t[agent]["oracle_gap"] = t["oracle"]["EPDMS"] - t[agent]["EPDMS"]
        return t

    if not rows:
        return {"scenes": 0, "agents": {}, "by_scenario": {}}
    scenarios = sorted({r["scenario"] for r in rows})
    return {"scenes": len(rows), "agents": table(rows),
            "by_scenario": {s: table([r for r in rows if r["scenario"] == s]) for s in scenarios},
            "world_model_mse": {"normal": float(np.mean([r["mse_normal"] for r in rows])),
                                "editwm": float(np.mean([r["mse_editwm"] for r in rows]))}}


def hard_split(rows: list[dict], margin: float = 0.1, by: str = "nofuture") -> list[dict]:
    """The scenes where agent ``by`` (:data:`HARD_BY`; default the scene-only planner) picks a candidate whose
    EPDMS is at least ``margin`` below the oracle's (the best in the pool), in their order."""
    return [r for r in rows if r["agents"]["oracle"]["EPDMS"] - r["agents"][by]["EPDMS"] >= margin]


def exploratory(rows: list[dict], n_boot: int = 10_000, seed: int = 0) -> dict:
    """The 2 x 3 table: scenes where EditWM lowers the expert-trajectory MSE vs the rest, by EditWM's selection being
    better / tie / worse than Normal-only's (true EPDMS). Per row: counts, shares with 95 % percentile-bootstrap CIs
    (resampling the row's scenes, generator seeded with ``seed``); and the difference of the 'better' share
    (lowers - rest) with a two-sample bootstrap CI."""
    nan = float("nan")
    groups = {"lowers_mse": [r for r in rows if r["editwm_lowers_mse"]],
              "rest": [r for r in rows if not r["editwm_lowers_mse"]]}
    out: dict = {"scenes": len(rows), "tie_tolerance": TIE_TOLERANCE, "bootstrap": {"resamples": n_boot,
                 "seed": seed, "level": 0.95}, "rows": {}}
    for name, rs in groups.items():
        outcome = np.array([r["editwm_vs_normal"] for r in rs])
        cell = {"scenes": len(rs), "counts": {o: int((outcome == o).sum()) for o in OUTCOMES}, "shares": {}}
        for o in OUTCOMES:
            x = (outcome == o).astype(np.float64)
            lo, hi = bootstrap_ci(x, n_boot, seed)
            cell["shares"][o] = {"share": float(x.mean()) if len(x) else nan, "ci_low": lo, "ci_high": hi}
        out["rows"][name] = cell
    better = {name: np.array([r["editwm_vs_normal"] == "better" for r in rs], dtype=np.float64)
              for name, rs in groups.items()}
    rng = np.random.default_rng(seed)
    ma, mb = bootstrap_means(better["lowers_mse"], n_boot, rng), bootstrap_means(better["rest"], n_boot, rng)
    if ma is None or mb is None:
        out["better_share_difference"] = {"difference": nan, "ci_low": nan, "ci_high": nan}
    else:
        lo, hi = np.quantile(ma - mb, [0.025, 0.975])
        out["better_share_difference"] = {"difference": float(better["lowers_mse"].mean() - better["rest"].mean()),
                                          "ci_low": float(lo), "ci_high": float(hi)}
    out["editwm_lowers_mse_share"] = float(len(groups["lowers_mse"]) / len(rows)) if rows else nan
    return out


def paired(rows: list[dict], hard: list[dict], n_boot: int = 10_000, seed: int = 0) -> dict:
    """Per pair of planners (:data:`PAIRS`, a - b): the mean per-scene EPDMS difference of their selections with a
    95 % bootstrap interval that resamples whole episodes (an episode's scenes are correlated), on all scenes, on
    the hard split and per scenario (all its scenes). A hard split chosen by NoFuture's own pick (``--hard-by
    nofuture``) hands any planner that picks differently a gain on NoFuture by construction; the per-scenario cells
    carry no such selection."""
    cells = {"all": rows, "hard": hard}
    cells.update({s: [r for r in rows if r["scenario"] == s] for s in sorted({r["scenario"] for r in rows})})
    out: dict = {"bootstrap": {"resamples": n_boot, "seed": seed, "level": 0.95, "unit": "episode (scenario, seed)"},
                 "cells": {}}
    for name, rs in cells.items():
        episodes = [f"{r['scenario']}/{r['seed']}" for r in rs]
        cell = {"scenes": len(rs), "episodes": len(set(episodes)), "pairs": {}}
        for a, b in PAIRS:
            d = np.array([r["agents"][a]["EPDMS"] - r["agents"][b]["EPDMS"] for r in rs], dtype=np.float64)
            lo, hi = cluster_bootstrap_ci(d, episodes, n_boot, seed)
            cell["pairs"][f"{a}-{b}"] = {"difference": float(d.mean()) if len(d) else float("nan"),
                                         "ci_low": lo, "ci_high": hi}
        out["cells"][name] = cell
    return out


def plot(summary: dict, path: Path) -> Path:
    """Grouped bars: EPDMS and the nine components (x) of every agent (bars)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = ["EPDMS", *COMPONENTS]
    fig, ax = plt.subplots(figsize=(13, 4.2))
    width = 0.8 / len(AGENTS)
    x = np.arange(len(metrics))
    for j, agent in enumerate(AGENTS):
        t = summary["agents"][agent]
        v = [t["EPDMS"], *(t["components"][c] for c in COMPONENTS)]
        bars = ax.bar(x + (j - (len(AGENTS) - 1) / 2) * width, v, width, label=LABELS[agent])
        ax.bar_label(bars, labels=[f"{v[0]:.3f}"] + [""] * len(COMPONENTS), fontsize=7, rotation=90, padding=2)
    ax.set_xticks(x, metrics)
    ax.set(ylim=(0, 1.15), ylabel="mean over scenes", title=f"open loop: selection from the same candidates, "
           f"{summary['scenes']} scenes (expert components: nearest candidate)")
    ax.legend(ncol=len(AGENTS), fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _print_table(agents: dict) -> None:
    head = f"{'agent':12s} {'EPDMS':>7s} " + " ".join(f"{c:>6s}" for c in COMPONENTS) + f" {'gap':>7s}"
    print(head)
    print("-" * len(head))
    for agent in AGENTS:
        t = agents[agent]
        print(f"{LABELS[agent]:12s} {t['EPDMS']:7.4f} " + " ".join(f"{t['components'][c]:6.3f}" for c in COMPONENTS)
              + f" {t['oracle_gap']:7.4f}")


def print_paired(pairs: dict, by: str = "nofuture") -> None:
    print("\nPaired EPDMS differences of the selections, per scene, 95 % bootstrap over episodes"
          + (" (hard: chosen by NoFuture's own pick, which favours every other planner against NoFuture there)"
             if by == "nofuture" else f" (hard: chosen by {LABELS[by]}'s pick)"))
    names = [f"{a}-{b}" for a, b in PAIRS]
    print(f"{'cell':14s} {'scenes':>6s} " + " ".join(f"{n.replace('normal_only', 'normal'):>30s}" for n in names))
    for cell, t in pairs["cells"].items():
        vals = [t["pairs"][n] for n in names]
        print(f"{cell:14s} {t['scenes']:6d} " + " ".join(
            f"{v['difference']:+8.4f} [{v['ci_low']:+8.4f},{v['ci_high']:+8.4f}]" for v in vals))


def print_tables(summary: dict, expl: dict, failures: dict, hard: dict | None = None, margin: float = 0.1,
                 by: str = "nofuture") -> None:
    print(f"\nOpen loop: {summary['scenes']} scenes, every agent selects from the same candidates "
          "(filtered components; expert: own EPDMS, components of the nearest candidate; gap: oracle - agent)")
    _print_table(summary["agents"])
    if hard is not None:
        if hard["scenes"]:
            print(f"\nHard split: {hard['scenes']} of {summary['scenes']} scenes, {LABELS[by]}'s pick >= {margin:g} "
                  "below the oracle")
            _print_table(hard["agents"])
        else:
            print(f"\nHard split: no scene with {LABELS[by]}'s pick >= {margin:g} below the oracle")
        print("\nNoFuture-to-oracle gap per scenario (all scenes; hard: share of the scenario's scenes)")
        print(f"{'scenario':14s} {'scenes':>6s} {'NoFuture':>8s} {'oracle':>7s} {'gap':>7s} {'hard':>6s}")
        for name, t in summary["by_scenario"].items():
            n, n_hard = t["nofuture"]["scenes"], hard["by_scenario"].get(name, {}).get("nofuture", {}).get("scenes", 0)
            print(f"{name:14s} {n:6d} {t['nofuture']['EPDMS']:8.4f} {t['oracle']['EPDMS']:7.4f} "
                  f"{t['nofuture']['oracle_gap']:7.4f} {100 * n_hard / n:5.1f}%")
    mse = summary["world_model_mse"]
    print(f"\nworld-model MSE under the expert trajectory: Normal {mse['normal']:.5f}, EditWM {mse['editwm']:.5f}; "
          f"EditWM lower in {100 * expl['editwm_lowers_mse_share']:.1f} % of scenes")
    print("\nEditWM's selection vs Normal-only's (true EPDMS), share of the row [95 % bootstrap CI]")
    print(f"{'':22s} {'scenes':>6s} " + " ".join(f"{o:>26s}" for o in OUTCOMES))
    for name, label in (("lowers_mse", "EditWM lowers MSE"), ("rest", "rest")):
        cell = expl["rows"][name]
        cells = []
        for o in OUTCOMES:
            s = cell["shares"][o]
            cells.append(f"{cell['counts'][o]:5d} {100 * s['share']:5.1f}% [{100 * s['ci_low']:5.1f},"
                         f"{100 * s['ci_high']:5.1f}]" if cell["scenes"] else f"{0:5d} {'-':>20s}")
        print(f"{label:22s} {cell['scenes']:>6d} " + " ".join(f"{c:>26s}" for c in cells))
    d = expl["better_share_difference"]
    print(f"'better' share, lowers MSE - rest: {100 * d['difference']:+.1f} pp "
          f"[{100 * d['ci_low']:+.1f}, {100 * d['ci_high']:+.1f}]")
    if failures["failed_batches"]:
        print(f"\n{failures['failed_batches']} of {failures['batches']} batches FAILED ({failures['failed_scenes']} "
              f"of {failures['scenes']} scenes, left out of every number above):")
        for f in failures["errors"][:10]:
            print(f"  batch {f['batch']} (scenes {f['first_scene']}..{f['last_scene']}): {f['error']}")


DERIVED = ("summary", "hard_split", "summary_hard", "exploratory", "paired")  # what open_loop.json derives from rows


def earlier_run(out: Path) -> tuple[list[dict], dict]:
    """The rows and report of the run that wrote ``out`` (for --from-scenes)."""
    paths = out / "scenes.json", out / "open_loop.json"
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise SystemExit(f"--from-scenes re-derives the tables of an earlier run in --out, but {' and '.join(missing)} "
                         f"{'does' if len(missing) == 1 else 'do'} not exist: run benchmarks.open_loop without "
                         "--from-scenes first")
    try:
        rows, earlier = (json.loads(p.read_text()) for p in paths)
    except json.JSONDecodeError as e:
        raise SystemExit(f"--from-scenes: {out} holds an unreadable scenes.json / open_loop.json ({e})") from e
    if not isinstance(rows, list) or "failures" not in earlier:
        raise SystemExit(f"--from-scenes: {out} does not hold benchmarks.open_loop outputs")
    lacking = sorted({a for r in rows for a in AGENTS if a not in r.get("agents", {})})
    if lacking:
        raise SystemExit(f"--from-scenes: {out / 'scenes.json'} has no rows for {', '.join(lacking)} (written by an "
                         "older benchmarks.open_loop): rerun it without --from-scenes")
    return rows, earlier


def report(args, rows: list[dict], failures: dict, base: dict) -> dict:
    """Every table from the scene rows: printed, and open_loop.json (+ open_loop.png) written to --out."""
    summary = summarise(rows)
    hard = hard_split(rows, args.hard_margin, args.hard_by)
    summary_hard = summarise(hard)
    expl = exploratory(rows, args.bootstrap, args.seed)
    pairs = paired(rows, hard, args.bootstrap, args.seed)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = {**base, "summary": summary,
              "hard_split": {"margin": args.hard_margin, "by": args.hard_by,
                             "rule": f"oracle EPDMS - {args.hard_by} EPDMS >= margin",
                             "indices": [r["index"] for r in hard]},
              "summary_hard": summary_hard, "exploratory": expl, "paired": pairs}
    if rows:
        plot(summary, out_dir / "open_loop.png")
        print_tables(summary, expl, failures, summary_hard, args.hard_margin, args.hard_by)
        print_paired(pairs, args.hard_by)
    write_json(out_dir / "open_loop.json", report, indent=1)
    print(f"\nwrote {out_dir / 'open_loop.json'}, {out_dir / 'scenes.json'}"
          + (f", {out_dir / 'open_loop.png'}" if rows else ""))
    f = failures
    if not rows or f["failed_scenes"] > args.max_failure_rate * f["scenes"]:
        raise SystemExit(f"{f['failed_batches']} of {f['batches']} batches failed ({f['failed_scenes']} / {f['scenes']} "
                         f"scenes), more than --max-failure-rate {args.max_failure_rate:.0%}")
    return report
