"""Type- and range-checked fields of the frozen config dataclasses, checked generically from their annotations.

Each field states its range once, next to its declaration, with :func:`checked`; ``__post_init__`` calls
:func:`check_fields`, which checks every field against its annotation and that range::

    @dataclass(frozen=True)
    class SceneConfig:
        vehicles: int = checked(20, ge=0, le=200)  # then its docstring, as for any field

        def __post_init__(self) -> None:
            check_fields(self, "scene")

What each annotation admits (anything else raises :class:`ConfigError` naming the field path, e.g.
``scene.vehicles``, the value and what was expected):

* ``bool``: only ``True`` / ``False`` (also numpy bools), never ``"no"`` or ``1``;
* ``int``: Python or numpy integers, never a bool, a float (``2.5`` or ``2.0``) or a string;
* ``float``: any finite real number (ints accepted), never a bool, NaN or inf;
* ``str``: a string; ``tuple[T, T]`` / ``tuple[T, ...]``: a tuple (or list, stored as a tuple) of checked ``T``;
* ``X | None``: ``None`` or an ``X``; a dataclass type: an instance of it.

The range (``ge``/``gt``/``le``/``lt``, ``choices``, ``odd``) applies to every number of a field, also inside
tuples; ``length`` and ``ordered`` (non-decreasing) apply to a tuple field itself.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["ConfigError", "Rule", "checked", "check_fields", "rule_of"]

_RULE_KEY = "editwm_rule"


class ConfigError(ValueError):
    """A configuration value or key is not what the environment expects. ``field`` is the offending field's path
    (e.g. ``"scene.vehicles"``, ``"scene.ego_speed[1]"``) when one field is to blame, else None."""

    def __init__(self, message: str, field: str | None = None):
        super().__init__(message)
        self.field = field

    def __reduce__(self):  # keep ``field`` across pickling (worker processes)
        return type(self), (str(self), self.field)


@dataclass(frozen=True)
class Rule:
    """The admissible range of one field (None: no bound)."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple | None = None
    """The value must be one of these."""
    odd: bool = False
    """Integers only: must be odd."""
    length: int | None = None
    """Variable-length tuples (``tuple[T, ...]``): exactly this many elements."""
    ordered: bool = False
    """Tuples: elements non-decreasing (e.g. a (low, high) range)."""
    note: str = ""
    """Why, appended to the error message."""

    def admits(self, x: Any) -> bool:
        """Whether the scalar ``x`` (already type-checked) lies in the range."""
        if self.choices is not None and x not in self.choices:
            return False
        return not ((self.ge is not None and not x >= self.ge) or (self.gt is not None and not x > self.gt)
                    or (self.le is not None and not x <= self.le) or (self.lt is not None and not x < self.lt)
                    or (self.odd and x % 2 == 0))

    def describe(self) -> str:
        """e.g. ``'>= 1 and <= 6'``, ``'in (10,)'`` ('' when unbounded)."""
        parts = [f"{op} {v:g}" for op, v in ((">=", self.ge), (">", self.gt), ("<=", self.le), ("<", self.lt))
                 if v is not None]
        if self.odd:
            parts.append("odd")
        if self.choices is not None:
            parts.append(f"in {self.choices!r}")
        return " and ".join(parts)


_NO_RULE = Rule()


def checked(default: Any = dataclasses.MISSING, *, default_factory: Any = dataclasses.MISSING,
            **rule: Any) -> Any:
    """A dataclass field with its admissible range: ``vehicles: int = checked(20, ge=0, le=200)``.

    ``rule`` holds the keyword arguments of :class:`Rule` (``ge``, ``gt``, ``le``, ``lt``, ``choices``, ``odd``,
    ``length``, ``ordered``, ``note``).
    """
    return dataclasses.field(default=default, default_factory=default_factory, metadata={_RULE_KEY: Rule(**rule)})


