"""Action spaces of the EditWM environment, and the trajectory parametrisation in which every sample is valid.

* ``"candidate"``: ``Discrete(96)``, an index into this step's ``obs["candidates"]``.
* ``"trajectory"``: a raw ``(8, 3)`` ego-frame plan (x fwd [m], y left [m], heading CCW [rad]) at 0.5 .. 4 s,
  checked by :func:`editwm_env.env.validate_plan` (a Box cannot express "no reversing"; :class:`PlanBox` samples
  valid plans all the same).
* ``"trajectory_params"``: a ``Box(-1, 1, (8, 2))`` of per-step (longitudinal, lateral) controls mapped by
  :func:`params_to_plan` to a plan that cannot reverse, stop-and-turn, leave +-``max_offset`` sideways or exceed
  ``max_speed``: every ``action_space.sample()`` is a plan ``validate_plan`` accepts (what RL algorithms need).

The parametrisation, per pose k = 1 .. 8 (0.5 s apart), from the current speed v_0::

    a_k = u_lon,k * accel  if u_lon,k >= 0  else  u_lon,k * decel            [m/s^2]
    v_k = clip(v_{k-1} + a_k * 0.5, 0, max_speed)                             [m/s]
    dx_k = (v_{k-1} + v_k) / 2 * 0.5                                          [m]   (trapezoid: never < 0)
    y_k = clip(y_{k-1} + u_lat,k * tan(max_heading) * dx_k, -max_offset, max_offset)   [m]
    heading_k = atan2(y_k - y_{k-1}, dx_k)  (the previous heading while stopped)       [rad], |.| <= max_heading

With ``max_heading <= 45 deg`` no step can move backwards along the previous heading (its along-track component
is >= dx_k cos(2 max_heading) / cos(max_heading) >= 0). The zero action keeps the lane and the speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from editwm_env.core.candidates import NUM_CANDIDATES
from editwm_env.core.tracker import PLAN_DT, PLAN_STEPS

__all__ = ["ACTION_MODES", "TrajectoryParams", "PlanBox", "action_space", "params_to_plan"]

ACTION_MODES = ("candidate", "trajectory", "trajectory_params")


@dataclass(frozen=True)
class TrajectoryParams:
    """Limits of the ``trajectory_params`` action (nuPlan-like comfort magnitudes, one lane change each way)."""

    accel: float = 3.0
    """Acceleration at u_lon = +1 [m/s^2]."""
    decel: float = 6.0
    """Deceleration at u_lon = -1 [m/s^2]."""
    max_speed: float = 35.0
    """No pose is planned faster than this [m/s] (the candidates' limit)."""
    max_heading: float = 0.25
    """Largest heading relative to the current one [rad] (about 14 deg); must be <= pi / 4."""
    max_offset: float = 8.0
    """Largest lateral offset from the current position [m] (two 4 m lanes)."""

    def __post_init__(self) -> None:
        if not 0 < self.max_heading <= np.pi / 4:
            raise ValueError(f"max_heading must be in (0, pi/4] rad (no reversing), got {self.max_heading}")
        if min(self.accel, self.decel, self.max_speed, self.max_offset) <= 0:
            raise ValueError("accel, decel, max_speed and max_offset must be > 0")


class PlanBox(spaces.Box):
    """The raw 'trajectory' Box, (8, 3) within the plan limits, whose :meth:`sample` draws *valid* plans (random
    ``trajectory_params`` controls from a random speed in [0, 35] m/s), so Gymnasium's checker and random agents can
    step it. ``contains`` / bounds / equality are the Box's: a Box cannot express "no reversing" between poses, so
    ``validate_plan`` still rejects some points of it."""

    def sample(self, mask=None, probability=None) -> np.ndarray:
        if mask is not None or probability is not None:
            raise ValueError("PlanBox.sample takes no mask or probability")
        u = self.np_random.uniform(-1.0, 1.0, (PLAN_STEPS, 2))
        speed = float(self.np_random.uniform(0.0, TrajectoryParams().max_speed))
        return np.clip(params_to_plan(u, speed), self.low, self.high).astype(self.dtype)


def action_space(mode: str, low: np.ndarray | None = None, high: np.ndarray | None = None) -> spaces.Space:
    """The space of an action mode; ``low`` / ``high`` (8, 3) bound the raw 'trajectory' Box."""
    if mode == "candidate":
        return spaces.Discrete(NUM_CANDIDATES)
    if mode == "trajectory":
        return PlanBox(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
    if mode == "trajectory_params":
        return spaces.Box(-1.0, 1.0, (PLAN_STEPS, 2), np.float32)
    raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {mode!r}")


def params_to_plan(params: np.ndarray, speed: float, limits: TrajectoryParams = TrajectoryParams()) -> np.ndarray:
    """(8, 2) controls in [-1, 1] (values outside are clipped) and the current speed [m/s] -> (8, 3) float64 plan.

    Raises:
        ValueError: if ``params`` is not (8, 2) or holds NaN / inf.
    """
    u = np.asarray(params, dtype=np.float64)
    if u.shape != (PLAN_STEPS, 2):
        raise ValueError(f"a trajectory_params action must have shape ({PLAN_STEPS}, 2) = (longitudinal, lateral) "
                         f"controls in [-1, 1] per 0.5 s step; got shape {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ValueError("a trajectory_params action must be finite (it holds NaN or inf)")
    u = np.clip(u, -1.0, 1.0)
    plan = np.zeros((PLAN_STEPS, 3))
    v, x, y, h = min(max(float(speed), 0.0), limits.max_speed), 0.0, 0.0, 0.0
    slope = np.tan(limits.max_heading)
    for k in range(PLAN_STEPS):
        a = u[k, 0] * (limits.accel if u[k, 0] >= 0 else limits.decel)
        v_new = min(max(v + a * PLAN_DT, 0.0), limits.max_speed)
        dx = 0.5 * (v + v_new) * PLAN_DT
        y_new = min(max(y + u[k, 1] * slope * dx, -limits.max_offset), limits.max_offset)
        if dx > 1e-9:  # clipped: at dx ~ 1e-9 the lateral difference has lost digits (2.8e-10 rad over, found once)
            h = min(max(float(np.arctan2(y_new - y, dx)), -limits.max_heading), limits.max_heading)
        x, y, v = x + dx, y_new, v_new
        plan[k] = (x, y, h)
    return plan
