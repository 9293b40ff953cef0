"""The nine-head scorer: shapes, the score formula on known values, the zero-initialised future branch, each
candidate reading only its own future, permutation equivariance, masked BCE, learning a tiny task, determinism."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from agents.editwm.checkpoint import load, save
from agents.editwm.presets import get_preset
from agents.editwm.scorer import COMPONENTS, Scorer, ScorerConfig, score, scorer_loss
from editwm_env.metrics.epdms import INDEX, epdms

CFG = ScorerConfig(d=16, heads=2, layers=1, tokens=8)
B, K, N, D = 2, 6, CFG.tokens, CFG.d
T = torch.arange(1, 9) * 0.5  # plan times [s]


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def _inputs(seed: int = 0, b: int = B, k: int = K) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    v = 30.0 * torch.rand(b, k, 1, generator=g)  # [m/s]
    x = v * T  # (b, k, 8) [m]
    y = 4.0 * (2 * torch.rand(b, k, 1, generator=g) - 1) * (T / 4.0) ** 2  # [m]
    h = 0.1 * torch.randn(b, k, 8, generator=g)  # [rad]
    return {
        "candidates": torch.stack([x, y, h], dim=-1),  # (b, k, 8, 3)
        "z_t": torch.randn(b, N, D, generator=g),
        "ego": torch.cat([30 * torch.rand(b, 1, generator=g), torch.randn(b, 3, generator=g),
                          torch.eye(4)[torch.ones(b, dtype=torch.long)]], dim=1),  # (b, 8), command 'straight'
        "futures": torch.randn(b, k, N, D, generator=g),
    }


def _model(seed: int = 0, nonzero_pf: bool = False) -> Scorer:
    torch.manual_seed(seed)
    m = Scorer(CFG).eval()
    if nonzero_pf:
        with torch.no_grad():
            m.future.p_f.weight.normal_(std=0.5)
            m.future.p_f.bias.normal_(std=0.5)
    return m


def _no_future(m: Scorer, x: dict) -> torch.Tensor:
    return m(x["candidates"], x["z_t"], x["ego"])


def _with_future(m: Scorer, x: dict) -> torch.Tensor:
    return m(x["candidates"], x["z_t"], x["ego"], x["futures"])


# -- shapes and configuration --------------------------------------------------------------------------------------

def test_forward_shapes():
    m, x = _model(), _inputs()
    assert _no_future(m, x).shape == (B, K, 9)
    assert _with_future(m, x).shape == (B, K, 9)
    assert score(_with_future(m, x)).shape == (B, K)
    full = _inputs(k=96)  # the real pool size
    assert _with_future(m, full).shape == (B, 96, 9)


def test_config_from_preset():
    for name in ("debug", "default", "paper"):
        p = get_preset(name)
        cfg = ScorerConfig.from_preset(p)
        assert (cfg.d, cfg.heads, cfg.layers, cfg.tokens) == (p.d, p.heads, p.scorer_layers, 64)
    assert len(Scorer(ScorerConfig.from_preset(get_preset("debug"))).interact.layers) == 1


def test_input_validation():
    m, x = _model(), _inputs()
    with pytest.raises(ValueError, match=r"candidates must be \(B, K, 8, 3\)"):
        m(x["candidates"][..., :2], x["z_t"], x["ego"])
    with pytest.raises(ValueError, match="z_t must be"):
        m(x["candidates"], x["z_t"][:, :3], x["ego"])
    with pytest.raises(ValueError, match="ego must be"):
        m(x["candidates"], x["z_t"], x["ego"][:, :5])
    with pytest.raises(ValueError, match="one future per candidate"):
        m(x["candidates"], x["z_t"], x["ego"], x["futures"][:, :1])
    with pytest.raises(ValueError, match="multiple of heads"):
        ScorerConfig(d=15, heads=2)


# -- the score formula ---------------------------------------------------------------------------------------------

def _logits(**values: float) -> torch.Tensor:
    """A (9,) logit vector, +inf (sigma = 1) everywhere except the named components."""
    out = torch.full((9,), math.inf)
    for name, v in values.items():
        out[INDEX[name]] = v
    return out


def test_score_known_values():
    assert score(_logits()).item() == 1.0
    assert score(_logits(NC=-math.inf)).item() == 0.0
    assert score(_logits(TL=-math.inf)).item() == 0.0
    # TTC fails alone: the weighted mean loses 5 of 16
    assert score(_logits(TTC=-math.inf)).item() == pytest.approx(11 / 16)
    # sigma(0) = 0.5, sigma(ln 3) = 0.75
    # multipliers 1 * 1 * 0.5 * 1; weighted (5 * 0.75 (EP) + 5 * 0 (TTC) + 2 * 0.5 (LK) + 2 * 1 (HC) + 2 * 0 (EC)) / 16
    mixed = _logits(DDC=0.0, EP=math.log(3.0), TTC=-math.inf, LK=0.0, EC=-math.inf)
    assert score(mixed).item() == pytest.approx(0.5 * (3.75 + 1.0 + 2.0) / 16)
    assert score(torch.zeros(9)).item() == pytest.approx(0.5 ** 4 * 0.5)


def test_score_is_epdms_of_the_predicted_subscores():
    logits = 3 * torch.randn(4, 7, 9, generator=torch.Generator().manual_seed(1))
    s = score(logits)
    assert s.shape == (4, 7) and torch.all((s >= 0) & (s <= 1))
    np.testing.assert_allclose(s.double().numpy(), epdms(torch.sigmoid(logits).double().numpy()), rtol=1e-6)


# -- the future branch ---------------------------------------------------------------------------------------------

def test_zero_pf_scorer_with_futures_equals_scorer_without():
    m = _model()
    assert torch.count_nonzero(m.future.p_f.weight) == 0 and torch.count_nonzero(m.future.p_f.bias) == 0
    for seed in range(3):
        x = _inputs(seed)
        x["futures"] = x["futures"] * 10.0 ** seed  # any futures at all
        assert torch.equal(_with_future(m, x), _no_future(m, x))


def test_no_future_path_skips_the_future_branch():
    m, x = _model(nonzero_pf=True), _inputs()
    m.train()
    _no_future(m, x).sum().backward()
    assert all(p.grad is None for p in m.future.parameters())
    assert all(p.grad is not None for n, p in m.named_parameters() if not n.startswith("future."))


def test_gradient_reaches_zero_initialised_pf():
    """P_f = 0 must not be a dead end: adaptation has to be able to move it."""
    m, x = _model(), _inputs()
    _with_future(m, x).sum().backward()
    assert m.future.p_f.weight.grad.abs().sum() > 0


@pytest.mark.parametrize("j", [0, 3])
def test_perturbing_one_future_changes_only_that_candidates_logits(j):
    m, x = _model(nonzero_pf=True), _inputs()
    base = _with_future(m, x)
    x["futures"] = x["futures"].clone()
    x["futures"][:, j] += torch.randn(B, N, D, generator=torch.Generator().manual_seed(7))
    out = _with_future(m, x)
    others = [i for i in range(K) if i != j]
    torch.testing.assert_close(out[:, others], base[:, others], rtol=0, atol=1e-6)
    assert (out[:, j] - base[:, j]).abs().max() > 1e-3


def test_permuting_candidates_permutes_logits():
    m, x = _model(nonzero_pf=True), _inputs()
    perm = torch.randperm(K, generator=torch.Generator().manual_seed(3))
    base = _with_future(m, x)
    xp = {**x, "candidates": x["candidates"][:, perm], "futures": x["futures"][:, perm]}
    torch.testing.assert_close(_with_future(m, xp), base[:, perm], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(_no_future(m, xp), _no_future(m, x)[:, perm], rtol=1e-5, atol=1e-5)


def test_adapted_scorer_starts_as_the_pretrained_one():
    pre = _model(seed=1)
    x = _inputs()
    opt = torch.optim.Adam(pre.parameters(), 1e-2)
    labels = torch.rand(B, K, 9, generator=torch.Generator().manual_seed(2))
    for _ in range(3):  # move the pretrained weights away from their initialisation
        loss, _ = scorer_loss(_no_future(pre.train(), x), labels)
        opt.zero_grad()
        loss.backward()
        opt.step()
    pre.eval()
    state = {k: v for k, v in pre.state_dict().items() if not k.startswith("future.")}  # a stage-3 checkpoint
    adapted = Scorer.from_pretrained_no_future(state, dataclasses.asdict(CFG)).eval()
    assert torch.count_nonzero(adapted.future.p_f.weight) == 0
    assert torch.equal(_with_future(adapted, x), _no_future(pre, x))
    # a checkpoint that lacks a no-future weight is refused, with the key named
    del state["heads.NC.0.weight"]
    with pytest.raises(KeyError, match="heads.NC.0.weight"):
        Scorer(CFG).load_no_future(state)


def test_checkpoint_round_trip(tmp_path):
    m, x = _model(nonzero_pf=True), _inputs()
    path = save(tmp_path / "scorer.safetensors", m.state_dict(), {"scorer": dataclasses.asdict(m.cfg)})
    state, config = load(path)
    again = Scorer.from_state(state, config["scorer"]).eval()
    assert again.cfg == m.cfg
    assert torch.equal(_with_future(again, x), _with_future(m, x))


# -- the loss ------------------------------------------------------------------------------------------------------

def test_loss_known_values():
    logits = torch.zeros(1, 2, 9)
    labels = torch.ones(1, 2, 9)
    labels[0, 1, INDEX["NC"]] = 0.5  # a soft target: BCE(0, 0.5) = ln 2 as well
    total, parts = scorer_loss(logits, labels)
    assert total.item() == pytest.approx(math.log(2))
    assert set(parts) == set(COMPONENTS) and parts["NC"] == pytest.approx(math.log(2))
    big = torch.full((1, 1, 9), 20.0)
    total, _ = scorer_loss(big, torch.ones(1, 1, 9))
    assert total.item() == pytest.approx(math.log1p(math.exp(-20.0)), rel=1e-3)


def test_masked_entries_affect_neither_loss_nor_gradients():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(B, K, 9, generator=g, requires_grad=True)
    labels = torch.rand(B, K, 9, generator=g)
    mask = torch.rand(B, K, 9, generator=g) > 0.3
    nan_labels = labels.clone()
    nan_labels[0, 0] = math.nan  # a candidate without labels
    mask_all = mask.clone()
    mask_all[0, 0] = False
    garbage = torch.where(mask_all, labels, torch.full_like(labels, 0.123))

    ref, _ = scorer_loss(logits, garbage, mask_all)
    (g_ref,) = torch.autograd.grad(ref, logits)
    for lab, msk in ((nan_labels, mask), (torch.where(mask_all, labels, 1.0 - labels), mask_all)):
        loss, parts = scorer_loss(logits, lab, msk)
        (grad,) = torch.autograd.grad(loss, logits)
        assert loss.item() == pytest.approx(ref.item(), rel=1e-6)
        assert torch.isfinite(grad).all() and torch.equal(grad[~mask_all], torch.zeros_like(grad[~mask_all]))
        torch.testing.assert_close(grad, g_ref)
    # the mean runs over valid entries only
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logits, labels, reduction="none")
    assert ref.item() == pytest.approx(bce[mask_all].mean().item(), rel=1e-6)
    assert parts["EP"] == pytest.approx(bce[..., INDEX["EP"]][mask_all[..., INDEX["EP"]]].mean().item(), rel=1e-5)


def test_loss_with_nothing_valid():
    logits = torch.randn(1, 3, 9, requires_grad=True)
    total, parts = scorer_loss(logits, torch.full((1, 3, 9), math.nan))
    total.backward()
    assert total.item() == 0.0 and torch.equal(logits.grad, torch.zeros_like(logits))
    assert all(math.isnan(v) for v in parts.values())
    with pytest.raises(ValueError, match="bool"):
        scorer_loss(logits, torch.ones(1, 3, 9), torch.ones(1, 3, 9))
    with pytest.raises(ValueError, match=r"in \[0, 1\]"):
        scorer_loss(logits, torch.full((1, 3, 9), 2.0))
    scorer_loss(logits, torch.full((1, 3, 9), 2.0), torch.zeros(1, 3, 9, dtype=torch.bool))  # masked: ignored


# -- learning ------------------------------------------------------------------------------------------------------

def _tiny_task(n: int, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Scenes of 16 plans: 8 speeds (0, 5, .., 35 m/s, jittered +-2) x {keep lane, 3.5 m lateral move}, shuffled.
    NC = 0 iff the plan ends beyond 70 m (it would hit the car ahead); EP = final x / 140 m; LK = 0 for the
    lateral move; the rest 1. The best plan is the fastest safe one in lane: about 15 m/s, y = 0."""
    v = (torch.arange(8.0) * 5.0).repeat(2) + 4 * torch.rand(n, 16, generator=g) - 2  # (n, 16) [m/s]
    y_end = torch.tensor([0.0] * 8 + [3.5] * 8) * torch.sign(torch.rand(n, 16, generator=g) - 0.5)  # [m]
    perm = torch.argsort(torch.rand(n, 16, generator=g), dim=1)
    v, y_end = v.gather(1, perm), y_end.gather(1, perm)
    x, y = v[..., None] * T, y_end[..., None] * (T / 4.0) ** 2  # (n, 16, 8)
    h = torch.atan(torch.gradient(y, dim=-1)[0] / (torch.gradient(x, dim=-1)[0] + 1e-3))
    labels = torch.ones(n, 16, 9)
    labels[..., INDEX["NC"]] = (x[..., -1] < 70.0).float()
    labels[..., INDEX["EP"]] = (x[..., -1] / 140.0).clamp(0, 1)
    labels[..., INDEX["LK"]] = (y_end.abs() < 2.0).float()
    true_epdms = torch.as_tensor(epdms(labels.numpy()), dtype=torch.float32)  # (n, 16)
    return torch.stack([x, y, h], dim=-1), labels, true_epdms


