"""Scorer training stages 3 and 4 (agents/train/scorer.py) on the debug preset and a synthetic scene dataset.

The synthetic task: each scene has a blocked lane (written into every token of Z_t) and K candidates with a speed
change and a target lane; the nine sub-score labels are fixed logistic functions of the candidate's progress, lane
change, and whether it drives into the blocked lane (NC, TTC: there the scorer must read the scene), and ``epdms``
is the EPDMS formula of those labels. So the scorer can learn the labels, and a better scorer selects better plans.

Datasets are injected by calling ``train(args, fit, val)`` directly, or by monkeypatching
``agents.train.scorer.open_datasets`` for ``main(argv)``.
"""

from __future__ import annotations

import dataclasses
import shutil

import pytest
import torch
from torch.utils.data import Dataset

from agents.editwm import checkpoint
from agents.train import scorer as train_scorer
from agents.editwm.scorer import Scorer, score
from agents.train.scorer import (Args, batches, evaluate, file_fingerprint, fit_subset, future_fn, main, setup, train,
                                 val_subset)
from agents.editwm.world_model import WorldModel, WorldModelConfig, save_world_model

D, K, N, L = 32, 6, 64, 4  # the debug preset's d and N; K candidates, L history frames


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


class SyntheticScenes(Dataset):
    """Items with the SceneDataset keys the scorer stages read (z_hist, ego, candidates, labels, epdms, ...)."""

    def __init__(self, n: int, seed: int, d: int = D, nan_labels: bool = False, nan_features: bool = False):
        g = torch.Generator().manual_seed(seed)
        law = torch.Generator().manual_seed(1234)  # the same labelling law in every split
        lane_code = torch.randn(3, d, generator=law)  # how Z_t shows the blocked lane
        speed = 20 + 10 * torch.rand(n, 1, generator=g)  # [m/s]
        self.ego = torch.cat([speed, torch.randn(n, 3, generator=g),
                              torch.eye(4)[torch.randint(0, 4, (n,), generator=g)]], 1)  # (n, 8)
        dv = 8 * torch.randn(n, K, generator=g)  # speed change [m/s]
        lane = torch.randint(-1, 2, (n, K), generator=g)  # target lane (-1, 0, 1)
        t = 0.5 * torch.arange(1, 9)  # (8,) [s]
        x = (speed[:, :, None] + dv[..., None] * t / 8) * t  # (n, K, 8) [m]
        y = 3.5 * lane[..., None] * (t / 4) ** 2  # (n, K, 8) [m]
        self.candidates = torch.stack([x, y, 0.1 * y / 3.5], -1)  # (n, K, 8, 3)
        blocked = torch.randint(-1, 2, (n,), generator=g)  # (n,)
        z_t = 0.5 * torch.randn(n, N, d, generator=g) + lane_code[blocked + 1][:, None]  # (n, N, d)
        self.z_hist = torch.stack([z_t + 0.1 * torch.randn(n, N, d, generator=g) for _ in range(L)], 1)
        self.z_hist[:, -1] = z_t
        if nan_features:
            self.z_hist[0, -1, 0, 0] = float("nan")
        hit, lc = (lane == blocked[:, None]).float(), lane.float() ** 2  # into the blocked lane; lane change
        p = (x[..., -1] - 100) / 16  # progress over 4 s, ~ (-1.5, 1.5)
        logits = torch.stack([3 - 6 * hit, 3 - 1.5 * lc, torch.full_like(p, 4.0), torch.full_like(p, 4.0),  # NC..TL
                              2 * p, 2 - 3 * hit - p, 2 - 3 * lc, 1 - p.abs(), 0.5 - lc], -1)  # EP..EC
        self.labels = torch.sigmoid(logits)  # (n, K, 9) soft sub-scores in COMPONENTS order
        self.epdms = score(torch.logit(self.labels))  # (n, K): EPDMS of the labels
        if nan_labels:
            self.labels[::3, :, 4] = float("nan")  # EP missing in every third scene

    def __len__(self):
        return len(self.ego)

    def __getitem__(self, i):
        return {"z_hist": self.z_hist[i], "ego": self.ego[i], "candidates": self.candidates[i],
                "labels": self.labels[i], "labels_raw": self.labels[i], "epdms": self.epdms[i],
                "expert_epdms": self.epdms[i].max(), "scenario": 0, "seed": i, "step": 0}


FIT, VAL = SyntheticScenes(96, seed=0), SyntheticScenes(32, seed=1)


def tiny_args(tmp_path, stage="nofuture", **kw) -> Args:
    return Args(**{"stage": stage, "preset": "debug", "out": str(tmp_path / "scorer"), "epochs": 2,
                   "batch_size": 16, "lr": 1e-3, "world_model": str(tmp_path / "wm.safetensors"), **kw})


