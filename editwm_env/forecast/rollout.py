"""The world rolled 4 s with the expert driving the ego: one exact look-ahead of every other road user.

highway-env is deterministic given its state, so a deep copy of the world rolled forward *is* the future the
other drivers will follow if the ego drives like the expert. The ego stays in the copy (removing it would change
other drivers' lane changes): it is swapped for an IDM/MOBIL vehicle (:func:`~editwm_env.forecast.expert.make_expert`)
started from the ego's current state. The same rollout gives the expert plan and, shared by every plan, the
future of the others (:class:`~editwm_env.forecast.forecasters.ExpertForecaster`).

Cost. :func:`run_forecast` copies only the road (sharing the read-only network) and rolls it on the accelerated
copy of :mod:`editwm_env.forecast.fast_road` (highway-env's results bit for bit with about a third of the work).
Optionally it also prunes: vehicles beyond :func:`prune_radius` become cheap "ghosts"; the default margin
:data:`PRUNE_MARGIN` keeps every vehicle near the ego within 1e-4 m of the unpruned forecast (measured, see there).
``benchmarks/speed.py`` reports both, ``tests/test_forecast.py`` checks both.
"""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np

from editwm_env.core.scene import boxes_from_road, ego_state_of, road_users
from editwm_env.core.tracker import DENSE_STEPS, PLAN_DT, SIM_DT
from editwm_env.forecast.base import Forecast
from editwm_env.forecast.expert import ExpertIntent, make_expert, stop_plan_at_crash
from editwm_env.forecast.fast_road import accelerate, accelerates, copy_road, release
from editwm_env.forecast.vector_road import vector_forecast

__all__ = ["run_forecast", "prune_radius", "max_position_error", "PRUNE_MARGIN", "HORIZON"]


HORIZON = (DENSE_STEPS - 1) * SIM_DT  # [s] forecast length
PRUNE_MARGIN = 250.0
"""Default chain margin of :func:`prune_radius` [m]. Measured with ``python -m benchmarks.speed --sweep --seed 100``
(3 scenarios x 2 drivers, the expert and the keep-lane candidate, x 8 episodes, every 5th decision: 488 states): the
largest error against the unpruned forecast was 3.4e-5 m for vehicles that come within 30 m of the ego and 9.1e-5 m
on the expert's states. A 150 m margin gave 4.8e-3 m on the expert: a ghost changed a far vehicle's lane change, and
the change came down a chain of followers. At the default scene size pruning saves little: 3-4 % of the forecast on
highway and merge, 13 % on two-way (far oncoming traffic)."""


def prune_radius(ego, vehicles, margin: float) -> float:
    """Distance from the ego beyond which a vehicle is pruned [m]: ``HORIZON x (ego speed + fastest speed) + margin``.

    Nothing beyond ``HORIZON x (ego speed + fastest speed)`` can reach the ego's position, nor be reached by it,
    within the horizon ("fastest" counts every vehicle's speed and desired speed); ``margin`` covers the chains of
    drivers through which a pruned vehicle still acts on the ego's neighbours (a follower's IDM reacts to its
    leader however far it is).
    """
    fastest = max([0.0] + [max(float(v.speed), float(getattr(v, "target_speed", 0.0))) for v in vehicles])
    return HORIZON * (max(float(ego.speed), 0.0) + fastest) + float(margin)


