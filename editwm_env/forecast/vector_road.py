"""The vectorised look-ahead: highway-env 1.12.1's IDM + MOBIL traffic loop as arrays over the vehicles.

The accelerated road (:mod:`editwm_env.forecast.fast_road`) still runs highway-env's per-vehicle Python: 40
sub-steps x every vehicle's ``act`` and ``step``, about 80 ms a forecast on a 21-vehicle highway. Here the same
rollout runs on arrays (one row per vehicle): each sub-step's lane coordinates, neighbour searches, IDM
accelerations, steering, bicycle model, closest-lane update and collision pre-checks are numpy operations over all
vehicles at once, with **the same arithmetic in the same order** as highway-env's scalar code (every formula below
is transcribed from the method named beside it). Only what is sequential in highway-env stays a Python loop over
the few vehicles it concerns: the lane-change policy (MOBIL fires about once a second per vehicle; an abort reads
the targets of the vehicles decided before it) and the exact polygon test of pairs the vectorised bounds cannot
separate (the separating-axis bound itself runs on Python floats when a sub-step has only a few candidate pairs,
as it usually has: cheaper than the array calls, the same answers). The real world's sub-steps run on the same
arrays (:mod:`editwm_env.forecast.vector_world`: the ego's row ``driven`` by the tracker instead of acting).

Where it applies (:func:`vector_forecast` returns None otherwise, and the caller rolls the accelerated road): a plain
highway-env ``Road`` without an ego route; every lane a ``StraightLane`` or ``SineLane`` whose chord runs along an
axis (its coordinates then need no rounding); obstacles only of highway-env's ``Obstacle``; every vehicle the
project's :class:`~editwm_env.scenarios.world.TrafficVehicle` (a :class:`~editwm_env.scenarios.world.ScriptedVehicle`
while no script drives it) or the expert, collidable and solid; highway-env 1.12.1. Highway, Merge, TwoWay, CutIn
and SuddenBrake are such roads; the junctions (curves, priorities, routes) are not. A vehicle whose lane-change
timer fires at a dead end (a lane without a next one) hands the whole forecast back to the accelerated road.

Results. The arithmetic is highway-env's, so the forecast is bit for bit the accelerated road's wherever numpy's
array functions (cos, sin, tan, arctan, arcsin, power) return what the same function returns on one number:
:func:`array_math_is_scalar_math` probes that (true on the AVX2 machines this was written on); where a CPU's SIMD
routines round differently in the last bit, the two differ by rounding only. The probe also checks that ``np.dot``
of two 2-vectors (IDM's projected relative speed) is the plain ``a0 b0 + a1 b1`` written here, which a BLAS could
compute with a fused multiply-add. ``tests/test_vector_road.py`` checks both cases; ``benchmarks/speed.py`` times it
against the accelerated road side by side.
"""

from __future__ import annotations

import functools

import numpy as np
from highway_env.road.lane import SineLane, StraightLane
from highway_env.road.road import Road
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Obstacle, RoadObject

from editwm_env.core.scene import boxes_from_road
from editwm_env.core.tracker import DENSE_STEPS, PLAN_DT, SIM_DT
from editwm_env.forecast.base import Forecast
from editwm_env.forecast.expert import ExpertIntent, ExpertVehicle, make_expert, stop_plan_at_crash

__all__ = ["vector_forecast", "array_math_is_scalar_math", "supports"]

_EPS = 1e-2  # highway_env.utils.not_zero's eps
_SLACK = 1e-6  # [m] margin on the vectorised collision bounds (their rounding error is ~1e-12 m)
_FEW_PAIRS = 8  # up to this many candidate pairs a sub-step, the separating-axis bound runs on Python floats
_LANE_VEHICLE_LENGTH = 5.0  # highway-env's AbstractLane.VEHICLE_LENGTH (checked in supports())
_TWO_PI = 2 * np.pi


class _Fallback(Exception):
    """The rollout met something only highway-env's own loop handles (a MOBIL decision at a dead end)."""


def _not_zero(x):
    """highway_env.utils.not_zero, elementwise."""
    return np.where(np.abs(x) > _EPS, x, np.where(x >= 0, _EPS, -_EPS))


def _wrap(x):
    """highway_env.utils.wrap_to_pi, elementwise."""
    return ((x + np.pi) % _TWO_PI) - np.pi


