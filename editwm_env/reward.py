"""The reward's fast path: the proxy EPDMS of the executed plan alone, equal to :func:`score_plans`' value for it.

RL needs only the executed plan's score, not the 96 candidates' (which :func:`editwm_env.metrics.score_plans`
computes for privileged info and the oracle). A row's components depend only on its own plan -- except EP, whose
normaliser is the best progress among the *admissible* pool rows (candidates and expert with a non-zero
multiplier product). So :func:`score_executed`:

1. simulates every pool row with the same vectorised tracker call as ``score_plans`` (progress needs them all);
2. computes all nine components for the expert (the human filter's reference), the executed plan and the first
   batch of the search below, in one call;
3. finds the two EP normalisers (after and before the human filter) by checking the multipliers of the remaining
   candidates in decreasing order of progress, in small batches, stopping as soon as no unchecked row could
   beat the best admissible one found (only rows with progress above the 5 m threshold can matter).

The values are those of ``score_plans`` (tests/test_observation.py holds them equal to 1e-12 over episodes).
"""

from __future__ import annotations

import numpy as np

from editwm_env.core.frames import pose_ego_to_world
from editwm_env.core.roadmap import RoadMap
from editwm_env.core.tracker import TrackerConfig
from editwm_env.forecast import Forecast
from editwm_env.metrics.config import MetricConfig
from editwm_env.metrics.epdms import INDEX, epdms, human_filter, multiplier_product
from editwm_env.metrics.progress import progress_lane, raw_progress
from editwm_env.metrics.score import current_accel, raw_components, simulate_plans

__all__ = ["score_executed"]

_BATCH = 8  # candidates whose multipliers are computed per look (most steps need one batch)


def score_executed(
    candidates_ego: np.ndarray,
    row: int | None,
    plan_ego: np.ndarray,
    ego_state: np.ndarray,
    history: np.ndarray,
    forecast: Forecast,
    roadmap: RoadMap,
    cfg: MetricConfig = MetricConfig(),
    tracker_cfg: TrackerConfig = TrackerConfig(),
    prev_states: np.ndarray | None = None,
    apply_human_filter: bool = True,
) -> dict:
    """Scores of one executed plan, as :func:`score_plans` gives them.

    Args:
        candidates_ego: (K, 8, 3) this decision's candidates (ego frame).
        row: the executed candidate's index, or None for a free trajectory (scored as an extra row: it never sets
            the EP normaliser).
        plan_ego: (8, 3) the executed plan (``candidates_ego[row]`` when ``row`` is given).
        ego_state, history, forecast, roadmap, cfg, tracker_cfg, prev_states, apply_human_filter: as for
            ``score_plans`` (without the filter, "filtered" equals "raw").

    Returns:
        {"filtered": (9,), "raw": (9,), "epdms": float, "states": (41, 4)} -- the row's sub-scores after and before
        the human filter, its EPDMS (from ``filtered``) and its simulated world states.
    """
    K = candidates_ego.shape[0]
    to_world = lambda p: pose_ego_to_world(p, ego_state[:2], ego_state[2])  # noqa: E731
    rows = [to_world(candidates_ego), forecast.expert_plan_world()[None]]
    if row is None:
        rows.append(to_world(np.asarray(plan_ego, np.float64)[None]))
    states = simulate_plans(np.concatenate(rows, axis=0), ego_state, tracker_cfg, current_accel(history, cfg.dt))
    progress = raw_progress(states, progress_lane(roadmap, ego_state))  # (R,) [m]
    x = row if row is not None else K + 1  # the executed row
    # the expert (the human filter's reference), the executed plan and the first batch the normaliser search looks
    # at, in one call (a row's components do not depend on the rows beside it)
    order = np.argsort(-progress[: K + 1], kind="stable")  # the pool (candidates, expert), most progress first
    first = [int(r) for r in order[:_BATCH] if r not in (K, x)]
    rows_now = [K, x] + first
    sub_now, _ = raw_components(states[rows_now], forecast, roadmap, history, prev_states, ego_state, cfg)
    known = dict(zip(rows_now, sub_now))
    sub = sub_now[:2]  # (2, 9): expert, executed
    expert_raw = sub[0]
    best_flt, best_raw = _normalisers(states, progress, order, known, expert_raw, forecast, roadmap, history,
                                      prev_states, ego_state, cfg)
    raw = _with_ep(sub[1], progress[x], best_raw, cfg)
    if not apply_human_filter:  # not the expert's own state: the official row is the raw one
        return {"filtered": raw, "raw": raw, "epdms": float(epdms(raw, cfg)), "states": states[x]}
    flt = _with_ep(human_filter(sub[1:], expert_raw)[0], progress[x], best_flt, cfg)
    return {"filtered": flt, "raw": raw, "epdms": float(epdms(flt, cfg)), "states": states[x]}


def _with_ep(sub: np.ndarray, progress: float, best: float, cfg: MetricConfig) -> np.ndarray:
    """``sub (9,)`` with EP filled in as :func:`editwm_env.metrics.progress.ego_progress` does."""
    out = sub.copy()
    out[INDEX["EP"]] = 1.0 if best <= cfg.progress_distance_threshold else np.clip(progress / best, 0.0, 1.0)
    return out


def _normalisers(states, progress, order, known, expert_raw, forecast, roadmap, history, prev_states, ego_state,
                 cfg) -> tuple[float, float]:
    """Best admissible pool progress after and before the human filter [m] (0 where no row is admissible; any
    value <= the 5 m threshold means EP = 1 for every row, so the search stops there). ``order``: the pool rows
    (candidates and the expert, which set the normaliser), most progress first."""
    best = {"flt": None, "raw": None}
    i = 0
    while i < len(order) and (best["flt"] is None or best["raw"] is None):
        if progress[order[i]] <= cfg.progress_distance_threshold:
            break  # no remaining row can lift the normaliser above the threshold
        batch = order[i:i + _BATCH]
        todo = [r for r in batch if r not in known]
        if todo:
            sub_b, _ = raw_components(states[todo], forecast, roadmap, history, prev_states, ego_state, cfg)
            known.update(zip(todo, sub_b))
        subs = np.stack([known[r] for r in batch])  # (b, 9)
        ok = {"raw": multiplier_product(subs) > 0, "flt": multiplier_product(human_filter(subs, expert_raw)) > 0}
        for key in ("flt", "raw"):
            if best[key] is None and ok[key].any():
                best[key] = float(progress[batch[int(np.argmax(ok[key]))]])  # first admissible = largest progress
        i += _BATCH
    return (best["flt"] if best["flt"] is not None else 0.0), (best["raw"] if best["raw"] is not None else 0.0)
