"""The learned planners as agents: NoFuture, Normal-only and EditWM (docs/DESIGN.md sections 5-6).

    agent = make_agent("editwm", checkpoints="checkpoints/default")   # or NoFutureAgent(...), NormalOnlyAgent(...)
    agent.reset(seed)
    index = agent.act(obs)          # an int in [0, 96): the candidate with the highest predicted EPDMS
    agent.last_scores               # np.float32 (96,): that decision's predicted EPDMS of every candidate
    agent.latency_summary()         # {"total"|"encode"|"world_model"|"scorer": {"mean", "p50", "p90", "n"}} [ms]

One decision (every 0.5 s, each adding exactly one new camera frame to ``obs["cameras"]`` (L = 4, V = 4, H, W, 3)):

1. **encode**: only the newest frame ``obs["cameras"][-1]`` goes through the frozen encoder; the tokens of the
   L - 1 earlier frames come from a cache (a deque of length L). On the first decision of an episode all L frames
   are encoded in one batched call.
2. **world model** (normal / editwm variants): the future tokens of all 96 candidates in one batched call.
3. **scorer**: nine logits per candidate -> predicted EPDMS; the action is ``argmax`` (ties: the lowest index).

Cache guard: the agent keeps the uint8 frames of its previous decision. The cache is used only when the L - 1
older frames of this observation equal the L - 1 newest of the previous one, byte for byte (a ~0.3 MB compare,
microseconds); otherwise (``act`` called without ``reset`` on a new episode, twice on one observation, after a
skipped step, ...) all L frames are re-encoded. The cached tokens are therefore always those of the very frames
in the observation (up to float rounding between batch sizes, < 1e-5). ``cache_hits`` / ``full_encodes`` count
the two paths.

The agent reads only ``obs`` (``privileged = False``; ``info`` is ignored). Timings: ``time.perf_counter`` around
the whole ``act`` and around each part, kept per episode (cleared by :meth:`PlannerAgent.reset`).

Latency benchmark (one Highway episode's first N decisions, cameras at the encoder's image size; the world model
in bfloat16 where the CPU multiplies it natively, else float32: ``--dtype auto``, the default)::

    python -m agents.editwm.agent --checkpoints checkpoints/default --variant editwm --decisions 20
"""

from __future__ import annotations

import os
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from agents.base import Agent, env_config_for
from agents.cli import run_cli
from agents.editwm import checkpoint
from agents.editwm.encoder import FrozenEncoder, encoder_camera
from agents.editwm.planner import (DTYPES, VARIANTS, Planner, encoder_path, scorer_path, world_model_bf16,
                                   world_model_path)
from agents.registry import variants

__all__ = ["PlannerAgent", "NoFutureAgent", "NormalOnlyAgent", "EditWMAgent", "AGENT_VARIANTS",
           "preflight", "GOAL_MS", "PARTS"]

GOAL_MS = 100.0  # per-decision latency goal [ms]
PARTS = ("total", "encode", "world_model", "scorer")
AGENT_VARIANTS = variants()
"""Agent name -> planner variant (agents.editwm.planner.VARIANTS), from the registry (agents.registry)."""

_ENCODER_HINT = ("train it with `python -m agents.train.encoder --data <data dir> --preset <preset> --out {out}` "
                 "(or point --checkpoints at a directory that holds encoder/, world_model/ and scorer/)")


def _missing(path: Path, what: str, command: str) -> FileNotFoundError:
    return FileNotFoundError(f"{path} not found: the {what}; {command}")


