"""Data integrity across reruns (issue 14, item 3): a rerun of agents.data.collect never vouches for bytes it did
not write, manifest paths stay inside the collection, interrupted runs' temporaries are cleaned, and the training
commands verify checksums unless told --no-verify.

Uses the session's tiny collection of tests/test_data.py (copied before any damage).
"""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import pytest
from test_data import TINY_ARGS, _files, tiny_collection

from agents.cli import dataclass_cli
from agents.data.integrity import file_sha256
from agents.data.collect import main as collect
from agents.data.dataset import SceneDataset, ShardError, split_shards
from agents.data.integrity import JOURNAL, append_journal, confined, read_journal
from agents.train import encoder as train_encoder
from agents.train import scorer as train_scorer
from agents.train import world_model as train_world_model

SHARD = "fit/highway-00001.safetensors"


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory) -> Path:
    return tiny_collection(tmp_path_factory.getbasetemp())


@pytest.fixture(autouse=True)
def same_simulator(tiny_data, monkeypatch):
    """Reruns see the simulator source hash the tiny collection recorded (these tests are about checksums; the
    source-hash refusal has its own test in test_data.py, and the tree may be edited while the suite runs)."""
    source = json.loads((tiny_data / "manifest.json").read_text())["env_source_sha256"]
    monkeypatch.setattr("agents.data.collect.env_source_hash", lambda: source)


def _copy(tiny_data: Path, dest: Path) -> Path:
    shutil.copytree(tiny_data, dest)
    return dest


def _flip_one_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[-1000] ^= 0xFF  # inside the frames: the header still parses, only a checksum sees it
    path.write_bytes(bytes(data))


def test_rerun_recollects_a_corrupted_shard_and_records_the_new_files_hash(tiny_data, tmp_path, capsys):
    root = _copy(tiny_data, tmp_path / "c")
    _flip_one_byte(root / SHARD)
    corrupt_sha = file_sha256(root / SHARD)
    collect([*TINY_ARGS, "--out", str(root)])
    assert "highway-00001.safetensors does not match its recorded SHA-256" in capsys.readouterr().out
    entry = next(s for s in json.loads((root / "manifest.json").read_text())["shards"] if s["path"] == SHARD)
    assert entry["sha256"] == file_sha256(root / SHARD) != corrupt_sha  # the new file's hash, not the corrupt one's
    assert _files(root) == _files(tiny_data)  # collection is deterministic: the same bytes as before the damage
    assert not (root / JOURNAL).exists(), "the journal is removed once the manifest holds the records"


def test_shard_without_a_record_is_recollected_not_hashed(tiny_data, tmp_path, capsys):
    """An interrupted run's shard has only its journal line; without manifest and journal nothing vouches for it."""
    root = _copy(tiny_data, tmp_path / "n")
    (root / "manifest.json").unlink()
    _flip_one_byte(root / SHARD)  # corrupt AND unrecorded: must never reach a manifest
    collect([*TINY_ARGS, "--out", str(root)])
    out = capsys.readouterr().out
    assert out.count("has no checksum record from the run that wrote it: collecting it again") == 4
    assert _files(root) == _files(tiny_data)


def test_interrupted_run_journal_is_trusted_and_a_torn_line_skipped(tiny_data, tmp_path, capsys):
    root = tmp_path / "j"
    assert collect([*TINY_ARGS, "--out", str(root), "--max-shards", "2"]) is None
    journal = read_journal(root)
    assert sorted(journal) == ["fit/highway-00000.safetensors", SHARD]
    for rel, rec in journal.items():
        assert rec == {"sha256": file_sha256(root / rel), "bytes": (root / rel).stat().st_size}
    with open(root / JOURNAL, "a") as fh:
        fh.write('{"path": "val/highway-05000.safet')  # torn by a kill mid-write
    with pytest.warns(UserWarning, match="torn or malformed"):
        collect([*TINY_ARGS, "--out", str(root)])
    assert "collecting it again" not in capsys.readouterr().out  # the two journaled shards were kept
    assert _files(root) == _files(tiny_data)


