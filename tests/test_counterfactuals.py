"""Counterfactual futures: which candidates get one, the env's views 4 s ahead of a plan, their place in the
collection, the feature cache and the datasets, and a world model that learns from them."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from safetensors import safe_open
from torch.utils.data import Dataset
from test_data import TINY_ARGS, TINY_CONFIG, _shard_arrays, tiny_collection
from test_world_model import law_features, synthetic_egos, synthetic_history, synthetic_law, tiny_args

import editwm_env  # noqa: F401  (registers the ids)
from agents.data.collect import main as collect
from agents.data.counterfactuals import EP, NC, TTC, choose_counterfactuals
from agents.data.dataset import SceneDataset, read_manifest, stored_counterfactuals
from agents.editwm.encoder import FrozenEncoder, SlotEncoder, encoder_config
from agents.editwm.presets import get_preset
from agents.editwm.world_model import load_world_model
from agents.train.encoder import cache_features
from agents.train.world_model import _tensors, batches, evaluate_normal, train_normal

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py
ENV_CONFIG = {"action_mode": "trajectory", "privileged_info": True, "camera": {"height": 32, "width": 64},
              "scene": {**TINY_CONFIG["scene"], "duration": 8.0}}


# ------------------------------------------------------------------------------------------------ choice
def _pool(K: int = 6):
    """K straight plans ending at x = 10 k, y = 0; every candidate safe, EPDMS rising with k except the last."""
    t = np.arange(1, 9)[:, None] / 8.0
    cands = np.stack([np.concatenate([10.0 * k * t, 0 * t, 0 * t], 1) for k in range(K)])  # (K, 8, 3)
    labels = np.ones((K, 9))
    epdms = np.array([0.1, 0.2, 0.3, 0.4, 0.9, 0.5])[:K]
    return cands, labels, epdms


def test_choice_order_driver_oracle_near_miss_then_farthest_modes():
    cands, labels, epdms = _pool()
    labels[1, NC], labels[1, EP] = 0.0, 0.2  # two unsafe ones: the one with more progress is the near miss
    labels[3, TTC], labels[3, EP] = 0.0, 0.7
    expert = cands[2]  # ends at x = 20
    # driver 0, oracle 4, near miss 3, then the end point farthest from {20 (expert), 0, 40, 30}: 10 and 50 are
    # both 10 m away, the lower index wins
    assert choose_counterfactuals(cands, labels, epdms, 4, expert, driver_choice=0).tolist() == [0, 4, 3, 1]
    # no driver: oracle 4, near miss 3, then farthest from {20, 40, 30}: 0 (20 m away); then 10 and 50 (10 m each)
    assert choose_counterfactuals(cands, labels, epdms, 5, expert).tolist() == [4, 3, 0, 1, 5]
    labels[:] = 1.0  # nothing unsafe: no near miss
    assert choose_counterfactuals(cands, labels, epdms, 2, expert).tolist() == [4, 0]
    # the driver's choice is the oracle's: not twice
    assert choose_counterfactuals(cands, labels, epdms, 2, expert, driver_choice=4).tolist() == [4, 0]
    assert choose_counterfactuals(cands, labels, epdms, 0, expert).tolist() == []
    every = choose_counterfactuals(cands, labels, epdms, 6, expert)
    assert sorted(every.tolist()) == list(range(6))
    with pytest.raises(ValueError, match="k must be in"):
        choose_counterfactuals(cands, labels, epdms, 7, expert)
    with pytest.raises(ValueError, match="driver_choice"):
        choose_counterfactuals(cands, labels, epdms, 2, expert, driver_choice=6)


# ------------------------------------------------------------------------------------------------ the env's views
def test_the_expert_plan_against_the_shared_future_shows_the_frame_the_expert_drives_to():
    """Known answer: rendering the expert's plan 4 s ahead against its own shared future is what the cameras show
    after the expert drives 8 decisions (the expert re-plans every 0.5 s, so it is close, not equal); a lane change
    shows something else."""
    for seed in (0, 2):
        env = gym.make("EditWM/Highway-v0", config=ENV_CONFIG)
        obs, info = env.reset(seed=seed)
        c = obs["candidates"]
        change = int(np.argmax(np.abs(c[:, -1, 1])))  # a full lane change
        views = env.unwrapped.future_views(np.stack([info["expert_plan"], c[change]]), forecast="expert")
        assert views.frames.shape == (2, 4, 32, 64, 3) and views.frames.dtype == np.uint8 and not views.per_plan
        for _ in range(8):
            obs, _, _, _, info = env.step(info["expert_plan"])
        real = obs["cameras"][-1].astype(float)
        same, other = (np.abs(f.astype(float) - real).mean() for f in views.frames)
        assert same < 1.0 and other > 5.0 and same < 0.1 * other, (seed, same, other)


def test_future_views_change_nothing_and_fall_back_where_the_road_is_not_modelled():
    def drive(with_views: bool):
        env = gym.make("EditWM/Highway-v0", config=ENV_CONFIG)
        obs, info = env.reset(seed=4)
        out = []
        for t in range(3):
            if with_views:
                views = env.unwrapped.future_views(obs["candidates"][[0, 40, 95]])
                assert views.per_plan and views.frames.shape == (3, 4, 32, 64, 3)
                assert np.isfinite(views.ego_states).all()
            obs, r, *_ = env.step(info["expert_plan"])
            out.append((obs["cameras"].copy(), obs["ego"].copy(), r))
        return out

    for (a, ea, ra), (b, eb, rb) in zip(drive(False), drive(True)):
        assert np.array_equal(a, b) and np.array_equal(ea, eb) and ra == rb
    env = gym.make("EditWM/Intersection-v0", config={**ENV_CONFIG, "scene": {"duration": 4.0}})
    obs, _ = env.reset(seed=0)
    views = env.unwrapped.future_views(obs["candidates"][:2])  # the reactive forecaster has no junction model
    assert not views.per_plan and views.frames.shape == (2, 4, 32, 64, 3)
    with pytest.raises(ValueError, match=r"\(R, 8, 3\)"):
        env.unwrapped.future_views(obs["candidates"][0])
    with pytest.raises(RuntimeError, match="reset"):
        gym.make("EditWM/Highway-v0", config=ENV_CONFIG).unwrapped.future_views(obs["candidates"][:1])
    blind = gym.make("EditWM/Highway-v0", config={**ENV_CONFIG, "render_cameras": False})
    obs, _ = blind.reset(seed=0)
    with pytest.raises(RuntimeError, match="render_cameras"):
        blind.unwrapped.future_views(obs["candidates"][:1])


# ------------------------------------------------------------------------------------------------ collection
@pytest.fixture(scope="module")
def cf_data(tmp_path_factory):
    """The tiny collection's first fit and val episodes again, with 3 counterfactual futures per scene."""
    base = tiny_collection(tmp_path_factory.getbasetemp())
    out = tmp_path_factory.mktemp("cf") / "data"
    collect([*TINY_ARGS, "--out", str(out), "--counterfactuals", "3", "--fit-episodes", "1", "--val-episodes", "0",
             "--test-episodes", "0"])
    return base, out


