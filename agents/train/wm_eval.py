"""World-model evaluation under the expert trajectory: the paper's Table 3 and Figure 3.

    python -m agents.train.wm_eval --data data/default --features checkpoints/default/encoder/features \
        --checkpoint checkpoints/default/world_model --splits val,test --out runs/wm_eval

For every split: future-feature MSE and cosine of copy-current-frame (Z^N = Z_t), Normal (Z^N) and EditWM (Z^E) against
the encoder's features of the real frame 4 s later; the per-scene relative MSE reduction of EditWM over Normal (its
histogram and the share of scenes improved); five equal groups (quintiles) of scenes by Normal's MSE with each
group's mean MSE and relative reduction; per-camera MSE and reduction (tokens 16c .. 16c+15 are camera c). Writes
``wm_eval.json`` (every number) and ``figure3_<split>.png``, and prints the tables with the targets (on the last
split, normally test): EditWM MSE <= 0.9465 x Normal's, >= 83.5 % of scenes improved, Normal below copy.
``--bf16`` also measures how much bfloat16 autocast changes the MSE (allowed where < 1 %). ``--counterfactuals C``
reports every split a second time on the futures of plans that did not execute (``<split>_counterfactual``).
``--alphas 0.1,0.2,...`` evaluates EditWM at other correction strengths too (Z^N + alpha g dZ from the same gate and
jump): per split the MSE ratio and the share of improved scenes at each alpha, the trade-off between the two targets
(a small alpha improves scenes more consistently but by less), printed and plotted as ``alpha_tradeoff_<split>.png``;
with two or more splits, the alpha with the most improved scenes among those meeting the MSE target on the first
split (validation) is reported on the last (test) and on its counterfactual futures.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from agents.cli import dataclass_cli, parse_list, run_cli
from agents.train.world_model import STAGE_FILES, batches, n_batches
from agents.editwm.world_model import WorldModel, feature_errors, load_world_model

__all__ = ["Args", "scene_errors", "summarise", "evaluate", "main", "CAMERAS", "TARGETS"]

CAMERAS = ("front", "left", "right", "rear")
TARGETS = {"mse_ratio": 0.9465, "improved_share": 0.835, "bf16_change": 0.01}  # paper: -5.35 % MSE, 83.54 %


@dataclass
class Args:
    """Evaluate a trained world model (Table 3 / Figure 3 of the paper)."""

    data: str = "data/default"
    """Collection directory (agents.data.collect)."""
    features: str = "checkpoints/default/encoder/features"
    """Encoder feature directory."""
    verify: bool = True
    """Check every data shard's SHA-256 against the collection's manifest first (--no-verify skips it)."""
    checkpoint: str = "checkpoints/default/world_model"
    """editwm.safetensors (or its directory; a normal.safetensors evaluates copy vs Normal only)."""
    splits: str = "val,test"
    """Comma-separated splits; the targets are checked on the last."""
    out: str = "runs/wm_eval"
    """Output directory (wm_eval.json, figure3_<split>.png)."""
    batch_size: int = 64
    device: str = "cpu"
    bf16: bool = False
    """Also run Normal and EditWM under bfloat16 autocast and report the MSE change."""
    max_batches: int = 0
    """Cap on batches per split (0: all)."""
    num_workers: int = 0
    seed: int = 0
    alphas: str = ""
    """Comma-separated correction strengths to evaluate EditWM at besides the saved one (e.g. 0.1,0.2,...,1.5): each
    alpha's MSE ratio and share of improved scenes per split, and their plot (empty: none)."""
    counterfactuals: int = 0
    """Also evaluate on up to this many counterfactual futures per scene (agents.data.collect --counterfactuals):
    every split is reported twice, on its realised futures ('<split>') and on its counterfactual ones
    ('<split>_counterfactual', the plans that did not execute, rendered from the reactive forecast)."""


def _errors(pred: torch.Tensor, target: torch.Tensor) -> dict[str, np.ndarray]:
    """Per scene: mse (B,), cos (B,), cam (B, 4) for (B, N, d) tokens."""
    se, cos = feature_errors(pred.float(), target)  # (B, N) each
    return {"mse": se.mean(-1).numpy(), "cos": cos.mean(-1).numpy(),
            "cam": se.unflatten(-1, (len(CAMERAS), -1)).mean(-1).numpy()}