def _check_files(root: str | os.PathLike, variant: str) -> None:
    """FileNotFoundError naming the first missing checkpoint and the command that creates it."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"checkpoint directory {root} does not exist (expected encoder/encoder.safetensors, "
                                "world_model/editwm.safetensors and scorer/<variant>.safetensors under it; "
                                "the training stages agents.train.encoder, agents.train.world_model and "
                                "agents.train.scorer write them)")
    enc = encoder_path(root)
    if not enc.is_file():
        raise _missing(enc, "frozen encoder (stage 0)", _ENCODER_HINT.format(out=enc.parent))
    if variant != "nofuture" and not world_model_path(root).is_file():
        wm = world_model_path(root)
        raise _missing(wm, f"EditWM world model the {variant} planner needs (stages 1-2)",
                       f"train it with `python -m agents.train.world_model normal|calibrate|editwm ... --out "
                       f"{wm.parent}`")
    sc = scorer_path(root, variant)
    if not sc.is_file():
        raise _missing(sc, f"{variant} scorer (stage {3 if variant == 'nofuture' else 4})",
                       f"train it with `python -m agents.train.scorer {variant} --out {sc.parent}`")


def preflight(root: str | os.PathLike, variant: str, camera_hw: tuple[int, int] | None = None) -> dict:
    """Cheap checks before building agents (reads checkpoint headers only): the files exist, the encoder's token
    width / count match the scorer's and the world model's, and (if given) the env's camera (height, width)
    matches the encoder's image size. Returns the encoder checkpoint's config (its ``encoder`` section rebuilds the
    network). Raises FileNotFoundError / ValueError."""
    if variant not in VARIANTS:
        raise ValueError(f"planner variant must be one of {', '.join(VARIANTS)}; got {variant!r}")
    _check_files(root, variant)
    enc = checkpoint.load_config(encoder_path(root))
    if "encoder" not in enc:
        raise checkpoint.CheckpointError(f"{encoder_path(root)} is not an encoder checkpoint (no 'encoder' config)")
    e = enc["encoder"]
    d, tokens = e["d"], e["views"] * e["slots"]
    sc = checkpoint.load_config(scorer_path(root, variant))
    if "scorer" not in sc:
        raise checkpoint.CheckpointError(f"{scorer_path(root, variant)} is not a scorer checkpoint (no 'scorer')")
    if (sc["scorer"]["d"], sc["scorer"]["tokens"]) != (d, tokens):
        raise ValueError(f"the encoder ({encoder_path(root)}) gives {tokens} tokens of width {d}, but the {variant} "
                         f"scorer ({scorer_path(root, variant)}) expects {sc['scorer']['tokens']} of width "
                         f"{sc['scorer']['d']}: they were trained with different presets")
    if variant != "nofuture":
        wm = checkpoint.load_config(world_model_path(root))["model"]
        wm_tokens = wm.get("views", e["views"]) * wm.get("slots", e["slots"])
        if (wm["d"], wm_tokens) != (d, tokens):
            raise ValueError(f"the encoder ({encoder_path(root)}) gives {tokens} tokens of width {d}, but the world "
                             f"model ({world_model_path(root)}) expects {wm_tokens} of width {wm['d']}: they were "
                             "trained with different presets")
    if camera_hw is not None and tuple(camera_hw) != (e["height"], e["width"]):
        raise ValueError(_camera_message(tuple(camera_hw), (e["height"], e["width"]), encoder_path(root)))
    return enc


def _camera_message(got: tuple, want: tuple, path) -> str:
    return (f"the env renders {got[0]} x {got[1]} camera images but the encoder ({path}) was trained on "
            f"{want[0]} x {want[1]}: make the env with config {{\"camera\": {{\"height\": {want[0]}, "
            f"\"width\": {want[1]}}}}} (closed_loop: --config '{{\"camera\": {{\"height\": {want[0]}, "
            f"\"width\": {want[1]}}}}}')")


def _stats(ms: list[float]) -> dict:
    if not ms:
        return {"mean": float("nan"), "p50": float("nan"), "p90": float("nan"), "n": 0}
    a = np.asarray(ms, dtype=float)
    return {"mean": float(a.mean()), "p50": float(np.percentile(a, 50)), "p90": float(np.percentile(a, 90)),
            "n": int(a.size)}


class PlannerAgent(Agent):
    """A learned planner (frozen encoder + planner core) driving in candidate mode from the observation only.

    Args:
        variant: planner variant, 'nofuture', 'normal' or 'editwm' (the subclasses fix it).
        checkpoints: root directory with encoder/, world_model/ and scorer/ (see agents.editwm.planner).
        bf16: bfloat16 autocast in the world model (the encoder and scorer stay float32).
        threads: torch CPU threads to set (0: leave torch as it is).
    """

    action_mode = "candidate"
    privileged = False
    name = "planner"

    def __init__(self, variant: str = "editwm", checkpoints: str | os.PathLike = "checkpoints/default",
                 bf16: bool = False, threads: int = 0):
        if variant not in VARIANTS:
            raise ValueError(f"planner variant must be one of {', '.join(VARIANTS)}; got {variant!r}")
        if threads:
            torch.set_num_threads(int(threads))
        self.variant, self.checkpoints, self.bf16 = variant, str(checkpoints), bool(bf16)
        if type(self) is PlannerAgent:  # the agent name of its variant (the subclasses set it themselves)
            self.name = {v: k for k, v in AGENT_VARIANTS.items()}[variant]
        config = preflight(checkpoints, variant)  # clear errors before any weights are read
        enc_cfg = config["encoder"]
        self.camera = encoder_camera(config)  # the rig it was trained on
        self.encoder = FrozenEncoder.load(encoder_path(checkpoints))
        self.planner = Planner.load(checkpoints, variant, bf16=bf16)
        self.image_hw = (int(enc_cfg["height"]), int(enc_cfg["width"]))
        self.views = int(enc_cfg["views"])
        wm = self.planner.world_model
        self.history = wm.cfg.history if wm is not None else None  # L the world model expects (None: any)
        self.last_scores: np.ndarray | None = None
        self.cache_hits = self.full_encodes = 0
        self.reset()

    def env_config(self) -> dict:
        """Candidate mode, no privileged info, the cameras rendered as for the encoder's training data (image size,
        and e.g. a front field of view it was trained with)."""
        return {**super().env_config(), "render_cameras": True, "camera": dict(self.camera)}

    # -- episode state --------------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """New episode: clears the token cache and the latency lists (the planner itself is deterministic)."""
        self._tokens: deque | None = None  # deque of (N, d) tokens, oldest first
        self._frames: np.ndarray | None = None  # uint8 (L, V, H, W, 3) frames the cache holds
        self.latency: dict[str, list[float]] = {p: [] for p in PARTS}
        self.last_scores = None

    def _check_cameras(self, cams: np.ndarray) -> None:
        want = (self.views, *self.image_hw, 3)
        if cams.dtype != np.uint8 or cams.ndim != 5 or tuple(cams.shape[1:]) != want:
            if cams.ndim == 5 and cams.shape[1] == self.views and cams.shape[-1] == 3:
                raise ValueError(_camera_message(tuple(cams.shape[2:4]), self.image_hw, encoder_path(self.checkpoints)))
            raise ValueError(f"obs['cameras'] must be uint8 (L, {', '.join(map(str, want))}); got {cams.dtype} "
                             f"{tuple(cams.shape)}")
        if self.history is not None and cams.shape[0] != self.history:
            raise ValueError(f"obs['cameras'] holds {cams.shape[0]} frames but the world model expects "
                             f"L = {self.history}")
        if not cams.any():
            raise ValueError("obs['cameras'] is all black: the env was made with render_cameras=False, but a "
                             "learned planner needs the cameras (drop --no-cameras / render_cameras=False)")

    def encode_history(self, cams: np.ndarray) -> torch.Tensor:
        """History tokens (L, N, d) of ``cams`` uint8 (L, V, H, W, 3): the newest frame encoded and the rest from
        the cache when the cache holds exactly ``cams[:-1]``, else all L frames in one batched call."""
        L = cams.shape[0]
        reuse = (self._tokens is not None and self._frames is not None and self._frames.shape == cams.shape
                 and np.array_equal(self._frames[1:], cams[:-1]))
        if reuse:
            self._tokens.append(self.encoder.encode(torch.from_numpy(np.ascontiguousarray(cams[-1:])))[0])
            self.cache_hits += 1
        else:
            z = self.encoder.encode(torch.from_numpy(np.ascontiguousarray(cams)))  # (L, N, d)
            self._tokens = deque(z.unbind(0), maxlen=L)
            self.full_encodes += 1
        self._frames = cams.copy()
        return torch.stack(list(self._tokens))

    @torch.inference_mode()
    def act(self, obs: dict, info: dict | None = None) -> int:
        """The index of the candidate with the highest predicted EPDMS (lowest index on ties). Reads only
        ``obs``: ``info`` is ignored."""
        t0 = time.perf_counter()
        cams = np.asarray(obs["cameras"])
        self._check_cameras(cams)
        z_hist = self.encode_history(cams)[None]  # (1, L, N, d)
        t1 = time.perf_counter()
        ego = torch.as_tensor(np.asarray(obs["ego"], dtype=np.float32))[None]  # (1, 8)
        cand = torch.as_tensor(np.asarray(obs["candidates"], dtype=np.float32))[None]  # (1, K, 8, 3)
        futures = self.planner.futures(z_hist, ego, cand)  # (1, K, N, d) or None (nofuture)
        t2 = time.perf_counter()
        scores = self.planner.score(z_hist, ego, cand, futures=futures)["scores"][0]
        self.last_scores = scores.float().numpy().astype(np.float32, copy=True)
        action = int(np.argmax(self.last_scores))  # first maximum: the lowest index wins ties
        t3 = time.perf_counter()
        for part, dt in zip(PARTS, (t3 - t0, t1 - t0, t2 - t1, t3 - t2)):
            self.latency[part].append(1e3 * dt)
        return action

    def latency_summary(self) -> dict[str, dict]:
        """Per part ('total', 'encode', 'world_model', 'scorer'): mean / p50 / p90 [ms] and n over this episode's
        decisions (NaN before the first one)."""
        return {p: _stats(self.latency[p]) for p in PARTS}


class NoFutureAgent(PlannerAgent):
    """Scorer on the current scene only (stage 3)."""

    name = "nofuture"

    def __init__(self, checkpoints="checkpoints/default", bf16=False, threads=0):
        super().__init__("nofuture", checkpoints, bf16, threads)


class NormalOnlyAgent(PlannerAgent):
    """Scorer adapted on the Normal predictor's futures Z^N (stage 4)."""

    name = "normal_only"

    def __init__(self, checkpoints="checkpoints/default", bf16=False, threads=0):
        super().__init__("normal", checkpoints, bf16, threads)


