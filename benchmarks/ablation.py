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

import dataclasses
import hashlib
import json
import math
import os
import shutil
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import default_collate
from tqdm import tqdm

from agents.editwm import checkpoint
from agents.train import scorer as train_scorer
from agents.cli import dataclass_cli
from agents.editwm.planner import Planner
from agents.editwm.scorer import Scorer, ScorerConfig
from agents.editwm.world_model import load_world_model
from benchmarks import open_loop
from benchmarks.compare import bootstrap_ci
from editwm_env.metrics import COMPONENTS

__all__ = ["Args", "VARIANTS", "LABELS", "PAIRS", "Run", "SeedStack", "hierarchical_means", "hierarchical_bootstrap",
           "scene_bootstrap", "seed_t_interval", "choose_lr", "plan_training", "run_dir", "evaluate_runs",
           "summarise", "main"]

VARIANTS = ("nofuture", "normal", "editwm")  # agents.train.scorer stages
AGENT = {"nofuture": "nofuture", "normal": "normal_only", "editwm": "editwm"}  # -> benchmarks.open_loop agent
LABELS = {"nofuture": "NoFuture", "normal": "Normal-only", "editwm": "EditWM"}
PAIRS = (("editwm", "normal"), ("editwm", "nofuture"))  # difference A - B
CLAIM = {("editwm", "normal"): "the EditWM correction helps over Normal-only futures",
         ("editwm", "nofuture"): "the world model helps (EditWM over NoFuture)"}
LEVEL = 0.95
BOOTSTRAP_SEED = 0
TEST_SUBSET_SEED = 0  # benchmarks.open_loop's --seed default
_BOOTSTRAP_CELLS = 4_000_000  # (seed, resample, scene) cells gathered at once
# train_scorer arguments that do not change what is trained (the world model is compared by its SHA-256)
_ARGS_IGNORED = ("epochs", "out", "threads", "num_workers", "device", "fresh", "world_model")
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
         2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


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


def _ints(text: str, name: str) -> list[int]:
    try:
        values = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise SystemExit(f"--{name} wants comma-separated integers, got {text!r}") from None
    if not values or len(set(values)) != len(values):
        raise SystemExit(f"--{name} must list distinct values, got {text!r}")
    return values


def _floats(text: str, name: str) -> list[float]:
    try:
        values = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise SystemExit(f"--{name} wants comma-separated numbers, got {text!r}") from None
    if (not values or len({lr_name(v) for v in values}) != len(values)
            or not all(v > 0 and math.isfinite(v) for v in values)):
        raise SystemExit(f"--{name} must list distinct positive values (6 significant digits), got {text!r}")
    return values


def lr_name(lr: float) -> str:
    """``1e-4`` -> ``"0.0001"`` (6 significant digits): the lr in directory names and tables; ``"-"`` for none."""
    return "-" if math.isnan(lr) else f"{lr:g}"


def run_dir(out: str | os.PathLike, variant: str, lr: float, seed: int) -> Path:
    """``out/<variant>/lr<lr>/seed<seed>``: the agents.train.scorer --out directory of one training."""
    return Path(out) / variant / f"lr{lr_name(lr)}" / f"seed{seed}"


def _budget(args: Args, variant: str) -> dict:
    if variant == "nofuture":
        return {"epochs": args.epochs, "max_scenes": args.max_scenes, "max_val_scenes": args.max_val_scenes}
    pick = lambda own, base: base if own < 0 else own  # noqa: E731
    return {"epochs": pick(args.adapt_epochs, args.epochs), "max_scenes": pick(args.adapt_max_scenes, args.max_scenes),
            "max_val_scenes": pick(args.adapt_max_val_scenes, args.max_val_scenes)}


def _fingerprint(path: Path) -> str | None:
    return train_scorer.file_fingerprint(path) if path.is_file() else None


# ---------------------------------------------------------------------------------------------------- trainings
@dataclass
class Run:
    """One training (variant, lr, seed) and what became of it."""

    variant: str
    lr: float
    seed: int
    dir: str
    purpose: str  # "lr_search" | "seed" | "lr_search+seed"
    status: str = "pending"  # trained | resumed | skipped | existing | missing | failed | blocked
    reason: str = ""
    seconds: float = 0.0
    checkpoint: str | None = None
    complete: bool | None = None
    val: dict | None = None
    nofuture_start: str | None = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.status in ("trained", "resumed", "skipped", "existing")

    def to_json(self) -> dict:
        return {**dataclasses.asdict(self), "lr": lr_name(self.lr), "lr_value": self.lr}


