"""Result files of benchmarks.closed_loop that survive reruns, kills and code changes.

* **Resume key.** A row of ``episodes.jsonl`` is reused only when its ``setup`` equals the setup the rerun would
  run it with: :func:`setup_key` of everything that changes a row - the resolved env config of the agent's env, the
  metric version, the source version (:func:`source_version`: a hash of the editwm_env, agents and benchmarks
  sources), the agent text and the runner options it takes, and the content hashes of the checkpoint files it loads
  (:func:`checkpoint_hashes`). Raw ``--config`` text or a checkpoint *path* no longer decide it.
* **Torn lines.** :func:`read_rows` skips a line that is not a JSON object (a kill mid-write) with a warning and
  rewrites the file atomically without it, so the next append starts on a line of its own.
* **Readers** (benchmarks.compare): :func:`checked_rows` refuses rows of the wrong shape and conflicting duplicates
  (exact duplicates are dropped with a warning), :func:`run_config` says which env config a run used (refusing a
  file that mixes several), :func:`check_metrics` refuses a metric no row has.
* **--fresh** moves the previous results aside (:func:`move_aside`: ``episodes.jsonl`` ->
  ``episodes.<UTC time>.jsonl``, the same for ``episodes.json``, ``episodes.csv`` and ``summary.json``): nothing is
  deleted, and no summary of the old rows is left beside the new ones.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Callable

__all__ = ["ROWS", "DERIVED", "ROW_FORMAT", "source_version", "checkpoint_hashes", "checkpoint_files", "setup_key",
           "row_setups", "check_run_args", "read_rows", "move_aside", "checked_rows", "run_config", "check_metrics"]

ROWS = "episodes.jsonl"
DERIVED = ("episodes.json", "episodes.csv", "summary.json")  # rewritten from the rows at the end of every run
ROW_FORMAT = "closed-loop-row-2"  # bump when the runner changes what a row holds
_SOURCES = ("editwm_env", "agents", "benchmarks")  # packages whose code makes a row (env, agents, the runner)
_HASHES: dict[tuple, str] = {}  # (path, size, mtime_ns) -> SHA-256, so a run hashes each checkpoint once


def source_version(repo: str | os.PathLike | None = None) -> str:
    """SHA-256 (hex) of every ``*.py`` under editwm_env/, agents/ and benchmarks/ (relative path and bytes, sorted):
    any code change, committed or not, gives another version."""
    repo = Path(repo) if repo else Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for package in _SOURCES:
        for p in sorted((repo / package).rglob("*.py")):
            h.update(str(p.relative_to(repo)).encode() + b"\0")
            h.update(p.read_bytes())
    return h.hexdigest()


def checkpoint_hashes(files: list[str | os.PathLike]) -> dict[str, str]:
    """``{path: SHA-256}`` of checkpoint files (a missing file maps to ``"missing"``), hashed once per process while
    the file's size and mtime stay the same."""
    from agents.data.integrity import file_sha256

    out = {}
    for f in files:
        p = Path(f)
        if not p.is_file():
            out[str(p)] = "missing"
            continue
        st = p.stat()
        key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
        if key not in _HASHES:
            _HASHES[key] = file_sha256(p)
        out[str(p)] = _HASHES[key]
    return out


def setup_key(parts: dict) -> str:
    """SHA-256 (hex) of ``parts`` as canonical JSON (sorted keys; paths and other objects as strings)."""
    return hashlib.sha256(json.dumps({"format": ROW_FORMAT, **parts}, sort_keys=True, default=str,
                                     allow_nan=True).encode()).hexdigest()


def checkpoint_files(spec, options: dict) -> list[Path]:
    """The weight files the learned agent of registry ``spec`` loads with runner ``options`` (agents.editwm.planner's
    layout: encoder, world model, the variant's scorer); [] for agents without a planner variant."""
    if not spec.variant:
        return []
    from agents.editwm.planner import encoder_path, scorer_path, world_model_path

    root = options.get("checkpoints") or spec.options.get("checkpoints") or "checkpoints/default"
    return [encoder_path(root), world_model_path(root), scorer_path(root, spec.variant)]