def run_forecast(
    world, ego, target_speed: float, enable_lane_change: bool, intent: ExpertIntent | None = None, *,
    prune_margin: float | None = PRUNE_MARGIN, accelerated: bool = True, vectorised: bool = True,
) -> tuple[Forecast, ExpertIntent]:
    """Roll a deep copy of ``world`` (a highway-env ``AbstractEnv``) 4 s with the expert driving the ego.

    Args:
        world, ego: the real world and its ego vehicle (neither is modified).
        target_speed, enable_lane_change: the expert's IDM desired speed [m/s] and MOBIL switch.
        intent: what the expert carried over from the previous decision.
        prune_margin: vehicles farther from the ego than :func:`prune_radius` with this margin [m] become ghosts:
            visible to the others, they keep their lane and offset and only follow the vehicle ahead with their own
            IDM (their forecast boxes follow that path). None: no pruning, the exact look-ahead.
        accelerated: use the cheaper copy (the road only, sharing the read-only road network) and the faster road
            (:class:`_ForecastRoad`); with ``prune_margin=None`` the result is bit-for-bit that of highway-env's own
            loop on a deep copy of the whole env, which ``accelerated=False`` runs (for tests and benchmarks). A
            world whose road is neither highway-env's ``Road`` nor its ``RegulatedRoad`` (the junctions' priorities)
            nor the roundabout's ``EntryYieldRoad`` always gets that plain, unpruned loop.
        vectorised: with ``accelerated``, roll the world on arrays (:mod:`editwm_env.forecast.vector_road`) where
            it applies -- the accelerated road's result (bit for bit where numpy's array math is its scalar math),
            unpruned, in a fraction of the time; elsewhere (or False) the accelerated road.

    Raises:
        ValueError: ``prune_margin`` given with ``accelerated=False``.

    Returns:
        The forecast and the expert's intent after the first 0.5 s (what it would carry to the next decision).
    """
    if not accelerated and prune_margin is not None:
        raise ValueError("pruning needs the accelerated road: pass prune_margin=None with accelerated=False")
    if not accelerates(world.road):  # another Road subclass (its own rules) keeps its own loop, unpruned
        accelerated, prune_margin = False, None
    if accelerated and vectorised:
        done = vector_forecast(world, ego, target_speed, enable_lane_change, intent)
        if done is not None:
            forecast, next_intent = done
            if prune_margin is not None:  # nothing pruned: every vehicle simulated
                forecast = replace(forecast, pruned=np.zeros(forecast.num_objects, dtype=bool))
            return forecast, next_intent
    if accelerated:
        road = copy_road(world)
    else:
        sim = copy.deepcopy(world)
        road = sim.road
    idx = next(i for i, v in enumerate(world.road.vehicles) if v is ego)
    expert = make_expert(road.vehicles[idx], road, target_speed, enable_lane_change, intent,
                         route=getattr(world, "ego_route", None))
    road.vehicles[idx] = expert
    if not accelerated and sim.controlled_vehicles:
        sim.controlled_vehicles = [expert]
    if accelerated:
        accelerate(road)  # after the swap: the expert gets its fast class too
    if prune_margin is not None:
        radius = prune_radius(expert, road.vehicles, prune_margin)
        road.make_ghosts([v for v in road.vehicles
                          if v is not expert and np.hypot(*(v.position - expert.position)) > radius])
    others = road_users(road, exclude=expert)
    future = FutureRecorder(others, expert)
    xy, heading, speed, states = future.xy, future.heading, future.speed, future.states
    next_intent = ExpertIntent()
    future.record(0)
    crashed_at = None
    for i in range(1, DENSE_STEPS):
        road.act()
        road.step(SIM_DT)
        future.record(i)
        if crashed_at is None and expert.crashed:
            crashed_at = i
        if i == int(round(PLAN_DT / SIM_DT)):
            next_intent = ExpertIntent(tuple(expert.target_lane_index), float(expert.timer),
                                       yielding=bool(getattr(road, "CARRIES_YIELD", False)
                                                     and getattr(expert, "is_yielding", False)))
    stop_plan_at_crash(states, crashed_at)
    b = boxes_from_road(road, exclude=expert)
    pruned = np.array([id(o) in road._ghosts for o in others], dtype=bool) if prune_margin is not None else None
    forecast = Forecast(xy, heading, speed, b.length, b.width, b.kind, states, pruned)
    release(road)  # freed now, not at the next full garbage collection
    return forecast, next_intent


class FutureRecorder:
    """The 41 states of a rollout, recorded in place: every other road user's pose and speed, and the ego's state.

    ``xy (T, M, 2)``, ``heading (T, M)``, ``speed (T, M)`` of ``others`` (world frame) and ``states (T, 4)`` of ``ego``
    (x, y, heading, speed); :meth:`record` fills row ``i`` from the vehicles as they are now.
    """

    def __init__(self, others: list, ego):
        T, M = DENSE_STEPS, len(others)
        self.others, self.ego = others, ego
        self.xy, self.heading, self.speed = np.empty((T, M, 2)), np.empty((T, M)), np.empty((T, M))
        self.states = np.empty((T, 4))

    def record(self, i: int) -> None:
        if self.others:
            self.xy[i] = [o.position for o in self.others]
            self.heading[i] = [o.heading for o in self.others]
            self.speed[i] = [o.speed for o in self.others]
        self.states[i] = ego_state_of(self.ego)


def max_position_error(reference: Forecast, other: Forecast, near: float = 30.0) -> tuple[float, float]:
    """How far ``other`` strays from ``reference`` (the same world forecast two ways, e.g. pruned and not) [m].

    Returns:
        The largest centre distance between the two, over the 41 states, of the objects that come within ``near``
        of the reference's expert ego at some state (0 if none does), and the largest (x, y) distance between the
        two expert trajectories.
    """
    if reference.xy.shape != other.xy.shape:
        raise ValueError(f"forecasts of different scenes: xy {reference.xy.shape} vs {other.xy.shape}")
    gap = np.linalg.norm(reference.xy - reference.expert_states[:, None, :2], axis=-1).min(axis=0)  # (M,)
    err = np.linalg.norm(reference.xy - other.xy, axis=-1).max(axis=0) if reference.num_objects else np.zeros(0)
    close = gap <= near
    expert = float(np.linalg.norm(reference.expert_states[:, :2] - other.expert_states[:, :2], axis=-1).max())
    return (float(err[close].max()) if close.any() else 0.0), expert