class EditWMAgent(PlannerAgent):
    """Scorer adapted on EditWM's corrected futures Z^E (stage 4)."""

    name = "editwm"

    def __init__(self, checkpoints="checkpoints/default", bf16=False, threads=0):
        super().__init__("editwm", checkpoints, bf16, threads)



# ---------------------------------------------------------------------------------------------------- benchmark
@dataclass
class BenchArgs:
    """Per-decision latency of a learned planner on one Highway episode (cameras at the encoder's image size)."""

    checkpoints: str = "checkpoints/default"
    """Checkpoint root (encoder/, world_model/, scorer/)."""
    variant: str = "editwm"
    """Planner variant or agent name: nofuture, normal (normal_only), editwm."""
    decisions: int = 20
    """Decisions to time (the episode is made exactly this long; if it ends early in a collision, the next seeds'
    episodes continue the count)."""
    seed: int = 10_000
    """Seed of the (first) episode."""
    dtype: str = "auto"
    """World-model dtype: auto (bfloat16 where the CPU multiplies it natively -- AVX512-BF16 or AMX-BF16, read from
    /proc/cpuinfo -- else float32), fp32 or bf16 (bf16 moves the world model's test MSE by < 0.01 %)."""
    threads: int = 0
    """torch CPU threads (0: torch's default)."""
    scenario: str = "highway"
    """Scenario: a registered one (editwm_env.scenarios), e.g. highway, merge, two_way."""
    config: str = "{}"
    """JSON overrides of the environment config (the camera size is set from the encoder)."""


