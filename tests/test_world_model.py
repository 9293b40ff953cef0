"""World model (agents/editwm/world_model.py) and its training stages, on tiny sizes and a synthetic scene dataset.

The synthetic task: Z^+ = Z_t + s_n * tanh(W [tau; e]) -- the future is the current frame moved by a learnable
function of the trajectory (and ego state), so a Normal predictor that reads the trajectory beats copy-current-frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch.utils.data import Dataset

from agents.train.world_model import Args, evaluate_normal, main, train_normal
from agents.editwm.blocks import attention_bf16
from agents.editwm.world_model import (WorldModel, WorldModelConfig, calibrate, Calibrator, editwm_loss, feature_loss,
                                gate_target, load_world_model, save_world_model)

TINY = WorldModelConfig(d=16, heads=2, wm_layers=1, correction_layers=1, preset="tiny")


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def synthetic_law(d: int = 32) -> tuple[torch.Tensor, torch.Tensor]:
    """W (32, d) and s (64,) of the synthetic law, the same in every split and dataset."""
    law = torch.Generator().manual_seed(1234)
    return torch.randn(8 * 3 + 8, d, generator=law) / 3, 0.5 + torch.rand(64, generator=law)


def synthetic_egos(n: int, g: torch.Generator) -> torch.Tensor:
    """(n, 8) ego states: speed, three kinematic values, a one-hot driving command."""
    return torch.cat([10 + 5 * torch.rand(n, 1, generator=g), torch.randn(n, 3, generator=g),
                      torch.eye(4)[torch.randint(0, 4, (n,), generator=g)]], 1)


def law_features(traj: torch.Tensor, ego: torch.Tensor) -> torch.Tensor:
    """The law's input [plan; ego], (..., 32), for plans (..., 8, 3) and egos (..., 8)."""
    return torch.cat([traj.flatten(-2) / torch.tensor([20.0, 1.0, 1.0]).repeat(8), ego / 5], -1)


