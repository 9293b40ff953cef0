"""The real world's sub-steps on arrays: the vectorised road stepping highway-env's own vehicles, written back.

The env tracks the executed plan through 5 real sub-steps of 0.1 s (``EditWMEnv._simulate``). On the accelerated
classes (:func:`~editwm_env.forecast.fast_road.step_road`) that is highway-env's per-vehicle Python, about a third of
an RL step. :class:`VectorWorld` runs those sub-steps on :mod:`editwm_env.forecast.vector_road`'s arrays instead --
the same arithmetic in the same order as highway-env's scalar code, every other vehicle's IDM + MOBIL, the bicycle
model and the collisions -- with the ego's row driven from outside by the tracker's command (its ``act`` is the
env's, never IDM's), and writes every road user's state back into highway-env's objects when the sub-steps end:
position (in place), heading, speed, lanes, lane-change timer, the action after ``clip_actions``, crash flag and
pending impact. Between decisions the world is highway-env's objects as before (cameras, forecasts, pickling and
the scenarios see no difference).

Where it applies (:meth:`VectorWorld.open` returns None otherwise, and the env steps the accelerated classes): a road
:func:`~editwm_env.forecast.vector_road.supports` (a plain ``Road``, straight and sine lanes along the axes, the
project's traffic vehicles: Highway, Merge, TwoWay, and the event scenarios' roads), the ego an
:class:`~editwm_env.scenarios.world.EgoVehicle` (collidable and solid), a world without step hooks (the event
scenarios' hooks read and change vehicles every sub-step, so they keep the objects), and a machine whose numpy array
math is its scalar math (:func:`~editwm_env.forecast.vector_road.array_math_is_scalar_math`): there the episodes are
highway-env's bit for bit (``tests/test_env_fast_world.py``); elsewhere the vectorised arithmetic could differ in
the last bit, and the real world must stay highway-env's own. A lane-change decision at a dead end (which only
highway-env's loop handles) writes the state back and hands the rest of the decision to the accelerated classes.
"""

from __future__ import annotations

import numpy as np

from editwm_env.core.scene import Boxes, boxes_from_road, ego_state_of
from editwm_env.core.tracker import SIM_DT
from editwm_env.forecast import fast_road
from editwm_env.forecast.vector_road import _Fallback, _Lanes, _Traffic, array_math_is_scalar_math, supports

__all__ = ["open_substeps", "ObjectWorld", "VectorWorld", "VECTORISED"]

VECTORISED = True
"""Whether :func:`open_substeps` uses :class:`VectorWorld` where it applies (tests and ``benchmarks.fast_world``
switch it off to compare)."""


def open_substeps(world, ego) -> "VectorWorld | ObjectWorld":
    """The real world's sub-steps of one decision: on arrays where :class:`VectorWorld` applies (and
    :data:`VECTORISED`), else on highway-env's objects. The caller ends with ``close()``."""
    vec = VectorWorld.open(world, ego) if VECTORISED else None
    return vec if vec is not None else ObjectWorld(world, ego)


class ObjectWorld:
    """The sub-steps on highway-env's objects: ``ego.act(...)`` and :func:`fast_road.step_road` (highway-env's
    ``road.act(); road.step(dt)`` on its accelerated classes)."""

    def __init__(self, world, ego):
        self.road, self.ego = world.road, ego

    def drive(self, acceleration: float, steering: float) -> None:
        self.ego.act({"acceleration": float(acceleration), "steering": float(steering)})

    def step(self, dt: float = SIM_DT) -> None:
        fast_road.step_road(self.road, dt)  # looked up here: tests swap in highway-env's own loop

    def ego_state(self) -> np.ndarray:
        return ego_state_of(self.ego)

    def ego_crashed(self) -> bool:
        return bool(self.ego.crashed)

    def boxes(self) -> Boxes:
        return boxes_from_road(self.road, exclude=self.ego)

    def close(self) -> None:
        pass


