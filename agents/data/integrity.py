"""Integrity of a collection directory: the checksum journal, confined paths, stale temporaries.

Who may vouch for a shard's bytes (agents.data.collect): only the run that wrote it. A worker hashes its shard's
temporary file right after writing it and appends ``{"path", "sha256", "bytes"}`` to ``checksums.jsonl`` *before*
renaming the file into place, so every shard on disk has a journal line from the run that wrote it (a kill between
the two leaves a line without a shard, which is harmless). The manifest's entries are the same records for a
finished collection; the journal is removed once the manifest holds them. A rerun trusts those records only: a
shard that does not match its record, or has none, is reported and collected again, never re-hashed into the
manifest.

Paths in a manifest or journal are relative to the collection root (``split/name.safetensors``) and must stay inside
it: :func:`confined` refuses absolute paths and ``..``.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from pathlib import Path, PurePosixPath

__all__ = ["JOURNAL", "confined", "append_journal", "read_journal", "repair_journal", "recorded_checksums",
           "clean_temporaries", "file_sha256", "unverified"]

JOURNAL = "checksums.jsonl"  # in the collection root, only while a collection is unfinished


def confined(root: str | os.PathLike, rel: str, what: str = "manifest") -> Path:
    """``root / rel`` for a path ``rel`` recorded in a collection's ``what`` (manifest, journal); raises ValueError
    unless ``rel`` is a relative path without ``..`` (e.g. ``fit/highway-00000.safetensors``)."""
    if not isinstance(rel, str) or not rel:
        raise ValueError(f"{what} of {root}: shard path must be a non-empty string relative to the collection root, "
                         f"got {rel!r}")
    parts = PurePosixPath(rel.replace("\\", "/")).parts
    if os.path.isabs(rel) or rel.startswith(("/", "\\")) or ".." in parts or (parts and ":" in parts[0]):
        raise ValueError(f"{what} of {root}: shard path {rel!r} points outside the collection root; expected a "
                         "relative path like 'fit/highway-00000.safetensors' (no absolute paths, no '..'). "
                         "The file was edited by hand or is not a collection manifest: re-collect")
    return Path(root) / rel


def append_journal(root: str | os.PathLike, rel: str, sha256: str, size: int) -> None:
    """Append one record to ``root/checksums.jsonl`` with a single O_APPEND write (safe from parallel workers),
    flushed to disk before the caller renames the shard into place."""
    line = (json.dumps({"path": rel, "sha256": sha256, "bytes": int(size)}, sort_keys=True) + "\n").encode()
    fd = os.open(Path(root) / JOURNAL, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, line)
        os.fsync(fd)
    finally:
        os.close(fd)


def read_journal(root: str | os.PathLike) -> dict[str, dict]:
    """Records of ``root/checksums.jsonl`` by path (the last record of a path wins); a torn or malformed line (a
    kill mid-write) is skipped with a warning: its shard then has no record and is collected again."""
    path = Path(root) / JOURNAL
    out: dict[str, dict] = {}
    if not path.exists():
        return out
    for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            out[str(rec["path"])] = {"sha256": str(rec["sha256"]), "bytes": int(rec["bytes"])}
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            warnings.warn(f"{path}:{n}: skipping a torn or malformed checksum record {line[:80]!r}", stacklevel=2)
    return out


def repair_journal(root: str | os.PathLike) -> int:
    """Rewrite ``root/checksums.jsonl`` atomically without its torn or malformed lines (warned about by
    :func:`read_journal`), so that the next append starts on a line of its own. Returns the lines dropped."""
    path = Path(root) / JOURNAL
    if not path.exists():
        return 0
    text = path.read_text(errors="replace")
    records = read_journal(root)
    lines = [json.dumps({"path": k, **v}, sort_keys=True) for k, v in records.items()]
    dropped = sum(1 for line in text.splitlines() if line.strip()) - len(lines)
    if dropped or (text and not text.endswith("\n")):
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text("".join(line + "\n" for line in lines))
        os.replace(tmp, path)
    return dropped


def recorded_checksums(root: str | os.PathLike) -> dict[str, dict]:
    """Every trusted record of the shards of ``root``, by relative path: ``{"sha256", "bytes"}`` from the manifest
    (if any, and readable), updated by the journal (newer: written by runs after that manifest)."""
    root = Path(root)
    out: dict[str, dict] = {}
    manifest = root / "manifest.json"
    if manifest.exists():
        try:
            for s in json.loads(manifest.read_text()).get("shards", []):
                out[str(s["path"])] = {"sha256": str(s["sha256"]), "bytes": int(s["bytes"])}
        except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as e:
            warnings.warn(f"{manifest} is unreadable ({e}); its shards count as unrecorded", stacklevel=2)
    out.update(read_journal(root))
    return out


def clean_temporaries(root: str | os.PathLike, splits) -> list[Path]:
    """Delete what an interrupted collection leaves: our ``*.safetensors.tmp<pid>`` files, safetensors' own
    ``.tmpXXXXXX`` files (it writes to one and renames it), and ``*.json(l).tmp`` in the root. Returns the paths."""
    root = Path(root)
    stale = [p for split in splits for pattern in ("*.safetensors.tmp*", ".tmp*")
             for p in (root / split).glob(pattern) if p.is_file()]
    stale += [p for pattern in ("*.json.tmp", "*.jsonl.tmp") for p in root.glob(pattern) if p.is_file()]
    for p in stale:
        p.unlink()
    return stale


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 (hex) of a file's bytes (``hashlib.file_digest``): shard checksums (here and in agents.data.dataset)
    and checkpoint fingerprints (agents.train.scorer)."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def content_sha256(path: str | os.PathLike) -> str:
    """SHA-256 (hex) of a safetensors file's tensors -- every name, dtype, shape and byte -- without its metadata
    (a shard's metadata names the simulator source it was collected with): equal for the same arrays however they
    were written. Reads the whole file."""
    import json
    import struct

    with open(path, "rb") as fh:
        (n,) = struct.unpack("<Q", fh.read(8))
        header = json.loads(fh.read(n))
        header.pop("__metadata__", None)
        h = hashlib.sha256(json.dumps(header, sort_keys=True).encode())
        while chunk := fh.read(1 << 24):
            h.update(chunk)
    return h.hexdigest()


def unverified(path: Path, record: dict | None) -> str:
    """Why the shard at ``path`` cannot be trusted against ``record`` ({"sha256", "bytes"} from the run that wrote
    it; agents.data.integrity), or "" when it matches (reads every byte)."""
    if record is None:
        return "has no checksum record from the run that wrote it"
    size = path.stat().st_size
    if size != record["bytes"]:
        return f"is {size} bytes, its record says {record['bytes']} (truncated or overwritten)"
    if file_sha256(path) != record["sha256"]:
        return "does not match its recorded SHA-256 (corrupt on disk)"
    return ""