def synthetic_history(z_t: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    """(n, 4, 64, d) history tokens ending at z_t (n, 64, d)."""
    z_hist = torch.stack([z_t + 0.1 * (i - 3) * torch.randn(*z_t.shape, generator=g) for i in range(4)], 1)
    z_hist[:, -1] = z_t
    return z_hist


class SyntheticScenes(Dataset):
    """Items with the SceneDataset keys the world model reads (d = 32, the debug preset's width)."""

    def __init__(self, n: int, seed: int, d: int = 32, K: int = 3):
        g = torch.Generator().manual_seed(seed)
        W, s = synthetic_law(d)
        self.ego = synthetic_egos(n, g)  # (n, 8)
        t = 0.5 * torch.arange(1, 9)  # (8,) [s]
        v, lat = self.ego[:, :1] * (1 + 0.3 * torch.randn(n, 1, generator=g)), torch.randn(n, 1, generator=g)
        self.traj = torch.stack([v * t, lat * t ** 2 / 8, lat * t / 8], -1)  # (n, 8, 3)
        z_t = torch.randn(n, 64, d, generator=g)
        self.z_hist = synthetic_history(z_t, g)
        self.z_future = z_t + s[:, None] * torch.tanh(law_features(self.traj, self.ego) @ W)[:, None]  # (n, 64, d)
        self.candidates = self.traj[:, None] + torch.randn(n, K, 8, 3, generator=g)

    def __len__(self):
        return len(self.ego)

    def __getitem__(self, i):
        return {"z_hist": self.z_hist[i], "z_future": self.z_future[i], "ego": self.ego[i],
                "expert_future": self.traj[i], "candidates": self.candidates[i], "seed": i}


def inputs(cfg: WorldModelConfig, B=2, K=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(B, cfg.history, cfg.tokens, cfg.d, generator=g), torch.randn(B, 8, generator=g),
            torch.randn(B, K, cfg.horizon, 3, generator=g))


def randomised(cfg: WorldModelConfig = TINY, seed: int = 0) -> WorldModel:
    """A model whose zero-initialised heads (P, P_J) are random, so Normal and the correction do something."""
    torch.manual_seed(seed)
    model = WorldModel(cfg).eval()
    for head in (model.normal.out, model.correction.P_J):
        torch.nn.init.normal_(head.weight, std=0.5)
    return model


def tiny_args(tmp_path, **kw) -> Args:
    return Args(**{"preset": "debug", "out": str(tmp_path), "epochs": 3, "batch_size": 16, "lr": 1e-3, **kw})


# ------------------------------------------------------------------------------------------------ model
def test_shapes_and_untrained_identities():
    model = WorldModel(TINY).eval()
    z_hist, ego, traj = inputs(TINY)
    z_N, s_M = model.normal.rollout(z_hist, ego, traj)
    assert z_N.shape == s_M.shape == (2, 5, 64, 16)
    assert torch.equal(z_N, z_hist[:, -1:].expand_as(z_N))  # P zero-initialised: Z^N = Z_t
    z_E, g, dZ = model.correction.correct(z_hist, ego, traj, z_N, s_M, 1.0)
    assert z_E.shape == dZ.shape == (2, 5, 64, 16) and g.shape == (2, 5, 64)
    assert ((g > 0) & (g < 1)).all()
    assert torch.equal(z_E, z_N)  # P_J zero-initialised: dZ = 0
    assert model.predict(z_hist, ego, traj).shape == (2, 5, 64, 16)


def test_narrow_model_width_predicts_full_width_tokens():
    """width < d: the Transformers run narrower, the tokens in and out stay d wide, and the identities hold."""
    cfg = dataclasses.replace(TINY, width=8)
    model = WorldModel(cfg).eval()
    z_hist, ego, traj = inputs(cfg)
    z_N, s_M = model.normal.rollout(z_hist, ego, traj)
    assert z_N.shape == (2, 5, 64, 16) and s_M.shape == (2, 5, 64, 8)
    assert torch.equal(z_N, z_hist[:, -1:].expand_as(z_N))
    torch.manual_seed(3)
    for p in model.parameters():
        p.data.normal_(0, 0.1)
    with torch.no_grad():
        z_N = model.predict(z_hist, ego, traj, corrected=False)
        z_E = model.predict(z_hist, ego, traj, alpha=1.0)
        assert z_E.shape == (2, 5, 64, 16) and not torch.equal(z_E, z_N)
        assert torch.equal(model.predict(z_hist, ego, traj, alpha=0.0), z_N)
    assert sum(p.numel() for p in model.parameters()) < sum(p.numel() for p in WorldModel(TINY).parameters())


def test_input_errors_say_what_was_expected():
    model = WorldModel(TINY)
    z_hist, ego, traj = inputs(TINY)
    with pytest.raises(ValueError, match=r"traj must be \(2, K, 8, 3\)"):
        model.predict(z_hist, ego, traj[:, 0])
    with pytest.raises(ValueError, match="z_hist must be"):
        model.predict(z_hist[:, 1:], ego, traj)


def test_batched_candidates_equal_per_candidate_loop():
    model = randomised()
    z_hist, ego, traj = inputs(TINY, B=2, K=6)
    with torch.no_grad():
        batched = model.predict(z_hist, ego, traj)  # (2, 6, N, d)
        looped = torch.stack([torch.cat([model.predict(z_hist[b:b + 1], ego[b:b + 1], traj[b:b + 1, k:k + 1])
                                         for k in range(6)], 1)[0] for b in range(2)])
    assert not torch.allclose(batched, z_hist[:, -1:].expand_as(batched), atol=1e-3)  # the check means something
    torch.testing.assert_close(batched, looped, atol=1e-5, rtol=1e-5)
    assert not torch.allclose(batched[:, 0], batched[:, 1], atol=1e-4)  # candidates differ


def test_bf16_attention_is_sdpa_to_bf16_rounding_and_float32_keeps_sdpa():
    """The explicit-matmul attention of the bf16 path against float32 SDPA on the same (rounded) unit-scale inputs
    (the scale of layer-normed tokens): a relative squared error within a bf16 rounding or two of the logits and
    weights, (2^-7)^2 (bf16 keeps 8 mantissa bits), as SDPA's own bf16 kernel; float32 models still call SDPA
    itself, bit for bit."""
    g = torch.Generator().manual_seed(5)
    q, k, v = (torch.randn(12, 4, 65, 16, generator=g) for _ in range(3))
    qb, kb, vb = (x.to(torch.bfloat16) for x in (q, k, v))
    want = torch.nn.functional.scaled_dot_product_attention(qb.float(), kb.float(), vb.float())
    got = attention_bf16(qb, kb, vb)
    assert got.dtype == torch.bfloat16
    for out in (got, torch.nn.functional.scaled_dot_product_attention(qb, kb, vb)):
        rel = (((out.float() - want) ** 2).mean() / (want ** 2).mean()).item()
        assert 0 < rel < (2 ** -7) ** 2
    model = WorldModel(TINY).eval()
    z, ego, traj = torch.randn(1, 4, TINY.tokens, 16), torch.randn(1, 8), torch.randn(1, 3, 8, 3)
    with torch.no_grad():
        a = model.predict(z, ego, traj)
        calls = []
        orig = torch.nn.functional.scaled_dot_product_attention
        try:
            torch.nn.functional.scaled_dot_product_attention = lambda *x, **kw: calls.append(1) or orig(*x, **kw)
            b = model.predict(z, ego, traj)
        finally:
            torch.nn.functional.scaled_dot_product_attention = orig
    assert calls and torch.equal(a, b)


def test_zero_gate_and_zero_alpha_give_exactly_normal():
    model = randomised()
    z_hist, ego, traj = inputs(TINY)
    with torch.no_grad():
        z_N = model.predict(z_hist, ego, traj, corrected=False)
        assert not torch.equal(model.predict(z_hist, ego, traj, alpha=1.0), z_N)  # the correction is active
        assert torch.equal(model.predict(z_hist, ego, traj, alpha=0.0), z_N)
        model.correction.P_g.bias.fill_(-float("inf"))  # sigmoid(-inf) = 0: a vanished gate
        assert torch.equal(model.predict(z_hist, ego, traj, alpha=1.0), z_N)


def test_jump_never_exceeds_its_bound():
    model = randomised()
    torch.nn.init.normal_(model.correction.P_J.weight, std=50.0)  # saturate tanh
    bound = 0.1 + torch.rand(TINY.tokens, TINY.d)
    model.correction.set_calibration(torch.ones(TINY.tokens), bound)
    z_hist, ego, traj = inputs(TINY)
    with torch.no_grad():
        z_N, s_M = model.normal.rollout(z_hist, ego, traj)
        z_E, g, dZ = model.correction.correct(z_hist, ego, traj, z_N, s_M, 1.0)
    assert (dZ.abs() <= bound).all()
    assert (dZ.abs() > 0.99 * bound).float().mean() > 0.5  # saturated: the bound is reached, not just respected
    assert ((z_E - z_N).abs() <= bound).all()


def test_calibration_known_answer():
    S, N, d = 11, 64, 16
    sign = torch.where(torch.rand(S, N, d) < 0.5, -1.0, 1.0)
    s = torch.randperm(S).double()[:, None] + 1  # scene s has energy (s + 1) (n + 1) on every token
    n = torch.arange(N).double()[None] + 1
    R = ((s * n).sqrt()[..., None] * sign).float()  # (S, N, d): rho = (s + 1)(n + 1)
    kappa, B_Delta = calibrate(R)
    # 80th percentile of 1..11 (linear interpolation) is 9; mean of 1..11 is 6
    torch.testing.assert_close(kappa, (9 * n[0]).float())
    torch.testing.assert_close(B_Delta, (4 * (6 * n[0]).sqrt())[:, None].expand(N, d).float())
    # streaming in chunks gives the same; random residuals match numpy's percentile
    cal = Calibrator()
    R = torch.randn(37, N, d) * torch.rand(N, d)
    for chunk in R.split(10):
        cal.update(chunk)
    k2, b2 = cal.result()
    k1, b1 = calibrate(R)
    torch.testing.assert_close(k2, k1)
    torch.testing.assert_close(b2, b1)
    np.testing.assert_allclose(k1.numpy(), np.percentile(R.double().pow(2).mean(-1).numpy(), 80, axis=0), rtol=1e-5)
    np.testing.assert_allclose(b1.numpy(), 4 * np.sqrt((R.double() ** 2).mean(0).numpy()), rtol=1e-5)


def test_gate_target_and_losses():
    z, target = torch.zeros(3, 64, 16), torch.full((3, 64, 16), 2.0)  # rho = 4 everywhere
    torch.testing.assert_close(gate_target(z, target, torch.full((64,), 4.0)), torch.full((3, 64), 0.5))
    assert feature_loss(target, target).item() == pytest.approx(0.0, abs=1e-6)
    assert feature_loss(-target, target).item() == pytest.approx(16.0 + 0.1 * 2.0)  # MSE 16, cosine distance 2
    with pytest.raises(AssertionError, match="pred and target"):
        feature_loss(z, target[0])


def test_feature_loss_sends_no_gradient_into_the_gate_head():
    model = randomised()
    z_hist, ego, traj = inputs(TINY)
    target = torch.randn(2, 5, 64, 16)
    head = model.correction.P_g

    def grads(**weights):
        model.zero_grad(set_to_none=True)
        with torch.no_grad():
            z_N, s_M = model.normal.rollout(z_hist, ego, traj)
        _, g, dZ = model.correction.correct(z_hist, ego, traj, z_N, s_M, 1.0)
        editwm_loss(z_N, g, dZ, target, model.kappa, **weights)[0].backward()
        return head.weight.grad, model.correction.P_J.weight.grad

    gate, jump = grads(bce_weight=0.0, gate_weight=0.0)  # the feature term alone
    assert (gate is None or not gate.abs().any()) and jump.abs().sum() > 0
    gate, _ = grads()  # with the gate terms
    assert gate.abs().sum() > 0
    gate, jump = grads(bce_weight=1.0, gate_weight=0.0)
    assert gate.abs().sum() > 0


def test_checkpoint_round_trip(tmp_path):
    model = randomised()
    model.correction.set_calibration(torch.rand(64), torch.rand(64, 16))
    model.alpha.fill_(0.3)
    save_world_model(tmp_path / "wm.safetensors", model, {"stage": "editwm"})
    loaded, config, extra = load_world_model(tmp_path / "wm.safetensors")
    assert config["stage"] == "editwm" and WorldModelConfig.from_dict(config["model"]) == TINY and not extra
    for k, v in model.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k]), k
    z_hist, ego, traj = inputs(TINY)
    with torch.no_grad():
        assert torch.equal(model.predict(z_hist, ego, traj), loaded.eval().predict(z_hist, ego, traj))


