"""Recording an episode: editwm_env.render.record takes any policy; the real command (benchmarks.record) on a tiny
configuration writes a readable video and PNG."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import gymnasium as gym
import imageio.v3 as iio
import numpy as np
import pytest

from benchmarks import record
from editwm_env.render.record import RecordError, record_episode, write_video

TINY = json.dumps({"scene": {"vehicles": 4, "duration": 5.0, "warmup": 1.5}, "camera": {"height": 16, "width": 32}})


def test_records_a_gif_with_one_frame_per_step(tmp_path):
    out = tmp_path / "sub" / "episode.gif"
    png = tmp_path / "frame.png"
    record.main(["--env", "EditWM/Highway-v0", "--seed", "0", "--agent", "expert", "--out", str(out), "--steps", "3",
                 "--fps", "4", "--config", TINY, "--frame", str(png), "--frame-index", "1", "--no-progress"])
    frames = iio.imread(out, index=None)
    assert frames.shape[0] == 4  # after reset + 3 steps
    assert frames.ndim == 4 and frames.shape[-1] in (3, 4) and frames.dtype == np.uint8
    assert frames.std() > 10  # a picture, not a blank
    assert iio.immeta(out)["duration"] == pytest.approx(250, abs=1)  # [ms] per frame at 4 fps
    still = iio.imread(png)
    assert still.shape[:2] == frames.shape[1:3]
    assert not list(tmp_path.glob("**/.episode.*")), "the temporary file was left behind"


@pytest.mark.parametrize("agent", ["random", "constant"])
def test_other_agents_record(tmp_path, agent):
    out = tmp_path / f"{agent}.gif"
    record.main(["--agent", agent, "--out", str(out), "--steps", "2", "--config", TINY, "--no-progress"])
    assert iio.imread(out, index=None).shape[0] == 3


def test_constant_is_the_keep_lane_same_speed_candidate():
    from agents.baselines import KEEP_LANE_SAME_SPEED

    from editwm_env.core.candidates import LATERAL_MODES

    agent = record.make_agent("constant")
    assert agent.act({"candidates": np.zeros((96, 8, 3))}) == KEEP_LANE_SAME_SPEED == 9
    assert LATERAL_MODES[KEEP_LANE_SAME_SPEED // 16] == "keep"


def test_episode_end_stops_early(tmp_path):
    cfg = json.dumps({"scene": {"vehicles": 2, "duration": 1.0}, "camera": {"height": 16, "width": 32}})
    frames = record.record(record.RecordArgs(agent="expert", config=cfg, steps=50, progress=False))
    assert len(frames) == 3  # 1 s = 2 decisions, then truncated


def test_record_episode_takes_any_policy():
    """The library function needs no agent: a plain callable (obs, info) -> action drives; steps bounds it."""
    env = gym.make("EditWM/Highway-v0", config=json.loads(TINY), render_mode="rgb_array")
    seen = []

    def policy(obs, info):
        seen.append(obs["candidates"].shape)
        return 9  # keep lane, same speed

    try:
        frames = record_episode(env, policy, seed=0, steps=2)
        h, w = env.render().shape[:2]
    finally:
        env.close()
    assert len(frames) == 3 and seen == [(96, 8, 3)] * 2  # frames after reset + one per step; one call per step
    assert all(f.shape == (h, w, 3) and f.dtype == np.uint8 for f in frames)
    assert not np.array_equal(frames[0], frames[-1])  # the scene moved


def test_record_episode_needs_an_rgb_array_env():
    env = gym.make("EditWM/Highway-v0", config=json.loads(TINY))
    try:
        with pytest.raises(RecordError, match="render_mode='rgb_array'"):
            record_episode(env, lambda obs, info: 9, seed=0, steps=1)
    finally:
        env.close()
    with pytest.raises(RecordError, match="no frames"):
        write_video([], "x.gif", 2.0)


def test_editwm_env_imports_nothing_from_agents():
    """The library side of recording (and editwm_env as a whole) does not depend on agents/."""
    code = ("import sys, editwm_env, editwm_env.render.record; "
            "assert not [m for m in sys.modules if m == 'agents' or m.startswith('agents.')], "
            "[m for m in sys.modules if m.startswith('agents')]")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)  # hang guard
    assert r.returncode == 0, r.stderr[-2000:]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--out", "x.avi"], "must end in .gif or .mp4"),
        (["--agent", "nobody"], "unknown agent 'nobody'"),
        (["--agent", "no_such_pkg.mod:Agent"], "cannot import module 'no_such_pkg.mod'"),
        (["--agent", "random", "--config", '{"action_mode": "trajectory"}'], "needs the env config action_mode"),
        (["--env", "EditWM/Nowhere-v0"], "unknown environment"),
        (["--config", "{not json"], "must be a JSON object"),
        (["--fps", "0"], "--fps must be > 0"),
        (["--frame", "x.jpg"], "must be a .png"),
    ],
)
def test_clear_errors(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        record.parse_args(argv)
    assert e.value.code == 2
    assert message in capsys.readouterr().err


def test_mp4_needs_imageio_ffmpeg(tmp_path, capsys):
    if importlib.util.find_spec("imageio_ffmpeg") is not None:
        out = tmp_path / "e.mp4"
        record.main(["--out", str(out), "--steps", "1", "--config", TINY, "--no-progress"])
        assert iio.imread(out, index=None).shape[0] == 2
    else:
        with pytest.raises(SystemExit):
            record.parse_args(["--out", str(tmp_path / "e.mp4")])
        assert "pip install imageio-ffmpeg" in capsys.readouterr().err


def test_help_runs_as_a_module():
    r = subprocess.run([sys.executable, "-m", "benchmarks.record", "--help"], capture_output=True, text=True,
                       timeout=600)  # a hang guard only
    assert r.returncode == 0 and "--agent" in r.stdout and "--fps" in r.stdout
