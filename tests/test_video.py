"""benchmarks.video: two agents side by side, one panel each, on a tiny scene."""

from __future__ import annotations

import json

import gymnasium as gym
import imageio.v3 as iio
import numpy as np
import pytest

from agents import registry
from agents.baselines import KeepLaneAgent
from benchmarks import video
from editwm_env.render.topdown import _CHOSEN, render_topdown

TINY = {"scene": {"vehicles": 6, "duration": 5.0}, "camera": {"height": 16, "width": 32}}
CAPTION_ROWS = 14  # compose()'s title strip


def test_two_baselines_side_by_side(tmp_path):
    out = tmp_path / "sub" / "video.gif"
    video.main(["--agents", "keep_lane,constant_velocity", "--scenario", "highway", "--seed", "0", "--duration", "2",
                "--out", str(out), "--config", json.dumps(TINY), "--no-progress"])
    frames = iio.imread(out, index=None)[..., :3]
    assert frames.shape[0] == 4  # 2 s = 4 decisions, one frame each
    width = (frames.shape[2] - video.GAP) // 2
    left, right = frames[:, :, :width], frames[:, :, width + video.GAP:]
    assert left.shape == right.shape and left.std() > 10
    for a, b in zip(left, right):
        assert np.any(a[:CAPTION_ROWS] != b[:CAPTION_ROWS])  # different captions (names, chosen index)
    # the two agents drive apart: the pictures below the captions differ by the last frame
    assert np.any(left[-1, CAPTION_ROWS:] != right[-1, CAPTION_ROWS:], axis=-1).sum() > 50
    assert not list(out.parent.glob(".video.*")), "the temporary file was left behind"


class ScoringAgent(KeepLaneAgent):
    """A stand-in for a learned agent: takes checkpoints / bf16, exposes last_scores, picks its best candidate."""

    name = "scoring"
    made: list = []

    def __init__(self, checkpoints: str, bf16: bool = False):
        ScoringAgent.made.append((checkpoints, bf16))

    def act(self, obs, info=None):
        self.last_scores = np.linspace(0.0, 1.0, len(obs["candidates"]))
        return int(np.argmax(self.last_scores))


def test_kwargs_reach_only_agents_that_take_them(monkeypatch):
    """--checkpoints / --bf16 reach the agents whose spec takes them (AgentSpec.takes), and no other."""
    spec = registry.AgentSpec("scoring", ScoringAgent, "test stand-in", takes=("checkpoints", "bf16"))
    monkeypatch.setitem(registry.REGISTRY, "scoring", spec)
    ScoringAgent.made.clear()
    assert isinstance(video.build_agent("keep_lane", checkpoints="ckpt", bf16=True), KeepLaneAgent)
    agent = video.build_agent("scoring", checkpoints="ckpt", bf16=True)
    assert isinstance(agent, ScoringAgent) and ScoringAgent.made == [("ckpt", True)]
    with pytest.raises(SystemExit, match="cannot make agent 'nope'"):
        video.build_agent("nope", checkpoints="ckpt")

    args = video.Args(agents="scoring,keep_lane", duration=1.0, checkpoints="elsewhere", config=json.dumps(TINY),
                      progress=False)
    frames, summary = video.record_side_by_side(args)
    assert len(frames) == 2 and [s["agent"] for s in summary] == ["scoring", "keep_lane"]
    assert ScoringAgent.made[-1] == ("elsewhere", False)
    assert all(0.0 <= s["EPDMS"] <= 1.0 and s["decisions"] == 2 for s in summary)


def test_an_agent_with_options_and_clear_errors(monkeypatch):
    """Agent texts take options (NAME?key=value); unknown names, bad options and contradicting configs fail before
    any episode, naming the agent."""
    spec = registry.AgentSpec("scoring", ScoringAgent, "test stand-in", takes=("checkpoints", "bf16"))
    monkeypatch.setitem(registry.REGISTRY, "scoring", spec)
    ScoringAgent.made.clear()
    video.build_agent("scoring?bf16=true", checkpoints="ckpt", bf16=False)
    assert ScoringAgent.made == [("ckpt", True)]  # the agent's own option wins over the runner's
    with pytest.raises(SystemExit, match="cannot make agent 'keep_lane[?]speed=3'.*speed"):
        video.build_agent("keep_lane?speed=3")
    with pytest.raises(SystemExit, match="no_such_module"):
        video.main(["--agents", "keep_lane,no_such_module:Agent", "--out", "x.gif"])
    with pytest.raises(SystemExit, match="needs the env config action_mode"):
        video.main(["--agents", "keep_lane", "--config", json.dumps({**TINY, "action_mode": "trajectory"}),
                    "--out", "x.gif", "--no-progress"])


def test_caption():
    assert video.caption("editwm", 3, 41, 0.91234, 0.5) == "editwm STEP 3 IDX 41 PRED 0.912 EPDMS 0.500"
    assert video.caption("constant_velocity", 0, None, None, 1.0, ended=True) == \
        "constant_velocity STEP 0 IDX - PRED - EPDMS 1.000 END"


def test_panel_draws_candidates_faintly_and_the_chosen_plan_on_top():
    env = gym.make("EditWM/Highway-v0", config=TINY)
    try:
        obs, info = env.reset(seed=0)
        u = env.unwrapped
        chosen = obs["candidates"][9]
        scores = np.linspace(0.0, 1.0, len(obs["candidates"]))
        faint = video.render_panel(env, obs, info, chosen, scores, faint=0.45)
        hidden = video.render_panel(env, obs, info, chosen, scores, faint=0.0)
        grey = video.render_panel(env, obs, info, chosen, None, faint=0.45)
        from editwm_env.core.scene import boxes_from_road

        boxes = boxes_from_road(u.world.road, exclude=u.world.ego)
        pose = info["ego_state_world"][:3]
        only_chosen = render_topdown(u.roadmap, pose, boxes, chosen=chosen)
        full = render_topdown(u.roadmap, pose, boxes, plans_ego=obs["candidates"], scores=scores, chosen=chosen)
    finally:
        env.close()
    assert np.array_equal(hidden, only_chosen)  # opacity 0: no candidates
    is_chosen = np.all(only_chosen == _CHOSEN, axis=-1)
    assert is_chosen.sum() > 100 and np.all(faint[is_chosen] == _CHOSEN)  # the chosen plan fully drawn
    cand = np.any(full != only_chosen, axis=-1) & ~is_chosen
    assert cand.sum() > 100
    assert np.all(np.abs(faint[cand].astype(int) - full[cand].astype(int)).sum(-1) > 0)  # blended, not opaque
    assert np.any(faint[cand] != grey[cand])  # coloured by the scores


@pytest.mark.parametrize("argv, message", [
    (["--out", "x.avi"], "must end in"),
    (["--scenario", "moon"], "unknown scenario"),
    (["--config", "[1]"], "JSON object"),
    (["--duration", "-1"], "--duration"),
])
def test_bad_arguments(argv, message):
    with pytest.raises(SystemExit, match=message):
        video.main(["--agents", "keep_lane", *argv])