def row_setups(scenarios: list[str], agents: dict, make_env: Callable, config_text: str, runner: dict,
               cameras: bool) -> tuple[dict, dict]:
    """The resume key of every (scenario, agent) and the resolved env config of every scenario's expert env.

    Args:
        agents: name -> the agent made from it (with its share of ``runner``), as benchmarks.closed_loop checked it.
        make_env: ``make_env(scenario, agent) -> env`` (benchmarks.closed_loop's, with --config and --cameras).
        config_text: the raw ``--config`` (for the error message).
        runner: the runner-wide agent options (checkpoints, bf16, ...); each agent takes its share.

    Returns ``({(scenario, agent): setup_key}, {"source_version": ..., "resolved": {scenario: config}})``. Every env
    is made here, before any episode, so a ``--config`` the env rejects is one clear error (SystemExit)."""
    from agents import agent_spec
    from editwm_env.config import to_dict
    from editwm_env.metrics import METRIC_VERSION

    source = source_version()
    setups, resolved = {}, {}
    for name, agent in agents.items():
        spec = agent_spec(name)
        options = spec.select(runner)
        weights = checkpoint_hashes(checkpoint_files(spec, options))
        for s in scenarios:
            try:
                env = make_env(s, agent)
            except Exception as e:  # the env's own config checks (ConfigError, ...), named for the user
                raise SystemExit(f"--config {config_text}: the {s} env rejects it: {type(e).__name__}: {e}") from None
            cfg = to_dict(env.unwrapped.config)
            env.close()
            if name == "expert":
                resolved[s] = cfg
            setups[(s, name)] = setup_key({"env": cfg, "metric_version": METRIC_VERSION, "source": source,
                                           "agent": name, "options": options, "checkpoints": weights,
                                           "cameras": bool(cameras)})
    return setups, {"source_version": source, "resolved": resolved}


def check_run_args(seed_start: int, max_failure_rate: float, out: str) -> None:
    """benchmarks.closed_loop's checks of seeds, failure rate and output directory, before any work (SystemExit
    with one clear line each)."""
    from agents.data.collect import BENCHMARK_SEED_START, SPLIT_SEED_START

    if seed_start < BENCHMARK_SEED_START:
        ranges = ", ".join(f"{k} {v}.." for k, v in SPLIT_SEED_START.items())
        raise SystemExit(f"--seed-start {seed_start} is inside the training data's seeds (below "
                         f"{BENCHMARK_SEED_START}: {ranges}); closed-loop seeds start at {BENCHMARK_SEED_START}")
    if not 0.0 <= max_failure_rate <= 1.0:  # also refuses NaN
        raise SystemExit(f"--max-failure-rate must be a share in [0, 1] (e.g. 0.05), got {max_failure_rate}")
    if Path(out).exists() and not Path(out).is_dir():
        raise SystemExit(f"--out {out} is a file; expected a directory (new or holding earlier results)")


def _warn(text: str) -> None:
    print(f"warning: {text}", file=sys.stderr, flush=True)


def read_rows(path: str | os.PathLike) -> list[dict]:
    """The rows (JSON objects, one a line) of ``path``; [] when it does not exist. A torn or malformed line is
    skipped with a warning on stderr, and the file is then rewritten atomically without it (also when only the
    final line break is missing)."""
    path = Path(path)
    if not path.exists():
        return []
    text = path.read_text(errors="replace")
    rows, kept, bad = [], [], []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
            if not isinstance(row, dict) or not {"scenario", "agent", "seed"} <= row.keys():
                raise ValueError("not a row object with scenario, agent and seed")
        except ValueError as e:
            bad.append(n)
            _warn(f"{path}:{n}: skipping a torn or malformed row ({e}): {line[:60]!r}")
            continue
        rows.append(row)
        kept.append(line)
    if bad or (text and not text.endswith("\n")):
        tmp = path.with_name(f".{path.name}.repair.tmp")
        with open(tmp, "w") as fh:
            fh.write("".join(line + "\n" for line in kept))
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        if bad:
            _warn(f"{path}: rewrote it without the {len(bad)} bad line(s) {bad}; those episodes run again")
    return rows


