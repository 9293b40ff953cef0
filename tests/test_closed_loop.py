"""The closed-loop runner: the same rows whatever the worker count, resumable, clear errors."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from benchmarks import closed_loop
from conftest import episode_rows as _rows

TINY = json.dumps({"scene": {"vehicles": 4, "duration": 2.0, "warmup": 1.5}, "camera": {"height": 16, "width": 32}})


def test_rows_independent_of_workers_and_resumable(tmp_path):
    common = ["--agents", "keep_lane,random", "--scenarios", "highway", "--num-seeds", "2", "--config", TINY]
    one = closed_loop.main([*common, "--out", str(tmp_path / "one"), "--workers", "1"])
    two = closed_loop.main([*common, "--out", str(tmp_path / "two"), "--workers", "2"])
    assert len(one) == 4  # 2 agents x 2 seeds (the expert runs too, for the progress ratio, but is not reported)
    assert _rows(tmp_path / "one") == _rows(tmp_path / "two")
    lines = (tmp_path / "one" / "episodes.jsonl").read_text().splitlines()
    closed_loop.main([*common, "--out", str(tmp_path / "one")])  # a rerun finds every episode done
    assert (tmp_path / "one" / "episodes.jsonl").read_text().splitlines() == lines
    summary = json.loads((tmp_path / "one" / "summary.json").read_text())
    assert summary["metric_version"] and {s["agent"] for s in summary["summary"]} == {"keep_lane", "random"}
    assert all(r["progress_ratio"] > 0 for r in one)


def test_bad_arguments_are_clear():
    with pytest.raises(SystemExit, match="unknown agent"):
        closed_loop.main(["--agents", "nope"])
    with pytest.raises(SystemExit, match="unknown scenario"):
        closed_loop.main(["--scenarios", "moon"])
    with pytest.raises(SystemExit, match="JSON"):
        closed_loop.main(["--config", "{not json"])


def test_help():
    out = subprocess.run([sys.executable, "-m", "benchmarks.closed_loop", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "--num-seeds" in out.stdout and "--workers" in out.stdout


def test_failures_are_counted_reported_and_fail_the_run(tmp_path, monkeypatch, capsys):
    real = closed_loop.episode

    def flaky(env, agent, seed):
        if agent.name == "random" and seed == 10_001:
            raise RuntimeError("simulated crash of the planner")
        return real(env, agent, seed)

    monkeypatch.setattr(closed_loop, "episode", flaky)
    common = ["--agents", "random", "--scenarios", "highway", "--num-seeds", "2", "--config", TINY]
    with pytest.raises(SystemExit, match="1 / 2 episodes failed"):
        closed_loop.main([*common, "--out", str(tmp_path / "a")])
    assert "simulated crash" in capsys.readouterr().out
    rows = closed_loop.main([*common, "--out", str(tmp_path / "b"), "--max-failure-rate", "0.5"])
    assert [r["failed"] for r in rows] == [False, True]
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())["summary"][0]
    assert summary["episodes"] == 1 and summary["failed"] == 1
