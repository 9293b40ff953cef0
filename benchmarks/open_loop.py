"""Open-loop evaluation on held-out scenes: the paper's Table 2.

    python -m benchmarks.open_loop --data data/default --features checkpoints/default/encoder/features \
        --checkpoints checkpoints/default --split test --out runs/open_loop [--max-scenes 500] [--bf16]

Every agent selects one plan from the same 96 candidates of each recorded scene; the row of an agent is the mean over
scenes of the selected candidate's nine components (after the human filter: NC DAC DDC TL EP TTC LK HC EC) and its
EPDMS. Agents:

* ``nofuture``, ``normal_only``, ``editwm``: the three planner variants (agents.editwm.planner), argmax of the predicted
  score. The world model runs once per batch: one Normal rollout gives Z^N and one correction of it gives Z^E for
  all K candidates *and* the expert trajectory (appended as candidate K + 1; candidates do not interact inside the
  world model), and the Normal-only / EditWM scorers read those futures (``futures=``).
* ``keep_lane`` (baseline): always the keep-lane, same-speed candidate (agents.KeepLaneAgent's pick).
* ``expert`` (reference): EPDMS is the expert plan's own ``expert_epdms``; the expert is not one of the candidates and
  the data hold no components for its plan, so its components are those of the candidate nearest to the expert's
  realised trajectory ``expert_future`` (mean x-y distance over the 8 poses, as agents.ExpertAgent picks in candidate
  mode); that candidate's EPDMS is reported too (``nearest_EPDMS``).
* ``oracle`` (reference): the candidate of highest true EPDMS, the ceiling of the pool.

Exploratory analysis: per scene, whether EditWM lowers the world model's error under the expert trajectory
(MSE of Z^E against the encoder's features of the real frame 4 s later, below that of Z^N), and whether EditWM's
selection has a higher true EPDMS than Normal-only's (better / tie (|difference| <= 1e-6) / worse). The 2 x 3 table
gives counts and each row's shares with 95 % percentile-bootstrap intervals (fixed seed), and the difference of the
"better" share between the two rows.

Hard split (NAVSIM's navhard in spirit): the scenes where the scene-only pick (``nofuture``) falls short of the
oracle's EPDMS by at least ``--hard-margin`` (0.1): where the current scene is not enough and a forecast of the
future has something to add (``--hard-by keep_lane`` chooses them by the fixed keep-lane candidate instead, a rule
that none of the compared planners takes part in). Table 2 is reported again on those scenes alone (``summary_hard``), and the
NoFuture-to-oracle gap is printed per scenario (on all scenes, with each scenario's hard share). Which scenes are
hard is fixed by the data and the NoFuture scorer (or the keep-lane candidate), so every row on it is compared on the
same scenes.

Paired differences: for EditWM - Normal-only, EditWM - NoFuture and Normal-only - NoFuture, the mean per-scene
EPDMS difference of their selections with a 95 % bootstrap interval that resamples whole episodes (the scenes of
one episode are correlated), on all scenes, on the hard split and per scenario (``paired`` in ``open_loop.json``).
Chosen by NoFuture's own pick, the hard split favours every other planner against NoFuture by construction
(selection, not foresight); the per-scenario cells over all scenes, and a split chosen by keep lane, carry no such
selection.
``--from-scenes`` re-derives every table from an earlier run's ``scenes.json`` without evaluating the models.

Failure accounting: a batch that raises, or yields a non-finite score / error / label, is counted and reported with
its scenes (they are left out of every mean, never silently dropped); if the share of failed scenes exceeds
``--max-failure-rate`` (default 0) the command writes its outputs and then exits with status 1.

Outputs in ``--out``: ``open_loop.json`` (every number printed, failures, provenance), ``scenes.json`` (one row per
scene: scenario, seed, step, the world-model errors and, per agent, the selected index, its EPDMS, predicted score
and raw and filtered components) and ``open_loop.png`` (EPDMS and components per agent).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import default_collate
from tqdm import tqdm

from agents.editwm import checkpoint
from agents.cli import dataclass_cli, run_cli
from agents.editwm.planner import Planner, autocast, scorer_path, world_model_path
from agents.editwm.scorer import Scorer, ScorerConfig
from agents.editwm.world_model import WorldModel, feature_errors, load_world_model
from agents.baselines import KEEP_LANE_SAME_SPEED
from agents.registry import variants
from benchmarks.stats import bootstrap_ci, bootstrap_means, cluster_bootstrap_ci
from editwm_env.io import write_json
from editwm_env.metrics import COMPONENTS

__all__ = ["Args", "AGENTS", "PLANNERS", "LABELS", "OUTCOMES", "open_dataset", "load_planners", "scene_subset",
           "nearest_candidate", "evaluate_batch", "batch_rows", "summarise", "hard_split", "exploratory", "paired",
           "plot", "main"]

PLANNERS = variants()  # agent name -> Planner variant, from the agent registry
AGENTS = (*PLANNERS, "keep_lane", "expert", "oracle")
LABELS = {"nofuture": "NoFuture", "normal_only": "Normal-only", "editwm": "EditWM", "keep_lane": "Keep lane",
          "expert": "Expert", "oracle": "Oracle"}
HARD_BY = ("nofuture", "keep_lane")  # whose pick defines the hard split: the scene-only planner, or a fixed baseline
OUTCOMES = ("better", "tie", "worse")  # EditWM's selection against Normal-only's, by true EPDMS
PAIRS = (("editwm", "normal_only"), ("editwm", "nofuture"), ("normal_only", "nofuture"))  # a - b, paired by scene
TIE_TOLERANCE = 1e-6
ITEM_KEYS = ("z_hist", "z_future", "ego", "expert_future", "candidates", "labels", "labels_raw", "epdms",
             "expert_epdms", "scenario", "seed", "step")


@dataclass
class Args:
    """Open-loop selection from the same candidates on held-out scenes (Table 2 of the paper)."""

    data: str = "data/default"
    """Collection directory (agents.data.collect)."""
    features: str = "checkpoints/default/encoder/features"
    """Encoder feature directory (agents.train.encoder --cache-only)."""
    checkpoints: str = "checkpoints/default"
    """Checkpoint root holding world_model/editwm.safetensors and scorer/{nofuture,normal,editwm}.safetensors."""
    split: str = "test"
    """Split to evaluate (held-out: test)."""
    max_scenes: int = 0
    """Cap on scenes (0: all); a cap takes a random subset (seeded by --seed), in dataset order."""
    batch_size: int = 32
    """Scenes per batch."""
    bf16: bool = False
    """Run the world model under bfloat16 autocast (the planners' setting)."""
    out: str = "runs/open_loop"
    """Output directory (open_loop.json, scenes.json, open_loop.png)."""
    hard_margin: float = 0.1
    """Hard split: the scenes where the --hard-by agent's pick falls short of the oracle's EPDMS by at least this."""
    hard_by: str = "nofuture"
    """Whose pick defines the hard split: nofuture (the scene-only planner, in the spirit of NAVSIM's navhard; it
    favours every other planner against NoFuture there) or keep_lane (the keep-lane, same-speed candidate: a fixed
    baseline, independent of the compared planners)."""
    max_failure_rate: float = 0.0
    """Exit with status 1 when a larger share of scenes was in failed batches (raised, or non-finite)."""
    bootstrap: int = 10_000
    """Bootstrap resamples of the exploratory table's and the paired differences' intervals."""
    from_scenes: bool = False
    """Evaluate nothing: re-derive every table from the scenes.json an earlier run wrote to --out (e.g. with
    another --hard-margin); that run's provenance, arguments and failures are kept in open_loop.json."""
    seed: int = 0
    """Seed of the --max-scenes subset and of the bootstrap."""
    threads: int = 0
    """torch intra-op threads (0: torch's default)."""
    progress: bool = True
    """Show a progress bar."""


def parse_args(argv=None) -> Args:
    return dataclass_cli(Args, argv, __doc__)


# ---------------------------------------------------------------------------------------------------- inputs
def open_dataset(args: Args):
    """The scenes to evaluate: a map-style dataset whose items hold :data:`ITEM_KEYS` (agents.data.dataset.SceneDataset
    of ``args.split`` with features). Tests replace this function to inject synthetic scenes."""
    from agents.data.dataset import SceneDataset

    return SceneDataset(args.data, args.split, features=args.features, load_images=False)


def load_planners(root: str | os.PathLike, bf16: bool = False) -> tuple[dict[str, Planner], WorldModel, dict]:
    """The three planners by agent name, sharing ONE world model loaded from ``<root>/world_model/editwm.safetensors``,
    and the checkpoints' configs ({path: config}) for the provenance."""
    wm_file = world_model_path(root)
    if not wm_file.is_file():
        raise SystemExit(f"{wm_file} not found: train the EditWM world model (python -m agents.train.world_model "
                         f"editwm --out {Path(root) / 'world_model'}) or point --checkpoints at a root that holds it")
    wm, wm_config, _ = load_world_model(wm_file)
    configs = {str(wm_file): wm_config}
    planners = {}
    for agent, variant in PLANNERS.items():
        path = scorer_path(root, variant)
        if not path.is_file():
            raise SystemExit(f"{path} not found: train it (python -m agents.train.scorer {variant} --out "
                             f"{Path(root) / 'scorer'}) or point --checkpoints at a root that holds scorer/")
        state, cfg = checkpoint.load(path)
        if "scorer" not in cfg:
            raise SystemExit(f"{path} is not a scorer checkpoint (its config has no 'scorer')")
        planners[agent] = Planner(Scorer.from_state(state, ScorerConfig(**cfg["scorer"])), variant,
                                  None if variant == "nofuture" else wm, bf16=bf16)
        configs[str(path)] = cfg
    return planners, wm.eval(), configs


def scene_subset(n: int, max_scenes: int, seed: int) -> np.ndarray:
    """Indices of the scenes to evaluate: all ``n``, or a seeded random ``max_scenes`` of them in dataset order."""
    if max_scenes <= 0 or max_scenes >= n:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=max_scenes, replace=False))


