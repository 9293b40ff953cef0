r"""Stages 3 and 4 of the staged learning (docs/DESIGN.md section 6): the nine-head scorer without futures, then
adapted on futures.

    python -m agents.train.scorer nofuture --data data/default --features checkpoints/default/encoder/features \
        --preset default --out checkpoints/default/scorer
    python -m agents.train.scorer normal --world-model checkpoints/default/world_model/editwm.safetensors ...
    python -m agents.train.scorer editwm --world-model checkpoints/default/world_model/editwm.safetensors ...

* ``nofuture`` (stage 3) trains the scorer on the current scene only (``futures=None``), BCE per component against
  every candidate's own filtered sub-scores (``labels``, NaN masked), all K candidates of a scene in one step.
* ``normal`` / ``editwm`` (stage 4) start from ``<out>/nofuture.safetensors`` with a fresh future branch (P_f zero,
  so the scorer starts exactly as the no-future one) and adapt it on the futures of the frozen world model:
  ``Z^N`` (normal) or ``Z^E`` (editwm). Both read the same data, labels, seed, subset and schedule: they differ only
  in the futures. ``--adapt all`` (default) trains every weight; ``--adapt future`` only the future branch, so the
  no-future scorer's weights stay exactly as pretrained.

Validation after every epoch: the loss and the open-loop quality of the selection, the mean over validation scenes
of ``epdms[argmax predicted score]`` (with the oracle ``max epdms``, the pool mean and the expert for reference).
The best checkpoint (``--select``) has the lowest validation loss (ties: the higher selected EPDMS); ``--select
selected_epdms`` keeps the highest selected EPDMS instead (ties: the lower loss), the rule before 2026-12. Selected
EPDMS on expert-driven validation scenes is nearly saturated (0.941-0.952 over every epoch of the DAgger rounds'
scorers, oracle 0.956): its differences between epochs say little about driving, while the loss still measures
every component's calibration -- on DAgger round 3 the EPDMS rule kept the first epoch (0.9499 vs 0.9494, loss 0.128
vs 0.102), which then had at-fault collisions in 59 of 60 held-out episodes, the second epoch in 2 (README, "Three
on-policy rounds").

Files in ``--out`` (each .safetensors carries its JSON config, agents.editwm.checkpoint):

* ``nofuture.safetensors``, ``normal.safetensors``, ``editwm.safetensors``: best-validation scorers, config
  ``{"scorer": asdict(ScorerConfig), "variant", "stage" (3 | 4), "preset", "epoch", "metrics", "args"}`` and, for
  stage 4, ``"world_model"`` (its path), ``"world_model_sha256"`` (first 16 hex of the file's SHA-256),
  ``"world_model_alpha"``, ``"nofuture"`` and ``"nofuture_sha256"`` (the pretrained checkpoint it started from);
* ``<stage>_last.safetensors``: weights + AdamW state + epoch + history; rerunning a stage continues from it
  (``--fresh`` starts over);
* ``<stage>_loss.png``: loss and validation curves.

Every stage also runs data-parallel under ``torchrun`` (DistributedDataParallel, agents/train/distributed.py):

    torchrun --nproc_per_node 2 -m agents.train.scorer nofuture --batch-size 16 ...                # 2 CPU processes
    torchrun --nproc_per_node 8 -m agents.train.scorer editwm --device cuda --bf16 --batch-size 128 ...  # 8 GPUs

* ``--batch-size`` is the GLOBAL batch: every process walks the same seeded scene order and takes its contiguous
  share of each global batch, so N processes see what one process with the same ``--batch-size`` sees and train
  the same scorer up to float rounding (tests/test_distributed_scorer.py: 2 processes against 1). The loss is the
  mean BCE over the valid (non-NaN) labels of the whole global batch: each process's share is weighted by its
  valid-label count (all-reduced before the backward), so missing labels do not tilt the average.
* Validation sums (loss, per-component BCE, selected / oracle / mean / expert EPDMS, scene counts) are all-reduced,
  so every process computes the metrics of the whole validation split and the same best epoch.
* Only rank 0 writes checkpoints and plots and prints (progress bars off elsewhere). Resuming works as in one
  process: every rank reads ``<stage>_last.safetensors`` (``--out`` must be visible to all of them); stage 4 reads
  ``nofuture.safetensors`` and the world model on every rank.
* ``--device cuda`` under torchrun: each process takes GPU LOCAL_RANK (nccl); ``cuda:N`` is for one process.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset, Subset
from tqdm import tqdm

from agents.editwm import checkpoint
from agents.train import common, distributed
from agents.train.common import (StageArgs, autocast, file_fingerprint, init_command, make_optimizer, run_command,
                                 seed_everything, stage_cli, wrote)
from agents.train.distributed import is_main
from agents.editwm.presets import get_preset
from agents.editwm.scorer import COMPONENTS, PLAN_STEPS, Scorer, ScorerConfig, scorer_loss
from agents.editwm.world_model import WorldModel, load_world_model

__all__ = ["Args", "STAGES", "STAGE_FILES", "Setup", "setup", "train", "evaluate", "open_datasets", "main",
           "file_fingerprint", "seed_everything"]

STAGES = ("nofuture", "normal", "editwm")
STAGE_FILES = {s: f"{s}.safetensors" for s in STAGES}
STAGE_NUMBER = {"nofuture": 3, "normal": 4, "editwm": 4}
BATCH_KEYS = ("z_hist", "ego", "candidates", "labels", "epdms")  # what a step reads; expert_epdms if present
PRINTED = ("train/loss", "val/loss", "val/selected_epdms", "val/oracle_epdms")


@dataclass
class Args(StageArgs):
    """Train one stage of the scorer (the shared fields: agents.train.common.StageArgs)."""

    stage: str = "nofuture"
    """nofuture (stage 3) | normal | editwm (stage 4)."""
    out: str = "checkpoints/default/scorer"
    """Output directory of every stage's checkpoints and plots (stage 4 reads nofuture.safetensors here)."""
    world_model: str = "checkpoints/default/world_model/editwm.safetensors"
    """Frozen world model of stage 4 (agents.train.world_model editwm); normal uses its Normal predictor."""
    batch_size: int = 16
    """Scenes per step (all K candidates of each): the GLOBAL batch, split among torchrun's processes."""
    max_scenes: int = 0
    """Cap on fitting scenes per epoch (0: all): a fixed subset drawn with the seed, the same every epoch."""
    max_val_scenes: int = 0
    """Cap on validation scenes (0: all): a fixed, evenly spaced subset."""
    bf16: bool = False
    """Run the frozen world model under bfloat16 autocast (CPU or CUDA) when producing futures."""
    adapt: str = "all"
    """Stage 4 only: which weights adaptation trains, 'all' (the whole scorer) or 'future' (only the future branch,
    FutureAttention: the no-future scorer's weights stay exactly as pretrained, so the futures can only add to its
    decisions)."""
    select: str = "loss"
    """Which epoch <stage>.safetensors keeps: 'loss' (lowest validation BCE; ties: higher selected EPDMS) or
    'selected_epdms' (highest validation selected EPDMS; ties: lower loss)."""