def train_argv(args: Args, variant: str, lr: float, seed: int, out: Path) -> list[str]:
    """The agents.train.scorer command line of one training."""
    b = _budget(args, variant)
    argv = [variant, "--data", args.data, "--features", args.features, "--preset", args.preset, "--out", str(out),
            "--world-model", args.world_model, "--epochs", str(b["epochs"]), "--lr", repr(lr), "--seed", str(seed),
            "--max-scenes", str(b["max_scenes"]), "--max-val-scenes", str(b["max_val_scenes"]),
            "--batch-size", str(args.batch_size), "--max-batches", str(args.max_batches),
            "--bf16" if args.bf16 else "--no-bf16"]
    return argv + (["--threads", str(args.threads)] if args.threads else [])


def plan_training(targs: train_scorer.Args) -> tuple[str, str]:
    """What to do for one training: ("new" | "skip" | "resume" | "fresh", why), from its ``<stage>_last``
    checkpoint: skip when it reached the epochs with the same arguments (and, stage 4, the same NoFuture start and
    world model by SHA-256) and the best checkpoint exists; resume when only the epochs grew; else start fresh."""
    out = Path(targs.out)
    best, last = out / train_scorer.STAGE_FILES[targs.stage], out / f"{targs.stage}_last.safetensors"
    if not last.is_file():
        return ("fresh", "a best checkpoint without its _last state") if best.is_file() else ("new", "")
    try:
        cfg = checkpoint.load_config(last)
    except checkpoint.CheckpointError as e:
        return "fresh", f"unreadable {last.name}: {e}"
    saved, want = cfg.get("args", {}), dataclasses.asdict(targs)
    ignored = _ARGS_IGNORED + (("bf16",) if targs.stage == "nofuture" else ())
    changed = sorted(k for k in want if k not in ignored and saved.get(k) != want[k])
    if changed:
        return "fresh", "arguments changed: " + ", ".join(f"{k} {saved.get(k)!r} -> {want[k]!r}" for k in changed)
    if targs.stage != "nofuture":
        for key, path in (("nofuture_sha256", out / train_scorer.STAGE_FILES["nofuture"]),
                          ("world_model_sha256", Path(targs.world_model))):
            now = _fingerprint(path)
            if cfg.get(key) != now:
                return "fresh", f"{key.replace('_sha256', '')} changed ({cfg.get(key)} -> {now})"
    epoch = int(cfg.get("epoch", 0))
    if epoch > targs.epochs:
        return "fresh", f"the existing run has {epoch} epochs, more than the {targs.epochs} asked for"
    if epoch == targs.epochs and best.is_file():
        return "skip", f"complete ({epoch} epochs, same arguments)"
    return "resume", f"continuing from epoch {epoch}"


def link_start(src: Path, dst: Path) -> None:
    """Make ``dst`` the NoFuture checkpoint ``src`` (hard link, else a copy), unless it already holds its bytes.
    train_scorer writes checkpoints by atomic rename, so a later retraining of ``src`` breaks the link instead of
    changing ``dst`` under a finished stage-4 run (plan_training then sees the new SHA-256 and retrains)."""
    if dst.is_file() and (os.path.samefile(src, dst) or _fingerprint(src) == _fingerprint(dst)):
        return
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + f".link{os.getpid()}")
    if tmp.exists():
        tmp.unlink()
    try:
        os.link(src, tmp)
    except OSError:
        shutil.copy2(src, tmp)
    os.replace(tmp, dst)


def _val_metrics(best: Path) -> tuple[dict, int | None]:
    cfg = checkpoint.load_config(best)
    m = cfg.get("metrics", {})
    keys = ("val/selected_epdms", "val/loss", "val/oracle_epdms", "val/mean_epdms", "val/scenes")
    return {k.split("/", 1)[1]: m.get(k) for k in keys}, cfg.get("epoch")


def _is_complete(targs: train_scorer.Args) -> bool:
    return plan_training(targs)[0] == "skip"


