"""Side-by-side video of one episode driven by several agents (same scenario, same seed, one env each).

    python -m benchmarks.video --agents editwm,normal_only --scenario highway --seed 0 --out runs/video.gif
    python -m benchmarks.video --agents keep_lane,constant_velocity --duration 5 --out runs/baselines.mp4

One frame per decision step (0.5 s). Each panel is the top-down view of its agent's env (editwm_env.render.topdown) above
its four camera views: the 96 candidates drawn faintly, coloured by the agent's own predicted scores where the agent
exposes ``last_scores`` ((96,) numpy, red 0 -> green 1; grey otherwise), the chosen plan highlighted (cyan), and a
caption: agent, decision step, chosen candidate index, its predicted score, and the running EPDMS (mean over the
decisions so far of the executed plan's true EPDMS, the closed-loop runner's number). A panel whose episode has ended
(collision or time limit) keeps its last picture, marked END.

Agents come from the registry (agents.registry): registered names or your own ``package.module:Attribute[?k=v&...]``;
``--checkpoints`` and ``--bf16`` reach only those whose spec takes them (``AgentSpec.takes``: the learned nofuture /
normal_only / editwm agents). Envs are made as benchmarks.closed_loop makes them (the config each agent states, merged
with ``--config``; the cameras always on). The video is written by editwm_env.render.record.write_video: a .gif, or a
.mp4 where imageio-ffmpeg is installed (pip install -e '.[video]').
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from agents import AgentError, EnvConfigConflict, agent_spec, make_agent
from agents.cli import dataclass_cli, parse_config, parse_list, run_cli
from editwm_env.render.record import FORMATS, write_video
from editwm_env.core.scene import boxes_from_road
from editwm_env.render.topdown import compose, render_topdown

__all__ = ["Args", "build_agent", "caption", "render_panel", "record_side_by_side", "main"]

DECISION_DT = 0.5  # [s] per decision step (2 Hz)
GAP = 4  # [px] dark column between panels
_GAP_COLOUR = np.array([24, 24, 28], dtype=np.uint8)


@dataclass
class Args:
    """Record one episode of several agents side by side."""

    agents: str = "editwm,normal_only"
    """Comma-separated agents (registered names or package.module:Attribute[?k=v&...]), one panel each, left to
    right."""
    scenario: str = "highway"
    """highway, merge or two_way."""
    seed: int = 0
    """Episode seed, the same for every agent (also seeds the agents)."""
    out: str = "runs/video.gif"
    """Output file: .gif, or .mp4 (needs imageio-ffmpeg)."""
    duration: float = 0.0
    """Seconds of driving to record (0: the whole episode); one frame per 0.5 s decision."""
    fps: float = 2.0
    """Frames per second of the video (2 = real time)."""
    checkpoints: str = "checkpoints/default"
    """Checkpoint root of the learned agents (passed to the agents whose spec takes it)."""
    bf16: bool = False
    """bfloat16 world model for the learned agents (passed to the agents whose spec takes it)."""
    config: str = "{}"
    """JSON overrides of the environment config, e.g. '{"scene": {"vehicles": 10}}'."""
    faint: float = 0.45
    """Opacity of the candidate plans (0: hidden, 1: fully drawn)."""
    expert: bool = False
    """Also draw the expert plan (magenta)."""
    progress: bool = True
    """Show a progress bar."""


def parse_args(argv=None) -> Args:
    return dataclass_cli(Args, argv, __doc__)


# ---------------------------------------------------------------------------------------------------- agents
def build_agent(name: str, **runner_options: Any):
    """The agent of the text ``name`` (agents.registry); of ``runner_options`` (checkpoints=, bf16=) it gets those its
    spec takes (the learned planners), the others (baselines, your own agents) none. SystemExit naming the agent when
    it cannot be made (unknown name, import failure, bad options, missing checkpoints)."""
    try:
        spec = agent_spec(name)
        return make_agent(spec, **spec.select(runner_options))
    except (AgentError, FileNotFoundError, ValueError) as e:
        raise SystemExit(f"cannot make agent {name!r}: {e}") from e


# ---------------------------------------------------------------------------------------------------- one panel
def caption(name: str, step: int, index: int | None, predicted: float | None, running_epdms: float,
            ended: bool = False) -> str:
    """The one-line caption of a panel (the top-down font has A-Z, 0-9 and a little punctuation)."""
    idx = "-" if index is None else str(index)
    pred = "-" if predicted is None or not np.isfinite(predicted) else f"{predicted:.3f}"
    text = f"{name} STEP {step} IDX {idx} PRED {pred} EPDMS {running_epdms:.3f}"
    return text + (" END" if ended else "")


def _scores_of(agent, k: int) -> np.ndarray | None:
    """The agent's ``last_scores`` as (K,) float, or None where it exposes none (or of another shape)."""
    s = getattr(agent, "last_scores", None)
    if s is None:
        return None
    s = np.asarray(s, dtype=np.float64).reshape(-1)
    return s if s.shape == (k,) else None