def test_presets():
    assert (WorldModelConfig.from_preset("default").d, WorldModelConfig.from_preset("paper").d) == (128, 256)
    assert WorldModelConfig.from_preset("paper").tokens == 64


# ------------------------------------------------------------------------------------------------ training
def test_normal_training_lowers_the_loss(tmp_path):
    fit, val = SyntheticScenes(128, seed=0), SyntheticScenes(32, seed=1)
    args = tiny_args(tmp_path, epochs=2)
    copy_loss = evaluate_normal(WorldModel(WorldModelConfig.from_preset("debug")), val, args)["val/loss"]
    _, config, _ = load_world_model(train_normal(args, fit, val))
    assert config["metrics"]["val/loss"] < 0.7 * copy_loss, (config["metrics"], copy_loss)


def test_training_is_deterministic_and_resumes_exactly(tmp_path):
    fit, val = SyntheticScenes(64, seed=0), SyntheticScenes(16, seed=1)
    args = tiny_args(tmp_path / "a", epochs=2, max_batches=2)
    train_normal(args, fit, val)
    train_normal(dataclasses.replace(args, out=str(tmp_path / "b")), fit, val)  # same seed
    train_normal(dataclasses.replace(args, out=str(tmp_path / "c"), epochs=1), fit, val)  # interrupted ...
    train_normal(dataclasses.replace(args, out=str(tmp_path / "c")), fit, val)  # ... and resumed
    a, _, _ = load_world_model(tmp_path / "a" / "normal_last.safetensors")
    for run in "bc":
        b, cb, _ = load_world_model(tmp_path / run / "normal_last.safetensors")
        assert cb["epoch"] == 2 and len(cb["history"]["val/loss"]) == 2
        for k, v in a.state_dict().items():
            assert torch.equal(v, b.state_dict()[k]), (run, k)
    other, _, _ = load_world_model(train_normal(dataclasses.replace(args, out=str(tmp_path / "d"), seed=1),
                                                fit, val))
    assert not torch.equal(other.normal.out.weight, a.normal.out.weight)  # the seed matters


