"""The privileged look-ahead: one exact 4 s forecast of the world per decision, with the expert driving the ego.

highway-env is deterministic given its state, so a deep copy of the world rolled forward *is* the future the
other drivers will follow if the ego drives like the expert. The ego stays in the copy (removing it would change
other drivers' lane changes): it is swapped for an IDM/MOBIL vehicle (highway-env's ``IDMVehicle``) started from
the ego's current state. One forecast serves the expert plan, the candidate labels, the oracle and the metrics.

Cost. Rolling the copy is 40 highway-env sub-steps, each O(n^2) in the vehicle count. :func:`run_forecast` copies
only the road (sharing the read-only network) and rolls it on :class:`_ForecastRoad`, which gives highway-env's
results bit for bit with about a third of the work (cached lane coordinates, bounded searches, a vectorised
collision pre-check; see its docstring). Optionally it also prunes: vehicles beyond :func:`prune_radius` become
cheap "ghosts"; the default margin :data:`PRUNE_MARGIN` keeps every vehicle near the ego within 1e-4 m of the
unpruned forecast (measured, see there). ``benchmarks/speed.py`` reports both, ``tests/test_forecast.py`` checks both.
"""

from __future__ import annotations

import copy
import importlib.metadata
import math
from dataclasses import dataclass

import numpy as np
from highway_env import utils
from highway_env.road.lane import SineLane, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark, RoadObject

from editwm_env.core.frames import pose_world_to_ego
from editwm_env.core.scene import Boxes, boxes_from_road, ego_state_of, road_users
from editwm_env.core.tracker import DENSE_STEPS, PLAN_DT, SIM_DT

__all__ = ["Forecast", "ExpertIntent", "ExpertVehicle", "make_expert", "run_forecast", "prune_radius",
           "max_position_error", "PRUNE_MARGIN", "HORIZON"]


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
    pruned: np.ndarray | None = None  # (M,) bool: pruned far away (its boxes extrapolated, not simulated); None: none

    def __post_init__(self) -> None:
        T, M = self.heading.shape
        if T != DENSE_STEPS:
            raise ValueError(f"Forecast must have {DENSE_STEPS} states, got {T}")
        if self.xy.shape != (T, M, 2) or self.speed.shape != (T, M):
            raise ValueError(f"Forecast arrays disagree: xy {self.xy.shape}, speed {self.speed.shape}, M = {M}")
        if self.expert_states.shape != (T, 4):
            raise ValueError(f"expert_states must be ({T}, 4), got {self.expert_states.shape}")
        if self.pruned is not None and np.shape(self.pruned) != (M,):
            raise ValueError(f"pruned must be ({M},) bool or None, got shape {np.shape(self.pruned)}")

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



# -- the accelerated copy: the same arithmetic as highway-env 1.12.1, less of it ------------------------------------
# Every shortcut below either memoises a pure function of unchanged inputs, skips work whose outcome a conservative
# bound already decides, or swaps np.clip (a selection) for min/max. tests/test_forecast.py checks the result is
# bit-for-bit highway-env's own loop on every scenario.
_HIGHWAY_ENV_VERSION = "1.12.1"  # the version the transcribed methods below were copied from
_SLACK = 1e-6  # [m] margin on every vectorised bound (their rounding error is ~1e-12 m)


def _clip(x, lo, hi):
    """np.clip for a scalar, without its dispatch overhead (the same value, NaN included)."""
    return min(max(x, lo), hi)


def _lane_slack(lane) -> float | None:
    """How far ``lane``'s lateral coordinate can be below the distance to its chord: 0 for a straight lane, the
    amplitude for a sine lane, None (no bound) for any other lane type."""
    if type(lane) is StraightLane:
        return 0.0
    if type(lane) is SineLane:
        return abs(float(lane.amplitude))
    return None