def tiny_world_model(path, d: int = D, alpha: float = 1.0, calibrated: bool = True, seed: int = 0) -> WorldModel:
    """A random world model whose zero-initialised heads are random too, so Z^N != Z_t and Z^E != Z^N."""
    torch.manual_seed(seed)
    model = WorldModel(WorldModelConfig(d=d, heads=2, wm_layers=1, correction_layers=1)).eval()
    for head in (model.normal.out, model.correction.P_J):
        torch.nn.init.normal_(head.weight, std=0.5)
    if calibrated:
        model.correction.set_calibration(torch.ones(model.cfg.tokens), torch.ones(model.cfg.tokens, d))
    model.alpha.fill_(alpha)
    save_world_model(path, model, {"stage": "editwm", "alpha": alpha})
    return model


def weights(path) -> dict[str, torch.Tensor]:
    return checkpoint.load(path)[0]


def assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


# ------------------------------------------------------------------------------------------------ stage 3
def test_nofuture_training_lowers_the_validation_loss(tmp_path):
    args = tiny_args(tmp_path, epochs=3, batch_size=8, lr=3e-3)
    untrained = evaluate(setup(args).scorer, VAL, args, future_fn(None, args))
    path = train(args, SyntheticScenes(256, seed=2), VAL)
    state, config = checkpoint.load(path)
    m = config["metrics"]
    assert m["val/loss"] < untrained["val/loss"] - 0.1, (m, untrained)  # 0.67 -> ~0.46 (label entropy 0.39)
    assert m["val/selected_epdms"] > m["val/mean_epdms"] + 0.05  # selects better than a random pick
    assert m["val/mean_epdms"] <= m["val/selected_epdms"] <= m["val/oracle_epdms"] == pytest.approx(
        VAL.epdms.max(1).values.mean().item())
    assert config["variant"] == "nofuture" and config["stage"] == 3 and config["scorer"]["d"] == D
    assert config["args"]["lr"] == 3e-3 and "world_model" not in config
    loss, selected = (config_history(tmp_path, k) for k in ("val/loss", "val/selected_epdms"))
    assert config["epoch"] == min(range(3), key=lambda e: (loss[e], -selected[e])) + 1  # lowest loss (--select)
    assert (tmp_path / "scorer" / "nofuture_loss.png").stat().st_size > 0
    Scorer.from_state(state, config["scorer"])  # loads strictly, as the planner does


def config_history(tmp_path, key: str) -> list[float]:
    return checkpoint.load_config(tmp_path / "scorer" / "nofuture_last.safetensors")["history"][key]


def test_training_is_deterministic_and_resumes_exactly(tmp_path):
    args = tiny_args(tmp_path / "a", max_batches=3)
    train(args, FIT, VAL)
    train(dataclasses.replace(args, out=str(tmp_path / "b" / "scorer")), FIT, VAL)  # same seed
    interrupted = dataclasses.replace(args, out=str(tmp_path / "c" / "scorer"))
    train(dataclasses.replace(interrupted, epochs=1), FIT, VAL)  # stopped after one epoch ...
    train(interrupted, FIT, VAL)  # ... and resumed to two
    ref = weights(tmp_path / "a" / "scorer" / "nofuture_last.safetensors")
    for run in "bc":
        last = tmp_path / run / "scorer" / "nofuture_last.safetensors"
        assert_same(ref, weights(last))  # scorer weights and AdamW moments
        assert_same(weights(tmp_path / "a" / "scorer" / "nofuture.safetensors"),
                    weights(tmp_path / run / "scorer" / "nofuture.safetensors"))
        config = checkpoint.load_config(last)
        assert config["epoch"] == 2 and len(config["history"]["val/loss"]) == 2
    other = train(dataclasses.replace(args, out=str(tmp_path / "d" / "scorer"), seed=1), FIT, VAL)
    assert not torch.equal(weights(other)["e_tau.0.weight"], ref["e_tau.0.weight"])  # the seed matters
    fresh = train(dataclasses.replace(interrupted, fresh=True, epochs=1), FIT, VAL)  # --fresh starts over
    assert checkpoint.load_config(fresh)["epoch"] == 1


def test_select_rules_keep_their_epoch_and_a_resume_keeps_its_rule(tmp_path, monkeypatch):
    history = {"val/loss": [0.30, 0.20, 0.25], "val/selected_epdms": [0.90, 0.80, 0.95]}  # the rules disagree
    evaluations = iter([{"val/loss": a, "val/selected_epdms": b, "val/mean_epdms": 0.5, "val/oracle_epdms": 1.0}
                        for _ in range(2) for a, b in zip(*history.values())])
    monkeypatch.setattr(train_scorer, "evaluate", lambda *a, **k: next(evaluations))
    for rule, epoch in (("loss", 2), ("selected_epdms", 3)):
        path = train(tiny_args(tmp_path / rule, epochs=3, max_batches=1, select=rule), FIT, VAL)
        assert checkpoint.load_config(path)["epoch"] == epoch, rule
    with pytest.raises(ValueError, match=r"kept its best epoch by --select loss, not selected_epdms.*--fresh"):
        train(tiny_args(tmp_path / "loss", epochs=4, max_batches=1, select="selected_epdms"), FIT, VAL)
    with pytest.raises(SystemExit, match=r"--select must be one of loss, selected_epdms; got 'best'"):
        train_scorer.parse_args(["nofuture", "--select", "best"])


