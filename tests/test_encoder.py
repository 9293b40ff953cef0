"""Stage 0: the slot-autoencoder encoder learns, resumes exactly, is frozen afterwards, and its cached features
equal fresh encoding; checkpoints round-trip; the DINOv2 path loads a tiny local model."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
import torch
from safetensors import safe_open
from test_data import tiny_collection

from agents.editwm import checkpoint
from agents.data.dataset import SceneDataset
from agents.editwm.encoder import DinoV2Encoder, FrozenEncoder, SlotAutoencoder, SlotEncoder, encoder_config
from agents.editwm.presets import get_preset
from agents.train.encoder import main as train_encoder

DEBUG = get_preset("debug")
TRAIN = ["--preset", "debug", "--batch-size", "4", "--lr", "3e-3", "--warmup", "2", "--eval-every", "10",
         "--save-every", "10", "--seed", "3", "--threads", "1"]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return tiny_collection(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("encoder")
    train_encoder(["--data", str(data), "--out", str(out), "--steps", "30", *TRAIN])
    return out


def test_pretraining_lowers_the_reconstruction_loss(trained):
    _, cfg = checkpoint.load(trained / "encoder.safetensors")
    losses = [loss for _, loss in cfg["history"]]
    assert len(losses) == 30
    assert sum(losses[-5:]) / 5 < 0.6 * sum(losses[:3]) / 3, losses
    assert cfg["evals"][-1]["mse"] < cfg["evals"][0]["mse"]
    metrics = json.loads((trained / "metrics.json").read_text())
    assert metrics["val"]["psnr"] > 10 and (trained / "loss.png").exists() and (trained / "recon.png").exists()
    f = metrics["features"]["val"]
    assert f["scenes"] == 5 and f["frames"] == 16 and f["delta_sq_per_token"] > 0 and f["var_per_token"] > 0


def test_interrupted_training_resumes_to_the_same_weights(data, trained, tmp_path):
    out = tmp_path / "resumed"
    args = ["--data", str(data), "--out", str(out), "--steps", "30", *TRAIN]
    assert train_encoder([*args, "--stop-after", "13"]) == {}  # interrupted mid-way (not at a save point)
    _, cfg = checkpoint.load(out / "train_state.safetensors")
    assert cfg["step"] == 13
    train_encoder(args)
    a, _ = checkpoint.load(out / "encoder.safetensors")
    b, _ = checkpoint.load(trained / "encoder.safetensors")
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)


def test_frozen_encoder_never_changes(trained):
    enc = FrozenEncoder.load(trained / "encoder.safetensors")
    before = copy.deepcopy(enc.state_dict())
    head = torch.nn.Linear(enc.d, 1)
    model = torch.nn.Sequential(enc, head)
    model.train()  # a parent switching to training mode does not unfreeze it
    assert all(not m.training for m in enc.modules())
    assert all(not p.requires_grad for p in enc.parameters())
    images = torch.randint(0, 256, (2, 4, 32, 64, 3), dtype=torch.uint8)
    z = enc.encode(images)
    assert z.shape == (2, 64, DEBUG.d) and not z.requires_grad
    opt = torch.optim.SGD(model.parameters(), lr=1.0)
    loss = model(images).pow(2).mean()
    loss.backward()
    opt.step()
    assert all(p.grad is None for p in enc.parameters())
    assert head.weight.grad is not None
    for k, v in enc.state_dict().items():
        assert torch.equal(v, before[k]), k


def test_cached_features_equal_fresh_encoding(data, trained):
    enc = FrozenEncoder.load(trained / "encoder.safetensors")
    ds = SceneDataset(data, "val", features=trained / "features")
    with safe_open(str(data / ds.entries[0]["path"]), framework="pt") as f:
        frames = f.get_tensor("frames")
    with safe_open(str(trained / "features" / "val" / Path(ds.entries[0]["path"]).name), framework="pt") as f:
        z = f.get_tensor("z")
    assert z.dtype == torch.float16 and z.shape == (16, 64, DEBUG.d)
    torch.testing.assert_close(z.float(), enc.encode(frames), atol=4e-3, rtol=2e-3)
    item = ds[2]
    assert item["z_hist"].shape == (4, 64, DEBUG.d) and item["z_future"].shape == (64, DEBUG.d)
    torch.testing.assert_close(item["z_hist"], enc.encode(item["images"]), atol=4e-3, rtol=2e-3)
    torch.testing.assert_close(item["z_future"], enc.encode(item["future_images"]), atol=4e-3, rtol=2e-3)


def test_encoder_shapes_and_input_errors():
    enc = SlotEncoder(encoder_config(DEBUG))
    z = enc(torch.zeros(2, 3, 4, 32, 64, 3, dtype=torch.uint8))
    assert z.shape == (2, 3, 64, DEBUG.d)
    with pytest.raises(ValueError, match=r"\(\.\.\., 4, 32, 64, 3\)"):
        enc(torch.zeros(2, 4, 64, 128, 3, dtype=torch.uint8))
    with pytest.raises(ValueError, match="uint8"):
        enc(torch.zeros(2, 4, 32, 64, 3))
    loss, recon = SlotAutoencoder(enc)(torch.zeros(2, 4, 32, 64, 3, dtype=torch.uint8))
    assert recon.shape == (2, 4, 3, 32, 64) and loss.ndim == 0


def test_checkpoint_round_trip_and_errors(tmp_path):
    model = torch.nn.Linear(3, 2)
    opt = torch.optim.AdamW(model.parameters())
    model(torch.ones(4, 3)).sum().backward()
    opt.step()
    tensors, skeleton = checkpoint.flatten_state(opt.state_dict())
    path = checkpoint.save(tmp_path / "ck.safetensors", {**model.state_dict(), **tensors},
                           {"skeleton": skeleton, "lr": 1e-3, "name": "x"})
    state, cfg = checkpoint.load(path)
    assert cfg["lr"] == 1e-3 and cfg["name"] == "x" and not list(tmp_path.glob("*.tmp*"))
    assert torch.equal(state["weight"], model.weight) and torch.equal(state["bias"], model.bias)
    restored = checkpoint.unflatten_state({k: v for k, v in state.items() if k in tensors}, cfg["skeleton"])
    opt2 = torch.optim.AdamW(torch.nn.Linear(3, 2).parameters())
    opt2.load_state_dict(restored)
    assert torch.equal(opt2.state_dict()["state"][0]["exp_avg"], opt.state_dict()["state"][0]["exp_avg"])
    assert opt2.state_dict()["param_groups"] == opt.state_dict()["param_groups"]
    with pytest.raises(checkpoint.CheckpointError, match="missing.safetensors does not exist"):
        checkpoint.load(tmp_path / "missing.safetensors")
    data = path.read_bytes()
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(data[:-7])
    with pytest.raises(checkpoint.CheckpointError, match="bad.safetensors is corrupt or truncated"):
        checkpoint.load(bad)
    bad.write_bytes(b"not a checkpoint at all")
    with pytest.raises(checkpoint.CheckpointError, match="bad.safetensors"):
        checkpoint.load(bad)
    with pytest.raises(TypeError, match="JSON"):
        checkpoint.save(tmp_path / "x.safetensors", {}, {"bad": object()})


def test_dinov2_backbone_from_a_local_directory(data, tmp_path):
    transformers = pytest.importorskip("transformers", reason="the DINOv2 path needs `pip install transformers`")
    cfg = transformers.Dinov2Config(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64,
                                    patch_size=4, image_size=32)
    model_dir = tmp_path / "tiny_dinov2"
    transformers.Dinov2Model(cfg).save_pretrained(model_dir)
    enc = DinoV2Encoder(model_dir, DEBUG)
    images = torch.randint(0, 256, (2, 4, 32, 64, 3), dtype=torch.uint8)
    z = enc(images)
    assert z.shape == (2, 64, DEBUG.d)
    assert all(not p.requires_grad for p in enc.backbone.model.parameters())
    # stage 0 with the DINOv2 backbone: only the projection and pooling head train; the frozen copy reloads
    # from the checkpoint alone (architecture from the stored config, weights from the file)
    out = tmp_path / "enc"
    train_encoder(["--data", str(data), "--out", str(out), "--steps", "2", "--dinov2-dir", str(model_dir), *TRAIN])
    frozen = FrozenEncoder.load(out / "encoder.safetensors")
    assert frozen.encoder.config["kind"] == "dinov2"
    state, _ = checkpoint.load(out / "encoder.safetensors")
    key = next(k for k in state if "backbone.model." in k and k.endswith("weight"))
    assert torch.equal(state[key], enc.backbone.model.state_dict()[key.split("backbone.model.")[1]])
    assert frozen.encode(images).shape == (2, 64, DEBUG.d)
    with pytest.raises(FileNotFoundError, match="no_such_dir"):
        DinoV2Encoder(tmp_path / "no_such_dir", DEBUG)
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="empty has no config.json"):
        DinoV2Encoder(tmp_path / "empty", DEBUG)
    (tmp_path / "bert").mkdir()
    (tmp_path / "bert" / "config.json").write_text(json.dumps({"model_type": "bert"}))
    with pytest.raises(ValueError, match="bert.*not a DINOv2"):
        DinoV2Encoder(tmp_path / "bert", DEBUG)


def test_foreground_weights_mark_what_differs_from_the_background():
    from agents.train.encoder import FOREGROUND_LEVELS, background, pixel_weights

    bg = torch.full((1, 2, 3, 3), 100, dtype=torch.uint8)  # (V, H, W, 3) flat grey
    images = bg.expand(2, 1, 2, 3, 3).clone()
    images[0, 0, 0, 1, 2] = 100 + FOREGROUND_LEVELS + 1  # one channel beyond the threshold: foreground
    images[1, 0, 1, 2, 0] = 100 - FOREGROUND_LEVELS  # exactly at it: background
    w = pixel_weights(images, bg, 4.0)
    assert w.shape == (2, 1, 2, 3)
    assert w[0, 0, 0, 1] == 5.0 and w.sum() == 2 * 6 + 4.0
    frames = [{"images": images[0] if i % 5 == 0 else bg} for i in range(11)]  # a vehicle in 3 of 11 frames
    assert torch.equal(background(frames), bg)


def test_weighted_loss_is_the_mse_under_unit_weights_and_favours_weighted_pixels():
    torch.manual_seed(0)
    model = SlotAutoencoder(SlotEncoder(encoder_config(DEBUG)))
    images = torch.randint(0, 256, (2, 4, 32, 64, 3), dtype=torch.uint8)
    plain, recon = model(images)
    ones, _ = model(images, torch.ones(2, 4, 32, 64))
    torch.testing.assert_close(ones, plain, rtol=1e-6, atol=0)
    w = torch.ones(2, 4, 32, 64)
    w[:, :, :8] = 11.0
    weighted, _ = model(images, w)
    from agents.editwm.encoder import to_pixels
    err = (recon.flatten(0, 1) - to_pixels(images.flatten(0, 1))) ** 2  # (B V, 3, H, W)
    expected = (err.mean() + 10.0 * err[:, :, :8].sum() / err.numel())
    torch.testing.assert_close(weighted, expected, rtol=1e-5, atol=0)


def assert_weighted_training_learns(data: Path, out: Path, flag: str, weight: float, other: float) -> None:
    """12 steps with ``flag weight``, stopped after 6 and resumed: the resume refuses ``other``, the finished run
    records the weight and its loss falls."""
    args = ["--data", str(data), "--out", str(out), "--steps", "12", *TRAIN]
    assert train_encoder([*args, flag, str(weight), "--stop-after", "6"]) == {}
    with pytest.raises(SystemExit, match=f"{flag} {float(weight)}"):
        train_encoder([*args, flag, str(other)])
    train_encoder([*args, flag, str(weight)])
    _, cfg = checkpoint.load(out / "encoder.safetensors")
    assert cfg["args"][flag[2:].replace("-", "_")] == weight and len(cfg["history"]) == 12
    losses = [loss for _, loss in cfg["history"]]
    assert sum(losses[-3:]) < sum(losses[:3]), losses


def test_foreground_weighted_training_learns_and_refuses_a_changed_weight(data, tmp_path):
    assert_weighted_training_learns(data, tmp_path / "fg", "--foreground-weight", 8.0, 2.0)


def test_resume_refuses_frames_of_another_camera_rig(data, tmp_path, monkeypatch):
    import agents.train.encoder as stage

    args = ["--data", str(data), "--out", str(tmp_path / "enc"), "--steps", "4", *TRAIN]
    assert train_encoder([*args, "--stop-after", "2"]) == {}
    assert "camera" not in checkpoint.load(tmp_path / "enc" / "encoder.safetensors")[1]  # the default rig
    monkeypatch.setattr(stage, "data_camera", lambda manifest: {"front_fov_deg": 40.0})  # as if recollected so
    with pytest.raises(SystemExit, match="another camera rig"):
        train_encoder(args)


def test_features_of_on_policy_rounds_are_cached_and_join_the_fit_split(data, trained, tmp_path):
    import shutil

    from test_data import ROUND_ARGS

    from agents.data.collect import main as collect
    from agents.train.common import StageArgs, open_feature_datasets

    r1 = tmp_path / "round1"
    collect([*ROUND_ARGS, "--driver", "constant_velocity", "--round", "1", "--fit-episodes", "1", "--out", str(r1)])
    enc = tmp_path / "encoder"
    shutil.copytree(trained, enc)
    train_encoder(["--data", f"{data},{r1}", "--out", str(enc), "--cache-only", *TRAIN])
    assert (enc / "features" / "fit" / "highway-01000.safetensors").is_file()
    ds = open_feature_datasets(StageArgs(data=f"{data},{r1}", features=str(enc / "features")), ["fit", "val"])
    base = SceneDataset(data, "fit")
    assert len(ds["fit"]) == len(base) + len(SceneDataset(r1, "fit"))
    assert len(ds["val"]) == len(SceneDataset(data, "val"))
    item = ds["fit"][len(base)]  # the round's first scene, with its features
    assert item["seed"] == 1000 and item["z_hist"].shape == (4, 64, DEBUG.d)


def test_depth_objective_adds_the_weighted_depth_mse():
    """With depth_weight, the loss is the RGB MSE + weight x the MSE of the fourth decoder channel against the
    depth codes / 255 (known answer with a decoder that paints 0 everywhere); without depth codes it is the RGB
    loss alone; without depth_weight the decoder has three channels, as every shipped checkpoint."""
    torch.manual_seed(0)
    enc = SlotEncoder(encoder_config(DEBUG))
    assert SlotAutoencoder(enc).decoder.channels == 3
    model = SlotAutoencoder(enc, depth_weight=2.5)
    assert model.decoder.channels == 4
    torch.nn.init.zeros_(model.decoder.head.weight)
    torch.nn.init.zeros_(model.decoder.head.bias)
    images = torch.randint(0, 256, (2, 4, 32, 64, 3), dtype=torch.uint8)
    depth = torch.zeros(2, 4, 32, 64, dtype=torch.uint8)
    depth[:, 0, 10:20, 30:40] = 200
    rgb_only, recon = model(images)
    assert recon.shape == (2, 4, 3, 32, 64)
    loss, _ = model(images, depth=depth)
    expected_depth = (200 / 255.0) ** 2 * (2 * 10 * 10) / depth.numel()
    torch.testing.assert_close(loss - rgb_only, torch.tensor(2.5 * expected_depth), rtol=1e-5, atol=1e-7)


def test_a_collection_without_val_is_refused_for_training_and_cached_with_cache_only(trained, tmp_path):
    # a test-only collection (e.g. to evaluate the shipped world model on fresh test seeds): training needs the
    # val split and says so before any work; --cache-only caches its features and reports no val figures
    import shutil

    from test_data import TINY_ARGS

    from agents.data.collect import main as collect

    args = list(TINY_ARGS)
    args[args.index("--val-episodes") + 1] = "0"
    root = tmp_path / "no_val"
    collect([*args, "--fit-episodes", "1", "--out", str(root)])
    with pytest.raises(SystemExit, match="has no val frames.*--val-episodes >= 1"):
        train_encoder(["--data", str(root), "--out", str(tmp_path / "fresh"), *TRAIN])
    assert not (tmp_path / "fresh" / "encoder.safetensors").exists()
    enc = tmp_path / "encoder"
    shutil.copytree(trained, enc)
    metrics = train_encoder(["--data", str(root), "--out", str(enc), "--cache-only", *TRAIN])
    assert metrics["val"] is None and metrics["features"]["val"]["frames"] == 0
    assert any((enc / "features" / "test").glob("*.safetensors"))


def test_fact_objective_known_answer():
    """FactHead's loss with a head that outputs 0 everywhere: the mean over the existing facts of the standardised
    value's square ((y - mean) / std, statistics of the fit facts given) and of log 2 for each yes/no fact; NaN
    facts (no vehicle there) count nowhere; the closing speeds (not in one frame) are not targets."""
    import math

    import numpy as np

    from agents.data.facts import FACT_NAMES, SINGLE_FRAME_FACTS
    from agents.editwm.encoder import FactHead

    head = FactHead(d=8, slots=2, hidden=4)
    for h in head.heads:
        torch.nn.init.zeros_(h[-1].weight)
        torch.nn.init.zeros_(h[-1].bias)
    col = {f: i for i, f in enumerate(FACT_NAMES)}
    fit = np.full((4, len(FACT_NAMES)), np.nan)
    fit[:, col["ahead_gap"]] = [10.0, 20.0, 30.0, 40.0]  # mean 25, std sqrt(125)
    head.set_statistics(fit)
    facts = torch.full((2, len(FACT_NAMES)), float("nan"))
    facts[0, col["ahead_gap"]] = 50.0          # (50 - 25)^2 / 125 = 5
    facts[1, col["occupied_ego"]] = 1.0        # log 2
    facts[1, col["front_present"]] = 0.0       # log 2
    facts[:, col["ahead_closing"]] = 99.0      # not a target
    loss = head.loss(torch.randn(2, 4, 2, 8), facts)
    torch.testing.assert_close(loss, torch.tensor((5.0 + 2 * math.log(2.0)) / 3), rtol=1e-6, atol=0)
    assert "ahead_closing" not in SINGLE_FRAME_FACTS and len(head.columns) == len(SINGLE_FRAME_FACTS)
    assert torch.isfinite(head.loss(torch.randn(2, 4, 2, 8), torch.full_like(facts, float("nan"))))  # none: 0


@pytest.mark.parametrize("collect_flag, flag, weight, other, what", [
    ("--depth", "--depth-weight", 5.0, 1.0, "depth images"),
    ("--facts", "--fact-weight", 1.0, 0.5, "traffic facts"),
])
def test_auxiliary_objectives_learn_and_need_their_targets(data, tmp_path, collect_flag, flag, weight, other, what):
    """--depth-weight / --fact-weight: refused on a collection without the targets (naming the flag that stores
    them); on one with them, training learns and resumes (assert_weighted_training_learns), and the later stages
    read the encoder as any other."""
    from test_data import TINY_ARGS

    from agents.data.collect import main as collect

    with pytest.raises(SystemExit, match=f"{what}, and .* has none: collect it with .* {collect_flag}"):
        train_encoder(["--data", str(data), "--out", str(tmp_path / "x"), "--steps", "2", flag, "1", *TRAIN])
    targets = tmp_path / "targets"
    collect([*TINY_ARGS, "--out", str(targets), collect_flag, "--fit-episodes", "1", "--test-episodes", "0"])
    out = tmp_path / "enc"
    assert_weighted_training_learns(targets, out, flag, weight, other)
    state, _ = checkpoint.load(out / "encoder.safetensors")
    if flag == "--fact-weight":  # the head and the fit frames' statistics (metres) travel with the checkpoint
        assert any(k.startswith("facts.") for k in state) and float(state["facts.std"].max()) > 1.0
    FrozenEncoder.load(out / "encoder.safetensors")
