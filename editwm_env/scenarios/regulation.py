"""The roundabout's priority rule: highway-env 1.12.1's ``RegulatedRoad`` with a yield that holds until the way is
clear at the speed the yielder would go with (:class:`EntryYieldRoad`).

highway-env's rule (``RegulatedRoad.enforce_road_rules``): twice a second (``REGULATION_FREQUENCY``) every pair of
vehicles whose constant-speed predictions (3 s in 0.25 s steps, rectangles 1.5 lengths by 0.9 widths) overlap is a
conflict, and the one on the lower-priority lane yields: its desired speed drops to 0 (IDM brakes). At the next
check (``YIELD_DURATION`` 0) every yielder is released -- its desired speed becomes the lane's speed limit -- and
yields again only if the conflict is predicted again. But a yielder that has slowed down predicts itself at its own,
low speed: stopped at the line, it predicts standing there, sees no conflict, is released, accelerates and enters
in front of the circulating car it had yielded to. With that rule the roundabout's expert collided at fault in 3 of
20 held-out episodes, each in its first 4 s, entering in front of a circulating car (on tuning seed 20016 through the
expert's yield being lost at each decision, the third point below; 0 of 20 with all three).

Deviations from highway-env, both in :class:`EntryYieldRoad` (the forecast copy,
:class:`editwm_env.forecast.fast_road._ForecastEntryYieldRoad`, inherits this rule and only accelerates the road's
step):

* **the lower-priority vehicle of a pair is predicted going:** from its speed, accelerating at its comfortable
  acceleration (``COMFORT_ACC_MAX``) up to the speed it would drive at (:func:`go_speed`: its desired speed; a
  yielder's, the one it had before it yielded) and then at that speed (:func:`go_distances`), along the same route
  as highway-env's prediction. So it keeps yielding until the entry it would make if released is clear. The
  higher-priority vehicle, and both of a pair on lanes of equal priority, keep highway-env's constant-speed
  prediction (a vehicle already faster than its go speed too: it is predicted at its speed, as in highway-env).
* **the env's expert carries its yield from one decision to the next** (:attr:`EntryYieldRoad.CARRIES_YIELD`, read
  by :func:`editwm_env.forecast.rollout.run_forecast`): each decision's expert is a new vehicle in a new copy of
  the road, whose first rule check comes 0.4 s into the plan, so every plan began with 0.4 s of acceleration and only
  its last 0.1 s (of the 0.5 s the ego drives) obeyed a yield; the ego came on at its approach speed and entered in
  front of the ring car (tuning seed 20016). The expert now starts yielding where the previous decision's expert was
  yielding 0.5 s into its plan (after the check the real road would make then), until the next check releases it.
* **a released yielder resumes its own desired speed** (the one it had when it began to yield), not the lane's
  speed limit (20 m/s, highway-env's default, on every lane of the roundabout: a released entering car and the
  expert would otherwise drive for 20 m/s round a ring of radius 20-24 m).

Everything else is highway-env's: the check times, the horizon, the conflict geometry, who yields
(``respect_priorities``) and that only ``ControlledVehicle`` drivers other than ``MDPVehicle`` can be made to yield
(the env's ego, driven by its tracker, never is; its expert, an ``IDMVehicle`` in the forecast copy, is). The
intersection keeps highway-env's ``RegulatedRoad`` unchanged.
"""

from __future__ import annotations

import numpy as np
from highway_env import utils
from highway_env.road.regulation import RegulatedRoad
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle

__all__ = ["EntryYieldRoad", "go_speed", "go_distances", "conflict", "can_yield", "CHECK_TIMES"]

CHECK_TIMES = np.arange(0.25, 3, 0.25)  # [s] highway-env's is_conflict_possible(horizon=3, step=0.25)
_SLACK = 1e-6  # [m] margin on the vectorised distance pre-check (its rounding error is ~1e-12 m)


def can_yield(v) -> bool:
    """Whether highway-env's rule can make ``v`` yield (a ``ControlledVehicle`` other than an ``MDPVehicle``)."""
    return isinstance(v, ControlledVehicle) and not isinstance(v, MDPVehicle)


def go_speed(v) -> float:
    """The speed [m/s] ``v`` would drive at if it went now: its desired speed, or for a yielder (desired speed 0)
    the one it resumes when released."""
    if getattr(v, "is_yielding", False):
        return float(getattr(v, "yield_resume_speed", v.lane.speed_limit))
    return float(v.target_speed)


def go_distances(speed: float, target: float, accel: float, times: np.ndarray) -> np.ndarray:
    """Distance [m] covered after each of ``times`` [s] starting at ``speed``, accelerating at ``accel`` up to
    ``target`` and holding it; at constant ``speed`` where it is already at or above ``target``."""
    times = np.asarray(times, dtype=np.float64)
    if speed >= target or accel <= 0.0:
        return speed * times
    t1 = (target - speed) / accel
    ramp = speed * times + 0.5 * accel * times ** 2
    cruise = speed * t1 + 0.5 * accel * t1 ** 2 + target * (times - t1)
    return np.where(times <= t1, ramp, cruise)


