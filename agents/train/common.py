"""What the training commands share: argument bases, seeding, the optimiser, batching over cached features,
resuming, autocast, weight fingerprints and loss curves.

``agents.train.encoder`` (stage 0), ``agents.train.world_model`` (stages 1-2) and ``agents.train.scorer``
(stages 3-4) import these; none of them imports another. Every helper that walks a dataset works in one process
and under ``torchrun`` (agents/train/distributed.py): one process takes the whole global batch, N processes each
take their contiguous share of it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import math
import random
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from agents.cli import dataclass_parser, run_cli
from agents.train import distributed
from agents.train.distributed import ShardedBatches, is_main

__all__ = ["TrainArgs", "StageArgs", "Panel", "run_command", "wrote", "seed_everything", "make_optimizer", "autocast", "init_command",
           "stage_cli", "check_args", "open_feature_datasets", "n_batches", "batches", "train_batches", "eval_batches",
           "try_resume", "optimizer_tensors", "weights_sha256", "file_fingerprint", "plot_curves", "RESUME_KEYS"]

RESUME_KEYS = ("epoch", "best", "history")  # what a ``<stage>_last`` checkpoint carries besides weights
OPTIONAL_RESUME_KEYS = ("select",)  # carried where the stage has them (the scorer's best-epoch rule)


@dataclass
class TrainArgs:
    """Arguments of every training command (encoder, world model, scorer)."""

    seed: int = 0
    """Seeds the initialisation and the batch order."""
    threads: int = 0
    """torch intra-op threads (0: torch's default, one per core)."""
    device: str = "cpu"
    """cpu | cuda (or cuda:N); under torchrun cuda, each process on GPU LOCAL_RANK (nccl)."""
    bf16: bool = False
    """bfloat16 autocast for the forward passes (CPU or CUDA); weights, optimizer state and losses stay float32."""
    fresh: bool = False
    """Ignore the resumable checkpoint and start over."""


@dataclass
class StageArgs(TrainArgs):
    """Arguments of the staged commands that train on cached encoder features (world model, scorer)."""

    stage: str = ""
    """Which stage to run (the positional argument)."""
    data: str = "data/default"
    """Collection directory (agents.data.collect); several comma-separated for on-policy rounds: the base first
    (its val split validates), then rounds (agents.data.collect --driver ... --round R) whose fit scenes join."""
    features: str = "checkpoints/default/encoder/features"
    """Encoder feature directory (agents.train.encoder --cache-only)."""
    verify: bool = True
    """Check every data shard's SHA-256 against the collection's manifest first (--no-verify skips it)."""
    preset: str = "default"
    """Model sizes (agents.editwm.presets): debug | default | paper."""
    out: str = ""
    """Output directory of every stage's checkpoints and plots."""
    epochs: int = 10
    """Training epochs; a rerun with more epochs continues."""
    batch_size: int = 16
    """Scenes per step: the GLOBAL batch, split among torchrun's processes."""
    lr: float = 2e-4
    """AdamW learning rate."""
    weight_decay: float = 0.01
    """AdamW weight decay (matrices only; biases, norms and other parameters of dim < 2 undecayed)."""
    grad_clip: float = 1.0
    """Gradient-norm clip."""
    fit_split: str = "fit"
    val_split: str = "val"
    num_workers: int = 0
    """DataLoader workers."""
    max_batches: int = 0
    """Cap on batches per epoch and per evaluation (0: all); for smoke runs."""


def run_command(main: Callable[[], Any]) -> None:
    """A training command's ``__main__``: run ``main()`` (bad input ends in one line: agents.cli.run_cli) and leave
    torchrun's process group however it ends."""
    try:
        run_cli(main)
    finally:
        distributed.cleanup()


def wrote(path: Path) -> Path:
    """After a stage: every process waits for rank 0's files (a no-op in one process); rank 0 says where they are."""
    distributed.barrier()
    if is_main():
        print(f"wrote {path}")
    return path


def seed_everything(seed: int) -> None:
    """Seed Python's, numpy's and torch's global generators."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def make_optimizer(module: torch.nn.Module, args, split_decay: bool = True) -> torch.optim.AdamW:
    """AdamW over ``module``'s trainable parameters with ``args.lr`` and ``args.weight_decay``; ``split_decay``:
    decay only matrices (dim >= 2), not biases, norms and embeddings of dim < 2."""
    params = [p for p in module.parameters() if p.requires_grad]
    if not split_decay:
        return torch.optim.AdamW(params, lr=args.lr, weight_decay=args.weight_decay)
    groups = [{"params": [p for p in params if p.dim() >= 2], "weight_decay": args.weight_decay},
              {"params": [p for p in params if p.dim() < 2], "weight_decay": 0.0}]
    return torch.optim.AdamW(groups, lr=args.lr)


def autocast(device: torch.device | str, enabled: bool):
    """bfloat16 autocast on ``device``'s type (cpu / cuda) when ``enabled``, else a no-op context."""
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16) if enabled else contextlib.nullcontext()