def test_stages_end_to_end(tmp_path, monkeypatch):
    from agents.train import world_model as train_world_model
    from agents.train import wm_eval

    fit, val = SyntheticScenes(96, seed=0), SyntheticScenes(40, seed=1)
    monkeypatch.setattr(train_world_model, "open_datasets", lambda args, splits: {"fit": fit, "val": val})
    common = ["--preset", "debug", "--out", str(tmp_path), "--batch-size", "16", "--lr", "1e-3", "--max-batches", "4"]
    main(["normal", "--epochs", "2", *common])
    main(["calibrate", *common])
    calibrated, _, _ = load_world_model(tmp_path / "calibrated.safetensors")
    assert bool(calibrated.correction.calibrated) and (calibrated.B_Delta > 0).all()
    path = main(["editwm", "--epochs", "2", *common])
    model, config, _ = load_world_model(path)
    assert config["stage"] == "editwm" and config["alpha"] in [round(0.1 * i, 1) for i in range(11)]
    assert model.alpha.item() == pytest.approx(config["alpha"])
    assert min(config["alpha_sweep"].values()) == config["alpha_sweep"][f"{config['alpha']:.1f}"]
    for name in ("normal_loss.png", "editwm_loss.png", "editwm_alpha.png"):
        assert (tmp_path / name).stat().st_size > 0
    # normal weights untouched by the editwm stage
    for k, v in calibrated.normal.state_dict().items():
        assert torch.equal(v, model.normal.state_dict()[k]), k
    saved = model.alpha.item()
    sweep = sorted({0.0, 0.25, saved})
    eargs = wm_eval.Args(out=str(tmp_path / "eval"), batch_size=40, bf16=True, alphas=",".join(map(str, sweep)))
    results = wm_eval.evaluate(model, {"val": val}, eargs)
    s = results["val"]
    # the alpha sweep: at the saved alpha exactly the EditWM row, at 0 exactly Normal (no scene strictly better)
    rows = {r["alpha"]: r for r in s["alpha_sweep"]}
    assert sorted(rows) == sweep
    assert rows[saved]["mse_ratio"] == s["mse_ratio"] and rows[saved]["improved_share"] == s["improved_share"]
    assert rows[0.0]["mse_ratio"] == 1.0 and rows[0.0]["improved_share"] == 0.0
    assert (tmp_path / "eval" / "alpha_tradeoff_val.png").stat().st_size > 0
    assert s["scenes"] == 40 and len(s["quintiles"]) == 5 and sum(q["scenes"] for q in s["quintiles"]) == 40
    assert s["normal"]["mse"] < s["copy"]["mse"]
    assert 0 <= s["improved_share"] <= 1 and abs(s["normal_bf16"]["relative_change"]) < 0.05
    assert (tmp_path / "eval" / "figure3_val.png").stat().st_size > 0
    wm_eval.print_tables(results, ["val"])
    # the share rule: the alpha with the most improved validation scenes within the MSE target, from the same sweep
    from agents.train.wm_eval import choose_alpha

    assert config["alpha_rule"] == "mse" and set(config["alpha_improved"]) == set(config["alpha_sweep"])
    share_path = main(["editwm", "--epochs", "2", "--alpha-rule", "share", *common])
    _, share_cfg, _ = load_world_model(share_path)
    rows = [{"alpha": float(a), "mse_ratio": v / share_cfg["alpha_mse_normal"],
             "improved_share": share_cfg["alpha_improved"][a]} for a, v in share_cfg["alpha_sweep"].items()]
    want = choose_alpha(rows)
    assert share_cfg["alpha_rule"] == "share"
    assert share_cfg["alpha"] == (want["alpha"] if want else config["alpha"])
    # a retrained Normal makes the calibration stale: the editwm stage refuses it
    main(["normal", "--epochs", "3", *common])
    with pytest.raises(ValueError, match="rerun the calibrate stage"):
        main(["editwm", "--epochs", "2", *common])