# --select rule -> the key the best epoch maximises (lexicographically), from the validation metrics
SELECT_RULES = {"loss": lambda m: [-m["val/loss"], m["val/selected_epdms"]],
                "selected_epdms": lambda m: [m["val/selected_epdms"], -m["val/loss"]]}
LEGACY_SELECT = "selected_epdms"  # the rule of a <stage>_last checkpoint written before --select existed
ADAPT = ("all", "future")  # --adapt: the weights stage 4 trains


def check_select(rule: str) -> None:
    """ValueError naming the rules when ``rule`` is not one of :data:`SELECT_RULES`."""
    if rule not in SELECT_RULES:
        raise ValueError(f"--select must be one of {', '.join(SELECT_RULES)}; got {rule!r}")


def check_adapt(args: Args) -> None:
    """ValueError when ``--adapt`` is not one of :data:`ADAPT`, or asks stage 3 to train only a future branch."""
    if args.adapt not in ADAPT:
        raise ValueError(f"--adapt must be one of {', '.join(ADAPT)}; got {args.adapt!r}")
    if args.adapt != "all" and args.stage == "nofuture":
        raise ValueError("--adapt future is for stage 4 (normal, editwm): the no-future scorer has no future branch "
                         "to train on its own")


# ------------------------------------------------------------------------------------------------ data
def open_datasets(args: Args, splits: list[str]) -> dict:  # tests replace this name to inject datasets
    """Every labelled scene of ``splits``, those without a 4 s future included (agents.data.collect
    --keep-unfinished: the decisions before an on-policy collision are the scorer's most telling labels)."""
    return common.open_feature_datasets(args, splits, unfinished=True)


