"""What ``agents.train.pipeline`` knows of a stage that already ran: its mark, ``<root>/pipeline/<stage>.json``
(docs/DESIGN.md, "Resuming on another machine").

A mark records the stage's module, command line and ``inputs`` (the content digest of every collection in its
``--data``: :func:`agents.data.manifest.data_digest`), written only once the stage returned and wrote its output,
with ``output_digest`` (its output's digest then: :func:`output_digest`) and ``upstream`` (the ``output_digest``
each earlier stage it builds on had recorded when it started: :func:`upstream`). A stage is done when its output
exists and its mark matches the command line, the collections it would read now and the results it builds on; a
collection collected again to other bytes makes it "changed", an earlier stage that has run again since makes it
"stale" (a training stage then reruns from scratch either way).
This module also holds the two checks made before a stage runs: features its collections lack on this machine,
and a snapshot whose source a later stage has since overwritten.
"""

from __future__ import annotations

from pathlib import Path

from agents.data.manifest import data_digest
from editwm_env.io import JSONFileError, read_json

__all__ = ["TRAINING", "finished", "inputs", "output_digest", "upstream", "stale_upstream", "status", "rerun_argv",
           "features_missing", "superseded"]

TRAINING = ("agents.train.world_model", "agents.train.scorer")  # modules whose reruns on other data start --fresh


def finished(mark: Path) -> dict | None:
    """What a stage's mark records as finished (module, argv, inputs); None without a readable mark."""
    try:
        return read_json(mark)
    except JSONFileError:
        return None


def _data(argv: list[str]) -> list[str]:
    """The collections of a stage's ``--data`` (comma-separated)."""
    return argv[argv.index("--data") + 1].split(",")


def inputs(module: str, argv: list[str]) -> dict[str, str | None]:
    """The collections a stage reads (its ``--data``) -> :func:`data_digest`; a collection stage writes its
    ``--out`` and reads none."""
    if module == "agents.data.collect" or "--data" not in argv:
        return {}
    return {r: data_digest(r) for r in _data(argv)}


def output_digest(module: str, output: Path) -> str | None:
    """What a finished stage's mark records of its output: a collection's :func:`data_digest` (its arrays, so that
    one collected again to the same arrays is the same), any other output file's SHA-256; None where it is
    missing."""
    from agents.data.integrity import file_sha256

    if module == "agents.data.collect":
        return data_digest(output.parent)
    return file_sha256(output) if output.is_file() else None


def upstream(stages: list[str], marks: Path) -> dict[str, str | None]:
    """``stage -> the output_digest its mark records`` (None: no mark, or one from before they were recorded) for
    the earlier stages a stage builds on (``agents.train.pipeline`` says which)."""
    return {t: (finished(marks / f"{t}.json") or {}).get("output_digest") for t in stages}


def stale_upstream(record: dict, old: dict | None) -> list[str]:
    """The earlier stages that have run again since the stage of mark ``old`` did: their recorded output differs
    from the one it started from. A mark from before upstream was recorded: every earlier stage whose mark records
    an output (it ran, with this code, after that mark was written)."""
    now = record.get("upstream")
    if old is None or now is None:
        return []
    if "upstream" not in old:
        return [t for t, d in now.items() if d is not None]
    return [t for t, d in now.items() if old["upstream"].get(t) != d]


def status(record: dict, mark: Path, output: Path) -> str:
    """'done', 'stale' (an earlier stage it builds on has run again since: :func:`stale_upstream`), 'changed' (it
    ran with this command line on other data: the collections it read were collected again to other bytes) or
    'todo'. A mark from before the inputs were recorded counts by its command line."""
    old = finished(mark)
    if not output.exists() or old is None or (old.get("module"), old.get("argv")) != (record["module"], record["argv"]):
        return "todo"
    if stale_upstream(record, old):
        return "stale"
    return "done" if old.get("inputs", record["inputs"]) == record["inputs"] else "changed"


def rerun_argv(stage: str, module: str, argv: list[str], state: str, why: str = "") -> list[str]:
    """The command line a stage runs with: its own, and ``--fresh`` for a training stage rerun because the
    collections it read changed or a result it builds on did (its ``<stage>_last`` checkpoint continued other
    inputs); ``why`` names the stages of the latter."""
    if state not in ("changed", "stale"):
        return argv
    reason = (f"{why} ran again since it ran" if state == "stale" else
              "the collections it read were collected again to other bytes since it ran")
    print(f"[{stage}] {reason}: rerunning" + (" from scratch" if module in TRAINING else ""))
    return argv + ["--fresh"] if module in TRAINING and "--fresh" not in argv else argv


def features_missing(argv: list[str]) -> bool:
    """True where a stage reads ``--features`` and a shard of its ``--data`` has no feature file there (a fresh
    machine: collections and features are regenerated, only checkpoints are kept)."""
    from agents.data.dataset import ShardError
    from agents.train.features import feature_files

    if "--features" not in argv or "--data" not in argv:
        return False
    feats = Path(argv[argv.index("--features") + 1])
    try:
        return any(not dst.is_file() for root in _data(argv) for _, dst in feature_files(root, feats))
    except (FileNotFoundError, ShardError):
        return False  # no collection to cache: the stage's own error names it


def superseded(stage: str, cmds: dict, stages: list[str], marks: Path, ran: dict) -> str | None:
    """For a snapshot stage about to run: a later stage that has run since and overwritten one of the files it
    copies (the snapshot would copy that stage's result, not the one the snapshot stands for), unless the stage
    that wrote the file before it ran in this invocation. None where the copy is safe."""
    module, argv, _ = cmds[stage]
    if module != "agents.train.snapshot":
        return None
    from agents.train.snapshot import copied_files

    sources = copied_files(argv)
    i = stages.index(stage)
    if any(cmds[t][2] in sources and t in ran for t in stages[:i]):
        return None
    for later in stages[i + 1:]:
        m, a, out = cmds[later]
        if out in sources and status({"module": m, "argv": a, "inputs": {}}, marks / f"{later}.json", out) != "todo":
            return later  # it ran (on whichever data) after the file's writer
    return None
