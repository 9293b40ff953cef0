"""Checkpoints of every training stage: one safetensors file holding the tensors and a JSON config.

    save("checkpoints/debug/encoder/encoder.safetensors", model.state_dict(), {"preset": "debug", ...})
    state_dict, config = load("checkpoints/debug/encoder/encoder.safetensors")

The config (any JSON-serialisable dict: sizes, arguments, metrics) is stored in the file's safetensors metadata,
so a checkpoint always carries the config it was trained with and tensors and config cannot drift apart. Writes go
to a temporary name in the same directory and are then ``os.replace``'d: an interrupted save never leaves a
half-written checkpoint under the real name.

Optimizer state (nested dicts with tensors) is flattened with :func:`flatten_state` / :func:`unflatten_state`
and saved with the same two functions.

Loading refuses poisoned files, naming the file in every error: :func:`load` checks that every floating tensor is
finite and, when the file carries one (every file :func:`save` writes since it was added; the shipped
``checkpoints/default`` predate it), the SHA-256 of all tensors, which catches bit flips that stay finite;
:func:`load_into` checks names, shapes and dtypes against the model built from the file's config before copying.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import save_file

__all__ = ["CheckpointError", "save", "load", "load_config", "load_into", "tensors_sha256", "flatten_state",
           "unflatten_state"]

_CONFIG_KEY = "editwm_config"
_SHA_KEY = "editwm_tensors_sha256"  # hex SHA-256 of tensors_sha256(state), beside the config in the metadata


class CheckpointError(RuntimeError):
    """A checkpoint file is missing, truncated, corrupt, or was not written by :func:`save`."""


def save(path: str | os.PathLike, state_dict: dict[str, torch.Tensor], config: dict[str, Any]) -> Path:
    """Write ``state_dict`` (name -> tensor) and ``config`` (JSON-serialisable) to ``path`` atomically.

    Tensors are copied to contiguous CPU tensors (tied weights are stored once per name). Returns the path.
    """
    path = Path(path)
    if not isinstance(config, dict):
        raise TypeError(f"config must be a dict, got {type(config).__name__}")
    try:
        text = json.dumps(config, sort_keys=True)
    except TypeError as e:
        raise TypeError(f"config must be JSON-serialisable (numbers, strings, lists, dicts): {e}") from e
    tensors = {}
    for k, v in state_dict.items():
        if not isinstance(v, torch.Tensor):
            raise TypeError(f"state_dict[{k!r}] must be a tensor, got {type(v).__name__} (put it in config)")
        tensors[k] = v.detach().to("cpu").contiguous().clone()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    try:
        save_file(tensors, str(tmp), metadata={_CONFIG_KEY: text, _SHA_KEY: tensors_sha256(tensors)})
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _open(path: Path):
    if not path.is_file():
        raise CheckpointError(
            f"checkpoint {path} does not exist (expected a .safetensors file written by agents.editwm.checkpoint.save; "
            "run the training stage that produces it, or fix the path)"
        )
    try:
        return safe_open(str(path), framework="pt")
    except Exception as e:  # safetensors raises its own error types for truncated / garbage headers
        raise CheckpointError(f"checkpoint {path} is corrupt or truncated ({type(e).__name__}: {e}); "
                              "delete it and rerun the stage that wrote it") from e


def _config(path: Path, f) -> dict[str, Any]:
    meta = f.metadata() or {}
    if _CONFIG_KEY not in meta:
        raise CheckpointError(f"checkpoint {path} has no config (metadata key {_CONFIG_KEY!r}); it was not "
                              "written by agents.editwm.checkpoint.save")
    try:
        return json.loads(meta[_CONFIG_KEY])
    except json.JSONDecodeError as e:
        raise CheckpointError(f"checkpoint {path} has an unreadable config: {e}") from e


def tensors_sha256(state: dict[str, torch.Tensor]) -> str:
    """Hex SHA-256 over every tensor's name, dtype, shape and bytes, in name order (independent of the file
    layout, so the same tensors always give the same digest)."""
    h = hashlib.sha256()
    for name in sorted(state):
        t = state[name].detach().to("cpu").contiguous()
        h.update(f"{name}\0{t.dtype}\0{tuple(t.shape)}\0".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def _check_tensors(path: Path, state: dict[str, torch.Tensor], digest: str | None) -> None:
    bad = [k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        counts = ", ".join(f"{k!r} {tuple(state[k].shape)}: {int((~torch.isfinite(state[k])).sum())}"
                           for k in bad[:3])
        raise CheckpointError(
            f"checkpoint {path} holds non-finite weights (NaN/inf) in {len(bad)} tensor(s) ({counts}"
            f"{', ...' if len(bad) > 3 else ''} non-finite values): it is corrupt or its training diverged; "
            "restore the file or rerun the stage that wrote it")
    if digest is not None and tensors_sha256(state) != digest:
        raise CheckpointError(
            f"checkpoint {path}: its tensors do not match the SHA-256 recorded when it was saved (metadata "
            f"{_SHA_KEY!r}): the file was modified or damaged on disk; restore it or rerun the stage that wrote it")


def load(path: str | os.PathLike, check: bool = True) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Read a checkpoint written by :func:`save`. Returns ``(state_dict, config)`` (CPU tensors).

    ``check`` (default): every floating tensor must be finite, and the tensors must match the SHA-256 stored in
    the metadata when there is one.

    Raises:
        CheckpointError: naming the file when it is missing, truncated, corrupt, has no config, holds NaN/inf
            weights or fails its recorded SHA-256.
    """
    path = Path(path)
    with _open(path) as f:
        config = _config(path, f)
        digest = (f.metadata() or {}).get(_SHA_KEY)
        try:
            state = {k: f.get_tensor(k) for k in f.keys()}
        except Exception as e:
            raise CheckpointError(f"checkpoint {path}: cannot read tensors ({type(e).__name__}: {e})") from e
    if check:
        _check_tensors(path, state, digest)
    return state, config


