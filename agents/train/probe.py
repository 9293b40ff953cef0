"""Linear probes: do the frozen encoder's tokens carry the traffic a planner needs?

    python -m agents.train.probe --checkpoint checkpoints/default/encoder --frames runs/probe/frames.npz

The expert drives ``--episodes`` episodes per scenario on held-out seeds (the collection's test split, 9000 ..; the
encoder trains on the fit split). At every decision the newest camera frame is kept with the **traffic facts** read
from the simulator at that instant (:mod:`agents.data.facts`: per view, whether a vehicle is in view, the nearest
one's distance and closing speed; front and rear, the bumper gap to the vehicle ahead / behind in the ego lane
(``ahead_gap``, the issue's goal quantity); front, lane occupancy).

A fact's probe reads the tokens of its own view (the 16 slot tokens of camera c are tokens 16c .. 16c+15:
flattened, "tokens"; and their mean and max over slots, "pooled", which does not depend on which slot holds what;
and "sorted": each frame's slots ordered by their projection on the fit frames' first principal component, then
flattened, order-free yet keeping every slot) and is a ridge regression on standardised tokens, its penalty chosen by cross-validation over the probe-fit
episodes; scores are on the other episodes (episodes alternate fit / eval per scenario, so they share no frame).
Continuous facts report R^2 (on the frames where the fact exists, e.g. a vehicle ahead within range); yes/no facts
the ROC AUC of the probe's output (0.5 = chance; unlike an accuracy it is not fooled by a rare class). The same
probe on the view's pixels (area-averaged by ``--pixel-factor``, 4 by default) is the reference: a token probe far
below the pixel probe means the encoder threw the fact away.

Writes ``probe.json`` (every number, the provenance) and ``probe.png`` (true vs predicted front gap, the score of
every fact from tokens, pooled tokens and pixels), and prints the table with the goal: R^2 >= 0.8 for
``ahead_gap`` from the front view's (flattened) tokens. ``--frames runs/probe/frames.npz`` keeps the driven frames
and facts, so that probing another encoder of the same image size on the same frames skips the driving.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from agents.cli import dataclass_cli, parse_scenarios, run_cli
from agents.data.facts import FACT_RANGE, FACTS, VIEWS, world_facts

__all__ = ["Args", "FACTS", "GOAL", "ridge_probe", "collect_frames", "probe_all", "main"]

SLOTS_PER_VIEW = 16
GOAL = {"fact": "ahead_gap", "metric": "r2", "at_least": 0.8}


@dataclass
class Args:
    """Linear probes from a frozen encoder's tokens to traffic facts (see agents/train/probe.py)."""

    checkpoint: str = "checkpoints/default/encoder"
    """Encoder checkpoint: encoder.safetensors or its directory (agents.train.encoder)."""
    scenarios: str = "highway,merge,two_way"
    """Comma-separated registered scenarios to drive ('all': every registered one)."""
    episodes: int = 10
    """Episodes per scenario (at least 2: they alternate probe-fit / eval)."""
    seed_start: int = 9000
    """First episode seed (default: the collection's held-out test split)."""
    duration: float = 0.0
    """Episode length [s] (0: the encoder preset's episode duration)."""
    range: float = FACT_RANGE
    """[m] a vehicle farther than this counts as absent for the distance, gap and presence facts."""
    out: str = "runs/probe"
    """Output directory (probe.json, probe.png)."""
    frames: str = ""
    """A .npz cache of the driven frames and facts: reused when it was made with the same settings (scenarios,
    episodes, seeds, env config, range), else driven and written. Probing several encoders of the same image size
    on one cache skips the driving. Empty: no cache."""
    pixel_factor: int = 4
    """The reference probe's pixels: each view area-averaged by this factor (1: every pixel)."""
    batch_size: int = 64
    """Frames per encoder call."""
    threads: int = 2
    """torch threads for encoding."""
    progress: bool = True
    """Show progress bars."""
    patches: bool = False
    """Also probe the front view's facts from its patch tokens before the slot pooling (the backbone's output,
    flattened): does the encoder see the fact and the pooling drop it, or does it never see it?"""


