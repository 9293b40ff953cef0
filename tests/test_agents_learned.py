"""The learned planners as agents (agents.editwm.agent): tiny random checkpoints made on the fly, the debug preset."""

from __future__ import annotations

import json
from dataclasses import asdict

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import SMALL_CONFIG, merge_config

from agents import LEARNED, available_agents, make_agent
from agents.editwm import checkpoint
from agents.editwm.encoder import SlotAutoencoder, build_encoder, encoder_config
from agents.editwm.agent import AGENT_VARIANTS, PARTS, PlannerAgent, preflight
from agents.editwm.planner import encoder_path, scorer_path, world_model_path
from agents.editwm.presets import get_preset
from agents.editwm.scorer import Scorer, ScorerConfig
from agents.editwm.world_model import WorldModel, WorldModelConfig, save_world_model
from benchmarks import closed_loop

torch.set_num_threads(1)

NAMES = sorted(LEARNED)  # editwm, nofuture, normal_only
SHORT = {"scene": {"vehicles": 6, "duration": 2.0, "warmup": 1.5}}  # 4 decisions, 32 x 64 cameras (SMALL_CONFIG)


def _randomise(*linears: torch.nn.Linear, std: float = 0.5) -> None:
    for lin in linears:
        torch.nn.init.normal_(lin.weight, std=std)
        torch.nn.init.normal_(lin.bias, std=std)


def make_checkpoints(root, preset: str = "debug", scorer_d: int | None = None):
    """encoder/encoder.safetensors, world_model/editwm.safetensors and scorer/<variant>.safetensors of random
    tiny models, laid out as agents.editwm.planner expects; output heads random so the candidates' scores differ."""
    torch.manual_seed(0)
    p = get_preset(preset)
    enc = build_encoder(encoder_config(p))
    # as agents.train.encoder saves it: the autoencoder's weights (encoder.*, decoder.*) + {"encoder": config, ...}
    checkpoint.save(encoder_path(root), SlotAutoencoder(enc).state_dict(), {"encoder": enc.config, "preset": p.name})
    wm = WorldModel(WorldModelConfig.from_preset(preset))
    _randomise(wm.normal.out, wm.correction.P_J, std=0.05)  # zero at init: futures would just copy Z_t
    save_world_model(world_model_path(root), wm, {"stage": "editwm"})
    cfg = ScorerConfig.from_preset(p) if scorer_d is None else ScorerConfig.from_preset(p, d=scorer_d)
    for v in ("nofuture", "normal", "editwm"):
        sc = Scorer(cfg)
        _randomise(sc.future.p_f, *(h[-1] for h in sc.heads.values()))  # P_f is zero at init
        checkpoint.save(scorer_path(root, v), sc.state_dict(), {"scorer": asdict(cfg), "variant": v})
    return root


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return make_checkpoints(tmp_path_factory.mktemp("ckpt"))


def _env(extra=None):
    cfg = merge_config(SMALL_CONFIG, {**SHORT, "action_mode": "candidate", "privileged_info": False,
                                      "render_cameras": True, **(extra or {})})
    return gym.make("EditWM/Highway-v0", config=cfg)


def _run(agent, seed, steps=None):
    env = _env()
    agent.reset(seed)
    obs, _ = env.reset(seed=seed)
    actions, scores = [], []
    while True:
        a = agent.act(obs, None)
        assert type(a) is int and env.action_space.contains(a), a
        actions.append(a)
        scores.append(agent.last_scores.copy())
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc or (steps and len(actions) >= steps):
            env.close()
            return actions, scores


def test_registered_by_name():
    assert set(NAMES) == {"nofuture", "normal_only", "editwm"}
    assert set(NAMES) <= set(available_agents())
    assert {"expert", "oracle", "random"} <= set(available_agents())
    with pytest.raises(ValueError, match="editwm"):
        make_agent("nope")  # the error lists the learned agents too