def predict_going(v, times: np.ndarray):
    """``v``'s prediction along its route (its own ``predict_trajectory_constant_speed``, so its route rules) at the
    distances of :func:`go_distances`, or None where that is highway-env's constant-speed one (``v`` cannot yield,
    has no comfortable acceleration, or already drives at its go speed or faster)."""
    accel = getattr(v, "COMFORT_ACC_MAX", None)
    if not can_yield(v) or accel is None:
        return None
    speed, target = float(v.speed), go_speed(v)
    if speed >= target:
        return None
    distances = go_distances(speed, target, float(accel), times)
    saved = v.speed
    try:  # the vehicle's own prediction with unit speed at 'times' = distances: s + 1.0 * d, exactly s + d
        v.speed = 1.0
        return v.predict_trajectory_constant_speed(distances)
    finally:
        v.speed = saved


def conflict(v1, v2, pred_1, pred_2) -> bool:
    """``RegulatedRoad.is_conflict_possible`` given both predictions (highway-env 1.12.1, line for line)."""
    (positions_1, headings_1), (positions_2, headings_2) = pred_1, pred_2
    for position_1, heading_1, position_2, heading_2 in zip(positions_1, headings_1, positions_2, headings_2):
        if np.linalg.norm(position_2 - position_1) > v1.LENGTH:
            continue
        if utils.rotated_rectangles_intersect((position_1, 1.5 * v1.LENGTH, 0.9 * v1.WIDTH, heading_1),
                                              (position_2, 1.5 * v2.LENGTH, 0.9 * v2.WIDTH, heading_2)):
            return True
    return False


class EntryYieldRoad(RegulatedRoad):
    """highway-env's ``RegulatedRoad`` whose lower-priority vehicles are predicted going (see the module): a yield
    holds until the way is clear at the speed the yielder would go with; a released yielder resumes its own
    desired speed. Each vehicle's predictions are made once per check (they depend on its state and route only,
    which the rule does not change) and the pairs a vectorised distance bound rules out at every time are skipped
    (conservative by :data:`_SLACK`, so the result is that of the plain pairwise loop)."""

    CARRIES_YIELD = True
    """The env's expert carries its yield to the next decision (:class:`editwm_env.forecast.expert.ExpertIntent`'s
    ``yielding``): each decision's expert is a new vehicle, and the rule's next check comes 0.4 s into its plan."""

    def enforce_road_rules(self) -> None:
        for v in self.vehicles:  # release the previous yielders (YIELD_DURATION 0: all of them)
            if getattr(v, "is_yielding", False):
                if v.yield_timer >= self.YIELD_DURATION * self.REGULATION_FREQUENCY:
                    v.target_speed = getattr(v, "yield_resume_speed", v.lane.speed_limit)
                    delattr(v, "color")
                    v.is_yielding = False
                else:
                    v.yield_timer += 1
        vehicles = self.vehicles
        n = len(vehicles)
        if n < 2:
            return
        times = CHECK_TIMES
        constant = [v.predict_trajectory_constant_speed(times) for v in vehicles]
        going = [predict_going(v, times) or constant[k] for k, v in enumerate(vehicles)]
        priority = np.array([v.lane.priority for v in vehicles])
        lower = priority[:, None] < priority[None, :]  # (n, n): vehicle i yields to j in a conflict

        def xy(preds):
            return np.array([[np.asarray(p, dtype=np.float64) for p in positions] for positions, _ in preds])

        pos_c, pos_g = xy(constant), xy(going)  # (n, T, 2)
        pos_i = np.where(lower[:, :, None, None], pos_g[:, None], pos_c[:, None])  # (n, n, T, 2): i's, paired with j
        pos_j = np.where(lower.T[:, :, None, None], pos_g[None, :], pos_c[None, :])  # j's, paired with i
        dist = np.sqrt(((pos_i - pos_j) ** 2).sum(-1))  # (n, n, T)
        length = np.array([v.LENGTH for v in vehicles], dtype=np.float64)
        maybe = (~(dist > length[:, None, None] + _SLACK)).any(axis=-1)  # v_i's LENGTH, as highway-env
        for i in range(n - 1):
            for j in range(i + 1, n):
                if not maybe[i, j]:
                    continue
                pred_i = going[i] if lower[i, j] else constant[i]
                pred_j = going[j] if lower[j, i] else constant[j]
                if conflict(vehicles[i], vehicles[j], pred_i, pred_j):
                    yielding_vehicle = self.respect_priorities(vehicles[i], vehicles[j])
                    if yielding_vehicle is not None and can_yield(yielding_vehicle):
                        if not getattr(yielding_vehicle, "is_yielding", False):
                            yielding_vehicle.yield_resume_speed = float(yielding_vehicle.target_speed)
                        yielding_vehicle.color = self.YIELDING_COLOR
                        yielding_vehicle.target_speed = 0
                        yielding_vehicle.is_yielding = True
                        yielding_vehicle.yield_timer = 0
