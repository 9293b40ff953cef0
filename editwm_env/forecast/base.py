"""What a forecast is and who makes one: the :class:`Forecast` the metrics score against, the expert's plan
(:class:`ExpertPlan`), and the :class:`Forecaster` interface through which the env asks for the futures of the
other road users *given the plans to score*.

Pure numpy (no highway-env import): :mod:`editwm_env.metrics` imports only this module, so scoring given arrays
needs no simulator.

**Shared or per plan.** A forecast holds either

* one future of the M other road users shared by every plan: ``xy (T, M, 2)``, ``heading``/``speed (T, M)``
  (NAVSIM's non-reactive log replay; the expert rollout of
  :class:`~editwm_env.forecast.forecasters.ExpertForecaster`), or
* one future per scored plan: ``xy (R, T, M, 2)``, ``heading``/``speed (R, T, M)``, future r for plan r, rows in
  :func:`~editwm_env.metrics.score_plans`' order (K candidates, the expert plan, E extra plans).

The metrics score plan r against future r; against a shared future every plan sees the same arrays, and a
per-plan forecast whose R futures are identical scores exactly like the shared one (``tests/test_forecaster.py``).
Object m is the same road user in every future: ``length``, ``width``, ``kind (M,)`` are common to all of them.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from editwm_env.core.frames import pose_world_to_ego
from editwm_env.core.tracker import DENSE_STEPS, PLAN_DT, SIM_DT

if TYPE_CHECKING:  # core.scene imports highway-env; Boxes is imported where it is built
    from editwm_env.core.scene import Boxes

__all__ = ["Forecast", "ExpertPlan", "Forecaster", "plan_from_states"]


def plan_from_states(states: np.ndarray) -> np.ndarray:
    """``states (41, 4)`` at 10 Hz (world x, y, heading, speed) -> ``(8, 3)`` world poses at 0.5 .. 4.0 s."""
    step = int(round(PLAN_DT / SIM_DT))
    return states[step::step, :3].copy()


@dataclass(frozen=True)
class Forecast:
    """A 4 s look-ahead at 10 Hz (T = 41 states, index i is t = 0.1 i s, i = 0 is now). World frame.

    Other road users: M boxes per state, in a fixed order (index m is the same object at every time and in every
    future). Shared (one future for every plan) or per plan (a leading axis of R futures), see the module docstring.
    """

    xy: np.ndarray  # (T, M, 2) or (R, T, M, 2) centres [m]
    heading: np.ndarray  # (T, M) or (R, T, M) [rad]
    speed: np.ndarray  # (T, M) or (R, T, M) [m/s]
    length: np.ndarray  # (M,) [m]
    width: np.ndarray  # (M,) [m]
    kind: np.ndarray  # (M,) 0 vehicle, 1 static obstacle
    expert_states: np.ndarray  # (41, 4) expert-driven ego (x, y, heading, speed)
    pruned: np.ndarray | None = None  # (M,) bool: pruned far away (its boxes extrapolated, not simulated); None: none

    def __post_init__(self) -> None:
        if np.ndim(self.heading) not in (2, 3):
            raise ValueError(f"Forecast.heading must be (T, M) shared or (R, T, M) per plan, "
                             f"got {np.shape(self.heading)}")
        T, M = self.heading.shape[-2:]
        lead = self.heading.shape[:-2]  # () shared, (R,) per plan
        if T != DENSE_STEPS:
            raise ValueError(f"Forecast must have {DENSE_STEPS} states, got {T}")
        if self.xy.shape != (*lead, T, M, 2) or self.speed.shape != (*lead, T, M):
            raise ValueError(f"Forecast arrays disagree: xy {self.xy.shape}, speed {self.speed.shape}, heading "
                             f"{self.heading.shape} (expected xy {(*lead, T, M, 2)}, speed {(*lead, T, M)})")
        for name in ("length", "width", "kind"):
            if np.shape(getattr(self, name)) != (M,):
                raise ValueError(f"Forecast.{name} must be ({M},), one per object, got {np.shape(getattr(self, name))}")
        if self.expert_states.shape != (T, 4):
            raise ValueError(f"expert_states must be ({T}, 4), got {self.expert_states.shape}")
        if self.pruned is not None and np.shape(self.pruned) != (M,):
            raise ValueError(f"pruned must be ({M},) bool or None, got shape {np.shape(self.pruned)}")

    # -- shape ------------------------------------------------------------------------------------------------
    @property
    def per_plan(self) -> bool:
        """True: one future per plan (``xy (R, T, M, 2)``); False: one future shared by every plan."""
        return self.heading.ndim == 3

    @property
    def num_plans(self) -> int | None:
        """R, the number of futures of a per-plan forecast; None for a shared one (it fits any number of plans)."""
        return self.heading.shape[0] if self.per_plan else None

    @property
    def num_objects(self) -> int:
        return self.length.shape[0]

    # -- reading ----------------------------------------------------------------------------------------------
    def objects_at(self, k: np.ndarray, t: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Object m at state t in the future of plan k (any future of a shared forecast). ``k, t, m (Q,)`` int ->
        ``xy (Q, 2)`` [m], ``heading (Q,)`` [rad], ``speed (Q,)`` [m/s]."""
        if self.per_plan:
            return self.xy[k, t, m], self.heading[k, t, m], self.speed[k, t, m]
        return self.xy[t, m], self.heading[t, m], self.speed[t, m]

    def plan(self, r: int) -> "Forecast":
        """The shared forecast plan r is scored against (itself for a shared forecast)."""
        if not self.per_plan:
            return self
        return replace(self, xy=self.xy[r], heading=self.heading[r], speed=self.speed[r])

    def rows(self, index: np.ndarray) -> "Forecast":
        """The futures of a subset of the plans, ``index (Q,)`` int into the R rows, for scoring those plans alone
        (a per-plan forecast of Q futures); a shared forecast serves any subset and is returned as is."""
        if not self.per_plan:
            return self
        return replace(self, xy=self.xy[index], heading=self.heading[index], speed=self.speed[index])

    def boxes_at(self, i: int, plan: int | None = None) -> "Boxes":
        """The M boxes at state ``i`` (of future ``plan`` where the forecast is per plan)."""
        from editwm_env.core.scene import Boxes

        if self.per_plan and plan is None:
            raise ValueError(f"a per-plan forecast ({self.num_plans} futures) needs plan=r to say whose future")
        f = self.plan(plan) if plan is not None else self
        return Boxes(f.xy[i], f.heading[i], f.length, f.width, f.speed[i], f.kind)

    def expert_plan_world(self) -> np.ndarray:
        """(8, 3) expert world poses at 0.5 .. 4.0 s."""
        return plan_from_states(self.expert_states)

    def expert_plan_ego(self) -> np.ndarray:
        """(8, 3) expert plan in the ego frame at t = 0."""
        e0 = self.expert_states[0]
        return pose_world_to_ego(self.expert_plan_world(), e0[:2], e0[2])

    # -- building ---------------------------------------------------------------------------------------------
    def repeat(self, R: int) -> "Forecast":
        """A per-plan forecast of ``R`` copies of this shared future (scores exactly like the shared one)."""
        if self.per_plan:
            raise ValueError(f"repeat() takes a shared forecast; this one already has {self.num_plans} futures")
        rep = lambda a: np.repeat(a[None], R, axis=0)  # noqa: E731
        return replace(self, xy=rep(self.xy), heading=rep(self.heading), speed=rep(self.speed))

    @staticmethod
    def stack(futures: list["Forecast"]) -> "Forecast":
        """A per-plan forecast from R shared ones (future r = ``futures[r]``), which must describe the same objects
        (length, width, kind) and the same expert states; ``pruned`` is kept only where all agree."""
        if not futures or any(f.per_plan for f in futures):
            raise ValueError("Forecast.stack needs a non-empty list of shared forecasts, one per plan")
        f0 = futures[0]
        for r, f in enumerate(futures[1:], 1):
            same = all(np.array_equal(getattr(f, n), getattr(f0, n))
                       for n in ("length", "width", "kind", "expert_states"))
            if not same:
                raise ValueError(f"future {r} describes other objects or another expert than future 0: the M objects "
                                 "(length, width, kind) and expert_states must be the same in every future")
        agree = all(f.pruned is not None and np.array_equal(f.pruned, f0.pruned) for f in futures)
        pruned = f0.pruned if agree else None
        return replace(f0, xy=np.stack([f.xy for f in futures]), heading=np.stack([f.heading for f in futures]),
                       speed=np.stack([f.speed for f in futures]), pruned=pruned)

    @staticmethod
    def static(states: np.ndarray, boxes: "Boxes") -> "Forecast":
        """A forecast in which every object keeps its pose (for hand-built test scenes). ``states (41, 4)``."""
        T = DENSE_STEPS
        return Forecast(
            xy=np.repeat(boxes.xy[None], T, axis=0),
            heading=np.repeat(boxes.heading[None], T, axis=0),
            speed=np.zeros((T, len(boxes))),
            length=boxes.length,
            width=boxes.width,
            kind=boxes.kind,
            expert_states=np.asarray(states, dtype=np.float64),
        )


