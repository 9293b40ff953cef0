"""The accelerated road copy: highway-env 1.12.1's traffic loop with the same results, bit for bit, and less work.

Rolling a copy of the world is 40 highway-env sub-steps, each O(n^2) in the vehicle count. :class:`_ForecastRoad`
(with :class:`_ForecastNetwork` and the :class:`_FastIDM` methods) gives highway-env's results bit for bit with
about a third of the work: cached lane coordinates, bounded searches, a vectorised collision pre-check; and it can
turn far vehicles into cheap "ghosts" (pruning, see :mod:`editwm_env.forecast.rollout`). ``tests/test_forecast.py``
checks both.

The real world's own sub-steps run on the same classes (:func:`step_road`): its road and vehicles take the
accelerated classes for one ``road.act()`` and ``road.step(dt)`` and get their own back right after, so everything
else (forecast copies, pickling, the scenarios' step hooks) sees highway-env's classes. ``tests/test_env_fast_world.py``
checks that whole episodes come out bit for bit as on highway-env's own loop.
"""

from __future__ import annotations

import copy
import functools
import math
import weakref

import numpy as np
from highway_env import utils
from highway_env.road.lane import CircularLane, SineLane, StraightLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark, RoadObject

from editwm_env.provenance import package_version
from editwm_env.scenarios.regulation import CHECK_TIMES, EntryYieldRoad, can_yield, conflict

__all__ = ["copy_road", "accelerate", "accelerates", "release", "step_road", "plain_step_road"]  # the rest: internals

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
            if not len(self.users) or (slack is None and type(lane) is not CircularLane):
                candidates = range(len(self.users))
            elif slack is None:  # a circle: |lateral| = | |p - centre| - radius |
                d = self.xy - lane.center
                lateral = np.sqrt((d**2).sum(-1)) - lane.radius  # (U,)
                candidates = np.flatnonzero(~(np.abs(lateral) > lane.width / 2 + 1 + _SLACK)).tolist()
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


@functools.cache
def transcribed_version_installed() -> bool:
    """Whether the installed highway-env is the version the methods here were transcribed from (read once: the
    metadata lookup costs about 0.2 ms, and forecasts ask every decision)."""
    return package_version("highway-env") == _HIGHWAY_ENV_VERSION


_FAST_CLASSES: dict[type, type | None] = {}
_TRANSCRIBED = (("act", IDMVehicle), ("follow_road", ControlledVehicle), ("steering_control", ControlledVehicle),
                ("acceleration", IDMVehicle), ("lane_distance_to", RoadObject))


def _fast_class(cls: type) -> type | None:
    """A subclass of ``cls`` with :class:`_FastIDM`'s methods, or None where a transcribed method is overridden (or
    highway-env is another version): such vehicles keep their own class."""
    if cls not in _FAST_CLASSES:
        ok = (issubclass(cls, IDMVehicle) and transcribed_version_installed()
              and all(getattr(cls, name) is getattr(owner, name) for name, owner in _TRANSCRIBED))
        methods = {k: v for k, v in vars(_FastIDM).items() if callable(v)}
        _FAST_CLASSES[cls] = type(cls.__name__, (cls,), {**methods, "__module__": __name__}) if ok else None
    return _FAST_CLASSES[cls]


class _ForecastNetwork(RoadNetwork):
    """A view of a road network (the same lanes, shared read-only) whose ``get_closest_lane_index`` evaluates
    highway-env's distance only for lanes whose lower bound (distance to the lane chord's bounding box, less the
    lane's slack; for a circular lane the distance to its circle) does not already rule them out, and returns what
    highway-env's ``argmin`` over all lanes does."""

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
                    elif type(lane) is CircularLane:  # (centre x, centre y, radius): the distance is >= |lateral|
                        box = (float(lane.center[0]), float(lane.center[1]), float(lane.radius))
                    self._lanes.append(((_from, _to, _id), lane, box))

    def get_closest_lane_index(self, position, heading=None):
        px, py = float(position[0]), float(position[1])
        if not (math.isfinite(px) and math.isfinite(py)) or len(position) != 2:
            return super().get_closest_lane_index(position, heading)
        bounds = []
        for i, (_, _, box) in enumerate(self._lanes):
            if box is None:
                bounds.append((-math.inf, i))
            elif len(box) == 3:  # a circular lane: |lateral| = | |p - centre| - radius |
                cx, cy, radius = box
                bounds.append((abs(math.sqrt((px - cx) ** 2 + (py - cy) ** 2) - radius) - _SLACK, i))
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