class VectorWorld:
    """The sub-steps of one decision on arrays, with :class:`ObjectWorld`'s interface: per sub-step ``drive`` the ego
    and ``step``; read the ego's state and the other road users' boxes in between; ``close`` writes everything back.
    After a fallback (a lane change decided at a dead end) every call goes to an :class:`ObjectWorld`."""

    def __init__(self, world, ego):
        road = world.road
        self.world, self.ego, self._objects = world, ego, None
        self.road, self.vehicles, self.objects = road, list(road.vehicles), list(road.objects)
        self.e = next(i for i, v in enumerate(self.vehicles) if v is ego)
        self.lanes = _Lanes(road)
        self.sim = _Traffic(self.vehicles, self.objects, self.lanes)
        self.sim.driven[self.e] = True
        self.others = np.array([k for k in range(self.sim.n) if k != self.e], dtype=np.int64)  # road_users' order
        p = self.sim.p
        self._sizes = (p["LENGTH"][self.others], p["WIDTH"][self.others],
                       (~self.sim.is_vehicle[self.others]).astype(np.int64))  # kind: 1 for an obstacle
        # highway-env's number types, which the write-back keeps: a speed or timer that was a numpy float stays one
        # (``+= dt``) unless the no-reversing floor (0.0) or a lane-change decision (0) replaced it on the way
        self._np_speed = np.array([isinstance(v.speed, np.floating) for v in self.vehicles])
        self._np_timer = np.array([isinstance(getattr(v, "timer", None), np.floating) for v in self.vehicles])
        self._live = True  # until close()

    @classmethod
    def open(cls, world, ego) -> "VectorWorld | None":
        """The world's next sub-steps on arrays, or None where they must run on highway-env's objects (module
        docstring)."""
        from editwm_env.scenarios.world import EgoVehicle

        if type(ego) is not EgoVehicle or not (ego.collidable and ego.solid and ego.check_collisions):
            return None
        if getattr(world, "step_hooks", None) or not supports(world, ego) or not array_math_is_scalar_math():
            return None
        return cls(world, ego)

    # -- the loop -------------------------------------------------------------------------------------------------
    def drive(self, acceleration: float, steering: float) -> None:
        """The ego's ``act({"acceleration": ..., "steering": ...})``."""
        if self._objects is not None:
            return self._objects.drive(acceleration, steering)
        self.sim.acc[self.e], self.sim.steer[self.e] = float(acceleration), float(steering)

    def step(self, dt: float = SIM_DT) -> None:
        """``road.act(); road.step(dt)``. Where a vehicle decides a lane change at a dead end, the state before this
        sub-step is written back and this sub-step and the rest run on the objects."""
        if self._objects is not None:
            return self._objects.step(dt)
        sim = self.sim
        target, timer = sim.target.copy(), sim.timer.copy()  # what act may change before it hands back
        try:
            sim.act()
            self._np_timer[sim.timer[:sim.nv] != timer[:sim.nv]] = False  # reset to 0 by a lane-change decision
        except _Fallback:
            sim.target, sim.timer = target, timer
            pending = float(sim.acc[self.e]), float(sim.steer[self.e])
            self.close()
            self._objects = ObjectWorld(self.world, self.ego)
            self._objects.drive(*pending)
            return self._objects.step(dt)
        sim.step(dt)
        self._np_speed[sim.floored[:sim.nv]] = False

    def ego_state(self) -> np.ndarray:
        """(4,) the ego's (x, y, heading, speed), as ``ego_state_of(ego)``."""
        if self._objects is not None:
            return self._objects.ego_state()
        s, e = self.sim, self.e
        return np.array([s.x[e], s.y[e], s.h[e], s.v[e]], dtype=np.float64)

    def ego_crashed(self) -> bool:
        if self._objects is not None:
            return self._objects.ego_crashed()
        return bool(self.sim.crashed[self.e])

    def boxes(self) -> Boxes:
        """Every road user but the ego, as ``boxes_from_road(road, exclude=ego)``."""
        if self._objects is not None:
            return self._objects.boxes()
        s, o = self.sim, self.others
        length, width, kind = self._sizes
        return Boxes(xy=np.stack([s.x[o], s.y[o]], axis=-1), heading=s.h[o].copy(), length=length, width=width,
                     speed=s.v[o].copy(), kind=kind)

    # -- back into highway-env's objects ------------------------------------------------------------------------
    def close(self) -> None:
        """Write every road user's state back (once; later calls do nothing)."""
        if not self._live:
            return
        self._live = False
        s, index, network = self.sim, self.lanes.index, self.road.network
        if s.applied is None:  # closed before any sub-step (a dead end at the first): nothing moved
            return
        steer, acc = s.applied
        for k, v in enumerate(self.vehicles):
            v.position[0], v.position[1] = s.x[k], s.y[k]  # in place, as Vehicle.step's +=
            v.heading, v.speed = s.h[k], (np.float64 if self._np_speed[k] else float)(s.v[k])
            v.lane_index = index[s.lane[k]]
            v.lane = network.get_lane(v.lane_index)
            # the action dict as its act wrote it (IDM: steering first; the env's command: acceleration first)
            v.action = ({"acceleration": float(acc[k]), "steering": float(steer[k])} if k == self.e else
                        {"steering": float(steer[k]), "acceleration": float(acc[k])})
            v.crashed = bool(s.crashed[k])
            v.impact = s.impact[k].copy() if s.has_impact[k] else None
            if k != self.e:  # IDM drivers: their lane-change state
                v.target_lane_index = index[s.target[k]]
                v.timer = (np.float64 if self._np_timer[k] else float)(s.timer[k])
        for k, o in enumerate(self.objects, start=len(self.vehicles)):
            o.crashed = bool(s.crashed[k])
