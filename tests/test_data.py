"""Training data: collection -> shards -> SceneDataset round trip, resumability, corruption errors, splits.

A tiny collection (highway only, 8 vehicles, 6 s episodes = 12 decisions = 5 scenes, 32 x 64 cameras; 2 fit, 1 val
and 1 test episode) is built once per session and shared with tests/test_encoder.py.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import editwm_env  # noqa: F401  (registers the ids)
from agents import ExpertAgent
from agents.data.collect import BENCHMARK_SEED_START, env_config
from agents.data.collect import main as collect
from agents.data.dataset import SceneDataset, ShardError, frames_dataset, read_manifest, verify_shards
from editwm_env.core.frames import pose_world_to_ego

TINY_CONFIG = {"scene": {"vehicles": 8, "duration": 6.0, "warmup": 1.5}}
TINY_ARGS = ["--preset", "debug", "--scenarios", "highway", "--fit-episodes", "2", "--val-episodes", "1",
             "--test-episodes", "1", "--config", json.dumps(TINY_CONFIG)]


def tiny_collection(base: Path) -> Path:
    """The session's tiny collection under ``base`` (collected on first use)."""
    root = base / "editwm_tiny_data"
    if not (root / "manifest.json").exists():
        collect([*TINY_ARGS, "--out", str(root)])
    return root


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory) -> Path:
    return tiny_collection(tmp_path_factory.getbasetemp())


def _files(root: Path) -> dict[str, bytes]:
    """Every data file of a collection (shards and manifest; not the timing stats)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != "collect_stats.json"}


def _rollout(seed: int) -> tuple[list, list]:
    """Drive the expert with the collection's env config; every (obs, info) of the episode, captured directly."""
    env = gym.make("EditWM/Highway-v0", config=env_config("debug", TINY_CONFIG))
    obs, info = env.reset(seed=seed)
    obs_list, info_list = [obs], [info]
    agent = ExpertAgent()
    while True:
        obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
        obs_list.append(obs)
        info_list.append(info)
        if terminated or truncated:
            break
    env.close()
    return obs_list, info_list


def test_round_trip_matches_the_env_exactly(tiny_data):
    obs, info = _rollout(seed=0)
    ds = SceneDataset(tiny_data, "fit")
    items = [ds[i] for i in range(len(ds)) if ds[i]["seed"] == 0]
    assert len(items) == len(obs) - 1 - 7 == 5, "12 decisions give 12 - 7 = 5 scenes"
    for it in items:
        t = it["step"]
        assert it["scenario"] == 0
        np.testing.assert_array_equal(it["images"].numpy(), obs[t]["cameras"])
        np.testing.assert_array_equal(it["future_images"].numpy(), obs[t + 8]["cameras"][-1])
        np.testing.assert_array_equal(it["ego"].numpy(), obs[t]["ego"])
        np.testing.assert_array_equal(it["candidates"].numpy(), obs[t]["candidates"])
        np.testing.assert_array_equal(it["labels"].numpy(), info[t]["candidate_scores"])
        np.testing.assert_array_equal(it["labels_raw"].numpy(), info[t]["candidate_scores_raw"])
        np.testing.assert_array_equal(it["epdms"].numpy(), info[t]["candidate_epdms"])
        assert float(it["expert_epdms"]) == np.float32(info[t]["expert_epdms"])
        # the realised future: the final sub-step state of each of the next 8 steps, in the ego frame at t
        e = info[t]["ego_state_world"]
        realised = np.stack([info[t + k + 1]["realised"]["states"][-1, :3] for k in range(8)])
        np.testing.assert_array_equal(it["expert_future"].numpy(),
                                      pose_world_to_ego(realised, e[:2], e[2]).astype(np.float32))
        # ... which is where the ego actually was at t + 0.5 .. 4 s
        actual = np.stack([info[t + k + 1]["ego_state_world"][:3] for k in range(8)])
        np.testing.assert_allclose(it["expert_future"].numpy(), pose_world_to_ego(actual, e[:2], e[2]), atol=1e-5)
        assert it["expert_future"][-1, 0] > 20.0, "4 s of highway driving cover well over 20 m"