def do_training(args: Args, run: Run, start: Path | None) -> Run:
    """Train (or skip, resume) one run through agents.train.scorer.main; failures are recorded on the run."""
    out = Path(run.dir)
    argv = train_argv(args, run.variant, run.lr, run.seed, out)
    targs = train_scorer.parse_args(argv)
    best = out / train_scorer.STAGE_FILES[run.variant]
    try:
        if run.variant != "nofuture" and start is not None:
            run.nofuture_start = str(start)
        if args.skip_train:
            if not best.is_file():
                run.status, run.reason = "missing", f"{best} not found (--skip-train)"
                return run
            run.status, run.complete = "existing", _is_complete(targs)
            run.reason = "complete" if run.complete else "INCOMPLETE: fewer epochs or other arguments than asked"
            if run.variant != "nofuture" and (start is None or checkpoint.load_config(best).get("nofuture_sha256")
                                              != _fingerprint(start)):
                run.complete, run.reason = False, f"INCOMPLETE: it adapted another NoFuture start than {start}"
        else:
            if run.variant != "nofuture":
                if start is None or not start.is_file():
                    raise FileNotFoundError(f"the NoFuture start of seed {run.seed} ({start}) is missing")
                link_start(start, out / train_scorer.STAGE_FILES["nofuture"])
            action, run.reason = plan_training(targs)
            if action == "skip":
                run.status = "skipped"
            else:
                t0 = time.perf_counter()
                train_scorer.main(argv + (["--fresh"] if action == "fresh" else []))
                run.seconds = time.perf_counter() - t0
                run.status = "resumed" if action == "resume" else "trained"
            run.complete = True
        run.checkpoint = str(best)
        run.val, epoch = _val_metrics(best)
        run.val["epoch"] = epoch
        if run.val["selected_epdms"] is None:
            raise ValueError(f"{best} holds no val/selected_epdms in its metrics")
    except (Exception, SystemExit) as e:  # recorded; the command exits non-zero at the end
        run.status, run.error = "failed", f"{type(e).__name__}: {e}"
        run.reason = traceback.format_exc(limit=3)[-2000:]
    return run


def choose_lr(runs: list[Run]) -> float | None:
    """The lr of the run with the highest validation selected EPDMS (ties: lower validation loss, then the first
    listed); None when no run succeeded."""
    best, key = None, None
    for r in runs:
        if not r.ok or r.val is None:
            continue
        k = (r.val["selected_epdms"], -(r.val["loss"] if r.val["loss"] is not None else math.inf))
        if key is None or k > key:
            best, key = r.lr, k
    return best


# ---------------------------------------------------------------------------------------------------- evaluation
class SeedStack:
    """The planners of one variant across training seeds: ``score`` returns every seed's scores stacked, (S, B, K),
    so :func:`benchmarks.open_loop.evaluate_batch` (one world-model pass per batch) scores all seeds at once and
    returns ``select.<agent>`` of shape (S, B)."""

    def __init__(self, planners: list[Planner]):
        self.planners = planners

    def score(self, z_hist, ego, candidates, futures=None) -> dict:
        return {"scores": torch.stack([p.score(z_hist, ego, candidates, futures=futures)["scores"]
                                       for p in self.planners])}


def _load_planner(path: Path, variant: str, wm, bf16: bool) -> Planner:
    state, cfg = checkpoint.load(path)
    if "scorer" not in cfg:
        raise ValueError(f"{path} is not a scorer checkpoint (its config has no 'scorer')")
    if cfg.get("variant") != variant:
        raise ValueError(f"{path} holds a {cfg.get('variant')!r} scorer, expected {variant!r}")
    return Planner(Scorer.from_state(state, ScorerConfig(**cfg["scorer"])), variant,
                   None if variant == "nofuture" else wm, bf16=bf16)


def _write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(obj, indent=1, default=float))
    os.replace(tmp, path)


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _collate(ds, idx: np.ndarray) -> dict:
    """The scenes ``idx`` as one batch of open_loop's ITEM_KEYS (as benchmarks.open_loop.main collates them)."""
    items = [ds[int(j)] for j in idx]
    return default_collate([{k: item[k] for k in open_loop.ITEM_KEYS} for item in items])


