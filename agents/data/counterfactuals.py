"""Which candidates of a scene get a counterfactual future (``agents.data.collect --counterfactuals K``).

The world model trains on the future of the plan that executed (the expert's, or the driver's in on-policy data).
To learn what a plan *changes*, it also needs futures of plans that did not execute; each collected scene stores
the views 4 s ahead of K candidates (:meth:`editwm_env.env.EditWMEnv.future_views`, other vehicles from the
reactive forecast). The K are chosen deterministically from what the scene's labels already say, in this order,
each one not yet chosen (docs/DESIGN.md, "Counterfactual futures"):

1. **the driver's choice**, where a learned planner drove this decision (its own future, to be predicted well);
2. **the oracle's choice**: the candidate with the best true EPDMS (what a scorer should be drawn to);
3. **the near miss**: among candidates that collide or violate the TTC horizon (raw NC < 1 or TTC < 1), the one
   with the most progress (raw EP): the tempting plan whose future shows the danger; skipped where none is unsafe;
4. **diverse modes**, the rest: farthest-point sampling on the plans' end points at 4 s (lane changes left and
   right, braking, accelerating), starting from the expert's plan and the ones chosen so far.

Ties go to the lower candidate index, so the choice is a function of the scene alone.
"""

from __future__ import annotations

import numpy as np

__all__ = ["choose_counterfactuals", "NC", "EP", "TTC"]

NC, EP, TTC = 0, 4, 5  # columns of the labels (editwm_env.metrics.COMPONENTS order)


def choose_counterfactuals(candidates: np.ndarray, labels_raw: np.ndarray, epdms: np.ndarray, k: int,
                           expert_plan: np.ndarray, driver_choice: int | None = None) -> np.ndarray:
    """``(k,)`` int64 candidate indices, distinct, in the order of the module docstring.

    Args:
        candidates: (K, 8, 3) ego-frame plans. labels_raw: (K, 9) unfiltered sub-scores. epdms: (K,).
        k: how many (at most K). expert_plan: (8, 3) the expert's plan (the diverse modes start from it).
        driver_choice: the candidate index a learned driver executed at this decision, or None.
    """
    K = len(candidates)
    if not 0 <= k <= K:
        raise ValueError(f"k must be in [0, {K}], got {k}")
    chosen: list[int] = []

    def take(i) -> None:
        if i is not None and len(chosen) < k and int(i) not in chosen:
            chosen.append(int(i))

    if driver_choice is not None:
        if not 0 <= int(driver_choice) < K:
            raise ValueError(f"driver_choice must index the {K} candidates, got {driver_choice}")
        take(driver_choice)
    score = np.nan_to_num(np.asarray(epdms, np.float64), nan=-np.inf)
    take(int(np.argmax(score)))
    raw = np.asarray(labels_raw, np.float64)
    unsafe = np.flatnonzero((raw[:, NC] < 1.0) | (raw[:, TTC] < 1.0))
    if unsafe.size:
        take(unsafe[int(np.argmax(np.nan_to_num(raw[unsafe, EP], nan=-np.inf)))])
    ends = np.asarray(candidates, np.float64)[:, -1, :2]  # (K, 2) where each plan is at 4 s
    anchors = [np.asarray(expert_plan, np.float64)[-1, :2]] + [ends[i] for i in chosen]
    dist = np.min(np.linalg.norm(ends[:, None] - np.array(anchors)[None], axis=-1), axis=1)  # (K,)
    while len(chosen) < k:
        dist[chosen] = -np.inf
        i = int(np.argmax(dist))
        take(i)
        dist = np.minimum(dist, np.linalg.norm(ends - ends[i], axis=-1))
    return np.array(chosen, np.int64)