class _ForecastRegulatedRoad(_ForecastRoad, RegulatedRoad):
    """highway-env's ``RegulatedRoad`` (junction priorities: every ``REGULATION_FREQUENCY``-th of a second the
    lower-priority vehicle of each predicted conflict yields) on the accelerated road: ``step`` is
    ``RegulatedRoad.step`` with :class:`_ForecastRoad`'s ``step`` for ``Road.step``; the rule enforcement itself is
    highway-env's, unchanged (it reads only lanes, routes and positions, which the accelerated road keeps bit for
    bit)."""

    def step(self, dt: float) -> None:
        self.steps += 1
        if self.steps % int(1 / dt / self.REGULATION_FREQUENCY) == 0:
            self.enforce_road_rules()
        _ForecastRoad.step(self, dt)

    def enforce_road_rules(self) -> None:
        """highway-env 1.12.1's ``RegulatedRoad.enforce_road_rules`` with each vehicle's constant-speed prediction
        made once per call instead of once per pair (it depends on position, speed, lane and route only, which the
        rules do not change), and the pairs a vectorised copy of ``is_conflict_possible``'s spherical pre-check
        (loosened by :data:`_SLACK`) rules out at every time skipped."""
        for v in self.vehicles:  # unfreeze previous yielding vehicles
            if getattr(v, "is_yielding", False):
                if v.yield_timer >= self.YIELD_DURATION * self.REGULATION_FREQUENCY:
                    v.target_speed = v.lane.speed_limit
                    delattr(v, "color")
                    v.is_yielding = False
                else:
                    v.yield_timer += 1
        vehicles = self.vehicles
        n = len(vehicles)
        if n < 2:
            return
        preds = [v.predict_trajectory_constant_speed(CHECK_TIMES) for v in vehicles]
        pos = np.array([[np.asarray(p, dtype=np.float64) for p in positions] for positions, _ in preds])  # (n, T, 2)
        dist = np.sqrt(((pos[:, None] - pos[None, :]) ** 2).sum(-1))  # (n, n, T)
        length = np.array([v.LENGTH for v in vehicles], dtype=np.float64)
        maybe = (~(dist > length[:, None, None] + _SLACK)).any(axis=-1)  # (n, n): v_i's LENGTH, as highway-env
        for i in range(n - 1):
            for j in range(i + 1, n):
                if maybe[i, j] and self._conflict(vehicles[i], vehicles[j], preds[i], preds[j]):
                    yielding_vehicle = self.respect_priorities(vehicles[i], vehicles[j])
                    if yielding_vehicle is not None and can_yield(yielding_vehicle):
                        yielding_vehicle.color = self.YIELDING_COLOR
                        yielding_vehicle.target_speed = 0
                        yielding_vehicle.is_yielding = True
                        yielding_vehicle.yield_timer = 0

    _conflict = staticmethod(conflict)  # RegulatedRoad.is_conflict_possible given both predictions


class _ForecastEntryYieldRoad(_ForecastRoad, EntryYieldRoad):
    """The roundabout's :class:`~editwm_env.scenarios.regulation.EntryYieldRoad` (highway-env's junction rule with
    a yield that holds until the way is clear) on the accelerated road: ``step`` as :class:`_ForecastRegulatedRoad`'s;
    the rule enforcement is ``EntryYieldRoad``'s own (one implementation for the real road and its copies)."""

    step = _ForecastRegulatedRoad.step


