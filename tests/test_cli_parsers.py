"""The shared command-line parsers (agents.cli): comma lists, --config JSON objects, nested config merges, and
field docstrings inherited from argument base classes."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from agents.cli import dataclass_parser, field_docs, merge_nested, parse_config, parse_list, parse_scenarios


def test_parse_list_known_answers_and_errors():
    assert parse_list(" a, b,,c ", "--x") == ["a", "b", "c"]
    assert parse_list("0,2,1", "--seeds", int) == [0, 2, 1]
    assert parse_list("1e-4,2e-4", "--lrs", float, positive=True) == [1e-4, 2e-4]
    assert parse_list("", "--pairs", nonempty=False) == []
    for text, kw, message in (("0,x", {"kind": int}, "--seeds wants comma-separated integers, got '0,x'"),
                              ("0,0", {"kind": int, "distinct": True}, "--seeds must list distinct values"),
                              (" , ", {}, "--seeds is empty"),
                              ("1,-2", {"kind": float, "positive": True}, "finite values > 0"),
                              ("nan", {"kind": float, "positive": True}, "finite values > 0"),
                              ("highway,moon", {"choices": ("highway", "merge"), "item": "scenario"},
                               "unknown scenario 'moon' in --seeds; available: highway, merge")):
        with pytest.raises(SystemExit, match=message):
            parse_list(text, "--seeds", **kw)


def test_parse_scenarios_all_names_and_errors():
    from editwm_env.scenarios import scenario_names

    assert parse_scenarios("all") == list(scenario_names()) == parse_scenarios(" all ")
    assert parse_scenarios("merge, highway") == ["merge", "highway"]  # the caller's order
    with pytest.raises(SystemExit, match="unknown scenario 'hihgway' in --only; available: highway"):
        parse_scenarios("hihgway", "--only")
    with pytest.raises(SystemExit, match="distinct"):
        parse_scenarios("highway,highway")
    with pytest.raises(SystemExit, match="empty"):
        parse_scenarios(" , ")


def test_parse_config_names_the_flag_and_the_shape():
    assert parse_config('{"scene": {"duration": 10}}') == {"scene": {"duration": 10}}
    for text in ("{not json", "[1]", "3", "null"):
        with pytest.raises(SystemExit, match=r"--closed-loop-config must be a JSON object such as"):
            parse_config(text, "--closed-loop-config")


def test_merge_nested_merges_sections_and_copies():
    base = {"scene": {"vehicles": 8, "duration": 5.0}, "camera": {"height": 32}, "seed": 1}
    extra = {"scene": {"duration": 10}, "camera": None, "new": {"a": [1]}}
    out = merge_nested(base, extra)
    assert out == {"scene": {"vehicles": 8, "duration": 10}, "camera": None, "seed": 1, "new": {"a": [1]}}
    out["scene"]["vehicles"] = 0
    out["new"]["a"].append(2)
    assert base["scene"]["vehicles"] == 8 and extra["new"]["a"] == [1]  # inputs untouched, nothing shared
    assert merge_nested(base, None) == base


@dataclass
class _Base:
    seed: int = 0
    """Seed."""
    out: str = ""
    """Where."""


@dataclass
class _Child(_Base):
    out: str = "runs/x"
    steps: int = 3
    """Steps."""


def test_field_docs_and_flags_come_from_the_bases_too():
    assert field_docs(_Child) == {"seed": "Seed.", "out": "Where.", "steps": "Steps."}
    help_text = dataclass_parser(_Child).format_help()
    assert "Where. (default: runs/x)" in help_text and "--steps" in help_text and "Seed." in help_text
