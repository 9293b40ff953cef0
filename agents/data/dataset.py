"""PyTorch datasets over the shards written by :mod:`agents.data.collect` (and the encoder features of
:mod:`agents.train.encoder`), memory-mapped: a shard is opened lazily with ``safetensors.safe_open`` and only the
rows an item needs are read, so the default dataset (~10 GB of frames) trains in a few GB of RAM.

    ds = SceneDataset("data/debug", "fit")                                   # images + labels
    ds = SceneDataset("data/debug", "fit", features="checkpoints/debug/encoder/features", load_images=False)
    loader = torch.utils.data.DataLoader(ds, batch_size=32, shuffle=True)   # the default collate works

One item of :class:`SceneDataset` (L = 4 history frames, V = 4 views, K = 96 candidates, N = 64 tokens, d width;
a DataLoader batch adds a leading B)::

    images         uint8   (L, V, H, W, 3)  frames t-1.5 s .. t        (load_images=True)
    future_images  uint8   (V, H, W, 3)     frame t+4 s                (load_images=True)
    ego            float32 (8,)             obs["ego"]
    expert_future  float32 (8, 3)           the expert's realised next 4 s, ego frame at t
    candidates     float32 (K, 8, 3)
    labels         float32 (K, 9)           filtered sub-scores NC, DAC, DDC, TL, EP, TTC, LK, HC, EC
    labels_raw     float32 (K, 9)
    epdms          float32 (K,)
    expert_epdms   float32 ()               (extra: the expert plan's EPDMS)
    scenario, seed, step  int               scenario's data label (editwm_env.scenarios), episode seed, decision
    z_hist         float32 (L, N, d)        encoder features of the history frames   (features=...)
    z_future       float32 (N, d)           encoder features of the frame 4 s later  (features=...)
    cf_actions     float32 (C, 8, 3)        counterfactual plans (counterfactuals=C; agents.data.collect
    cf_valid       bool    (C,)             --counterfactuals): which of the C rows the shard has
    cf_z           float32 (C, N, d)        their futures' features 4 s later (features=...)
    cf_images      uint8   (C, V, H, W, 3)  their views 4 s later (load_images=True)

:func:`frames_dataset` gives every frame once (encoder pretraining): ``images`` uint8 (V, H, W, 3), ``shard``,
``frame``.
"""

from __future__ import annotations

import bisect
import json
import os
from pathlib import Path

import numpy as np
import torch
from safetensors import safe_open
from torch.utils.data import Dataset

from agents.editwm.presets import HISTORY_FRAMES
from agents.data.integrity import file_sha256
from agents.data.integrity import confined

__all__ = ["ShardError", "SceneDataset", "FrameDataset", "frames_dataset", "read_manifest", "split_shards",
           "verify_shards", "verify_collection", "check_metric_version", "data_roots", "aggregate",
           "stored_counterfactuals", "SCENE_KEYS"]

SCENE_KEYS = ("ego", "expert_future", "candidates", "labels", "labels_raw", "epdms", "expert_epdms")
SPLITS = ("fit", "val", "test")


class ShardError(RuntimeError):
    """A shard (or feature shard) is missing, truncated, corrupt, or does not match the manifest."""


def read_manifest(root: str | os.PathLike) -> dict:
    """The ``manifest.json`` of a collection directory."""
    path = Path(root) / "manifest.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: {root} is not a complete collection "
                                f"(run `python -m agents.data.collect --out {root}` until it writes the manifest)")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ShardError(f"{path} is corrupt: {e}") from e