def rule_of(field: dataclasses.Field) -> Rule:
    """The :class:`Rule` declared with :func:`checked` (an unbounded rule for a plain field)."""
    return field.metadata.get(_RULE_KEY, _NO_RULE)


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def check_fields(obj: Any, section: str = "") -> None:
    """Check every field of the dataclass instance ``obj`` against its annotation and :class:`Rule`.

    Lists given for tuple fields are stored as tuples. ``section`` prefixes the field names in messages
    (``"scene"`` -> ``scene.vehicles``).

    Raises:
        ConfigError: naming the first offending field's path, its value and what was expected.
    """
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        path = f"{section}.{f.name}" if section else f.name
        value = getattr(obj, f.name)
        out = _check(value, hints[f.name], rule_of(f), path)
        if out is not value:
            object.__setattr__(obj, f.name, out)


def _is_bool(x: Any) -> bool:
    return isinstance(x, (bool, np.bool_))


def _is_int(x: Any) -> bool:
    return isinstance(x, (int, np.integer)) and not _is_bool(x)


def _is_real(x: Any) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not _is_bool(x)


_SCALARS = {bool: "a bool (true or false)", int: "an int", float: "a finite number", str: "a str"}


def _expected(tp: Any, rule: Rule) -> str:
    """What a field of annotation ``tp`` with ``rule`` admits, in words."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        return " or ".join(_expected(a, rule) for a in inner) + " or None"
    if origin is tuple:
        variable = len(args) == 2 and args[1] is Ellipsis
        n = rule.length if variable else len(args)
        count = f"{n} " if n is not None else ""
        elem = _expected(args[0], dataclasses.replace(rule, length=None, ordered=False))
        order = ", non-decreasing" if rule.ordered else ""
        return f"a list or tuple of {count}values{order}, each {elem}"
    if dataclasses.is_dataclass(tp):
        return f"a {tp.__name__} (or a dict of its fields)"
    words = _SCALARS.get(tp, getattr(tp, "__name__", str(tp)))
    bounds = rule.describe() if tp is not bool else ""
    return f"{words} {bounds}".strip()


def _fail(path: str, value: Any, tp: Any, rule: Rule, why: str = "") -> ConfigError:
    kind = "" if value is None else f" ({type(value).__name__})"
    note = f" ({rule.note})" if rule.note else ""
    return ConfigError(f"{path} must be {_expected(tp, rule)}, got {value!r}{kind}{why}{note}", field=path)


def _check(value: Any, tp: Any, rule: Rule, path: str) -> Any:
    """``value`` if it fits annotation ``tp`` and ``rule`` (lists -> tuples), else raise :class:`ConfigError`."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) != 1:
            raise TypeError(f"{path}: only `X | None` unions are supported, got {tp}")
        try:
            return _check(value, inner[0], rule, path)
        except ConfigError:
            raise _fail(path, value, tp, rule) from None
    if origin is tuple:
        return _check_tuple(value, args, rule, path, tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, tp):
            raise _fail(path, value, tp, rule)
        return value
    if tp is bool:
        ok = _is_bool(value)
    elif tp is int:
        ok = _is_int(value) and rule.admits(value)
    elif tp is float:
        ok = _is_real(value) and math.isfinite(value) and rule.admits(value)
    elif tp is str:
        ok = isinstance(value, str) and rule.admits(value)
    else:
        raise TypeError(f"{path}: annotation {tp!r} is not supported by editwm_env.fields")
    if not ok:
        raise _fail(path, value, tp, rule)
    return value


def _check_tuple(value: Any, args: tuple, rule: Rule, path: str, tp: Any) -> tuple:
    if not isinstance(value, (tuple, list)):
        raise _fail(path, value, tp, rule)
    variable = len(args) == 2 and args[1] is Ellipsis
    n = rule.length if variable else len(args)
    if n is not None and len(value) != n:
        raise _fail(path, value, tp, rule, f" of {len(value)} values")
    elem_types = [args[0]] * len(value) if variable else list(args)
    # the range applies to the numbers inside; length / order belong to this tuple only
    inner = dataclasses.replace(rule, length=None, ordered=False)
    out = tuple(_check(v, t, inner, f"{path}[{i}]") for i, (v, t) in enumerate(zip(value, elem_types)))
    if rule.ordered and any(b < a for a, b in zip(out, out[1:])):
        raise _fail(path, value, tp, rule)
    if isinstance(value, tuple) and all(a is b for a, b in zip(out, value)):
        return value
    return out
