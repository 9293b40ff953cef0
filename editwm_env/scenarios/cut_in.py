"""'cut_in': the highway, where vehicles from an adjacent lane repeatedly cut in just ahead of the ego.

At seeded times (:data:`SCHEDULE`) the director picks the traffic vehicle of a lane next to the ego's that is
nearest to a *slot* beside the ego (a bumper gap ahead of the ego drawn from :data:`SLOT`) and scripts it
(:class:`CutInScript`, MOBIL off):

1. *approach*: it drifts into the slot, at a speed difference to the ego that would vanish at the slot braking at
   :data:`APPROACH_DECEL` (at most :data:`APPROACH_SPEED`), never faster than its own IDM allows behind its leader;
2. *cut*: once it is 6-12 m ahead of the ego (:data:`CUT_GAP`) at about the ego's speed (:data:`SPEED_MATCH`),
   the ego keeps its lane and the ego's lane has room, it steers into the ego's lane (highway-env's lane-change
   controller, no safety check) with an IDM desired speed ``drop`` (0.5-3 m/s) below the ego's speed then;
3. *hold*: it keeps that desired speed for ``hold`` seconds after reaching the lane, then drives on as plain
   IDM/MOBIL traffic.

An event finds no vehicle within :data:`ARM_TIMEOUT`, or whose approach takes longer than :data:`APPROACH_TIMEOUT`
(or the ego changes lanes away), is dropped; the next one starts at its own time. The script finds the ego by its
index in ``road.vehicles``, where forecasts put the expert: a forecast made during an approach plays the approach
(and a cut-in starting within its horizon) against the expert.

Each cut-in is logged when the vehicle starts to move over (``world.record_event``): ``{"type": "cut_in",
"vehicle", "time", "gap" [m] bumper gap ahead of the ego, "speed" [m/s] its new desired speed, "lane": the ego's
lane}``; the env reports it in ``info["events"]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from editwm_env.scenarios.events import (
    EventSchedule,
    Script,
    event_clock,
    in_lane,
    is_free,
    longitudinal_gap,
    script_vehicle,
)
from editwm_env.scenarios.registry import register_scenario

if TYPE_CHECKING:
    from editwm_env.scenarios.world import SceneWorld

__all__ = ["build_cut_in", "CutInDirector", "CutInScript", "SCHEDULE", "CUT_IN"]

SCHEDULE = {"first": (1.0, 3.0), "spacing": (4.0, 7.0)}
"""Event times [s since the first decision] (:class:`~editwm_env.scenarios.events.EventSchedule`): the first
uniform in ``first``, then spaced uniformly in ``spacing``; an event due while an approach runs waits for it."""
SLOT = (7.0, 11.0)  # [m] the slot: bumper gap ahead of the ego that the approach aims at
CUT_GAP = (6.0, 12.0)  # [m] bumper gaps ahead of the ego at which the cut-in may start
SPEED_MATCH = (-3.5, 1.5)  # [m/s] its speed minus the ego's for the cut-in to start
SPEED_DROP = (0.5, 3.0)  # [m/s] how far below the ego's speed the cutting vehicle settles
HOLD = (2.0, 5.0)  # [s] how long it keeps that speed after reaching the ego's lane
ARM_TIMEOUT = 6.0  # [s] an event that finds no vehicle to script by then is dropped
APPROACH_TIMEOUT = 7.0  # [s] an approach that has not led to a cut-in by then is given up
SEARCH = (-25.0, 60.0)  # [m] bumper gaps ahead of the ego (along its lane) where the vehicle is sought
APPROACH_SPEED = 6.0  # [m/s] largest speed difference to the ego during the approach
APPROACH_DECEL = 0.8  # [m/s^2] the approach's speed difference vanishes at the slot at this rate
SPEED_GAIN = 1.5  # [1/s] approach acceleration per m/s of speed-difference error
APPROACH_ACCEL = (-3.0, 2.5)  # [m/s^2] range of the approach acceleration
ROOM_AHEAD = 8.0  # [m] free bumper gap the ego's lane must have ahead of the cutting vehicle
LANE_REACHED = 0.3  # [m] lateral offset at which the vehicle has reached the ego's lane (the hold starts)
CUT_TIMEOUT = 4.0  # [s] the hold starts at the latest this long after the cut-in began


@dataclass
class CutInScript(Script):
    """Approach the slot beside the ego, cut into the ego's lane, hold the lowered desired speed, release."""

    ego_index: int = 0
    """The ego's index in ``road.vehicles`` (where forecasts put the expert)."""
    slot: float = 9.0
    """Bumper gap ahead of the ego the approach aims at [m]."""
    drop: float = 1.0
    """Desired speed below the ego's after the cut-in [m/s]."""
    hold: float = 4.0
    """Seconds at that desired speed after reaching the lane [s]."""
    phase: str = "approach"
    """'approach', 'cut' (moving over) or 'hold'."""
    cut: dict | None = None
    """Set when the cut-in starts: {"clock" [s], "gap" [m], "speed" [m/s], "lane"}."""
    reached: float | None = None
    """Script clock when the lane was reached [s]."""

    def longitudinal(self, vehicle, dt: float) -> float | None:
        road = vehicle.road
        ego = road.vehicles[self.ego_index]
        if self.phase == "approach":
            return self._approach(vehicle, ego, road)
        if self.phase == "cut":
            lane = road.network.get_lane(self.cut["lane"])
            if (vehicle.lane_index == self.cut["lane"] and abs(lane.local_coordinates(vehicle.position)[1])
                    <= LANE_REACHED) or self.clock - self.cut["clock"] >= CUT_TIMEOUT:
                self.phase, self.reached = "hold", self.clock
        elif self.clock >= self.reached + self.hold:
            self.done = True
        return None  # IDM at the lowered desired speed does the longitudinal part

    def _approach(self, vehicle, ego, road) -> float | None:
        lane = ego.lane_index
        if self.clock >= APPROACH_TIMEOUT or vehicle.lane_index not in road.network.side_lanes(lane):
            self.done = True  # too slow, or the ego (or the vehicle) left: no cut-in
            return None
        gap = longitudinal_gap(road, lane, ego, vehicle)
        rel = float(vehicle.speed - ego.speed)  # [m/s]
        if CUT_GAP[0] <= gap <= CUT_GAP[1] and SPEED_MATCH[0] <= rel <= SPEED_MATCH[1] \
                and in_lane(road, ego, tolerance=1.0) and _room_ahead(road, lane, ego, vehicle):
            speed = max(float(ego.speed) - self.drop, 0.0)
            vehicle.target_lane_index, vehicle.target_speed = tuple(lane), speed
            self.phase = "cut"
            self.cut = {"clock": self.clock, "gap": gap, "speed": speed, "lane": tuple(lane)}
            return None
        error = self.slot - gap  # [m] > 0: it must move ahead
        rel_ask = float(np.sign(error) * min(APPROACH_SPEED, np.sqrt(2.0 * APPROACH_DECEL * abs(error))))
        accel = float(np.clip(SPEED_GAIN * (rel_ask - rel), *APPROACH_ACCEL))
        return min(accel, float(vehicle.action["acceleration"]))  # never closer to its leader than IDM allows


