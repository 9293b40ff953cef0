"""One labelled episode: drive it (the expert, or an agent with a mixing rate toward the expert), keep its camera
frames once, and turn every complete decision into a scene (the arrays of one shard, listed in
:mod:`agents.data.collect`'s docstring). :mod:`agents.data.collect` runs these episodes on workers and writes the
shards.
"""

from __future__ import annotations

import numpy as np

from agents.data.counterfactuals import choose_counterfactuals
from agents.data.facts import FACT_NAMES, fact_vector, world_facts
from agents.editwm.presets import HISTORY_FRAMES
from editwm_env.render.cameras import view_fov_deg
from editwm_env.scenarios import get_scenario

__all__ = ["collect_episode", "depth_code", "make_driver", "FUTURE_STEPS", "SUBSTEPS", "CF_FORECAST", "DEPTH_NEAR"]

FUTURE_STEPS = 8  # decisions in 4 s: the world-model target and the realised expert future
SUBSTEPS = 5
CF_FORECAST = "reactive"  # the other vehicles of a counterfactual future (editwm_env.forecast.FORECASTERS)

DEPTH_NEAR = 4.0  # [m] depth codes saturate nearer than this


def depth_code(depth: np.ndarray) -> np.ndarray:
    """uint8 inverse depth of road-user pixels: 0 where a pixel shows none (inf), else
    round(255 x DEPTH_NEAR / max(d, DEPTH_NEAR)) but at least 1 (255 within 4 m, 17 at 60 m, 7 at 150 m): near
    vehicles finely resolved, every hit distinct from the background."""
    d = np.asarray(depth, dtype=np.float64)
    hit = np.isfinite(d)
    code = np.rint(255.0 * DEPTH_NEAR / np.maximum(np.where(hit, d, DEPTH_NEAR), DEPTH_NEAR))
    return np.where(hit, np.clip(code, 1, 255), 0).astype(np.uint8)


