"""benchmarks.open_loop on tiny checkpoints written to tmp_path and a synthetic in-memory scene dataset."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from torch.utils.data import Dataset

from agents.editwm import checkpoint
from agents.editwm.planner import Planner
from agents.editwm.scorer import Scorer, ScorerConfig
from agents.editwm.world_model import WorldModel, WorldModelConfig, load_world_model, save_world_model
from benchmarks import open_loop
from editwm_env.metrics import COMPONENTS, epdms

D, K = 16, 12


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """A checkpoint root with a world model whose Normal and correction both do something, and three scorers whose
    future branches are live (P_f non-zero), so the three planners select differently."""
    root = tmp_path_factory.mktemp("ckpt")
    torch.manual_seed(0)
    wm = WorldModel(WorldModelConfig(d=D, heads=2, wm_layers=1, correction_layers=1, preset="tiny"))
    for head in (wm.normal.out, wm.correction.P_J):
        torch.nn.init.normal_(head.weight, std=0.5)
    wm.alpha.fill_(0.7)
    save_world_model(root / "world_model" / "editwm.safetensors", wm, {"stage": "editwm", "alpha": 0.7})
    cfg = ScorerConfig(d=D, heads=2, layers=1)
    for i, variant in enumerate(("nofuture", "normal", "editwm")):
        torch.manual_seed(10 + i)
        scorer = Scorer(cfg)
        torch.nn.init.normal_(scorer.future.p_f.weight, std=0.5)
        checkpoint.save(root / "scorer" / f"{variant}.safetensors", scorer.state_dict(),
                        {"scorer": dataclasses.asdict(cfg), "variant": variant})
    return root


class Scenes(Dataset):
    """Items with the SceneDataset keys open_loop reads; components on {0, 0.5, 1} grids (ties happen)."""

    def __init__(self, root, n: int = 20, seed: int = 0, nan_scene: int | None = None):
        g = torch.Generator().manual_seed(seed)
        wm = load_world_model(root / "world_model" / "editwm.safetensors")[0].eval()
        self.n, self.items = n, []
        for i in range(n):
            raw = torch.randint(0, 3, (K, 9), generator=g).float() / 2  # (K, 9)
            raw[:, 3] = 1.0  # TL
            raw[:, 0] = torch.where(torch.rand(K, generator=g) < 0.7, 1.0, raw[:, 0])  # mostly no collision
            labels = raw.clone()
            labels[:, 1] = torch.where(torch.rand(K, generator=g) < 0.2, 1.0, raw[:, 1])  # a few filtered
            z_t = torch.randn(64, D, generator=g)
            z_hist = torch.stack([z_t + 0.1 * j * torch.randn(64, D, generator=g) for j in range(4)][::-1])
            if i == nan_scene:
                z_hist[0, 0, 0] = float("nan")
            v = 8 + 8 * torch.rand(1, generator=g)
            t = 0.5 * torch.arange(1, 9)
            expert = torch.stack([v * t, 0.1 * torch.randn(8, generator=g), torch.zeros(8)], -1)  # (8, 3)
            cands = expert[None] + torch.randn(K, 8, 3, generator=g) * torch.tensor([3.0, 1.0, 0.05])
            ego = torch.cat([v, torch.randn(3, generator=g), torch.eye(4)[1]])
            with torch.no_grad():  # the real future lies near Z^E in odd scenes, near Z^N in even ones
                z_future = wm.predict(z_hist[None], ego[None], expert[None, None], corrected=bool(i % 2))[0, 0]
            self.items.append({
                "z_hist": z_hist, "z_future": z_future + 0.05 * torch.randn(64, D, generator=g),
                "ego": ego, "expert_future": expert,
                "candidates": cands, "labels": labels, "labels_raw": raw,
                "epdms": torch.from_numpy(epdms(labels.numpy())).float(),
                "expert_epdms": torch.rand((), generator=g), "scenario": i % 3, "seed": 9000 + i // 4, "step": i % 4,
                "unused": torch.zeros(2)})

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        return self.items[i]


def run(monkeypatch, ds, root, out, *extra):
    monkeypatch.setattr(open_loop, "open_dataset", lambda args: ds)
    return open_loop.main(["--checkpoints", str(root), "--out", str(out), "--batch-size", "6", "--bootstrap", "500",
                           "--no-progress", *extra])


def test_table_matches_the_scene_rows_and_the_planners(monkeypatch, tmp_path, root):
    ds = Scenes(root, 20)
    report = run(monkeypatch, ds, root, tmp_path / "out")
    rows = json.loads((tmp_path / "out" / "scenes.json").read_text())
    saved = json.loads((tmp_path / "out" / "open_loop.json").read_text())
    assert len(rows) == 20 and saved["failures"]["failed_batches"] == 0 and saved["metric_version"]
    assert saved["git"] is not None
    assert str(root / "world_model" / "editwm.safetensors") in saved["config"]["checkpoints"]
    assert (tmp_path / "out" / "open_loop.png").stat().st_size > 10_000

    for r in rows:
        item = ds[r["index"]]
        a = r["agents"]
        assert a["oracle"]["EPDMS"] == pytest.approx(float(item["epdms"].max()))
        for agent in ("nofuture", "normal_only", "editwm"):
            assert a["oracle"]["EPDMS"] >= a[agent]["EPDMS"]
            assert a[agent]["EPDMS"] == pytest.approx(float(item["epdms"][a[agent]["index"]]))
            k = a[agent]["index"]
            assert a[agent]["components"] == pytest.approx(dict(zip(COMPONENTS, item["labels"][k].tolist())))
        assert a["oracle"]["EPDMS"] >= a["expert"]["nearest_EPDMS"]
        # the expert: its own EPDMS, the components of the nearest candidate (mean x-y distance)
        dist = np.linalg.norm(item["candidates"][:, :, :2] - item["expert_future"][None, :, :2], axis=-1).mean(1)
        assert a["expert"]["index"] == int(np.argmin(dist))
        assert a["expert"]["EPDMS"] == pytest.approx(float(item["expert_epdms"]))
        k = a["expert"]["index"]
        assert a["expert"]["components_raw"] == pytest.approx(dict(zip(COMPONENTS, item["labels_raw"][k].tolist())))
        assert a["expert"]["components"] == pytest.approx(dict(zip(COMPONENTS, item["labels"][k].tolist())))
        assert (r["scenario"], r["seed"], r["step"]) == (("highway", "merge", "two_way")[item["scenario"]],
                                                         item["seed"], item["step"])

    # every number of the JSON from the per-scene rows
    s = saved["summary"]
    assert s["scenes"] == 20
    for agent in open_loop.AGENTS:
        t = s["agents"][agent]
        assert t["EPDMS"] == pytest.approx(np.mean([r["agents"][agent]["EPDMS"] for r in rows]))
        for c in COMPONENTS:
            assert t["components"][c] == pytest.approx(np.mean([r["agents"][agent]["components"][c] for r in rows]))
        assert t["oracle_gap"] == pytest.approx(s["agents"]["oracle"]["EPDMS"] - t["EPDMS"])
        assert t["oracle_gap"] >= -1e-9 or agent == "expert"
    highway = [r for r in rows if r["scenario"] == "highway"]
    assert s["by_scenario"]["highway"]["editwm"]["EPDMS"] == pytest.approx(
        np.mean([r["agents"]["editwm"]["EPDMS"] for r in highway]))
    assert s["world_model_mse"]["editwm"] == pytest.approx(np.mean([r["mse_editwm"] for r in rows]))

    # the exploratory 2 x 3 table
    e = saved["exploratory"]
    assert sum(sum(cell["counts"].values()) for cell in e["rows"].values()) == 20
    for name, lowers in (("lowers_mse", True), ("rest", False)):
        group = [r for r in rows if (r["mse_editwm"] < r["mse_normal"]) == lowers]
        cell = e["rows"][name]
        assert cell["scenes"] == len(group)
        for o in open_loop.OUTCOMES:
            d = [r["agents"]["editwm"]["EPDMS"] - r["agents"]["normal_only"]["EPDMS"] for r in group]
            want = {"better": sum(x > 1e-6 for x in d), "tie": sum(abs(x) <= 1e-6 for x in d),
                    "worse": sum(x < -1e-6 for x in d)}[o]
            assert cell["counts"][o] == want
            if group:
                share = cell["shares"][o]
                assert share["share"] == pytest.approx(want / len(group))
                assert share["ci_low"] <= share["share"] <= share["ci_high"]
    assert 0 < e["rows"]["lowers_mse"]["scenes"] < 20, "the synthetic setup should put scenes in both rows"
    assert report["exploratory"] == e

    # the shared world-model pass gives what each planner computes on its own
    z = torch.stack([ds[i]["z_hist"] for i in range(20)])
    ego, cands = torch.stack([ds[i]["ego"] for i in range(20)]), torch.stack([ds[i]["candidates"] for i in range(20)])
    for agent, variant in open_loop.PLANNERS.items():
        alone = Planner.load(root, variant).score(z, ego, cands)["scores"]
        picked = [rows[i]["agents"][agent] for i in range(20)]
        assert [p["index"] for p in picked] == alone.argmax(-1).tolist()
        assert [p["predicted"] for p in picked] == pytest.approx(alone.max(-1).values.tolist(), abs=1e-5)
    assert len({tuple(r["agents"][a]["index"] for r in rows) for a in open_loop.PLANNERS}) == 3  # they differ
    # ... and the expert-trajectory errors equal a separate K = 1 prediction
    wm = load_world_model(root / "world_model" / "editwm.safetensors")[0].eval()
    expert = torch.stack([ds[i]["expert_future"] for i in range(20)])
    z_future = torch.stack([ds[i]["z_future"] for i in range(20)])
    with torch.no_grad():
        for key, corrected in (("mse_normal", False), ("mse_editwm", True)):
            pred = wm.predict(z, ego, expert[:, None], corrected=corrected)[:, 0]  # (20, N, d)
            mse = (pred - z_future).pow(2).mean((-1, -2))
            assert [r[key] for r in rows] == pytest.approx(mse.tolist(), rel=1e-4)


def test_failed_batches_are_counted_and_fail_the_run(monkeypatch, tmp_path, root):
    real = open_loop.evaluate_batch
    calls = []

    def flaky(planners, wm, batch, bf16=False):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("simulated crash")
        return real(planners, wm, batch, bf16)

    monkeypatch.setattr(open_loop, "evaluate_batch", flaky)
    with pytest.raises(SystemExit, match="1 of 4 batches failed") as exc:
        run(monkeypatch, Scenes(root, 20), root, tmp_path / "a")
    assert exc.value.code not in (0, None)  # a message: exit status 1
    saved = json.loads((tmp_path / "a" / "open_loop.json").read_text())
    f = saved["failures"]
    assert (f["batches"], f["failed_batches"], f["failed_scenes"]) == (4, 1, 6)
    assert f["errors"][0]["batch"] == 1 and "simulated crash" in f["errors"][0]["error"]
    assert saved["summary"]["scenes"] == 14 == len(json.loads((tmp_path / "a" / "scenes.json").read_text()))

    # a non-finite input yields non-finite scores: its batch is counted too; a tolerant rate lets the run pass
    monkeypatch.setattr(open_loop, "evaluate_batch", real)
    report = run(monkeypatch, Scenes(root, 20, nan_scene=13), root, tmp_path / "b", "--max-failure-rate", "0.5")
    f = report["failures"]
    assert f["failed_batches"] == 1 and f["errors"][0]["batch"] == 2 and "non-finite" in f["errors"][0]["error"]
    assert report["summary"]["scenes"] == 14


def test_max_scenes_bf16_and_help(monkeypatch, tmp_path, root):
    report = run(monkeypatch, Scenes(root, 20), root, tmp_path / "c", "--max-scenes", "7", "--bf16")
    rows = json.loads((tmp_path / "c" / "scenes.json").read_text())
    assert report["summary"]["scenes"] == 7 and [r["index"] for r in rows] == sorted(r["index"] for r in rows)
    assert len({r["index"] for r in rows}) == 7
    with pytest.raises(SystemExit, match="not found"):
        open_loop.main(["--checkpoints", str(tmp_path / "nothing"), "--out", str(tmp_path / "d")])
    out = subprocess.run([sys.executable, "-m", "benchmarks.open_loop", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "--max-failure-rate" in out.stdout and "--max-scenes" in out.stdout


def test_hard_split_is_where_nofuture_falls_short_of_the_oracle(monkeypatch, tmp_path, root, capsys):
    ds = Scenes(root, 20)
    report = run(monkeypatch, ds, root, tmp_path / "out", "--hard-margin", "0.2")
    rows = json.loads((tmp_path / "out" / "scenes.json").read_text())
    gaps = {r["index"]: float(ds[r["index"]]["epdms"].max() - ds[r["index"]]["epdms"][r["agents"]["nofuture"]["index"]])
            for r in rows}
    want = [i for i in sorted(gaps) if gaps[i] >= 0.2]
    assert 0 < len(want) < 20, "the synthetic scenes should hold both easy and hard ones"
    assert report["hard_split"]["indices"] == want and report["hard_split"]["margin"] == 0.2
    hard = report["summary_hard"]
    assert hard["scenes"] == len(want)
    for agent in open_loop.AGENTS:  # Table 2 again, from the hard scenes' rows alone
        assert hard["agents"][agent]["EPDMS"] == pytest.approx(
            np.mean([r["agents"][agent]["EPDMS"] for r in rows if r["index"] in want]))
    assert hard["agents"]["nofuture"]["oracle_gap"] >= 0.2
    out = capsys.readouterr().out
    assert f"Hard split: {len(want)} of 20 scenes" in out and "NoFuture-to-oracle gap per scenario" in out
    for name, t in report["summary"]["by_scenario"].items():  # the per-scenario gap line
        n_hard = sum(1 for r in rows if r["scenario"] == name and r["index"] in want)
        assert f"{t['nofuture']['oracle_gap']:7.4f} {100 * n_hard / t['nofuture']['scenes']:5.1f}%" in out

    with pytest.raises(SystemExit, match="--hard-margin must be"):
        run(monkeypatch, ds, root, tmp_path / "bad", "--hard-margin", "0")
    assert not (tmp_path / "bad").exists()  # refused before any work


def test_paired_differences_and_re_deriving_from_the_scenes(monkeypatch, tmp_path, root, capsys):
    ds = Scenes(root, 20)
    out = tmp_path / "out"
    report = run(monkeypatch, ds, root, out, "--hard-margin", "0.2")
    rows = json.loads((out / "scenes.json").read_text())
    pairs = report["paired"]["cells"]
    assert set(pairs) == {"all", "hard", *report["summary"]["by_scenario"]}
    for cell, rs in (("all", rows), ("hard", [r for r in rows if r["index"] in report["hard_split"]["indices"]])):
        d = [r["agents"]["editwm"]["EPDMS"] - r["agents"]["nofuture"]["EPDMS"] for r in rs]
        p = pairs[cell]["pairs"]["editwm-nofuture"]
        assert pairs[cell]["scenes"] == len(rs) and p["difference"] == pytest.approx(np.mean(d))
        assert p["ci_low"] <= p["difference"] <= p["ci_high"]
        assert pairs[cell]["episodes"] == len({(r["scenario"], r["seed"]) for r in rs})
    assert "Paired EPDMS differences" in capsys.readouterr().out

    # --from-scenes: nothing is evaluated; another margin re-derives the tables, the run's provenance stays
    monkeypatch.setattr(open_loop, "evaluate_batch", lambda *a, **k: pytest.fail("--from-scenes evaluated a batch"))
    again = open_loop.main(["--out", str(out), "--from-scenes", "--hard-margin", "0.1", "--bootstrap", "500"])
    assert again["git"] == report["git"] and again["config"] == report["config"]
    assert again["rederived"]["hard_margin"] == 0.1 and again["hard_split"]["margin"] == 0.1
    assert set(again["hard_split"]["indices"]) >= set(report["hard_split"]["indices"])
    assert again["summary"] == report["summary"]
    assert json.loads((out / "open_loop.json").read_text())["hard_split"]["margin"] == 0.1
    with pytest.raises(SystemExit, match="scenes.json and .*open_loop.json do not exist"):
        open_loop.main(["--out", str(tmp_path / "empty"), "--from-scenes"])


def test_keep_lane_row_and_a_hard_split_chosen_by_it(monkeypatch, tmp_path, root):
    from agents.baselines import KEEP_LANE_SAME_SPEED

    ds = Scenes(root, 20)
    report = run(monkeypatch, ds, root, tmp_path / "out", "--hard-by", "keep_lane", "--hard-margin", "0.2")
    rows = json.loads((tmp_path / "out" / "scenes.json").read_text())
    k = KEEP_LANE_SAME_SPEED
    for r in rows:  # the fixed keep-lane, same-speed candidate, whatever the scene
        assert r["agents"]["keep_lane"]["index"] == k
        assert r["agents"]["keep_lane"]["EPDMS"] == pytest.approx(float(ds[r["index"]]["epdms"][k]))
    want = [r["index"] for r in rows if float(ds[r["index"]]["epdms"].max() - ds[r["index"]]["epdms"][k]) >= 0.2]
    assert 0 < len(want) < 20 and report["hard_split"]["indices"] == want
    assert report["hard_split"]["by"] == "keep_lane" and "keep_lane EPDMS" in report["hard_split"]["rule"]
    with pytest.raises(SystemExit, match="--hard-by must be one of nofuture, keep_lane"):
        run(monkeypatch, ds, root, tmp_path / "bad", "--hard-by", "expert")