@torch.no_grad()
def scene_errors(model: WorldModel, ds, args: Args, corrected: bool = True,
                 rows: str = "expert") -> dict[str, np.ndarray]:
    """Per-scene errors of copy / normal / editwm (and *_bf16 with ``args.bf16``): '<model>.mse' (S,),
    '<model>.cos' (S,), '<model>.cam' (S, 4); with ``rows='counterfactual'`` one per counterfactual future."""
    out: dict[str, list] = {}
    alpha = model.alpha.item()
    sweep = sweep_alphas(args) if corrected else []
    for z_hist, ego, expert, z_plus in tqdm(batches(ds, args, shuffle=False, rows=rows), total=n_batches(ds, args),
                                            desc="wm_eval", leave=False):
        if not len(z_hist):  # no counterfactual future in this batch
            continue
        preds = {"copy": z_hist[:, -1]}
        for tag, bf16 in [("", False)] + ([("_bf16", True)] if args.bf16 else []):
            with torch.autocast("cpu" if args.device == "cpu" else "cuda", torch.bfloat16, enabled=bf16):
                z_N, s_M = model.normal.rollout(z_hist, ego, expert)
                preds["normal" + tag] = z_N[:, 0]
                if corrected:
                    z_E, g, dZ = model.correction.correct(z_hist, ego, expert, z_N, s_M, alpha)
                    preds["editwm" + tag] = z_E[:, 0]
                    for a in sweep if not bf16 else ():  # Z^N + alpha g dZ, as the correction adds it
                        preds[f"alpha={a!r}"] = (z_N + a * g[..., None] * dZ)[:, 0]
        for name, pred in preds.items():
            for k, v in _errors(pred.cpu(), z_plus.cpu()).items():
                out.setdefault(f"{name}.{k}", []).append(v)
    return {k: np.concatenate(v) for k, v in out.items()}


def sweep_alphas(args: Args) -> list[float]:
    """The alphas of ``--alphas``, checked (finite, >= 0)."""
    alphas = parse_list(args.alphas, "--alphas", float, distinct=True) if args.alphas else []
    bad = [a for a in alphas if not np.isfinite(a) or a < 0]
    if bad:
        raise SystemExit(f"--alphas wants finite correction strengths >= 0, got {', '.join(map(str, bad))}")
    return alphas


def alpha_rows(err: dict[str, np.ndarray]) -> list[dict]:
    """Per swept alpha (``alpha=<a>.mse`` in ``err``): MSE ratio to Normal, share of scenes improved, and whether
    both targets are met."""
    mse_N = err["normal.mse"]
    rows = []
    for key in (k for k in err if k.startswith("alpha=") and k.endswith(".mse")):
        mse = err[key]  # the ratio of the means as summarise takes it (float32 means, divided in float64)
        ratio, share = float(mse.mean()) / float(mse_N.mean()), float((mse < mse_N).mean())
        rows.append({"alpha": float(key[len("alpha="):-len(".mse")]), "mse_ratio": ratio, "improved_share": share,
                     "meets_both": ratio <= TARGETS["mse_ratio"] and share >= TARGETS["improved_share"]})
    return sorted(rows, key=lambda r: r["alpha"])


def choose_alpha(rows: list[dict]) -> dict | None:
    """The swept alpha with the most improved scenes among those meeting the MSE target (ties: the lower MSE ratio),
    None where none meets it: the rule ``--alphas`` applies on the first split (validation) to report the choice on
    the last (test)."""
    ok = [r for r in rows if r["mse_ratio"] <= TARGETS["mse_ratio"]]
    return max(ok, key=lambda r: (r["improved_share"], -r["mse_ratio"])) if ok else None


