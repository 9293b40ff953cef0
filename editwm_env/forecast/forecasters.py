"""The expert planner, today's forecaster, and the registry the env picks its forecaster from.

Per scored decision the env asks the :class:`ExpertPlanner` for the expert plan, then its forecaster for the
other road users' futures given the plans to score (:meth:`~editwm_env.forecast.base.Forecaster.forecast`).

* :class:`ExpertPlanner` -- highway-env's IDM + MOBIL driving the ego in a rolled copy of the world
  (:func:`~editwm_env.forecast.rollout.run_forecast`); it remembers its lane-change intent between decisions.
* :class:`ExpertForecaster` (``forecast: "expert"``) -- one future shared by every plan: the other road users of
  the expert planner's own rollout, reacting to the expert and never to the plan being scored (NAVSIM-like,
  non-reactive). No second rollout: the numbers are those of the single look-ahead the env always made.

Adding a forecaster: one module with a :class:`~editwm_env.forecast.base.Forecaster` subclass (``per_plan = True``
for one future per plan) and one entry in :data:`FORECASTERS`; the env's ``forecast`` config field names it.
"""

from __future__ import annotations

import numpy as np

from editwm_env.forecast.base import ExpertPlan, Forecast, Forecaster
from editwm_env.forecast.exact import ExactForecaster
from editwm_env.forecast.expert import ExpertIntent
from editwm_env.forecast.reactive import ReactiveForecaster
from editwm_env.forecast.rollout import PRUNE_MARGIN, run_forecast

__all__ = ["ExpertPlanner", "ExpertForecaster", "FORECASTERS", "make_forecaster"]


class ExpertPlanner:
    """The expert: highway-env's IDM + MOBIL started at the ego's state, planned by rolling a copy of the world.

    Args:
        target_speed: the expert's IDM desired speed [m/s].
        enable_lane_change: the expert's MOBIL switch.
        prune_margin, accelerated: how the world copy is rolled (see :func:`run_forecast`).
    """

    def __init__(self, target_speed: float, enable_lane_change: bool, *, prune_margin: float | None = PRUNE_MARGIN,
                 accelerated: bool = True):
        self.target_speed = float(target_speed)
        self.enable_lane_change = bool(enable_lane_change)
        self.prune_margin = prune_margin
        self.accelerated = accelerated
        self.intent: ExpertIntent | None = None
        """What the expert carries to the next decision (MOBIL target lane, timer); None before the first."""

    def reset(self) -> None:
        self.intent = None

    def plan(self, world, ego) -> ExpertPlan:
        """The expert's plan from now (``world``, a highway-env ``AbstractEnv``, and its ``ego`` are not modified);
        its ``world_future`` is the rollout's shared future of every other road user. Advances the intent."""
        future, self.intent = run_forecast(world, ego, self.target_speed, self.enable_lane_change, self.intent,
                                           prune_margin=self.prune_margin, accelerated=self.accelerated)
        return ExpertPlan(states=future.expert_states, world_future=future)


class ExpertForecaster(Forecaster):
    """One future for every plan: the other road users as they drive while the expert drives the ego."""

    per_plan = False

    def forecast(self, world, ego, plans_world: np.ndarray | None, expert: ExpertPlan) -> Forecast:
        if expert.world_future is None:
            raise ValueError("ExpertForecaster reuses the expert planner's rollout, but this ExpertPlan has no "
                             "world_future; plan with editwm_env.forecast.ExpertPlanner")
        return expert.world_future


FORECASTERS: dict[str, type[Forecaster]] = {
    "expert": ExpertForecaster,
    "reactive": ReactiveForecaster,  # one future per plan: IDM / MOBIL reacting to each plan's ego (numpy)
    "exact": ExactForecaster,  # one highway-env rollout per plan with the ego tracking it (ground truth, slow)
}
"""Forecaster name (the env's ``forecast`` config field) -> class, constructed without arguments."""


def make_forecaster(name: str, tracker_cfg=None) -> Forecaster:
    """The forecaster registered as ``name`` (given the env's ``tracker_cfg`` where it drives the ego itself).
    Raises ValueError naming the registered ones."""
    cls = FORECASTERS.get(name)
    if cls is None:
        raise ValueError(f"unknown forecaster {name!r}; registered: {', '.join(sorted(FORECASTERS))} "
                         "(add one in editwm_env.forecast.forecasters.FORECASTERS)")
    return cls(tracker_cfg=tracker_cfg) if cls.simulates_ego else cls()
