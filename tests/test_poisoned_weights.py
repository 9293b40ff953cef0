"""Poisoned weights never drive (issue 14, item 2): NaN, wrong-shaped, renamed or bit-flipped checkpoints are
refused at load with the file named, and a planner whose scores turn non-finite fails its closed-loop episode."""

from __future__ import annotations

import hashlib
import json
import shutil
import struct
from dataclasses import asdict
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

from agents.editwm import checkpoint
from agents.editwm.checkpoint import CheckpointError
from agents.editwm.encoder import FrozenEncoder, SlotAutoencoder, build_encoder, encoder_config
from agents.editwm.planner import (VARIANTS, NonFiniteScoresError, Planner, encoder_path, load_scorer,
                                   scorer_path, world_model_path)
from agents.editwm.presets import get_preset
from agents.editwm.scorer import Scorer, ScorerConfig
from agents.editwm.world_model import WorldModel, WorldModelConfig, load_world_model, save_world_model

torch.set_num_threads(1)

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "default"
SHIPPED_FILES = {  # loading must leave them byte for byte unchanged
    "encoder/encoder.safetensors", "world_model/editwm.safetensors", "scorer/nofuture.safetensors",
    "scorer/normal.safetensors", "scorer/editwm.safetensors"}


def make_root(root: Path, preset: str = "debug") -> Path:
    """encoder/, world_model/ and scorer/<variant> checkpoints of tiny fresh models, laid out as Planner.load
    expects, written by checkpoint.save (so each records its tensors' SHA-256)."""
    torch.manual_seed(0)
    p = get_preset(preset)
    enc = build_encoder(encoder_config(p))
    checkpoint.save(encoder_path(root), SlotAutoencoder(enc).state_dict(), {"encoder": enc.config, "preset": p.name})
    save_world_model(world_model_path(root), WorldModel(WorldModelConfig.from_preset(preset)), {"stage": "editwm"})
    cfg = ScorerConfig.from_preset(p)
    for v in VARIANTS:
        checkpoint.save(scorer_path(root, v), Scorer(cfg).state_dict(),
                        {"scorer": asdict(cfg), "variant": v, "preset": p.name})
    return root


def rewrite(path: Path, change=None, config_change=None) -> None:
    """Edit a checkpoint's tensors / config in place the way a hand edit or a foreign tool would: plain
    safetensors, no recorded SHA-256 (as the shipped files, which predate it)."""
    state, config = checkpoint.load(path, check=False)
    if change:
        change(state)
    if config_change:
        config_change(config)
    save_file({k: v.contiguous() for k, v in state.items()}, str(path),
              metadata={"editwm_config": json.dumps(config, sort_keys=True)})


@pytest.fixture
def root(tmp_path):
    return make_root(tmp_path / "ckpt")


def _first_float(state, prefix: str = ""):
    return next(k for k, v in sorted(state.items())
                if k.startswith(prefix) and v.is_floating_point() and v.numel() > 1)


# -- the shipped checkpoints -------------------------------------------------------------------------------------
def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_the_shipped_checkpoints_load_unchanged():
    before = {name: _sha(SHIPPED / name) for name in SHIPPED_FILES}
    FrozenEncoder.load(encoder_path(SHIPPED))
    for v in VARIANTS:
        planner = Planner.load(SHIPPED, v)
        assert planner.variant == v and str(scorer_path(SHIPPED, v)) in planner.source
        raw, _ = checkpoint.load(scorer_path(SHIPPED, v), check=False)
        assert all(torch.equal(raw[k], t) for k, t in planner.scorer.state_dict().items())  # the weights as stored
    assert {name: _sha(SHIPPED / name) for name in SHIPPED_FILES} == before  # nothing rewritten


# -- NaN / inf weights ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_scorer_weights_are_refused_naming_the_file(root, bad):
    path = scorer_path(root, "editwm")

    def poison(state):
        state[_first_float(state)].view(-1)[3] = bad

    rewrite(path, poison)
    with pytest.raises(CheckpointError, match="non-finite") as err:
        Planner.load(root, "editwm")
    assert str(path) in str(err.value)


def test_nan_weights_saved_through_save_are_refused_too(root):
    path = world_model_path(root)
    model, config, _ = load_world_model(path)
    with torch.no_grad():
        next(model.parameters()).fill_(float("nan"))
    save_world_model(path, model, {"stage": "editwm"})  # the recorded SHA-256 is that of the NaN tensors
    with pytest.raises(CheckpointError, match="non-finite") as err:
        Planner.load(root, "normal")
    assert str(path) in str(err.value)
    with pytest.raises(CheckpointError, match=str(path)):  # and through the agent
        from agents.editwm.agent import PlannerAgent

        PlannerAgent("normal", root)


# -- wrong shapes ------------------------------------------------------------------------------------------------
def test_a_wrong_shaped_scorer_tensor_is_refused_naming_file_tensor_and_shapes(root):
    path = scorer_path(root, "nofuture")
    state, _ = checkpoint.load(path)
    name = _first_float(state)
    shape = tuple(state[name].shape)

    def reshape(s):
        s[name] = torch.zeros(shape[0] + 1, *shape[1:])

    rewrite(path, reshape)
    with pytest.raises(CheckpointError) as err:
        Planner.load(root, "nofuture")
    msg = str(err.value)
    assert str(path) in msg and repr(name) in msg and str(shape) in msg and "wrong shapes" in msg