def test_collection_stores_counterfactual_views_and_changes_nothing_else(cf_data):
    base, out = cf_data
    a = _shard_arrays(out / "fit" / "highway-00000.safetensors")
    b = _shard_arrays(base / "fit" / "highway-00000.safetensors")
    for key, value in b.items():  # the same episode, frames and labels
        assert np.array_equal(a[key], value), key
    S = len(a["step"])
    assert a["cf_index"].shape == (S, 3) and a["cf_frames"].shape == (S, 3, *a["frames"].shape[1:])
    assert a["cf_per_plan"].tolist() == [1] * S  # Highway: every view from the plan's own reactive future
    for row in a["cf_index"]:
        assert len(set(row.tolist())) == 3 and ((0 <= row) & (row < 96)).all()
    # the oracle's pick is among them (no driver: it comes first), and its view is not the realised future's
    assert np.array_equal(a["cf_index"][:, 0], a["epdms"].argmax(1))
    assert (a["cf_frames"][:, 0] != a["frames"][a["future_index"]]).any()
    m = read_manifest(out)
    assert m["args"]["counterfactuals"] == 3 and "counterfactuals" not in read_manifest(base)["args"]
    with pytest.raises(SystemExit, match="different env config"):  # another collection: its own identity
        collect([*TINY_ARGS, "--out", str(out), "--fit-episodes", "1", "--val-episodes", "0", "--test-episodes", "0"])
    with pytest.raises(SystemExit, match="--counterfactuals must be in"):
        collect([*TINY_ARGS, "--out", str(out / "x"), "--counterfactuals", "-1"])


