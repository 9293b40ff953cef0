"""The privileged look-ahead: one exact 4 s forecast of the world per decision, with the expert driving the ego.

highway-env is deterministic given its state, so a deep copy of the world rolled forward *is* the future the
other drivers will follow if the ego drives like the expert. The ego stays in the copy (removing it would change
other drivers' lane changes): it is swapped for an IDM/MOBIL vehicle (highway-env's ``IDMVehicle``) started from
the ego's current state. One forecast serves the expert plan, the candidate labels, the oracle and the metrics.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle

from editwm_env.frames import pose_world_to_ego
from editwm_env.scene import Boxes, boxes_from_road, ego_state_of, road_users
from editwm_env.tracker import DENSE_STEPS, PLAN_DT, SIM_DT

__all__ = ["Forecast", "ExpertIntent", "ExpertVehicle", "make_expert", "run_forecast"]


@dataclass(frozen=True)
class Forecast:
    """A 4 s look-ahead at 10 Hz (41 states, index i is t = 0.1 i s, i = 0 is now). World frame.

    Other road users: M boxes per state, in a fixed order (index m is the same object at every time).
    """

    xy: np.ndarray  # (41, M, 2) centres [m]
    heading: np.ndarray  # (41, M) [rad]
    speed: np.ndarray  # (41, M) [m/s]
    length: np.ndarray  # (M,) [m]
    width: np.ndarray  # (M,) [m]
    kind: np.ndarray  # (M,) 0 vehicle, 1 static obstacle
    expert_states: np.ndarray  # (41, 4) expert-driven ego (x, y, heading, speed)

    def __post_init__(self) -> None:
        T, M = self.heading.shape
        if T != DENSE_STEPS:
            raise ValueError(f"Forecast must have {DENSE_STEPS} states, got {T}")
        if self.xy.shape != (T, M, 2) or self.speed.shape != (T, M):
            raise ValueError(f"Forecast arrays disagree: xy {self.xy.shape}, speed {self.speed.shape}, M = {M}")
        if self.expert_states.shape != (T, 4):
            raise ValueError(f"expert_states must be ({T}, 4), got {self.expert_states.shape}")

    @property
    def num_objects(self) -> int:
        return self.length.shape[0]

    def boxes_at(self, i: int) -> Boxes:
        return Boxes(self.xy[i], self.heading[i], self.length, self.width, self.speed[i], self.kind)

    def expert_plan_world(self) -> np.ndarray:
        """(8, 3) expert world poses at 0.5 .. 4.0 s."""
        step = int(round(PLAN_DT / SIM_DT))
        return self.expert_states[step::step, :3].copy()

    def expert_plan_ego(self) -> np.ndarray:
        """(8, 3) expert plan in the ego frame at t = 0."""
        e0 = self.expert_states[0]
        return pose_world_to_ego(self.expert_plan_world(), e0[:2], e0[2])

    @staticmethod
    def static(states: np.ndarray, boxes: Boxes) -> "Forecast":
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


@dataclass
class ExpertIntent:
    """What the expert remembers between decisions: its MOBIL target lane and lane-change timer."""

    target_lane_index: tuple | None = None
    timer: float | None = None


class ExpertVehicle(IDMVehicle):
    """highway-env's IDM + MOBIL driver, with the ego's no-reversing floor (plain IDM backs away when stopped
    too close to a leader)."""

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


def run_forecast(
    world, ego, target_speed: float, enable_lane_change: bool, intent: ExpertIntent | None = None
) -> tuple[Forecast, ExpertIntent]:
    """Roll a deep copy of ``world`` (a highway-env ``AbstractEnv``) 4 s with the expert driving the ego.

    Returns the forecast and the expert's intent after the first 0.5 s (what it would carry to the next decision).
    The real world is not touched.
    """
    sim = copy.deepcopy(world)
    road = sim.road
    idx = next(i for i, v in enumerate(world.road.vehicles) if v is ego)
    expert = make_expert(road.vehicles[idx], road, target_speed, enable_lane_change, intent)
    road.vehicles[idx] = expert
    if sim.controlled_vehicles:
        sim.controlled_vehicles = [expert]
    others = road_users(road, exclude=expert)
    T, M = DENSE_STEPS, len(others)
    xy = np.empty((T, M, 2))
    heading = np.empty((T, M))
    speed = np.empty((T, M))
    states = np.empty((T, 4))
    next_intent = ExpertIntent()

    def record(i: int) -> None:
        for m, o in enumerate(others):
            xy[i, m] = o.position
            heading[i, m] = o.heading
            speed[i, m] = o.speed
        states[i] = ego_state_of(expert)

    record(0)
    crashed_at = None
    for i in range(1, T):
        road.act()
        road.step(SIM_DT)
        record(i)
        if crashed_at is None and expert.crashed:
            crashed_at = i
        if i == int(round(PLAN_DT / SIM_DT)):
            next_intent = ExpertIntent(tuple(expert.target_lane_index), float(expert.timer))
    if crashed_at is not None:
        # highway-env pushes crashed vehicles apart; the expert's *plan* stops where it crashed instead
        states[crashed_at:, :3] = states[crashed_at - 1, :3]
        states[crashed_at:, 3] = 0.0
    b = boxes_from_road(road, exclude=expert)
    forecast = Forecast(xy, heading, speed, b.length, b.width, b.kind, states)
    return forecast, next_intent
