"""Record one agent's episode as a GIF or MP4 of the human-facing composite (``render_mode="rgb_array"``).

    python -m benchmarks.record --env EditWM/Highway-v0 --seed 0 --agent expert --out runs/episode.gif
    python -m benchmarks.record --agent random --steps 20 --fps 4 --out runs/random.mp4 --frame runs/last.png
    python -m benchmarks.record --agent 'my_pkg.my_module:MyAgent?speed=20' --out runs/mine.gif

Each frame is the top-down view (the 96 candidates coloured by score, red 0 -> green 1, the chosen plan in cyan,
the expert plan in magenta) above the four camera views. One frame after reset, then one per decision step.

Agents come from the registry (agents.registry): ``expert`` plays ``info["expert_plan"]`` in trajectory mode,
``random`` picks a random candidate, ``constant`` is the keep-lane, same-speed candidate (``keep_lane``); any other
registered name (``oracle``, ``constant_velocity``, the learned ``nofuture`` / ``normal_only`` / ``editwm`` with
``--checkpoints``) or your own ``package.module:Attribute[?key=value&...]`` works too. The env is made with the config
the agent states, merged with ``--config``. Frames and files come from editwm_env.render.record (written to a
temporary name beside ``--out`` and renamed when complete, so an interrupted run never leaves a truncated video).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

import editwm_env  # noqa: F401  (registers the environments)
from agents import Agent, AgentError, agent_spec, env_config_for
from agents import make_agent as _make
from agents.cli import run_cli
from editwm_env.render.record import FORMATS, RecordError, record_episode, write_png, write_video

__all__ = ["RecordArgs", "RecordError", "parse_args", "check_args", "make_agent", "record", "main", "AGENT_ALIASES"]

AGENT_ALIASES = {"constant": "keep_lane"}  # the names this command documents -> registered names


@dataclass(frozen=True)
class RecordArgs:
    """What to record."""

    env: str = "EditWM/Highway-v0"
    """Registered environment id."""
    seed: int = 0
    """Episode seed (also seeds the agent)."""
    agent: str = "expert"
    """expert, random, constant (keep lane, same speed), any registered agent, or package.module:Attribute."""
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
    checkpoints: str = "checkpoints/default"
    """Learned agents only: checkpoint root (encoder/, world_model/, scorer/)."""
    bf16: bool = False
    """Learned agents only: bfloat16 autocast in the world model."""


def parse_args(argv=None) -> RecordArgs:
    p = argparse.ArgumentParser(prog="python -m benchmarks.record", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--env", default=RecordArgs.env, help="registered environment id")
    p.add_argument("--seed", type=int, default=RecordArgs.seed, help="episode seed (also seeds the agent)")
    p.add_argument("--agent", default=RecordArgs.agent,
                   help="expert, random, constant (keep lane, same speed), any registered agent "
                        "(agents.available_agents()), or your own as package.module:Attribute[?key=value&...]")
    p.add_argument("--out", default=RecordArgs.out, help="output .gif, or .mp4 (needs imageio-ffmpeg)")
    p.add_argument("--fps", type=float, default=RecordArgs.fps, help="video frames per second (2 = real time)")
    p.add_argument("--steps", type=int, default=None, help="decision steps to record (default: the whole episode)")
    p.add_argument("--config", default=RecordArgs.config, help="JSON overrides of the environment config")
    p.add_argument("--frame", default=None, help="also save one frame as a PNG here")
    p.add_argument("--frame-index", type=int, default=RecordArgs.frame_index,
                   help="which frame --frame saves (0 = after reset, negative counts from the end)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True, help="show a progress bar")
    p.add_argument("--checkpoints", default=RecordArgs.checkpoints, help="learned agents only: checkpoint root")
    p.add_argument("--bf16", action=argparse.BooleanOptionalAction, default=False,
                   help="learned agents only: bfloat16 world model")
    args = RecordArgs(**vars(p.parse_args(argv)))
    try:
        check_args(args)
    except RecordError as e:
        p.error(str(e))
    return args


def check_args(args: RecordArgs) -> None:
    """Raise :class:`RecordError` on anything that would fail only after the episode has run (the agent is made
    once here: unknown names, your own agent's import or options, missing checkpoints)."""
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
    cfg = _overrides(args)
    try:
        env_config_for(make_agent(args.agent, args.checkpoints, args.bf16), cfg)
    except ValueError as e:  # EnvConfigConflict: --config contradicts what the agent needs
        raise RecordError(str(e)) from None


def _overrides(args: RecordArgs) -> dict:
    try:
        cfg = json.loads(args.config)
    except json.JSONDecodeError as e:
        raise RecordError(f"--config must be a JSON object: {e}") from None
    if not isinstance(cfg, dict):
        raise RecordError(f"--config must be a JSON object, got {type(cfg).__name__}")
    return cfg


def make_agent(name: str, checkpoints: str = RecordArgs.checkpoints, bf16: bool = False) -> Agent:
    """The agent this command records: ``name`` after :data:`AGENT_ALIASES`, from the registry; the learned
    planners get ``checkpoints`` / ``bf16``. RecordError when it cannot be made."""
    try:
        spec = agent_spec(AGENT_ALIASES.get(name, name))
        return _make(spec, **spec.select({"checkpoints": str(checkpoints), "bf16": bool(bf16)}))
    except (AgentError, FileNotFoundError, ValueError) as e:
        raise RecordError(f"{e}" if isinstance(e, AgentError) else f"cannot make agent {name!r}: {e}") from None


def record(args: RecordArgs) -> list[np.ndarray]:
    """Run one episode of ``args.agent`` and return its frames, (H, W, 3) uint8 each: after reset and after every
    step (at most ``args.steps``)."""
    agent = make_agent(args.agent, args.checkpoints, args.bf16)
    env = gym.make(args.env, config=env_config_for(agent, _overrides(args)), render_mode="rgb_array")
    try:
        agent.reset(args.seed)
        return record_episode(env, agent.act, seed=args.seed, steps=args.steps, progress=args.progress,
                              desc=f"record {args.env} {args.agent}")
    finally:
        env.close()


def main(argv=None) -> Path:
    args = parse_args(argv)
    frames = record(args)
    out = write_video(frames, args.out, args.fps)
    print(f"wrote {out} ({len(frames)} frames, {frames[0].shape[1]}x{frames[0].shape[0]} px, "
          f"{out.stat().st_size / 1e6:.2f} MB)")
    if args.frame is not None:
        try:
            frame = frames[args.frame_index]
        except IndexError:
            raise SystemExit(f"--frame-index {args.frame_index} is out of range for {len(frames)} frames") from None
        print(f"wrote {write_png(frame, args.frame)}")
    return out


if __name__ == "__main__":
    run_cli(main)