def collect_frames(scenarios: list[str], episodes: int, seed_start: int, cfg: dict, max_range: float,
                   progress: bool = True) -> dict[str, np.ndarray]:
    """Drive the expert and keep, per decision, the newest frame (V, H, W, 3), the facts, and the episode index.

    Returns ``frames`` uint8 (F, V, H, W, 3), ``episode`` int64 (F,) (scenario-major, then seed), ``scenario`` (F,)
    names, and one float64 (F,) array per fact in :data:`FACTS`.
    """
    import gymnasium as gym

    import editwm_env  # noqa: F401  (registers the ids)
    from agents.baselines import ExpertAgent
    from editwm_env.config import EnvConfig, from_dict
    from editwm_env.render.cameras import view_fov_deg
    from editwm_env.scenarios import get_scenario

    fov = view_fov_deg(from_dict(EnvConfig, cfg).camera)
    frames, facts, episode, names = [], [], [], []
    bar = tqdm(total=len(scenarios) * episodes, desc="probe: driving", disable=not progress)
    for si, name in enumerate(scenarios):
        env = gym.make(get_scenario(name).env_id, config=cfg)
        agent = ExpertAgent()
        try:
            for e in range(episodes):
                obs, info = env.reset(seed=seed_start + e)
                agent.reset(seed_start + e)
                while True:
                    frames.append(obs["cameras"][-1])
                    facts.append(world_facts(env.unwrapped.world, fov, max_range))
                    episode.append(si * episodes + e)
                    names.append(name)
                    obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
                    if terminated or truncated:
                        break
                bar.update()
        finally:
            env.close()
    bar.close()
    out = {"frames": np.stack(frames), "episode": np.array(episode, np.int64), "scenario": np.array(names)}
    out.update({f: np.array([x[f] for x in facts], np.float64) for f in FACTS})
    return out


# -- the probe -------------------------------------------------------------------------------------------------------
ALPHAS = np.logspace(-2, 6, 17)  # ridge penalties tried, relative to the number of features (x n_features)


def _ridge_path(X: np.ndarray, y: np.ndarray, Xt: np.ndarray, alphas: np.ndarray) -> np.ndarray:
    """Predictions on ``Xt`` of ridge regressions fitted on (X, y) for every penalty: (len(alphas), len(Xt)).
    X and Xt already standardised with X's statistics; the intercept is y's mean (X is centred). One eigen-
    decomposition of the smaller Gram matrix serves every penalty (w = (X^T X + a I)^-1 X^T y
    = X^T (X X^T + a I)^-1 y)."""
    yc = y - y.mean()
    if X.shape[0] <= X.shape[1]:  # fewer rows than features: the kernel form, (X X^T + a I)^-1 of n x n
        lam, U = np.linalg.eigh(X @ X.T)
        left, right = (Xt @ X.T) @ U, U.T @ yc  # (m, n), (n,)
    else:  # the primal form, (X^T X + a I)^-1 of D x D
        lam, V = np.linalg.eigh(X.T @ X)
        left, right = Xt @ V, V.T @ (X.T @ yc)
    lam = np.maximum(lam, 0.0)  # X X^T is positive semi-definite; rounding may give -1e-12
    return y.mean() + (right[None, :] / (lam[None, :] + alphas[:, None])) @ left.T