def split_shards(root: str | os.PathLike, split: str) -> list[dict]:
    """Manifest entries (path, scenes, frames, bytes, sha256, ...) of one split, checked against the files on disk
    (existence and size, so a truncated shard is caught here)."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    root = Path(root)
    shards = [s for s in read_manifest(root)["shards"] if s["split"] == split]
    for s in shards:
        try:
            p = confined(root, s["path"], "manifest.json")
        except ValueError as e:
            raise ShardError(str(e)) from None
        if not p.is_file():
            raise ShardError(f"shard {p} is listed in {root / 'manifest.json'} but missing; rerun agents.data.collect")
        if p.stat().st_size != s["bytes"]:
            raise ShardError(f"shard {p} is {p.stat().st_size} bytes, the manifest says {s['bytes']}: truncated or "
                             "overwritten; delete it and rerun agents.data.collect to rewrite it")
    return shards


_VERIFIED: dict[tuple, str] = {}  # (resolved path, size, mtime_ns, inode) -> SHA-256, this process's checks


def verify_shards(root: str | os.PathLike, split: str) -> None:
    """Check every shard of ``split`` against its manifest SHA-256 (reads all bytes, once per process while the
    file's size, mtime and inode stay the same). Raises :class:`ShardError`."""
    root = Path(root)
    for s in split_shards(root, split):
        path = root / s["path"]
        st = path.stat()
        key = (str(path.resolve()), st.st_size, st.st_mtime_ns, st.st_ino)
        if key not in _VERIFIED:
            _VERIFIED[key] = file_sha256(path)
        if _VERIFIED[key] != s["sha256"]:
            raise ShardError(f"shard {path} does not match its manifest checksum: corrupt; rerun agents.data.collect "
                             f"--out {root} (it re-collects shards that fail their checksum), or pass --no-verify "
                             "to train on it anyway")


def verify_collection(root: str | os.PathLike, splits: tuple[str, ...] = SPLITS) -> None:
    """:func:`verify_shards` of every split in ``splits``: what the training commands run first (``--verify``,
    on by default)."""
    for split in splits:
        verify_shards(root, split)


class _Shards:
    """Lazy, per-process safetensors handles of a list of files; every error names the file."""

    def __init__(self, paths: list[Path]):
        self.paths = paths
        self._handles: dict[int, object] = {}
        self._pid = os.getpid()

    def __getstate__(self):  # DataLoader workers open their own handles
        return {"paths": self.paths, "_handles": {}, "_pid": None}

    def handle(self, i: int):
        if self._pid != os.getpid():
            self._handles, self._pid = {}, os.getpid()
        if i not in self._handles:
            path = self.paths[i]
            if not path.is_file():
                raise ShardError(f"{path} does not exist")
            try:
                self._handles[i] = safe_open(str(path), framework="pt")
            except Exception as e:
                raise ShardError(f"{path} is corrupt or truncated ({type(e).__name__}: {e}); delete it and "
                                 "rewrite it (agents.data.collect / agents.train.encoder --cache-only)") from e
        return self._handles[i]

    def read(self, i: int, key: str, rows: slice | int | None = None) -> torch.Tensor:
        """Tensor ``key`` of file ``i`` (only ``rows`` of its first axis, when given)."""
        f = self.handle(i)
        try:
            if rows is None:
                return f.get_tensor(key)
            return f.get_slice(key)[rows]
        except Exception as e:
            raise ShardError(f"{self.paths[i]}: cannot read {key!r} rows {rows} ({type(e).__name__}: {e})") from e

    def meta(self, i: int) -> dict:
        """The JSON metadata of file ``i`` (agents.data.collect / agents.train.encoder write it under 'editwm')."""
        raw = (self.handle(i).metadata() or {}).get("editwm", "{}")
        try:
            return json.loads(raw)
        except json.JSONDecodeError as e:
            raise ShardError(f"{self.paths[i]}: unreadable metadata ({e})") from e


def check_metric_version(root: str | os.PathLike) -> None:
    """Refuse a collection whose labels were scored under another metric version than the code's
    (``editwm_env.metrics.METRIC_VERSION``): a scorer trained on them would learn the old rules. Raises
    :class:`ShardError` saying how to recollect."""
    from editwm_env.metrics import METRIC_VERSION

    manifest = read_manifest(root)
    found = manifest.get("metric_version")
    if found != METRIC_VERSION:
        args = manifest.get("args", {})
        config = f" --config '{json.dumps(args['config'])}'" if args.get("config") else ""
        raise ShardError(
            f"{Path(root) / 'manifest.json'}: its labels were scored with metric version {found!r}, this code scores "
            f"with {METRIC_VERSION!r}; recollect into a new directory with the same settings, e.g. `python -m "
            f"agents.data.collect --preset {args.get('preset', '<preset>')}{config} --out {root}-{METRIC_VERSION}`, "
            "and train on that")


class SceneDataset(Dataset):
    """Labelled scenes of one split (see the module docstring for the item's keys and shapes).

    Args:
        root: a collection directory (with manifest.json).
        split: 'fit', 'val' or 'test'.
        features: a feature directory written by agents.train.encoder (``<dir>/<split>/<shard name>``), adding
            ``z_hist`` and ``z_future``; None for no features.
        load_images: read the camera frames (``images``, ``future_images``); False for fast feature-only training.
        verify: check every shard's SHA-256 against the manifest first (reads every byte once).
        counterfactuals: C > 0 adds each scene's first C counterfactual futures (agents.data.collect
            --counterfactuals): ``cf_actions`` (C, 8, 3) their plans, ``cf_valid`` (C,) bool, and ``cf_z`` (C, N, d)
            (with features) / ``cf_images`` (C, V, H, W, 3) (with images); zeros and False where a shard has fewer
            (e.g. an aggregate whose base was collected without them).
        unfinished: also the scenes without a complete 4 s future (agents.data.collect --keep-unfinished,
            ``has_future`` 0), for a scorer: every item then has ``has_future`` (bool), and such a scene's
            ``z_future`` / ``future_images`` are zeros and ``expert_future`` NaN. By default they are left out, so a
            world model and its evaluations only ever see scenes with a target.
    """

    def __init__(self, root: str | os.PathLike, split: str, features: str | os.PathLike | None = None,
                 load_images: bool = True, verify: bool = False, counterfactuals: int = 0, unfinished: bool = False):
        if counterfactuals < 0:
            raise ValueError(f"counterfactuals must be >= 0, got {counterfactuals}")
        self.root, self.split, self.load_images = Path(root), split, load_images
        self.counterfactuals = int(counterfactuals)
        check_metric_version(root)
        if verify:
            verify_shards(root, split)
        self.entries = split_shards(root, split)
        self.shards = _Shards([self.root / e["path"] for e in self.entries])
        self.features = None
        if features is not None:
            fdir = Path(features) / split
            if not fdir.is_dir():
                raise FileNotFoundError(f"feature directory {fdir} not found (run `python -m agents.train.encoder "
                                        f"--data {root} --cache-only` to cache features)")
            self.features = _Shards([fdir / Path(e["path"]).name for e in self.entries])
        self.unfinished = bool(unfinished)
        self._rows: dict[int, np.ndarray] = {}  # shard -> its rows with a future, where it has rows without
        for i in range(len(self.entries)):
            if not self.unfinished and "has_future" in self.shards.handle(i).keys():
                has = self.shards.read(i, "has_future", slice(None)).numpy().astype(bool)
                if not has.all():
                    self._rows[i] = np.flatnonzero(has)
        counts = [len(self._rows[i]) if i in self._rows else e["scenes"] for i, e in enumerate(self.entries)]
        self._offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self._checked: set[int] = set()

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def __repr__(self) -> str:
        return (f"SceneDataset({str(self.root)!r}, {self.split!r}: {len(self)} scenes in {len(self.entries)} shards"
                f", images={self.load_images}, features={self.features is not None})")

    def locate(self, index: int) -> tuple[int, int]:
        """(shard, row) of a scene."""
        if not -len(self) <= index < len(self):
            raise IndexError(f"scene index {index} out of range for {len(self)} scenes")
        index %= len(self)
        s = bisect.bisect_right(self._offsets, index) - 1
        r = index - int(self._offsets[s])
        return s, int(self._rows[s][r]) if s in self._rows else r

    def _check(self, s: int) -> None:
        """Once per shard: the file holds what the manifest says, and the features cover its frames."""
        if s in self._checked:
            return
        e, path = self.entries[s], self.shards.paths[s]
        meta = self.shards.meta(s)
        if int(meta.get("scenes", -1)) != e["scenes"] or int(meta.get("frames", -1)) != e["frames"]:
            raise ShardError(f"{path} holds {meta.get('scenes')} scenes / {meta.get('frames')} frames, the manifest "
                             f"says {e['scenes']} / {e['frames']}")
        if self.features is not None:
            shape = self.features.handle(s).get_slice("z").get_shape()
            if shape[0] != e["frames"]:
                raise ShardError(f"feature shard {self.features.paths[s]} has {shape[0]} frames, its data shard "
                                 f"{path} has {e['frames']}: stale features; rerun agents.train.encoder --cache-only")
        self._checked.add(s)

    def __getitem__(self, index: int) -> dict:
        s, r = self.locate(index)
        self._check(s)
        read = self.shards.read
        item = {k: read(s, k, slice(r, r + 1))[0] for k in SCENE_KEYS}
        hist, fut = int(read(s, "hist_index", slice(r, r + 1))[0]), int(read(s, "future_index", slice(r, r + 1))[0])
        for k in ("scenario", "seed", "step"):
            item[k] = int(read(s, k, slice(r, r + 1))[0])
        lo = hist - HISTORY_FRAMES + 1
        has = fut >= 0  # False only for an unfinished scene (unfinished=True): no frame 4 s later
        if self.unfinished:
            item["has_future"] = has
        if self.load_images:
            item["images"] = read(s, "frames", slice(lo, hist + 1))  # (L, V, H, W, 3)
            item["future_images"] = (read(s, "frames", slice(fut, fut + 1))[0] if has
                                     else torch.zeros_like(item["images"][-1]))  # (V, H, W, 3)
        if self.features is not None:
            item["z_hist"] = self.features.read(s, "z", slice(lo, hist + 1)).float()  # (L, N, d)
            item["z_future"] = (self.features.read(s, "z", slice(fut, fut + 1))[0].float() if has
                                else torch.zeros_like(item["z_hist"][-1]))  # (N, d)
        if self.counterfactuals:
            self._add_counterfactuals(item, s, r)
        return item

    def stored_counterfactuals(self) -> int:
        """The most counterfactual futures per scene any shard of this split holds (0: none; reads headers only)."""
        return max((self.shards.handle(s).get_slice("cf_index").get_shape()[1]
                    for s in range(len(self.entries)) if "cf_index" in self.shards.handle(s).keys()), default=0)

    def _add_counterfactuals(self, item: dict, s: int, r: int) -> None:
        C, f = self.counterfactuals, self.shards.handle(s)
        have = min(C, f.get_slice("cf_index").get_shape()[1]) if "cf_index" in f.keys() else 0
        valid = torch.zeros(C, dtype=torch.bool)
        valid[:have] = True
        idx = self.shards.read(s, "cf_index", slice(r, r + 1))[0, :have] if have else torch.zeros(0, dtype=torch.long)
        actions = torch.zeros(C, *item["candidates"].shape[1:])
        actions[:have] = item["candidates"][idx]
        item["cf_actions"], item["cf_valid"] = actions, valid
        if self.features is not None:
            z = torch.zeros(C, *item["z_future"].shape)
            if have:
                z[:have] = self.features.read(s, "cf_z", slice(r, r + 1))[0, :have].float()
            item["cf_z"] = z
        if self.load_images:
            images = torch.zeros(C, *item["future_images"].shape, dtype=torch.uint8)
            if have:
                images[:have] = self.shards.read(s, "cf_frames", slice(r, r + 1))[0, :have]
            item["cf_images"] = images


class FrameDataset(Dataset):
    """Every frame of one split once: ``images`` uint8 (V, H, W, 3), ``shard`` and ``frame`` indices; with
    ``depth``, also ``depth`` uint8 (V, H, W) (a collection made with agents.data.collect --depth); with ``facts``,
    also ``facts`` float32 (F,) (agents.data.collect --facts; agents.data.facts.FACT_NAMES order)."""

    def __init__(self, root: str | os.PathLike, split: str, depth: bool = False, facts: bool = False):
        self.root, self.split, self.depth, self.facts = Path(root), split, depth, facts
        self.entries = split_shards(root, split)
        self.shards = _Shards([self.root / e["path"] for e in self.entries])
        self._offsets = np.concatenate([[0], np.cumsum([e["frames"] for e in self.entries])]).astype(np.int64)

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < len(self):
            raise IndexError(f"frame index {index} out of range for {len(self)} frames")
        s = bisect.bisect_right(self._offsets, index) - 1
        f = index - int(self._offsets[s])
        item = {"images": self.shards.read(s, "frames", slice(f, f + 1))[0], "shard": s, "frame": f}
        if self.depth:
            item["depth"] = self.shards.read(s, "depth", slice(f, f + 1))[0]
        if self.facts:
            item["facts"] = self.shards.read(s, "facts", slice(f, f + 1))[0]
        return item

    def all_facts(self) -> np.ndarray:
        """float32 (frames, F): every frame's facts, in index order (a collection made with --facts)."""
        return np.concatenate([self.shards.read(s, "facts").numpy() for s in range(len(self.entries))]) \
            if self.entries else np.zeros((0, 0), np.float32)


def frames_dataset(root: str | os.PathLike, split: str, depth: bool = False, facts: bool = False) -> FrameDataset:
    """Every camera frame of ``split`` (V views each), for encoder pretraining (``depth``: with its depth image;
    ``facts``: with its traffic facts)."""
    return FrameDataset(root, split, depth, facts)


def data_roots(text: str | os.PathLike) -> list[Path]:
    """The collection roots of a training ``--data``: one directory, or several comma-separated -- the base
    collection first (its val and test splits are the ones used), then on-policy rounds (agents.data.collect
    --driver ... --round R), whose fit episodes join the base's.

    Raises ShardError where two roots hold shards of the same name (their features would share a file: rounds
    must come from distinct --round seeds) or were collected with different env configs or metric versions."""
    roots = [Path(p.strip()) for p in str(text).split(",") if p.strip()]
    if not roots:
        raise SystemExit(f"--data must name at least one collection directory, got {str(text)!r}")
    if len(roots) == 1:
        return roots
    base = read_manifest(roots[0])
    names: dict[str, Path] = {}
    for root in roots:
        m = read_manifest(root)
        if m["env_config"] != base["env_config"] or m["metric_version"] != base["metric_version"]:
            raise ShardError(f"{root} was collected with another env config or metric version than {roots[0]}: "
                             "on-policy rounds must use the base collection's preset and --config")
        for sh in m["shards"]:
            key = f"{sh['split']}/{Path(sh['path']).name}"
            if key in names:
                raise ShardError(f"{root} and {names[key]} both hold {key}: collect each round with its own --round")
            names[key] = root
    return roots


def stored_counterfactuals(ds: Dataset) -> int:
    """:meth:`SceneDataset.stored_counterfactuals` of a dataset or of the parts of an :func:`aggregate`."""
    parts = getattr(ds, "datasets", [ds])
    return max((p.stored_counterfactuals() for p in parts if hasattr(p, "stored_counterfactuals")), default=0)


def aggregate(roots: list[Path], split: str, make) -> Dataset:
    """``make(root)`` of every root for the 'fit' split, of the base (the first) alone for any other split;
    concatenated when there are several."""
    from torch.utils.data import ConcatDataset

    parts = [make(r) for r in (roots if split == "fit" else roots[:1])]
    return parts[0] if len(parts) == 1 else ConcatDataset(parts)
