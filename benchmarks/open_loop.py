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
and raw and filtered components) and ``open_loop.png`` (EPDMS and components per agent). This module evaluates
the models into scene rows; every table is derived from the rows in :mod:`benchmarks.open_loop_report`.
"""

from __future__ import annotations

import dataclasses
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
from benchmarks.open_loop_report import (AGENTS, DERIVED, HARD_BY, LABELS, OUTCOMES, PLANNERS, TIE_TOLERANCE,
                                         earlier_run, report)
from editwm_env.io import write_json
from editwm_env.metrics import COMPONENTS

__all__ = ["Args", "AGENTS", "PLANNERS", "LABELS", "OUTCOMES", "open_dataset", "load_planners", "scene_subset",
           "nearest_candidate", "evaluate_batch", "batch_rows", "main"]  # the tables: benchmarks.open_loop_report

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
        rows, earlier = earlier_run(Path(args.out))
        base = {k: v for k, v in earlier.items() if k not in DERIVED}
        base["rederived"] = {"hard_margin": args.hard_margin, "hard_by": args.hard_by, "bootstrap": args.bootstrap,
                             "seed": args.seed}
        return report(args, rows, earlier["failures"], base)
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
    return report(args, rows, failures, base)


if __name__ == "__main__":
    run_cli(main)
