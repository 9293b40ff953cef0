"""``forecast: "exact"`` -- the ground truth of a per-plan future: the world rolled 4 s once per plan.

For every plan to score, a copy of the highway-env road (the accelerated, bit-exact copy of
:mod:`editwm_env.forecast.fast_road`, unpruned) is rolled 40 sub-steps of 0.1 s with the ego *tracking that plan*
exactly as the env's ``_simulate`` drives the real ego (:func:`~editwm_env.core.tracker.densify_plan`, then
:func:`~editwm_env.core.tracker.control` every sub-step, jerk-limited from the command in force, applied to the
ego's own highway-env bicycle), while every other vehicle runs highway-env's IDM / MOBIL and reacts to it. What
the other road users do in that copy is the plan's future: what the real world would do if the ego drove the plan
(up to the scenario's step hooks, which act on the real world only, as in every forecast).

Slow: one rollout costs about as much as the expert's look-ahead (130-420 ms on the default scenes), so 97 plans
take tens of seconds per decision. For validation (``benchmarks.forecast_fidelity``) and small closed-loop runs.
"""

from __future__ import annotations

import copy

import numpy as np

from editwm_env.core.scene import boxes_from_road, ego_state_of, road_users
from editwm_env.core.tracker import DENSE_STEPS, SIM_DT, TrackerConfig, control, densify_plan, prepare
from editwm_env.forecast.base import ExpertPlan, Forecast, Forecaster
from editwm_env.forecast.fast_road import accelerate, accelerates, copy_road, release
from editwm_env.forecast.rollout import FutureRecorder

__all__ = ["ExactForecaster", "rollout_plan", "accel_in_force"]


def accel_in_force(ego) -> float | None:
    """The acceleration command [m/s^2] the ego holds now (highway-env keeps the last ``act`` until the next), the
    tracker's jerk-limiting start; None before the ego was ever commanded. The env's metrics read the same command
    from the history's last speed difference, which equals it up to rounding (and the no-reversing floor at 0 m/s)."""
    action = getattr(ego, "action", None) or {}
    a = action.get("acceleration")
    return None if a is None else float(a)


def _copy_road(world):
    """A copy of ``world.road`` to roll: the accelerated one where there is one (highway-env's ``Road`` and
    ``RegulatedRoad``, the roundabout's ``EntryYieldRoad``: :func:`~editwm_env.forecast.fast_road.accelerates`)."""
    if not accelerates(world.road):  # another Road subclass keeps its own loop: copy the whole world
        return copy.deepcopy(world).road
    road = copy_road(world)
    accelerate(road)
    return road


def rollout_plan(world, ego, plan_world: np.ndarray, tracker_cfg: TrackerConfig = TrackerConfig(),
                 accel0: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Roll a copy of ``world`` (a highway-env ``AbstractEnv``, not modified) 4 s with the ego tracking one plan.

    Args:
        world, ego: the world and its ego vehicle now.
        plan_world: (8, 3) world poses (x, y, heading) at 0.5 .. 4 s.
        tracker_cfg: the tracker that drives the ego (the env's ``config.tracker``).
        accel0: the acceleration command in force now [m/s^2] (None: :func:`accel_in_force` of ``ego``).

    Returns:
        ``xy (41, M, 2)``, ``heading (41, M)``, ``speed (41, M)`` of the M road users other than the ego (in
        :func:`~editwm_env.core.scene.road_users` order, the order of every forecast), and ``ego (41, 4)``: the
        copy's ego (x, y, heading, speed), which is the metrics' simulated plan until a contact.
    """
    plan_world = np.asarray(plan_world, dtype=np.float64)
    if plan_world.shape != (8, 3):
        raise ValueError(f"plan_world must be (8, 3) world poses at 0.5 .. 4 s, got {plan_world.shape}")
    road = _copy_road(world)
    idx = next(i for i, v in enumerate(world.road.vehicles) if v is ego)
    me = road.vehicles[idx]
    state = ego_state_of(me)
    ref = prepare(densify_plan(plan_world[None], state[:3], state[3]))  # laid out once for the 40 commands
    a0 = accel_in_force(ego) if accel0 is None else float(accel0)
    accel = None if a0 is None else np.array([a0])
    others = road_users(road, exclude=me)
    future = FutureRecorder(others, me)
    future.record(0)
    for k in range(DENSE_STEPS - 1):  # the env's _simulate, 40 times
        accel, d = control(tracker_cfg, ego_state_of(me)[None], ref, k, prev_accel=accel)
        me.act({"acceleration": float(accel[0]), "steering": float(d[0])})
        road.act()
        road.step(SIM_DT)
        future.record(k + 1)
    release(road)  # freed now, not at the next full garbage collection
    return future.xy, future.heading, future.speed, future.states


class ExactForecaster(Forecaster):
    """One future per plan, each from its own highway-env rollout with the ego tracking the plan (ground truth).

    Args:
        tracker_cfg: the tracker driving the ego in the copies; it must be the env's ``config.tracker`` for the
            copies' ego to follow the metrics' simulated plans (the registry builds the default one).
    """

    per_plan = True
    simulates_ego = True

    def __init__(self, tracker_cfg: TrackerConfig | None = None):
        self.tracker_cfg = tracker_cfg if tracker_cfg is not None else TrackerConfig()

    def forecast(self, world, ego, plans_world: np.ndarray | None, expert: ExpertPlan) -> Forecast:
        if plans_world is None or np.ndim(plans_world) != 3 or np.shape(plans_world)[1:] != (8, 3):
            raise ValueError(f"ExactForecaster needs plans_world (R, 8, 3), got "
                             f"{None if plans_world is None else np.shape(plans_world)}")
        b = boxes_from_road(world.road, exclude=ego)
        a0 = accel_in_force(ego)
        rolled = [rollout_plan(world, ego, p, self.tracker_cfg, a0) for p in plans_world]
        return Forecast(
            xy=np.stack([r[0] for r in rolled]), heading=np.stack([r[1] for r in rolled]),
            speed=np.stack([r[2] for r in rolled]), length=b.length, width=b.width, kind=b.kind,
            expert_states=np.asarray(expert.states, dtype=np.float64),
        )
