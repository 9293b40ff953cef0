"""Counterfactual views: what the cameras would show 4 s from now if the ego drove a given plan.

The world model learns the frame 4 s ahead given the scene and a plan; the episode only ever shows the future of
the plan that executed. For any other plan this module renders that future with the project's own cameras
(docs/DESIGN.md, "Counterfactual futures"):

* the ego at the end of the plan as the metrics' tracker drives it from the ego's state now and the command in
  force (:func:`~editwm_env.forecast.reactive.track_plans`, the ego of the reactive forecast's futures);
* the other road users at 4 s in that plan's own future from a per-plan forecaster (default ``"reactive"``:
  IDM / MOBIL traffic reacting to the ego driving the plan; ``"exact"``: a highway-env copy rolled per plan). Where
  the forecaster does not model the road (the junctions' roads for ``"reactive"``), or for the shared ``"expert"``
  forecaster, the other road users come from the expert's shared future, and :attr:`FutureViews.per_plan` says so.

Rendering reads arrays only (a :class:`~editwm_env.core.scene.Boxes` snapshot, the env's own renderer): the views of
the expert's plan against the shared future are within a grey level of the frame the cameras show after the expert
drives those 4 s (it re-plans every 0.5 s, so they are close, not equal; ``tests/test_counterfactuals.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from editwm_env.core.frames import pose_ego_to_world
from editwm_env.core.scene import ego_state_of
from editwm_env.forecast.base import ExpertPlan, Forecaster
from editwm_env.forecast.reactive import track_plans
from editwm_env.render.cameras import CameraRig

__all__ = ["FutureViews", "future_views"]


@dataclass(frozen=True)
class FutureViews:
    """The views 4 s ahead of R plans."""

    frames: np.ndarray  # (R, V, H, W, 3) uint8, VIEW_NAMES order
    ego_states: np.ndarray  # (R, 4) world (x, y, heading, speed) of each plan's ego at 4 s
    per_plan: bool  # True: the other road users of plan r are its own future; False: the expert's shared future


def future_views(rig: CameraRig, world, ego, expert: ExpertPlan, plans_ego: np.ndarray, tracker_cfg,
                 forecaster: Forecaster) -> FutureViews:
    """Render the views 4 s ahead of each of ``plans_ego (R, 8, 3)`` (ego frame now, as ``obs["candidates"]``).

    Args:
        rig: the env's cameras. world, ego: the highway-env world and its ego now (read only).
        expert: this decision's expert plan (its ``world_future`` is the shared future).
        tracker_cfg: the env's tracker config (the ego's motion along each plan).
        forecaster: where each plan's other road users come from; a per-plan one that raises
            ``NotImplementedError`` for this road falls back to the shared future.
    """
    plans = np.asarray(plans_ego, dtype=np.float64)
    if plans.ndim != 3 or plans.shape[1:] != (8, 3) or not np.isfinite(plans).all():
        raise ValueError(f"plans_ego must be finite (R, 8, 3) ego-frame poses at 0.5 .. 4 s, got shape "
                         f"{plans.shape}")
    if expert.world_future is None:
        raise ValueError("future_views needs the expert planner's shared future (ExpertPlan.world_future)")
    state = ego_state_of(ego)
    plans_world = pose_ego_to_world(plans, state[:2], state[2])
    future, per_plan = expert.world_future, False
    if forecaster.per_plan and len(plans):
        try:
            future, per_plan = forecaster.forecast(world, ego, plans_world, expert), True
        except NotImplementedError:
            pass
    egos = track_plans(tracker_cfg, ego, plans_world)[:, -1]  # (R, 4) at 4 s
    last = future.xy.shape[-3] - 1  # the state 4 s ahead
    frames = [rig.render(egos[r, :3], future.boxes_at(last, r if per_plan else None)) for r in range(len(plans))]
    h, w = rig.config.height, rig.config.width
    out = np.stack(frames) if frames else np.zeros((0, 4, h, w, 3), np.uint8)
    return FutureViews(frames=out, ego_states=egos, per_plan=per_plan)
