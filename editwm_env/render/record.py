"""Record an episode as a GIF or MP4 of the human-facing composite (``render_mode="rgb_array"``).

    frames = record_episode(env, agent.act, seed=0)       # any callable (obs, info) -> action
    write_video(frames, "runs/episode.gif", fps=2.0)
    write_png(frames[-1], "runs/last.png")

Each frame is what ``env.render()`` returns: the top-down view (the 96 candidates coloured by score, red 0 -> green 1,
the chosen plan in cyan, the expert plan in magenta) above the four camera views. One frame after reset, then one per
decision step. Files are written to a temporary name beside the output and renamed when complete, so an interrupted
run never leaves a truncated video. The command line that picks an agent by name is ``python -m benchmarks.record``.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np
from tqdm import tqdm

__all__ = ["RecordError", "record_episode", "write_video", "write_png", "FORMATS"]

FORMATS = (".gif", ".mp4")


class RecordError(RuntimeError):
    """The recording cannot be made as asked (bad output path, missing video codec, no frames)."""


def record_episode(env, policy: Callable[[dict, dict], Any], seed: int | None = None, steps: int | None = None,
                   progress: bool = False, desc: str = "record") -> list[np.ndarray]:
    """Run one episode of ``env`` (made with ``render_mode="rgb_array"``) driven by ``policy(obs, info) -> action``
    and return its frames, (H, W, 3) uint8 each: after ``env.reset(seed=seed)`` and after every step, for at most
    ``steps`` decisions (None: until the episode ends). Resetting the policy's own state is the caller's job."""
    if getattr(env, "render_mode", None) != "rgb_array":
        raise RecordError(f"record_episode needs an env made with render_mode='rgb_array', got "
                          f"{getattr(env, 'render_mode', None)!r}")
    obs, info = env.reset(seed=seed)
    frames = [env.render()]
    limit = env.unwrapped.config.scene.decisions if steps is None else steps
    for _ in tqdm(range(limit), desc=desc, unit="step", disable=not progress):
        obs, _, terminated, truncated, info = env.step(policy(obs, info))
        frames.append(env.render())
        if terminated or truncated:
            break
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