def test_a_wrong_shaped_world_model_or_encoder_tensor_names_its_file(root):
    for path, prefix, load in ((world_model_path(root), "", lambda: Planner.load(root, "editwm")),
                               (encoder_path(root), "encoder.", lambda: FrozenEncoder.load(encoder_path(root)))):
        state, _ = checkpoint.load(path)
        name = _first_float(state, prefix)
        rewrite(path, lambda s, n=name: s.__setitem__(n, torch.zeros(3, 5)))
        with pytest.raises(CheckpointError, match="wrong shapes") as err:
            load()
        assert str(path) in str(err.value) and repr(name.removeprefix(prefix)) in str(err.value)


def test_a_missing_tensor_is_refused(root):
    path = scorer_path(root, "normal")
    state, _ = checkpoint.load(path)
    name = _first_float(state)
    rewrite(path, lambda s: s.pop(name))
    with pytest.raises(CheckpointError, match="missing") as err:
        Planner.load(root, "normal")
    assert str(path) in str(err.value) and name in str(err.value)


# -- the wrong variant or preset ---------------------------------------------------------------------------------
def test_a_nofuture_scorer_renamed_to_editwm_is_refused(root):
    shutil.copyfile(scorer_path(root, "nofuture"), scorer_path(root, "editwm"))
    with pytest.raises(CheckpointError) as err:
        Planner.load(root, "editwm")
    msg = str(err.value)
    assert str(scorer_path(root, "editwm")) in msg and "'nofuture'" in msg and "'editwm'" in msg
    with pytest.raises(CheckpointError, match="'nofuture' scorer"):
        load_scorer(scorer_path(root, "editwm"), "editwm")
    load_scorer(scorer_path(root, "nofuture"), "nofuture")  # the original is fine


def test_scorer_sizes_must_match_the_preset_the_metadata_names(root):
    path = scorer_path(root, "normal")
    rewrite(path, config_change=lambda c: c.update(preset="default"))  # debug sizes, 'default' claimed
    with pytest.raises(CheckpointError, match="preset 'default'") as err:
        Planner.load(root, "normal")
    assert str(path) in str(err.value)


def test_scorer_and_world_model_presets_must_agree(root, tmp_path):
    other = make_root(tmp_path / "other")
    path = world_model_path(root)
    rewrite(path, config_change=lambda c: c["model"].update(preset="default"))
    with pytest.raises(CheckpointError, match="'debug'.*'default'") as err:
        Planner.load(root, "editwm")
    assert str(path) in str(err.value)
    Planner.load(other, "editwm")


# -- bit flips: caught by the recorded SHA-256 -------------------------------------------------------------------
def test_a_finite_bit_flip_fails_the_recorded_sha256(root):
    path = scorer_path(root, "editwm")
    data = bytearray(path.read_bytes())
    header = struct.unpack("<Q", data[:8])[0]
    data[8 + header] ^= 0x01  # lowest mantissa bit of the first float32 weight: the value stays finite
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="SHA-256") as err:
        Planner.load(root, "editwm")
    assert str(path) in str(err.value)
    state, _ = checkpoint.load(path, check=False)  # the tensors are all finite: only the digest catches it
    assert all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point())


def test_save_records_a_digest_that_load_verifies(tmp_path):
    state = {"w": torch.arange(6.0).reshape(2, 3), "flag": torch.tensor(True), "half": torch.ones(2).bfloat16()}
    path = checkpoint.save(tmp_path / "x.safetensors", state, {"k": 1})
    loaded, config = checkpoint.load(path)
    assert config == {"k": 1} and all(torch.equal(loaded[k], v) for k, v in state.items())
    assert checkpoint.tensors_sha256(loaded) == checkpoint.tensors_sha256(state)
    assert checkpoint.tensors_sha256({**state, "w": state["w"] + 1e-6}) != checkpoint.tensors_sha256(state)


# -- non-finite scores at run time -------------------------------------------------------------------------------
def _overflowing(root: Path, variant: str) -> None:
    """Finite but huge head weights: every hidden unit overflows to +-inf and GELU(-inf) is NaN."""
    def blow_up(state):
        for k in state:
            if k.startswith("heads.") and k.endswith(".0.weight"):
                state[k] = torch.sign(torch.randn_like(state[k])) * 1e38

    rewrite(scorer_path(root, variant), blow_up)


def test_non_finite_scores_raise_instead_of_choosing_an_action(root):
    _overflowing(root, "nofuture")
    planner = Planner.load(root, "nofuture")  # every tensor is finite: loading accepts it
    cfg = planner.scorer.cfg
    z = torch.randn(1, 4, cfg.tokens, cfg.d)
    with pytest.raises(NonFiniteScoresError, match="non-finite.*weights") as err:
        planner.score(z, torch.zeros(1, 8), torch.zeros(1, 96, 8, 3))
    assert str(scorer_path(root, "nofuture")) in str(err.value)
    with pytest.raises(NonFiniteScoresError, match=r"inputs are not finite \(z_hist"):
        Planner.load(make_root(root.parent / "clean"), "nofuture").score(z * float("nan"), torch.zeros(1, 8),
                                                                          torch.zeros(1, 96, 8, 3))


def test_a_planner_with_non_finite_scores_fails_its_closed_loop_episode(root):
    from benchmarks import closed_loop

    _overflowing(root, "editwm")
    overrides = {"scene": {"vehicles": 4, "duration": 1.0, "warmup": 1.5}, "camera": {"height": 32, "width": 64}}
    row = closed_loop.run_job(("highway", "editwm", 10_000), overrides, True,
                              {"checkpoints": str(root), "bf16": False})
    assert row["failed"] is True and "NonFiniteScoresError" in row["error"], row
    assert "EPDMS" not in row  # a failed row carries no score that could be averaged