def _room_ahead(road, lane, ego, v) -> bool:
    """Whether nothing in the ego's lane, or moving into it, lies between the ego and :data:`ROOM_AHEAD` beyond
    ``v``'s front."""
    for other in road.vehicles + road.objects:
        if other is v or other is ego or lane not in (getattr(other, "lane_index", None),
                                                      getattr(other, "target_lane_index", None)):
            continue
        if longitudinal_gap(road, lane, ego, other) > -other.LENGTH and longitudinal_gap(road, lane, v, other) \
                < ROOM_AHEAD:
            return False
    return True


class CutInDirector:
    """The 'cut_in' step hook: starts the scheduled events (one approach at a time) and logs their cut-ins."""

    def __init__(self, schedule: EventSchedule):
        self.schedule = schedule
        self.upcoming = schedule.next()  # {"time" [s], "slot" [m], "drop" [m/s], "hold" [s]}
        self.active = None  # (vehicle, its CutInScript) while it approaches the slot

    def __call__(self, world: SceneWorld) -> None:
        if self.active is not None:  # an approach under way
            v, script = self.active
            if script.cut is not None:  # it started: log it; the vehicle plays the rest of its script alone
                c = script.cut
                world.record_event("cut_in", v, gap=round(c["gap"], 3), speed=round(c["speed"], 3),
                                   lane=list(c["lane"]))
            elif v.script is script and not v.crashed:
                return
            self.active = None  # (a crashed vehicle's script no longer runs; it stays out of later events)
        t = event_clock(world)
        while t - self.upcoming["time"] > ARM_TIMEOUT:
            self.upcoming = self.schedule.next()  # nothing to script in time: dropped
        if t < self.upcoming["time"]:
            return
        ego = world.ego
        if not in_lane(world.road, ego, tolerance=1.0):
            return
        e = self.upcoming
        v = self._pick(world, ego.lane_index, e["slot"])
        if v is None:
            return
        self.upcoming = self.schedule.next()
        script = CutInScript(restore_target_speed=float(v.target_speed), restore_lane_change=bool(v.enable_lane_change),
                             ego_index=world.road.vehicles.index(ego), slot=e["slot"], drop=e["drop"], hold=e["hold"])
        script_vehicle(v, script)
        v.target_speed = float(v.lane.speed_limit or v.target_speed)  # its IDM must not cap the approach
        self.active = (v, script)

    @staticmethod
    def _pick(world: SceneWorld, lane, slot: float):
        """The free vehicle settled in a lane beside ``lane``, within :data:`SEARCH`, that reaches the slot soonest by
        a rough cost: metres it must catch up count twice, metres to drop back half (slowing down is always
        possible), and each m/s it moves away from the slot three times."""
        road, ego = world.road, world.ego
        best, best_cost = None, np.inf
        for v in road.vehicles:
            if v is ego or not is_free(v) or v.lane_index not in road.network.side_lanes(lane) or not in_lane(road, v):
                continue
            gap = longitudinal_gap(road, lane, ego, v)
            if not SEARCH[0] <= gap <= SEARCH[1]:
                continue
            error = slot - gap  # [m] > 0: it must move ahead
            rel = float(v.speed - ego.speed)  # [m/s]
            cost = 2.0 * error + 3.0 * max(-rel, 0.0) if error > 0 else -0.5 * error + 3.0 * max(rel, 0.0)
            if cost < best_cost:
                best, best_cost = v, cost
        return best


def build_cut_in(world: SceneWorld) -> None:
    """The 'highway' scene, then the cut-in schedule and its director."""
    from editwm_env.scenarios.highway import build_highway

    build_highway(world)
    schedule = EventSchedule(world, SCHEDULE["first"], SCHEDULE["spacing"],
                             {"slot": SLOT, "drop": SPEED_DROP, "hold": HOLD})
    world.step_hooks.append(CutInDirector(schedule))


CUT_IN = register_scenario("cut_in", env_id="EditWM/CutIn-v0", label=3, builder=build_cut_in,
                           defaults={"lanes": 3},
                           description="highway where vehicles from adjacent lanes cut in just ahead of the ego")
