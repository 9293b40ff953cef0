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
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.objects import Landmark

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



# -- a faster road for the copy -------------------------------------------------------------------------------------
class _Frame:
    """What ``Road.neighbour_vehicles`` reads during one ``road.act()``: positions do not change while vehicles
    decide (they only store actions), so every lane's coordinates of every road user are computed once."""

    def __init__(self, users: list):
        self.users = users  # vehicles + objects (no landmarks), in highway-env's search order
        self.index = {id(u): k for k, u in enumerate(users)}
        self.coords: dict[int, list] = {}  # id(lane) -> per user (s, on lane with 1 m margin)
        self.entries: dict[tuple, list] = {}  # lane index -> [(s in that lane's frame, user)] of users on it

    def on_lane(self, lane) -> list:
        c = self.coords.get(id(lane))
        if c is None:
            c = []
            for u in self.users:
                s_v, lat_v = lane.local_coordinates(u.position)
                c.append((s_v, lane.on_lane(u.position, s_v, lat_v, margin=1)))
            self.coords[id(lane)] = c
        return c


class _ForecastRoad(Road):
    """highway-env's ``Road`` with the same results, bit for bit, and less work per sub-step.

    * ``neighbour_vehicles`` reuses lane coordinates within a sub-step's ``act()`` (``_Frame``) instead of
      recomputing every user's coordinates for every query (highway-env: O(n) ``local_coordinates`` per query);
    * ``step`` runs highway-env's own ``handle_collisions`` only on pairs that a vectorised copy of its spherical
      pre-check, loosened by 1 um, cannot rule out; every skipped pair is one that the pre-check returns from.
    * vehicles in ``_ghosts`` (pruned, see :func:`run_forecast`) neither decide nor collide: they keep their speed
      and their offset from their lane's centreline, and stay visible to the others' neighbour search.

    Only ever the class of a *copy* of a plain ``Road``; highway-env's classes are not touched.
    """

    _frame: _Frame | None = None
    _ghosts: dict = {}  # id(vehicle) -> [lane, s, r]: where a ghost is on the lane it follows

    def make_ghosts(self, vehicles: list) -> None:
        """Turn ``vehicles`` (of this road) into ghosts."""
        self._ghosts = {}
        for v in vehicles:
            s, r = v.lane.local_coordinates(v.position)
            self._ghosts[id(v)] = [v.lane, s, r]
            v.collidable = False

    def act(self) -> None:
        users = [u for u in self.vehicles + self.objects if not isinstance(u, Landmark)]
        self._frame = _Frame(users)
        try:
            for vehicle in self.vehicles:
                if id(vehicle) not in self._ghosts:
                    vehicle.act()
        finally:
            self._frame = None

    def step(self, dt: float) -> None:
        for vehicle in self.vehicles:
            ghost = self._ghosts.get(id(vehicle))
            if ghost is not None:
                lane = ghost[0]
                ghost[1] += vehicle.speed * dt
                vehicle.position = np.asarray(lane.position(ghost[1], ghost[2]), dtype=np.float64)
                vehicle.heading = float(lane.heading_at(ghost[1]))
            else:
                vehicle.step(dt)
        vehicles, objects = self.vehicles, self.objects
        n = len(vehicles)
        if n == 0:
            return
        users = vehicles + objects
        pos = np.array([u.position for u in users], dtype=np.float64)  # (n + o, 2)
        diag = np.array([u.diagonal for u in users], dtype=np.float64)
        speed = np.array([v.speed for v in vehicles], dtype=np.float64)
        dist = np.sqrt(((pos[None, :, :] - pos[:n, None, :]) ** 2).sum(-1))  # (n, n + o)
        reach = (diag[:n, None] + diag[None, :]) / 2 + speed[:, None] * dt
        cols = np.arange(len(users))
        maybe = ~(dist > reach + 1e-6) & ((cols[None, :] > np.arange(n)[:, None]) | (cols[None, :] >= n))
        if self._ghosts:
            ghost = np.array([id(u) in self._ghosts for u in users])
            maybe &= ~ghost[None, :] & ~ghost[:n, None]
        for i, j in zip(*np.nonzero(maybe)):  # row-major: highway-env's order (i, then vehicles j > i, then objects)
            vehicles[i].handle_collisions(users[j], dt)

    def neighbour_vehicles(self, vehicle, lane_index=None):
        frame = self._frame
        if frame is None:
            return super().neighbour_vehicles(vehicle, lane_index)
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = self.network.get_lane(lane_index)
        s = lane.local_coordinates(vehicle.position)[0]
        entries = frame.entries.get(lane_index)
        if entries is None:
            entries = frame.entries[lane_index] = self._lane_entries(frame, lane_index, lane)
        me = frame.index.get(id(vehicle), -1)
        s_front = s_rear = v_front = v_rear = None
        for s_v, k in entries:  # the comparisons of highway-env's loop, in its order (ties resolve the same way)
            if k == me:
                continue
            if s <= s_v and (s_front is None or s_v <= s_front):
                s_front, v_front = s_v, frame.users[k]
            if s_v < s and (s_rear is None or s_v > s_rear):
                s_rear, v_rear = s_v, frame.users[k]
        return v_front, v_rear

    def _lane_entries(self, frame: _Frame, lane_index: tuple, lane) -> list:
        """Users on ``lane_index`` or a connected segment, with s in its frame (highway-env 1.12.1's rule)."""
        lanes_offsets = [(lane, 0)]
        if self.neighbour_vehicles_connected_lanes:
            _from, _to, _id = lane_index
            for next_lanes in self.network.graph.get(_to, {}).values():
                if _id < len(next_lanes):
                    lanes_offsets.append((next_lanes[_id], lane.length))
                elif next_lanes:
                    lanes_offsets.append((next_lanes[0], lane.length))
            for to_dict in self.network.graph.values():
                if _from in to_dict:
                    prev_lanes = to_dict[_from]
                    if _id < len(prev_lanes):
                        prev_lane = prev_lanes[_id]
                    elif prev_lanes:
                        prev_lane = prev_lanes[0]
                    else:
                        continue
                    lanes_offsets.append((prev_lane, -prev_lane.length))
        tables = [(frame.on_lane(search_lane), offset) for search_lane, offset in lanes_offsets]
        entries = []
        for k in range(len(frame.users)):
            for table, offset in tables:
                s_v, on = table[k]
                if on:
                    s_v += offset
                    entries.append((s_v, k))
                    break
        return entries


