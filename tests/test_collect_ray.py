"""Collection on Ray (``agents.data.collect --backend ray``): the same bytes as the local backend, the shards
written by the command, an episode that fails for good reported and left for the rerun.

Runs on a local Ray with 2 CPUs; skipped where Ray is not installed (``pip install -e ".[ray]"``).
"""

from __future__ import annotations

import pytest

ray = pytest.importorskip("ray")

from test_data import TINY_ARGS, tiny_collection  # noqa: E402

from agents.data import collect as collect_module  # noqa: E402
from agents.data.collect import main as collect  # noqa: E402
from agents.data.dataset import read_manifest  # noqa: E402


@pytest.fixture(autouse=True)
def _shutdown_ray():
    yield
    if ray.is_initialized():
        ray.shutdown()


def test_ray_collection_is_the_local_collection_and_a_failed_episode_is_rerun(tmp_path_factory, tmp_path,
                                                                             monkeypatch):
    base = tiny_collection(tmp_path_factory.getbasetemp())
    out = tmp_path / "ray"
    real = collect_module._ray_episode

    def flaky(job, *rest):  # pickled by value: the val episode fails on Ray, the others run
        if job[0] == "val":
            raise ValueError("a broken episode")
        return real(job, *rest)

    monkeypatch.setattr(collect_module, "_ray_episode", flaky)
    # one local Ray for both runs (a command leaves a Ray it did not start running; the closed-loop Ray tests check
    # that one it starts is shut down)
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             _system_config={"worker_niceness": 0})
    args = [*TINY_ARGS, "--out", str(out), "--backend", "ray", "--workers", "2", "--fit-episodes", "1",
            "--test-episodes", "0"]  # the tiny collection's first fit and its val episode
    assert collect(args) is None  # one left
    assert ray.is_initialized() and not any((out / "val").iterdir())
    monkeypatch.setattr(collect_module, "_ray_episode", real)
    manifest = collect(args)
    shards = {sh["path"]: sh for sh in read_manifest(base)["shards"]}
    assert [sh["path"] for sh in manifest["shards"]] == ["fit/highway-00000.safetensors",
                                                         "val/highway-05000.safetensors"]
    for sh in manifest["shards"]:  # the local collection's shards, byte for byte, and their records
        assert (out / sh["path"]).read_bytes() == (base / sh["path"]).read_bytes() and sh == shards[sh["path"]]


def test_backend_arguments_are_checked_before_any_work(tmp_path):
    with pytest.raises(SystemExit, match="unknown --backend"):
        collect([*TINY_ARGS, "--out", str(tmp_path / "a"), "--backend", "dask"])
    with pytest.raises(SystemExit, match="--address needs --backend ray"):
        collect([*TINY_ARGS, "--out", str(tmp_path / "a"), "--address", "auto"])
    assert not (tmp_path / "a").exists()
