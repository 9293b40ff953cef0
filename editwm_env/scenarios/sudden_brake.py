"""'sudden_brake': the highway, where the ego's lead vehicle repeatedly brakes hard to a low speed.

At seeded times (:data:`SCHEDULE`) the director arms an event; as soon as the ego follows a lead vehicle in its
lane at a bumper gap in :data:`GAP` (at least :data:`MIN_HEADWAY` x the ego's speed) that drives well above the
event's low speed, it scripts that vehicle: it brakes at a constant ``decel`` (5-8 m/s^2) down to ``low_speed``
(2-8 m/s), keeps that speed for ``hold`` seconds (never closer to its own leader than its IDM allows, MOBIL off),
and is then plain IDM/MOBIL traffic again, accelerating back to its own desired speed. An armed event that finds
no such lead within :data:`ARM_TIMEOUT` is dropped; the next one is armed at its own time.

Each brake is logged when it starts (``world.record_event``): ``{"type": "sudden_brake", "vehicle", "time",
"decel" [m/s^2], "speed" [m/s] the low speed, "gap" [m] bumper gap ahead of the ego}``; the env reports it in
``info["events"]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from editwm_env.scenarios.events import (EventSchedule, Script, event_clock, in_lane, is_free, longitudinal_gap,
                                         script_vehicle)
from editwm_env.scenarios.registry import register_scenario

if TYPE_CHECKING:
    from editwm_env.scenarios.world import SceneWorld

__all__ = ["build_sudden_brake", "BrakeDirector", "BrakeScript", "SCHEDULE", "SUDDEN_BRAKE"]

SCHEDULE = {"first": (1.0, 4.0), "spacing": (6.0, 9.0)}
"""Event times [s since the first decision] (:class:`~editwm_env.scenarios.events.EventSchedule`): the first
uniform in ``first``, then spaced uniformly in ``spacing``."""
DECEL = (5.0, 8.0)  # [m/s^2] braking of the lead
LOW_SPEED = (2.0, 8.0)  # [m/s] the speed it brakes to
HOLD = (1.0, 3.0)  # [s] at the low speed before it drives on
ARM_TIMEOUT = 8.0  # [s] an armed event without a brake by then is dropped
GAP = (12.0, 60.0)  # [m] bumper gaps from the ego to the lead at which a brake may start
MIN_HEADWAY = 0.8  # [s] ... and at least this time gap at the ego's speed
MIN_DROP = 5.0  # [m/s] the lead must drive at least this much faster than the low speed
HOLD_GAIN = 2.0  # [1/s] speed-keeping gain at the low speed


@dataclass
class BrakeScript(Script):
    """Brake at ``decel`` to ``low_speed``, keep it ``hold`` seconds, release. ``braking`` while decelerating."""

    decel: float = 6.0
    """Deceleration [m/s^2] (> 0)."""
    low_speed: float = 5.0
    """Speed braked to [m/s]."""
    hold: float = 2.0
    """Seconds at the low speed [s]."""
    braking: bool = True
    """Still braking (else holding)."""
    reached: float | None = None
    """Script clock when the low speed was reached [s]."""

    def longitudinal(self, vehicle, dt: float) -> float:
        idm = float(vehicle.action["acceleration"])  # what its own IDM asks (it never brakes less for a leader)
        if self.braking:
            accel = max(-self.decel, (self.low_speed - vehicle.speed) / dt)  # land on the low speed exactly
            if vehicle.speed + accel * dt <= self.low_speed + 1e-9:
                self.braking, self.reached = False, self.clock + dt
            return min(accel, idm)
        if self.clock >= self.reached + self.hold:
            self.done = True
        return min(idm, HOLD_GAIN * (self.low_speed - vehicle.speed))


class BrakeDirector:
    """The 'sudden_brake' step hook: arms the scheduled events one at a time and scripts the brakes."""

    def __init__(self, schedule: EventSchedule):
        self.schedule = schedule
        self.upcoming = schedule.next()  # {"time" [s], "decel" [m/s^2], "low_speed" [m/s], "hold" [s]}

    def __call__(self, world: SceneWorld) -> None:
        t = event_clock(world)
        while t - self.upcoming["time"] > ARM_TIMEOUT:
            self.upcoming = self.schedule.next()  # no lead to brake in time: dropped
        e = self.upcoming
        if t < e["time"]:
            return
        lead, gap = self._lead(world, e["low_speed"])
        if lead is not None:
            script_vehicle(lead, BrakeScript(restore_target_speed=float(lead.target_speed),
                                             restore_lane_change=bool(lead.enable_lane_change), decel=e["decel"],
                                             low_speed=e["low_speed"], hold=e["hold"]))
            world.record_event("sudden_brake", lead, decel=round(e["decel"], 3), speed=round(e["low_speed"], 3),
                               gap=round(gap, 3))
            self.upcoming = self.schedule.next()

    @staticmethod
    def _lead(world: SceneWorld, low_speed: float):
        """The ego's lead vehicle and its bumper gap [m] if a brake may start now, else (None, nan)."""
        ego = world.ego
        lane = ego.lane_index
        if not in_lane(world.road, ego, tolerance=1.0):
            return None, float("nan")
        lead, _ = world.road.neighbour_vehicles(ego, lane)
        if lead is None or not is_free(lead) or lead.lane_index != lane or not in_lane(world.road, lead):
            return None, float("nan")
        gap = longitudinal_gap(world.road, lane, ego, lead)
        lo = max(GAP[0], MIN_HEADWAY * float(ego.speed))
        if lo <= gap <= GAP[1] and lead.speed >= low_speed + MIN_DROP:
            return lead, gap
        return None, float("nan")


def build_sudden_brake(world: SceneWorld) -> None:
    """The 'highway' scene (the same road and traffic per seed), then the brake schedule and its director."""
    from editwm_env.scenarios.highway import build_highway

    build_highway(world)
    schedule = EventSchedule(world, SCHEDULE["first"], SCHEDULE["spacing"],
                             {"decel": DECEL, "low_speed": LOW_SPEED, "hold": HOLD})
    world.step_hooks.append(BrakeDirector(schedule))


SUDDEN_BRAKE = register_scenario("sudden_brake", env_id="EditWM/SuddenBrake-v0", label=4,
                                 builder=build_sudden_brake, defaults={"lanes": 3},
                                 description="highway where the ego's lead vehicle brakes hard to a low speed")