def test_journal_appends_are_whole_lines(tmp_path):
    for i in range(3):
        append_journal(tmp_path, f"fit/s{i}.safetensors", f"{i:064x}", 10 + i)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = read_journal(tmp_path)
    assert got["fit/s2.safetensors"] == {"sha256": f"{2:064x}", "bytes": 12} and len(got) == 3


def test_stale_temporaries_are_removed_on_the_next_run(tiny_data, tmp_path, capsys):
    root = _copy(tiny_data, tmp_path / "t")
    stale = [root / "fit" / ".tmpAb3dE9",  # safetensors' own temporary (it writes one and renames it)
             root / "val" / "highway-05000.safetensors.tmp4242",  # ours
             root / "manifest.json.tmp"]
    for p in stale:
        p.write_bytes(b"half-written")
    collect([*TINY_ARGS, "--out", str(root)])
    printed = capsys.readouterr().out
    for p in stale:
        assert not p.exists() and f"removed {p}" in printed
    assert _files(root) == _files(tiny_data)


@pytest.mark.parametrize("bad", ["../outside.safetensors", "fit/../../outside.safetensors", "/etc/passwd"])
def test_manifest_paths_outside_the_root_are_refused(tiny_data, tmp_path, bad):
    root = _copy(tiny_data, tmp_path / "p")
    (tmp_path / "outside.safetensors").write_bytes((root / SHARD).read_bytes())
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["shards"][1]["path"] = bad
    (root / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ShardError, match=r"points outside the collection root.*no absolute paths, no '\.\.'"):
        split_shards(root, "fit")
    with pytest.raises(ShardError, match="outside the collection root"):
        SceneDataset(root, "fit")
    assert confined(root, "fit/highway-00000.safetensors") == root / "fit" / "highway-00000.safetensors"


def test_training_refuses_a_corrupted_shard_unless_no_verify(tiny_data, tmp_path, monkeypatch):
    root = _copy(tiny_data, tmp_path / "v")
    _flip_one_byte(root / SHARD)
    features = tmp_path / "features"
    (features / "fit").mkdir(parents=True)
    for module in (train_world_model, train_scorer):
        common = ["--data", str(root), "--features", str(features)]
        args = dataclass_cli(module.Args, common)
        assert args.verify is True, "verification is on by default"
        with pytest.raises(ShardError, match="highway-00001.safetensors.*checksum.*--no-verify"):
            module.open_datasets(args, ["fit"])
        ds = module.open_datasets(dataclass_cli(module.Args, [*common, "--no-verify"]), ["fit"])["fit"]
        assert len(ds) == 10
    # the encoder command: refused before any training step; with --no-verify it goes on to training
    calls = []
    monkeypatch.setattr(train_encoder, "train", lambda args, out, camera: calls.append(args) or False)
    base = ["--data", str(root), "--out", str(tmp_path / "enc"), "--preset", "debug"]
    with pytest.raises(ShardError, match="highway-00001.safetensors.*checksum"):
        train_encoder.main(base)
    assert not calls
    assert train_encoder.main([*base, "--no-verify"]) == {} and len(calls) == 1


@pytest.mark.parametrize("extra, message", [
    (["--fit-episodes", "-3"], "--fit-episodes must be >= 0"),
    (["--val-episodes", "-2"], "--val-episodes must be >= -1"),
    (["--max-shards", "-1"], "--max-shards must be >= 0"),
    (["--config", "[1]"], "--config must be a JSON object"),
])
def test_collect_bad_arguments_fail_before_any_work(tmp_path, extra, message):
    out = tmp_path / "never"
    with pytest.raises(SystemExit, match=message):
        collect(["--preset", "debug", "--out", str(out), *extra])
    assert not out.exists()