class _Frame:
    """What the drivers read during one ``road.act()``. Positions do not change while vehicles decide (they only
    store actions), so each (lane, road user) pair's ``lane.local_coordinates`` is computed once per sub-step."""

    def __init__(self, users: list):
        self.users = users  # vehicles + objects (no landmarks), in highway-env's search order
        self.index = {id(u): k for k, u in enumerate(users)}
        self.xy = np.array([u.position for u in users], dtype=np.float64).reshape(-1, 2)  # (U, 2)
        self.coords: dict[tuple, tuple] = {}  # (id(lane), k) -> lane.local_coordinates(users[k].position)
        self.on: dict[int, dict] = {}  # id(lane) -> {k: s} of the users on it (1 m margin)
        self.entries: dict[tuple, list] = {}  # lane index -> [(s in that lane's frame, k)], highway-env's order

    def local(self, lane, k: int) -> tuple:
        key = (id(lane), k)
        c = self.coords.get(key)
        if c is None:
            c = self.coords[key] = lane.local_coordinates(self.users[k].position)
        return c

    def on_lane(self, lane) -> dict:
        """{k: s} of the users ``lane.on_lane(position, margin=1)`` accepts."""
        on = self.on.get(id(lane))
        if on is None:
            slack = _lane_slack(lane)
            if slack is None or not len(self.users):
                candidates = range(len(self.users))
            else:  # |lateral| >= |offset from the chord| - slack: users beyond width/2 + 1 m cannot be on it
                lateral = (self.xy - lane.start) @ lane.direction_lateral  # (U,)
                reach = lane.width / 2 + 1 + slack + _SLACK
                candidates = np.flatnonzero(~(np.abs(lateral) > reach)).tolist()
            on = {}
            for k in candidates:
                s_v, lat_v = self.local(lane, k)
                if lane.on_lane(self.users[k].position, s_v, lat_v, margin=1):
                    on[k] = s_v
            self.on[id(lane)] = on
        return on


class _FastIDM:
    """highway-env 1.12.1's IDMVehicle.act, ControlledVehicle.follow_road / steering_control, IDMVehicle.acceleration
    and RoadObject.lane_distance_to, transcribed line for line, with np.clip -> :func:`_clip` and lane coordinates
    from the road's :class:`_Frame` while one is open. Not a class of its own: :func:`_fast_class` copies these
    methods into a direct subclass of a vehicle class that inherits all five unchanged (a mixin base would change
    the instance layout, and ``__class__`` could not be swapped)."""

    def _local(self, lane) -> tuple:
        frame = self.road._frame
        k = frame.index.get(id(self), -1) if frame is not None else -1
        return frame.local(lane, k) if k >= 0 else lane.local_coordinates(self.position)

    def act(self, action=None):
        if self.crashed:
            return
        action = {}
        self.follow_road()
        if self.enable_lane_change:
            self.change_lane_policy()
        action["steering"] = self.steering_control(self.target_lane_index)
        action["steering"] = _clip(action["steering"], -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE)
        front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.lane_index)
        action["acceleration"] = self.acceleration(ego_vehicle=self, front_vehicle=front_vehicle,
                                                   rear_vehicle=rear_vehicle)
        if self.lane_index != self.target_lane_index:
            front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.target_lane_index)
            target_idm_acceleration = self.acceleration(ego_vehicle=self, front_vehicle=front_vehicle,
                                                        rear_vehicle=rear_vehicle)
            action["acceleration"] = min(action["acceleration"], target_idm_acceleration)
        action["acceleration"] = _clip(action["acceleration"], -self.ACC_MAX, self.ACC_MAX)
        Vehicle.act(self, action)

    def follow_road(self) -> None:
        lane = self.road.network.get_lane(self.target_lane_index)
        s, lat = self._local(lane)
        if lane.after_end(self.position, s, lat):
            self.target_lane_index = self.road.network.next_lane(
                self.target_lane_index, route=self.route, position=self.position, np_random=self.road.np_random)

    def steering_control(self, target_lane_index) -> float:
        target_lane = self.road.network.get_lane(target_lane_index)
        lane_coords = self._local(target_lane)
        lane_next_coords = lane_coords[0] + self.speed * self.TAU_PURSUIT
        lane_future_heading = target_lane.heading_at(lane_next_coords)
        lateral_speed_command = -self.KP_LATERAL * lane_coords[1]
        heading_command = np.arcsin(_clip(lateral_speed_command / utils.not_zero(self.speed), -1, 1))
        heading_ref = lane_future_heading + _clip(heading_command, -np.pi / 4, np.pi / 4)
        heading_rate_command = self.KP_HEADING * utils.wrap_to_pi(heading_ref - self.heading)
        slip_angle = np.arcsin(_clip(self.LENGTH / 2 / utils.not_zero(self.speed) * heading_rate_command, -1, 1))
        steering_angle = np.arctan(2 * np.tan(slip_angle))
        steering_angle = _clip(steering_angle, -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE)
        return float(steering_angle)

    def acceleration(self, ego_vehicle, front_vehicle=None, rear_vehicle=None) -> float:
        if not ego_vehicle or not isinstance(ego_vehicle, Vehicle):
            return 0
        ego_target_speed = getattr(ego_vehicle, "target_speed", 0)
        if ego_vehicle.lane and ego_vehicle.lane.speed_limit is not None:
            ego_target_speed = _clip(ego_target_speed, 0, ego_vehicle.lane.speed_limit)
        acceleration = self.COMFORT_ACC_MAX * (
            1 - np.power(max(ego_vehicle.speed, 0) / abs(utils.not_zero(ego_target_speed)), self.DELTA))
        if front_vehicle:
            d = ego_vehicle.lane_distance_to(front_vehicle)
            acceleration -= self.COMFORT_ACC_MAX * np.power(
                self.desired_gap(ego_vehicle, front_vehicle) / utils.not_zero(d), 2)
        return acceleration

    def lane_distance_to(self, other, lane=None) -> float:
        if not other:
            return np.nan
        if not lane:
            lane = self.lane
        frame = self.road._frame
        if frame is not None:
            k, j = frame.index.get(id(other), -1), frame.index.get(id(self), -1)
            if k >= 0 and j >= 0:
                return frame.local(lane, k)[0] - frame.local(lane, j)[0]
        return lane.local_coordinates(other.position)[0] - lane.local_coordinates(self.position)[0]


