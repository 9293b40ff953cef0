"""Copy what a learned planner loads into a checkpoint directory of its own (docs/DESIGN.md, "Resuming on another
machine").

The on-policy rounds of ``agents.train.pipeline`` retrain their driver in place, so the planner that collected
round r is overwritten by round r's own training. The pipeline snapshots each round's driver first and lets the
round's collection load the snapshot: the round can then be collected again, bit for bit on the same machine, by a
later session that has only the checkpoints (data and features are regenerated, not shipped), and the snapshot
records which planner collected which round. ``--encoder-only`` copies just the frozen encoder (a replicate that
shares the shipped encoder: ``agents.train.pipeline --encoder-from``).

    python -m agents.train.snapshot --checkpoints checkpoints/default --agent nofuture --out checkpoints/default/rounds/round1_driver
    python -m agents.train.snapshot --checkpoints checkpoints/default --encoder-only --out checkpoints/seed1

Each file is copied to a temporary name beside its target and renamed: an interrupted copy leaves no partial
checkpoint. The files are read from ``<checkpoints>/{encoder,world_model,scorer}/`` and written under the same
layout in ``--out``.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from agents.cli import dataclass_cli, run_cli

__all__ = ["Args", "planner_files", "copied_files", "snapshot", "main"]


@dataclass
class Args:
    """Copy a learned planner's checkpoint files (or only its frozen encoder) into a directory of their own."""

    checkpoints: str = ""
    """Source checkpoint root (encoder/, world_model/, scorer/); required."""
    out: str = ""
    """Destination checkpoint root (created; the same layout); required."""
    agent: str = "nofuture"
    """The learned planner whose files are copied (an agents.registry name: nofuture, normal_only, editwm, ...)."""
    encoder_only: bool = False
    """Copy only the frozen encoder, encoder/encoder.safetensors (--agent is then ignored)."""


def planner_files(agent: str, encoder_only: bool = False) -> list[Path]:
    """The files (relative to a checkpoint root) that learned planner ``agent`` loads; SystemExit for an agent
    that loads none (not a learned planner, or unknown)."""
    from agents.editwm.planner import encoder_path, scorer_path, world_model_path
    from agents.registry import AgentError, variant_of

    root = Path()
    if encoder_only:
        return [encoder_path(root)]
    try:
        variant = variant_of(agent)
    except AgentError as e:
        raise SystemExit(f"--agent: {e}") from e
    if variant is None:
        raise SystemExit(f"--agent {agent!r} is not a learned planner: it loads no checkpoint to copy")
    files = [encoder_path(root), scorer_path(root, variant)]
    return files + ([world_model_path(root)] if variant != "nofuture" else [])


def copied_files(argv: list[str]) -> set[Path]:
    """The source files (paths under ``--checkpoints``) that this command line would copy."""
    args = dataclass_cli(Args, argv)
    return {Path(args.checkpoints) / f for f in planner_files(args.agent, args.encoder_only)}


def _copy_atomic(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=dst.parent, prefix=f".{dst.name}.", suffix=".tmp")
    os.close(fd)
    try:
        shutil.copyfile(src, tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, dst)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def snapshot(src: str | os.PathLike, out: str | os.PathLike, files: list[Path]) -> list[Path]:
    """Copy ``files`` (relative paths) from root ``src`` to root ``out``; every source is checked before any is
    copied (FileNotFoundError naming the first missing one). Returns the written paths."""
    src, out = Path(src), Path(out)
    if src.resolve() == out.resolve():
        raise SystemExit(f"--out {out} is the source checkpoint root itself")
    missing = [src / f for f in files if not (src / f).is_file()]
    if missing:
        raise FileNotFoundError(f"{missing[0]} not found: nothing copied (the snapshot needs "
                                f"{', '.join(str(src / f) for f in files)})")
    for f in files:
        _copy_atomic(src / f, out / f)
    return [out / f for f in files]


def main(argv=None) -> list[Path]:
    args = dataclass_cli(Args, argv, description=__doc__)
    if not args.checkpoints or not args.out:
        raise SystemExit("--checkpoints and --out are both required (source and destination checkpoint roots)")
    files = planner_files(args.agent, args.encoder_only)
    written = snapshot(args.checkpoints, args.out, files)
    print(f"{len(written)} files {args.checkpoints} -> {args.out}: {', '.join(str(f) for f in files)}")
    return written


if __name__ == "__main__":
    run_cli(main)
