"""Readers of result files take null where a non-finite number was (editwm_env.io writes null for NaN / inf):
benchmarks.compare's rows and the closed-loop resume path."""

from __future__ import annotations

import math

import pytest

from editwm_env.io import write_json


def test_readers_take_null_where_nan_was(tmp_path):
    from benchmarks import closed_loop, compare

    rows = [{"agent": "a", "scenario": "highway", "seed": s, "EPDMS": 0.5 + 0.1 * s, "collision_time": None,
             "metric_version": "v"} for s in range(3)]
    write_json(tmp_path / "episodes.json", rows)
    loaded, version = compare.load_rows(tmp_path)
    [entry, _] = compare.agent_table(loaded, ["a"], ["EPDMS", "collision_time"], n_boot=50)
    assert entry["EPDMS"]["n"] == 3 and entry["collision_time"]["n"] == 0  # null counts as not finite
    restored = closed_loop._restored({"collision_time": None, "min_ttc": None, "EPDMS": 0.9, "agent": "a"})
    assert math.isnan(restored["collision_time"]) and restored["min_ttc"] == math.inf
    assert restored["EPDMS"] == 0.9 and restored["agent"] == "a"
    (tmp_path / "episodes.json").write_text("[{")
    with pytest.raises(SystemExit, match="not valid JSON"):
        compare.load_rows(tmp_path)