def plot_alphas(rows: list[dict], saved: tuple[float, float, float], split: str, path: Path) -> None:
    """The alpha sweep of one split: share of scenes improved against the MSE ratio, with the targets' corner."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    x, y = [r["mse_ratio"] for r in rows], [100 * r["improved_share"] for r in rows]
    ax.plot(x, y, "o-", color="tab:blue", label="EditWM at alpha")
    for r, xi, yi in zip(rows, x, y):
        ax.annotate(f"{r['alpha']:g}", (xi, yi), textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.plot(saved[1], 100 * saved[2], "*", ms=14, color="tab:red", label=f"saved alpha = {saved[0]:g}")
    ax.axvline(TARGETS["mse_ratio"], color="k", ls="--", lw=1)
    ax.axhline(100 * TARGETS["improved_share"], color="k", ls="--", lw=1)
    ax.fill_between([min(x + [saved[1]]) - 0.005, TARGETS["mse_ratio"]], 100 * TARGETS["improved_share"],
                    max(y + [100 * saved[2], 100 * TARGETS["improved_share"]]) + 1, color="tab:green", alpha=0.12,
                    label="both targets")
    ax.set(xlabel="EditWM MSE / Normal MSE", ylabel="scenes improved [%]",
           title=f"{split}: correction strength trade-off")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def summarise(err: dict[str, np.ndarray]) -> dict:
    """Every reported number of one split from :func:`scene_errors`'s arrays."""
    names = [m for m in ("copy", "normal", "editwm", "normal_bf16", "editwm_bf16") if f"{m}.mse" in err]
    s: dict = {"scenes": int(len(err["copy.mse"]))}
    for m in names:
        s[m] = {"mse": float(err[f"{m}.mse"].mean()), "cos": float(err[f"{m}.cos"].mean()),
                "camera_mse": dict(zip(CAMERAS, map(float, err[f"{m}.cam"].mean(0))))}
    s["normal_vs_copy_ratio"] = s["normal"]["mse"] / s["copy"]["mse"]
    for m in ("normal", "editwm"):
        if f"{m}_bf16" in s:
            s[f"{m}_bf16"]["relative_change"] = s[f"{m}_bf16"]["mse"] / s[m]["mse"] - 1.0
    if "editwm" not in s:
        return s
    mse_N, mse_E = err["normal.mse"], err["editwm.mse"]
    per_scene = 1.0 - mse_E / mse_N  # (S,) relative reduction of each scene
    counts, edges = np.histogram(100 * per_scene, bins=40)
    s["mse_ratio"] = s["editwm"]["mse"] / s["normal"]["mse"]
    s["reduction"] = 1.0 - s["mse_ratio"]
    s["cos_gain"] = s["editwm"]["cos"] - s["normal"]["cos"]
    s["improved_share"] = float((mse_E < mse_N).mean())
    s["per_scene_reduction"] = {"mean": float(per_scene.mean()), "median": float(np.median(per_scene)),
                                "hist_percent": {"edges": edges.tolist(), "counts": counts.tolist()}}
    order = np.argsort(mse_N, kind="stable")
    s["quintiles"] = [{"group": q + 1, "scenes": int(len(g)), "normal_mse_range": [float(mse_N[g].min()),
                       float(mse_N[g].max())], "normal_mse": float(mse_N[g].mean()), "editwm_mse":
                       float(mse_E[g].mean()), "reduction": float(1 - mse_E[g].mean() / mse_N[g].mean())}
                      for q, g in enumerate(np.array_split(order, 5))]
    cam_N, cam_E = s["normal"]["camera_mse"], s["editwm"]["camera_mse"]
    s["cameras"] = [{"camera": c, "normal_mse": cam_N[c], "editwm_mse": cam_E[c], "reduction": 1 - cam_E[c] / cam_N[c]}
                    for c in CAMERAS]
    if any(k.startswith("alpha=") for k in err):
        s["alpha_sweep"] = alpha_rows(err)
    return s


