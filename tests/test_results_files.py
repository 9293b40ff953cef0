"""Result files of benchmarks.closed_loop (issue 14, item 4): the resume key covers everything that changes a row,
summary.json says which rows were reused, --fresh moves old rows aside, a torn line is skipped and repaired, SIGINT
stops promptly keeping finished episodes; and the command's argument errors come before any work (item 5)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from benchmarks import closed_loop, results

TINY_CFG = {"scene": {"vehicles": 4, "duration": 2.0, "warmup": 1.5}, "camera": {"height": 16, "width": 32}}
TINY = json.dumps(TINY_CFG)
COMMON = ["--agents", "keep_lane", "--scenarios", "highway", "--num-seeds", "1", "--config", TINY]
REPO = Path(__file__).resolve().parents[1]


def _resume(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())["resume"]


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]  # every line must parse


@pytest.fixture
def frozen_source(monkeypatch):
    """A fixed source version (the tree may be edited while the suite runs); tests change it on purpose."""
    monkeypatch.setattr(results, "source_version", lambda repo=None: "source-A")


def test_resume_key_follows_resolved_config_code_and_weights(tmp_path, frozen_source, monkeypatch):
    out = tmp_path / "r"
    closed_loop.main([*COMMON, "--out", str(out)])
    assert _resume(out)["ran"] == 2 and _resume(out)["reused"] == 0  # keep_lane + the expert (progress ratio)
    # other raw --config text, same resolved config (an explicit default): the rows are reused
    same = json.dumps({**TINY_CFG, "reward": "epdms"})
    closed_loop.main([*COMMON[:-1], same, "--out", str(out)])
    assert _resume(out) | {"source_version": None} == {
        "source_version": None, "reused": 2, "ran": 0,
        "reused_rows": [["highway", "expert", 10000], ["highway", "keep_lane", 10000]]}
    # a code change (another source version): nothing is reused, and the summary says so
    monkeypatch.setattr(results, "source_version", lambda repo=None: "source-B")
    closed_loop.main([*COMMON, "--out", str(out)])
    assert _resume(out)["reused"] == 0 and _resume(out)["source_version"] == "source-B"
    # new weights in the same path: the content hash is in the key
    weights = tmp_path / "weights.bin"
    weights.write_bytes(b"weights v1")
    monkeypatch.setattr(results, "checkpoint_files",
                        lambda spec, options: [weights] if spec.name == "keep_lane" else [])
    closed_loop.main([*COMMON, "--out", str(out)])
    weights.write_bytes(b"weights v2")
    closed_loop.main([*COMMON, "--out", str(out)])
    assert _resume(out)["reused_rows"] == [["highway", "expert", 10000]], "keep_lane's rows were made with v1"
    rows = _lines(out / "episodes.jsonl")
    assert len({r["setup"] for r in rows if r["agent"] == "keep_lane"}) == 4  # 4 setups seen, none overwritten


def test_fresh_moves_every_old_row_aside(tmp_path, frozen_source, capsys):
    out = tmp_path / "f"
    other = json.dumps({**TINY_CFG, "scene": {"vehicles": 5, "duration": 2.0, "warmup": 1.5}})
    closed_loop.main([*COMMON[:-1], other, "--out", str(out)])  # another configuration's rows in the same file
    closed_loop.main([*COMMON, "--out", str(out)])
    before = (out / "episodes.jsonl").read_text()
    old_summary = (out / "summary.json").read_text()
    closed_loop.main([*COMMON, "--out", str(out), "--fresh"])
    moved = sorted(out.glob("episodes.*.jsonl"))
    assert len(moved) == 1 and moved[0].read_text() == before, "the old rows, all 4 of them, are kept"
    assert len(_lines(moved[0])) == 4 and f"kept the previous results as {moved[0]}" in capsys.readouterr().out
    stamp = moved[0].name.split(".")[1]
    assert (out / f"summary.{stamp}.json").read_text() == old_summary
    assert (out / f"episodes.{stamp}.json").exists() and (out / f"episodes.{stamp}.csv").exists()
    assert len(_lines(out / "episodes.jsonl")) == 2 and _resume(out)["reused"] == 0


def test_torn_last_line_is_skipped_with_a_warning_and_repaired(tmp_path, frozen_source, capsys):
    out = tmp_path / "t"
    closed_loop.main([*COMMON, "--out", str(out)])
    log = out / "episodes.jsonl"
    good = log.read_text()
    with log.open("a") as fh:
        fh.write('{"scenario": "highway", "agent": "keep_lane", "seed": 100')  # killed mid-write
    closed_loop.main([*COMMON, "--out", str(out)])
    err = capsys.readouterr().err
    assert "episodes.jsonl:3: skipping a torn or malformed row" in err and "rewrote it without" in err
    assert log.read_text() == good and _resume(out)["reused"] == 2  # repaired; the good rows reused


def _children(pid: int) -> set[int]:
    """The live processes whose parent is ``pid`` (from /proc)."""
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # gone meanwhile
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.add(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return False
    return fields[0] != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the process table from /proc")
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL], ids=["SIGINT", "SIGTERM", "SIGKILL"])
def test_a_signal_stops_a_two_worker_run_early_keeps_finished_rows_and_leaves_no_worker(tmp_path, sig):
    """SIGINT and SIGTERM stop a 2-worker run long before its 80 episodes, keeping the rows finished so far, with a
    one-line message; SIGKILL cannot be handled, but the rows written so far stay and the workers leave on their own
    (before, SIGTERM left both workers running as orphans for minutes). How fast it stops (about a second) is a
    timing figure and is not asserted: the bounds below only guard against a hang, so the test holds on a loaded
    machine."""
    out = tmp_path / "s"
    cfg = json.dumps({"scene": {"vehicles": 4, "duration": 8.0, "warmup": 1.5}, "camera": {"height": 16, "width": 32}})
    cmd = [sys.executable, "-m", "benchmarks.closed_loop", "--agents", "keep_lane,random", "--scenarios", "highway",
           "--num-seeds", "40", "--workers", "2", "--config", cfg, "--out", str(out)]
    env = {**os.environ, "SDL_VIDEODRIVER": "offscreen", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = out / "episodes.jsonl"
    workers: set[int] = set()
    try:
        deadline = time.monotonic() + 600  # a hang guard only
        while not (log.exists() and log.read_text().count("\n") >= 1):
            assert proc.poll() is None, f"finished before the first row was seen: {proc.communicate()}"
            assert time.monotonic() < deadline, "no row within 600 s"
            time.sleep(0.2)
        seen = _lines(log)
        workers = _children(proc.pid)  # the pool's workers (and multiprocessing's resource tracker)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=600)  # a hang guard only: an orderly stop takes about a second
        deadline = time.monotonic() + 120  # a hang guard only: a killed run's workers leave within a second or two
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert len(workers) >= 2, workers
    assert not [w for w in workers if _alive(w)], "a worker outlived its run"
    assert proc.returncode != 0
    if sig != signal.SIGKILL:
        assert "interrupted:" in err and "Traceback" not in err, err
    kept = _lines(log)
    assert kept[:len(seen)] == seen and len(kept) < 80, "finished rows kept; the run did stop early"
    assert len({(r["scenario"], r["agent"], r["seed"]) for r in kept}) == len(kept), "no row written twice"


@pytest.mark.parametrize("extra, message", [
    (["--seed-start", "5000"], "--seed-start 5000 is inside the training data's seeds"),
    (["--max-failure-rate", "-1"], r"--max-failure-rate must be a share in \[0, 1\]"),
    (["--max-failure-rate", "nan"], r"--max-failure-rate must be a share in \[0, 1\]"),
    (["--config", '{"scene": 5}'], "the highway env rejects it: ConfigError"),
    (["--config", '{"scene": {"vehicles": "many"}}'], "the highway env rejects it"),
])
def test_bad_arguments_fail_before_any_work(tmp_path, extra, message):
    out = tmp_path / "o"
    with pytest.raises(SystemExit, match=message):
        closed_loop.main([*COMMON, "--out", str(out), *extra])
    assert not out.exists(), "no output before the arguments are checked"


def test_out_that_is_a_file_is_one_clear_line(tmp_path):
    out = tmp_path / "a_file"
    out.write_text("not a directory")
    with pytest.raises(SystemExit, match="--out .*a_file is a file; expected a directory"):
        closed_loop.main([*COMMON, "--out", str(out)])


def test_read_rows_and_move_aside_units(tmp_path):
    log = tmp_path / "episodes.jsonl"
    assert results.read_rows(log) == [] and results.move_aside(tmp_path) == []
    log.write_text('{"scenario": "s", "agent": "a", "seed": 1}\n[1]\n{"scenario": "s", "agent": "a", "seed": 2}')
    assert [r["seed"] for r in results.read_rows(log)] == [1, 2]
    assert log.read_text().splitlines() == ['{"scenario": "s", "agent": "a", "seed": 1}',
                                            '{"scenario": "s", "agent": "a", "seed": 2}']
    first = results.move_aside(tmp_path)
    log.write_text("")
    second = results.move_aside(tmp_path)  # the same second: a distinct name, nothing overwritten
    assert len(first) == len(second) == 1 and first[0] != second[0] and first[0].exists() and second[0].exists()