def evaluate_runs(runs: list[Run], args: Args, failures: list[dict]) -> tuple[dict[tuple[str, int], dict], dict]:
    """Test results of every run (variant, seed) -> {"scenes", "EPDMS", "selected", "predicted", "components"}
    (per-scene lists) and the per-scene references (oracle, pool mean, expert, world-model MSEs), from the cache
    where its key matches, else from one pass over the test scenes that runs the world model once per batch.
    Evaluations that raise are appended to ``failures``; a batch that fails before any scorer (data, world
    model) is left out of every run and recorded."""
    from editwm_env.metrics import METRIC_VERSION

    ds = open_loop.open_dataset(open_loop.Args(data=args.data, features=args.features, split=args.split))
    indices = open_loop.scene_subset(len(ds), args.max_test_scenes, TEST_SUBSET_SEED)
    if not len(indices):
        raise SystemExit(f"no scenes in split {args.split!r} of {args.data}")
    wm_path = Path(args.world_model)
    wm_sha = _fingerprint(wm_path)
    base_key = {"split": args.split, "data": args.data, "features": args.features, "scenes": int(len(indices)),
                "scenes_sha256": hashlib.sha256(np.asarray(indices, np.int64).tobytes()).hexdigest()[:16],
                "metric_version": METRIC_VERSION}
    results: dict[tuple[str, int], dict] = {}
    todo: list[tuple[Run, dict]] = []
    for run in runs:
        try:
            key = {**base_key, "scorer_sha256": _fingerprint(Path(run.checkpoint))}
            if run.variant != "nofuture":
                adapted_on = checkpoint.load_config(run.checkpoint).get("world_model_sha256")
                if adapted_on != wm_sha:
                    raise ValueError(f"{run.checkpoint} was adapted on world model {adapted_on}, the test pass uses "
                                     f"{args.world_model} ({wm_sha}): retrain it or pass its --world-model")
                key.update(world_model_sha256=wm_sha, bf16=args.bf16)
            cache = _read_json(Path(run.dir) / f"test_{args.split}.json")
            if cache is not None and cache.get("key") == key:
                results[(run.variant, run.seed)] = {**cache["result"], "cached": True}
            else:
                todo.append((run, key))
        except Exception as e:
            failures.append(_failure("evaluate", run, e))
    ref_path = Path(args.out) / f"test_{args.split}_references.json"
    ref_key = {**base_key, "world_model_sha256": wm_sha, "bf16": args.bf16}
    refs = _read_json(ref_path)
    if refs is not None and refs.get("key") == ref_key and not todo:
        return results, refs["result"]
    if wm_sha is None:
        raise SystemExit(f"world model {wm_path} not found (--world-model)")
    wm = load_world_model(wm_path)[0].eval()
    members: dict[str, list[tuple[Run, dict, Planner]]] = {}
    for run, key in todo:
        try:
            members.setdefault(run.variant, []).append((run, key, _load_planner(Path(run.checkpoint), run.variant,
                                                                                 wm, args.bf16)))
        except Exception as e:
            failures.append(_failure("evaluate", run, e))
    new = {(r.variant, r.seed): {"scenes": [], "EPDMS": [], "selected": [], "predicted": [],
                                 "components": {c: [] for c in COMPONENTS}}
           for ms in members.values() for r, _, _ in ms}
    ref = {"scenes": [], "oracle_EPDMS": [], "pool_mean_EPDMS": [], "expert_EPDMS": [], "mse_normal": [],
           "mse_editwm": []}
    batch_failures: list[dict] = []
    n_batches = math.ceil(len(indices) / args.test_batch_size)
    bar = tqdm(range(n_batches), desc=f"ablation test ({args.split})", unit="batch", disable=not args.progress)
    for i in bar:
        idx = indices[i * args.test_batch_size:(i + 1) * args.test_batch_size]
        try:
            batch = _collate(ds, idx)
            out = _evaluate_batch(members, wm, batch, args.bf16, failures, i)
        except Exception as e:  # the data or the world model: these scenes are left out of every run
            batch_failures.append({"batch": i, "scenes": len(idx), "first_scene": int(idx[0]),
                                   "last_scene": int(idx[-1]), "error": f"{type(e).__name__}: {e}"})
            continue
        epdms, labels = batch["epdms"].double().numpy(), batch["labels"].double().numpy()  # (B, K), (B, K, 9)
        rows = np.arange(len(idx))
        ref["scenes"] += idx.tolist()
        ref["oracle_EPDMS"] += epdms.max(1).tolist()
        ref["pool_mean_EPDMS"] += epdms.mean(1).tolist()
        ref["expert_EPDMS"] += batch["expert_epdms"].double().numpy().tolist()
        ref["mse_normal"] += out["mse_normal"].astype(np.float64).tolist()
        ref["mse_editwm"] += out["mse_editwm"].astype(np.float64).tolist()
        for variant, ms in members.items():
            sel, scores = out[f"select.{AGENT[variant]}"], out[f"scores.{AGENT[variant]}"]  # (S, B), (S, B, K)
            for s, (run, _, _) in enumerate(ms):
                k = sel[s]
                r = new[(run.variant, run.seed)]
                r["scenes"] += idx.tolist()
                r["selected"] += k.tolist()
                r["EPDMS"] += epdms[rows, k].tolist()
                r["predicted"] += scores[s][rows, k].astype(np.float64).tolist()
                for c, col in zip(COMPONENTS, labels[rows, k].T):
                    r["components"][c] += col.tolist()
        bar.set_postfix(failed_batches=len(batch_failures))
    bar.close()
    complete = not batch_failures
    for variant, ms in members.items():
        for run, key, _ in ms:
            results[(run.variant, run.seed)] = {**new[(run.variant, run.seed)], "cached": False}
            if complete:
                _write_json(Path(run.dir) / f"test_{args.split}.json",
                            {"key": key, "result": new[(run.variant, run.seed)]})
    for f in batch_failures:
        failures.append({"phase": "evaluate", "variant": None, "lr": None, "seed": None,
                         "error": f"test batch {f['batch']} (scenes {f['first_scene']}..{f['last_scene']}) failed "
                                  f"for every run: {f['error']}", "batch": f["batch"]})
    if complete:
        _write_json(ref_path, {"key": ref_key, "result": ref})
    return results, ref