def test_datasets_features_and_rows_of_counterfactual_futures(cf_data, tmp_path):
    base, out = cf_data
    ds = SceneDataset(out, "fit", counterfactuals=5)  # more than stored: the extra rows are invalid
    item, arrays = ds[2], _shard_arrays(out / "fit" / "highway-00000.safetensors")
    assert item["cf_valid"].tolist() == [True] * 3 + [False] * 2
    assert torch.equal(item["cf_actions"][:3], item["candidates"][torch.from_numpy(arrays["cf_index"][2])])
    assert torch.equal(item["cf_images"][:3], torch.from_numpy(arrays["cf_frames"][2]))
    assert not item["cf_actions"][3:].any() and not item["cf_images"][3:].any()
    plain_ds = SceneDataset(base, "fit", counterfactuals=2)
    plain = plain_ds[0]  # collected without them
    assert not plain["cf_valid"].any() and not plain["cf_actions"].any()
    # what the stages check before any work (a --counterfactuals run on data without them is refused)
    both = torch.utils.data.ConcatDataset([plain_ds, ds])
    assert stored_counterfactuals(plain_ds) == 0 and stored_counterfactuals(ds) == stored_counterfactuals(both) == 3
    # features: the counterfactual views are encoded like every frame (an untrained encoder does)
    torch.manual_seed(0)
    frozen, features = FrozenEncoder(SlotEncoder(encoder_config(get_preset("debug")))), tmp_path / "features"
    assert cache_features(frozen, out, features) == 1 and cache_features(frozen, out, features) == 0  # then cached
    with safe_open(str(features / "fit" / "highway-00000.safetensors"), framework="pt") as f:
        cf_z = f.get_tensor("cf_z")
    S = len(arrays["step"])
    assert cf_z.dtype == torch.float16 and cf_z.shape == (S, 3, 64, frozen.d)
    views = torch.from_numpy(arrays["cf_frames"][1])  # (3, V, H, W, 3)
    torch.testing.assert_close(cf_z[1].float(), frozen.encode(views), atol=4e-3, rtol=2e-3)
    fds = SceneDataset(out, "fit", features=features, load_images=False, counterfactuals=3)
    batch = torch.utils.data.default_collate([fds[i] for i in range(4)])
    assert torch.equal(batch["cf_z"][1], cf_z[1].float())
    # rows: the realised futures, the counterfactual ones (inputs repeated), or both
    z_hist, ego, plan, target = _tensors(batch, "cpu", "all")
    assert z_hist.shape[0] == ego.shape[0] == plan.shape[0] == target.shape[0] == 4 + 12
    assert plan.shape[1:] == (1, 8, 3) and torch.equal(target[:4], batch["z_future"])
    assert torch.equal(target[4:7], batch["cf_z"][0]) and torch.equal(z_hist[4], batch["z_hist"][0])
    assert torch.equal(plan[4:7, 0], batch["cf_actions"][0])
    assert _tensors(batch, "cpu", "counterfactual")[0].shape[0] == 12
    assert _tensors(batch, "cpu", "expert")[0].shape[0] == 4
    with pytest.raises(ValueError, match="rows must be one of"):
        _tensors(batch, "cpu", "some")