def test_batches_have_the_documented_shapes(tiny_data):
    ds = SceneDataset(tiny_data, "val")
    b = next(iter(torch.utils.data.DataLoader(ds, batch_size=3, shuffle=True, num_workers=2)))
    expect = {"images": ((3, 4, 4, 32, 64, 3), torch.uint8), "future_images": ((3, 4, 32, 64, 3), torch.uint8),
              "ego": ((3, 8), torch.float32), "expert_future": ((3, 8, 3), torch.float32),
              "candidates": ((3, 96, 8, 3), torch.float32), "labels": ((3, 96, 9), torch.float32),
              "labels_raw": ((3, 96, 9), torch.float32), "epdms": ((3, 96), torch.float32),
              "scenario": ((3,), torch.int64), "seed": ((3,), torch.int64), "step": ((3,), torch.int64)}
    for k, (shape, dtype) in expect.items():
        assert tuple(b[k].shape) == shape and b[k].dtype == dtype, (k, b[k].shape, b[k].dtype)
    assert ((b["labels"] >= 0) & (b["labels"] <= 1)).all() and ((b["epdms"] >= 0) & (b["epdms"] <= 1)).all()
    light = SceneDataset(tiny_data, "val", load_images=False)[0]
    assert "images" not in light and "future_images" not in light
    assert len(frames_dataset(tiny_data, "val")) == read_manifest(tiny_data)["splits"]["val"]["frames"] == 16
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_interrupted_collection_resumes_byte_identical(tiny_data, tmp_path):
    out = tmp_path / "resumed"
    assert collect([*TINY_ARGS, "--out", str(out), "--max-shards", "1"]) is None  # "interrupted" after one shard
    assert not (out / "manifest.json").exists() and len(list(out.rglob("*.safetensors"))) == 1
    (out / "val" / "highway-05000.safetensors.tmp123").write_bytes(b"half-written")  # a crashed write
    collect([*TINY_ARGS, "--out", str(out), "--workers", "2"])
    reference = _files(tiny_data)
    assert _files(out) == reference
    # losing the last shard (and its manifest entry) and rerunning also restores the same bytes
    (out / "test" / "highway-09000.safetensors").unlink()
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["shards"] = manifest["shards"][:-1]
    (out / "manifest.json").write_text(json.dumps(manifest))
    collect([*TINY_ARGS, "--out", str(out)])
    assert _files(out) == reference


def test_rerun_with_another_config_or_simulator_is_refused(tiny_data, tmp_path, monkeypatch):
    out = tmp_path / "copy"
    shutil.copytree(tiny_data, out)
    other = [*TINY_ARGS[:-1], json.dumps({"scene": {"vehicles": 9, "duration": 6.0, "warmup": 1.5}})]
    with pytest.raises(SystemExit, match="different env config"):
        collect([*other, "--out", str(out)])
    monkeypatch.setattr("agents.data.collect.env_source_hash", lambda: "edited simulator")
    with pytest.raises(SystemExit, match="different editwm_env code"):
        collect([*TINY_ARGS, "--out", str(out)])


def test_truncated_or_corrupt_shard_names_the_file(tiny_data, tmp_path):
    root = tmp_path / "broken"
    shutil.copytree(tiny_data, root)
    shard = root / "fit" / "highway-00001.safetensors"
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) // 2])  # truncated
    with pytest.raises(ShardError, match="highway-00001.safetensors.*truncated"):
        SceneDataset(root, "fit")
    last = len(SceneDataset(tiny_data, "fit")) - 1
    shard.write_bytes(b"\xff" * len(data))  # same size, garbage header: named when the dataset opens its shards
    with pytest.raises(ShardError, match="highway-00001.safetensors.*corrupt"):
        SceneDataset(root, "fit")[last]
    flipped = bytearray(data)
    flipped[-1000] ^= 0xFF  # one byte of frame data: only the checksum sees it
    shard.write_bytes(bytes(flipped))
    SceneDataset(root, "fit")[last]
    with pytest.raises(ShardError, match="highway-00001.safetensors.*checksum"):
        verify_shards(root, "fit")
    (root / "manifest.json").unlink()
    with pytest.raises(FileNotFoundError, match="manifest.json"):
        SceneDataset(root, "fit")


def test_splits_are_disjoint_in_seeds_and_frames(tiny_data):
    manifest = read_manifest(tiny_data)
    seeds = {s: {sh["seed"] for sh in manifest["shards"] if sh["split"] == s} for s in ("fit", "val", "test")}
    assert seeds == {"fit": {0, 1}, "val": {5000}, "test": {9000}}
    assert all(seed < BENCHMARK_SEED_START for ss in seeds.values() for seed in ss)
    frames = {}
    for split in seeds:
        fd = frames_dataset(tiny_data, split)
        frames[split] = {hashlib.sha256(fd[i]["images"].numpy().tobytes()).hexdigest() for i in range(len(fd))}
    for a, b in (("fit", "val"), ("fit", "test"), ("val", "test")):
        assert not frames[a] & frames[b], f"{a} and {b} share frames"
    for split in seeds:
        ds = SceneDataset(tiny_data, split, load_images=False)
        assert {ds[i]["seed"] for i in range(len(ds))} == seeds[split]