def _evaluate_batch(members: dict, wm, batch: dict, bf16: bool, failures: list[dict], batch_index: int) -> dict:
    """open_loop.evaluate_batch on every member; when it raises, the world model and data are checked alone (a
    failure there propagates), then each run alone: runs that fail are recorded and dropped from ``members``, and
    the batch is scored again with the rest."""
    stacks = lambda: {AGENT[v]: SeedStack([p for _, _, p in ms]) for v, ms in members.items() if ms}  # noqa: E731
    try:
        return open_loop.evaluate_batch(stacks(), wm, batch, bf16)
    except Exception:
        open_loop.evaluate_batch({}, wm, batch, bf16)  # raises if the batch itself is bad
    for variant in list(members):
        for member in list(members[variant]):
            try:
                open_loop.evaluate_batch({AGENT[variant]: SeedStack([member[2]])}, wm, batch, bf16)
            except Exception as e:
                failures.append({**_failure("evaluate", member[0], e), "batch": batch_index})
                members[variant].remove(member)
        if not members[variant]:
            del members[variant]
    return open_loop.evaluate_batch(stacks(), wm, batch, bf16)


def _failure(phase: str, run: Run, e: BaseException | str) -> dict:
    error = e if isinstance(e, str) else f"{type(e).__name__}: {e}"
    return {"phase": phase, "variant": run.variant, "lr": lr_name(run.lr), "seed": run.seed,
            "status": run.status if phase == "train" else "failed", "error": error}