def init_command(args: TrainArgs) -> None:
    """Start of a staged command: join the process group under torchrun, deterministic algorithms (warn only),
    ``--threads``."""
    distributed.init(args.device)
    torch.use_deterministic_algorithms(True, warn_only=True)
    if args.threads:
        torch.set_num_threads(args.threads)


def stage_cli(cls, stages, argv=None, description: str | None = None):
    """Parse ``argv`` into ``cls`` with the stage as the positional argument (one of ``stages``), checked by
    :func:`check_args`."""
    p = dataclass_parser(cls, description, exclude=("stage",))
    p.add_argument("stage", choices=list(stages), help="which stage to run")
    return check_args(cls(**vars(p.parse_args(argv))))


def check_args(args: TrainArgs) -> TrainArgs:
    """A training command's flags, checked before any work (SystemExit naming the flag): counts are integers >= 0
    (``--batch-size`` >= 1), numbers are finite and >= 0 (``--lr`` > 0), ``--preset`` is a known preset."""
    from agents.editwm.presets import get_preset

    for f in dataclasses.fields(args):
        v, flag = getattr(args, f.name), "--" + f.name.replace("_", "-")
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        if not (math.isfinite(v) and v >= 0):
            raise SystemExit(f"{flag} must be a finite number >= 0, got {v}")
    if getattr(args, "batch_size", 1) < 1:
        raise SystemExit(f"--batch-size must be >= 1, got {args.batch_size}")
    if getattr(args, "lr", 1.0) <= 0:
        raise SystemExit(f"--lr must be > 0, got {args.lr}")
    if hasattr(args, "preset"):
        get_preset(args.preset)  # PresetError: one line by run_cli
    return args


def open_feature_datasets(args: StageArgs, splits: list[str], unfinished: bool = False) -> dict[str, Dataset]:
    """SceneDatasets (encoder features, no images) of ``splits``; a clear error when the features are missing.
    ``unfinished``: also the scenes without a 4 s future (SceneDataset's ``unfinished``; a scorer's labels)."""
    from agents.data.dataset import SceneDataset, aggregate, data_roots

    if not Path(args.features).is_dir():
        raise FileNotFoundError(f"feature directory {args.features} not found: cache the encoder features with "
                                f"`python -m agents.train.encoder --data {args.data} --cache-only` (or pass "
                                "--features)")
    roots = data_roots(args.data)
    cf = getattr(args, "counterfactuals", 0)
    if cf < 0:
        raise SystemExit(f"--counterfactuals must be >= 0, got {cf}")
    return {s: aggregate(roots, s, lambda r, s=s: SceneDataset(r, s, features=args.features, load_images=False,
                                                               verify=args.verify, counterfactuals=cf,
                                                               unfinished=unfinished))
            for s in splits}


# ------------------------------------------------------------------------------------------------ batches
Convert = Callable[[dict], Any]  # a collated batch (dict of (B, ...) tensors) -> what a step reads, on the device


def n_batches(ds: Dataset, args) -> int:
    """Batches of ``args.batch_size`` scenes in ``ds``, capped by ``args.max_batches`` (0: no cap)."""
    n = math.ceil(len(ds) / args.batch_size)
    return min(n, args.max_batches) if args.max_batches else n


def _scenes(batch: dict) -> int:
    return len(next(iter(batch.values())))