def test_manifest_records_config_counts_and_checksums(tiny_data):
    from editwm_env.metrics import METRIC_VERSION

    m = read_manifest(tiny_data)
    assert m["metric_version"] == METRIC_VERSION
    cfg = m["env_config"]["highway"]
    assert cfg["action_mode"] == "trajectory" and cfg["privileged_info"] is True
    assert (cfg["camera"]["height"], cfg["camera"]["width"], cfg["scene"]["duration"]) == (32, 64, 6.0)
    assert m["splits"]["fit"]["per_scenario"]["highway"] == {"episodes": 2, "scenes": 10}
    assert m["scenes"] == 20 and m["bytes"] == sum(sh["bytes"] for sh in m["shards"])
    for sh in m["shards"]:
        assert hashlib.sha256((tiny_data / sh["path"]).read_bytes()).hexdigest() == sh["sha256"]


def test_collect_help_explains(capsys):
    with pytest.raises(SystemExit) as e:
        collect(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert "--workers" in text and "resumes" in text and "seeds 5000" in text


ROUND_ARGS = ["--preset", "debug", "--scenarios", "highway", "--fit-episodes", "2", "--config", json.dumps(TINY_CONFIG)]


def _shard_arrays(path: Path) -> dict[str, np.ndarray]:
    from safetensors.numpy import load_file

    return load_file(str(path))


def test_on_policy_round_labels_agent_driven_states_without_the_human_filter(tmp_path):
    from agents.data.manifest import shard_meta

    out = tmp_path / "round1"
    m = collect([*ROUND_ARGS, "--driver", "constant_velocity", "--round", "1", "--expert-mix", "0.5",
                 "--out", str(out)])
    assert {sh["seed"] for sh in m["shards"]} == {1000, 1001} and set(m["splits"]) == {"fit"}
    assert m["args"]["driver"] == "constant_velocity" and m["args"]["expert_mix"] == 0.5
    mixed = 0
    for sh in m["shards"]:
        assert shard_meta(out / sh["path"])["driver"] == "constant_velocity"
        a = _shard_arrays(out / sh["path"])
        state, acted = a["expert_state"], a["expert_acted"]
        assert state[0] == 1  # nothing has executed yet at decision 0: the state is the expert's own
        first = int(np.argmin(acted)) if (acted == 0).any() else len(acted)
        # the state stays the expert's exactly until the first decision the driver took
        np.testing.assert_array_equal(state, (np.arange(len(state)) <= first).astype(np.int64))
        # closed-loop rule: once the driver has acted, the labels are the raw scores (no human filter)
        np.testing.assert_array_equal(a["labels"][state == 0], a["labels_raw"][state == 0])
        mixed += int(acted.sum()) * int((acted == 0).sum())
    assert mixed > 0, "with --expert-mix 0.5 both the expert and the driver drove some decisions"
    again = tmp_path / "again"
    collect([*ROUND_ARGS, "--driver", "constant_velocity", "--round", "1", "--expert-mix", "0.5", "--out", str(again)])
    assert _files(again) == _files(out)  # seeded draws: the same data on a rerun


@pytest.mark.parametrize("extra, message", [
    (["--driver", "constant_velocity"], "--round R"),
    (["--round", "1"], "give a --driver other than the expert"),
    (["--driver", "constant_velocity", "--round", "1", "--expert-mix", "1.5"], "--expert-mix"),
    (["--driver", "constant_velocity", "--round", "1", "--val-episodes", "1"], "fit episodes only"),
    (["--driver", "constant_velocity", "--round", "5"], "1 <= R <= 4"),
    (["--driver", "no_such_agent", "--round", "1"], "no_such_agent"),
    (["--driver", "editwm", "--round", "1", "--checkpoints", "checkpoints/default"], "camera"),
])
def test_bad_on_policy_arguments_fail_before_any_work(extra, message, tmp_path):
    with pytest.raises((SystemExit, ValueError)) as e:
        collect([*ROUND_ARGS, *extra, "--out", str(tmp_path / "d")])
    assert message in str(e.value)
    assert not list((tmp_path / "d").rglob("*.safetensors")) if (tmp_path / "d").exists() else True


def test_on_policy_rounds_join_the_fit_split_only(tiny_data, tmp_path):
    from agents.data.dataset import aggregate, data_roots

    r1, r2 = tmp_path / "r1", tmp_path / "r2"
    collect([*ROUND_ARGS, "--driver", "constant_velocity", "--round", "1", "--fit-episodes", "1", "--out", str(r1)])
    roots = data_roots(f"{tiny_data}, {r1}")
    assert roots == [tiny_data, r1]
    fit = aggregate(roots, "fit", lambda r: SceneDataset(r, "fit", load_images=False))
    val = aggregate(roots, "val", lambda r: SceneDataset(r, "val", load_images=False))
    assert len(fit) == len(SceneDataset(tiny_data, "fit")) + len(SceneDataset(r1, "fit"))
    assert {fit[i]["seed"] for i in range(len(fit))} == {0, 1, 1000}
    assert len(val) == len(SceneDataset(tiny_data, "val")) and isinstance(val, SceneDataset)
    shutil.copytree(r1, r2)  # the same round twice: its shards would share feature files
    with pytest.raises(ShardError, match="both hold fit/highway-01000"):
        data_roots(f"{tiny_data},{r1},{r2}")
    other = tmp_path / "other"
    cfg = json.dumps({"scene": {"vehicles": 9, "duration": 6.0, "warmup": 1.5}})
    collect([*ROUND_ARGS[:-1], cfg, "--driver", "constant_velocity", "--round", "2", "--fit-episodes", "1",
             "--out", str(other)])
    with pytest.raises(ShardError, match="another env config"):
        data_roots(f"{tiny_data},{other}")


def test_a_failing_episode_is_named_and_the_others_stay(tmp_path, monkeypatch):
    import agents.data.collect as collect_module

    real = collect_module.collect_episode

    def flaky(env, scenario, seed, *args, **kwargs):
        if seed == 1:
            raise ValueError("boom")
        return real(env, scenario, seed, *args, **kwargs)

    monkeypatch.setattr(collect_module, "collect_episode", flaky)
    out = tmp_path / "data"
    with pytest.raises(RuntimeError, match="fit episode highway seed 1 failed: ValueError: boom"):
        collect([*ROUND_ARGS, "--out", str(out), "--val-episodes", "0", "--test-episodes", "0"])
    assert (out / "fit" / "highway-00000.safetensors").is_file() and not (out / "manifest.json").exists()
    monkeypatch.setattr(collect_module, "collect_episode", real)
    collect([*ROUND_ARGS, "--out", str(out), "--val-episodes", "0", "--test-episodes", "0"])  # resumes
    assert json.loads((out / "manifest.json").read_text())["splits"]["fit"]["episodes"] == 2


def test_depth_codes_known_answers():
    from agents.data.collect import depth_code

    d = np.array([np.inf, 2.0, 4.0, 8.0, 60.0, 150.0, 1e6], dtype=np.float32)
    # 0 where no road user; 255 x 4 / max(d, 4) rounded, at least 1: 255, 255, 127.5 -> 128, 17, 6.8 -> 7, 1
    assert depth_code(d).tolist() == [0, 255, 255, 128, 17, 7, 1]


def test_depth_images_are_stored_beside_the_frames(tiny_data, tmp_path):
    """--depth: every frame gets its depth image (the same frames as without it), nonzero exactly where a road
    user is in view; the collection is another one (its config hash), so a rerun without --depth is refused."""
    out = tmp_path / "depth"
    m = collect([*TINY_ARGS, "--out", str(out), "--depth", "--val-episodes", "0", "--test-episodes", "0",
                 "--fit-episodes", "1"])
    assert m["args"]["depth"] is True and "depth" not in read_manifest(tiny_data)["args"]
    a = _shard_arrays(out / "fit" / "highway-00000.safetensors")
    b = _shard_arrays(tiny_data / "fit" / "highway-00000.safetensors")
    assert np.array_equal(a["frames"], b["frames"]) and "depth" not in b
    assert a["depth"].shape == a["frames"].shape[:4] and a["depth"].dtype == np.uint8
    assert 0 < (a["depth"] > 0).mean() < 0.2
    with pytest.raises(SystemExit, match="different env config"):
        collect([*TINY_ARGS, "--out", str(out), "--val-episodes", "0", "--test-episodes", "0", "--fit-episodes", "1"])


def test_traffic_facts_are_stored_beside_the_frames(tiny_data, tmp_path):
    """--facts: one row of traffic facts per frame (the same frames as without it), NaN for the 3 warm-up frames
    before the first decision, and row t + 3 is the world of decision t: replaying the episode with the stored
    expert plans gives the same facts at every decision. Another collection by its config hash."""
    from agents.data.facts import FACT_NAMES, fact_vector, world_facts
    from editwm_env.render.cameras import view_fov_deg

    out = tmp_path / "facts"
    m = collect([*TINY_ARGS, "--out", str(out), "--facts", "--val-episodes", "0", "--test-episodes", "0",
                 "--fit-episodes", "1"])
    assert m["args"]["facts"] is True and "facts" not in read_manifest(tiny_data)["args"]
    a = _shard_arrays(out / "fit" / "highway-00000.safetensors")
    assert np.array_equal(a["frames"], _shard_arrays(tiny_data / "fit" / "highway-00000.safetensors")["frames"])
    facts = a["facts"]
    assert facts.shape == (len(a["frames"]), len(FACT_NAMES)) and facts.dtype == np.float32
    assert np.isnan(facts[:3]).all() and np.isfinite(facts[3:, FACT_NAMES.index("front_present")]).all()
    env = gym.make("EditWM/Highway-v0", config=env_config("debug", TINY_CONFIG))
    fov = view_fov_deg(env.unwrapped.config.camera)
    _, info = env.reset(seed=0)
    for t in range(len(facts) - 3):
        np.testing.assert_array_equal(facts[t + 3], fact_vector(world_facts(env.unwrapped.world, fov)))
        if t < len(a["expert_plan"]):  # the stored plans drive (one scene per decision while it has a future)
            np.testing.assert_array_equal(a["expert_plan"][t], info["expert_plan"])
        _, _, term, trunc, info = env.step(info["expert_plan"])
        if term or trunc:
            break
    env.close()
    with pytest.raises(SystemExit, match="different env config"):
        collect([*TINY_ARGS, "--out", str(out), "--val-episodes", "0", "--test-episodes", "0", "--fit-episodes", "1"])


def test_keep_unfinished_keeps_every_decision_and_flags_those_without_a_future(tmp_path):
    """12 decisions of 6 s: the shipped rule keeps the 5 with a complete 4 s future; --keep-unfinished keeps all
    12, the 5 byte-identical and flagged has_future 1, the last 7 flagged 0 with no future (NaN, index -1); the
    datasets leave them out unless asked; the flag is part of the collection's identity."""
    plain, kept = tmp_path / "plain", tmp_path / "kept"
    args = ["--preset", "debug", "--scenarios", "highway", "--fit-episodes", "1", "--val-episodes", "1",
            "--test-episodes", "0", "--config", json.dumps(TINY_CONFIG)]
    collect([*args, "--out", str(plain)])
    m = collect([*args, "--out", str(kept), "--keep-unfinished"])
    for sh in m["shards"]:
        a, b = _shard_arrays(plain / sh["path"]), _shard_arrays(kept / sh["path"])
        has = b["has_future"].astype(bool)
        assert "has_future" not in a and len(has) == 12 and has.tolist() == [True] * 5 + [False] * 7
        for k, v in a.items():
            np.testing.assert_array_equal(b[k] if k == "frames" else b[k][has], v, err_msg=k)
        assert np.isnan(b["expert_future"][~has]).all() and (b["future_index"][~has] == -1).all()
    default, every = SceneDataset(kept, "fit"), SceneDataset(kept, "fit", unfinished=True)
    assert len(default) == len(SceneDataset(plain, "fit")) == 5 and len(every) == 12
    assert "has_future" not in default[0] and every[4]["has_future"] and not every[5]["has_future"]
    for i in range(5):  # the default dataset's scenes are the plain collection's, item by item
        x, y = default[i], SceneDataset(plain, "fit")[i]
        assert all(torch.equal(torch.as_tensor(x[k]), torch.as_tensor(y[k])) for k in y), i
    assert torch.equal(every[11]["images"], _shard_images(kept, m, 11)) and not every[11]["future_images"].any()
    with pytest.raises(SystemExit, match="different env config"):
        collect([*args, "--out", str(plain), "--keep-unfinished"])


def _shard_images(root: Path, manifest: dict, t: int) -> torch.Tensor:
    """The four history frames of decision ``t`` of the fit shard, read straight from the file."""
    sh = next(s for s in manifest["shards"] if s["path"].startswith("fit/"))
    frames = torch.from_numpy(_shard_arrays(root / sh["path"])["frames"])
    return frames[t:t + 4]