_FAST_CLASSES: dict[type, type | None] = {}
_TRANSCRIBED = (("act", IDMVehicle), ("follow_road", ControlledVehicle), ("steering_control", ControlledVehicle),
                ("acceleration", IDMVehicle), ("lane_distance_to", RoadObject))


def _fast_class(cls: type) -> type | None:
    """A subclass of ``cls`` with :class:`_FastIDM`'s methods, or None where a transcribed method is overridden (or
    highway-env is another version): such vehicles keep their own class."""
    if cls not in _FAST_CLASSES:
        ok = (issubclass(cls, IDMVehicle) and _version("highway-env") == _HIGHWAY_ENV_VERSION
              and all(getattr(cls, name) is getattr(owner, name) for name, owner in _TRANSCRIBED))
        methods = {k: v for k, v in vars(_FastIDM).items() if callable(v)}
        _FAST_CLASSES[cls] = type(cls.__name__, (cls,), {**methods, "__module__": __name__}) if ok else None
    return _FAST_CLASSES[cls]


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover
        return None


class _ForecastNetwork(RoadNetwork):
    """A view of a road network (the same lanes, shared read-only) whose ``get_closest_lane_index`` evaluates
    highway-env's distance only for lanes whose lower bound (distance to the lane chord's bounding box, less the
    lane's slack) does not already rule them out, and returns what highway-env's ``argmin`` over all lanes does."""

    def __init__(self, network: RoadNetwork):
        self.__dict__.update(network.__dict__)  # graph (shared)
        self._lanes = []  # (lane index, lane, (x_lo, x_hi, y_lo, y_hi, slack) of its chord or None), graph order
        for _from, to_dict in self.graph.items():
            for _to, group in to_dict.items():
                for _id, lane in enumerate(group):
                    slack = _lane_slack(lane)
                    box = None
                    if slack is not None:
                        (x0, y0), (x1, y1) = (float(c) for c in lane.start), (float(c) for c in lane.end)
                        box = (min(x0, x1), max(x0, x1), min(y0, y1), max(y0, y1), slack + _SLACK)
                    self._lanes.append(((_from, _to, _id), lane, box))

    def get_closest_lane_index(self, position, heading=None):
        px, py = float(position[0]), float(position[1])
        if not (math.isfinite(px) and math.isfinite(py)) or len(position) != 2:
            return super().get_closest_lane_index(position, heading)
        bounds = []
        for i, (_, _, box) in enumerate(self._lanes):
            if box is None:
                bounds.append((-math.inf, i))
            else:
                x_lo, x_hi, y_lo, y_hi, slack = box
                dx, dy = max(x_lo - px, px - x_hi, 0.0), max(y_lo - py, py - y_hi, 0.0)
                bounds.append((math.sqrt(dx * dx + dy * dy) - slack, i))
        bounds.sort()
        best, found = None, {}
        for bound, i in bounds:
            if best is not None and bound > best:
                break  # this lane and every later one are farther than the best found: none is the argmin
            d = self._lanes[i][1].distance_with_heading(position, heading)
            if d != d:  # NaN: let highway-env decide
                return super().get_closest_lane_index(position, heading)
            found[i] = d
            if best is None or d < best:
                best = d
        return self._lanes[min(i for i, d in found.items() if d == best)][0]  # argmin: the first minimum