@pytest.mark.parametrize("name", NAMES)
def test_acts_in_the_action_space(ckpt, name):
    agent = make_agent(name, checkpoints=str(ckpt))
    assert isinstance(agent, PlannerAgent) and agent.name == name and agent.variant == AGENT_VARIANTS[name]
    assert agent.action_mode == "candidate" and agent.privileged is False
    actions, scores = _run(agent, seed=1, steps=3)
    assert len(actions) == 3
    for s in scores:
        assert s.dtype == np.float32 and s.shape == (96,) and np.all((s >= 0) & (s <= 1))
        assert s.std() > 1e-4  # random heads: the candidates are told apart
    summary = agent.latency_summary()
    assert set(summary) == set(PARTS)
    for part in PARTS:
        assert summary[part]["n"] == 3 and summary[part]["p90"] >= summary[part]["p50"] >= 0
    assert summary["total"]["mean"] >= summary["encode"]["mean"]
    if name == "nofuture":
        assert agent.planner.world_model is None


def test_variants_differ(ckpt):
    env = _env()
    obs, _ = env.reset(seed=2)
    env.close()
    s = {}
    for name in NAMES:
        agent = make_agent(name, checkpoints=str(ckpt))
        agent.act(obs)
        s[name] = agent.last_scores
    assert not np.allclose(s["editwm"], s["normal_only"]) and not np.allclose(s["normal_only"], s["nofuture"])


def test_deterministic(ckpt):
    a1, s1 = _run(make_agent("editwm", checkpoints=str(ckpt)), seed=3)
    a2, s2 = _run(make_agent("editwm", checkpoints=str(ckpt)), seed=3)
    assert a1 == a2 and len(a1) >= 2
    for x, y in zip(s1, s2):
        np.testing.assert_array_equal(x, y)
    for a, s in zip(a1, s1):
        assert a == int(np.argmax(s))


def test_ties_go_to_the_lowest_index(ckpt, monkeypatch):
    agent = make_agent("nofuture", checkpoints=str(ckpt))
    env = _env()
    obs, _ = env.reset(seed=0)
    env.close()
    flat = torch.zeros(1, 96)
    flat[0, [7, 40, 90]] = 0.9
    monkeypatch.setattr(agent.planner, "score", lambda *a, **k: {"scores": flat, "logits": None, "futures": None})
    assert agent.act(obs) == 7


def test_token_cache_equals_re_encoding_every_step(ckpt):
    agent = make_agent("editwm", checkpoints=str(ckpt))
    env = _env()
    agent.reset(4)
    obs, _ = env.reset(seed=4)
    steps = 0
    while True:
        agent.act(obs)
        steps += 1
        cached = torch.stack(list(agent._tokens))  # (L, N, d)
        fresh = agent.encoder.encode(torch.from_numpy(obs["cameras"]))  # all 4 frames from scratch
        assert cached.shape == (4, 64, 32)
        torch.testing.assert_close(cached, fresh, atol=1e-5, rtol=0)
        obs, _, term, trunc, _ = env.step(int(np.argmax(agent.last_scores)))
        if term or trunc:
            break
    assert steps >= 3 and agent.full_encodes == 1 and agent.cache_hits == steps - 1

    # the guard: a new episode without reset(), or act() twice on one observation, re-encodes all L frames
    obs, _ = env.reset(seed=5)
    a = agent.act(obs)
    assert agent.full_encodes == 2
    assert agent.act(obs) == a and agent.full_encodes == 3
    torch.testing.assert_close(torch.stack(list(agent._tokens)), agent.encoder.encode(torch.from_numpy(obs["cameras"])),
                               atol=1e-5, rtol=0)
    env.close()
    agent.reset()
    assert agent._tokens is None and agent.latency_summary()["total"]["n"] == 0