def test_speed_benchmark_smoke(capsys):
    from benchmarks import world_model_speed

    rows = world_model_speed.main(["--presets", "debug", "--candidates", "8", "--repeats", "1", "--warmup", "0",
                                    "--matmul-size", "64"])
    assert [(r["call"], r["dtype"]) for r in rows] == [("normal", "fp32"), ("normal", "bf16"), ("editwm", "fp32"),
                                                       ("editwm", "bf16")]
    assert rows[2]["gflop"] > rows[0]["gflop"] > 0 and all(r["ms"] > 0 for r in rows)
    out = capsys.readouterr().out  # the verdicts depend on the machine; the table must carry one per row
    assert "status" in out and out.count("PASS") + out.count("MISS") == 4
    # the bf16 attention against SDPA, timed alternately on the editwm call, and the flag restored afterwards
    side = rows[3]["bf16_attention"]
    assert side["explicit_ms"] > 0 and side["sdpa_ms"] > 0 and "self-attention explicit vs SDPA" in out
    from agents.editwm import blocks
    assert blocks.EXPLICIT_BF16_ATTENTION is True


def test_the_alpha_rule_takes_the_most_improved_scenes_within_the_mse_target():
    from agents.train.wm_eval import TARGETS, choose_alpha

    goal = TARGETS["mse_ratio"]
    rows = [{"alpha": 0.2, "mse_ratio": goal + 0.01, "improved_share": 0.9},  # most improved, but misses the MSE
            {"alpha": 0.5, "mse_ratio": goal - 0.001, "improved_share": 0.8},
            {"alpha": 0.7, "mse_ratio": goal - 0.02, "improved_share": 0.8},  # a tie on the share: lower MSE wins
            {"alpha": 1.0, "mse_ratio": goal - 0.03, "improved_share": 0.7}]
    assert choose_alpha(rows)["alpha"] == 0.7
    assert choose_alpha(rows[:1]) is None
    # chosen on one split, reported on the others (the counterfactual futures too)
    from agents.train.wm_eval import alpha_choice

    later = [dict(r, mse_ratio=r["mse_ratio"] - 0.01, meets_both=True) for r in rows]
    got = alpha_choice({"val": {"alpha_sweep": rows}, "test": {"alpha_sweep": later},
                        "test_counterfactual": {"alpha_sweep": [dict(r, meets_both=False) for r in rows]}}, "val",
                       ["test", "test_counterfactual"])
    assert got["alpha"] == 0.7 and got["evaluated"]["test"]["mse_ratio"] == rows[2]["mse_ratio"] - 0.01
    assert set(got["evaluated"]) == {"test", "test_counterfactual"}
    assert alpha_choice({"val": {"alpha_sweep": rows[:1]}}, "val", ["test"])["alpha"] is None
    # the editwm stage's rule picks from its sweep the same way
    from agents.train.world_model import pick_alpha

    stats = {"mse": {0.0: 1.0, 0.5: 0.94, 1.0: 0.90}, "improved": {0.0: 0.0, 0.5: 0.85, 1.0: 0.80}, "mse_normal": 1.0}
    assert pick_alpha(stats, "mse") == 1.0 and pick_alpha(stats, "share") == 0.5
    far = {**stats, "mse": {0.0: 1.0, 0.5: 0.99, 1.0: 0.98}}  # none meets the MSE target: the lowest MSE
    assert pick_alpha(far, "share") == 1.0
    with pytest.raises(ValueError, match="alpha-rule"):
        pick_alpha(stats, "median")