def load_into(model: torch.nn.Module, state: dict[str, torch.Tensor], path: str | os.PathLike,
              what: str = "weights", strict: bool = True) -> dict[str, torch.Tensor]:
    """Copy ``state`` into ``model`` after checking it against the model (built from the file's config): every
    tensor of ``model.state_dict()`` present with the same shape and kind (floating or not); with ``strict``,
    no tensor the model lacks. Returns the tensors the model does not use (empty when ``strict``).

    Raises:
        CheckpointError: naming ``path``, the mismatching tensors, their shapes and the expected ones.
    """
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own)) if strict else []
    shapes = [(k, tuple(state[k].shape), tuple(own[k].shape)) for k in sorted(set(own) & set(state))
              if tuple(state[k].shape) != tuple(own[k].shape)]
    kinds = [k for k in sorted(set(own) & set(state)) if state[k].is_floating_point() != own[k].is_floating_point()]
    if missing or unexpected or shapes or kinds:
        parts = []
        if shapes:
            parts.append("wrong shapes " + ", ".join(f"{k!r} {got} (expected {want})" for k, got, want in shapes[:3]))
        if missing:
            parts.append(f"missing {missing[:5]}")
        if unexpected:
            parts.append(f"unexpected {unexpected[:5]}")
        if kinds:
            parts.append(f"floating where an integer/bool is expected or the reverse: {kinds[:5]}")
        raise CheckpointError(f"checkpoint {path}: its {what} do not fit the {type(model).__name__} its config "
                              f"describes ({'; '.join(parts)}): the file was altered, or its config does not "
                              "belong to these tensors")
    model.load_state_dict({k: state[k] for k in own})
    return {k: v for k, v in state.items() if k not in own}


def load_config(path: str | os.PathLike) -> dict[str, Any]:
    """Only the config of a checkpoint (reads the header, not the tensors)."""
    path = Path(path)
    with _open(path) as f:
        return _config(path, f)


def flatten_state(state: Any, prefix: str = "") -> tuple[dict[str, torch.Tensor], Any]:
    """Split a nested structure (e.g. ``optimizer.state_dict()``) into ``(tensors, skeleton)``: tensors by dotted
    path, and a JSON-serialisable skeleton with ``{"__tensor__": path}`` where each tensor was.

    Dict keys become strings in the skeleton; integer keys are recorded so :func:`unflatten_state` restores them.
    """
    tensors: dict[str, torch.Tensor] = {}

    def walk(x, p):
        if isinstance(x, torch.Tensor):
            tensors[p] = x
            return {"__tensor__": p}
        if isinstance(x, dict):
            return {"__dict__": [[type(k).__name__, str(k), walk(v, f"{p}.{k}" if p else str(k))]
                                 for k, v in x.items()]}
        if isinstance(x, (list, tuple)):
            return {"__list__": [walk(v, f"{p}.{i}" if p else str(i)) for i, v in enumerate(x)],
                    "tuple": isinstance(x, tuple)}
        if x is None or isinstance(x, (bool, int, float, str)):
            return x
        raise TypeError(f"cannot flatten {type(x).__name__} at {p!r}")

    return tensors, walk(state, prefix)


def unflatten_state(tensors: dict[str, torch.Tensor], skeleton: Any) -> Any:
    """Inverse of :func:`flatten_state`."""
    key_types = {"int": int, "str": str, "float": float, "bool": lambda s: s == "True"}

    def build(s):
        if isinstance(s, dict) and "__tensor__" in s:
            return tensors[s["__tensor__"]]
        if isinstance(s, dict) and "__dict__" in s:
            return {key_types[t](k): build(v) for t, k, v in s["__dict__"]}
        if isinstance(s, dict) and "__list__" in s:
            out = [build(v) for v in s["__list__"]]
            return tuple(out) if s["tuple"] else out
        return s

    return build(skeleton)
