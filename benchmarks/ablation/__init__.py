r"""Multi-seed ablation: NoFuture vs Normal-only vs EditWM over training seeds, each with its own learning rate.

    python -m benchmarks.ablation --data data/default --features checkpoints/default/encoder/features \
        --preset default --world-model checkpoints/default/world_model/editwm.safetensors \
        --seeds 0,1,2 --lrs 1e-4,2e-4,4e-4 --out runs/ablation [--threads 2]
    python -m benchmarks.ablation ... --skip-train          # only evaluate / report what exists

Design (also written into ``ablation.json`` under "design"):

1. **Learning rate per variant, on validation.** For each variant, one training per ``--lrs`` value with the seed
   ``--lr-seed``; the variant's lr is the one whose best checkpoint has the highest validation selected-EPDMS
   (``metrics["val/selected_epdms"]`` of agents.train.scorer; ties: the lower validation loss, then the first lr).
   The NoFuture search runs first: the stage-4 variants (Normal-only, EditWM) start from the NoFuture checkpoint
   *of the same seed* trained at NoFuture's chosen lr, so their search (and every later stage-4 run) adapts that
   checkpoint. The test split is never looked at while choosing.
2. **Seeds.** With its chosen lr, every variant is trained on every ``--seeds`` seed (the lr-search run of
   ``--lr-seed`` at the chosen lr is reused when ``--lr-seed`` is one of them). A training seed sets the
   initialisation, the shuffling and, where a ``--max-scenes`` cap applies, the fixed fitting subset, so the seed
   spread includes the choice of subset. Seed s of Normal-only and seed s of EditWM share their NoFuture start,
   subset and schedule: they differ only in the futures (Z^N vs Z^E).
3. **Test, open loop.** Every (variant, seed) at its chosen lr selects from the same candidates of the same test
   scenes (``--split``, ``--max-test-scenes``: a seeded subset as in benchmarks.open_loop). The world model runs
   ONCE per batch for all of them: :func:`benchmarks.open_loop.evaluate_batch` computes Z^N and Z^E for the batch and
   each of its three planners is here the stack of that variant's per-seed scorers (:class:`SeedStack`).
4. **Report.** Per variant: mean selected EPDMS (and the nine filtered components) per seed, the mean over seeds,
   the across-seed standard deviation, and a 95 % CI of the mean. Paired differences EditWM - Normal-only and
   EditWM - NoFuture, seed s against seed s, on the same scenes, with three intervals:

   * **hierarchical** (the one to read): a two-level bootstrap of the (seed x scene) matrix of per-scene
     differences; each resample draws the training seeds with replacement and, within, the test scenes with
     replacement. The test scenes are the same for every seed (a crossed design), so one scene resample is applied
     to all drawn seeds (resampling scenes independently per seed would shrink the scene part of the interval by
     about 1 / #seeds);
   * **scene-only** (naive, for comparison): the bootstrap over test scenes of the seed-averaged difference, as if
     the training seeds were fixed; the ratio of the widths shows how much the seed spread widens the interval;
   * **t over seeds**: mean of the per-seed differences +- t(0.975, S - 1) x std / sqrt(S), the test set held
     fixed. With 3 seeds a percentile bootstrap over seeds cannot reach beyond the range of the seed means and is
     optimistic; this interval is the conservative complement.

   The printed output says plainly when a CI includes 0 ("no evidence that the world model helps at this budget").

Layout under ``--out``: ``<variant>/lr<lr>/seed<seed>/`` is an agents.train.scorer ``--out`` directory (best and
``_last`` checkpoints, loss plot); a stage-4 directory also holds ``nofuture.safetensors``, a hard link to (or a
copy of) the NoFuture checkpoint of its seed at NoFuture's chosen lr, since train_scorer reads
``<out>/nofuture.safetensors``.
Resumable: a training whose ``_last`` checkpoint has reached the epochs with the same arguments (and, stage 4, the
same NoFuture start and world model, by SHA-256) is skipped; one with fewer epochs is continued; one whose arguments
or start changed is retrained with --fresh. Test results are cached per (variant, seed) in
``<run dir>/test_<split>.json`` (keyed by the scenes, the scorer and world-model fingerprints).

Outputs: ``ablation.json`` (every number: the validation table and chosen lrs, every run, the per-seed test
results, the intervals, failures, provenance via editwm_env.provenance), ``ablation.png`` (per variant: the per-seed
points and the mean with its hierarchical CI; the paired differences with both CIs), and a printed table.

Budgets: ``--epochs / --max-scenes / --max-val-scenes`` for NoFuture and ``--adapt-*`` for the stage-4 variants,
by default agents.train.pipeline's ``default`` recipe (NoFuture 2 epochs on every fitting scene; stage 4 2 epochs on a
3000-scene subset, 500 validation scenes). That is V x (#lrs + #seeds - 1) trainings, 15 with the defaults. On the
default data (15,900 fit / 1,590 val / 1,590 test scenes) at 2 threads, roughly: a NoFuture run 2 x ~3 min; a
stage-4 run 2 x (3000 x 0.10-0.15 s + validation) ~ 11-16 min; the test pass a few minutes; about 2.5-3.5 h in all
on an otherwise idle machine.

Failure accounting: a training or an evaluation that raises is recorded (variant, lr, seed, error), runs that
depend on it are recorded as blocked, the report is computed over what remains *and says which seeds it uses*, and
the command exits non-zero after writing its outputs. With --skip-train, runs without a checkpoint are listed as
missing (not failed) and the report names the seeds it averages over.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from agents.cli import dataclass_cli
from benchmarks.ablation.evaluate import SeedStack, evaluate_runs
from benchmarks.ablation.evaluate import load_planner as _load_planner  # tests replace this name
from benchmarks.ablation.plan import (LABELS, PAIRS, VARIANTS, lr_name, parse_plan, plan_training, run_dir,
                                      train_argv)
from benchmarks.ablation.report import build_result, plot, print_report
from benchmarks.ablation.runs import Run, Trainings, choose_lr
from benchmarks.ablation.summary import coverage_notes, summarise
from benchmarks.stats import hierarchical_bootstrap, hierarchical_means, scene_bootstrap, seed_t_interval
from editwm_env.io import write_json

__all__ = ["Args", "VARIANTS", "LABELS", "PAIRS", "Run", "SeedStack", "hierarchical_means", "hierarchical_bootstrap",
           "scene_bootstrap", "seed_t_interval", "choose_lr", "plan_training", "run_dir", "train_argv", "lr_name",
           "evaluate_runs", "summarise", "parse_args", "main"]


@dataclass
class Args:
    """NoFuture vs Normal-only vs EditWM over several training seeds, each variant with its lr chosen on
    validation; paired differences with a hierarchical (seeds x scenes) bootstrap."""

    data: str = "data/default"
    """Collection directory (agents.data.collect)."""
    features: str = "checkpoints/default/encoder/features"
    """Encoder feature directory (agents.train.encoder --cache-only)."""
    preset: str = "default"
    """Scorer sizes (agents.editwm.presets)."""
    world_model: str = "checkpoints/default/world_model/editwm.safetensors"
    """Frozen, calibrated EditWM world model: stage-4 adaptation and the test pass (Z^N and Z^E)."""
    seeds: str = "0,1,2"
    """Comma-separated training seeds of every variant (the design asks for at least 3)."""
    lrs: str = "1e-4,2e-4,4e-4"
    """Comma-separated learning rates searched per variant (with --lr-seed) on validation."""
    variants: str = "nofuture,normal,editwm"
    """Comma-separated variants (agents.train.scorer stages); normal / editwm need nofuture (their start)."""
    lr_seed: int = 0
    """Training seed of the learning-rate search."""
    epochs: int = 2
    """NoFuture training epochs (agents.train.scorer --epochs)."""
    max_scenes: int = 0
    """NoFuture fitting scenes per epoch (0: all; a fixed subset drawn with the seed)."""
    max_val_scenes: int = 0
    """NoFuture validation scenes (0: all; evenly spaced, the same for every seed)."""
    adapt_epochs: int = 2
    """Stage-4 (Normal-only, EditWM) epochs; -1: same as --epochs."""
    adapt_max_scenes: int = 3000
    """Stage-4 fitting scenes per epoch (the world model runs on every candidate); -1: same as --max-scenes."""
    adapt_max_val_scenes: int = 500
    """Stage-4 validation scenes; -1: same as --max-val-scenes."""
    batch_size: int = 16
    """Training scenes per step (agents.train.scorer --batch-size)."""
    max_batches: int = 0
    """Cap on training / validation batches per epoch (0: all); smoke runs only."""
    split: str = "test"
    """Split of the open-loop evaluation (held-out: test)."""
    max_test_scenes: int = 0
    """Cap on test scenes (0: all); a seeded random subset, as benchmarks.open_loop --max-scenes."""
    test_batch_size: int = 32
    """Test scenes per batch (one world-model pass each)."""
    bf16: bool = False
    """Run the world model under bfloat16 autocast (adaptation and test)."""
    out: str = "runs/ablation"
    """Output directory: <variant>/lr<lr>/seed<seed>/ runs, ablation.json, ablation.png."""
    threads: int = 0
    """torch intra-op threads (0: torch's default)."""
    bootstrap: int = 10_000
    """Bootstrap resamples of every interval."""
    skip_train: bool = False
    """Train nothing: choose lrs and evaluate from the checkpoints that exist."""
    progress: bool = True
    """Show progress bars."""


def parse_args(argv=None) -> Args:
    return dataclass_cli(Args, argv, __doc__)


def main(argv=None) -> dict:
    """Trainings, the test pass, the report: writes ablation.json and ablation.png under --out and prints the
    tables; exits non-zero (after writing) when a training or an evaluation failed."""
    args = parse_args(argv)
    seeds, lrs, variants = parse_plan(args)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    book = Trainings(args, seeds, lrs, variants)
    if len(seeds) < 3:
        book.notes.append(f"{len(seeds)} training seed(s): the design asks for at least 3")
    book.run_all()

    results, references = {}, {}
    to_eval = book.to_evaluate()
    if to_eval:
        try:
            results, references = evaluate_runs(to_eval, args, book.failures, load=_load_planner)
        except (Exception, SystemExit) as e:  # the test pass could not run at all (data, world model)
            book.failures.append({"phase": "evaluate", "variant": None, "lr": None, "seed": None,
                                  "error": f"{type(e).__name__}: {e}"})
    report = summarise(results, book.chosen, variants, seeds, args.bootstrap)
    book.notes.extend(coverage_notes(report))

    result = build_result(args, book, results, references, report)
    write_json(out / "ablation.json", result, indent=1, default=float)
    png = plot(report, out / "ablation.png",
               f"{args.preset}: {len(seeds)} seeds, {report['scenes']} {args.split} scenes")
    print_report(result)
    print(f"\nwrote {out / 'ablation.json'}" + (f", {png}" if png else ""))
    if not report["scenes"] and not book.failures:
        raise SystemExit("nothing to report: no run at a chosen lr has test results"
                         + (" (--skip-train: train first, or point --out at a finished ablation)"
                            if args.skip_train else ""))
    if book.failures:
        raise SystemExit(f"{len(book.failures)} training(s) / evaluation(s) failed (see {out / 'ablation.json'}, "
                         "'failures'); the report leaves them out")
    return result