# -- pruning --------------------------------------------------------------------------------------------------------
HORIZON = (DENSE_STEPS - 1) * SIM_DT  # [s] forecast length
PRUNE_MARGIN = 100.0
"""Default chain margin of :func:`prune_radius` [m] (see ``benchmarks/speed.py`` for its measured fidelity)."""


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
    prune_margin: float | None = PRUNE_MARGIN, accelerated: bool = True,
) -> tuple[Forecast, ExpertIntent]:
    """Roll a deep copy of ``world`` (a highway-env ``AbstractEnv``) 4 s with the expert driving the ego.

    Args:
        world, ego: the real world and its ego vehicle (neither is modified).
        target_speed, enable_lane_change: the expert's IDM desired speed [m/s] and MOBIL switch.
        intent: what the expert carried over from the previous decision.
        prune_margin: vehicles farther from the ego than :func:`prune_radius` with this margin [m] become ghosts:
            they keep their speed and lane offset, visible to the others but deciding nothing (their forecast boxes
            follow that path). None: no pruning, the exact look-ahead.
        accelerated: use the cheaper copy (the road only, sharing the read-only road network) and the faster road
            (:class:`_ForecastRoad`); with ``prune_margin=None`` the result is bit-for-bit that of highway-env's own
            loop on a deep copy of the whole env, which ``accelerated=False`` runs (for tests and benchmarks).

    Returns:
        The forecast and the expert's intent after the first 0.5 s (what it would carry to the next decision).
    """
    accelerated = accelerated and type(world.road) is Road  # another Road subclass keeps its own step / search
    if accelerated:
        network = world.road.network
        road = copy.deepcopy(world.road, {id(network): network})
        road.__class__ = _ForecastRoad
    else:
        if prune_margin is not None:
            raise ValueError("pruning needs the accelerated road; pass prune_margin=None with accelerated=False "
                             f"(or a plain highway-env Road; got {type(world.road).__name__})")
        sim = copy.deepcopy(world)
        road = sim.road
    idx = next(i for i, v in enumerate(world.road.vehicles) if v is ego)
    expert = make_expert(road.vehicles[idx], road, target_speed, enable_lane_change, intent)
    road.vehicles[idx] = expert
    if not accelerated and sim.controlled_vehicles:
        sim.controlled_vehicles = [expert]
    if prune_margin is not None:
        radius = prune_radius(expert, road.vehicles, prune_margin)
        road.make_ghosts([v for v in road.vehicles
                          if v is not expert and np.hypot(*(v.position - expert.position)) > radius])
    others = road_users(road, exclude=expert)
    T, M = DENSE_STEPS, len(others)
    xy = np.empty((T, M, 2))
    heading = np.empty((T, M))
    speed = np.empty((T, M))
    states = np.empty((T, 4))
    next_intent = ExpertIntent()

    def record(i: int) -> None:
        if M:
            xy[i] = [o.position for o in others]
            heading[i] = [o.heading for o in others]
            speed[i] = [o.speed for o in others]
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