n_batches = common.n_batches


def fit_subset(ds: Dataset, args: Args) -> Dataset:
    """At most ``max_scenes`` scenes, drawn once with the seed (the same subset every epoch and every stage)."""
    if not args.max_scenes or args.max_scenes >= len(ds):
        return ds
    idx = torch.randperm(len(ds), generator=torch.Generator().manual_seed(args.seed))[:args.max_scenes]
    return Subset(ds, sorted(idx.tolist()))


def val_subset(ds: Dataset, args: Args) -> Dataset:
    """At most ``max_val_scenes`` evenly spaced scenes (a fixed subset, independent of the seed)."""
    n, m = len(ds), args.max_val_scenes
    if not m or m >= n:
        return ds
    return Subset(ds, ((torch.arange(m) * n) // m).tolist())


def check_dataset(ds: Dataset, split: str, cfg: ScorerConfig, args: Args, wm: WorldModel | None = None) -> None:
    """The first item has the keys and shapes the scorer (and the world model) expect; else a ValueError saying
    what arrived and what to change."""
    if len(ds) == 0:
        raise ValueError(f"the {split!r} split of {args.data} holds no scenes")
    item = ds[0]
    missing = [k for k in BATCH_KEYS if k not in item]
    if missing:
        raise ValueError(f"{split} scenes lack {missing}: the scorer needs encoder features (z_hist, pass "
                         f"--features) and labelled candidates (agents.data.collect)")
    z, cand, labels, epdms = item["z_hist"], item["candidates"], item["labels"], item["epdms"]
    if z.ndim != 3 or z.shape[1:] != (cfg.tokens, cfg.d):
        raise ValueError(f"{split} features z_hist are {tuple(z.shape)} (L, N, d); the {args.preset!r} scorer "
                         f"expects N = {cfg.tokens} tokens of width d = {cfg.d}: pass the --preset the encoder "
                         f"was trained with, or re-cache the features")
    K = cand.shape[0]
    if cand.shape != (K, PLAN_STEPS, 3) or labels.shape != (K, len(COMPONENTS)) or epdms.shape != (K,):
        raise ValueError(f"{split} scenes must hold candidates (K, {PLAN_STEPS}, 3), labels (K, 9), epdms (K,); "
                         f"got {tuple(cand.shape)}, {tuple(labels.shape)}, {tuple(epdms.shape)}")
    if item["ego"].shape != (cfg.ego_dim,):
        raise ValueError(f"{split} ego must be ({cfg.ego_dim},), got {tuple(item['ego'].shape)}")
    if wm is not None and z.shape[0] != wm.cfg.history:
        raise ValueError(f"{split} scenes carry {z.shape[0]} history frames, the world model {args.world_model} "
                         f"reads {wm.cfg.history}")


def _to_device(b: dict, args: Args) -> dict:
    return {k: b[k].to(args.device) for k in (*BATCH_KEYS, "expert_epdms") if k in b}


def batches(ds: Dataset, args: Args, shuffle: bool, epoch: int = 0):
    """Dicts of z_hist (B, L, N, d), ego (B, 8), candidates (B, K, 8, 3), labels (B, K, 9), epdms (B, K) (and
    expert_epdms (B,) where the dataset has it) on args.device (one process: the whole batch)."""
    return common.batches(ds, args, lambda b: _to_device(b, args), shuffle, epoch)


def train_batches(ds: Dataset, args: Args, epoch: int):
    """(n, total, batch) of :func:`agents.train.common.train_batches`, batches as :func:`batches`."""
    return common.train_batches(ds, args, epoch, lambda b: _to_device(b, args))


def eval_batches(ds: Dataset, args: Args):
    """This process's (non-empty) shares of the unshuffled batches; evaluation all-reduces their sums."""
    return common.eval_batches(ds, args, lambda b: _to_device(b, args))


# ------------------------------------------------------------------------------------------------ models
@dataclass
class Setup:
    """What a stage trains: the scorer (before any step), the frozen world model (stage 4) and the config saved
    with every checkpoint of the stage."""

    scorer: Scorer
    world_model: WorldModel | None
    config: dict


def _pretrained(args: Args, cfg: ScorerConfig) -> tuple[Scorer, dict]:
    path = Path(args.out) / STAGE_FILES["nofuture"]
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: stage {args.stage} adapts the pretrained no-future scorer; "
                                f"train it first with `python -m agents.train.scorer nofuture --out {args.out} "
                                f"--preset {args.preset}` (same --data / --features)")
    state, config = checkpoint.load(path)
    if config.get("variant") != "nofuture" or "scorer" not in config:
        raise ValueError(f"{path} is not a no-future scorer checkpoint (variant {config.get('variant')!r})")
    if config["scorer"] != dataclasses.asdict(cfg):
        raise ValueError(f"{path} was trained with ScorerConfig {config['scorer']}, --preset {args.preset} gives "
                         f"{dataclasses.asdict(cfg)}: pass the preset it was trained with")
    return Scorer.from_pretrained_no_future(state, cfg), {"nofuture": str(path), "nofuture_sha256":
                                                          file_fingerprint(path), "nofuture_epoch":
                                                          config.get("epoch")}


def _world_model(args: Args, cfg: ScorerConfig) -> tuple[WorldModel, dict]:
    path = Path(args.world_model)
    if not path.is_file():
        raise FileNotFoundError(f"world model {path} not found: train it with `python -m agents.train.world_model "
                                "editwm` (after normal and calibrate), or pass --world-model")
    wm, wm_config, _ = load_world_model(path, args.device)
    if (wm.cfg.d, wm.cfg.tokens) != (cfg.d, cfg.tokens):
        raise ValueError(f"world model {path} predicts {wm.cfg.tokens} tokens of width d = {wm.cfg.d}, the "
                         f"{args.preset!r} scorer reads {cfg.tokens} x {cfg.d}: pass the matching --preset or "
                         "--world-model")
    if args.stage == "editwm" and not bool(wm.correction.calibrated):
        raise ValueError(f"world model {path} holds no calibrated EditWM correction, so its Z^E would equal Z^N; "
                         "pass the output of `python -m agents.train.world_model editwm` (editwm.safetensors)")
    wm.eval().requires_grad_(False)
    return wm, {"world_model": str(path), "world_model_sha256": file_fingerprint(path),
                "world_model_alpha": float(wm.alpha), "world_model_stage": wm_config.get("stage")}


def setup(args: Args) -> Setup:
    """Seeds, then builds the stage's scorer: fresh (nofuture) or the pretrained no-future scorer with a fresh
    future branch, P_f zero (normal, editwm), with the frozen world model."""
    if args.stage not in STAGES:
        raise ValueError(f"stage must be one of {', '.join(STAGES)}, got {args.stage!r}")
    check_adapt(args)
    seed_everything(args.seed)
    cfg = ScorerConfig.from_preset(get_preset(args.preset))
    config = {"scorer": dataclasses.asdict(cfg), "variant": args.stage, "stage": STAGE_NUMBER[args.stage],
              "preset": args.preset}
    wm = None
    if args.stage == "nofuture":
        scorer = Scorer(cfg)
    else:
        scorer, info = _pretrained(args, cfg)
        wm, wm_info = _world_model(args, cfg)
        config.update(info, **wm_info, adapt=args.adapt)
        if args.adapt == "future":  # the optimizer (trainable parameters only) and DDP then skip the rest
            scorer.requires_grad_(False)
            scorer.future.requires_grad_(True)
    return Setup(scorer.to(args.device), wm, config)


def future_fn(wm: WorldModel | None, args: Args) -> Callable[[dict], Tensor | None]:
    """batch -> each candidate's future tokens (B, K, N, d) from the frozen world model (Z^N for normal, Z^E for
    editwm; float32), or None without a world model."""
    if wm is None:
        return lambda batch: None

    def futures(batch: dict) -> Tensor:
        with torch.no_grad(), autocast(args.device, args.bf16):
            z = wm.predict(batch["z_hist"], batch["ego"], batch["candidates"], corrected=args.stage == "editwm")
        z = z.float()  # (B, K, N, d)
        if not bool(torch.isfinite(z).all()):
            raise FloatingPointError(f"train_scorer {args.stage}: the world model {args.world_model} produced "
                                     f"non-finite futures{' under bf16' if args.bf16 else ''}")
        return z

    return futures


# ------------------------------------------------------------------------------------------------ evaluation
@torch.no_grad()
def evaluate(scorer: Scorer, ds: Dataset, args: Args, futures: Callable[[dict], Tensor | None]) -> dict[str, float]:
    """Validation loss (mean BCE over valid entries), per-component BCE, and the open-loop selection: mean over
    scenes of epdms[argmax predicted score] (selected), max epdms (oracle), mean epdms (a random pick) and the
    expert's EPDMS.

    Under torchrun each process evaluates its share of every batch and the sums are all-reduced, so every process
    returns the metrics of the whole of ``ds``."""
    scorer.eval()
    loss_sum, count = 0.0, 0
    comp_sum, comp_count = np.zeros(len(COMPONENTS)), np.zeros(len(COMPONENTS))
    sums = {"selected_epdms": 0.0, "oracle_epdms": 0.0, "mean_epdms": 0.0, "expert_epdms": 0.0}
    scenes, expert_scenes = 0, 0
    bad = None  # under torchrun: the first batch with a non-finite loss, raised on every rank after the loop
    for i, b in enumerate(eval_batches(ds, args)):
        logits = scorer(b["candidates"], b["z_hist"][:, -1], b["ego"], futures(b))  # (B, K, 9)
        loss, parts = scorer_loss(logits, b["labels"])
        if not math.isfinite(loss.item()):
            if distributed.world() == 1:
                raise FloatingPointError(f"train_scorer {args.stage}: non-finite validation loss at batch {i}")
            bad = i if bad is None else bad
        valid = (~torch.isnan(b["labels"])).sum(dim=(0, 1)).cpu().numpy()  # (9,)
        loss_sum += loss.item() * valid.sum()
        count += int(valid.sum())
        comp_sum += np.nan_to_num(np.array([parts[c] for c in COMPONENTS])) * valid
        comp_count += valid
        pick = scorer.score(logits).argmax(dim=1)  # (B,)
        epdms = b["epdms"]  # (B, K)
        sums["selected_epdms"] += epdms.gather(1, pick[:, None]).sum().item()
        sums["oracle_epdms"] += epdms.max(dim=1).values.sum().item()
        sums["mean_epdms"] += epdms.mean(dim=1).sum().item()
        if "expert_epdms" in b:
            sums["expert_epdms"] += b["expert_epdms"].sum().item()
            expert_scenes += len(epdms)
        scenes += len(epdms)
    if distributed.world() > 1:  # the sums over every process's shares (none inside the loop: a share may be empty)
        local = torch.tensor([float(bad is not None), loss_sum, count, *comp_sum, *comp_count, *sums.values(),
                              scenes, expert_scenes], dtype=torch.float64)
        total = distributed.all_reduce_sum(local).tolist()
        if total[0]:  # every rank raises (a lone raise would leave the others waiting in the next collective)
            where = f"at batch {bad}" if bad is not None else "on another process"
            raise FloatingPointError(f"train_scorer {args.stage}: non-finite validation loss {where}")
        loss_sum, count, c = total[1], round(total[2]), len(COMPONENTS)
        comp_sum, comp_count = np.array(total[3:3 + c]), np.array(total[3 + c:3 + 2 * c])
        sums = dict(zip(sums, total[3 + 2 * c:3 + 2 * c + len(sums)]))
        scenes, expert_scenes = round(total[-2]), round(total[-1])
    if not scenes:
        raise ValueError("no validation scenes")
    metrics = {"val/loss": loss_sum / max(count, 1)}
    metrics.update({f"val/{k}": v / scenes for k, v in sums.items() if k != "expert_epdms"})
    if expert_scenes:
        metrics["val/expert_epdms"] = sums["expert_epdms"] / expert_scenes
    metrics.update({f"val/bce/{c}": (s / n if n else math.nan) for c, s, n in zip(COMPONENTS, comp_sum, comp_count)})
    metrics["val/scenes"] = scenes
    return metrics


# ------------------------------------------------------------------------------------------------ checkpoints
def save_resume(path: Path, scorer: Scorer, opt: torch.optim.Optimizer, state: dict, config: dict,
                args: Args) -> None:
    tensors, skeleton = common.optimizer_tensors(opt)
    checkpoint.save(path, {**scorer.state_dict(), **tensors},
                    {**config, **state, "optim": skeleton, "args": dataclasses.asdict(args)})


def try_resume(path: Path, scorer: Scorer, opt: torch.optim.Optimizer, config: dict, args: Args) -> dict | None:
    """Restores scorer weights and optimizer from ``path``; returns its state (epoch, best, history) or None."""
    return common.try_resume(path, args.fresh, lambda p: _restore(p, scorer, opt, config))


def _restore(path: Path, scorer: Scorer, opt: torch.optim.Optimizer, config: dict) -> dict:
    """Loads the weights and optimizer state of the ``<stage>_last`` checkpoint ``path`` after checking that it
    continues this run (same ScorerConfig, NoFuture start and world model); returns its config."""
    saved, last = checkpoint.load(path)
    if last.get("scorer") != config["scorer"]:
        raise ValueError(f"{path} was trained with ScorerConfig {last.get('scorer')}, not {config['scorer']}; "
                         "use another --out or --fresh")
    for key in ("nofuture_sha256", "world_model_sha256"):
        if last.get(key) != config.get(key):
            raise ValueError(f"{path} continues a run on another {key.replace('_sha256', '')} checkpoint "
                             f"({last.get(key)}, now {config.get(key)}); rerun with --fresh")
    if "adapt" in config and last.get("adapt", "all") != config["adapt"]:  # written before --adapt: all
        raise ValueError(f"{path} continues a stage-4 run with --adapt {last.get('adapt', 'all')}, not "
                         f"{config['adapt']}: pass that, or --fresh")
    own = scorer.state_dict()
    scorer.load_state_dict({k: saved[k] for k in own})
    opt.load_state_dict(checkpoint.unflatten_state({k: v for k, v in saved.items() if k not in own},
                                                   last["optim"]))
    return last


def plot_curves(history: dict[str, list[float]], path: Path, title: str) -> None:
    """Loss curves (log scale) and the validation selection's EPDMS, per epoch."""
    styles = {"train/loss": "-o", "val/loss": "-o", "val/selected_epdms": "-o", "val/oracle_epdms": "--",
              "val/expert_epdms": ":", "val/mean_epdms": "-."}
    curves = {k: (history[k], style) for k, style in styles.items() if k in history}
    common.plot_curves([common.Panel({k: v for k, v in curves.items() if "loss" in k}, "BCE", title, log=True),
                        common.Panel({k: v for k, v in curves.items() if "epdms" in k}, "EPDMS",
                                     "open-loop selection (validation)")], path)


# ------------------------------------------------------------------------------------------------ training
def global_loss(loss: Tensor, labels: Tensor, n: int) -> tuple[float, float]:
    """(value, scale) for this process's share of a global batch, ``loss`` its mean BCE over its V_r valid labels
    (``n`` = 0: the stand-in of an empty share, no labels). ``value``: the global batch's mean BCE (the same on
    every rank, so all raise together on a non-finite one); ``scale`` = world x V_r / V (V: the valid labels of the
    global batch): DDP's average of the gradients of ``loss x scale`` is the gradient of the global mean BCE.
    One process: (loss.item(), 1.0), no communication."""
    if distributed.world() == 1:
        return loss.item(), 1.0
    mine = float((~torch.isnan(labels)).sum()) if n else 0.0
    every, value = distributed.all_reduce_sum(torch.tensor([mine, loss.item() * mine], dtype=torch.float64)).tolist()
    if not every:  # no valid label in the whole batch: every share's loss is 0 (scorer_loss clamps the count)
        return value, 0.0
    return value / every, distributed.loss_scale(mine, every)


def train(args: Args, fit: Dataset, val: Dataset) -> Path:
    """One stage: epochs of BCE steps on ``fit`` (subset), validation on ``val`` (subset) after each, the best
    checkpoint by ``args.select`` (:data:`SELECT_RULES`) and the last state for resuming. Returns the best
    checkpoint.

    Under torchrun every process runs this on its share of each global batch through DDP (see the module
    docstring); the logged losses and validation metrics are those of the global batches and the whole split."""
    run = setup(args)
    scorer, config = run.scorer, run.config
    cfg = scorer.cfg
    for split, ds in ((args.fit_split, fit), (args.val_split, val)):
        check_dataset(ds, split, cfg, args, run.world_model)
    fit, val = fit_subset(fit, args), val_subset(val, args)
    futures = future_fn(run.world_model, args)
    # DDP under torchrun (the scorer itself in one process); the no-future stage never uses the future branch,
    # whose gradients then stay None, as in one process
    net = distributed.wrap(scorer, args.device, find_unused_parameters=args.stage == "nofuture")
    out = Path(args.out)
    if is_main():
        out.mkdir(parents=True, exist_ok=True)
    best_path, last = out / STAGE_FILES[args.stage], out / f"{args.stage}_last.safetensors"
    opt = make_optimizer(scorer, args)
    check_select(args.select)
    state = try_resume(last, scorer, opt, config, args) or {"epoch": 0, "best": None, "history": {}}
    kept_by = state.setdefault("select", LEGACY_SELECT if state["epoch"] else args.select)
    if kept_by != args.select:
        raise ValueError(f"{last} continues a run that kept its best epoch by --select {kept_by}, not "
                         f"{args.select}: pass that, or --fresh")
    for epoch in range(state["epoch"], args.epochs):
        start = time.perf_counter()
        net.train()  # the scorer itself in one process
        total, count = 0.0, 0
        bar = tqdm(train_batches(fit, args, epoch), total=n_batches(fit, args),
                   desc=f"{args.stage} {epoch + 1}/{args.epochs}", leave=False, disable=not is_main())
        for i, (n, _, b) in enumerate(bar):
            z = futures(b)  # (B, K, N, d) or None; frozen world model, no gradient
            logits = net(b["candidates"], b["z_hist"][:, -1], b["ego"], z)  # (B, K, 9)
            loss, _ = scorer_loss(logits, b["labels"])  # NaN labels are masked inside
            value, scale = global_loss(loss, b["labels"], n)  # the global batch's loss; one process: as is
            if not math.isfinite(value):
                raise FloatingPointError(f"train_scorer {args.stage}: non-finite loss {value} at epoch "
                                         f"{epoch + 1}, batch {i}: check the labels and features, or lower --lr")
            opt.zero_grad(set_to_none=True)
            (loss if scale == 1.0 else loss * scale).backward()
            norm = torch.nn.utils.clip_grad_norm_(scorer.parameters(), args.grad_clip)
            if not math.isfinite(norm.item()):
                raise FloatingPointError(f"train_scorer {args.stage}: non-finite gradient norm at epoch "
                                         f"{epoch + 1}, batch {i}")
            opt.step()
            total, count = total + value, count + 1
            bar.set_postfix(loss=f"{total / count:.4f}")
        metrics = {"train/loss": total / max(count, 1), **evaluate(scorer, val, args, futures)}
        for k, v in metrics.items():
            state["history"].setdefault(k, []).append(v)
        state["epoch"] = epoch + 1
        key = SELECT_RULES[args.select](metrics)  # higher is better, lexicographically
        # the metrics are all-reduced, so every rank takes the same decision; rank 0's is the one written
        if state["best"] is None or key > state["best"]:
            state["best"] = key
            if is_main():
                checkpoint.save(best_path, scorer.state_dict(), {**config, "epoch": epoch + 1, "metrics": metrics,
                                                                 "args": dataclasses.asdict(args)})
        if is_main():
            save_resume(last, scorer, opt, state, config, args)
            plot_curves(state["history"], out / f"{args.stage}_loss.png", f"scorer {args.stage}: {args.preset}")
            print(f"{args.stage} epoch {epoch + 1}/{args.epochs}: "
                  + ", ".join(f"{k} {metrics[k]:.4f}" for k in PRINTED)
                  + f", val/mean_epdms {metrics['val/mean_epdms']:.4f} ({time.perf_counter() - start:.0f} s)"
                  + (" *" if state["best"] == key else ""))
    distributed.barrier()  # rank 0's checkpoints exist before any rank reads them (stage 4 reads nofuture)
    return best_path


def parse_args(argv=None) -> Args:
    args = stage_cli(Args, STAGES, argv, __doc__)
    try:
        check_select(args.select)  # before any data is read
        check_adapt(args)
    except ValueError as e:
        raise SystemExit(str(e)) from e
    return args


def main(argv=None) -> Path:
    """One stage; under torchrun every process runs this (the process group is joined here, left at exit)."""
    args = parse_args(argv)
    init_command(args)
    ds = open_datasets(args, [args.fit_split, args.val_split])
    return wrote(train(args, ds[args.fit_split], ds[args.val_split]))


if __name__ == "__main__":
    run_command(main)
