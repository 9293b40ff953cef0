"""Command lines from dataclasses: one ``--flag`` per field, the field's docstring as its help (CleanRL style), and
the parsers every command shares: comma-separated lists, ``--config`` JSON objects and nested config merges, and
:func:`run_cli`, every command's ``__main__``: bad input ends in one line naming it, never a traceback."""

from __future__ import annotations

import argparse
import ast
import copy
import dataclasses
import inspect
import json
import math
import os
import sys
from typing import Any, Callable, TypeVar

__all__ = ["field_docs", "dataclass_parser", "dataclass_cli", "parse_list", "parse_scenarios", "parse_config",
           "merge_nested", "run_cli", "USER_ERRORS"]

T = TypeVar("T")
_KINDS = {str: "names", int: "integers", float: "numbers"}


def field_docs(cls) -> dict[str, str]:
    """Field docstrings of a dataclass: the string literal right under each field, in ``cls`` and its dataclass
    bases (a field redeclared without a docstring keeps its base's)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass) or klass is object:
            continue
        body = ast.parse(inspect.getsource(klass)).body[0].body
        docs.update({a.target.id: b.value.value for a, b in zip(body, body[1:])
                     if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant)})
    return docs


class _HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Keeps a module docstring's layout as the description, and shows every default."""


def dataclass_parser(cls, description: str | None = None, exclude: tuple[str, ...] = ()) -> argparse.ArgumentParser:
    """An ArgumentParser with a ``--flag`` per field of ``cls`` (bools get ``--x / --no-x``), defaults shown.
    Fields in ``exclude`` get no flag (add them yourself, e.g. as a positional argument)."""
    p = argparse.ArgumentParser(description=description or cls.__doc__, formatter_class=_HelpFormatter)
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        if f.name in exclude:
            continue
        name = "--" + f.name.replace("_", "-")
        text = docs.get(f.name, "").replace("%", "%%")  # argparse %-formats help strings
        if isinstance(f.default, bool):
            p.add_argument(name, action=argparse.BooleanOptionalAction, default=f.default, help=text)
        else:
            p.add_argument(name, type=type(f.default), default=f.default, help=text)
    return p


def dataclass_cli(cls, argv=None, description: str | None = None):
    """Parse ``argv`` into an instance of dataclass ``cls``."""
    return cls(**vars(dataclass_parser(cls, description).parse_args(argv)))


def parse_list(text: str, flag: str, kind: Callable[[str], T] = str, *, choices=None, item: str = "value",
               distinct: bool = False, nonempty: bool = True, positive: bool = False) -> list[T]:
    """``"a, b,,c"`` -> ``[kind("a"), kind("b"), kind("c")]``: comma-separated items, blanks ignored, in order.

    ``flag`` (e.g. ``"--seeds"``) names the option in every error (SystemExit, before any work): an item ``kind``
    rejects, one not in ``choices`` ("unknown <item> ..."), repeated items with ``distinct``, an empty list with
    ``nonempty``, and with ``positive`` a value that is not a finite number > 0."""
    what = _KINDS.get(kind, getattr(kind, "__name__", "values"))
    items = [t.strip() for t in str(text).split(",") if t.strip()]
    try:
        values = [kind(t) for t in items]
    except ValueError:
        raise SystemExit(f"{flag} wants comma-separated {what}, got {text!r}") from None
    if nonempty and not values:
        raise SystemExit(f"{flag} is empty: give comma-separated {what}")
    if choices is not None:
        bad = [v for v in values if v not in choices]
        if bad:
            raise SystemExit(f"unknown {item} {', '.join(map(repr, bad))} in {flag}; available: "
                             f"{', '.join(map(str, choices))}")
    if distinct and len(set(values)) != len(values):
        raise SystemExit(f"{flag} must list distinct values, got {text!r}")
    if positive and not all(v > 0 and math.isfinite(v) for v in values):
        raise SystemExit(f"{flag} must list finite values > 0, got {text!r}")
    return values


def parse_scenarios(text: str, flag: str = "--scenarios") -> list[str]:
    """Comma-separated registered scenario names (:mod:`editwm_env.scenarios`), or ``all`` for every registered
    one in registry order; an unknown or repeated name is a SystemExit naming ``flag`` and the registered names."""
    from editwm_env.scenarios import scenario_names

    names = list(scenario_names())
    if str(text).strip() == "all":
        return names
    return parse_list(text, flag, choices=names, item="scenario", distinct=True)


def parse_config(text: str, flag: str = "--config") -> dict[str, Any]:
    """The env-config overrides of a ``--config``-style option: a JSON object, else SystemExit naming ``flag``,
    what arrived and the shape expected."""
    example = '\'{"scene": {"duration": 10}}\''
    try:
        value = json.loads(text)
    except (TypeError, ValueError) as e:
        raise SystemExit(f"{flag} must be a JSON object such as {example}, got {text!r} ({e})") from None
    if not isinstance(value, dict):
        raise SystemExit(f"{flag} must be a JSON object such as {example}, got {type(value).__name__} {text!r}")
    return value


def merge_nested(base: dict, extra: dict | None) -> dict:
    """A new dict: ``base`` updated with ``extra``, where both hold a dict under the same key the two are merged
    the same way (so ``{"scene": {"duration": 10}}`` changes one field of the scene section); the inputs are not
    modified and the result shares no mutable value with them."""
    out = copy.deepcopy(base)
    for key, value in (extra or {}).items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_nested(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


USER_ERRORS: dict[str, tuple[str, ...]] = {
    "editwm_env.fields": ("ConfigError",),  # a config value out of its type or range
    "editwm_env.io": ("JSONFileError",),  # a result or metadata file that is not the JSON it should be
    "editwm_env.scenarios.registry": ("UnknownScenarioError",),
    "editwm_env.render.record": ("RecordError",),
    "agents.base": ("EnvConfigConflict",),  # an agent's env config contradicts --config
    "agents.registry": ("AgentError",),  # an unknown agent, or options it does not take
    "agents.editwm.presets": ("PresetError",),
    "agents.editwm.checkpoint": ("CheckpointError",),  # missing, poisoned or mismatched weights
    "agents.data.dataset": ("ShardError",),  # a data shard that fails its checksum or shape checks
}
"""The errors that describe a user's input rather than a bug: module -> class names. :func:`run_cli` prints them (and
FileNotFoundError, whose message names the path) as one line. A module that was never imported cannot have raised
its error, so only imported ones are looked up: naming an error here imports nothing."""


def _user_error_types() -> tuple[type, ...]:
    found: list[type] = [FileNotFoundError]
    for module, names in USER_ERRORS.items():
        mod = sys.modules.get(module)
        found += [getattr(mod, n) for n in names if mod is not None and hasattr(mod, n)]
    return tuple(found)


def run_cli(main: Callable[[], Any]) -> Any:
    """Run a command's ``main()``. An error in :data:`USER_ERRORS` (bad config, unknown preset / agent / scenario,
    missing or corrupt file) exits with status 1 and one line, ``error: <message>``, on stderr; anything else is a
    bug and keeps its traceback. ``EDITWM_TRACEBACK=1`` keeps the traceback for user errors too."""
    try:
        return main()
    except Exception as e:  # noqa: BLE001  (re-raised unless it is a user error)
        if os.environ.get("EDITWM_TRACEBACK") == "1" or not isinstance(e, _user_error_types()):
            raise
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(1) from None

