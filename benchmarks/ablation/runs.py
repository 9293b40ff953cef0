"""Trainings of the ablation (benchmarks.ablation): one :class:`Run` per (variant, lr, seed), trained, resumed or
skipped through agents.train.scorer, and :class:`Trainings`, which runs them in the design's order (the lr search
per variant, NoFuture first, then the remaining seeds at the chosen lr) and records failures and notes."""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from agents.editwm import checkpoint
from agents.train import scorer as train_scorer
from benchmarks.ablation.plan import fingerprint, lr_name, plan_training, run_dir, train_argv

__all__ = ["Run", "Trainings", "link_start", "do_training", "choose_lr", "failure"]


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


def link_start(src: Path, dst: Path) -> None:
    """Make ``dst`` the NoFuture checkpoint ``src`` (hard link, else a copy), unless it already holds its bytes.
    train_scorer writes checkpoints by atomic rename, so a later retraining of ``src`` breaks the link instead of
    changing ``dst`` under a finished stage-4 run (plan_training then sees the new SHA-256 and retrains)."""
    if dst.is_file() and (os.path.samefile(src, dst) or fingerprint(src) == fingerprint(dst)):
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


def do_training(args, run: Run, start: Path | None) -> Run:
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
                                              != fingerprint(start)):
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


def failure(phase: str, run: Run, e: BaseException | str) -> dict:
    error = e if isinstance(e, str) else f"{type(e).__name__}: {e}"
    return {"phase": phase, "variant": run.variant, "lr": lr_name(run.lr), "seed": run.seed,
            "status": run.status if phase == "train" else "failed", "error": error}


class Trainings:
    """Every training of one ablation and what became of it: ``runs`` in order, ``chosen`` lr per variant,
    ``finals`` (variant -> seed -> the run at the chosen lr), the lr-search runs ``search``, and the
    ``failures`` / ``notes`` the report carries."""

    def __init__(self, args, seeds: list[int], lrs: list[float], variants: list[str]):
        self.args, self.seeds, self.lrs, self.variants = args, seeds, lrs, variants
        self.out = Path(args.out)
        self.runs: list[Run] = []
        self.failures: list[dict] = []
        self.notes: list[str] = []
        self.chosen: dict[str, float | None] = {}
        self.finals: dict[str, dict[int, Run]] = {v: {} for v in variants}
        self.search: dict[str, list[Run]] = {}
        self._bar = None

    def start_of(self, seed: int) -> Path | None:
        """The NoFuture checkpoint of ``seed`` at NoFuture's chosen lr (the start of stage-4 runs), if it exists."""
        r = self.finals["nofuture"].get(seed)
        return Path(r.checkpoint) if r is not None and r.ok and r.checkpoint else None

    def run_all(self) -> None:
        """The lr search of every variant (NoFuture first: its runs are the stage-4 starts), each followed by
        the variant's remaining seeds at its chosen lr."""
        args = self.args
        later = [s for s in self.seeds if s != args.lr_seed]
        self._bar = tqdm(total=len(self.variants) * (len(self.lrs) + len(later)), desc="ablation runs", unit="run",
                         disable=not args.progress)
        purpose = "lr_search+seed" if args.lr_seed in self.seeds else "lr_search"
        for variant in self.variants:
            self.search[variant] = [self.execute(variant, lr, args.lr_seed, purpose) for lr in self.lrs]
            self.chosen[variant] = choose_lr(self.search[variant])
            if self.chosen[variant] is not None:
                self.finals[variant][args.lr_seed] = next(r for r in self.search[variant]
                                                          if r.lr == self.chosen[variant])
            for seed in later:
                self.finals[variant][seed] = self.execute(variant, self.chosen[variant], seed, "seed")
        self._bar.close()

    def execute(self, variant: str, lr: float | None, seed: int, purpose: str) -> Run:
        """One training (or its blocked / missing record), logged and appended to ``runs``."""
        args = self.args
        run = Run(variant, lr if lr is not None else float("nan"), seed, "", purpose)
        start = self.start_of(seed) if variant != "nofuture" else None
        if lr is None:
            run.status, run.error = "blocked", f"no learning rate chosen for {variant} (no lr-search run succeeded)"
        elif variant != "nofuture" and start is None and not args.skip_train:
            run.status = "blocked"
            run.error = f"no NoFuture start for seed {seed} (its training failed or is missing)"
        else:
            run.dir = str(run_dir(self.out, variant, lr, seed))
            self._bar.set_description(f"ablation {variant} lr {lr_name(lr)} seed {seed}")
            do_training(args, run, start)
        if run.status == "failed" or (run.status == "blocked" and not args.skip_train):
            self.failures.append(failure("train", run, run.error or run.status))
        elif run.status in ("missing", "blocked"):
            self.notes.append(f"{variant} lr {lr_name(run.lr)} seed {seed}: {run.error or run.reason}")
        elif run.status == "existing" and not run.complete:
            self.notes.append(f"{variant} lr {lr_name(lr)} seed {seed}: checkpoint INCOMPLETE ({run.reason}); "
                              "used as is")
        self._bar.write(f"{variant} lr {lr_name(run.lr)} seed {seed}: {run.status}"
                        + (f" ({run.seconds:.0f} s)" if run.seconds else "")
                        + (f", val selected EPDMS {run.val['selected_epdms']:.4f}" if run.val else "")
                        + (f": {run.error}" if run.error else ""))
        self._bar.update(1)
        self.runs.append(run)
        return run

    def to_evaluate(self) -> list[Run]:
        """The runs at the chosen lrs, on the training seeds, that have a checkpoint."""
        return [self.finals[v][seed] for v in self.variants for seed in self.seeds
                if seed in self.finals[v] and self.finals[v][seed].ok and self.chosen.get(v) == self.finals[v][seed].lr]