def nearest_candidate(candidates: torch.Tensor, plan: torch.Tensor) -> torch.Tensor:
    """Index (B,) of the candidate (B, K, 8, 3) nearest to ``plan`` (B, 8, 3): mean x-y distance over the poses."""
    return (candidates[..., :2] - plan[:, None, :, :2]).norm(dim=-1).mean(-1).argmin(-1)


# ---------------------------------------------------------------------------------------------------- one batch
@torch.no_grad()
def evaluate_batch(planners: dict[str, Planner], wm: WorldModel, batch: dict, bf16: bool = False
                   ) -> dict[str, np.ndarray]:
    """Selections and errors of one batch of B scenes (K candidates each).

    Returns numpy arrays: ``select.<agent>`` (B,) selected candidate of every agent of :data:`AGENTS`,
    ``scores.<planner>`` (B, K) predicted scores, ``mse_normal`` / ``mse_editwm`` (B,) world-model MSE under the
    expert trajectory. Raises ValueError where a score, an error or a label is not finite."""
    z_hist, ego, cands = batch["z_hist"].float(), batch["ego"].float(), batch["candidates"].float()
    expert, z_future = batch["expert_future"].float(), batch["z_future"].float()
    B, K = cands.shape[:2]
    traj = torch.cat([cands, expert[:, None]], dim=1)  # (B, K + 1, 8, 3): the expert last
    with autocast(bf16):
        z_N, s_M = wm.normal.rollout(z_hist, ego, traj)  # Z^N (B, K + 1, N, d)
        z_E = wm.correction.correct(z_hist, ego, traj, z_N, s_M, wm.alpha)[0]  # Z^E (B, K + 1, N, d)
    z_N, z_E = z_N.float(), z_E.float()
    out = {"mse_normal": feature_errors(z_N[:, K], z_future)[0].mean(-1).numpy(),  # (B,)
           "mse_editwm": feature_errors(z_E[:, K], z_future)[0].mean(-1).numpy()}
    futures = {"nofuture": None, "normal_only": z_N[:, :K], "editwm": z_E[:, :K]}
    for agent, planner in planners.items():
        scores = planner.score(z_hist, ego, cands, futures=futures[agent])["scores"].float()  # (B, K)
        out[f"scores.{agent}"] = scores.numpy()
        out[f"select.{agent}"] = scores.argmax(-1).numpy()
    out["select.keep_lane"] = np.full(B, KEEP_LANE_SAME_SPEED, dtype=np.int64)
    out["select.expert"] = nearest_candidate(cands, expert).numpy()
    out["select.oracle"] = batch["epdms"].argmax(-1).numpy()
    bad = [k for k, v in out.items() if k.startswith(("scores.", "mse_")) and not np.isfinite(v).all()]
    bad += [k for k in ("labels", "labels_raw", "epdms", "expert_epdms") if not torch.isfinite(batch[k]).all()]
    if bad:
        raise ValueError(f"non-finite {', '.join(bad)}")
    return out