def plot_split(s: dict, err: dict[str, np.ndarray], split: str, path: Path) -> None:
    """Figure 3 of one split: per-scene reduction histogram, quintiles, per-camera MSE."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b, c) = plt.subplots(1, 3, figsize=(15, 4))
    red = 100 * (1 - err["editwm.mse"] / err["normal.mse"])
    a.hist(red, bins=40, color="tab:blue")
    a.axvline(0, color="k", lw=1)
    a.set(xlabel="MSE reduction of EditWM over Normal per scene [%]", ylabel="scenes",
          title=f"{split}: {100 * s['improved_share']:.1f} % of {s['scenes']} scenes improved")
    w = 0.38
    for ax, rows, labels, title in ((b, s["quintiles"], [f"Q{r['group']}" for r in s["quintiles"]],
                                     "quintiles of Normal's MSE"),
                                    (c, s["cameras"], list(CAMERAS), "per camera")):
        x = np.arange(len(rows))
        ax.bar(x - w / 2, [r["normal_mse"] for r in rows], w, label="Normal")
        ax.bar(x + w / 2, [r["editwm_mse"] for r in rows], w, label="EditWM")
        for i, r in enumerate(rows):
            ax.annotate(f"{100 * r['reduction']:+.1f}%", (x[i], max(r["normal_mse"], r["editwm_mse"])),
                        ha="center", va="bottom", fontsize=8)
        ax.set_xticks(x, labels)
        ax.set(ylabel="future-feature MSE", title=f"{split}: {title}")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def target_rows(s: dict) -> list[tuple[str, str, str, bool, str]]:
    """(what, value, goal, passed, margin) on one split's summary."""
    rows = [("Normal MSE / copy MSE", f"{s['normal_vs_copy_ratio']:.4f}", "< 1", s["normal_vs_copy_ratio"] < 1,
             f"{s['normal_vs_copy_ratio'] - 1:+.4f}")]
    if "mse_ratio" in s:
        r, share = s["mse_ratio"], s["improved_share"]
        rows += [("EditWM MSE / Normal MSE", f"{r:.4f}", f"<= {TARGETS['mse_ratio']}", r <= TARGETS["mse_ratio"],
                  f"{r - TARGETS['mse_ratio']:+.4f}"),
                 ("scenes improved", f"{100 * share:.2f} %", f">= {100 * TARGETS['improved_share']:.1f} %",
                  share >= TARGETS["improved_share"], f"{100 * (share - TARGETS['improved_share']):+.2f} pp")]
    for m in ("normal", "editwm"):
        if f"{m}_bf16" in s:
            ch = s[f"{m}_bf16"]["relative_change"]
            rows.append((f"bf16 autocast MSE change, {m}", f"{100 * ch:+.3f} %", "|.| < 1 %",
                         abs(ch) < TARGETS["bf16_change"], f"{100 * (abs(ch) - TARGETS['bf16_change']):+.3f} pp"))
    return rows


def _target_check(s: dict) -> list[dict]:
    return [dict(zip(("what", "value", "goal", "passed", "margin"), r)) for r in target_rows(s)]


def print_tables(results: dict[str, dict], target_splits: list[str]) -> None:
    w = max(6, *map(len, results))
    print(f"\n{'split':{w}} {'model':8} {'MSE':>9} {'cosine':>8} " + " ".join(f"{c:>7}" for c in CAMERAS))
    for split, s in results.items():
        for m in ("copy", "normal", "editwm"):
            if m in s:
                cams = " ".join(f"{s[m]['camera_mse'][c]:7.4f}" for c in CAMERAS)
                print(f"{split:{w}} {m:8} {s[m]['mse']:9.5f} {s[m]['cos']:8.5f} {cams}")
        for q in s.get("quintiles", []):
            print(f"{split:{w}} Q{q['group']}  Normal {q['normal_mse']:.5f}  EditWM {q['editwm_mse']:.5f}  "
                  f"reduction {100 * q['reduction']:+.2f} %")
    for split, s in results.items():
        if s.get("alpha_sweep"):
            print(f"\n{split}: EditWM at other correction strengths (saved alpha: MSE ratio {s['mse_ratio']:.4f}, "
                  f"{100 * s['improved_share']:.1f} % improved)")
            print(f"{'alpha':>7} {'MSE ratio':>10} {'improved':>9}  both targets")
            for r in s["alpha_sweep"]:
                print(f"{r['alpha']:7g} {r['mse_ratio']:10.4f} {100 * r['improved_share']:8.1f}%  "
                      f"{'yes' if r['meets_both'] else 'no'}")
    for target_split in target_splits:
        s = results[target_split]
        print(f"\ntargets on {target_split} ({s['scenes']} scenes)")
        print(f"{'':32} {'value':>12} {'goal':>12}  status  margin")
        for what, value, goal, ok, margin in target_rows(s):
            print(f"{what:32} {value:>12} {goal:>12}  {'PASS' if ok else 'MISS':6}  {margin}")


