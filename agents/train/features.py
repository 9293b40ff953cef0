"""The frozen encoder's features of every collected frame, cached per shard (stage 0's last step).

``python -m agents.train.encoder ... --cache-only`` writes them; the world model, the scorers and the analyses read
them instead of the frames::

    <features>/<split>/<shard name>   z float16 (T, N, d): the tokens of every frame of the shard; cf_z float16
                                      (S, C, N, d) for a shard with counterfactual views; metadata: the encoder's
                                      hash, the data shard's checksum

A feature file is rewritten when either changes (a new encoder, a shard collected again), and only then.
:func:`feature_stats` gives the scale of the world model's target (``metrics.json`` of the encoder stage).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file
from tqdm import tqdm

from agents.data.dataset import SPLITS, split_shards
from agents.editwm.encoder import FrozenEncoder, SlotEncoder
from agents.train import common, distributed
from agents.train.distributed import is_main

__all__ = ["cache_features", "feature_files", "feature_stats", "encoder_hash"]


def encoder_hash(encoder: SlotEncoder) -> str:
    """SHA-256 of the encoder's weights (names and bytes): tags cached features."""
    return common.weights_sha256(encoder)


def _write_atomic(path: Path, tensors: dict, meta: dict) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    save_file(tensors, str(tmp), metadata={"editwm": json.dumps(meta, sort_keys=True)})
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def feature_files(data: str | Path, out: Path):
    """(shard entry, its feature file ``out/<split>/<shard name>``) for every shard of collection ``data``, split by
    split (FileNotFoundError / agents.data.dataset.ShardError from the collection's manifest)."""
    for split in SPLITS:
        for e in split_shards(data, split):
            yield e, Path(out) / split / Path(e["path"]).name


def cache_features(encoder: FrozenEncoder, data: str | Path, out: Path, chunk: int = 32) -> int:
    """Encode every frame of every shard to ``out/<split>/<shard name>`` (``z`` float16 (T, N, d); a shard with
    counterfactual views, agents.data.collect --counterfactuals C, also ``cf_z`` float16 (S, C, N, d)); shards
    whose feature file already carries this encoder's hash and its data shard's checksum are skipped (a shard
    collected again gets its features again). Returns the number of files written.

    The frames are encoded on the encoder's device. Under torchrun every process must call this: all of them list
    the same shards to do, process r writes every N-th of them, and all return once every file is written."""
    data, tag = Path(data), encoder_hash(encoder.encoder)
    todo = []
    for split in SPLITS:
        (out / split).mkdir(parents=True, exist_ok=True)
    for e, dst in feature_files(data, out):
        if dst.exists():
            try:
                with safe_open(str(dst), framework="pt") as f:
                    meta = json.loads((f.metadata() or {}).get("editwm", "{}"))
                if meta.get("encoder_hash") == tag and meta.get("sha256") == e["sha256"]:
                    continue
            except Exception:
                pass  # unreadable: rewrite it
        todo.append((e, dst))
    distributed.barrier()  # every process has listed the same shards before any of them writes one
    dev = next(encoder.parameters()).device
    mine = todo[distributed.rank()::distributed.world()]  # all of them in one process
    for e, dst in tqdm(mine, desc="features", unit="shard", disable=not is_main()):
        with safe_open(str(data / e["path"]), framework="pt") as f:
            frames = f.get_tensor("frames")  # (T, V, H, W, 3)
            views = f.get_tensor("cf_frames") if "cf_frames" in f.keys() else None  # (S, C, V, H, W, 3)
        tensors = {"z": _encode(encoder, frames, chunk, dev)}  # (T, N, d)
        if views is not None:
            tensors["cf_z"] = _encode(encoder, views.flatten(0, 1), chunk, dev).unflatten(0, views.shape[:2])
        _write_atomic(dst, tensors,
                      {"encoder_hash": tag, "frames": len(frames), "source": e["path"], "sha256": e["sha256"]})
    distributed.barrier()  # every shard is written before any process reads the features
    return len(todo)


def _encode(encoder: FrozenEncoder, frames: torch.Tensor, chunk: int, dev) -> torch.Tensor:
    """``frames (T, V, H, W, 3)`` uint8 -> features ``(T, N, d)`` float16, contiguous, on the CPU."""
    if not len(frames):
        return torch.zeros(0, encoder.tokens, encoder.d, dtype=torch.float16)
    return torch.cat([encoder.encode(frames[i:i + chunk].to(dev)).cpu()
                      for i in range(0, len(frames), chunk)]).half().contiguous()


def feature_stats(data: str | Path, features: Path, split: str) -> dict:
    """Scale of the world model's target on ``split``: mean ||Z(t+4 s) - Z(t)||^2 per token vs the features'
    variance per token (both summed over channels; ``*_per_channel`` divide by d)."""
    data = Path(data)
    delta, n_scenes, frames = 0.0, 0, 0
    acc, acc_sq = 0.0, 0.0  # running sums of z and z^2 per (token, channel), float64
    for e in split_shards(data, split):
        with safe_open(str(features / split / Path(e["path"]).name), framework="pt") as f:
            z = f.get_tensor("z").double()  # (T, N, d)
        with safe_open(str(data / e["path"]), framework="pt") as f:
            hist, fut = f.get_tensor("hist_index"), f.get_tensor("future_index")
        hist, fut = hist[fut >= 0], fut[fut >= 0]  # scenes without a future (--keep-unfinished) have no target
        acc, acc_sq, frames = acc + z.sum(0), acc_sq + (z ** 2).sum(0), frames + len(z)
        if len(hist):
            delta += float(((z[fut] - z[hist]) ** 2).sum(-1).mean(-1).sum())  # sum over scenes of per-token mean
            n_scenes += len(hist)
    if frames == 0:  # a split the collection left empty (e.g. --test-episodes 0)
        return {"scenes": 0, "frames": 0}
    mean = acc / frames  # (N, d)
    var = float((acc_sq / frames - mean ** 2).clamp_min(0).sum(-1).mean())  # per token: sum_c Var over frames
    d = mean.shape[-1]
    dsq = delta / max(n_scenes, 1)
    return {"scenes": n_scenes, "frames": frames, "delta_sq_per_token": dsq, "var_per_token": var,
            "ratio": dsq / var if var > 0 else float("nan"), "delta_sq_per_channel": dsq / d,
            "var_per_channel": var / d, "mean_sq_per_token": float(acc_sq.sum(-1).mean() / frames)}
