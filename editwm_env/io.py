"""Result files: one atomic JSON writer and one reader.

Every JSON file a command writes goes through :func:`write_json`: the text is written to a temporary file in the
target's own directory, flushed and fsync'ed, then renamed over the target with ``os.replace``, so a reader (or a
rerun after a kill) sees either the old file or the new one, never a torn one.

The files are standard JSON (RFC 8259), which has no NaN or Infinity: :func:`finite_json` turns every non-finite
float (Python or numpy) into ``null`` before encoding, and the encoder runs with ``allow_nan=False`` to prove none
is left. Readers take ``null`` where a number was not finite (e.g. ``collision_time`` of an episode without a
collision, a bootstrap interval of an empty sample); :func:`read_json` still accepts the ``NaN`` tokens of files
written before.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

__all__ = ["finite_json", "dumps", "write_json", "read_json", "JSONFileError"]


class JSONFileError(ValueError):
    """A JSON file that is missing, unreadable or not valid JSON; the message names the file."""


def finite_json(obj: Any) -> Any:
    """``obj`` with every non-finite float (``float`` or numpy floating scalar) replaced by None, recursively
    through dicts, lists and tuples (tuples become lists, as JSON has them). Other values are returned as they are
    (numpy arrays and other objects are left to the encoder's ``default``)."""
    if isinstance(obj, (float, np.floating)):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_json(v) for v in obj]
    return obj


def dumps(obj: Any, *, indent: int | None = None, sort_keys: bool = False,
          default: Callable[[Any], Any] | None = None) -> str:
    """``json.dumps`` of :func:`finite_json` (obj) with ``allow_nan=False``: standard JSON, non-finite floats as
    null. ``default`` converts what JSON does not know (e.g. ``float`` for numpy scalars, ``str`` for paths); a
    non-finite float it returns is an error (ValueError), as is any other value JSON cannot hold."""
    return json.dumps(finite_json(obj), indent=indent, sort_keys=sort_keys, default=default, allow_nan=False)


def write_json(path: str | os.PathLike, obj: Any, *, indent: int | None = 1, sort_keys: bool = False,
               default: Callable[[Any], Any] | None = None, newline: bool = False) -> Path:
    """Write ``obj`` as standard JSON (see :func:`dumps`) to ``path`` atomically: a temporary file in the same
    directory (created with the parents if missing), flushed and fsync'ed, then ``os.replace``. ``newline`` adds
    a final line break. Returns the path. On any error the temporary file is removed and the target is untouched."""
    path = Path(path)
    text = dumps(obj, indent=indent, sort_keys=sort_keys, default=default) + ("\n" if newline else "")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; result files are as readable as any other file
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read_json(path: str | os.PathLike) -> Any:
    """The JSON value in ``path``. ``null`` stays None (where the writer had a non-finite number); the ``NaN`` /
    ``Infinity`` tokens of older files are still read as floats. Raises :class:`JSONFileError` naming the file
    when it is missing, unreadable or not valid JSON (e.g. cut short)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise JSONFileError(f"{path}: cannot read it ({e.strerror or e})") from e
    try:
        return json.loads(text)
    except ValueError as e:
        raise JSONFileError(f"{path} is not valid JSON ({e}): a file cut short by a kill? rerun the command "
                            "that writes it") from e