def batches(ds: Dataset, args, convert: Convert, shuffle: bool, epoch: int = 0) -> Iterator:
    """``convert`` of every batch of one process (the whole batch), shuffled with seed ``args.seed + epoch``."""
    gen = torch.Generator().manual_seed(args.seed + epoch)
    loader = DataLoader(ds, batch_size=args.batch_size, shuffle=shuffle, generator=gen, num_workers=args.num_workers)
    total = n_batches(ds, args)
    for i, b in enumerate(loader):
        if i == total:
            break
        yield convert(b)


def train_batches(ds: Dataset, args, epoch: int, convert: Convert) -> Iterator[tuple[int, int, Any]]:
    """(n, total, batch): this process's share of every shuffled global batch, with its real scenes n of the
    global batch's total (n = total in one process; n = 0 for the one-scene stand-in of an empty share, to be
    weighted 0)."""
    if distributed.world() == 1:
        yield from batches(ds, args, lambda b: (_scenes(b), _scenes(b), convert(b)), shuffle=True, epoch=epoch)
        return
    sampler = ShardedBatches(len(ds), args.batch_size, True, args.seed + epoch, args.max_batches, pad=True)
    loader = DataLoader(ds, batch_sampler=sampler, num_workers=args.num_workers, generator=torch.Generator())
    for (n, total), b in zip(sampler.sizes, loader):
        yield n, total, convert(b)


def eval_batches(ds: Dataset, args, convert: Convert) -> Iterator:
    """This process's (non-empty) shares of the unshuffled batches; evaluation all-reduces their sums."""
    if distributed.world() == 1:
        yield from batches(ds, args, convert, shuffle=False)
        return
    sampler = ShardedBatches(len(ds), args.batch_size, False, args.seed, args.max_batches, pad=False)
    for b in DataLoader(ds, batch_sampler=sampler, num_workers=args.num_workers, generator=torch.Generator()):
        yield convert(b)


# ------------------------------------------------------------------------------------------------ checkpoints
def try_resume(path: Path, fresh: bool, restore: Callable[[Path], dict]) -> dict | None:
    """The training state (:data:`RESUME_KEYS`: epoch, best, history) of the ``<stage>_last`` checkpoint ``path``
    after ``restore(path)`` has loaded its weights and optimizer state (and checked that it continues this run,
    raising ValueError otherwise) and returned its config; None with ``fresh`` or without the file."""
    if fresh or not path.is_file():
        return None
    config = restore(path)
    if is_main():
        print(f"resuming {path} at epoch {config['epoch']}")
    return {**{k: config[k] for k in RESUME_KEYS}, **{k: config[k] for k in OPTIONAL_RESUME_KEYS if k in config}}


def optimizer_tensors(opt: torch.optim.Optimizer, prefix: str = "optim") -> tuple[dict[str, torch.Tensor], Any]:
    """The optimizer state as flat tensors named ``<prefix>.*`` and the JSON skeleton that restores it."""
    from agents.editwm.checkpoint import flatten_state

    return flatten_state(opt.state_dict(), prefix=prefix)


def weights_sha256(module: torch.nn.Module) -> str:
    """SHA-256 (hex) of a module's weights, names and bytes in name order."""
    h = hashlib.sha256()
    for k, v in sorted(module.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def file_fingerprint(path: str | Path) -> str:
    """First 16 hex digits of the SHA-256 of a file's bytes: ties a checkpoint to the exact file it read."""
    from agents.data.integrity import file_sha256

    return file_sha256(path)[:16]


# ------------------------------------------------------------------------------------------------ plots
@dataclass
class Panel:
    """One panel of :func:`plot_curves`: per-epoch curves by name, each with its matplotlib format."""

    curves: dict[str, tuple[list[float], str]]
    ylabel: str
    title: str
    log: bool = False


def plot_curves(panels: list[Panel], path: Path) -> None:
    """Per-epoch curves (x = epoch 1, 2, ...), one panel each, side by side, saved to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, axes = plt.subplots(1, len(panels), figsize=(6 if len(panels) == 1 else 5 * len(panels), 4), squeeze=False)
    for ax, panel in zip(axes[0], panels):
        for name, (values, style) in panel.curves.items():
            ax.plot(range(1, len(values) + 1), values, style, label=name)
        ax.set(xlabel="epoch", ylabel=panel.ylabel, title=panel.title, yscale="log" if panel.log else "linear")
        ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