def test_subsets_are_fixed_and_capped():
    args = Args(max_scenes=10, max_val_scenes=8, seed=3)
    a, b = fit_subset(FIT, args), fit_subset(FIT, args)
    assert len(a) == 10 and a.indices == b.indices and len(set(a.indices)) == 10
    assert fit_subset(FIT, dataclasses.replace(args, seed=4)).indices != a.indices
    assert val_subset(VAL, args).indices == [0, 4, 8, 12, 16, 20, 24, 28]  # evenly spaced, 32 scenes
    assert fit_subset(FIT, Args()) is FIT and val_subset(VAL, Args(max_val_scenes=100)) is VAL
    assert sum(len(b["epdms"]) for b in batches(a, dataclasses.replace(args, batch_size=4), True)) == 10


def test_nan_labels_are_masked_and_nan_losses_raise(tmp_path):
    path = train(tiny_args(tmp_path / "a", epochs=1, max_batches=2), SyntheticScenes(32, 0, nan_labels=True), VAL)
    assert all(torch.isfinite(v).all() for v in weights(path).values())
    with pytest.raises(FloatingPointError, match=r"nofuture: non-finite loss .* epoch 1, batch 0"):
        train(tiny_args(tmp_path / "b", epochs=1), SyntheticScenes(16, 0, nan_features=True), VAL)


def test_bad_inputs_say_what_to_fix(tmp_path):
    with pytest.raises(ValueError, match=r"width d = 32"):
        train(tiny_args(tmp_path), SyntheticScenes(16, 0, d=16), VAL)
    with pytest.raises(FileNotFoundError, match=r"agents\.train\.encoder"):
        main(["nofuture", "--features", str(tmp_path / "nowhere"), "--out", str(tmp_path)])


# ------------------------------------------------------------------------------------------------ stage 4
def test_stage4_needs_the_pretrained_scorer_and_names_the_command(tmp_path):
    tiny_world_model(tmp_path / "wm.safetensors")
    with pytest.raises(FileNotFoundError, match=r"python -m agents\.train\.scorer nofuture"):
        train(tiny_args(tmp_path, "normal"), FIT, VAL)


def test_adaptation_starts_exactly_as_the_pretrained_scorer(tmp_path, monkeypatch):
    wm_path = tmp_path / "wm.safetensors"
    tiny_world_model(wm_path)
    monkeypatch.setattr(train_scorer, "open_datasets", lambda args, splits: {"fit": FIT, "val": VAL})
    common = ["--preset", "debug", "--out", str(tmp_path / "scorer"), "--world-model", str(wm_path),
              "--batch-size", "16", "--lr", "1e-3", "--epochs", "1", "--max-batches", "2"]
    pre_path = main(["nofuture", *common])
    pre_state, pre_config = checkpoint.load(pre_path)
    pretrained = Scorer.from_state(pre_state, pre_config["scorer"]).eval()
    batch = next(batches(VAL, tiny_args(tmp_path), shuffle=False))
    for stage in ("normal", "editwm"):
        args = tiny_args(tmp_path, stage)
        run = setup(args)
        z = future_fn(run.world_model, args)(batch)  # (B, K, N, d)
        assert z.shape == (16, K, N, D) and not torch.allclose(z, batch["z_hist"][:, -1:].expand_as(z), atol=1e-2)
        with torch.no_grad():
            adapted = run.scorer.eval()(batch["candidates"], batch["z_hist"][:, -1], batch["ego"], z)
            reference = pretrained(batch["candidates"], batch["z_hist"][:, -1], batch["ego"])
        assert torch.equal(adapted, reference)  # P_f = 0: the futures add exactly nothing before any step
    # the two adapted scorers: trained, saved with their world model, and loadable by the planner
    for stage in ("normal", "editwm"):
        path = main([stage, *common])
        state, config = checkpoint.load(path)
        assert path.name == f"{stage}.safetensors" and config["variant"] == stage and config["stage"] == 4
        assert config["world_model"] == str(wm_path) and config["world_model_sha256"] == file_fingerprint(wm_path)
        assert len(config["world_model_sha256"]) == 16 and config["nofuture_sha256"] == file_fingerprint(pre_path)
        assert state["future.p_f.weight"].abs().sum() > 0  # adaptation moved P_f off zero
        assert (tmp_path / "scorer" / f"{stage}_loss.png").stat().st_size > 0
    normal, editwm = weights(tmp_path / "scorer" / "normal.safetensors"), weights(tmp_path / "scorer" /
                                                                                 "editwm.safetensors")
    assert not torch.equal(normal["future.p_f.weight"], editwm["future.p_f.weight"])  # different futures
    from agents.editwm.planner import Planner

    (tmp_path / "world_model").mkdir()
    (tmp_path / "world_model" / "editwm.safetensors").write_bytes(wm_path.read_bytes())
    planner = Planner.load(tmp_path, "editwm")
    out = planner.score(batch["z_hist"], batch["ego"], batch["candidates"])
    assert out["scores"].shape == (16, K)