def _standardise(X: np.ndarray, Xt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mu, sd = X.mean(0), X.std(0)
    sd = np.where(sd > 1e-8, sd, 1.0)
    return (X - mu) / sd, (Xt - mu) / sd


def _score(kind: str, y: np.ndarray, pred: np.ndarray) -> float:
    if kind == "binary":  # ROC AUC of the probe's output (Mann-Whitney U; 0.5 = chance, ties count half)
        from scipy.stats import rankdata

        pos = y >= 0.5
        ranks = rankdata(pred)
        n1, n0 = int(pos.sum()), int((~pos).sum())
        return float((ranks[pos].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))
    ss = ((y - y.mean()) ** 2).sum()
    return float(1.0 - ((y - pred) ** 2).sum() / ss) if ss > 0 else float("nan")


def ridge_probe(X: np.ndarray, y: np.ndarray, groups: np.ndarray, fit: np.ndarray, kind: str = "value",
                folds: int = 3) -> dict:
    """Fit a linear probe on the rows ``fit`` (bool mask) and score it on the rest.

    The penalty is chosen by ``folds``-fold cross-validation over the fit rows' ``groups`` (episodes: a fold holds
    whole episodes), by pooled squared error. Rows where ``y`` is NaN are left out. Returns ``score`` (R^2 for
    ``kind="value"``, ROC AUC for ``"binary"``), ``alpha``, ``n_fit``, ``n_eval``, the eval rows'
    ``y`` and ``pred``, and for binary facts ``base_rate`` (share of 1s among eval rows). ``score`` is NaN when
    either side has too few rows (or, binary, one class only).
    """
    ok = np.isfinite(y)
    tr, ev = ok & fit, ok & ~fit
    out = {"n_fit": int(tr.sum()), "n_eval": int(ev.sum()), "score": float("nan"), "alpha": float("nan"),
           "y": y[ev], "pred": np.full(int(ev.sum()), np.nan)}
    if kind == "binary":
        out["base_rate"] = float(y[ev].mean()) if ev.any() else float("nan")
    two_classes = lambda m: kind != "binary" or 0 < y[m].sum() < m.sum()  # noqa: E731
    if tr.sum() < 10 or ev.sum() < 5 or not two_classes(tr) or not two_classes(ev):
        return out
    Xf, yf, gf = X[tr].astype(np.float64), y[tr], groups[tr]
    alphas = ALPHAS * X.shape[1]
    uniq = np.unique(gf)
    err = np.zeros(len(alphas))
    if len(uniq) >= 2:
        for k in range(min(folds, len(uniq))):
            held = np.isin(gf, uniq[k::min(folds, len(uniq))])
            if held.all() or not held.any():
                continue
            a, b = _standardise(Xf[~held], Xf[held])
            err += ((_ridge_path(a, yf[~held], b, alphas) - yf[held][None]) ** 2).sum(1)
    best = alphas[int(np.argmin(err))] if err.any() else alphas[len(alphas) // 2]
    a, b = _standardise(Xf, X[ev].astype(np.float64))
    pred = _ridge_path(a, yf, b, np.array([best]))[0]
    out.update(score=_score(kind, y[ev], pred), alpha=float(best), pred=pred)
    return out


def pixel_features(frames: np.ndarray, factor: int = 4) -> np.ndarray:
    """(F, V, H, W, 3) uint8 -> (F, V, H/f * W/f * 3) float32: each view area-averaged by ``factor``."""
    F, V, H, W, C = frames.shape
    h, w = H // factor, W // factor
    x = frames[:, :, :h * factor, :w * factor].reshape(F, V, h, factor, w, factor, C).mean((3, 5))
    return (x / 255.0).reshape(F, V, -1).astype(np.float32)


def encode(encoder, frames: np.ndarray, batch_size: int, progress: bool = True) -> np.ndarray:
    """Tokens (F, N, d) float32 of frames (F, V, H, W, 3) uint8, in batches."""
    out = []
    for i in tqdm(range(0, len(frames), batch_size), desc="probe: encoding", disable=not progress, leave=False):
        out.append(encoder.encode(torch.from_numpy(np.ascontiguousarray(frames[i:i + batch_size]))).numpy())
    return np.concatenate(out)


def sorted_slots(view_tokens: np.ndarray, fit: np.ndarray) -> np.ndarray:
    """(F, S x d): each frame's slots ordered by their projection on the first principal component of the
    probe-fit frames' slot tokens, then flattened -- free of the slot order (which slot attention does not fix)
    like the pooled readout, yet keeping every slot (a diagnostic: does the information move between slots?)."""
    F, S, d = view_tokens.shape
    flat = view_tokens[fit].reshape(-1, d).astype(np.float64)
    centred = flat - flat.mean(0)
    _, _, vt = np.linalg.svd(centred[:: max(1, len(centred) // 20000)], full_matrices=False)
    key = view_tokens.astype(np.float64) @ vt[0]  # (F, S)
    order = np.argsort(key, axis=1, kind="stable")
    return np.take_along_axis(view_tokens, order[:, :, None], axis=1).reshape(F, S * d)


def probe_all(tokens: np.ndarray, pixels: np.ndarray, data: dict[str, np.ndarray]) -> dict[str, dict]:
    """Every fact of :data:`FACTS` probed from its view's tokens and pixels. ``tokens`` (F, N, d) with
    N = 16 x views; ``pixels`` (F, V, P). Episodes alternate probe-fit (even) / eval (odd)."""
    groups = data["episode"]
    fit = groups % 2 == 0
    readouts = {}  # view -> its token readouts, made once for all of the view's facts
    for c, view in enumerate(VIEWS):
        view_tokens = tokens[:, SLOTS_PER_VIEW * c:SLOTS_PER_VIEW * (c + 1)]  # (F, 16, d)
        readouts[view] = (("tokens", view_tokens.reshape(len(tokens), -1)),
                          ("pooled", np.concatenate([view_tokens.mean(1), view_tokens.max(1)], -1)),  # order-free
                          ("sorted", sorted_slots(view_tokens, fit)), ("pixels", pixels[:, c]))
    results = {}
    for fact, (view, kind) in FACTS.items():
        row = {"view": view, "kind": kind}
        for src, X in readouts[view]:
            r = ridge_probe(X, data[fact], groups, fit, kind)
            row[src] = {k: v for k, v in r.items() if k not in ("y", "pred")}
            if src == "tokens":
                row["_y"], row["_pred"] = r["y"], r["pred"]
        results[fact] = row
    return results


@torch.no_grad()
def probe_patches(encoder, data: dict[str, np.ndarray], batch_size: int) -> dict[str, dict]:
    """The front view's facts probed from the backbone's patch tokens (F, P x d) of the front images: what the
    encoder sees before its slot pooling keeps 16 summaries."""
    from agents.editwm.encoder import to_pixels

    backbone = encoder.encoder.backbone
    front = VIEWS.index("front")
    frames = data["frames"][:, front]  # (F, H, W, 3)
    X = np.concatenate([backbone(to_pixels(torch.from_numpy(np.ascontiguousarray(frames[i:i + batch_size]))))
                        .reshape(min(batch_size, len(frames) - i), -1).numpy()
                        for i in range(0, len(frames), batch_size)])
    groups = data["episode"]
    fit = groups % 2 == 0
    out = {}
    for fact, (view, kind) in FACTS.items():
        if view == "front":
            r = ridge_probe(X, data[fact], groups, fit, kind)
            out[fact] = {k: v for k, v in r.items() if k not in ("y", "pred")}
    return out


# -- report ----------------------------------------------------------------------------------------------------------
def table(results: dict[str, dict]) -> str:
    lines = [f"{'fact':<16} {'view':<6} {'metric':<8} {'tokens':>7} {'pooled':>7} {'sorted':>7} {'pixels':>7} "
             f"{'chance':>7} {'n fit':>6} {'n eval':>6}", "-" * 88]
    for fact, r in results.items():
        metric = "R^2" if r["kind"] == "value" else "AUC"
        chance = "0" if r["kind"] == "value" else "0.5"
        lines.append(f"{fact:<16} {r['view']:<6} {metric:<8} {r['tokens']['score']:>7.3f} "
                     f"{r['pooled']['score']:>7.3f} {r['sorted']['score']:>7.3f} {r['pixels']['score']:>7.3f} "
                     f"{chance:>7} {r['tokens']['n_fit']:>6} {r['tokens']['n_eval']:>6}")
    g = results[GOAL["fact"]]["tokens"]["score"]
    status = ("not measured (too few frames with a vehicle ahead: drive more --episodes)" if not np.isfinite(g)
              else "PASS" if g >= GOAL["at_least"] else f"MISS (by {GOAL['at_least'] - g:.3f})")
    lines.append("-" * 88)
    lines.append(f"goal: R^2 of {GOAL['fact']} from the front tokens >= {GOAL['at_least']}: {g:.3f}  {status}")
    return "\n".join(lines)


def plot(results: dict[str, dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [1, 2]})
    r = results[GOAL["fact"]]
    a.scatter(r["_y"], r["_pred"], s=6, alpha=0.5)
    hi = float(np.nanmax(np.r_[r["_y"], 1.0]))
    a.plot([0, hi], [0, hi], "k--", lw=1)
    a.set(xlabel="true gap to the vehicle ahead [m]", ylabel="probe from front tokens [m]",
          title=f"{GOAL['fact']}: R^2 {r['tokens']['score']:.3f} (goal {GOAL['at_least']})")
    names = list(results)
    x = np.arange(len(names))
    for off, src in ((-0.3, "tokens"), (-0.1, "pooled"), (0.1, "sorted"), (0.3, "pixels")):
        b.bar(x + off, [max(results[n][src]["score"], -0.2) if np.isfinite(results[n][src]["score"]) else 0
                        for n in names], 0.2, label=src)
    b.set_xticks(x, names, rotation=60, ha="right", fontsize=8)
    b.axhline(GOAL["at_least"], color="k", ls="--", lw=1)
    b.set(ylabel="R^2 (values) / ROC AUC (yes/no)", ylim=(-0.2, 1.0), title=title)
    b.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def main(argv=None) -> dict:
    args = dataclass_cli(Args, argv, description=__doc__)
    from agents.editwm import checkpoint
    from agents.editwm.encoder import FrozenEncoder, encoder_camera
    from agents.data.collect import BENCHMARK_SEED_START, SPLIT_SEED_START, env_config

    scenarios = parse_scenarios(args.scenarios)
    if args.episodes < 2:
        raise SystemExit(f"--episodes must be at least 2 (they alternate probe-fit / eval), got {args.episodes}")
    lo, hi = args.seed_start, args.seed_start + args.episodes
    if lo < SPLIT_SEED_START["val"] or hi > BENCHMARK_SEED_START:
        raise SystemExit(f"--seed-start {lo} with {args.episodes} episodes: the seeds must lie in the val or test "
                         f"range [{SPLIT_SEED_START['val']}, {BENCHMARK_SEED_START}) -- never the encoder's fit "
                         "episodes nor the benchmark's")
    if not (np.isfinite(args.range) and args.range > 0):
        raise SystemExit(f"--range must be a positive number of metres, got {args.range}")
    if not (np.isfinite(args.duration) and args.duration >= 0):
        raise SystemExit(f"--duration must be >= 0 seconds (0: the preset's), got {args.duration}")
    if args.batch_size < 1 or args.threads < 1 or args.pixel_factor < 1:
        raise SystemExit("--batch-size, --threads and --pixel-factor must be at least 1")
    path = Path(args.checkpoint)
    if path.is_dir():
        path = path / "encoder.safetensors"
    config = checkpoint.load_config(path)  # CheckpointError naming the file if it is missing or not a checkpoint
    if "encoder" not in config:
        raise checkpoint.CheckpointError(f"{path} is not an encoder checkpoint (its config has no 'encoder')")
    preset = str(config.get("preset", "default"))
    enc_cfg = config["encoder"]
    if (int(enc_cfg.get("views", 0)), int(enc_cfg.get("slots", 0))) != (len(VIEWS), SLOTS_PER_VIEW):
        raise SystemExit(f"{path}: the probe reads {len(VIEWS)} views x {SLOTS_PER_VIEW} slot tokens, the encoder "
                         f"gives {enc_cfg.get('views')} views x {enc_cfg.get('slots')} slots")
    overrides = {"camera": encoder_camera(config)}  # the rig of the encoder's training data
    if args.duration:
        overrides["scene"] = {"duration": args.duration}
    cfg = env_config(preset, overrides)
    encoder = FrozenEncoder.load(path)
    threads = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    try:
        return _probe(args, path, config, cfg, scenarios, encoder)
    finally:
        torch.set_num_threads(threads)  # callers (tests) keep their own setting


def _probe(args: Args, path: Path, config: dict, cfg: dict, scenarios: list[str], encoder) -> dict:
    from editwm_env.io import write_json
    from editwm_env.provenance import provenance

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(args.frames) if args.frames else None
    key = {"scenarios": scenarios, "episodes": args.episodes, "seed_start": args.seed_start, "config": cfg,
           "range": args.range}
    t0 = time.perf_counter()
    data = None
    if cache is not None and cache.exists():
        with np.load(cache, allow_pickle=False) as z:
            if str(z["key"]) == repr(key):
                data = {k: z[k] for k in z.files if k != "key"}
                print(f"reusing the frames and facts of {cache}")
            else:
                print(f"{cache} holds frames driven with other settings: driving again (it will be replaced)")
    if data is None:
        data = collect_frames(scenarios, args.episodes, args.seed_start, cfg, args.range, args.progress)
        if cache is not None:
            cache.parent.mkdir(parents=True, exist_ok=True)
            tmp = cache.with_name(cache.stem + ".tmp.npz")
            np.savez_compressed(tmp, key=np.array(repr(key)), **data)
            tmp.replace(cache)
    drive_s = time.perf_counter() - t0
    tokens = encode(encoder, data["frames"], args.batch_size, args.progress)
    results = probe_all(tokens, pixel_features(data["frames"], args.pixel_factor), data)
    print(table(results))
    if args.patches:
        patch_results = probe_patches(encoder, data, args.batch_size)
        for fact, r in patch_results.items():
            results[fact]["patches"] = r
        print("\nfront view from its patch tokens, before the slot pooling (flattened):")
        for fact, r in patch_results.items():
            print(f"{fact:<16} {'R^2' if FACTS[fact][1] == 'value' else 'AUC':<4} {r['score']:7.3f}"
                  f"   (slot tokens {results[fact]['tokens']['score']:.3f})")
    title = f"linear probes: {path.parent}, {len(data['frames'])} frames"
    plot(results, out / "probe.png", title)
    report = {"checkpoint": str(path), "goal": GOAL, "frames": int(len(data["frames"])),
              "episodes_per_scenario": args.episodes, "scenarios": scenarios, "drive_seconds": drive_s,
              "facts": {f: {k: v for k, v in r.items() if not k.startswith("_")} for f, r in results.items()},
              "args": dataclasses.asdict(args)}
    report["provenance"] = provenance(config={"args": dataclasses.asdict(args), "env": cfg, "encoder": config},
                                      seeds={"episodes": [args.seed_start, args.seed_start + args.episodes - 1]})
    write_json(out / "probe.json", report, indent=2, default=str)
    print(f"wrote {out / 'probe.json'} and {out / 'probe.png'}")
    return report


if __name__ == "__main__":
    run_cli(main)
