"""Data-parallel training under ``torchrun``: a few helpers on torch.distributed, no-ops in a single process.

    torchrun --nproc_per_node 4 -m agents.train.world_model normal --batch-size 64 ...     # 4 processes, one machine
    torchrun --nnodes 2 --nproc_per_node 8 --rdzv-backend c10d --rdzv-endpoint <head>:29500 \
        -m agents.train.world_model normal --device cuda --batch-size 256 ...              # 2 machines x 8 GPUs

The scheme (DistributedDataParallel, one process per core or GPU):

* :func:`init` joins the process group that torchrun describes in the environment (RANK, WORLD_SIZE, LOCAL_RANK,
  MASTER_ADDR, MASTER_PORT): gloo on CPU, nccl on CUDA (each process on GPU LOCAL_RANK). Without torchrun
  (WORLD_SIZE unset or 1) nothing happens and every helper below is a no-op, so a plain ``python -m`` run is
  exactly the single-process program.
* Every rank walks the same seeded order of scenes, cut into the same GLOBAL batches a single process with
  ``batch_size = global`` would see (:func:`global_batches`, torch's own DataLoader order); each rank takes its
  contiguous share of every global batch (:func:`share`, :class:`ShardedBatches`). A rank whose share of a short
  last batch is empty computes one scene with weight 0, because every rank must take part in every backward.
* The loss of a rank's share is a mean over its scenes; scaled by ``world x share / global`` (:func:`loss_scale`)
  and averaged by DDP, the gradient is the gradient of the global batch mean. So N processes train the model one
  process would, up to float rounding (tests/test_distributed.py checks 2 processes against 1).
* :func:`wrap` puts the trainable module in DDP (frozen parameters are left out: DDP only syncs parameters with
  ``requires_grad``); ``method=`` wraps a module whose training call is not ``forward`` (``NormalPredictor.rollout``).
* Statistics are sums all-reduced over ranks (:func:`all_reduce_sum`, :func:`all_reduce_mean`), or gathered where a
  statistic needs every value (:func:`all_gather_cat`, e.g. a percentile). Only rank 0 writes, plots and prints
  (:func:`is_main`); :func:`barrier` before a rank reads what rank 0 wrote.

Adopting it in another trainer (e.g. agents/train/scorer.py; agents/train/world_model.py is the worked example:
``train_batches``, ``eval_batches``, ``train_loop``) takes a few lines:

    from agents.train import distributed
    distributed.init(args.device)                      # first thing in main(); distributed.cleanup() at exit
    net = distributed.wrap(scorer, args.device)        # the training step calls net(...), not scorer(...)
    sampler = distributed.ShardedBatches(len(ds), args.batch_size, shuffle=True, seed=args.seed + epoch)
    for (n, total), batch in zip(sampler.sizes, DataLoader(ds, batch_sampler=sampler)):
        (loss_of(net, batch) * distributed.loss_scale(n, total)).backward()
    # validation: ShardedBatches(..., shuffle=False, pad=False); sums = distributed.all_reduce_sum(sums)
    if distributed.is_main(): save(...); print(...)    # and tqdm(..., disable=not distributed.is_main())

At world size 1 train_world_model keeps its original DataLoader path, so single-process results stay bit-identical
to what they were before this module existed.

Checkpoint directories must be on a filesystem every rank sees (every rank reads ``<stage>_last`` to resume).
"""

from __future__ import annotations

import inspect
import os

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader

__all__ = ["init", "cleanup", "is_main", "rank", "world", "barrier", "all_reduce_sum", "all_reduce_mean",
           "all_gather_cat", "global_batches", "share", "ShardedBatches", "loss_scale", "wrap"]


def init(device: str = "cpu") -> str:
    """Join torchrun's process group (gloo for a CPU ``device``, nccl for CUDA) once; returns the device string
    this process should use (unchanged: with CUDA, ``"cuda"`` means GPU LOCAL_RANK, which this sets current).
    A no-op returning ``device`` when WORLD_SIZE is unset or 1, or when the group already exists."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1 or dist.is_initialized():
        return device
    cuda = device.startswith("cuda")
    if cuda:
        if device != "cuda":
            raise ValueError(f"under torchrun use --device cuda (each process takes GPU LOCAL_RANK), not {device}")
        if not torch.cuda.is_available():
            raise RuntimeError(f"--device {device} under torchrun, but torch sees no CUDA device")
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    dist.init_process_group("nccl" if cuda else "gloo")
    return device


def cleanup() -> None:
    """Leave the process group (no-op without one)."""
    if dist.is_initialized():
        dist.destroy_process_group()


def rank() -> int:
    return dist.get_rank() if dist.is_initialized() else 0


def world() -> int:
    return dist.get_world_size() if dist.is_initialized() else 1


def is_main() -> bool:
    """True on rank 0 (and in a single process): the one that writes checkpoints, plots and prints."""
    return rank() == 0


def barrier() -> None:
    if world() > 1:
        dist.barrier()


def _comm_device() -> torch.device:
    """Where collectives' tensors must live: the current GPU for nccl, the CPU for gloo."""
    if dist.get_backend() == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def all_reduce_sum(x):
    """The sum over ranks of a float or a tensor (same shape on every rank); returns the same type (a tensor on
    the input's device). In a single process ``x`` itself comes back."""
    if world() == 1:
        return x
    if not isinstance(x, torch.Tensor):
        return all_reduce_sum(torch.tensor(float(x), dtype=torch.float64)).item()
    t = x.detach().to(_comm_device(), copy=True)
    dist.all_reduce(t)
    return t.to(x.device)


