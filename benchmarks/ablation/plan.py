"""Run planning of the ablation (benchmarks.ablation): the variants, the run directories, the agents.train.scorer
command line of one training and whether an existing training is skipped, resumed or started over."""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

from agents.cli import parse_list
from agents.editwm import checkpoint
from agents.train import scorer as train_scorer
from benchmarks import open_loop

__all__ = ["VARIANTS", "AGENT", "LABELS", "PAIRS", "CLAIM", "TEST_SUBSET_SEED", "lr_name", "run_dir", "budget",
           "train_argv", "plan_training", "fingerprint", "parse_plan"]

VARIANTS = ("nofuture", "normal", "editwm")  # agents.train.scorer stages
AGENT = {v: name for name, v in open_loop.PLANNERS.items()}  # variant -> benchmarks.open_loop agent name
LABELS = {"nofuture": "NoFuture", "normal": "Normal-only", "editwm": "EditWM"}
PAIRS = (("editwm", "normal"), ("editwm", "nofuture"))  # difference A - B
CLAIM = {("editwm", "normal"): "the EditWM correction helps over Normal-only futures",
         ("editwm", "nofuture"): "the world model helps (EditWM over NoFuture)"}
TEST_SUBSET_SEED = 0  # benchmarks.open_loop's --seed default
# train_scorer arguments that do not change what is trained (the world model is compared by its SHA-256)
_ARGS_IGNORED = ("epochs", "out", "threads", "num_workers", "device", "fresh", "world_model", "verify")


def parse_plan(args) -> tuple[list[int], list[float], list[str]]:
    """(seeds, lrs, variants) of the command line, in VARIANTS order; SystemExit naming the flag when one is
    malformed, a variant is unknown or repeated, or a stage-4 variant comes without its NoFuture start."""
    seeds = parse_list(args.seeds, "--seeds", int, distinct=True)
    lrs = parse_list(args.lrs, "--lrs", float, positive=True)
    if len({lr_name(v) for v in lrs}) != len(lrs):
        raise SystemExit(f"--lrs must list distinct values (6 significant digits), got {args.lrs!r}")
    chosen = parse_list(args.variants, "--variants", choices=VARIANTS, item="variant", distinct=True)
    chosen = [v for v in VARIANTS if v in chosen]
    if any(v != "nofuture" for v in chosen) and "nofuture" not in chosen:
        raise SystemExit("normal / editwm adapt the NoFuture scorer of their seed: add nofuture to --variants")
    if args.bootstrap < 1 or args.test_batch_size < 1:
        raise SystemExit("--bootstrap and --test-batch-size must be >= 1")
    return seeds, lrs, chosen


def lr_name(lr: float) -> str:
    """``1e-4`` -> ``"0.0001"`` (6 significant digits): the lr in directory names and tables; ``"-"`` for none."""
    return "-" if math.isnan(lr) else f"{lr:g}"


def run_dir(out: str | os.PathLike, variant: str, lr: float, seed: int) -> Path:
    """``out/<variant>/lr<lr>/seed<seed>``: the agents.train.scorer --out directory of one training."""
    return Path(out) / variant / f"lr{lr_name(lr)}" / f"seed{seed}"


def budget(args, variant: str) -> dict:
    """The epochs and scene caps of ``variant`` (NoFuture: --epochs ...; stage 4: --adapt-*, -1 meaning NoFuture's)."""
    if variant == "nofuture":
        return {"epochs": args.epochs, "max_scenes": args.max_scenes, "max_val_scenes": args.max_val_scenes}
    pick = lambda own, base: base if own < 0 else own  # noqa: E731
    return {"epochs": pick(args.adapt_epochs, args.epochs), "max_scenes": pick(args.adapt_max_scenes, args.max_scenes),
            "max_val_scenes": pick(args.adapt_max_val_scenes, args.max_val_scenes)}


def fingerprint(path: Path) -> str | None:
    """First 16 hex digits of the file's SHA-256; None when there is no such file."""
    return train_scorer.file_fingerprint(path) if path.is_file() else None


def train_argv(args, variant: str, lr: float, seed: int, out: Path) -> list[str]:
    """The agents.train.scorer command line of one training."""
    b = budget(args, variant)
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
            now = fingerprint(path)
            if cfg.get(key) != now:
                return "fresh", f"{key.replace('_sha256', '')} changed ({cfg.get(key)} -> {now})"
    epoch = int(cfg.get("epoch", 0))
    if epoch > targs.epochs:
        return "fresh", f"the existing run has {epoch} epochs, more than the {targs.epochs} asked for"
    if epoch == targs.epochs and best.is_file():
        return "skip", f"complete ({epoch} epochs, same arguments)"
    return "resume", f"continuing from epoch {epoch}"