def batch_rows(batch: dict, out: dict[str, np.ndarray], indices: np.ndarray, scenario_names=None) -> list[dict]:
    """One JSON-friendly row per scene of a batch (see the module docstring); ``scenario_names`` maps data labels
    to scenario names (a label it lacks is written as its number)."""
    rows = []
    for b, index in enumerate(indices):
        sid = int(batch["scenario"][b])
        name = scenario_names.get(sid, str(sid)) if scenario_names is not None else str(sid)
        mse_N, mse_E = float(out["mse_normal"][b]), float(out["mse_editwm"][b])
        row = {"index": int(index), "scenario": name, "scenario_id": sid, "seed": int(batch["seed"][b]),
               "step": int(batch["step"][b]), "mse_normal": mse_N, "mse_editwm": mse_E,
               "editwm_lowers_mse": bool(mse_E < mse_N), "agents": {}}
        for agent in AGENTS:
            k = int(out[f"select.{agent}"][b])
            epdms = float(batch["epdms"][b, k])
            entry = {"index": k, "EPDMS": epdms,
                     "predicted": float(out[f"scores.{agent}"][b, k]) if agent in PLANNERS else None,
                     "components": dict(zip(COMPONENTS, map(float, batch["labels"][b, k]))),
                     "components_raw": dict(zip(COMPONENTS, map(float, batch["labels_raw"][b, k])))}
            if agent == "expert":
                entry["EPDMS"], entry["nearest_EPDMS"] = float(batch["expert_epdms"][b]), epdms
            row["agents"][agent] = entry
        d = row["agents"]["editwm"]["EPDMS"] - row["agents"]["normal_only"]["EPDMS"]
        row["editwm_vs_normal"] = "tie" if abs(d) <= TIE_TOLERANCE else ("better" if d > 0 else "worse")
        rows.append(row)
    return rows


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