@functools.cache
def array_math_is_scalar_math() -> bool:
    """Whether numpy's cos, sin, tan, arctan, arcsin and power give, element by element, what they give for a single
    number on this machine (some CPUs' SIMD routines round differently), and ``np.dot`` of two 2-vectors is
    ``a0 b0 + a1 b1`` rounded twice (not a fused multiply-add): then the vectorised forecast is the accelerated
    road's bit for bit. A fixed sample of 4096 values per function, lengths 1 to 4096."""
    rng = np.random.default_rng(0)
    x = rng.uniform(-4.0, 4.0, 4096)
    unit, positive = np.clip(x / 4.0, -1.0, 1.0), np.abs(x)
    exponent = rng.uniform(3.5, 4.5, 4096)
    cases = [(np.cos, (x,)), (np.sin, (x,)), (np.tan, (x,)), (np.arctan, (x,)), (np.arcsin, (unit,)),
             (np.power, (positive, exponent)), (np.power, (positive, 2.0))]
    for fn, args in cases:
        for n in (1, 3, 21, 4096):
            part = [a[:n] if isinstance(a, np.ndarray) else a for a in args]
            whole = fn(*part)
            single = [fn(*[float(a[i]) if isinstance(a, np.ndarray) else a for a in part]) for i in range(n)]
            if not np.array_equal(whole, np.asarray(single, dtype=np.float64)):
                return False
    a, b = rng.normal(size=(4096, 2)) * 30.0, rng.normal(size=(4096, 2))
    return all(np.dot(p, q) == p[0] * q[0] + p[1] * q[1] for p, q in zip(a, b))


def _vehicle_classes():
    from editwm_env.scenarios.world import ScriptedVehicle, TrafficVehicle

    return TrafficVehicle, ScriptedVehicle


def supports(world, ego) -> bool:
    """Whether :func:`vector_forecast` can roll ``world`` with the expert in ``ego``'s place (see the module
    docstring for the conditions)."""
    from editwm_env.forecast.fast_road import transcribed_version_installed

    road = world.road
    if type(road) is not Road or getattr(world, "ego_route", None) or road.record_history:
        return False
    if not all(type(o) is Obstacle and o.solid and o.collidable and o.check_collisions for o in road.objects):
        return False
    if not transcribed_version_installed() or StraightLane.VEHICLE_LENGTH != _LANE_VEHICLE_LENGTH:
        return False
    for lane in road.network.lanes_list():
        if type(lane) not in (StraightLane, SineLane) or not all(float(c) in (-1.0, 0.0, 1.0) for c in lane.direction):
            return False
    traffic, scripted = _vehicle_classes()
    if not any(v is ego for v in road.vehicles):
        return False
    for v in road.vehicles:
        if v is ego:
            continue
        if type(v) not in (traffic, scripted) or getattr(v, "script", None) is not None or v.route:
            return False
        if not (v.collidable and v.solid and v.check_collisions):
            return False
    return True


class _Lanes:
    """The network's lanes as arrays, in highway-env's graph order (its argmin order), with each lane's search list
    for ``neighbour_vehicles`` (the lane, then its connected next and previous segments with their offsets)."""

    def __init__(self, road: Road):
        net = self.network = road.network
        self.index, self.lanes, self.road_of = [], [], []
        for _from, to_dict in net.graph.items():
            for _to, group in to_dict.items():
                for _id, lane in enumerate(group):
                    self.index.append((_from, _to, _id))
                    self.lanes.append(lane)
                    self.road_of.append((_from, _to))
        self.id_of = {ix: k for k, ix in enumerate(self.index)}
        lanes = self.lanes
        f = np.float64
        self.x0 = np.array([f(l.start[0]) for l in lanes])[:, None]
        self.y0 = np.array([f(l.start[1]) for l in lanes])[:, None]
        self.dx = np.array([f(l.direction[0]) for l in lanes])[:, None]
        self.dy = np.array([f(l.direction[1]) for l in lanes])[:, None]
        self.lx = np.array([f(l.direction_lateral[0]) for l in lanes])[:, None]
        self.ly = np.array([f(l.direction_lateral[1]) for l in lanes])[:, None]
        self.length = np.array([f(l.length) for l in lanes])
        self.width = np.array([f(l.width) for l in lanes])
        self.heading = np.array([f(l.heading) for l in lanes])
        self.speed_limit = np.array([np.nan if l.speed_limit is None else f(l.speed_limit) for l in lanes])
        self.forbidden = [bool(l.forbidden) for l in lanes]  # is_reachable_from is False for a forbidden lane
        self.sine = [k for k, l in enumerate(lanes) if type(l) is SineLane]  # SineLane: r and heading_at vary with s
        self.wave = {k: (lanes[k].amplitude, lanes[k].pulsation, lanes[k].phase) for k in self.sine}
        self.side = []  # network.side_lanes, as lane ids
        for _from, _to, _id in self.index:
            group = net.graph[_from][_to]
            self.side.append([self.id_of[(_from, _to, j)] for j in (_id - 1, _id + 1) if 0 <= j < len(group)])
        self.search = [self._search(road, ix) for ix in self.index]
        self.unconnected = all(len(search) == 1 for search in self.search)
        # per-lane columns the sub-steps broadcast against the (lanes, n) coordinates, computed once
        self.length_col = self.length[:, None]
        self.on_half_width = self.width[:, None] / 2 + 1  # Road.neighbour_vehicles' lane.on_lane margin
        self.on_length = (self.length + _LANE_VEHICLE_LENGTH)[:, None]
        self.heading_col = self.heading[:, None] if not self.sine else None  # heading_at of every lane, any s

    def heading_at(self, q: np.ndarray, s: np.ndarray) -> np.ndarray:
        """lane.heading_at(s) for lane ids ``q`` and arc lengths ``s`` (same shape): the chord's heading, plus
        SineLane's arctan(amplitude pulsation cos(pulsation s + phase))."""
        h = self.heading[q]
        for k in self.sine:
            m = q == k
            if m.any():
                amplitude, pulsation, phase = self.wave[k]
                h = np.where(m, h + np.arctan(amplitude * pulsation * np.cos(pulsation * s + phase)), h)
        return h

    def _search(self, road: Road, lane_index: tuple) -> list:
        """highway-env 1.12.1 Road.neighbour_vehicles' (lane, offset) list, as (lane id, offset)."""
        net = road.network
        lane = net.get_lane(lane_index)
        out = [(self.id_of[lane_index], 0)]
        if road.neighbour_vehicles_connected_lanes:
            _from, _to, _id = lane_index
            for next_to, next_lanes in net.graph.get(_to, {}).items():
                if next_lanes:
                    j = _id if _id < len(next_lanes) else 0
                    out.append((self.id_of[(_to, next_to, j)], lane.length))
            for prev_from, to_dict in net.graph.items():
                if _from in to_dict and to_dict[_from]:
                    prev_lanes = to_dict[_from]
                    j = _id if _id < len(prev_lanes) else 0
                    out.append((self.id_of[(prev_from, _from, j)], -prev_lanes[j].length))
        return out


