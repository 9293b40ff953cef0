"""The closed-loop runner on Ray (``--backend ray``): the serial rows, resumable, a killed worker retried.

Runs on a local Ray with 2 CPUs; skipped where Ray is not installed (``pip install -e ".[ray]"``).
"""

from __future__ import annotations

import json
import os
import sys

import pytest

ray = pytest.importorskip("ray")

from benchmarks import closed_loop  # noqa: E402
from conftest import episode_rows as _rows  # noqa: E402

TINY = json.dumps({"scene": {"vehicles": 4, "duration": 2.0, "warmup": 1.5}, "camera": {"height": 16, "width": 32}})
COMMON = ["--agents", "keep_lane,random", "--scenarios", "highway", "--num-seeds", "2", "--config", TINY]


def _keys(path):
    return [(r["scenario"], r["agent"], r["seed"])
            for r in map(json.loads, (path / "episodes.jsonl").read_text().splitlines())]


@pytest.fixture(autouse=True)
def _shutdown_ray():
    yield
    if ray.is_initialized():
        ray.shutdown()


def test_ray_rows_equal_serial_and_resume_runs_only_missing(tmp_path):
    serial = tmp_path / "serial"
    closed_loop.main([*COMMON, "--out", str(serial)])
    out = tmp_path / "ray"
    rows = closed_loop.main([*COMMON, "--out", str(out), "--backend", "ray", "--workers", "2"])
    assert not ray.is_initialized()  # the Ray the command started is shut down again
    assert len(rows) == 4 and _rows(out) == _rows(serial)
    keys = _keys(out)
    assert len(keys) == len(set(keys)) == 6  # expert, keep_lane, random x 2 seeds, each once

    # drop one finished episode from the log: the rerun runs that episode only, and the rows come out the same
    lines = (out / "episodes.jsonl").read_text().splitlines()
    dropped = json.loads(lines[2])
    (out / "episodes.jsonl").write_text("\n".join(lines[:2] + lines[3:]) + "\n")
    closed_loop.main([*COMMON, "--out", str(out), "--backend", "ray", "--workers", "2"])
    after = _keys(out)
    assert after[:-1] == keys[:2] + keys[3:]
    assert after[-1] == (dropped["scenario"], dropped["agent"], dropped["seed"])
    assert _rows(out) == _rows(serial)


def test_killed_worker_is_retried_never_dropped_or_duplicated(tmp_path):
    marker_dir = tmp_path / "killed"
    marker_dir.mkdir()

    def dies_once(job, overrides, cameras):  # pickled by value: the first try of every episode kills its worker
        import os

        if job[1] == "random":
            os._exit(1)  # this one dies on every try
        marker = os.path.join(str(marker_dir), "-".join(map(str, job)))
        if not os.path.exists(marker):
            open(marker, "w").close()
            os._exit(1)
        from benchmarks import closed_loop as cl  # after the deaths: a dying try imports nothing heavy

        return {**cl._ray_task(job, overrides, cameras), "niceness": os.nice(0)}

    todo = [("highway", "keep_lane", 10_000), ("highway", "keep_lane", 10_001), ("highway", "random", 10_000)]
    rows = list(closed_loop.run_jobs_ray(todo, json.loads(TINY), True, 2, task=dies_once))
    assert sorted((r["scenario"], r["agent"], r["seed"]) for r in rows) == sorted(todo)  # each exactly once
    lost = [r for r in rows if r["agent"] == "random"]
    assert lost[0]["failed"] and lost[0]["error"].startswith("ray:")  # retries exhausted: a failed row, not a gap
    rows = [r for r in rows if r["agent"] == "keep_lane"]
    assert not any(r["failed"] for r in rows)
    # the local Ray's workers run at the driver's priority: at Ray's default nice 15 they starved beside any other
    # process (the suite's other xdist worker made these tests 14x slower)
    assert [r.pop("niceness") for r in rows] == [os.nice(0)] * 2
    todo = todo[:2]
    serial = {r["seed"]: r for r in closed_loop.run_jobs(todo, json.loads(TINY), True, 1)}
    def same(r):  # as written to episodes.jsonl (NaN == NaN there), minus the wall time
        return json.dumps({k: v for k, v in r.items() if k != "wall_time"}, sort_keys=True)

    assert all(same(r) == same(serial[r["seed"]]) for r in rows)


def test_bad_backend_arguments_are_clear():
    with pytest.raises(SystemExit, match="unknown --backend"):
        closed_loop.main(["--backend", "spark"])
    with pytest.raises(SystemExit, match="--address needs --backend ray"):
        closed_loop.main(["--address", "auto"])


def test_missing_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(SystemExit, match=r'pip install -e "\.\[ray\]"'):
        closed_loop.main(["--backend", "ray", "--agents", "random", "--scenarios", "highway", "--num-seeds", "1"])