class _NoPeeking(dict):
    def __getitem__(self, key):
        raise AssertionError(f"a learned agent read info[{key!r}]")

    def get(self, key, default=None):
        raise AssertionError(f"a learned agent read info.get({key!r})")

    def __contains__(self, key):
        raise AssertionError(f"a learned agent asked {key!r} in info")


def test_act_reads_only_obs(ckpt):
    env = _env()
    obs, info = env.reset(seed=6)
    env.close()
    agent = make_agent("editwm", checkpoints=str(ckpt))
    a = agent.act(obs, None)
    assert agent.act(obs, _NoPeeking(info)) == a
    assert agent.act(obs) == a


def test_clear_errors(ckpt, tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        make_agent("editwm", checkpoints=str(tmp_path / "nowhere"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="agents.train.encoder"):
        make_agent("editwm", checkpoints=str(tmp_path / "empty"))
    part = tmp_path / "part"
    checkpoint.save(encoder_path(part), *checkpoint.load(encoder_path(ckpt)))
    with pytest.raises(FileNotFoundError, match="agents.train.world_model"):
        make_agent("normal_only", checkpoints=str(part))
    with pytest.raises(FileNotFoundError, match="agents.train.scorer nofuture"):
        make_agent("nofuture", checkpoints=str(part))
    checkpoint.save(scorer_path(part, "nofuture"), *checkpoint.load(scorer_path(ckpt, "nofuture")))
    make_agent("nofuture", checkpoints=str(part))  # no world model needed

    # the encoder's image size against the env's cameras
    env = _env({"camera": {"height": 16, "width": 32}})
    obs, _ = env.reset(seed=0)
    env.close()
    with pytest.raises(ValueError, match="32 x 64"):
        make_agent("nofuture", checkpoints=str(ckpt)).act(obs)
    with pytest.raises(ValueError, match="16 x 32 camera images"):
        preflight(ckpt, "editwm", (16, 32))

    # the encoder's token width against the scorer's
    bad = make_checkpoints(tmp_path / "bad", scorer_d=16)
    with pytest.raises(ValueError, match="width 32.*width 16"):
        make_agent("editwm", checkpoints=str(bad))


TINY = {"scene": {"vehicles": 4, "duration": 1.0, "warmup": 1.5}, "camera": {"height": 32, "width": 64}}


def test_closed_loop_with_a_learned_agent(ckpt, tmp_path):
    common = ["--agents", "editwm", "--scenarios", "highway", "--num-seeds", "1", "--config", json.dumps(TINY),
              "--checkpoints", str(ckpt)]
    rows = closed_loop.main([*common, "--out", str(tmp_path / "run")])
    assert len(rows) == 1 and not rows[0]["failed"], rows[0].get("error")
    r = rows[0]
    assert r["agent"] == "editwm" and np.isfinite(r["EPDMS"])
    assert r["decision_ms_mean"] > 0 and r["decision_ms_p90"] > 0
    assert r["checkpoints"] == str(ckpt.resolve()) and r["bf16"] is False
    header = (tmp_path / "run" / "episodes.csv").read_text().splitlines()[0].split(",")
    assert {"decision_ms_mean", "decision_ms_p90"} <= set(header)
    log = tmp_path / "run" / "episodes.jsonl"
    lines = log.read_text().splitlines()
    closed_loop.main([*common, "--out", str(tmp_path / "run")])  # resume: nothing to run again
    assert log.read_text().splitlines() == lines
    closed_loop.main([*common, "--out", str(tmp_path / "run"), "--bf16"])  # other settings: the learned row reruns
    new = [json.loads(x) for x in log.read_text().splitlines()[len(lines):]]
    assert [(x["agent"], x["bf16"]) for x in new] == [("editwm", True)]


def test_learned_agents_state_their_cameras(ckpt):
    """A learned planner needs the cameras at its encoder's image size (32 x 64 in the debug preset)."""
    assert make_agent("nofuture", checkpoints=str(ckpt)).env_config() == {
        "action_mode": "candidate", "privileged_info": False, "render_cameras": True,
        "camera": {"height": 32, "width": 64}}


def test_an_encoder_trained_on_another_rig_asks_for_that_rig(ckpt, tmp_path):
    """An encoder whose data had a narrow front view (recorded by agents.train.encoder) renders its env that way;
    a --config with the default front view conflicts, before any episode."""
    import shutil

    from agents.train.encoder import data_camera

    other = tmp_path / "narrow"
    shutil.copytree(ckpt, other)
    manifest = {"env_config": {"highway": {"camera": {"height": 32, "width": 64, "fov_deg": 90.0,
                                                      "front_fov_deg": 40.0, "sky_zenith": [92, 140, 205]}}}}
    assert data_camera(manifest) == {"front_fov_deg": 40.0}  # the fields off the defaults (not the image size)
    state, meta = checkpoint.load(encoder_path(other))
    checkpoint.save(encoder_path(other), state, {**meta, "camera": data_camera(manifest)})
    agent = make_agent("nofuture", checkpoints=str(other))
    assert agent.env_config()["camera"] == {"height": 32, "width": 64, "front_fov_deg": 40.0}
    with pytest.raises(SystemExit, match="front_fov_deg"):
        closed_loop.main(["--agents", "nofuture", "--scenarios", "highway", "--num-seeds", "1", "--out",
                          str(tmp_path / "run"), "--checkpoints", str(other), "--config",
                          json.dumps({**TINY, "camera": {**TINY["camera"], "front_fov_deg": 90.0}})])


def test_closed_loop_learned_agent_errors(ckpt, tmp_path):
    common = ["--agents", "editwm", "--scenarios", "highway", "--num-seeds", "1", "--out", str(tmp_path)]
    with pytest.raises(SystemExit, match="cameras"):
        closed_loop.main([*common, "--config", json.dumps(TINY), "--checkpoints", str(ckpt), "--no-cameras"])
    with pytest.raises(SystemExit, match="agents.train.encoder"):
        closed_loop.main([*common, "--config", json.dumps(TINY), "--checkpoints", str(tmp_path)])
    with pytest.raises(SystemExit, match="camera.height = 32"):  # --config's 16 x 32 cameras vs the 32 x 64 encoder
        closed_loop.main([*common, "--checkpoints", str(ckpt), "--config", json.dumps(
            {**TINY, "camera": {"height": 16, "width": 32}})])
    assert not (tmp_path / "episodes.jsonl").exists()


def test_latency_benchmark_entry(ckpt, capsys):
    from agents.editwm import agent as learned

    out = learned.main(["--checkpoints", str(ckpt), "--variant", "normal_only", "--decisions", "2"])
    text = capsys.readouterr().out
    assert "world_model" in text and "goal 100 ms/decision" in text
    assert out["total"]["n"] == 2 and out["total"]["mean"] > 0
    with pytest.raises(SystemExit, match="--variant"):
        learned.main(["--checkpoints", str(ckpt), "--variant", "nope"])


def test_the_world_model_dtype_is_bf16_only_where_the_cpu_multiplies_it_natively(monkeypatch):
    from agents.editwm.planner import world_model_bf16
    from editwm_env import provenance

    for native, want in ((True, True), (False, False), (None, False)):  # None: unknown (no /proc/cpuinfo)
        monkeypatch.setattr(provenance, "cpu_info", lambda native=native: {"model": "x", "bf16_native": native})
        assert world_model_bf16("auto") is want
        assert world_model_bf16("fp32") is False and world_model_bf16("bf16") is True
    with pytest.raises(ValueError, match="auto, fp32, bf16"):
        world_model_bf16("fp16")


def test_importing_agents_does_not_load_the_models():
    import subprocess
    import sys

    code = "import sys, agents; agents.make_agent('random'); assert 'agents.editwm.agent' not in sys.modules"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0