_PARAMS = ("LENGTH", "WIDTH", "diagonal", "DELTA", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN", "DISTANCE_WANTED",
           "TIME_WANTED", "ACC_MAX", "POLITENESS", "LANE_CHANGE_MIN_ACC_GAIN", "LANE_CHANGE_MAX_BRAKING_IMPOSED",
           "LANE_CHANGE_DELAY", "TAU_PURSUIT", "KP_LATERAL", "KP_HEADING", "MAX_STEERING_ANGLE", "MAX_SPEED",
           "MIN_SPEED", "target_speed")


class _Body:
    """What highway-env's exact collision test reads of a vehicle, with highway-env's own methods."""

    polygon = RoadObject.polygon
    direction = RoadObject.direction
    velocity = Vehicle.velocity
    _is_colliding = RoadObject._is_colliding

    def __init__(self, x, y, heading, speed, length, width, diagonal):
        self.position = np.array([x, y], dtype=np.float64)
        self.heading, self.speed, self.LENGTH, self.WIDTH, self.diagonal = heading, speed, length, width, diagonal


class _Traffic:
    """Every vehicle of the rollout as arrays (row k = ``vehicles[k]``, the road's order), and one sub-step of
    highway-env's ``road.act(); road.step(dt)`` on them."""

    def __init__(self, vehicles: list, objects: list, lanes: _Lanes):
        """Rows 0 .. nv - 1 are the vehicles, the rest the road's obstacles (static: they never act or move, but
        are found by the neighbour search and collided with, as highway-env's ``road.objects``)."""
        self.lanes = lanes
        self.nv = len(vehicles)
        vehicles = list(vehicles) + list(objects)
        n = self.n = len(vehicles)
        self.is_vehicle = np.arange(n) < self.nv
        f = np.float64
        self.x = np.array([f(v.position[0]) for v in vehicles])
        self.y = np.array([f(v.position[1]) for v in vehicles])
        self.h = np.array([f(v.heading) for v in vehicles])
        self.v = np.array([f(v.speed) for v in vehicles])
        self.timer = np.array([f(getattr(v, "timer", 0.0)) for v in vehicles])
        self.crashed = np.array([bool(v.crashed) for v in vehicles])
        self.impact = np.zeros((n, 2))
        self.has_impact = np.zeros(n, dtype=bool)
        for k, v in enumerate(vehicles[:self.nv]):  # an obstacle never steps: an impact it holds never applies
            if v.impact is not None:
                self.impact[k], self.has_impact[k] = v.impact, True
        self.lane = np.array([lanes.id_of[tuple(v.lane_index)] for v in vehicles])
        self.target = np.array([lanes.id_of[tuple(getattr(v, "target_lane_index", v.lane_index))] for v in vehicles])
        self.lane_change = np.array([bool(getattr(v, "enable_lane_change", False)) for v in vehicles])
        traffic_cls, _ = _vehicle_classes()
        self.traffic = np.array([isinstance(v, traffic_cls) for v in vehicles])  # TrafficVehicle rows (their abort)
        self.controlled = np.array([isinstance(v, ControlledVehicle) for v in vehicles])  # what IDM's abort counts
        self.p = {name: np.array([f(getattr(v, name, 0.0)) for v in vehicles]) for name in _PARAMS}
        self.rows = np.arange(n)
        self.steer, self.acc = np.zeros(n), np.zeros(n)  # the last action (a crashed vehicle's is overridden)
        self.applied = None  # (steer, acc): the last step's action after Vehicle.clip_actions (None before one)
        self.driven = np.zeros(n, dtype=bool)  # rows whose action is set from outside (the real ego): they never act
        self.floored = np.zeros(n, dtype=bool)  # the rows the last step's no-reversing floor stopped
        self._fresh = None  # (S, R) of the current positions, where _closest_lanes computed them
        # the collision pre-check's constants: half the summed diagonals, and the pairs handle_collisions visits --
        # vehicle i against the vehicles after it, then the obstacles (Road.step), never an obstacle against another
        self._half_diagonals = (self.p["diagonal"][:, None] + self.p["diagonal"][None, :]) / 2
        self._pairs = (self.rows[None, :] > self.rows[:, None]) & self.is_vehicle[:, None]
        self._not_self = self.rows[None, :] != self.rows[:, None]  # the neighbour search skips the vehicle itself
        self._half_extents = ((self.p["LENGTH"] / 2).tolist(), (self.p["WIDTH"] / 2).tolist())
        # IDM's |not_zero(target speed)| for every (lane, vehicle): the desired speed clipped to the lane's limit
        tts, limit = self.p["target_speed"][None, :], lanes.speed_limit[:, None]
        self._target_speed_abs = np.abs(_not_zero(np.where(np.isnan(limit), tts,
                                                           np.minimum(np.maximum(tts, 0), limit))))
        self.contacts = {"intersecting": 0, "will_intersect": 0, "obstacle": 0}  # counts of the exact tests' outcomes
        self._directions()

    def _directions(self) -> None:
        self.cos_h, self.sin_h = np.cos(self.h), np.sin(self.h)  # RoadObject.direction

    # -- lane coordinates and neighbours of the current positions ------------------------------------------------
    def _local(self) -> tuple[np.ndarray, np.ndarray]:
        """Every vehicle's (s, r) on every lane (StraightLane.local_coordinates: delta . direction, in its order)."""
        L = self.lanes
        ddx, ddy = self.x[None, :] - L.x0, self.y[None, :] - L.y0  # (lanes, n)
        s, r = ddx * L.dx + ddy * L.dy, ddx * L.lx + ddy * L.ly
        for k in L.sine:  # SineLane.local_coordinates
            amplitude, pulsation, phase = L.wave[k]
            r[k] = r[k] - amplitude * np.sin(pulsation * s[k] + phase)
        return s, r

    def _coordinates(self) -> None:
        """What the drivers read during one act: lane coordinates, the neighbour-search tables, directions and
        velocities (the coordinates and directions of the positions the last step made, where it made them)."""
        L = self.lanes
        self.S, self.R = self._fresh if self._fresh is not None else self._local()
        self._fresh = None
        self.on = ((np.abs(self.R) <= L.on_half_width) & (-_LANE_VEHICLE_LENGTH <= self.S) & (self.S < L.on_length))
        self._entries()
        self.vx, self.vy = self.v * self.cos_h, self.v * self.sin_h  # Vehicle.velocity

    def _entries(self) -> None:
        """SV[q, k], VALID[q, k]: vehicle k's s in lane q's frame and whether it is on q for the neighbour search --
        on the first of q's search lanes it is on, with that lane's offset (Road.neighbour_vehicles)."""
        if self.lanes.unconnected:  # every lane searches itself only
            self.SV, self.VALID = self.S, self.on
            return
        sv, valid = np.zeros_like(self.S), np.zeros(self.S.shape, dtype=bool)
        for q, search in enumerate(self.lanes.search):
            for lane_id, offset in search:
                new = self.on[lane_id] & ~valid[q]
                sv[q, new] = self.S[lane_id, new] + offset
                valid[q] |= new
        self.SV, self.VALID = sv, valid

    def _front_rear(self, rows: np.ndarray, lanes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Road.neighbour_vehicles(vehicle rows[k], lane lanes[k]) for every k: (front, rear), -1 for none. The front
        is the nearest s_v >= s (the last in the road's order on a tie), the rear the nearest s_v < s (the first)."""
        sv = self.SV[lanes]  # (Q, n)
        s = self.S[lanes, rows][:, None]
        other = self.VALID[lanes] & self._not_self[rows]
        ahead = other & (s <= sv)
        behind = other & (sv < s)
        front = self.n - 1 - np.where(ahead, sv, np.inf)[:, ::-1].argmin(axis=1)
        rear = np.where(behind, sv, -np.inf).argmax(axis=1)
        return np.where(ahead.any(axis=1), front, -1), np.where(behind.any(axis=1), rear, -1)

    # -- IDM ------------------------------------------------------------------------------------------------------
    def _accelerations(self, c, e, f):
        """IDMVehicle.acceleration called on vehicles ``c`` with ego ``e`` and front ``f`` (index arrays; f = -1: no
        front vehicle; e = -1: no ego, 0 as highway-env returns): c's parameters, e's speed, desired speed and
        lane."""
        has_ego = (e >= 0) & self.is_vehicle[np.maximum(e, 0)]  # an obstacle is no Vehicle: 0 as well
        everyone = bool(has_ego.all())
        if not everyone:
            e = np.where(has_ego, e, c)  # computed for c itself, then set to 0
        p = self.p
        lane_e = self.lane[e]
        cam = p["COMFORT_ACC_MAX"][c]
        acc = cam * (1 - np.power(np.maximum(self.v[e], 0) / self._target_speed_abs[lane_e, e], p["DELTA"][c]))
        has = f >= 0
        if has.any():
            fe = np.where(has, f, 0)
            d = self.S[lane_e, fe] - self.S[lane_e, e]  # RoadObject.lane_distance_to on e's lane
            gap = self._desired_gaps(c, e, fe)
            acc = np.where(has, acc - cam * np.power(gap / _not_zero(d), 2), acc)
        return acc if everyone else np.where(has_ego, acc, 0.0)

    def _desired_gaps(self, c, e, f):
        """IDMVehicle.desired_gap(e, f) with c's parameters (projected relative speed)."""
        p = self.p
        ab = -p["COMFORT_ACC_MAX"][c] * p["COMFORT_ACC_MIN"][c]
        dv = (self.vx[e] - self.vx[f]) * self.cos_h[e] + (self.vy[e] - self.vy[f]) * self.sin_h[e]
        return p["DISTANCE_WANTED"][c] + self.v[e] * p["TIME_WANTED"][c] + self.v[e] * dv / (2 * np.sqrt(ab))

    # -- lane changes: IDMVehicle.change_lane_policy / mobil and TrafficVehicle's abort, in the road's order ---------
    def _abort(self, i: int) -> None:
        """The policy of a vehicle changing lanes: TrafficVehicle's abort when the new follower would brake too hard,
        then IDMVehicle's when another vehicle is changing into the same lane close ahead."""
        lane, target, L = self.lane, self.target, self.lanes
        if L.road_of[lane[i]] != L.road_of[target[i]]:
            return
        one = np.array([i])
        if self.traffic[i]:
            _, new_following = self._front_rear(one, target[one])
            if new_following[0] >= 0 and (self._accelerations(one, new_following, one)[0]
                                          < -self.p["LANE_CHANGE_MAX_BRAKING_IMPOSED"][i]):
                target[i] = lane[i]
                return
        for k in range(self.nv):  # road.vehicles, ControlledVehicles only (the real ego is not one)
            if k != i and self.controlled[k] and lane[k] != target[i] and target[k] == target[i]:
                d = self.S[lane[i], k] - self.S[lane[i], i]
                d_star = self._desired_gaps(one, one, np.array([k]))[0]
                if 0 < d < d_star:
                    target[i] = lane[i]
                    break

    def _side_lanes(self, firing: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(vehicle, side lane) pairs that IDMVehicle.change_lane_policy hands to mobil for the vehicles whose timer
        fires: each side lane (RoadNetwork.side_lanes' order) reachable from it (is_reachable_from: never a
        forbidden lane, such as Merge's ramp beside the main road), while moving."""
        L = self.lanes
        pairs = [(i, q) for i in firing.tolist() for q in L.side[self.lane[i]]
                 if not L.forbidden[q] and np.abs(self.R[q, i]) <= 2 * L.width[q]
                 and 0 <= self.S[q, i] < L.length[q] + _LANE_VEHICLE_LENGTH and not np.abs(self.v[i]) < 1]
        return np.array([i for i, _ in pairs], dtype=np.int64), np.array([q for _, q in pairs], dtype=np.int64)

    # -- one sub-step ---------------------------------------------------------------------------------------------
    def act(self) -> None:
        """Road.act: every vehicle's IDMVehicle.act (a crashed vehicle keeps its previous action).

        Everything a vehicle's act reads is fixed during the loop (positions, speeds, lanes) except the targets an
        abort reads of the vehicles decided before it. So: the neighbours on every vehicle's own lane, the IDM
        accelerations there and every MOBIL evaluation (IDMVehicle.mobil without a route, for the vehicles whose
        timer fires) are computed at once; then one pass in the road's order applies the MOBIL outcomes and runs the
        aborts; then steering and the IDM toward the target lanes of the vehicles changing lanes."""
        self._coordinates()
        L, p, lane, target = self.lanes, self.p, self.lane, self.target
        rows = self.rows[self.is_vehicle & ~self.crashed & ~self.driven]
        lane_r, target_r = lane[rows], target[rows]
        # ControlledVehicle.follow_road: past the end of its target lane (after_end) a vehicle targets the next one
        ends = np.zeros(self.n, dtype=bool)
        ends[rows] = self.S[target_r, rows] > L.length[target_r] - _LANE_VEHICLE_LENGTH / 2
        own_front, own_rear = self._front_rear(rows, lane_r)
        policy = rows[self.lane_change[rows]]
        firing = policy[(lane[policy] == target[policy]) & (p["LANE_CHANGE_DELAY"][policy] < self.timer[policy])
                        & ~ends[policy]]
        me, q = self._side_lanes(firing)
        c, e, f = rows, rows, own_front
        if len(me):
            at = np.searchsorted(rows, me)
            new_preceding, new_following = self._front_rear(me, q)
            old_preceding, old_following = own_front[at], own_rear[at]
            c = np.concatenate([rows, me, me, me, me, me, me])
            e = np.concatenate([rows, new_following, new_following, me, me, old_following, old_following])
            f = np.concatenate([own_front, new_preceding, me, new_preceding, old_preceding, me, old_preceding])
        accelerations = self._accelerations(c, e, f)
        acc = accelerations[:len(rows)]
        decided = {}
        if len(me):
            (new_following_a, new_following_pred_a, self_pred_a, self_a, old_following_a,
             old_following_pred_a) = accelerations[len(rows):].reshape(6, len(me))
            safe = ~(new_following_pred_a < -p["LANE_CHANGE_MAX_BRAKING_IMPOSED"][me])
            jerk = self_pred_a - self_a + p["POLITENESS"][me] * (
                new_following_pred_a - new_following_a + old_following_pred_a - old_following_a)
            ok = safe & ~(jerk < p["LANE_CHANGE_MIN_ACC_GAIN"][me])
            decided = {i: lane_id for i, lane_id, yes in zip(me.tolist(), q.tolist(), ok.tolist()) if yes}  # last wins
        fires = np.zeros(self.n, dtype=bool)
        fires[firing] = True
        special = ends[rows] | (self.lane_change[rows] & ((lane_r != target_r) | fires[rows]))
        for i in rows[special].tolist():  # the road's order
            if ends[i]:  # its follow_road, then (its target now on the next road) its policy
                target[i] = L.id_of[L.network.next_lane(L.index[target[i]], route=None,
                                                        position=np.array([self.x[i], self.y[i]]))]
                if not self.lane_change[i]:
                    continue
                if lane[i] == target[i] and p["LANE_CHANGE_DELAY"][i] < self.timer[i]:  # a dead end: MOBIL now
                    raise _Fallback("a vehicle at a dead end decides a lane change")
            if fires[i]:
                self.timer[i] = 0
                if i in decided:
                    target[i] = decided[i]
            elif lane[i] != target[i]:
                self._abort(i)
        steer = self._steering(rows)
        changing = lane[rows] != target[rows]
        if changing.any():  # IDMVehicle.act: the stricter of the current and the target lane's IDM
            r = rows[changing]
            acc[changing] = np.minimum(acc[changing],
                                       self._accelerations(r, r, self._front_rear(r, target[r])[0]))
        acc = np.minimum(np.maximum(acc, -p["ACC_MAX"][rows]), p["ACC_MAX"][rows])
        self.steer[rows], self.acc[rows] = steer, acc

    def _steering(self, rows: np.ndarray) -> np.ndarray:
        """ControlledVehicle.steering_control toward each vehicle's target lane (IDMVehicle.act clips it again to the
        same bound, which changes nothing)."""
        L, p = self.lanes, self.p
        q = self.target[rows]
        r = self.R[q, rows]
        speed = self.v[rows]
        speed_nz = _not_zero(speed)
        lateral_speed_command = -p["KP_LATERAL"][rows] * r
        heading_command = np.arcsin(np.minimum(np.maximum(lateral_speed_command / speed_nz, -1), 1))
        lane_future_heading = L.heading_at(q, self.S[q, rows] + speed * p["TAU_PURSUIT"][rows])
        heading_ref = lane_future_heading + np.minimum(np.maximum(heading_command, -np.pi / 4), np.pi / 4)
        heading_rate_command = p["KP_HEADING"][rows] * _wrap(heading_ref - self.h[rows])
        slip_angle = np.arcsin(np.minimum(np.maximum(
            p["LENGTH"][rows] / 2 / speed_nz * heading_rate_command, -1), 1))
        steering_angle = np.arctan(2 * np.tan(slip_angle))
        limit = p["MAX_STEERING_ANGLE"][rows]
        return np.minimum(np.maximum(steering_angle, -limit), limit)

    def step(self, dt: float) -> None:
        """Road.step: every vehicle's TrafficVehicle / ExpertVehicle step (Vehicle.step, the timer, the no-reversing
        floor, the closest-lane update), then the collisions of every pair in highway-env's order."""
        p = self.p
        steer, acc = self.steer, self.acc  # Vehicle.clip_actions (each rule only where some vehicle needs it)
        if self.crashed.any():
            steer, acc = np.where(self.crashed, 0.0, steer), np.where(self.crashed, -1.0 * self.v, acc)
        over, under = self.v > p["MAX_SPEED"], self.v < p["MIN_SPEED"]
        if over.any():
            acc = np.where(over, np.minimum(acc, 1.0 * (p["MAX_SPEED"] - self.v)), acc)
        if under.any():
            acc = np.where(~over & under, np.maximum(acc, 1.0 * (p["MIN_SPEED"] - self.v)), acc)
        self.applied = (steer.copy(), acc.copy())  # not views of the commands the next act overwrites
        self.timer = self.timer + dt  # IDMVehicle.step
        beta = np.arctan(1 / 2 * np.tan(steer))
        self.x = self.x + self.v * np.cos(self.h + beta) * dt
        self.y = self.y + self.v * np.sin(self.h + beta) * dt
        if self.has_impact.any():
            hit = self.has_impact
            self.x[hit] += self.impact[hit, 0]
            self.y[hit] += self.impact[hit, 1]
            self.crashed |= hit
            self.has_impact[:] = False
        self.h = self.h + self.v * np.sin(beta) / (p["LENGTH"] / 2) * dt
        self.v = self.v + acc * dt
        self._directions()
        self._closest_lanes()
        self.floored = self.v < 0.0
        self.v = np.where(self.floored, 0.0, self.v)  # the no-reversing floor of TrafficVehicle / ExpertVehicle
        self._collisions(dt)

    def _closest_lanes(self) -> None:
        """Vehicle.on_state_update: RoadNetwork.get_closest_lane_index (distance_with_heading, first argmin)."""
        L = self.lanes
        s, r = self._fresh = self._local()
        if L.heading_col is not None:  # straight lanes: the heading does not depend on s
            heading = L.heading_col
        else:
            heading = L.heading_at(np.broadcast_to(np.arange(len(L.lanes))[:, None], s.shape), s)
        angle = np.abs(_wrap(self.h[None, :] - heading))
        d = np.abs(r) + np.maximum(s - L.length_col, 0) + np.maximum(0 - s, 0) + 1.0 * angle
        self.lane = d.argmin(axis=0)

    def _collisions(self, dt: float) -> None:
        """RoadObject.handle_collisions for every pair i < j in highway-env's order, the exact test only on pairs a
        vectorised copy of its spherical pre-check and a copy of its separating-axis test (both loosened by _SLACK;
        the latter on Python floats for the few pairs a sub-step usually has) cannot rule out."""
        n, p = self.n, self.p
        if n < 2:
            return
        dx = self.x[None, :] - self.x[:, None]
        dy = self.y[None, :] - self.y[:, None]
        dist = np.sqrt(dx * dx + dy * dy)
        reach = self._half_diagonals + self.v[:, None] * dt
        maybe = ~(dist > reach + _SLACK) & self._pairs
        if not maybe.any():
            return
        ii, jj = maybe.nonzero()  # row-major: highway-env's order
        if len(ii) <= _FEW_PAIRS:
            pairs = [(i, j) for i, j, apart in zip(ii.tolist(), jj.tolist(), self._separated_few(ii, jj, dt))
                     if not apart]
        else:
            keep = ~self._separated(ii, jj, dt)
            pairs = zip(ii[keep].tolist(), jj[keep].tolist())
        for i, j in pairs:  # row-major: highway-env's order
            a = _Body(self.x[i], self.y[i], self.h[i], self.v[i], p["LENGTH"][i], p["WIDTH"][i], p["diagonal"][i])
            b = _Body(self.x[j], self.y[j], self.h[j], self.v[j], p["LENGTH"][j], p["WIDTH"][j], p["diagonal"][j])
            intersecting, will_intersect, transition = a._is_colliding(b, dt)
            self.contacts["intersecting"] += bool(intersecting)
            self.contacts["will_intersect"] += bool(will_intersect)
            self.contacts["obstacle"] += bool(will_intersect and not self.is_vehicle[j])
            if will_intersect:
                if self.is_vehicle[j]:
                    self.impact[i], self.impact[j] = transition / 2, -transition / 2
                    self.has_impact[i] = self.has_impact[j] = True
                else:  # an obstacle: the vehicle takes the whole transition
                    self.impact[i], self.has_impact[i] = transition, True
            if intersecting:
                self.crashed[i] = self.crashed[j] = True

    def _separated_few(self, ii: np.ndarray, jj: np.ndarray, dt: float) -> list[bool]:
        """:meth:`_separated` pair by pair on Python floats (the same operations in the same order, so the same
        answers), cheaper than array calls for the one to a few pairs a sub-step usually has."""
        x, y, c, s, v = (a.tolist() for a in (self.x, self.y, self.cos_h, self.sin_h, self.v))
        half_l, half_w = self._half_extents
        out = []
        for i, j in zip(ii.tolist(), jj.tolist()):
            ci, si, cj, sj = c[i], s[i], c[j], s[j]
            li, wi, lj, wj = half_l[i], half_w[i], half_l[j], half_w[j]
            cd, sd = abs(ci * cj + si * sj), abs(ci * sj - si * cj)
            dx, dy = x[j] - x[i], y[j] - y[i]
            vx, vy = (v[i] * ci - v[j] * cj) * dt, (v[i] * si - v[j] * sj) * dt
            apart = False
            for ax, ay, ra, rb in ((ci, si, li, lj * cd + wj * sd), (-si, ci, wi, lj * sd + wj * cd),
                                   (cj, sj, li * cd + wi * sd, lj), (-sj, cj, li * sd + wi * cd, wj)):
                cb, vp = dx * ax + dy * ay, vx * ax + vy * ay
                min_a, max_a, min_b, max_b = -ra + min(vp, 0.0), ra + max(vp, 0.0), cb - rb, cb + rb
                if (min_b - max_a if min_a < min_b else min_a - max_b) > _SLACK:
                    apart = True
                    break
            out.append(apart)
        return out

    def _separated(self, i: np.ndarray, j: np.ndarray, dt: float) -> np.ndarray:
        """Whether highway-env's are_polygons_intersecting surely returns (False, False) for each pair (i, j): on some
        edge normal of either box (u_i, w_i, u_j, w_j: the boxes' axes) the gap between the two projections is
        above _SLACK even with i's swept by the relative displacement. Its separating-axis test, in coordinates
        relative to i's centre; the rounding differs from highway-env's by ~1e-12 m."""
        p, ci, si, cj, sj = self.p, self.cos_h[i], self.sin_h[i], self.cos_h[j], self.sin_h[j]
        li, wi, lj, wj = p["LENGTH"][i] / 2, p["WIDTH"][i] / 2, p["LENGTH"][j] / 2, p["WIDTH"][j] / 2
        cd, sd = np.abs(ci * cj + si * sj), np.abs(ci * sj - si * cj)  # |cos|, |sin| of the heading difference
        ra = np.stack([li, wi, li * cd + wi * sd, li * sd + wi * cd], -1)  # (P, 4 axes): i's half extents
        rb = np.stack([lj * cd + wj * sd, lj * sd + wj * cd, lj, wj], -1)
        ax, ay = np.stack([ci, -si, cj, -sj], -1), np.stack([si, ci, sj, cj], -1)
        dx, dy = (self.x[j] - self.x[i])[:, None], (self.y[j] - self.y[i])[:, None]
        cb = dx * ax + dy * ay
        vx, vy = ((self.v[i] * ci - self.v[j] * cj) * dt)[:, None], ((self.v[i] * si - self.v[j] * sj) * dt)[:, None]
        vp = vx * ax + vy * ay
        min_a, max_a = -ra + np.minimum(vp, 0), ra + np.maximum(vp, 0)
        min_b, max_b = cb - rb, cb + rb
        distance = np.where(min_a < min_b, min_b - max_a, min_a - max_b)
        return (distance > _SLACK).any(axis=1)


def vector_forecast(world, ego, target_speed: float, enable_lane_change: bool,
                    intent: ExpertIntent | None = None) -> tuple[Forecast, ExpertIntent] | None:
    """:func:`~editwm_env.forecast.rollout.run_forecast`'s unpruned look-ahead (the expert driving the ego for 4 s,
    every other vehicle highway-env's IDM + MOBIL) on arrays; None where :func:`supports` says no or the rollout
    hands back (the caller then rolls the accelerated road). ``world`` is not modified."""
    done = _rollout(world, ego, target_speed, enable_lane_change, intent)
    return None if done is None else done[:2]


def _rollout(world, ego, target_speed: float, enable_lane_change: bool, intent: ExpertIntent | None):
    """:func:`vector_forecast` and the final :class:`_Traffic` (its crash flags and contact counts, for tests)."""
    if not supports(world, ego):
        return None
    road = world.road
    vehicles = list(road.vehicles)
    e = next(i for i, v in enumerate(vehicles) if v is ego)
    expert = make_expert(ego, road, target_speed, enable_lane_change, intent, route=None)  # not added to the road
    if type(expert) is not ExpertVehicle:  # pragma: no cover - make_expert's contract
        return None
    vehicles[e] = expert
    lanes = _Lanes(road)
    sim = _Traffic(vehicles, road.objects, lanes)
    others = np.array([k for k in range(sim.n) if k != e], dtype=np.int64)  # road_users' order: vehicles, objects
    T, M = DENSE_STEPS, len(others)
    xy, heading, speed = np.empty((T, M, 2)), np.empty((T, M)), np.empty((T, M))
    states = np.empty((T, 4))

    def record(t: int) -> None:
        xy[t, :, 0], xy[t, :, 1] = sim.x[others], sim.y[others]
        heading[t], speed[t] = sim.h[others], sim.v[others]
        states[t] = (sim.x[e], sim.y[e], sim.h[e], sim.v[e])

    record(0)
    crashed_at = None
    next_intent = ExpertIntent()
    try:
        for t in range(1, DENSE_STEPS):
            sim.act()
            sim.step(SIM_DT)
            record(t)
            if crashed_at is None and sim.crashed[e]:
                crashed_at = t
            if t == int(round(PLAN_DT / SIM_DT)):
                next_intent = ExpertIntent(tuple(lanes.index[sim.target[e]]), float(sim.timer[e]), yielding=False)
    except _Fallback:
        return None
    stop_plan_at_crash(states, crashed_at)
    b = boxes_from_road(road, exclude=ego)
    return Forecast(xy, heading, speed, b.length, b.width, b.kind, states, None), next_intent, sim