def move_aside(out: str | os.PathLike) -> list[Path]:
    """For ``--fresh``: rename ``episodes.jsonl`` and the files derived from it (:data:`DERIVED`) in ``out`` to
    ``<stem>.<UTC time>[-n]<suffix>`` (one time for all of them). Returns the new paths; nothing is deleted."""
    out = Path(out)
    present = [out / name for name in (ROWS, *DERIVED) if (out / name).exists()]
    if not present:
        return []
    stamp, n = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()), 0
    while True:
        tag = stamp if n == 0 else f"{stamp}-{n}"
        targets = [p.with_name(f"{p.stem}.{tag}{p.suffix}") for p in present]
        if not any(t.exists() for t in targets):
            break
        n += 1
    # the rows last: an interrupted move never leaves a summary beside rows it does not describe
    for p, t in sorted(zip(present, targets), key=lambda pt: pt[0].name == ROWS):
        os.replace(p, t)
    return targets


_ROW_KEYS = ("scenario", "agent", "seed")
IGNORED_CONFIG_FIELDS = ("render_cameras",)  # fields that change no score (cameras are off for the baselines)


def checked_rows(rows, path: str | os.PathLike) -> list[dict]:
    """``rows`` (the parsed episodes.json at ``path``) as a list of row objects, one per (scenario, agent, seed):
    SystemExit for a value that is not a list of objects with scenario, agent and seed, or for two different rows of
    one episode; an exact duplicate is dropped with a warning (it would count an episode twice)."""
    if not isinstance(rows, list) or not all(isinstance(r, dict) and set(_ROW_KEYS) <= r.keys() for r in rows):
        raise SystemExit(f"{path}: expected a JSON list of episode rows (objects with scenario, agent and seed), as "
                         "benchmarks.closed_loop writes to episodes.json")
    out, seen = [], {}
    for r in rows:
        key = tuple(r[k] for k in _ROW_KEYS)
        if key in seen:
            if seen[key] != r:
                raise SystemExit(f"{path}: episode {key} appears twice with different values; one run per episode "
                                 "(rerun benchmarks.closed_loop into a clean --out, or remove one copy)")
            _warn(f"{path}: dropped an exact duplicate row of episode {key} (it would be counted twice)")
            continue
        seen[key] = r
        out.append(r)
    return out


def _comparable(config):
    if isinstance(config, dict):
        return {k: _comparable(v) for k, v in config.items() if k not in IGNORED_CONFIG_FIELDS}
    return config


def run_config(path: str | os.PathLike, rows: list[dict]) -> dict:
    """The env config of a run, per scenario: ``summary.json``'s resolved configs beside ``path`` (a result
    directory or its episodes.json) when present, else ``{"overrides": <the rows' --config>}``. SystemExit when the
    rows hold several --config values. Fields that change no score (:data:`IGNORED_CONFIG_FIELDS`) are left out."""
    from editwm_env.io import JSONFileError, read_json

    p = Path(path)
    raw = {r.get("config") for r in rows}
    if len(raw) > 1:
        raise SystemExit(f"{p}: its rows were made with {len(raw)} different --config values {sorted(map(str, raw))}; "
                         "compare one configuration at a time")
    summary = (p if p.is_dir() else p.parent) / "summary.json"
    if summary.exists():
        try:
            resolved = read_json(summary).get("config", {}).get("resolved")
        except (JSONFileError, AttributeError):
            resolved = None
        if isinstance(resolved, dict) and resolved:
            return {s: _comparable(c) for s, c in resolved.items()}
    return {"overrides": raw.pop()}


def check_metrics(rows: list[dict], metrics: list[str], path: str | os.PathLike) -> None:
    """SystemExit naming every metric of ``metrics`` that no row of ``path`` holds, and the numeric fields that
    are there."""
    present = {k for r in rows for k, v in r.items() if isinstance(v, (int, float)) and not isinstance(v, bool)
               or (v is None and k not in _ROW_KEYS)}
    unknown = [m for m in metrics if m not in present]
    if unknown:
        raise SystemExit(f"unknown metric {', '.join(map(repr, unknown))} in --metrics: no row of {path} has it; "
                         f"available: {', '.join(sorted(present - set(_ROW_KEYS)))}")