# ---------------------------------------------------------------------------------------------------- statistics
def hierarchical_means(values: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Grand means (n,) of ``n`` two-level resamples of ``values (S, P)`` (training seed x test scene): each draws
    S seeds and P scenes with replacement; the drawn scenes are the same for every drawn seed (the seeds score the
    same scenes: a crossed design)."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2 or 0 in values.shape:
        raise ValueError(f"values must be a non-empty (seeds, scenes) matrix, got shape {values.shape}")
    S, P = values.shape
    chunk = max(1, _BOOTSTRAP_CELLS // (S * P))
    means = []
    for i in range(0, n, chunk):
        m = min(chunk, n - i)
        seeds = rng.integers(0, S, size=(m, S))
        scenes = rng.integers(0, P, size=(m, P))
        per_seed = values[:, scenes].mean(-1).T  # (m, S): each seed's mean over the drawn scenes
        means.append(np.take_along_axis(per_seed, seeds, axis=1).mean(1))
    return np.concatenate(means)


def hierarchical_bootstrap(values: np.ndarray, n: int = 10_000, seed: int = BOOTSTRAP_SEED, level: float = LEVEL
                           ) -> tuple[float, float]:
    """Percentile interval of the grand mean of ``values (S, P)`` under :func:`hierarchical_means`."""
    lo, hi = np.quantile(hierarchical_means(values, n, np.random.default_rng(seed)),
                         [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(lo), float(hi)


def scene_bootstrap(values: np.ndarray, n: int = 10_000, seed: int = BOOTSTRAP_SEED, level: float = LEVEL
                    ) -> tuple[float, float]:
    """The naive interval: the seeds held fixed, the bootstrap over scenes of the seed-averaged values (S, P)."""
    return bootstrap_ci(np.asarray(values, dtype=np.float64).mean(0), n, seed, level)


def seed_t_interval(values: np.ndarray) -> tuple[float, float]:
    """95 % Student-t interval of the mean of the per-seed means of ``values (S, P)``, the scenes held fixed;
    (nan, nan) with fewer than 2 seeds."""
    m = np.asarray(values, dtype=np.float64).mean(1)
    if len(m) < 2:
        return float("nan"), float("nan")
    t = _T975[len(m) - 2] if len(m) - 1 <= len(_T975) else 1.96
    half = t * m.std(ddof=1) / math.sqrt(len(m))
    return float(m.mean() - half), float(m.mean() + half)


def _std(x) -> float:
    return float(np.std(x, ddof=1)) if len(x) > 1 else float("nan")


def _intervals(values: np.ndarray, n_boot: int) -> dict:
    h, s = hierarchical_bootstrap(values, n_boot), scene_bootstrap(values, n_boot)
    t = seed_t_interval(values)
    width = lambda ci: ci[1] - ci[0]  # noqa: E731
    return {"ci_hierarchical": list(h), "ci_scenes_only": list(s), "ci_seed_t": list(t),
            "width_ratio_hierarchical_to_scenes": (width(h) / width(s)) if width(s) > 0 else None}


def common_scenes(results: dict) -> list[int]:
    """The test scenes every run in ``results`` scored (sorted)."""
    return sorted(set.intersection(*(set(r["scenes"]) for r in results.values()))) if results else []


def summarise(results: dict[tuple[str, int], dict], chosen: dict[str, float], variants: list[str], seeds: list[int],
              n_boot: int) -> dict:
    """Per variant and per pair, every number of the report, on the scenes every evaluated run scored."""
    runs = {k: v for k, v in results.items() if k[0] in variants and chosen.get(k[0]) is not None}
    if not runs:
        return {"scenes": 0, "variants": {}, "differences": {}}
    common = common_scenes(runs)
    pos = {k: {s: i for i, s in enumerate(r["scenes"])} for k, r in runs.items()}

    def column(k, field="EPDMS", comp=None):
        r = runs[k]
        src = r["components"][comp] if comp else r[field]
        return np.array([src[pos[k][s]] for s in common], dtype=np.float64)

    report = {"scenes": len(common), "variants": {}, "differences": {}}
    for v in variants:
        have = [s for s in seeds if (v, s) in runs]
        entry = {"label": LABELS[v], "lr": lr_name(chosen[v]) if chosen.get(v) else None, "seeds": have,
                 "seeds_missing": [s for s in seeds if s not in have], "per_seed": {}}
        if have:
            mat = np.stack([column((v, s)) for s in have])  # (S, P)
            for s, row in zip(have, mat):
                entry["per_seed"][str(s)] = {"EPDMS": float(row.mean()), "components": {
                    c: float(column((v, s), comp=c).mean()) for c in COMPONENTS}}
            per = [entry["per_seed"][str(s)] for s in have]
            entry.update(EPDMS=float(mat.mean()), std_over_seeds=_std([p["EPDMS"] for p in per]),
                         components={c: float(np.mean([p["components"][c] for p in per])) for c in COMPONENTS},
                         components_std_over_seeds={c: _std([p["components"][c] for p in per]) for c in COMPONENTS},
                         **_intervals(mat, n_boot))
        report["variants"][v] = entry
    for a, b in PAIRS:
        if a not in variants or b not in variants:
            continue
        paired = [s for s in seeds if (a, s) in runs and (b, s) in runs]
        entry = {"a": a, "b": b, "label": f"{LABELS[a]} - {LABELS[b]}", "seeds": paired,
                 "seeds_unpaired": [s for s in seeds if s not in paired]}
        if paired:
            diff = np.stack([column((a, s)) - column((b, s)) for s in paired])  # (S, P)
            per = diff.mean(1)
            entry.update(per_seed={str(s): float(d) for s, d in zip(paired, per)}, diff=float(diff.mean()),
                         std_over_seeds=_std(per), **_intervals(diff, n_boot))
            h, sc = entry["ci_hierarchical"], entry["ci_scenes_only"]
            entry["includes_zero"] = {"hierarchical": h[0] <= 0 <= h[1], "scenes_only": sc[0] <= 0 <= sc[1]}
            entry["verdict"] = _verdict(a, b, entry)
        report["differences"][f"{a}-{b}"] = entry
    return report


def _verdict(a: str, b: str, d: dict) -> str:
    lo, hi = d["ci_hierarchical"]
    ci = f"[{lo:+.4f}, {hi:+.4f}]"
    if lo <= 0 <= hi:
        text = (f"{d['label']}: {d['diff']:+.4f}, 95 % CI over seeds and scenes {ci} includes 0: no evidence that "
                f"{CLAIM[(a, b)]} at this budget")
        if not d["includes_zero"]["scenes_only"]:
            s = d["ci_scenes_only"]
            text += (f" (the scene-only CI [{s[0]:+.4f}, {s[1]:+.4f}] excludes 0: ignoring the training-seed spread "
                     "would have claimed a difference)")
    else:
        text = (f"{d['label']}: {d['diff']:+.4f}, 95 % CI over seeds and scenes {ci} excludes 0: "
                f"{LABELS[a]} is {'better' if lo > 0 else 'worse'} than {LABELS[b]} at this budget")
    if len(d["seeds"]) < 3:
        text += f"; only {len(d['seeds'])} paired seed(s): the seed part of the interval is unreliable"
    return text


# ---------------------------------------------------------------------------------------------------- output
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


# ---------------------------------------------------------------------------------------------------- command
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


def main(argv=None) -> dict:
    args = parse_args(argv)
    seeds, lrs = _ints(args.seeds, "seeds"), _floats(args.lrs, "lrs")
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in variants if v not in VARIANTS]
    if bad or not variants or len(set(variants)) != len(variants):
        raise SystemExit(f"--variants must list distinct variants among {', '.join(VARIANTS)}, got {args.variants!r}")
    variants = [v for v in VARIANTS if v in variants]
    if any(v != "nofuture" for v in variants) and "nofuture" not in variants:
        raise SystemExit("normal / editwm adapt the NoFuture scorer of their seed: add nofuture to --variants")
    if args.bootstrap < 1 or args.test_batch_size < 1:
        raise SystemExit("--bootstrap and --test-batch-size must be >= 1")
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    failures: list[dict] = []
    notes: list[str] = []
    if len(seeds) < 3:
        notes.append(f"{len(seeds)} training seed(s): the design asks for at least 3")

    # ---- trainings: lr search (NoFuture first), then the remaining seeds
    later = [s for s in seeds if s != args.lr_seed]
    bar = tqdm(total=len(variants) * (len(lrs) + len(later)), desc="ablation runs", unit="run",
               disable=not args.progress)
    runs: list[Run] = []
    chosen: dict[str, float | None] = {}
    finals: dict[str, dict[int, Run]] = {v: {} for v in variants}  # variant -> seed -> run at the chosen lr

    def start_of(seed: int) -> Path | None:
        r = finals["nofuture"].get(seed)
        return Path(r.checkpoint) if r is not None and r.ok and r.checkpoint else None

    def execute(variant: str, lr: float | None, seed: int, purpose: str) -> Run:
        run = Run(variant, lr if lr is not None else float("nan"), seed, "", purpose)
        start = start_of(seed) if variant != "nofuture" else None
        if lr is None:
            run.status, run.error = "blocked", f"no learning rate chosen for {variant} (no lr-search run succeeded)"
        elif variant != "nofuture" and start is None and not args.skip_train:
            run.status = "blocked"
            run.error = f"no NoFuture start for seed {seed} (its training failed or is missing)"
        else:
            run.dir = str(run_dir(out, variant, lr, seed))
            bar.set_description(f"ablation {variant} lr {lr_name(lr)} seed {seed}")
            do_training(args, run, start)
        if run.status == "failed" or (run.status == "blocked" and not args.skip_train):
            failures.append(_failure("train", run, run.error or run.status))
        elif run.status in ("missing", "blocked"):
            notes.append(f"{variant} lr {lr_name(run.lr)} seed {seed}: {run.error or run.reason}")
        elif run.status == "existing" and not run.complete:
            notes.append(f"{variant} lr {lr_name(lr)} seed {seed}: checkpoint INCOMPLETE ({run.reason}); used as is")
        bar.write(f"{variant} lr {lr_name(run.lr)} seed {seed}: {run.status}"
                  + (f" ({run.seconds:.0f} s)" if run.seconds else "")
                  + (f", val selected EPDMS {run.val['selected_epdms']:.4f}" if run.val else "")
                  + (f": {run.error}" if run.error else ""))
        bar.update(1)
        runs.append(run)
        return run

    search: dict[str, list[Run]] = {}
    for variant in variants:  # NoFuture first (VARIANTS order): its runs are the stage-4 starts
        purpose = "lr_search+seed" if args.lr_seed in seeds else "lr_search"
        search[variant] = [execute(variant, lr, args.lr_seed, purpose) for lr in lrs]
        chosen[variant] = choose_lr(search[variant])
        if chosen[variant] is not None:
            finals[variant][args.lr_seed] = next(r for r in search[variant] if r.lr == chosen[variant])
        for seed in later:
            finals[variant][seed] = execute(variant, chosen[variant], seed, "seed")
    bar.close()

    # ---- test: the runs at the chosen lrs, on the training seeds
    to_eval = [finals[v][seed] for v in variants for seed in seeds
               if seed in finals[v] and finals[v][seed].ok and chosen.get(v) == finals[v][seed].lr]
    results, references = {}, {}
    if to_eval:
        try:
            results, references = evaluate_runs(to_eval, args, failures)
        except (Exception, SystemExit) as e:  # the test pass could not run at all (data, world model)
            failures.append({"phase": "evaluate", "variant": None, "lr": None, "seed": None,
                             "error": f"{type(e).__name__}: {e}"})
    report = summarise(results, chosen, variants, seeds, args.bootstrap)
    for v, e in report["variants"].items():
        if e["seeds_missing"]:
            notes.append(f"{LABELS[v]}: averaged over seeds {e['seeds']} only; seeds {e['seeds_missing']} have no "
                         "test result (see failures / missing)")
    for e in report["differences"].values():
        if e["seeds_unpaired"]:
            notes.append(f"{e['label']}: paired over seeds {e['seeds']} only; seeds {e['seeds_unpaired']} lack one "
                         "side")
    common = set(common_scenes(results))
    ref_summary = {}
    if references.get("scenes") and common:
        sel = [i for i, sc in enumerate(references["scenes"]) if sc in common]
        ref_summary = {k: float(np.mean([references[k][i] for i in sel])) for k in
                       ("oracle_EPDMS", "pool_mean_EPDMS", "expert_EPDMS", "mse_normal", "mse_editwm")}
        ref_summary["scenes"] = len(sel)

    # ---- outputs
    from editwm_env.provenance import provenance

    table = {v: [{"lr": lr_name(r.lr), "status": r.status, "selected_epdms": r.val["selected_epdms"] if r.val else None,
                  "loss": r.val["loss"] if r.val else None, "oracle_epdms": r.val["oracle_epdms"] if r.val else None,
                  "mean_epdms": r.val["mean_epdms"] if r.val else None, "scenes": r.val["scenes"] if r.val else None,
                  "epoch": r.val["epoch"] if r.val else None, "checkpoint": r.checkpoint} for r in search[v]]
             for v in variants}
    per_run = {v: {str(seed): {"scenes": len(results[(v, seed)]["scenes"]), "cached": results[(v, seed)]["cached"],
                               "dir": finals[v][seed].dir}
                   for seed in seeds if (v, seed) in results} for v in variants}
    result = {
        **provenance(config={"args": dataclasses.asdict(args)},
                     seeds={"training": seeds, "lr_seed": args.lr_seed, "bootstrap_seed": BOOTSTRAP_SEED,
                            "test_subset_seed": TEST_SUBSET_SEED}),
        "design": DESIGN, "split": args.split, "variants": variants, "labels": {v: LABELS[v] for v in variants},
        "budgets": {"nofuture": _budget(args, "nofuture"), "stage4": _budget(args, "normal"),
                    "batch_size": args.batch_size, "max_batches": args.max_batches},
        "lr_search": {"seed": args.lr_seed, "lrs": [lr_name(x) for x in lrs], "criterion": DESIGN["lr_choice"],
                      "table": table, "chosen": {v: lr_name(c) if c is not None else None for v, c in chosen.items()}},
        "runs": [r.to_json() for r in runs],
        "test": {"world_model": args.world_model, "world_model_sha256": _fingerprint(Path(args.world_model)),
                 "scenes_used": report["scenes"], "per_run": per_run,
                 "per_scene": f"<run dir>/test_{args.split}.json (selected index, EPDMS, predicted score, components)"},
        "references": ref_summary,
        "report": report,
        "bootstrap": {"resamples": args.bootstrap, "level": LEVEL, "seed": BOOTSTRAP_SEED},
        "failures": failures, "notes": notes,
        "complete": not failures and all(r.ok for r in runs) and all(r.complete for r in runs),
    }
    _write_json(out / "ablation.json", result)
    png = plot(report, out / "ablation.png",
               f"{args.preset}: {len(seeds)} seeds, {report['scenes']} {args.split} scenes")
    print_report(result)
    print(f"\nwrote {out / 'ablation.json'}" + (f", {png}" if png else ""))
    if not report["scenes"] and not failures:
        raise SystemExit("nothing to report: no run at a chosen lr has test results"
                         + (" (--skip-train: train first, or point --out at a finished ablation)"
                            if args.skip_train else ""))
    if failures:
        raise SystemExit(f"{len(failures)} training(s) / evaluation(s) failed (see {out / 'ablation.json'}, "
                         "'failures'); the report leaves them out")
    return result


if __name__ == "__main__":
    main()