def render_panel(env, obs: dict, info: dict, chosen: np.ndarray, scores: np.ndarray | None, faint: float = 0.45,
                 show_expert: bool = False) -> np.ndarray:
    """Top-down view (h, w, 3) uint8 of ``env``'s current state: the candidates ``obs["candidates"]`` (K, 8, 3)
    blended in at opacity ``faint`` and coloured by ``scores`` (K,) (grey when None), the chosen (8, 3) plan fully
    drawn on top (and the expert plan with ``show_expert``)."""
    u = env.unwrapped
    pose = np.asarray(info["ego_state_world"], dtype=np.float64)[:3]
    boxes = boxes_from_road(u.world.road, exclude=u.world.ego)
    expert = info["expert_plan"] if show_expert else None
    base = render_topdown(u.roadmap, pose, boxes)
    cands = render_topdown(u.roadmap, pose, boxes, plans_ego=obs["candidates"], scores=scores)
    front = render_topdown(u.roadmap, pose, boxes, chosen=chosen, expert=expert)
    out = base.astype(np.float64)
    drawn = np.any(cands != base, axis=-1)  # candidate pixels
    out[drawn] = (1.0 - faint) * out[drawn] + faint * cands[drawn]
    top = np.any(front != base, axis=-1)  # chosen (and expert) pixels, fully opaque
    out[top] = front[top]
    return (out + 0.5).astype(np.uint8)


def _hstack(tiles: list[np.ndarray]) -> np.ndarray:
    h = max(t.shape[0] for t in tiles)
    parts = []
    for i, t in enumerate(tiles):
        if t.shape[0] < h:
            t = np.concatenate([t, np.broadcast_to(_GAP_COLOUR, (h - t.shape[0], t.shape[1], 3))])
        if i:
            parts.append(np.broadcast_to(_GAP_COLOUR, (h, GAP, 3)))
        parts.append(t)
    return np.ascontiguousarray(np.concatenate(parts, axis=1))


@dataclass
class _Panel:
    name: str
    agent: Any
    env: Any
    obs: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    epdms: list = field(default_factory=list)
    done: bool = False
    last: tuple | None = None  # (top-down, cameras, caption) of the latest frame


