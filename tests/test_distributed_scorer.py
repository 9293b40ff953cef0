"""Data-parallel scorer and encoder training (agents/train/scorer.py, agents/train/encoder.py under torchrun).

2 CPU processes (gloo, launched by ``torchrun --nproc_per_node 2``) train what 1 process trains with the same global
batch:

* the scorer, on the synthetic scenes of tests/test_train_scorer.py: stage 3 (nofuture, 2 epochs) and stage 4
  (editwm, 1 epoch, on a tiny random calibrated world model), and stage 3 interrupted after 1 epoch and resumed.
  The sizes make every share unequal (global batch 5: 3 + 2 scenes), leave a last training batch of one scene
  (one rank's share is empty and padded with weight 0) and a last validation batch of one scene (skipped by one
  rank), and every third fitting scene lacks a label (the shares' losses are weighted by their valid labels);
* the slot-autoencoder encoder (stage 0), on the tiny collection of tests/test_data.py: 6 steps of 5 frames
  (shares 3 + 2), the same interrupted after 4 steps and resumed, and 3 steps of 1 frame (one share empty every
  step); then the sharded feature caching and the all-reduced validation figures.

Tolerances (absolute, on every tensor of the checkpoints: weights and AdamW moments; the differences are float
rounding of different batch shapes and of the gradient all-reduce):

* scorer: ``TOLERANCE`` = 1e-4. Measured up to 4e-6 on an Intel CPU and 1.2e-5 on an AMD EPYC (other SIMD widths,
  other accumulation orders in the matmuls): coordinates whose gradient is near zero carry rounding noise that
  AdamW's normalisation turns into updates of ~1 % of the learning rate (1e-3). A real DDP error is far above it:
  with the shares' loss weights dropped (every rank's mean counted alike, 3 vs 2 scenes) the weights differ by
  2e-3 to 1e-2 after the same steps. 1e-4 sits ~8x above the worst rounding measured and >= 20x below that error;
* encoder: ``ENCODER_TOLERANCE`` = 1e-4 (measured up to ~1.5e-5: a bigger model, 3x the learning rate); its cached
  float16 features ``FEATURE_TOLERANCE`` = 1e-2 (a weight difference of ~1e-5 can flip the last float16 bit, ~2e-3
  at |z| ~ 2);
* except the KEY biases of every attention (``in_proj_bias[d:2d]``), compared to ``KEY_BIAS_TOLERANCE`` = 10 x the
  above (measured ~1.2e-5 scorer, ~1.5e-4 encoder): softmax ignores a shift shared by all logits of a query, so
  their gradient is zero in exact arithmetic and pure rounding noise (~1e-10) in practice, and AdamW normalises
  that noise into updates of ~1 % of the learning rate whose sign the rounding decides (measured up to 3.5e-5 on
  the AMD EPYC). This is no DDP effect: one process with another batch split would differ as much.

Run by hand: ``python -m torch.distributed.run --nproc_per_node 2 tests/test_distributed_scorer.py <out dir>
<world model .safetensors> <collection dir>`` (with the repository root on PYTHONPATH; a world model as
tests/test_train_scorer.py's ``tiny_world_model`` writes, a collection as tests/test_data.py's ``tiny_collection``)
runs the worker half.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from agents.editwm import checkpoint
from agents.train import distributed

from conftest import free_port  # tests/ is on sys.path, under pytest and for the torchrun worker

REPO = Path(__file__).resolve().parents[1]
FIT, VAL, BATCH = 21, 11, 5  # fit: 4 batches of 5 (shares 3 / 2) and 1 (1 / 0: padded); val: 5, 5, 1 (1 / 0: skipped)
TOLERANCE = 1e-4
ENCODER_TOLERANCE = 1e-4
FEATURE_TOLERANCE = 1e-2
KEY_BIAS_TOLERANCE = 10  # x the tolerance of the other tensors
SCORER = ["--preset", "debug", "--batch-size", str(BATCH), "--lr", "1e-3", "--seed", "2"]
ENCODER = ["--preset", "debug", "--lr", "3e-3", "--warmup", "2", "--eval-every", "3", "--save-every", "3", "--seed",
           "3", "--val-frames", "16"]


def _datasets():
    from test_train_scorer import SyntheticScenes  # tests/ is on sys.path under pytest and for the worker script

    return {"fit": SyntheticScenes(FIT, seed=0, nan_labels=True), "val": SyntheticScenes(VAL, seed=1)}


def run_scorer(out: Path, wm: Path, monkeypatch=None) -> None:
    """nofuture (2 epochs) -> editwm (1 epoch) in ``out/scorer_a``; nofuture 1 epoch, then resumed to 2, in
    ``out/scorer_b``. The same calls in 1 process (pytest) and in every torchrun process (the worker)."""
    from agents.train import scorer as train_scorer

    data = _datasets()
    if monkeypatch is not None:
        monkeypatch.setattr(train_scorer, "open_datasets", lambda args, splits: data)
    else:
        train_scorer.open_datasets = lambda args, splits: data
    a = ["--out", str(out / "scorer_a"), "--world-model", str(wm), *SCORER]
    b = ["--out", str(out / "scorer_b"), *SCORER]
    train_scorer.main(["nofuture", "--epochs", "2", *a])
    train_scorer.main(["editwm", "--epochs", "1", *a])
    train_scorer.main(["nofuture", "--epochs", "1", *b])
    train_scorer.main(["nofuture", "--epochs", "2", *b])  # resumes from nofuture_last


def run_encoder(out: Path, data: Path) -> None:
    """6 steps of 5 frames in ``out/enc_a``; the same stopped after 4 steps and resumed in ``out/enc_b``; 3 steps
    of 1 frame in ``out/enc_c`` (with 2 processes one share is empty every step)."""
    from agents.train import encoder as train_encoder

    common = ["--data", str(data), *ENCODER]
    train_encoder.main([*common, "--out", str(out / "enc_a"), "--steps", "6", "--batch-size", "5"])
    train_encoder.main([*common, "--out", str(out / "enc_b"), "--steps", "6", "--batch-size", "5", "--stop-after", "4"])
    train_encoder.main([*common, "--out", str(out / "enc_b"), "--steps", "6", "--batch-size", "5"])
    train_encoder.main([*common, "--out", str(out / "enc_c"), "--steps", "3", "--batch-size", "1"])


def _max_diff(ref: Path, other: Path) -> tuple[float, float]:
    """Largest absolute differences over the tensors of two checkpoints (which must hold the same names): over
    everything but the attention key biases, and over those (``in_proj_bias[d:2d]``, see the module docstring)."""
    x, _ = checkpoint.load(ref)
    y, _ = checkpoint.load(other)
    assert set(x) == set(y), (ref, sorted(set(x) ^ set(y)))
    rest, key = 0.0, 0.0
    for k in x:
        e = (x[k].double() - y[k].double()).abs().flatten()
        if not e.numel():
            continue
        if k.endswith("in_proj_bias") and not k.startswith("optim."):
            d = len(e) // 3
            key, e = max(key, e[d:2 * d].max().item()), torch.cat([e[:d], e[2 * d:]])
        rest = max(rest, e.max().item())
    return rest, key


def _check(diffs: dict[str, tuple[float, float]], tolerance: float, what: str) -> None:
    print(f"{what}: max |2 processes - 1 process| (key biases apart):",
          {k: f"{a:.1e} ({b:.1e})" for k, (a, b) in diffs.items()})
    assert max(a for a, _ in diffs.values()) < tolerance, diffs
    assert max(b for _, b in diffs.values()) < KEY_BIAS_TOLERANCE * tolerance, diffs


def _close(a, b, rel: float) -> bool:
    return a == pytest.approx(b, rel=rel, abs=1e-12)


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    from test_data import tiny_collection

    return tiny_collection(tmp_path_factory.getbasetemp())


def test_two_processes_train_the_scorer_and_encoder_one_process_trains(tmp_path, monkeypatch, data):
    from test_train_scorer import tiny_world_model

    wm = tmp_path / "wm.safetensors"
    tiny_world_model(wm)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
           "OMP_NUM_THREADS": "1"}
    for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(k, None)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "1", "--nproc_per_node", "2",
           "--master_addr", "127.0.0.1", "--master_port", str(free_port()), str(Path(__file__)),
           str(tmp_path / "ddp"), str(wm), str(data)]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:  # the 1-process reference, while the 2 processes run
        run_scorer(tmp_path / "one", wm, monkeypatch)
        run_encoder(tmp_path / "one", data)
        log, _ = proc.communicate(timeout=600)  # a hang guard only
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, log[-4000:]
    one, ddp = tmp_path / "one", tmp_path / "ddp"

    # ---- scorer: weights and AdamW state; the resumed run; every epoch's losses and validation metrics
    files = ["nofuture.safetensors", "nofuture_last.safetensors", "editwm.safetensors", "editwm_last.safetensors"]
    diffs = {f: _max_diff(one / "scorer_a" / f, ddp / "scorer_a" / f) for f in files}
    diffs["resumed nofuture_last"] = _max_diff(one / "scorer_a" / files[1], ddp / "scorer_b" / files[1])
    _check(diffs, TOLERANCE, "scorer")
    for stage in ("nofuture", "editwm"):
        l1 = checkpoint.load_config(one / "scorer_a" / f"{stage}_last.safetensors")
        runs = ["scorer_a", "scorer_b"] if stage == "nofuture" else ["scorer_a"]
        for run in runs:
            l2 = checkpoint.load_config(ddp / run / f"{stage}_last.safetensors")
            assert l2["epoch"] == l1["epoch"] and l2["best"] == pytest.approx(l1["best"], rel=TOLERANCE)
            assert l2["history"].keys() == l1["history"].keys()
            for k, values in l1["history"].items():  # train loss (all-reduced) and every validation metric
                assert all(_close(u, v, TOLERANCE) for u, v in zip(l2["history"][k], values)), (stage, run, k)
            assert l2["history"]["val/scenes"] == [VAL] * l1["epoch"]  # every validation scene counted once
        best1 = checkpoint.load_config(one / "scorer_a" / f"{stage}.safetensors")
        best2 = checkpoint.load_config(ddp / "scorer_a" / f"{stage}.safetensors")
        assert best1["epoch"] == best2["epoch"]  # the same best epoch

    # ---- encoder: weights + AdamW state (also resumed, and with an empty share every step); features; metrics
    state = "train_state.safetensors"
    enc = {run: _max_diff(one / run / state, ddp / run / state) for run in ("enc_a", "enc_c")}
    enc["resumed enc_b"] = _max_diff(one / "enc_a" / state, ddp / "enc_b" / state)
    feature, paths = 0.0, sorted((one / "enc_a" / "features").rglob("*.safetensors"))
    assert len(paths) == 4
    for path in paths:  # z float16 (T, N, d) of every shard
        z1 = load_file(str(path))["z"].double()
        z2 = load_file(str(ddp / "enc_a" / path.relative_to(one / "enc_a")))["z"].double()
        feature = max(feature, (z1 - z2).abs().max().item())
    _check(enc, ENCODER_TOLERANCE, "encoder")
    print(f"encoder features: max |2 processes - 1 process| {feature:.1e}")
    assert feature < FEATURE_TOLERANCE
    for run in ("enc_a", "enc_c"):
        c1, c2 = checkpoint.load_config(one / run / state), checkpoint.load_config(ddp / run / state)
        assert [s for s, _ in c1["history"]] == [s for s, _ in c2["history"]] and len(c1["evals"]) == len(c2["evals"])
        assert all(_close(u, v, 1e-4) for (_, u), (_, v) in zip(c1["history"], c2["history"])), run  # batch losses
        assert all(_close(e1["mse"], e2["mse"], 1e-4) and _close(e1["psnr"], e2["psnr"], 1e-4)
                   for e1, e2 in zip(c1["evals"], c2["evals"])), run
        m1, m2 = (json.loads((d / run / "metrics.json").read_text()) for d in (one, ddp))
        assert m1["feature_files_written"] == m2["feature_files_written"] == 4  # every shard once
        assert _close(m1["val"]["psnr"], m2["val"]["psnr"], 1e-4) and m1["val_frames"] == m2["val_frames"]
        assert _close(m1["features"]["val"]["var_per_token"], m2["features"]["val"]["var_per_token"], 1e-2)

    # rank 0 alone prints: 4 scorer runs and 3 complete encoder runs (+ 1 stopped)
    assert log.count("wrote ") == 4 and log.count("val PSNR ") == 3 and log.count("stopped after") == 1, log[-4000:]
    assert log.count("resuming ") == 2  # scorer_b and enc_b


def test_bf16_encoder_trains_with_float32_weights_close_to_float32(tmp_path, data):
    """--bf16: autocast for the forward, float32 master weights; the first losses stay close to float32's."""
    from agents.train import encoder as train_encoder

    runs = {}
    for tag, flag in (("fp32", []), ("bf16", ["--bf16"])):
        out = tmp_path / tag
        train_encoder.main(["--data", str(data), *ENCODER, "--out", str(out), "--steps", "3", "--batch-size", "2",
                            *flag])
        runs[tag] = checkpoint.load(out / "train_state.safetensors")
    (w16, c16), (_, c32) = runs["bf16"], runs["fp32"]
    assert all(v.dtype == torch.float32 for v in w16.values())  # weights and AdamW moments
    assert c16["args"]["bf16"] is True and c16["args"]["device"] == "cpu"
    for (_, a), (_, b) in zip(c16["history"], c32["history"]):
        assert a != b and a == pytest.approx(b, rel=0.05)  # autocast changed the arithmetic, by little


if __name__ == "__main__":  # the torchrun worker: python -m torch.distributed.run ... OUT WORLD_MODEL DATA
    try:
        run_scorer(Path(sys.argv[1]), Path(sys.argv[2]))
        run_encoder(Path(sys.argv[1]), Path(sys.argv[3]))
    finally:
        distributed.cleanup()
