"""benchmarks.ablation on the debug preset: tiny synthetic scenes injected into agents.train.scorer and
benchmarks.open_loop, a tiny calibrated random world model, 2 seeds x 2 learning rates x 1 epoch."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from torch.utils.data import Dataset

from agents.editwm import checkpoint
from agents.train import scorer as train_scorer
from agents.editwm.planner import Planner
from agents.editwm.scorer import Scorer, ScorerConfig, score
from agents.editwm.world_model import WorldModel, WorldModelConfig, load_world_model, save_world_model
from benchmarks import ablation, open_loop
from editwm_env.metrics import COMPONENTS

D, K, N, L = 32, 6, 64, 4  # the debug preset's d and N; K candidates, L history frames
LRS = (1e-3, 3e-3)


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


class Scenes(Dataset):
    """Items with every key train_scorer and open_loop read. Labels are fixed logistic functions of the candidate's
    progress, lane change and whether it enters the blocked lane (shown in Z_t), so a scorer can learn them."""

    def __init__(self, n: int, seed: int):
        g = torch.Generator().manual_seed(seed)
        lane_code = torch.randn(3, D, generator=torch.Generator().manual_seed(1234))
        speed = 20 + 10 * torch.rand(n, 1, generator=g)
        self.ego = torch.cat([speed, torch.randn(n, 3, generator=g),
                              torch.eye(4)[torch.randint(0, 4, (n,), generator=g)]], 1)  # (n, 8)
        dv, lane = 8 * torch.randn(n, K, generator=g), torch.randint(-1, 2, (n, K), generator=g)
        t = 0.5 * torch.arange(1, 9)
        x = (speed[:, :, None] + dv[..., None] * t / 8) * t  # (n, K, 8)
        y = 3.5 * lane[..., None] * (t / 4) ** 2
        self.candidates = torch.stack([x, y, 0.1 * y / 3.5], -1)  # (n, K, 8, 3)
        self.expert = torch.stack([speed * t, torch.zeros(n, 8), torch.zeros(n, 8)], -1)  # (n, 8, 3)
        blocked = torch.randint(-1, 2, (n,), generator=g)
        z_t = 0.5 * torch.randn(n, N, D, generator=g) + lane_code[blocked + 1][:, None]
        self.z_hist = torch.stack([z_t + 0.1 * torch.randn(n, N, D, generator=g) for _ in range(L)], 1)
        self.z_hist[:, -1] = z_t
        self.z_future = z_t + 0.1 * torch.randn(n, N, D, generator=g)
        hit, lc = (lane == blocked[:, None]).float(), lane.float() ** 2
        p = (x[..., -1] - 100) / 16
        logits = torch.stack([3 - 6 * hit, 3 - 1.5 * lc, torch.full_like(p, 4.0), torch.full_like(p, 4.0),
                              2 * p, 2 - 3 * hit - p, 2 - 3 * lc, 1 - p.abs(), 0.5 - lc], -1)
        self.labels = torch.sigmoid(logits)  # (n, K, 9)
        self.epdms = score(torch.logit(self.labels))  # (n, K)

    def __len__(self):
        return len(self.ego)

    def __getitem__(self, i):
        return {"z_hist": self.z_hist[i], "z_future": self.z_future[i], "ego": self.ego[i],
                "expert_future": self.expert[i], "candidates": self.candidates[i], "labels": self.labels[i],
                "labels_raw": self.labels[i], "epdms": self.epdms[i], "expert_epdms": self.epdms[i].max(),
                "scenario": i % 3, "seed": i, "step": 0}


FIT, VAL, TEST = Scenes(48, seed=0), Scenes(16, seed=1), Scenes(24, seed=2)


def tiny_world_model(path) -> None:
    """Random, calibrated: Z^N != Z_t and Z^E != Z^N (as tests/test_train_scorer.py makes one)."""
    torch.manual_seed(0)
    model = WorldModel(WorldModelConfig(d=D, heads=2, wm_layers=1, correction_layers=1)).eval()
    for head in (model.normal.out, model.correction.P_J):
        torch.nn.init.normal_(head.weight, std=0.5)
    model.correction.set_calibration(torch.ones(model.cfg.tokens), torch.ones(model.cfg.tokens, D))
    model.alpha.fill_(1.0)
    save_world_model(path, model, {"stage": "editwm", "alpha": 1.0})


@pytest.fixture
def setup(tmp_path, monkeypatch):
    """Datasets injected, a world model, and train_scorer.main wrapped to count calls and inject failures."""
    monkeypatch.setattr(train_scorer, "open_datasets", lambda args, splits: {"fit": FIT, "val": VAL})
    monkeypatch.setattr(open_loop, "open_dataset", lambda args: TEST)
    wm = tmp_path / "wm.safetensors"
    tiny_world_model(wm)
    real_main, calls, fail = train_scorer.main, [], set()

    def counted(argv):
        a = train_scorer.parse_args(argv)
        calls.append((a.stage, a.lr, a.seed, a.fresh))
        if (a.stage, a.seed) in fail:
            raise RuntimeError(f"injected failure of {a.stage} seed {a.seed}")
        return real_main(argv)

    monkeypatch.setattr(train_scorer, "main", counted)
    argv = ["--preset", "debug", "--world-model", str(wm), "--out", str(tmp_path / "abl"), "--seeds", "0,1",
            "--lrs", ",".join(map(str, LRS)), "--epochs", "1", "--adapt-epochs", "1", "--adapt-max-scenes", "32",
            "--adapt-max-val-scenes", "12", "--bootstrap", "400", "--test-batch-size", "10", "--no-progress"]
    return {"argv": argv, "calls": calls, "fail": fail, "out": tmp_path / "abl", "wm": wm}


def _val_key(path):
    m = checkpoint.load_config(path)["metrics"]
    return m["val/selected_epdms"], -m["val/loss"]


def test_ablation_chooses_lrs_evaluates_every_seed_resumes_and_counts_failures(setup, monkeypatch):
    out, calls = setup["out"], setup["calls"]
    # 1. normal seed 1 fails: recorded, the rest still evaluated, the command exits non-zero
    setup["fail"].add(("normal", 1))
    with pytest.raises(SystemExit) as exc:
        ablation.main(setup["argv"])
    assert exc.value.code not in (0, None) and "failed" in str(exc.value.code)
    assert len(calls) == 3 * (2 + 1)  # per variant: 2 lrs with seed 0, then seed 1 at the chosen lr
    saved = json.loads((out / "ablation.json").read_text())
    [failure] = saved["failures"]
    assert (failure["phase"], failure["variant"], failure["seed"]) == ("train", "normal", 1)
    assert failure["lr"] == saved["lr_search"]["chosen"]["normal"] and "injected failure" in failure["error"]
    rep = saved["report"]
    assert rep["variants"]["normal"]["seeds"] == [0] and rep["variants"]["normal"]["seeds_missing"] == [1]
    assert rep["differences"]["editwm-normal"]["seeds"] == [0]
    assert rep["differences"]["editwm-nofuture"]["seeds"] == [0, 1]
    assert any("Normal-only: averaged over seeds [0] only" in n for n in saved["notes"])
    assert saved["complete"] is False and saved["metric_version"] and "git" in saved

    # 2. the rerun trains only what failed, evaluates only that run, and succeeds
    setup["fail"].clear()
    calls.clear()
    batches = []
    real_batch = open_loop.evaluate_batch
    monkeypatch.setattr(open_loop, "evaluate_batch", lambda *a, **k: batches.append(1) or real_batch(*a, **k))
    result = ablation.main(setup["argv"])
    assert [(c[0], c[2]) for c in calls] == [("normal", 1)]
    assert batches and result["failures"] == [] and result["complete"] is True
    per_run = result["test"]["per_run"]
    assert {v: sorted(per_run[v]) for v in per_run} == {v: ["0", "1"] for v in ablation.VARIANTS}
    assert [v for v in per_run if not per_run[v]["1"]["cached"]] == ["normal"]

    # the lr of every variant is the argmax of its validation table (selected EPDMS, ties: lower loss) ...
    table = result["lr_search"]["table"]
    for v in ablation.VARIANTS:
        paths = {lr: ablation.run_dir(out, v, lr, 0) / f"{v}.safetensors" for lr in LRS}
        want = max(LRS, key=lambda lr: _val_key(paths[lr]))
        assert result["lr_search"]["chosen"][v] == ablation.lr_name(want)
        assert [row["selected_epdms"] for row in table[v]] == [_val_key(paths[lr])[0] for lr in LRS]
    # ... and every stage-4 run adapted the NoFuture checkpoint of its own seed at NoFuture's chosen lr
    nf_lr = float(result["lr_search"]["chosen"]["nofuture"])
    for v in ("normal", "editwm"):
        for lr in LRS:
            for seed in ((0, 1) if lr == float(result["lr_search"]["chosen"][v]) else (0,)):
                d = ablation.run_dir(out, v, lr, seed)
                start = ablation.run_dir(out, "nofuture", nf_lr, seed) / "nofuture.safetensors"
                sha = train_scorer.file_fingerprint(start)
                assert train_scorer.file_fingerprint(d / "nofuture.safetensors") == sha
                assert checkpoint.load_config(d / f"{v}.safetensors")["nofuture_sha256"] == sha

    # every (variant, seed) has test results on the same scenes, equal to the planner run on its own
    rep = result["report"]
    assert rep["scenes"] == len(TEST)
    wm = load_world_model(setup["wm"])[0].eval()
    z = torch.stack([TEST[i]["z_hist"] for i in range(len(TEST))])
    ego = torch.stack([TEST[i]["ego"] for i in range(len(TEST))])
    cands = torch.stack([TEST[i]["candidates"] for i in range(len(TEST))])
    for v in ablation.VARIANTS:
        e = rep["variants"][v]
        assert e["seeds"] == [0, 1] and e["lr"] == result["lr_search"]["chosen"][v]
        for seed in (0, 1):
            d = ablation.run_dir(out, v, float(e["lr"]), seed)
            state, cfg = checkpoint.load(d / f"{v}.safetensors")
            planner = Planner(Scorer.from_state(state, ScorerConfig(**cfg["scorer"])), v,
                              None if v == "nofuture" else wm)
            scores = planner.score(z, ego, cands)["scores"]  # its own world-model call: Z^N or Z^E
            pick = scores.argmax(-1)
            cache = json.loads((d / "test_test.json").read_text())["result"]
            assert cache["scenes"] == list(range(len(TEST))) and cache["selected"] == pick.tolist()
            assert cache["predicted"] == pytest.approx(scores.max(-1).values.tolist(), abs=1e-5)
            want = TEST.epdms[torch.arange(len(TEST)), pick].double().mean().item()
            assert e["per_seed"][str(seed)]["EPDMS"] == pytest.approx(want)
            assert e["per_seed"][str(seed)]["components"]["NC"] == pytest.approx(
                TEST.labels[torch.arange(len(TEST)), pick, COMPONENTS.index("NC")].double().mean().item())
        per = [e["per_seed"][str(s)]["EPDMS"] for s in (0, 1)]
        assert e["EPDMS"] == pytest.approx(np.mean(per)) and e["std_over_seeds"] == pytest.approx(np.std(per, ddof=1))
    for key in ("editwm-normal", "editwm-nofuture"):
        d = rep["differences"][key]
        a, b = key.split("-")
        per = [rep["variants"][a]["per_seed"][str(s)]["EPDMS"] - rep["variants"][b]["per_seed"][str(s)]["EPDMS"]
               for s in (0, 1)]
        assert [d["per_seed"][s] for s in ("0", "1")] == pytest.approx(per) and d["diff"] == pytest.approx(np.mean(per))
        for name in ("ci_hierarchical", "ci_scenes_only"):
            assert d[name][0] <= d["diff"] + 1e-12 and d["diff"] <= d[name][1] + 1e-12
        assert d["includes_zero"]["hierarchical"] == (d["ci_hierarchical"][0] <= 0 <= d["ci_hierarchical"][1])
        assert "no evidence" in d["verdict"] if d["includes_zero"]["hierarchical"] else "at this budget" in d["verdict"]
    assert (out / "ablation.png").stat().st_size > 10_000

    # 3. a third run trains nothing and evaluates nothing (cached), with the same report
    calls.clear()
    batches.clear()
    again = ablation.main(setup["argv"])
    assert calls == [] and batches == [] and again["report"] == result["report"]
    assert {r["status"] for r in again["runs"]} == {"skipped"}

    # 4. --skip-train with a seed that was never trained: listed as missing, averaged without it, said so
    partial = ablation.main(setup["argv"] + ["--seeds", "0,1,2", "--skip-train"])
    assert calls == [] and partial["failures"] == [] and partial["complete"] is False
    assert [r["status"] for r in partial["runs"] if r["seed"] == 2] == ["missing"] * 3
    assert partial["report"]["variants"]["editwm"]["seeds"] == [0, 1]
    assert any("seeds [2] have no test result" in n for n in partial["notes"])

    # 5. an evaluation that raises (non-finite scores of one run) is recorded for that run only
    for v in ("normal", "editwm"):
        (ablation.run_dir(out, v, float(result["lr_search"]["chosen"][v]), 1) / "test_test.json").unlink()
    real_load = ablation._load_planner

    def broken(path, variant, wm, bf16):
        planner = real_load(path, variant, wm, bf16)
        if variant == "editwm" and path.parent.name == "seed1":
            planner.scorer.score = lambda logits: torch.full(logits.shape[:-1], float("nan"))
        return planner

    monkeypatch.setattr(ablation, "_load_planner", broken)
    with pytest.raises(SystemExit):
        ablation.main(setup["argv"])
    saved = json.loads((out / "ablation.json").read_text())
    [failure] = saved["failures"]
    assert (failure["phase"], failure["variant"], failure["seed"], failure["batch"]) == ("evaluate", "editwm", 1, 0)
    assert "non-finite" in failure["error"]
    variants = saved["report"]["variants"]
    assert variants["editwm"]["seeds"] == [0] and variants["normal"]["seeds"] == [0, 1]
    assert saved["report"]["differences"]["editwm-normal"]["seeds"] == [0]
    assert saved["test"]["per_run"]["normal"]["1"]["cached"] is False
    monkeypatch.setattr(ablation, "_load_planner", real_load)

    # resumption decisions on an existing run: same -> skip, more epochs -> resume, another lr subset -> fresh
    d = ablation.run_dir(out, "editwm", float(result["lr_search"]["chosen"]["editwm"]), 1)
    args = ablation.parse_args(setup["argv"])
    targs = train_scorer.parse_args(ablation.train_argv(args, "editwm", float(result["lr_search"]["chosen"]["editwm"]),
                                                        1, d))
    assert ablation.plan_training(targs)[0] == "skip"
    assert ablation.plan_training(dataclasses.replace(targs, epochs=2))[0] == "resume"
    action, why = ablation.plan_training(dataclasses.replace(targs, max_scenes=16))
    assert action == "fresh" and "max_scenes" in why
    tiny_world_model_changed = d.parent / "other_wm.safetensors"
    torch.manual_seed(5)
    save_world_model(tiny_world_model_changed, WorldModel(WorldModelConfig(d=D, heads=2, wm_layers=1,
                                                                           correction_layers=1)), {"stage": "editwm"})
    action, why = ablation.plan_training(dataclasses.replace(targs, world_model=str(tiny_world_model_changed)))
    assert action == "fresh" and "world_model changed" in why


def test_hierarchical_interval_widens_with_the_seed_spread():
    rng = np.random.default_rng(0)
    scenes = rng.normal(0.0, 0.2, size=300)  # a per-scene effect shared by every seed (the same test scenes)
    noise = rng.normal(0.0, 0.02, size=(3, 300))
    # seeds that differ a lot: the hierarchical interval is far wider than the scene-only one
    spread = np.array([[-0.15], [0.0], [0.15]]) + scenes + noise
    h, s = ablation.hierarchical_bootstrap(spread, 4000), ablation.scene_bootstrap(spread, 4000)
    assert h[1] - h[0] > 2 * (s[1] - s[0])
    assert h[0] <= spread.mean() <= h[1] and s[0] <= spread.mean() <= s[1]
    # seeds that agree: both intervals are the scene interval (resampling the shared scenes once, not per seed,
    # keeps the scene part at full width)
    agree = scenes + noise
    h, s = ablation.hierarchical_bootstrap(agree, 4000), ablation.scene_bootstrap(agree, 4000)
    assert 0.85 < (h[1] - h[0]) / (s[1] - s[0]) < 1.25
    # t over seeds: mean of the seed means +- t(0.975, 2) sd / sqrt(3)
    m = spread.mean(1)
    lo, hi = ablation.seed_t_interval(spread)
    assert hi - m.mean() == pytest.approx(4.303 * m.std(ddof=1) / np.sqrt(3))
    assert np.isnan(ablation.seed_t_interval(spread[:1])[0])
    # the same seed drawn with its own scenes: a single seed reduces to the scene bootstrap's distribution
    one = ablation.hierarchical_means(spread[:1], 2000, np.random.default_rng(1))
    assert one.std() == pytest.approx(spread[0].std() / np.sqrt(300), rel=0.1)


def test_lr_choice_and_bad_arguments(tmp_path):
    runs = [ablation.Run("normal", lr, 0, "", "lr_search", status="trained", val={"selected_epdms": sel, "loss": loss})
            for lr, sel, loss in ((1e-4, 0.90, 0.3), (2e-4, 0.92, 0.4), (4e-4, 0.92, 0.2), (8e-4, 0.99, 0.1))]
    runs[3].status = "failed"
    assert ablation.choose_lr(runs) == 4e-4  # highest selected EPDMS, tie -> lower loss; failed runs left out
    assert ablation.choose_lr(runs[3:]) is None
    with pytest.raises(SystemExit, match="add nofuture"):
        ablation.main(["--variants", "normal,editwm", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="distinct"):
        ablation.main(["--seeds", "0,0", "--out", str(tmp_path)])


def test_help_describes_the_design(capsys):
    with pytest.raises(SystemExit) as e:
        ablation.main(["--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps the help
    assert "hierarchical" in text and "--skip-train" in text and "(default: 0,1,2)" in text
    assert "(default: 1e-4,2e-4,4e-4)" in text and "no evidence that the world model helps" in text
