"""What the event scenarios (:mod:`.cut_in`, :mod:`.sudden_brake`) share: the vehicle script, the seeded schedule
of event times, and the lane geometry their directors read.

An event scenario builds the 'highway' scene (:func:`~editwm_env.scenarios.highway.build_highway`: a seed gives
the same road and traffic as 'highway'), then seeds its :class:`EventSchedule` from ``world.np_random`` and installs
a *director* in ``world.step_hooks``. After every real sub-step the director checks whether an event is due and,
when the scene allows it, picks the event vehicle and hands it a :class:`Script`. Only that vehicle is scripted: it
becomes a :class:`~editwm_env.scenarios.world.ScriptedVehicle` (the same object), which drives with highway-env's
IDM/MOBIL except where its script says otherwise; all other traffic is untouched.

The script travels with its vehicle, so the forecast's deep copy of the world plays the rest of a started event
exactly as the real world will; the *start* of an event is decided by the director, which forecasts never run, so
no forecast sees an event before it starts. Directors draw only from their schedule's own generator: the same seed
gives the same events, bit for bit.

This module imports neither highway-env nor the world (registering a scenario stays light).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from editwm_env.scenarios.world import SceneWorld, ScriptedVehicle

__all__ = ["Script", "script_vehicle", "is_free", "EventSchedule", "event_clock", "longitudinal_gap", "lane_offset",
           "in_lane"]


@dataclass
class Script:
    """An event vehicle's script: its clock and what it restores when it ends (subclasses add the phases).

    :meth:`longitudinal` may replace the IDM acceleration the vehicle chose for this sub-step; setting ``done``
    ends the script, and :meth:`release` gives the vehicle back to plain IDM/MOBIL.
    """

    restore_target_speed: float
    """The vehicle's IDM desired speed before the event [m/s], restored on release."""
    restore_lane_change: bool
    """Its MOBIL switch before the event, restored on release (a script switches MOBIL off)."""
    clock: float = 0.0
    """Time since the script started [s] (advanced by the vehicle after each sub-step)."""
    done: bool = False

    def longitudinal(self, vehicle: ScriptedVehicle, dt: float) -> float | None:
        """The acceleration to apply this sub-step [m/s^2], or None to keep IDM's (``dt`` [s])."""
        return None

    def release(self, vehicle: ScriptedVehicle) -> None:
        vehicle.target_speed = self.restore_target_speed
        vehicle.enable_lane_change = self.restore_lane_change


def script_vehicle(vehicle, script: Script) -> ScriptedVehicle:
    """Make traffic ``vehicle`` follow ``script`` from its next sub-step on (MOBIL off until it ends) and return
    it: the same object, now a :class:`~editwm_env.scenarios.world.ScriptedVehicle`."""
    from editwm_env.scenarios.world import ScriptedVehicle, TrafficVehicle

    if not isinstance(vehicle, TrafficVehicle):
        raise TypeError(f"only traffic (a TrafficVehicle) can be scripted; got {type(vehicle).__name__}")
    if type(vehicle) is TrafficVehicle:
        vehicle.__class__ = ScriptedVehicle  # a subclass without state of its own: the same instance layout
    vehicle.script = script
    vehicle.enable_lane_change = False
    return vehicle


def is_free(vehicle) -> bool:
    """Whether ``vehicle`` is traffic (a TrafficVehicle) that has not crashed and that no script drives now."""
    from editwm_env.scenarios.world import TrafficVehicle

    return isinstance(vehicle, TrafficVehicle) and getattr(vehicle, "script", None) is None and not vehicle.crashed


class EventSchedule:
    """Seeded event times and parameters, one event at a time, for an episode of any length.

    The first event comes uniformly in ``first`` [s since the first decision], each next one a uniform draw from
    ``spacing`` later; each event also draws every entry of ``params`` (name -> (low, high), uniform), in sorted
    order. The draws come from a generator of its own, seeded at build time by one draw of ``world.np_random``:
    the same seed gives the same events, and the first events do not depend on how long the episode is.
    """

    def __init__(self, world: SceneWorld, first: tuple[float, float], spacing: tuple[float, float],
                 params: dict[str, tuple[float, float]]):
        self._rng = np.random.default_rng(int(world.np_random.integers(2**63 - 1)))
        self.first, self.spacing, self.params = first, spacing, dict(params)
        self._last: float | None = None

    def next(self) -> dict[str, float]:
        """The next event: ``{"time": t, **params}``."""
        lo, hi = self.first if self._last is None else self.spacing
        self._last = (0.0 if self._last is None else self._last) + float(self._rng.uniform(lo, hi))
        return {"time": self._last, **{k: float(self._rng.uniform(*self.params[k])) for k in sorted(self.params)}}


def event_clock(world: SceneWorld) -> float:
    """The world's clock on the events' scale [s]: 0 at the first decision (``info["time"]``), negative in warm-up."""
    sc = world.scene
    return float(world.time) - round(sc.warmup * sc.policy_frequency) / sc.policy_frequency


def longitudinal_gap(road, lane_index, behind, ahead) -> float:
    """Bumper-to-bumper gap [m] from ``behind`` to ``ahead`` along lane ``lane_index`` of ``road`` (a highway-env
    Road) by its coordinate (negative when ``ahead`` overlaps or is behind)."""
    lane = road.network.get_lane(lane_index)
    ds = lane.local_coordinates(ahead.position)[0] - lane.local_coordinates(behind.position)[0]
    return float(ds - 0.5 * (behind.LENGTH + ahead.LENGTH))


def lane_offset(road, lane_index, vehicle) -> float:
    """Lateral offset [m] of ``vehicle``'s centre from the centre line of lane ``lane_index`` of ``road``."""
    return float(road.network.get_lane(lane_index).local_coordinates(vehicle.position)[1])


def in_lane(road, vehicle, tolerance: float = 0.5) -> bool:
    """Whether ``vehicle`` is settled in its lane: not changing lanes, centre within ``tolerance`` [m] of the
    centre line (for the ego, which has no target lane, only the latter)."""
    target = getattr(vehicle, "target_lane_index", None) or vehicle.lane_index
    return target == vehicle.lane_index and abs(lane_offset(road, vehicle.lane_index, vehicle)) <= tolerance