@dataclass(frozen=True)
class ExpertPlan:
    """The expert planner's decision: its ego trajectory, and the world's future it saw while planning.

    states: (41, 4) expert-driven ego at 10 Hz, world (x, y, heading, speed); states[0] is the ego now.
    world_future: the other road users' shared future while the expert drives (its ``expert_states`` are
        ``states``), where the planner rolled the world to plan (today's expert does); None otherwise.
    """

    states: np.ndarray
    world_future: Forecast | None = None

    def __post_init__(self) -> None:
        if np.shape(self.states) != (DENSE_STEPS, 4):
            raise ValueError(f"ExpertPlan.states must be ({DENSE_STEPS}, 4) world (x, y, heading, speed) at 10 Hz, "
                             f"got {np.shape(self.states)}")

    def plan_world(self) -> np.ndarray:
        """(8, 3) world poses at 0.5 .. 4.0 s."""
        return plan_from_states(self.states)

    def plan_ego(self) -> np.ndarray:
        """(8, 3) the plan in the ego frame at t = 0 (x forward, y left, heading CCW)."""
        e0 = self.states[0]
        return pose_world_to_ego(self.plan_world(), e0[:2], e0[2])


class Forecaster(ABC):
    """Predicts the other road users' futures for the plans the env is about to score.

    One instance per env, asked once per scored decision (and again for extra plans, e.g. a free trajectory action,
    where ``per_plan``). Implementations live one per module under :mod:`editwm_env.forecast` and are looked up by
    name in :data:`editwm_env.forecast.forecasters.FORECASTERS` (the env's ``forecast`` config field).
    """

    per_plan: ClassVar[bool] = False
    """True: :meth:`forecast` needs the plans and returns one future per plan; False: one future for all."""
    simulates_ego: ClassVar[bool] = False
    """True where the forecaster drives the ego along each plan itself: it is built with the env's tracker config
    (``cls(tracker_cfg=...)``) so that its ego moves as the metrics' simulated plan does."""

    def reset(self) -> None:
        """Forget anything carried between decisions (called at every env reset)."""

    @abstractmethod
    def forecast(self, world, ego, plans_world: np.ndarray | None, expert: ExpertPlan) -> Forecast:
        """The futures of every road user but the ego, 4 s at 10 Hz.

        Args:
            world, ego: the highway-env world (an ``AbstractEnv``) and its ego vehicle, now; never modified.
            plans_world: (R, 8, 3) world poses (x, y, heading) at 0.5 .. 4 s of the plans to score, in
                ``score_plans``' row order (K candidates, the expert plan, E extras); None where ``per_plan`` is False.
            expert: the expert planner's decision now (its states become ``Forecast.expert_states``).

        Returns:
            A shared :class:`Forecast`, or (``per_plan``) one with R futures, future r for ``plans_world[r]``.
        """