def evaluate(model: WorldModel, datasets: dict, args: Args, corrected: bool = True) -> dict[str, dict]:
    """Summaries by split (and the figures, when ``args.out`` is set)."""
    model.eval()
    results = {}
    for split, ds in datasets.items():
        for rows, name in [("expert", split)] + ([("counterfactual", f"{split}_counterfactual")]
                                                  if args.counterfactuals else []):
            err = scene_errors(model, ds, args, corrected, rows)
            if not len(err):  # main checks the shards first; a dataset built by hand may still have none
                raise ValueError(f"the {split} split has no {rows} futures to evaluate")
            results[name] = summarise(err)
            if args.out and corrected:
                Path(args.out).mkdir(parents=True, exist_ok=True)
                plot_split(results[name], err, name, Path(args.out) / f"figure3_{name}.png")
                if "alpha_sweep" in results[name]:
                    s = results[name]
                    plot_alphas(s["alpha_sweep"], (model.alpha.item(), s["mse_ratio"], s["improved_share"]), name,
                                Path(args.out) / f"alpha_tradeoff_{name}.png")
    return results


def alpha_choice(results: dict[str, dict], chosen_on: str, evaluated_on: list[str]) -> dict:
    """:func:`choose_alpha` on split ``chosen_on``, and that alpha's figures on each of ``evaluated_on`` (the last
    split, and its counterfactual futures where evaluated; printed)."""
    pick = choose_alpha(results[chosen_on]["alpha_sweep"])
    if pick is None:
        print(f"\nno swept alpha meets the MSE target on {chosen_on}: none chosen")
        return {"chosen_on": chosen_on, "alpha": None}
    print(f"\nalpha chosen on {chosen_on} (the most improved scenes among the alphas meeting MSE ratio <= "
          f"{TARGETS['mse_ratio']}): {pick['alpha']:g} ({pick['mse_ratio']:.4f}, {100 * pick['improved_share']:.1f} %)")
    out = {"chosen_on": chosen_on, "alpha": pick["alpha"], "evaluated": {}}
    for name in evaluated_on:
        there = next(r for r in results[name]["alpha_sweep"] if r["alpha"] == pick["alpha"])
        print(f"  on {name}: MSE ratio {there['mse_ratio']:.4f}, {100 * there['improved_share']:.1f} % improved, "
              f"both targets {'met' if there['meets_both'] else 'not met'}")
        out["evaluated"][name] = {k: there[k] for k in ("mse_ratio", "improved_share", "meets_both")}
    return out


def parse_args(argv=None) -> Args:
    return dataclass_cli(Args, argv, __doc__)


def main(argv=None) -> dict:
    args = parse_args(argv)
    sweep_alphas(args)  # a bad --alphas fails before any work
    torch.manual_seed(args.seed)
    path = Path(args.checkpoint)
    if path.is_dir():
        path = path / STAGE_FILES["editwm"]
    model, config, _ = load_world_model(path, args.device)
    corrected = config.get("stage") == "editwm"
    from agents.train.common import open_feature_datasets

    splits = parse_list(args.splits, "--splits")
    datasets = open_feature_datasets(args, splits)  # on-policy rounds after the base join the fit split only
    if args.counterfactuals:
        from agents.data.dataset import stored_counterfactuals

        for split, ds in datasets.items():
            if not stored_counterfactuals(ds):
                raise SystemExit(f"--counterfactuals {args.counterfactuals}: the {split} split of {args.data} has no "
                                 "counterfactual futures (collect it with agents.data.collect --counterfactuals C)")
    results = evaluate(model, datasets, args, corrected)
    targets = [name for name in (splits[-1], f"{splits[-1]}_counterfactual") if name in results]
    print_tables(results, targets)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = {"checkpoint": str(path), "stage": config.get("stage"), "alpha": model.alpha.item(),
              "targets": TARGETS, "args": dataclasses.asdict(args), "splits": results,
              "target_check": {"split": splits[-1], "rows": _target_check(results[splits[-1]])}}
    if len(targets) > 1:
        report["target_check_counterfactual"] = {"split": targets[1], "rows": _target_check(results[targets[1]])}
    if args.alphas and len(splits) > 1 and "alpha_sweep" in results[splits[0]]:
        report["alpha_choice"] = alpha_choice(results, splits[0], targets)
    from editwm_env.io import write_json
    from editwm_env.provenance import provenance

    report["provenance"] = provenance(config={"args": dataclasses.asdict(args), "model": config},
                                      seeds={"splits": splits})
    write_json(out / "wm_eval.json", report, indent=2, default=str)
    print(f"wrote {out / 'wm_eval.json'}")
    return report


if __name__ == "__main__":
    run_cli(main)