def main(argv=None) -> dict:
    import gymnasium as gym

    import editwm_env  # noqa: F401  (registers the environments)
    from agents.cli import dataclass_cli, parse_config
    from editwm_env.provenance import cpu_info

    args = dataclass_cli(BenchArgs, argv)
    variant = AGENT_VARIANTS.get(args.variant, args.variant)
    if variant not in VARIANTS:
        raise SystemExit(f"--variant must be one of {', '.join(VARIANTS)} (or {', '.join(AGENT_VARIANTS)}); "
                         f"got {args.variant!r}")
    if args.decisions < 1:
        raise SystemExit("--decisions must be >= 1")
    from editwm_env.scenarios import ENV_ID_BY_NAME as ids
    if args.scenario not in ids:
        raise SystemExit(f"unknown scenario {args.scenario!r}; available: {', '.join(ids)}")
    if args.dtype not in DTYPES:
        raise SystemExit(f"--dtype must be one of {', '.join(DTYPES)}; got {args.dtype!r}")
    bf16 = world_model_bf16(args.dtype)
    cpu = cpu_info()
    if bf16 and cpu["bf16_native"] is not True:
        print(f"warning: --dtype bf16 on a CPU without native bfloat16 ({cpu['model']}): expect it 7-12x slower "
              f"than fp32", file=sys.stderr)
    if os.environ.get("OMP_WAIT_POLICY", "").upper() == "PASSIVE" and args.threads != 1:
        print("warning: OMP_WAIT_POLICY=PASSIVE puts the torch threads to sleep after each of the world model's "
              "small parallel ops, and waking them costs: measured +20-34 ms a decision on 2 threads (AMD EPYC); "
              "unset it for latency figures (it helps throughput on busy cores, not latency)", file=sys.stderr)
    try:
        agent = PlannerAgent(variant, args.checkpoints, bf16, args.threads)
    except (FileNotFoundError, ValueError, checkpoint.CheckpointError) as e:
        raise SystemExit(str(e)) from e
    cfg = parse_config(args.config)
    cfg.setdefault("scene", {})["duration"] = 0.5 * args.decisions
    try:
        cfg = env_config_for(agent, cfg)
    except ValueError as e:
        raise SystemExit(str(e)) from e
    env = gym.make(ids[args.scenario], config=cfg)
    times: dict[str, list[float]] = {p: [] for p in PARTS}
    cached, env_ms, seeds = [], [], []
    while len(cached) < args.decisions:
        seed = args.seed + len(seeds)
        seeds.append(seed)
        agent.reset(seed)
        obs, _ = env.reset(seed=seed)
        while len(cached) < args.decisions:
            full = agent.full_encodes
            a = agent.act(obs)
            cached.append(agent.full_encodes == full)
            t0 = time.perf_counter()
            obs, _, term, trunc, _ = env.step(a)
            env_ms.append(1e3 * (time.perf_counter() - t0))
            if term or trunc:
                break
        for p in PARTS:
            times[p] += agent.latency[p]
    env.close()
    summary = {p: _stats(times[p]) for p in PARTS}
    steady = _stats([t for t, c in zip(times["total"], cached) if c])  # only the newest frame encoded
    print(f"{agent.name} ({variant}) from {args.checkpoints}: {summary['total']['n']} decisions on {args.scenario} "
          f"seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}, cameras {agent.image_hw[0]} x "
          f"{agent.image_hw[1]}, torch threads {torch.get_num_threads()}, world model {'bf16' if bf16 else 'fp32'} "
          f"(--dtype {args.dtype}), CPU {cpu['model']} (native bf16: {cpu['bf16_native']}); "
          f"{len(cached) - sum(cached)} decision(s) encoded all L frames, {sum(cached)} only the newest"
          + (f" (episodes ended early, in collisions: {len(seeds)} episodes)" if len(seeds) > 1 else ""))
    print(f"{'part':26s} {'mean':>8s} {'p50':>8s} {'p90':>8s}  [ms]")
    rows = [*((p, summary[p]) for p in PARTS[1:]), ("total", summary["total"]),
            ("total (cached decisions)", steady), ("env.step (for scale)", _stats(env_ms))]
    for label, st in rows:
        print(f"{label:26s} {st['mean']:8.2f} {st['p50']:8.2f} {st['p90']:8.2f}")
    total = summary["total"]
    print(f"goal {GOAL_MS:.0f} ms/decision: mean {total['mean'] / GOAL_MS:.2f}x, p90 {total['p90'] / GOAL_MS:.2f}x "
          f"of the goal ({'meets' if total['p90'] <= GOAL_MS else 'misses'} it at p90)")
    return {**summary, "cached": steady, "env_step": _stats(env_ms), "seeds": seeds}

if __name__ == "__main__":
    run_cli(main)