def record_side_by_side(args: Args) -> tuple[list[np.ndarray], list[dict]]:
    """Run the episode of every agent and return the frames ((H, W, 3) uint8, one per decision) and, per agent, a
    summary {agent, decisions, EPDMS (running mean at the end), ended}."""
    from benchmarks.closed_loop import make_env

    names = parse_list(args.agents, "--agents", item="agent")
    overrides = parse_config(args.config)
    panels = []
    try:
        for name in names:
            agent = build_agent(name, checkpoints=args.checkpoints, bf16=args.bf16)
            try:
                env = make_env(args.scenario, agent, overrides, cameras=True)
            except EnvConfigConflict as e:
                raise SystemExit(f"agent {name!r}: {e}") from e
            panels.append(_Panel(name, agent, env))
        for p in panels:
            p.agent.reset(args.seed)
            p.obs, p.info = p.env.reset(seed=args.seed)
        limit = panels[0].env.unwrapped.config.scene.decisions
        steps = limit if args.duration <= 0 else min(limit, int(round(args.duration / DECISION_DT)))
        frames = []
        for t in tqdm(range(steps), desc=f"video {args.scenario} seed {args.seed}", unit="step",
                      disable=not args.progress):
            for p in panels:
                if p.done:
                    continue
                action = p.agent.act(p.obs, p.info)
                cands = p.obs["candidates"]
                if np.ndim(action) == 0:
                    index, chosen = int(action), cands[int(action)]
                else:
                    index, chosen = None, np.asarray(action, dtype=np.float64)
                scores = _scores_of(p.agent, len(cands))
                top = render_panel(p.env, p.obs, p.info, chosen, scores, args.faint, args.expert)
                cameras = p.obs["cameras"][-1]  # (4, H, W, 3) at decision time
                p.obs, _, terminated, truncated, p.info = p.env.step(action)
                p.epdms.append(float(p.info["metrics"]["EPDMS"]))
                p.done = bool(terminated or truncated)
                predicted = None if scores is None or index is None else float(scores[index])
                p.last = (top, cameras, caption(p.name, t, index, predicted, float(np.mean(p.epdms)), p.done))
            frames.append(_hstack([compose(top, cams, title=text) for top, cams, text in (p.last for p in panels)]))
            if all(p.done for p in panels):
                break
        summary = [{"agent": p.name, "decisions": len(p.epdms), "EPDMS": float(np.mean(p.epdms)) if p.epdms else
                    float("nan"), "ended": p.done} for p in panels]
        return frames, summary
    finally:
        for p in panels:
            p.env.close()


def check_args(args: Args) -> None:
    """Fail before any episode runs on what would only fail at the end."""
    from benchmarks.closed_loop import SCENARIO_IDS

    suffix = Path(args.out).suffix.lower()
    if suffix not in FORMATS:
        raise SystemExit(f"--out must end in {' or '.join(FORMATS)}, got {args.out!r}")
    if suffix == ".mp4" and importlib.util.find_spec("imageio_ffmpeg") is None:
        raise SystemExit("writing .mp4 needs imageio-ffmpeg: pip install -e '.[video]' (or pip install "
                         "imageio-ffmpeg); or write a .gif")
    if args.scenario not in SCENARIO_IDS:
        raise SystemExit(f"unknown scenario {args.scenario!r}; available: {', '.join(SCENARIO_IDS)}")
    parse_list(args.agents, "--agents", item="agent")  # SystemExit when empty
    if not args.fps > 0 or args.duration < 0 or not 0.0 <= args.faint <= 1.0:
        raise SystemExit(f"need --fps > 0, --duration >= 0 and --faint in [0, 1]; got {args.fps}, {args.duration}, "
                         f"{args.faint}")
    parse_config(args.config)  # SystemExit unless a JSON object


def main(argv=None) -> Path:
    args = parse_args(argv)
    check_args(args)
    frames, summary = record_side_by_side(args)
    out = write_video(frames, args.out, args.fps)
    print(f"wrote {out} ({len(frames)} frames, {frames[0].shape[1]}x{frames[0].shape[0]} px, "
          f"{out.stat().st_size / 1e6:.2f} MB)")
    for s in summary:
        print(f"  {s['agent']:18s} {s['decisions']:3d} decisions, running EPDMS {s['EPDMS']:.3f}"
              + ("  (episode ended)" if s["ended"] else ""))
    return out


if __name__ == "__main__":
    run_cli(main)