class CounterfactualScenes(Dataset):
    """tests/test_world_model.py's synthetic law, Z^+ = Z_t + s_n tanh(W [plan; ego]), where the realised plans
    keep their lane (lateral offsets ~ 0.05 m) and the K counterfactual ones change lanes (~ 1.5 m): what their
    futures look like, the realised futures alone hardly show."""

    def __init__(self, n: int, seed: int, K: int = 3, d: int = 32):
        g = torch.Generator().manual_seed(seed)
        W, s = synthetic_law(d)
        self.ego = synthetic_egos(n, g)  # (n, 8)
        t = 0.5 * torch.arange(1, 9)  # (8,) [s]

        def plans(m: int, lateral: float) -> torch.Tensor:  # (n, m, 8, 3)
            v = self.ego[:, None, :1] * (1 + 0.3 * torch.randn(n, m, 1, generator=g))
            lat = lateral * torch.randn(n, m, 1, generator=g)
            return torch.stack([v * t, lat * t ** 2 / 8, lat * t / 8], -1)

        def future(p: torch.Tensor) -> torch.Tensor:  # (n, m, 8, 3) -> (n, m, 64, d)
            feats = law_features(p, self.ego[:, None].expand(-1, p.shape[1], -1))
            return self.z_t[:, None] + s[:, None] * torch.tanh(feats @ W)[:, :, None]

        self.z_t = torch.randn(n, 64, d, generator=g)
        self.z_hist = synthetic_history(self.z_t, g)
        self.traj, self.cf_actions = plans(1, 0.05)[:, 0], plans(K, 1.5)
        self.z_future, self.cf_z = future(self.traj[:, None])[:, 0], future(self.cf_actions)

    def __len__(self):
        return len(self.ego)

    def __getitem__(self, i):
        return {"z_hist": self.z_hist[i], "z_future": self.z_future[i], "ego": self.ego[i],
                "expert_future": self.traj[i], "candidates": self.cf_actions[i], "cf_actions": self.cf_actions[i],
                "cf_z": self.cf_z[i], "cf_valid": torch.ones(len(self.cf_actions[i]), dtype=torch.bool)}


def test_training_on_counterfactual_rows_predicts_the_futures_of_plans_that_did_not_execute(tmp_path):
    """The counterfactual plans lie off the realised ones; a Normal trained on the realised futures alone predicts
    their futures worse than one trained on the counterfactual rows too (the same seed, scenes and epochs; 3 epochs
    with 2 per scene give 4.8 % lower counterfactual MSE; a training that ignored the rows would give the same
    model)."""
    fit, val = CounterfactualScenes(128, seed=0, K=2), CounterfactualScenes(32, seed=1, K=2)
    results = {}
    for cf in (0, 2):
        args = tiny_args(tmp_path / f"cf{cf}", epochs=3, counterfactuals=cf)
        model, config, _ = load_world_model(train_normal(args, fit, val))
        assert config["args"]["counterfactuals"] == cf
        cf_args = tiny_args(tmp_path, counterfactuals=2)
        results[cf] = {rows: _mse(model, val, cf_args, rows) for rows in ("expert", "counterfactual")}
        assert evaluate_normal(model, val, args)["val/mse"] > 0
    assert results[2]["counterfactual"] < 0.97 * results[0]["counterfactual"], results
    with pytest.raises(ValueError, match="--counterfactuals 2"):  # resuming with other rows is refused
        train_normal(tiny_args(tmp_path / "cf2", epochs=4, counterfactuals=0), fit, val)


@torch.no_grad()
def _mse(model, ds, args, rows: str) -> float:
    se, n = 0.0, 0
    for z_hist, ego, plan, target in batches(ds, args, shuffle=False, rows=rows):
        z_N = model.normal.rollout(z_hist, ego, plan)[0][:, 0]
        se += float((z_N - target).pow(2).mean((1, 2)).sum())
        n += len(z_hist)
    return se / n


def test_wm_eval_reports_counterfactual_futures_separately(tmp_path):
    from agents.editwm.world_model import WorldModel, WorldModelConfig
    from agents.train import wm_eval

    model = WorldModel(WorldModelConfig.from_preset("debug"))
    val = CounterfactualScenes(16, seed=1)
    results = wm_eval.evaluate(model, {"val": val}, wm_eval.Args(out="", batch_size=8, counterfactuals=3), False)
    assert results["val"]["scenes"] == 16 and results["val_counterfactual"]["scenes"] == 48
    assert json.dumps(results)  # every number serialisable