def test_normal_and_editwm_differ_only_in_the_futures(tmp_path):
    """With alpha = 0 the EditWM futures equal the Normal ones, so the two adapted scorers come out identical."""
    train(tiny_args(tmp_path, epochs=1, max_batches=2), FIT, VAL)
    tiny_world_model(tmp_path / "wm.safetensors", alpha=0.0)
    paths = [train(tiny_args(tmp_path, stage, epochs=1, max_batches=2), FIT, VAL) for stage in ("normal", "editwm")]
    assert_same(*[weights(p) for p in paths])
    assert checkpoint.load_config(paths[1])["world_model_alpha"] == 0.0


def test_stage4_resume_and_world_model_checks(tmp_path):
    train(tiny_args(tmp_path, epochs=1, max_batches=2), FIT, VAL)
    wm_path = tmp_path / "wm.safetensors"
    tiny_world_model(wm_path)
    args = tiny_args(tmp_path, "editwm", max_batches=2, bf16=True)
    train(dataclasses.replace(args, out=str(tmp_path / "scorer")), FIT, VAL)  # 2 epochs
    config = checkpoint.load_config(tmp_path / "scorer" / "editwm.safetensors")
    assert config["args"]["bf16"] is True
    # a changed world model file: resuming the stage on it is refused
    tiny_world_model(wm_path, seed=1)
    with pytest.raises(ValueError, match="another world_model checkpoint.*--fresh"):
        train(dataclasses.replace(args, epochs=3), FIT, VAL)
    assert checkpoint.load_config(train(dataclasses.replace(args, fresh=True, epochs=1), FIT, VAL))["epoch"] == 1
    # an uncalibrated world model gives no EditWM futures; a world model of another width does not fit
    tiny_world_model(wm_path, calibrated=False)
    with pytest.raises(ValueError, match="no calibrated EditWM correction"):
        train(args, FIT, VAL)
    tiny_world_model(wm_path, d=16)
    with pytest.raises(ValueError, match=r"width d = 16.*reads 64 x 32"):
        train(tiny_args(tmp_path, "normal"), FIT, VAL)


def test_adapting_only_the_future_branch_keeps_the_pretrained_weights(tmp_path):
    pre = weights(train(tiny_args(tmp_path, epochs=1, max_batches=2), FIT, VAL))
    tiny_world_model(tmp_path / "wm.safetensors")
    args = tiny_args(tmp_path, "editwm", epochs=1, max_batches=2, adapt="future")
    path = train(args, FIT, VAL)
    adapted, config = checkpoint.load(path)
    assert config["adapt"] == "future"
    moved = {k for k in adapted if k not in pre or not torch.equal(adapted[k], pre[k])}
    assert moved and all(k.startswith("future.") for k in moved), moved  # the no-future weights: bit for bit
    assert adapted["future.p_f.weight"].abs().sum() > 0
    (tmp_path / "all").mkdir()
    shutil.copy(tmp_path / "scorer" / "nofuture.safetensors", tmp_path / "all")
    everything = weights(train(dataclasses.replace(args, out=str(tmp_path / "all"), adapt="all"), FIT, VAL))
    assert not torch.equal(everything["e_tau.0.weight"], pre["e_tau.0.weight"])  # --adapt all moves them
    with pytest.raises(ValueError, match=r"--adapt future, not all: pass that, or --fresh"):
        train(dataclasses.replace(args, epochs=2, adapt="all"), FIT, VAL)
    with pytest.raises(SystemExit, match=r"--adapt future is for stage 4"):
        train_scorer.parse_args(["nofuture", "--adapt", "future"])
    with pytest.raises(SystemExit, match=r"--adapt must be one of all, future; got 'heads'"):
        train_scorer.parse_args(["normal", "--adapt", "heads"])


def test_help_exits_zero(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "{nofuture,normal,editwm}" in out and "--max-scenes" in out and "--bf16" in out
    assert "(default: checkpoints/default/scorer)" in out
