"""What identifies a collection (agents.data.collect): the shard format and its header, the hashes that key a
collection (env config, simulator source, driver weights), and the manifest of a finished one."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

from safetensors import safe_open

from agents.cli import parse_config
from agents.data.integrity import JOURNAL, content_sha256, file_sha256

__all__ = ["FORMAT", "META_KEY", "shard_name", "shard_meta", "env_source_hash", "weights_hash", "data_digest",
           "full_configs", "build_manifest"]

FORMAT = "editwm-scenes-1"
META_KEY = "editwm"  # the safetensors metadata key of a shard's JSON metadata


def shard_name(scenario: str, seed: int) -> str:
    return f"{scenario}-{seed:05d}.safetensors"


def shard_meta(path: Path) -> dict:
    """Header metadata of a shard (cheap: the tensors are not read); {} if it has none."""
    with safe_open(str(path), framework="np") as f:
        return json.loads((f.metadata() or {}).get(META_KEY, "{}"))


def weights_hash(checkpoints: str) -> str:
    """SHA-256 over every ``*.safetensors`` under a checkpoint root (names and checksums): on-policy data depends
    on the driver's weights, so new weights in the same directory are another collection."""
    h = hashlib.sha256()
    root = Path(checkpoints)
    for p in sorted(root.rglob("*.safetensors")):
        h.update(f"{p.relative_to(root)}:{file_sha256(p)}\n".encode())
    return h.hexdigest()


_DIGESTS: dict[tuple[str, str], str] = {}  # (root, its manifest's shard checksums) -> data_digest, per process


def data_digest(root: str | Path) -> str | None:
    """SHA-256 over a collection's arrays (every shard's path and :func:`~agents.data.integrity.content_sha256`,
    which leaves out the shard's metadata, the simulator source among it): equal exactly when a collection was
    collected again to the same arrays, even by other code. None without a readable manifest. Computed once per
    process for one manifest (it reads every shard)."""
    from agents.data.dataset import ShardError, read_manifest

    try:
        shards = sorted(read_manifest(root)["shards"], key=lambda e: str(e["path"]))
        key = (str(root), json.dumps([[str(e["path"]), str(e["sha256"])] for e in shards]))
        if key not in _DIGESTS:
            h = hashlib.sha256()
            for e in shards:
                h.update(f"{e['path']}:{content_sha256(Path(root) / e['path'])}\n".encode())
            _DIGESTS[key] = h.hexdigest()
    except (FileNotFoundError, ShardError, KeyError, TypeError, OSError, ValueError):
        return None
    return _DIGESTS[key]


def env_source_hash() -> str:
    """SHA-256 of the environment's Python sources (editwm_env/**/*.py): data collected by different simulator
    code must not be mixed in one collection."""
    import editwm_env

    base = Path(editwm_env.__file__).parent
    h = hashlib.sha256()
    for p in sorted(base.rglob("*.py")):
        h.update(str(p.relative_to(base)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def full_configs(cfg: dict, scenarios: list[str]) -> dict:
    """The exact, complete env config of every scenario (every field, after the scenario's defaults)."""
    from editwm_env.config import EnvConfig, from_dict, to_dict
    from editwm_env.env import SCENARIO_DEFAULTS

    out = {}
    for s in scenarios:
        base = from_dict(EnvConfig, {"scene": SCENARIO_DEFAULTS[s]})
        out[s] = json.loads(json.dumps(to_dict(from_dict(EnvConfig, cfg, base))))
    return out


def build_manifest(root: Path, jobs, args, configs: dict, config_hash: str, source: str,
                   records: dict[str, dict]) -> dict:
    """The manifest of a complete collection, from its shards and the checksum ``records`` of the runs that wrote
    them (agents.data.integrity; deterministic: no times, no paths outside root)."""
    from editwm_env.metrics import METRIC_VERSION

    shards, splits = [], {}
    for split, scenario, seed in jobs:
        rel = f"{split}/{shard_name(scenario, seed)}"
        meta = shard_meta(root / rel)
        n, size = int(meta["scenes"]), (root / rel).stat().st_size
        if rel not in records or records[rel]["bytes"] != size:
            raise RuntimeError(f"{root / rel} has no checksum record of {size} bytes from the run that wrote it "
                               f"({JOURNAL} or manifest.json); rerun to collect it again")
        shards.append({"path": rel, "split": split, "scenario": scenario, "seed": seed, "scenes": n,
                       "frames": int(meta["frames"]), "bytes": size, "sha256": records[rel]["sha256"]})
        s = splits.setdefault(split, {"episodes": 0, "scenes": 0, "frames": 0, "bytes": 0, "per_scenario": {}})
        s["episodes"] += 1
        s["scenes"] += n
        s["frames"] += int(meta["frames"])
        s["bytes"] += size
        ps = s["per_scenario"].setdefault(scenario, {"episodes": 0, "scenes": 0})
        ps["episodes"] += 1
        ps["scenes"] += n
    for split, s in splits.items():
        seeds = sorted({sh["seed"] for sh in shards if sh["split"] == split})
        s["seeds"] = [seeds[0], seeds[-1]]
    scenes = sum(s["scenes"] for s in splits.values())
    total = sum(s["bytes"] for s in splits.values())
    skip = ("workers", "max_shards", "out", "backend", "address") + (("driver", "checkpoints", "expert_mix", "round")
                                                if args.driver == "expert" else ()) + (() if args.depth else ("depth",))
    skip += () if args.counterfactuals else ("counterfactuals",)
    skip += () if args.facts else ("facts",)
    data_args = {k: v for k, v in dataclasses.asdict(args).items() if k not in skip}
    data_args["config"] = parse_config(args.config)
    return {"format": FORMAT, "metric_version": METRIC_VERSION, "config_hash": config_hash,
            "env_source_sha256": source, "args": data_args,
            "env_config": configs, "splits": splits, "scenes": scenes, "bytes": total,
            "mb_per_1000_scenes": total / 1e6 / max(scenes, 1) * 1000, "shards": shards}
