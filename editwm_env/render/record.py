"""Record an episode as a GIF or MP4 of the human-facing composite (``render_mode="rgb_array"``).

    python -m editwm_env.render.record --env EditWM/Highway-v0 --seed 0 --agent expert --out runs/episode.gif
    python -m editwm_env.render.record --agent random --steps 20 --fps 4 --out runs/random.mp4 --frame runs/last.png

Each frame is the top-down view (the 96 candidates coloured by score, red 0 -> green 1, the chosen plan in cyan,
the expert plan in magenta) above the four camera views. One frame after reset, then one per decision step.

Agents come from :mod:`agents.baselines`: ``expert`` plays ``info["expert_plan"]`` in trajectory mode,
``random`` picks a random candidate, ``constant`` the keep-lane, same-speed candidate; any other baseline name
(``oracle``, ``keep_lane``, ``constant_velocity``) works too. The file is written to a temporary name beside
``--out`` and renamed when complete, so an interrupted run never leaves a truncated video.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import editwm_env  # noqa: F401  (registers the environments)

__all__ = ["RecordArgs", "RecordError", "record_episode", "write_video", "write_png", "main", "AGENT_ALIASES",
           "FORMATS"]

AGENT_ALIASES = {"constant": "keep_lane"}  # the names this command documents -> agents.BASELINES names
FORMATS = (".gif", ".mp4")


class RecordError(RuntimeError):
    """The recording cannot be made as asked (bad output path, missing video codec, unknown agent)."""


@dataclass(frozen=True)
class RecordArgs:
    """What to record."""

    env: str = "EditWM/Highway-v0"
    """Registered environment id."""
    seed: int = 0
    """Episode seed (also seeds the agent)."""
    agent: str = "expert"
    """expert, random, constant (keep lane, same speed), or any agents.BASELINES name."""
    out: str = "runs/episode.gif"
    """Output file: .gif, or .mp4 (needs imageio-ffmpeg: pip install imageio-ffmpeg)."""
    fps: float = 2.0
    """Frames per second of the video (2 = real time: one frame per 0.5 s decision)."""
    steps: int | None = None
    """Decision steps to record (default: the whole episode)."""
    config: str = "{}"
    """JSON overrides of the environment config, e.g. '{"scene": {"vehicles": 10}}'."""
    frame: str | None = None
    """Also save one frame as a PNG here."""
    frame_index: int = -1
    """Which frame --frame saves (0 = after reset; negative counts from the end)."""
    progress: bool = True
    """Show a progress bar."""


def parse_args(argv=None) -> RecordArgs:
    p = argparse.ArgumentParser(prog="python -m editwm_env.render.record", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--env", default=RecordArgs.env, help="registered environment id")
    p.add_argument("--seed", type=int, default=RecordArgs.seed, help="episode seed (also seeds the agent)")
    p.add_argument("--agent", default=RecordArgs.agent,
                   help="expert, random, constant (keep lane, same speed), or any agents.BASELINES name")
    p.add_argument("--out", default=RecordArgs.out, help="output .gif, or .mp4 (needs imageio-ffmpeg)")
    p.add_argument("--fps", type=float, default=RecordArgs.fps, help="video frames per second (2 = real time)")
    p.add_argument("--steps", type=int, default=None, help="decision steps to record (default: the whole episode)")
    p.add_argument("--config", default=RecordArgs.config, help="JSON overrides of the environment config")
    p.add_argument("--frame", default=None, help="also save one frame as a PNG here")
    p.add_argument("--frame-index", type=int, default=RecordArgs.frame_index,
                   help="which frame --frame saves (0 = after reset, negative counts from the end)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True, help="show a progress bar")
    ns = p.parse_args(argv)
    args = RecordArgs(**vars(ns))
    try:
        check_args(args)
    except RecordError as e:
        p.error(str(e))
    return args


def check_args(args: RecordArgs) -> None:
    """Raise :class:`RecordError` on anything that would fail only after the episode has run."""
    suffix = Path(args.out).suffix.lower()
    if suffix not in FORMATS:
        raise RecordError(f"--out must end in {' or '.join(FORMATS)}, got {args.out!r}")
    if suffix == ".mp4" and importlib.util.find_spec("imageio_ffmpeg") is None:
        raise RecordError("writing .mp4 needs the ffmpeg plugin of imageio: pip install imageio-ffmpeg "
                          "(or pip install -e '.[video]'); or write a .gif")
    if args.frame is not None and Path(args.frame).suffix.lower() != ".png":
        raise RecordError(f"--frame must be a .png path, got {args.frame!r}")
    if not args.fps > 0:
        raise RecordError(f"--fps must be > 0, got {args.fps}")
    if args.steps is not None and args.steps < 0:
        raise RecordError(f"--steps must be >= 0, got {args.steps}")
    if args.env not in gym.registry:
        ids = sorted(k for k in gym.registry if k.startswith("EditWM/"))
        raise RecordError(f"unknown environment {args.env!r}; registered: {', '.join(ids)}")
    try:
        cfg = json.loads(args.config)
    except json.JSONDecodeError as e:
        raise RecordError(f"--config must be a JSON object: {e}") from None
    if not isinstance(cfg, dict):
        raise RecordError(f"--config must be a JSON object, got {type(cfg).__name__}")
    make_agent(args.agent)


def make_agent(name: str):
    """A baseline agent by the name this command accepts."""
    from agents import BASELINES
    from agents import make_agent as make

    key = AGENT_ALIASES.get(name, name)
    if key not in BASELINES:
        names = sorted(set(BASELINES) | set(AGENT_ALIASES))
        raise RecordError(f"unknown agent {name!r}; available: {', '.join(names)}")
    return make(key)


def record_episode(args: RecordArgs) -> list[np.ndarray]:
    """Run one episode and return its frames, (H, W, 3) uint8 each: after reset and after every step."""
    agent = make_agent(args.agent)
    cfg = json.loads(args.config)
    cfg["action_mode"] = agent.action_mode
    if agent.privileged:
        cfg["privileged_info"] = True
    env = gym.make(args.env, config=cfg, render_mode="rgb_array")
    try:
        agent.reset(args.seed)
        obs, info = env.reset(seed=args.seed)
        frames = [env.render()]
        limit = env.unwrapped.config.scene.decisions if args.steps is None else args.steps
        for _ in tqdm(range(limit), desc=f"record {args.env} {args.agent}", unit="step", disable=not args.progress):
            obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
            frames.append(env.render())
            if terminated or truncated:
                break
    finally:
        env.close()
    return frames


@contextlib.contextmanager
def _replacing(out: Path, suffix: str):
    """Yield a temporary path beside ``out``; on success it replaces ``out`` (with the usual file permissions), on
    failure it is removed."""
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.stem}.", suffix=suffix, dir=out.parent)
    os.close(fd)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private (0600)
        os.replace(tmp, out)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def write_video(frames: list[np.ndarray], out: str | Path, fps: float) -> Path:
    """Write ``frames`` (each (H, W, 3) uint8) to ``out`` (.gif or .mp4) via a temporary file and a rename."""
    import imageio.v3 as iio

    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in FORMATS:
        raise RecordError(f"output must end in {' or '.join(FORMATS)}, got {str(out)!r}")
    if suffix == ".mp4" and importlib.util.find_spec("imageio_ffmpeg") is None:
        raise RecordError("writing .mp4 needs imageio-ffmpeg: pip install imageio-ffmpeg; or write a .gif")
    if not frames:
        raise RecordError("no frames to write")
    stack = np.stack(frames)
    if stack.dtype != np.uint8 or stack.ndim != 4 or stack.shape[-1] != 3:
        raise RecordError(f"frames must be (H, W, 3) uint8, got {stack.shape[1:]} {stack.dtype}")
    with _replacing(out, suffix) as tmp:
        if suffix == ".gif":
            iio.imwrite(tmp, stack, extension=".gif", duration=1000.0 / fps, loop=0)  # duration per frame [ms]
        else:
            h, w = stack.shape[1:3]
            stack = np.pad(stack, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)))  # H.264 wants even sizes
            iio.imwrite(tmp, stack, plugin="FFMPEG", extension=".mp4", fps=fps, codec="libx264",
                        macro_block_size=1)
    return out


def write_png(frame: np.ndarray, out: str | Path) -> Path:
    """Write one (H, W, 3) uint8 frame as a PNG (temporary file + rename)."""
    import imageio.v3 as iio

    out = Path(out)
    with _replacing(out, ".png") as tmp:
        iio.imwrite(tmp, frame, extension=".png")
    return out


def main(argv=None) -> Path:
    args = parse_args(argv)
    frames = record_episode(args)
    out = write_video(frames, args.out, args.fps)
    size = out.stat().st_size
    print(f"wrote {out} ({len(frames)} frames, {frames[0].shape[1]}x{frames[0].shape[0]} px, "
          f"{size / 1e6:.2f} MB)")
    if args.frame is not None:
        try:
            frame = frames[args.frame_index]
        except IndexError:
            raise SystemExit(f"--frame-index {args.frame_index} is out of range for {len(frames)} frames") from None
        print(f"wrote {write_png(frame, args.frame)}")
    return out


if __name__ == "__main__":
    try:
        main()
    except RecordError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