def _train(seed: int, steps: int = 150, scenes: int = 64) -> tuple[Scorer, dict]:
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    m = Scorer(CFG)
    cand, labels, _ = _tiny_task(scenes, g)
    z, ego = torch.randn(scenes, N, D, generator=g), torch.randn(scenes, 8, generator=g)
    opt = torch.optim.Adam(m.parameters(), 3e-3)
    for _ in range(steps):
        idx = torch.randint(0, scenes, (16,), generator=g)
        loss, _ = scorer_loss(m(cand[idx], z[idx], ego[idx]), labels[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    return m.eval(), {"z": z, "ego": ego}


def test_learns_a_tiny_task_and_ranks_the_best_plan_first():
    g = torch.Generator().manual_seed(123)
    cand, labels, true_epdms = _tiny_task(64, g)  # held-out scenes
    z, ego = torch.randn(64, N, D, generator=g), torch.randn(64, 8, generator=g)
    m, _ = _train(seed=0)
    torch.manual_seed(0)  # the initialisation _train starts from
    with torch.no_grad():
        before, _ = scorer_loss(Scorer(CFG)(cand, z, ego), labels)
        logits = m(cand, z, ego)
        after, _ = scorer_loss(logits, labels)
    pick = score(logits).argmax(dim=1)
    top1 = (pick == true_epdms.argmax(dim=1)).float().mean().item()
    # EP is a soft target, so the BCE cannot reach 0 (its floor here is ~0.04)
    assert after.item() < 0.15 * before.item(), (before.item(), after.item())
    assert top1 >= 0.8, top1


def test_training_is_deterministic_given_the_seed():
    a, _ = _train(seed=5, steps=10)
    b, _ = _train(seed=5, steps=10)
    c, _ = _train(seed=6, steps=10)
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)