def all_reduce_mean(x):
    """The mean over ranks of a float or a tensor (a float tensor); ``x`` itself in a single process."""
    if world() == 1:
        return x
    return all_reduce_sum(x) / world()


def all_gather_cat(x: torch.Tensor) -> torch.Tensor:
    """Every rank's ``x`` (S_r, ...) concatenated in rank order (sum S_r, ...); S_r may differ between ranks.
    ``x`` itself in a single process."""
    if world() == 1:
        return x
    dev = _comm_device()
    sizes = [torch.zeros((), dtype=torch.int64, device=dev) for _ in range(world())]
    dist.all_gather(sizes, torch.tensor(x.shape[0], dtype=torch.int64, device=dev))
    sizes = [int(s) for s in sizes]
    padded = x.new_zeros((max(sizes), *x.shape[1:]), device=dev)
    padded[:x.shape[0]] = x.to(dev)
    parts = [torch.empty_like(padded) for _ in sizes]
    dist.all_gather(parts, padded)
    return torch.cat([p[:s] for p, s in zip(parts, sizes)]).to(x.device)


# -- sharding -------------------------------------------------------------------------------------------------
def global_batches(n: int, batch_size: int, shuffle: bool, seed: int, max_batches: int = 0) -> list[list[int]]:
    """Scene indices of every global batch, in order: exactly the batches ``DataLoader(ds, batch_size,
    shuffle, generator=torch.Generator().manual_seed(seed))`` draws for a dataset of ``n`` scenes (the sampler
    does not look at the data), capped at ``max_batches`` (0: all)."""
    gen = torch.Generator().manual_seed(seed)
    out = [b.tolist() for b in DataLoader(range(n), batch_size=batch_size, shuffle=shuffle, generator=gen)]
    return out[:max_batches] if max_batches else out


def share(batch: list[int], r: int | None = None, w: int | None = None) -> list[int]:
    """Rank ``r``'s contiguous part of a global batch among ``w`` ranks (default: this process's): sizes differ by
    at most one, the lower ranks take the extra scenes; empty where the batch is shorter than ``w``."""
    r, w = rank() if r is None else r, world() if w is None else w
    q, m = divmod(len(batch), w)
    start = r * q + min(r, m)
    return batch[start:start + q + (r < m)]


class ShardedBatches:
    """A DataLoader ``batch_sampler``: this rank's share of every global batch (see the module docstring).

    ``sizes[i] = (n, total)``: the real scenes of this rank in batch i and the scenes of the global batch. With
    ``pad`` (training) an empty share yields the global batch's first scene, to be weighted 0; without it
    (evaluation: no collective inside) empty shares are skipped and ``sizes`` lists only the yielded batches."""

    def __init__(self, n: int, batch_size: int, shuffle: bool, seed: int, max_batches: int = 0, pad: bool = True,
                 r: int | None = None, w: int | None = None):
        self.batches, self.sizes = [], []
        for b in global_batches(n, batch_size, shuffle, seed, max_batches):
            part = share(b, r, w)
            if part or pad:
                self.batches.append(part or b[:1])
                self.sizes.append((len(part), len(b)))

    def __iter__(self):
        return iter(self.batches)

    def __len__(self) -> int:
        return len(self.batches)


def loss_scale(n: int, total: int) -> float:
    """Factor on a rank's mean loss over its ``n`` of ``total`` scenes such that DDP's gradient average is the
    gradient of the global batch mean: world x n / total (exactly 1.0 in a single process)."""
    return world() * n / total


# -- model ----------------------------------------------------------------------------------------------------
class _Method(torch.nn.Module):
    """``forward`` = ``module.<method>``: lets DDP wrap a training call that is not the module's forward."""

    def __init__(self, module: torch.nn.Module, method: str):
        super().__init__()
        self.module, self.method = module, method

    def forward(self, *args, **kwargs):
        return getattr(self.module, self.method)(*args, **kwargs)


def wrap(module: torch.nn.Module, device: str = "cpu", method: str | None = None,
         find_unused_parameters: bool = False) -> torch.nn.Module:
    """The callable to train ``module`` through: DDP over it under torchrun (gradients averaged over ranks), the
    module itself otherwise; ``method`` names the call to use instead of ``forward``. Only parameters with
    ``requires_grad`` are synchronised (freeze before wrapping); buffers are not synchronised before every forward
    (every rank sets them identically: same seed, same files). ``find_unused_parameters``: set it where a step
    leaves some trainable parameter out of the loss."""
    net = _Method(module, method) if method else module
    if world() == 1:
        return net
    from torch.nn.parallel import DistributedDataParallel

    ids = [torch.cuda.current_device()] if device.startswith("cuda") else None
    # buffers: rank 0's copied once at construction, not before every forward (newer torch: forward_sync_buffers)
    buffers = ({"forward_sync_buffers": False} if "forward_sync_buffers" in inspect.signature(
        DistributedDataParallel).parameters else {"broadcast_buffers": False})
    return DistributedDataParallel(net, device_ids=ids, find_unused_parameters=find_unused_parameters, **buffers)