_ACCELERATED_ROADS = {Road: _ForecastRoad, RegulatedRoad: _ForecastRegulatedRoad,
                      EntryYieldRoad: _ForecastEntryYieldRoad}
"""highway-env road class -> its accelerated copy's class (:func:`copy_road`); any other road is not accelerated."""


def copy_road(world) -> Road:
    """A copy of ``world.road`` to roll on :class:`_ForecastRoad` (:class:`_ForecastRegulatedRoad` for a
    ``RegulatedRoad``, :class:`_ForecastEntryYieldRoad` for the roundabout's ``EntryYieldRoad``): the road and its
    vehicles deep-copied, the read-only network shared through
    :class:`_ForecastNetwork`. Call :func:`accelerate` once the copy's vehicles are final (the caller may swap the
    ego for another driver first).

    Raises:
        TypeError: the road is of a class without an accelerated copy (see :data:`_ACCELERATED_ROADS`)."""
    fast = _ACCELERATED_ROADS.get(type(world.road))
    if fast is None:
        raise TypeError(f"no accelerated copy of a {type(world.road).__name__}; accelerated: "
                        f"{', '.join(c.__name__ for c in _ACCELERATED_ROADS)}")
    network = world.road.network
    road = copy.deepcopy(world.road, {id(network): _ForecastNetwork(network)})
    road.__class__ = fast
    return road


def release(road) -> None:
    """Break the reference cycles of a rolled copy the caller is done with (every vehicle and object points back at
    the road that lists it), so that reference counting frees it at once. Left to the cyclic garbage collector, the
    copies of every step (a road, its vehicles with their dicts and deques, a numpy Generator: ~100 objects) outlived
    the young generations and piled up until the next full collection, and the heap grew to hold them (the soak: RSS
    +5.6 % over 10,000 steps after the warm-up, flat only after ~5,000). The copy is empty afterwards."""
    for v in road.vehicles + road.objects:
        v.road = None
    road.vehicles, road.objects = [], []


def accelerates(road) -> bool:
    """Whether :func:`copy_road` has an accelerated copy of ``road`` (highway-env's plain ``Road`` and
    ``RegulatedRoad``, and the roundabout's ``EntryYieldRoad``; not other subclasses, whose rules it would not
    know)."""
    return type(road) in _ACCELERATED_ROADS


def accelerate(road: Road) -> None:
    """Give every vehicle of a :func:`copy_road` copy the bit-exact fast class of its behaviour (where one exists)."""
    for v in road.vehicles:
        fast = _fast_class(type(v))
        if fast is not None:
            v.__class__ = fast


_FAST_NETWORKS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # a real road's network -> its fast view


def plain_step_road(road: Road, dt: float) -> None:
    """highway-env's own sub-step, ``road.act(); road.step(dt)``, on the road's own classes: the reference that
    :func:`step_road` reproduces (its tests and ``benchmarks.fast_world`` swap it in)."""
    road.act()
    road.step(dt)


def step_road(road: Road, dt: float) -> None:
    """:func:`plain_step_road` on a real (not copied) road, with the accelerated road's and vehicles' classes for
    the duration of the call: highway-env's results bit for bit, in about a third of the time. A road of a class
    without an accelerated version (:func:`accelerates`) runs as it is."""
    fast = _ACCELERATED_ROADS.get(type(road))
    if fast is None:
        plain_step_road(road, dt)
        return
    plain, network = type(road), road.network
    view = _FAST_NETWORKS.get(network)
    if view is None:  # built once per network (its lane bounds); the graph and lanes are shared, not copied
        view = _FAST_NETWORKS[network] = _ForecastNetwork(network)
    swapped = [(v, type(v)) for v in road.vehicles if _fast_class(type(v)) is not None]
    road.__class__, road.network = fast, view
    for v, cls in swapped:
        v.__class__ = _FAST_CLASSES[cls]
    try:
        plain_step_road(road, dt)
    finally:
        road.__class__, road.network = plain, network
        for v, cls in swapped:
            v.__class__ = cls
