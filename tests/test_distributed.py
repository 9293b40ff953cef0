"""Data-parallel world-model training (agents/train/distributed.py, agents/train/world_model.py under torchrun).

The main check: 2 CPU processes (gloo, launched by ``torchrun --nproc_per_node 2``) train, calibrate and correct the
same model as 1 process with the same global batch, on the synthetic scenes of tests/test_world_model.py. The
sizes make every share unequal (an odd global batch: 3 + 2 scenes, so the loss scaling matters) and leave a last
batch of one scene (one rank's share is empty and padded with weight 0); the 2-process Normal stage is also
interrupted and resumed.

Run by hand: ``python -m torch.distributed.run --nproc_per_node 2 tests/test_distributed.py <out dir>`` (with the
repository root on PYTHONPATH) runs the worker half.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch.utils.data import DataLoader, Dataset

from agents.train import distributed
from agents.editwm.checkpoint import load

from conftest import free_port  # tests/ is on sys.path, under pytest and for the torchrun worker

REPO = Path(__file__).resolve().parents[1]
FIT, VAL, BATCH = 31, 16, 5  # fit: 6 batches of 5 (shares 3 / 2) and 1 (shares 1 / 0: padded); val: 5, 5, 5, 1
TOLERANCE = 1e-5  # float rounding of different batch shapes and of the gradient all-reduce; measured ~1e-7
COMMON = ["--preset", "debug", "--batch-size", str(BATCH), "--lr", "1e-3", "--seed", "3"]


def _datasets():
    from test_world_model import SyntheticScenes  # tests/ is on sys.path under pytest and for the worker script

    return {"fit": SyntheticScenes(FIT, seed=0), "val": SyntheticScenes(VAL, seed=1)}


def run_stages(out: Path, monkeypatch=None) -> None:
    """normal (2 epochs) -> calibrate -> editwm (1 epoch) in ``out/a``; normal 1 epoch, then resumed to 2, in
    ``out/b``. The same calls in 1 process (pytest) and in every torchrun process (the worker)."""
    from agents.train import world_model as train_world_model

    data = _datasets()
    if monkeypatch is not None:
        monkeypatch.setattr(train_world_model, "open_datasets", lambda args, splits: data)
    else:
        train_world_model.open_datasets = lambda args, splits: data
    a, b = ["--out", str(out / "a"), *COMMON], ["--out", str(out / "b"), *COMMON]
    train_world_model.main(["normal", "--epochs", "2", *a])
    train_world_model.main(["calibrate", *a])
    train_world_model.main(["editwm", "--epochs", "1", *a])
    train_world_model.main(["normal", "--epochs", "1", *b])
    train_world_model.main(["normal", "--epochs", "2", *b])  # resumes from normal_last


def _max_diff(ref: Path, other: Path, suffix: str = "") -> float:
    """Largest absolute difference over the tensors (whose names end with ``suffix``) of two checkpoints."""
    x, _ = load(ref)
    y, _ = load(other)
    assert set(x) == set(y), (ref, sorted(set(x) ^ set(y)))
    return max(((x[k].double() - y[k].double()).abs().max().item() if x[k].numel() else 0.0)
               for k in x if k.endswith(suffix))


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


# ------------------------------------------------------------------------------------------------ sharding
class Indices(Dataset):
    def __init__(self, n):
        self.n = n

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        return i


@pytest.mark.parametrize("n,batch,shuffle,seed", [(33, 16, True, 0), (33, 16, True, 5), (10, 4, False, 0),
                                                  (7, 16, True, 1)])
def test_global_batches_are_the_single_process_loader_order(n, batch, shuffle, seed):
    def loader():  # what train_world_model.batches iterates in one process, over a dataset of its own indices
        gen = torch.Generator().manual_seed(seed)
        return DataLoader(Indices(n), batch_size=batch, shuffle=shuffle, generator=gen)

    assert distributed.global_batches(n, batch, shuffle, seed) == [b.tolist() for b in loader()]
    assert distributed.global_batches(n, batch, shuffle, seed, max_batches=1) == [next(iter(loader())).tolist()]


@pytest.mark.parametrize("size", [0, 1, 2, 3, 7, 16])
@pytest.mark.parametrize("w", [1, 2, 3])
def test_shares_partition_every_global_batch(size, w):
    batch = list(range(100, 100 + size))
    parts = [distributed.share(batch, r, w) for r in range(w)]
    assert sum(parts, []) == batch  # contiguous, in rank order, nothing lost or repeated
    assert max(map(len, parts)) - min(map(len, parts)) <= 1
    assert [len(p) for p in parts] == sorted((len(p) for p in parts), reverse=True)  # lower ranks take the extra
    # the loss scales of the shares average to 1 over ranks: DDP's mean gradient is the global batch mean's
    if size:
        assert sum(w * len(p) / size for p in parts) / w == pytest.approx(1.0)


def test_sharded_batches_pad_training_and_skip_in_evaluation():
    train = [distributed.ShardedBatches(FIT, BATCH, True, 0, pad=True, r=r, w=2) for r in range(2)]
    assert train[0].sizes == [(3, 5)] * 6 + [(1, 1)] and train[1].sizes == [(2, 5)] * 6 + [(0, 1)]
    assert len(train[1].batches[-1]) == 1 and train[1].batches[-1] == train[0].batches[-1]  # stand-in, weight 0
    order = distributed.global_batches(FIT, BATCH, True, 0)
    assert [a + b for a, b in zip(train[0].batches[:-1], train[1].batches[:-1])] == order[:-1]
    evaluation = distributed.ShardedBatches(VAL, BATCH, False, 0, pad=False, r=1, w=2)
    assert evaluation.sizes == [(2, 5)] * 3 and len(evaluation) == 3  # the empty share of the last batch skipped


def test_helpers_are_no_ops_in_one_process():
    assert (distributed.rank(), distributed.world(), distributed.is_main()) == (0, 1, True)
    assert distributed.init("cpu") == "cpu"  # WORLD_SIZE unset: no process group
    t = torch.arange(3.0)
    assert distributed.all_reduce_sum(t) is t and distributed.all_reduce_mean(2.5) == 2.5
    assert distributed.all_gather_cat(t) is t and distributed.loss_scale(3, 16) == 3 / 16
    module = torch.nn.Linear(2, 2)
    assert distributed.wrap(module) is module
    distributed.barrier()
    distributed.cleanup()


# ------------------------------------------------------------------------------------------------ 2 processes
def test_two_processes_train_what_one_process_trains(tmp_path, monkeypatch):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
           "OMP_NUM_THREADS": "1"}
    for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(k, None)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "1", "--nproc_per_node", "2",
           "--master_addr", "127.0.0.1", "--master_port", str(free_port()), str(Path(__file__)),
           str(tmp_path / "ddp")]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    run_stages(tmp_path / "one", monkeypatch)  # the 1-process reference, while the 2 processes run
    log, _ = proc.communicate(timeout=600)  # a hang guard only
    assert proc.returncode == 0, log[-4000:]

    one, ddp = tmp_path / "one", tmp_path / "ddp"
    files = ["normal.safetensors", "normal_last.safetensors", "calibrated.safetensors", "editwm_best.safetensors",
             "editwm_last.safetensors", "editwm.safetensors"]
    diffs = {f: _max_diff(one / "a" / f, ddp / "a" / f) for f in files}  # weights, calibration, AdamW state
    for name in ("kappa", "B_Delta"):
        diffs[name] = _max_diff(one / "a" / files[2], ddp / "a" / files[2], suffix=name)
    diffs["resumed normal_last"] = _max_diff(one / "a" / "normal_last.safetensors",
                                             ddp / "b" / "normal_last.safetensors")
    print("max |2 processes - 1 process|:", {k: f"{v:.1e}" for k, v in diffs.items()})
    assert max(diffs.values()) < TOLERANCE, diffs

    _, c1 = load(one / "a" / "calibrated.safetensors")
    _, c2 = load(ddp / "a" / "calibrated.safetensors")
    assert c1["calibration"]["scenes"] == c2["calibration"]["scenes"] == FIT  # every scene counted once
    _, e1 = load(one / "a" / "editwm.safetensors")
    _, e2 = load(ddp / "a" / "editwm.safetensors")
    assert e1["alpha"] == e2["alpha"]
    for k, v in e1["alpha_sweep"].items():
        assert e2["alpha_sweep"][k] == pytest.approx(v, rel=TOLERANCE)
    _, l1 = load(one / "a" / "normal_last.safetensors")
    for run in "ab":
        _, l2 = load(ddp / run / "normal_last.safetensors")
        assert l2["epoch"] == 2
        for k, values in l1["history"].items():  # train loss (all-reduced) and validation metrics per epoch
            assert l2["history"][k] == pytest.approx(values, rel=TOLERANCE), (run, k)
    assert "resuming" in log and log.count("wrote ") == 5  # rank 0 alone prints


def test_bf16_trains_with_a_finite_loss_close_to_float32(tmp_path, monkeypatch):
    from agents.train import world_model as train_world_model

    data = _datasets()
    monkeypatch.setattr(train_world_model, "open_datasets", lambda args, splits: data)
    losses = {}
    for tag, flag in (("fp32", []), ("bf16", ["--bf16"])):
        a = ["--out", str(tmp_path / tag), *COMMON, *flag]
        train_world_model.main(["normal", "--epochs", "1", *a])
        train_world_model.main(["calibrate", *a])
        train_world_model.main(["editwm", "--epochs", "1", *a])
        losses[tag] = {s: load(tmp_path / tag / f"{s}_last.safetensors")[1]["history"] for s in ("normal", "editwm")}
    for stage in ("normal", "editwm"):
        b16, f32 = losses["bf16"][stage], losses["fp32"][stage]
        for k in ("train/loss", "val/loss"):
            assert math.isfinite(b16[k][0]) and b16[k][0] > 0
            assert b16[k][0] != f32[k][0]  # autocast did change the arithmetic ...
            assert b16[k][0] == pytest.approx(f32[k][0], rel=0.05), (stage, k)  # ... by little
    model, _ = load(tmp_path / "bf16" / "editwm.safetensors")
    assert all(v.dtype in (torch.float32, torch.bool) for v in model.values())  # float32 master weights


if __name__ == "__main__":  # the torchrun worker: python -m torch.distributed.run ... tests/test_distributed.py OUT
    try:
        run_stages(Path(sys.argv[1]))
    finally:
        distributed.cleanup()
