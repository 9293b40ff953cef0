"""The ablation's outputs (benchmarks.ablation): the design text, the result record written to ablation.json,
the figure and the printed tables."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from benchmarks.ablation.plan import LABELS, TEST_SUBSET_SEED, budget, fingerprint, lr_name
from benchmarks.ablation.runs import Trainings
from benchmarks.ablation.summary import BOOTSTRAP_SEED, LEVEL, common_scenes
from editwm_env.metrics import COMPONENTS

__all__ = ["DESIGN", "build_result", "plot", "print_report"]

DESIGN = {
    "lr_choice": "per variant: one training per lr with the lr seed; the lr whose best checkpoint has the highest "
                 "validation selected EPDMS (ties: lower validation loss, then the first listed). NoFuture first: "
                 "stage-4 variants adapt the NoFuture checkpoint of the same seed at NoFuture's chosen lr",
    "seeds": "every variant trained on every training seed with its chosen lr (the lr-search run is reused for "
             "the lr seed); Normal-only and EditWM of seed s share the NoFuture start, subset and schedule",
    "test": "open loop on the same test scenes for every run; the world model runs once per batch "
            "(benchmarks.open_loop.evaluate_batch: Z^N and Z^E), every run's scorer selects from the same candidates",
    "ci_hierarchical": "two-level percentile bootstrap of the (seed x scene) matrix: training seeds resampled with "
                       "replacement and, within, test scenes resampled with replacement (one scene resample shared "
                       "by the drawn seeds: the seeds score the same scenes); pairs resample seed s of both "
                       "variants together",
    "ci_scenes_only": "naive: bootstrap over test scenes of the seed-averaged values, the seeds held fixed",
    "ci_seed_t": "mean of the per-seed means +- t(0.975, S-1) std / sqrt(S), the test scenes held fixed",
    "level": LEVEL,
}


def _references(references: dict, results: dict) -> dict:
    """Mean oracle / pool / expert EPDMS and world-model MSEs over the scenes every evaluated run scored."""
    common = set(common_scenes(results))
    if not references.get("scenes") or not common:
        return {}
    sel = [i for i, sc in enumerate(references["scenes"]) if sc in common]
    out = {k: float(np.mean([references[k][i] for i in sel])) for k in
           ("oracle_EPDMS", "pool_mean_EPDMS", "expert_EPDMS", "mse_normal", "mse_editwm")}
    out["scenes"] = len(sel)
    return out


def build_result(args, book: Trainings, results: dict, references: dict, report: dict) -> dict:
    """Everything ablation.json holds: provenance, design, budgets, the lr search, every run, the test setup,
    references, the report, failures and notes, and whether the ablation is complete."""
    from editwm_env.provenance import provenance

    def val(r, key):
        return r.val[key] if r.val else None

    table = {v: [{"lr": lr_name(r.lr), "status": r.status, "selected_epdms": val(r, "selected_epdms"),
                  "loss": val(r, "loss"), "oracle_epdms": val(r, "oracle_epdms"), "mean_epdms": val(r, "mean_epdms"),
                  "scenes": val(r, "scenes"), "epoch": val(r, "epoch"), "checkpoint": r.checkpoint}
                 for r in book.search[v]] for v in book.variants}
    per_run = {v: {str(seed): {"scenes": len(results[(v, seed)]["scenes"]), "cached": results[(v, seed)]["cached"],
                               "dir": book.finals[v][seed].dir}
                   for seed in book.seeds if (v, seed) in results} for v in book.variants}
    return {
        **provenance(config={"args": dataclasses.asdict(args)},
                     seeds={"training": book.seeds, "lr_seed": args.lr_seed, "bootstrap_seed": BOOTSTRAP_SEED,
                            "test_subset_seed": TEST_SUBSET_SEED}),
        "design": DESIGN, "split": args.split, "variants": book.variants,
        "labels": {v: LABELS[v] for v in book.variants},
        "budgets": {"nofuture": budget(args, "nofuture"), "stage4": budget(args, "normal"),
                    "batch_size": args.batch_size, "max_batches": args.max_batches},
        "lr_search": {"seed": args.lr_seed, "lrs": [lr_name(x) for x in book.lrs], "criterion": DESIGN["lr_choice"],
                      "table": table,
                      "chosen": {v: lr_name(c) if c is not None else None for v, c in book.chosen.items()}},
        "runs": [r.to_json() for r in book.runs],
        "test": {"world_model": args.world_model, "world_model_sha256": fingerprint(Path(args.world_model)),
                 "scenes_used": report["scenes"], "per_run": per_run,
                 "per_scene": f"<run dir>/test_{args.split}.json (selected index, EPDMS, predicted score, components)"},
        "references": _references(references, results),
        "report": report,
        "bootstrap": {"resamples": args.bootstrap, "level": LEVEL, "seed": BOOTSTRAP_SEED},
        "failures": book.failures, "notes": book.notes,
        "complete": not book.failures and all(r.ok for r in book.runs) and all(r.complete for r in book.runs),
    }


def plot(report: dict, path: Path, title: str) -> Path | None:
    """Left: per variant, the per-seed test EPDMS (points) and the mean with its hierarchical 95 % CI. Right: the
    paired differences, per-seed points, the mean with the hierarchical (thick) and scene-only (thin) CIs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants = [v for v, e in report["variants"].items() if e.get("seeds")]
    pairs = [k for k, e in report["differences"].items() if e.get("seeds")]
    if not variants:
        return None
    fig, (ax_v, ax_d) = plt.subplots(1, 2, figsize=(11, 4.2))
    for x, v in enumerate(variants):
        e = report["variants"][v]
        pts = [e["per_seed"][str(s)]["EPDMS"] for s in e["seeds"]]
        ax_v.scatter(x + np.linspace(-0.12, 0.12, len(pts)), pts, s=22, color="0.45", zorder=3,
                     label="per seed" if x == 0 else None)
        lo, hi = e["ci_hierarchical"]
        ax_v.errorbar(x + 0.25, e["EPDMS"], yerr=[[e["EPDMS"] - lo], [hi - e["EPDMS"]]], fmt="o", color="C0",
                      capsize=4, lw=2, label="mean, 95 % CI (seeds x scenes)" if x == 0 else None)
        lo, hi = e["ci_scenes_only"]
        ax_v.errorbar(x + 0.35, e["EPDMS"], yerr=[[e["EPDMS"] - lo], [hi - e["EPDMS"]]], fmt=".", color="C1",
                      capsize=3, lw=1, label="95 % CI (scenes only)" if x == 0 else None)
    ax_v.set_xticks(range(len(variants)), [f"{LABELS[v]}\nlr {report['variants'][v]['lr']}" for v in variants])
    ax_v.set(ylabel="test selected EPDMS", title=title)
    ax_v.legend(fontsize=7)
    for x, k in enumerate(pairs):
        e = report["differences"][k]
        pts = list(e["per_seed"].values())
        ax_d.scatter(x + np.linspace(-0.12, 0.12, len(pts)), pts, s=22, color="0.45", zorder=3,
                     label="per seed" if x == 0 else None)
        for off, name, style, lw, label in ((0.25, "ci_hierarchical", "o", 2, "95 % CI (seeds x scenes)"),
                                            (0.35, "ci_scenes_only", ".", 1, "95 % CI (scenes only)")):
            lo, hi = e[name]
            ax_d.errorbar(x + off, e["diff"], yerr=[[e["diff"] - lo], [hi - e["diff"]]], fmt=style, capsize=4, lw=lw,
                          color="C0" if name == "ci_hierarchical" else "C1", label=label if x == 0 else None)
    ax_d.axhline(0, color="k", lw=0.8)
    ax_d.set_xticks(range(len(pairs)), [report["differences"][k]["label"] for k in pairs])
    ax_d.set(ylabel="paired difference of test EPDMS", title="paired by seed and scene")
    if pairs:
        ax_d.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _f(x, w=7, p=4) -> str:
    return f"{x:{w}.{p}f}" if isinstance(x, (int, float)) and x is not None and math.isfinite(x) else f"{'-':>{w}s}"