class _ForecastRoad(Road):
    """highway-env's ``Road`` with the same results, bit for bit, and less work per sub-step.

    * ``neighbour_vehicles`` reads lane coordinates from a :class:`_Frame` built once per ``act()`` instead of
      recomputing every user's coordinates for every query, and skips users a vectorised lateral bound puts off
      the lane;
    * ``step`` runs highway-env's ``handle_collisions`` only on pairs that a vectorised copy of its spherical
      pre-check, loosened by 1 um, cannot rule out; every skipped pair is one the pre-check returns from;
    * vehicles in ``_ghosts`` (pruned, see :func:`run_forecast`) only follow the vehicle ahead on their lane (their
      own IDM; no lane change, no steering, no collision), keeping their offset from the lane's centreline, and stay
      visible to the others' neighbour search.

    Only ever the class of a *copy* of a plain ``Road``; highway-env's classes are not touched.
    """

    _frame: _Frame | None = None
    _ghosts: dict = {}  # id(vehicle) -> [lane index, lane, s, r, acceleration] (replaced, never mutated in place)

    def make_ghosts(self, vehicles: list) -> None:
        """Turn ``vehicles`` (of this road) into ghosts."""
        self._ghosts = {}
        for v in vehicles:
            s, r = v.lane.local_coordinates(v.position)
            self._ghosts[id(v)] = [v.lane_index, v.lane, s, r, 0.0]
            v.collidable = False

    def _ghost_act(self, vehicle, ghost: list) -> None:
        """A ghost's longitudinal decision: its own IDM behind the vehicle ahead on its lane (no lane change)."""
        if isinstance(vehicle, IDMVehicle) and not vehicle.crashed:
            front, _ = self.neighbour_vehicles(vehicle, ghost[0])
            ghost[4] = float(vehicle.acceleration(ego_vehicle=vehicle, front_vehicle=front))
        else:
            ghost[4] = 0.0

    def act(self) -> None:
        users = [u for u in self.vehicles + self.objects if not isinstance(u, Landmark)]
        self._frame = _Frame(users)
        try:
            for vehicle in self.vehicles:
                ghost = self._ghosts.get(id(vehicle))
                if ghost is None:
                    vehicle.act()
                else:
                    self._ghost_act(vehicle, ghost)
        finally:
            self._frame = None

    def step(self, dt: float) -> None:
        for vehicle in self.vehicles:
            ghost = self._ghosts.get(id(vehicle))
            if ghost is None:
                vehicle.step(dt)
            else:  # along its lane at its offset, at the speed its IDM chose
                _, lane, s, r, accel = ghost
                ghost[2] = s = s + vehicle.speed * dt
                vehicle.position = np.asarray(lane.position(s, r), dtype=np.float64)
                vehicle.heading = float(lane.heading_at(s))
                vehicle.speed = max(vehicle.speed + accel * dt, 0.0)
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
        maybe = ~(dist > reach + _SLACK) & ((cols[None, :] > np.arange(n)[:, None]) | (cols[None, :] >= n))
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
        me = frame.index.get(id(vehicle), -1)
        s = (frame.local(lane, me) if me >= 0 else lane.local_coordinates(vehicle.position))[0]
        entries = frame.entries.get(lane_index)
        if entries is None:
            entries = frame.entries[lane_index] = self._lane_entries(frame, lane_index, lane)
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
        """Users on ``lane_index`` or a connected segment, with s in its frame (highway-env 1.12.1's rule: the
        first of the lane, its next and its previous segments a user is on counts, with that segment's offset)."""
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
        for k in sorted(set().union(*(table.keys() for table, _ in tables))):
            for table, offset in tables:
                if k in table:
                    s_v = table[k]
                    s_v += offset
                    entries.append((s_v, k))
                    break
        return entries


# -- pruning --------------------------------------------------------------------------------------------------------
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
    prune_margin: float | None = PRUNE_MARGIN, accelerated: bool = True,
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
            world whose road is a subclass of highway-env's ``Road`` always gets that plain, unpruned loop.

    Raises:
        ValueError: ``prune_margin`` given with ``accelerated=False``.

    Returns:
        The forecast and the expert's intent after the first 0.5 s (what it would carry to the next decision).
    """
    if not accelerated and prune_margin is not None:
        raise ValueError("pruning needs the accelerated road: pass prune_margin=None with accelerated=False")
    if type(world.road) is not Road:  # a Road subclass (e.g. with traffic rules) keeps its own loop, unpruned
        accelerated, prune_margin = False, None
    if accelerated:
        network = world.road.network
        road = copy.deepcopy(world.road, {id(network): _ForecastNetwork(network)})
        road.__class__ = _ForecastRoad
    else:
        sim = copy.deepcopy(world)
        road = sim.road
    idx = next(i for i, v in enumerate(world.road.vehicles) if v is ego)
    expert = make_expert(road.vehicles[idx], road, target_speed, enable_lane_change, intent)
    road.vehicles[idx] = expert
    if not accelerated and sim.controlled_vehicles:
        sim.controlled_vehicles = [expert]
    if accelerated:
        for v in road.vehicles:
            fast = _fast_class(type(v))
            if fast is not None:
                v.__class__ = fast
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
    pruned = np.array([id(o) in road._ghosts for o in others], dtype=bool) if prune_margin is not None else None
    forecast = Forecast(xy, heading, speed, b.length, b.width, b.kind, states, pruned)
    return forecast, next_intent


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
