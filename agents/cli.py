"""Command lines from dataclasses: one ``--flag`` per field, the field's docstring as its help (CleanRL style)."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect

__all__ = ["field_docs", "dataclass_parser", "dataclass_cli"]


def field_docs(cls) -> dict[str, str]:
    """Field docstrings of a dataclass: the string literal right under each field."""
    body = ast.parse(inspect.getsource(cls)).body[0].body
    return {a.target.id: b.value.value for a, b in zip(body, body[1:])
            if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant)}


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