def _ci(ci, signed=False) -> str:
    if ci is None or not all(isinstance(v, float) and math.isfinite(v) for v in ci):
        return f"{'-':>19s}"
    return f"[{ci[0]:+.4f}, {ci[1]:+.4f}]" if signed else f"[{ci[0]:.4f}, {ci[1]:.4f}]".rjust(19)


def print_report(result: dict) -> None:
    lr = result["lr_search"]
    print(f"\nLearning rate per variant: validation selected EPDMS (val loss) of the seed-{lr['seed']} runs; "
          "* = chosen (highest selected EPDMS)")
    print(f"{'variant':12s} " + " ".join(f"{'lr ' + k:>18s}" for k in lr["lrs"]))
    for v, rows in lr["table"].items():
        cells = []
        for row in rows:
            if row["selected_epdms"] is None:
                cells.append(f"{row['status']:>18s}")
            else:
                mark = "*" if row["lr"] == lr["chosen"].get(v) else " "
                cells.append(f"{row['selected_epdms']:.4f} ({row['loss']:.4f}){mark}".rjust(18))
        print(f"{LABELS[v]:12s} " + " ".join(cells))
    rep = result["report"]
    seeds = result["seeds"]["training"]
    print(f"\nTest ({result['split']}, {rep['scenes']} scenes, the same for every run): selected EPDMS per training "
          "seed, mean over seeds, across-seed std, 95 % CIs of the mean")
    head = (f"{'variant':12s} {'lr':>7s} " + " ".join(f"{'seed ' + str(s):>7s}" for s in seeds)
            + f" {'mean':>7s} {'std':>7s} {'CI seeds x scenes':>19s} {'CI scenes only':>19s}")
    print(head)
    print("-" * len(head))
    for v, e in rep["variants"].items():
        print(f"{LABELS[v]:12s} {e['lr'] or '-':>7s} "
              + " ".join(_f(e["per_seed"].get(str(s), {}).get("EPDMS")) for s in seeds)
              + f" {_f(e.get('EPDMS'))} {_f(e.get('std_over_seeds'))} {_ci(e.get('ci_hierarchical'))} "
              f"{_ci(e.get('ci_scenes_only'))}")
    print("\nComponents (mean over seeds +- across-seed std)")
    print(f"{'variant':12s} " + " ".join(f"{c:>13s}" for c in COMPONENTS))
    for v, e in rep["variants"].items():
        if e.get("components"):
            print(f"{LABELS[v]:12s} " + " ".join(
                f"{e['components'][c]:6.3f}+-{e['components_std_over_seeds'][c]:5.3f}"
                if math.isfinite(e["components_std_over_seeds"][c]) else f"{e['components'][c]:6.3f}{'':7s}"
                for c in COMPONENTS))
    r = result["references"]
    if r:
        print(f"references on these scenes: oracle {r['oracle_EPDMS']:.4f}, pool mean {r['pool_mean_EPDMS']:.4f}, "
              f"expert {r['expert_EPDMS']:.4f}")
    if rep["differences"]:
        print("\nPaired differences (seed s against seed s, same scenes): per seed, mean, std, 95 % CIs")
        head = (f"{'pair':22s} " + " ".join(f"{'seed ' + str(s):>8s}" for s in seeds)
                + f" {'mean':>8s} {'std':>7s} {'CI seeds x scenes':>19s} {'CI scenes only':>19s} {'t over seeds':>19s}"
                + f" {'widening':>8s}")
        print(head)
        print("-" * len(head))
        for e in rep["differences"].values():
            if not e["seeds"]:
                print(f"{e['label']:22s} no paired seeds")
                continue
            ratio = e["width_ratio_hierarchical_to_scenes"]
            print(f"{e['label']:22s} " + " ".join(
                f"{e['per_seed'][str(s)]:+8.4f}" if str(s) in e["per_seed"] else f"{'-':>8s}" for s in seeds)
                  + f" {e['diff']:+8.4f} {_f(e['std_over_seeds'])} {_ci(e['ci_hierarchical'], True)} "
                  f"{_ci(e['ci_scenes_only'], True)} {_ci(e['ci_seed_t'], True)} "
                  + (f"{ratio:7.2f}x" if ratio else f"{'-':>8s}"))
        print()
        for e in rep["differences"].values():
            if e.get("verdict"):
                print("* " + e["verdict"])
    for note in result["notes"]:
        print("NOTE: " + note)
    if result["failures"]:
        print(f"\n{len(result['failures'])} FAILURE(S) (recorded in ablation.json; the numbers above leave them out):")
        for f in result["failures"][:20]:
            seed = f["seed"] if f["seed"] is not None else "-"
            print(f"  {f['phase']:8s} {f.get('status', 'failed'):7s} {f['variant'] or '-':8s} lr {f['lr'] or '-':>7s} "
                  f"seed {seed}: {f['error'][:300]}")
