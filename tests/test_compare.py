"""benchmarks.compare: paired differences with bootstrap intervals; refuses mixed metric versions."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks import compare


def _write(path, agent, version, values):
    rows = [{"agent": agent, "scenario": "highway", "seed": s, "metric_version": version, "EPDMS": v}
            for s, v in enumerate(values)]
    path.mkdir()
    (path / "episodes.json").write_text(json.dumps(rows))
    return path


def test_paired_difference_and_interval(tmp_path):
    a = _write(tmp_path / "a", "normal", "v1", [0.5, 0.6, 0.7, 0.8])
    b = _write(tmp_path / "b", "editwm", "v1", [0.6, 0.7, 0.8, 0.9])
    (s,) = compare.main([str(a), str(b), "--metrics", "EPDMS"])
    assert s["diff"] == pytest.approx(0.1) and s["pairs"] == 4
    assert s["ci_low"] == pytest.approx(0.1) and s["ci_high"] == pytest.approx(0.1)  # a constant difference


def test_interval_covers_the_mean():
    rng = np.random.default_rng(0)
    diff = rng.normal(0.05, 0.1, 200)
    lo, hi = compare.paired_bootstrap(diff)
    assert lo < diff.mean() < hi and hi - lo < 0.05


def test_refuses_different_metric_versions(tmp_path):
    a = _write(tmp_path / "a", "normal", "v1", [0.5])
    b = _write(tmp_path / "b", "editwm", "v2", [0.6])
    with pytest.raises(SystemExit, match="refusing to compare metric versions"):
        compare.main([str(a), str(b)])


def test_empty_results_are_an_error(tmp_path):
    (tmp_path / "e").mkdir()
    (tmp_path / "e" / "episodes.json").write_text("[]")
    with pytest.raises(SystemExit, match="no episodes"):
        compare.load_rows(tmp_path / "e")
