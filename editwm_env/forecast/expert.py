"""The expert driver: highway-env's IDM + MOBIL model put in the ego's place (the expert planner's policy).

:func:`make_expert` builds it at the ego's state, carrying over the MOBIL target lane and lane-change timer the
expert remembered from the previous decision (:class:`ExpertIntent`). Which world it drives in -- a rolled copy of
the real one, today -- is :mod:`editwm_env.forecast.rollout`'s business; the planner that keeps the intent between
decisions is :class:`editwm_env.forecast.forecasters.ExpertPlanner`.
"""

from __future__ import annotations

from dataclasses import dataclass

from highway_env.vehicle.behavior import IDMVehicle

__all__ = ["ExpertIntent", "ExpertVehicle", "make_expert"]


@dataclass
class ExpertIntent:
    """What the expert remembers between decisions: its MOBIL target lane and lane-change timer."""

    target_lane_index: tuple | None = None
    timer: float | None = None


class ExpertVehicle(IDMVehicle):
    """highway-env's IDM + MOBIL driver, with the ego's no-reversing floor (plain IDM backs away when stopped
    too close to a leader) and a comfortable free-road acceleration: highway-env's 3 m/s^2 breaks nuPlan's
    2.40 m/s^2 comfort bound, which would fail history comfort (HC) of every plan after the expert's warm-up."""

    COMFORT_ACC_MAX = 2.0  # [m/s^2]

    def step(self, dt: float) -> None:
        super().step(dt)
        if self.speed < 0.0:
            self.speed = 0.0


def make_expert(ego, road, target_speed: float, enable_lane_change: bool, intent: ExpertIntent | None) -> IDMVehicle:
    """An ``IDMVehicle`` at the ego's state on ``road``; keeps a still-valid target lane from ``intent``."""
    lane_index = road.network.get_closest_lane_index(ego.position, ego.heading)
    target = lane_index
    if intent is not None and intent.target_lane_index is not None:
        t = intent.target_lane_index
        if t[:2] == lane_index[:2] and abs(t[2] - lane_index[2]) <= 1:
            target = t
    expert = ExpertVehicle(
        road,
        ego.position.copy(),
        heading=float(ego.heading),
        speed=float(ego.speed),
        target_lane_index=target,
        target_speed=float(target_speed),
        enable_lane_change=enable_lane_change,
        timer=intent.timer if intent is not None else None,
    )
    expert.LENGTH, expert.WIDTH = ego.LENGTH, ego.WIDTH
    return expert
