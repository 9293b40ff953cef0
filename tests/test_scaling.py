"""benchmarks/scaling.py: a tiny run at 1 and 2 workers writes every figure, positive rates and the projection."""

from __future__ import annotations

import json

import pytest

from benchmarks import scaling

TINY = json.dumps({"scene": {"vehicles": 4, "warmup": 1.5}, "camera": {"height": 16, "width": 32}})


def test_scaling_smoke(tmp_path, capsys):
    out = tmp_path / "scaling.json"
    scaling.main(["--episodes", "2", "--duration", "2", "--collect-episodes", "2", "--collect-duration", "4.5",
                  "--preset", "debug", "--config", TINY, "--out", str(out)])
    result = json.loads(out.read_text())
    assert result["metric_version"] and "git" in result and result["seeds"]["closed_loop"] == [10_000, 10_001]
    for name, unit in (("closed_loop", "episodes_per_min"), ("collect", "scenes_per_s")):
        runs = result[name]["runs"]
        assert [r["workers"] for r in runs] == [1, 2]
        assert all(r["episodes"] == 2 and r["decisions"] > 0 and r["wall_s"] > 0 for r in runs)
        assert all(r[unit] > 0 and r[f"busy_{unit}"] > 0 and r["decisions_per_s"] > 0 for r in runs)
        s = result[name]["speedup"]
        assert s["workers"] == 2 and s["end_to_end"] > 0 and s["busy"] > 0
    assert [r["decisions"] for r in result["closed_loop"]["runs"]] == [8, 8]  # 2 s = 4 decisions, same seeds
    assert all(r["scenes"] == 4 for r in result["collect"]["runs"])  # 9 decisions -> 2 scenes per episode
    proj = result["projection"]
    assert set(proj) == {"collect", "closed_loop", "closed_loop_episode_per_scene"}
    for job in proj.values():
        hours = [job["hours"][str(w)] for w in scaling.PROJECT_WORKERS]
        assert hours[0] > 0 and hours[0] / hours[1] == pytest.approx(64 / 8)  # linear in workers
    assert proj["collect"]["decisions"] == 1949 * 60 and proj["closed_loop"]["decisions"] == 5 * 203 * 60
    printed = capsys.readouterr().out
    assert "speed-up of closed loop at 2 workers" in printed and "Projected wall time" in printed


def test_scaling_refuses_durations_without_scenes():
    with pytest.raises(SystemExit, match="yields no scene"):
        scaling.main(["--collect-duration", "3", "--out", ""])