# ---------------------------------------------------------------------------------------------------- command
def main(argv=None) -> dict:
    args = parse_args(argv)
    if args.batch_size < 1:
        raise SystemExit("--batch-size must be >= 1")
    if not (math.isfinite(args.hard_margin) and args.hard_margin > 0.0):
        raise SystemExit(f"--hard-margin must be a finite EPDMS difference > 0, got {args.hard_margin}")
    if args.hard_by not in HARD_BY:
        raise SystemExit(f"--hard-by must be one of {', '.join(HARD_BY)}, got {args.hard_by!r}")
    if not 0.0 <= args.max_failure_rate <= 1.0:
        raise SystemExit(f"--max-failure-rate must be in [0, 1], got {args.max_failure_rate}")
    if args.from_scenes:
        rows, earlier = _earlier_run(Path(args.out))
        base = {k: v for k, v in earlier.items() if k not in DERIVED}
        base["rederived"] = {"hard_margin": args.hard_margin, "hard_by": args.hard_by, "bootstrap": args.bootstrap,
                             "seed": args.seed}
        return _report(args, rows, earlier["failures"], base)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    planners, wm, configs = load_planners(args.checkpoints, args.bf16)
    ds = open_dataset(args)
    indices = scene_subset(len(ds), args.max_scenes, args.seed)
    if not len(indices):
        raise SystemExit(f"no scenes in split {args.split!r} of {args.data}")
    from editwm_env.scenarios import scenarios

    scenario_names = {s.label: s.name for s in scenarios()}  # data label -> registered scenario name

    rows: list[dict] = []
    errors: list[dict] = []
    n_batches = math.ceil(len(indices) / args.batch_size)
    bar = tqdm(range(n_batches), desc=f"open loop ({args.split})", unit="batch", disable=not args.progress)
    for i in bar:
        idx = indices[i * args.batch_size:(i + 1) * args.batch_size]
        try:
            items = [ds[int(j)] for j in idx]
            batch = default_collate([{k: item[k] for k in ITEM_KEYS} for item in items])
            out = evaluate_batch(planners, wm, batch, args.bf16)
            rows.extend(batch_rows(batch, out, idx, scenario_names))
        except Exception as e:  # counted and reported, never silently dropped (see --max-failure-rate)
            errors.append({"batch": i, "scenes": len(idx), "first_scene": int(idx[0]), "last_scene": int(idx[-1]),
                           "error": f"{type(e).__name__}: {e}"})
        bar.set_postfix(scenes=len(rows), failed=len(errors))
    bar.close()
    failed_scenes = sum(e["scenes"] for e in errors)
    failures = {"batches": n_batches, "failed_batches": len(errors), "scenes": int(len(indices)),
                "failed_scenes": failed_scenes, "failure_rate": failed_scenes / len(indices),
                "max_failure_rate": args.max_failure_rate, "errors": errors}

    from editwm_env.provenance import provenance

    record = provenance(config={"args": dataclasses.asdict(args), "checkpoints": configs},
                        seeds={"split": args.split, "subset_seed": args.seed, "bootstrap_seed": args.seed,
                               "episode_seeds": sorted({r["seed"] for r in rows})})
    base = {**record, "split": args.split, "agents": list(AGENTS), "labels": LABELS, "alpha": float(wm.alpha),
            "expert_components": "nearest candidate to expert_future (mean x-y pose distance); EPDMS: expert_epdms",
            "failures": failures}
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / "scenes.json", rows, indent=1)
    return _report(args, rows, failures, base)


DERIVED = ("summary", "hard_split", "summary_hard", "exploratory", "paired")  # what open_loop.json derives from rows


def _earlier_run(out: Path) -> tuple[list[dict], dict]:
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


def _report(args: Args, rows: list[dict], failures: dict, base: dict) -> dict:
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


if __name__ == "__main__":
    run_cli(main)