def collect_episode(env, scenario: str, seed: int, driver=None, expert_mix: float = 0.0,
                    depth: bool = False, counterfactuals: int = 0, facts: bool = False,
                    keep_unfinished: bool = False) -> dict[str, np.ndarray]:
    """Drive one episode and return the shard arrays (see the module docstring for names and shapes).

    ``driver``: None for the expert, else an :class:`agents.Agent` whose action executes at each decision unless
    the seeded draw (probability ``expert_mix``) hands that decision to the expert. ``counterfactuals``: the views
    4 s ahead of this many other candidates per scene (:mod:`agents.data.counterfactuals`). ``facts``: every
    frame's traffic facts (:mod:`agents.data.facts`; NaN rows for the warm-up frames before the first decision,
    whose world states are gone). ``keep_unfinished``: also the decisions without a complete 4 s future (the last
    ones of an episode, those before a collision), flagged ``has_future`` 0 (their ``expert_future`` NaN,
    ``future_index`` -1): labels for a scorer, no target for a world model."""
    from editwm_env.core.frames import pose_world_to_ego

    env.unwrapped.record_depth = depth
    obs, info = env.reset(seed=seed)
    mix_rng = np.random.default_rng([seed, 0x5EED])  # the expert-or-driver draws of this episode
    if driver is not None:
        driver.reset(seed)
    if obs["cameras"].shape[0] != HISTORY_FRAMES:
        raise RuntimeError(f"expected {HISTORY_FRAMES} history frames after reset, got {obs['cameras'].shape[0]}")
    frames = list(obs["cameras"])
    if facts:  # the warm-up frames' worlds are gone: NaN rows, then the facts of every decision's world
        fov = view_fov_deg(env.unwrapped.config.camera)
        frame_facts = [np.full(len(FACT_NAMES), np.nan, np.float32)] * (HISTORY_FRAMES - 1)
        frame_facts.append(fact_vector(world_facts(env.unwrapped.world, fov)))
    depth_start = len(env.unwrapped.depth_frames) - HISTORY_FRAMES  # the warm-up's renders before the history
    decisions, realised = [], []  # per decision: its obs/info; per step: the final realised world state or None
    while True:
        t = len(decisions)
        if not np.array_equal(obs["cameras"], np.stack(frames[t:t + HISTORY_FRAMES])):
            raise RuntimeError(f"camera history of decision {t} is not frames {t}..{t + 3} (seed {seed})")
        decisions.append({
            "ego": obs["ego"], "candidates": obs["candidates"], "labels": info["candidate_scores"],
            "labels_raw": info["candidate_scores_raw"], "epdms": info["candidate_epdms"],
            "expert_scores": info["expert_scores"], "expert_epdms": np.float32(info["expert_epdms"]),
            "expert_plan": info["expert_plan"], "ego_state_world": info["ego_state_world"],
            "expert_state": np.int64(info["human_filter_applied"]),
        })
        plan, expert_acts, choice = info["expert_plan"], True, None
        if driver is not None and not mix_rng.random() < expert_mix:
            action = driver.act(obs, info if driver.privileged else None)
            if np.ndim(action) == 0:  # a candidate index (the env runs in trajectory mode)
                choice = int(action)
                action = obs["candidates"][choice]
            plan, expert_acts = np.asarray(action, dtype=np.float32), False
        decisions[-1]["expert_acted"] = np.int64(expert_acts)
        if counterfactuals:
            idx = choose_counterfactuals(obs["candidates"], info["candidate_scores_raw"], info["candidate_epdms"],
                                         counterfactuals, info["expert_plan"], choice)
            views = env.unwrapped.future_views(obs["candidates"][idx], forecast=CF_FORECAST)
            decisions[-1].update(cf_index=idx, cf_frames=views.frames, cf_per_plan=np.int64(views.per_plan))
        obs, _, terminated, truncated, info = env.step(plan)
        frames.append(obs["cameras"][-1])
        if facts:
            frame_facts.append(fact_vector(world_facts(env.unwrapped.world, fov)))
        states = info["realised"]["states"]
        realised.append(states[-1] if len(states) == SUBSTEPS else None)
        if terminated or truncated:
            break
    complete = [r is not None for r in realised]
    finished = [t + FUTURE_STEPS <= len(decisions) and all(complete[t:t + FUTURE_STEPS]) for t in range(len(decisions))]
    scenes = [t for t in range(len(decisions)) if keep_unfinished or finished[t]]
    out: dict[str, np.ndarray] = {"frames": np.ascontiguousarray(np.stack(frames))}
    if depth:
        images = env.unwrapped.depth_frames[depth_start:]
        if depth_start < 0 or len(images) != len(frames):
            raise RuntimeError(f"{len(images)} depth images for {len(frames)} frames (seed {seed})")
        out["depth"] = depth_code(np.stack(images))
    if facts:
        out["facts"] = np.stack(frame_facts)
    per_scene = (("ego", np.float32), ("candidates", np.float32), ("labels", np.float32),
                 ("labels_raw", np.float32), ("epdms", np.float32), ("expert_scores", np.float32),
                 ("expert_epdms", np.float32), ("expert_plan", np.float32), ("ego_state_world", np.float64),
                 ("expert_state", np.int64), ("expert_acted", np.int64))
    if counterfactuals:
        per_scene += (("cf_index", np.int64), ("cf_frames", np.uint8), ("cf_per_plan", np.int64))
    for key, dtype in per_scene:
        shape = np.shape(decisions[0][key])
        vals = [decisions[t][key] for t in scenes]
        out[key] = np.stack(vals).astype(dtype) if vals else np.zeros((0, *shape), dtype)
    futures = []
    for t in scenes:
        if not finished[t]:
            futures.append(np.full((FUTURE_STEPS, 3), np.nan))
            continue
        e = decisions[t]["ego_state_world"]
        world = np.stack([realised[t + k][:3] for k in range(FUTURE_STEPS)])  # (8, 3) poses at t + 0.5 .. 4 s
        futures.append(pose_world_to_ego(world, e[:2], e[2]))
    out["expert_future"] = np.array(futures, np.float32).reshape(len(scenes), FUTURE_STEPS, 3)
    idx = np.array(scenes, np.int64)
    has = np.array([finished[t] for t in scenes], bool)
    out["hist_index"] = idx + HISTORY_FRAMES - 1
    out["future_index"] = np.where(has, out["hist_index"] + FUTURE_STEPS, -1)
    if keep_unfinished:  # only then: an expert collection's arrays stay what they were
        out["has_future"] = has.astype(np.int64)
    out["scenario"] = np.full(len(scenes), get_scenario(scenario).label, np.int64)
    out["seed"] = np.full(len(scenes), seed, np.int64)
    out["step"] = idx
    return out


def make_driver(driver: str, checkpoints: str):
    """The agent of ``--driver`` (None for the expert), made through agents.registry with the runner options it
    takes (a learned planner: ``checkpoints``, one torch thread)."""
    if driver == "expert":
        return None
    from agents.registry import agent_spec, make_agent

    spec = agent_spec(driver)
    return make_agent(spec, **spec.select({"checkpoints": checkpoints, "threads": 1}))
