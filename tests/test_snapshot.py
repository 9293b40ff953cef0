"""agents.train.snapshot: a learned planner's files copied whole into a checkpoint root of their own."""

from __future__ import annotations

from pathlib import Path

import pytest

from agents.train import snapshot

SHIPPED = "checkpoints/default"


def test_a_planner_snapshot_holds_exactly_the_files_it_loads_byte_for_byte(tmp_path):
    from agents.editwm.agent import preflight

    for agent, files in (("nofuture", {"encoder/encoder.safetensors", "scorer/nofuture.safetensors"}),
                         ("editwm", {"encoder/encoder.safetensors", "scorer/editwm.safetensors",
                                     "world_model/editwm.safetensors"})):
        out = tmp_path / agent
        snapshot.main(["--checkpoints", SHIPPED, "--agent", agent, "--out", str(out)])
        copied = {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()}
        assert copied == files  # no temporary file left beside them
        assert all((out / f).read_bytes() == (Path(SHIPPED) / f).read_bytes() for f in files)
        preflight(out, snapshot.planner_files(agent)[1].stem)  # the snapshot is a checkpoint root the agent loads
    snapshot.main(["--checkpoints", SHIPPED, "--encoder-only", "--out", str(tmp_path / "enc")])
    assert [str(p.relative_to(tmp_path / "enc")) for p in (tmp_path / "enc").rglob("*") if p.is_file()] == [
        "encoder/encoder.safetensors"]


def test_bad_snapshots_are_refused_before_anything_is_copied(tmp_path):
    with pytest.raises(SystemExit, match="'constant_velocity' is not a learned planner"):
        snapshot.main(["--checkpoints", SHIPPED, "--agent", "constant_velocity", "--out", str(tmp_path / "a")])
    with pytest.raises(SystemExit, match="unknown agent 'nofutre'"):
        snapshot.main(["--checkpoints", SHIPPED, "--agent", "nofutre", "--out", str(tmp_path / "a")])
    with pytest.raises(SystemExit, match="both required"):
        snapshot.main(["--checkpoints", SHIPPED])
    with pytest.raises(SystemExit, match="is the source checkpoint root itself"):
        snapshot.main(["--checkpoints", SHIPPED, "--out", SHIPPED])
    partial = tmp_path / "partial"
    (partial / "encoder").mkdir(parents=True)
    (partial / "encoder" / "encoder.safetensors").write_bytes(b"x")
    with pytest.raises(FileNotFoundError, match="partial/scorer/nofuture.safetensors not found: nothing copied"):
        snapshot.main(["--checkpoints", str(partial), "--out", str(tmp_path / "b")])
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
