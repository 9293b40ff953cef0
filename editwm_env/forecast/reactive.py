"""``forecast: "reactive"`` -- one future per plan in which the other vehicles react to the ego driving that plan.

Vectorised over plans R and vehicles in numpy, starting from the shared expert future (the world rolled 4 s with
the expert driving the ego, :class:`~editwm_env.forecast.forecasters.ExpertForecaster`):

1. **The ego of every plan** is simulated with the metrics' tracker (``densify_plan`` + ``rollout``, the same
   bicycle the env's ``_simulate`` drives): ``(R, 41, 4)``.
2. **Lanes.** Every object's lane at every state is highway-env's ``get_closest_lane_index(position, heading)``
   written for arrays (:class:`~editwm_env.core.roadmap.RoadMap`); lane changes are read off the shared future.
3. **MOBIL sees the ego.** highway-env's MOBIL refuses a lane change that makes the ego the new follower in the
   target lane (the ego is a plain ``Vehicle`` without a desired speed, so the braking MOBIL predicts for it is
   unbounded), and the scenes' ``TrafficVehicle`` aborts one under way for the same reason. Where the ego of plan r
   is the nearest follower in the target lane when the change starts (or, for a ``TrafficVehicle``, before it
   crosses into the lane), the vehicle stays in (returns to) its lane in future r. A change that follows a try the
   vehicle aborted while still off its lane's centreline towards the target lane (more than :data:`SETTLED`) counts
   from where that try left the lane: MOBIL decided there, and a plan that vetoes it keeps the whole excursion off.
4. **IDM car-following re-integrated** for the IDM vehicles within :data:`REACT_RADIUS` of the ego: at every
   0.1 s the leader is the nearest road user ahead on the vehicle's lane (and on its target lane during a lane
   change; highway-env takes the smaller acceleration) among the others and *the ego of plan r*, and the
   acceleration changes by ``IDM(plan r's scene) - IDM(shared scene with the expert ego)`` with
   highway-env's IDM (``IDMVehicle``: ``COMFORT_ACC_MAX``/``MIN``, ``DISTANCE_WANTED``, ``TIME_WANTED``, ``DELTA``,
   ``ACC_MAX``, each vehicle's ``target_speed`` under its lane's speed limit). Chains follow: a vehicle whose
   leader slowed in future r slows too.

A vehicle whose IDM inputs never differ from the shared scene's keeps the shared future exactly (bit for bit), so
vehicles far from the ego, static obstacles, scripted vehicles (their events drive them) and pruned ghosts are the
shared future's. What is not modelled: lane changes the plan would newly trigger (e.g. overtaking a slow ego) and
a plan's ego crashing (it keeps its plan). ``benchmarks.forecast_fidelity`` measures it against ``exact``.
"""

from __future__ import annotations

import numpy as np
from highway_env.road.road import Road

from editwm_env.core.frames import wrap_angle
from editwm_env.core.roadmap import RoadMap
from editwm_env.core.scene import ego_state_of, road_users
from editwm_env.core.tracker import DENSE_STEPS, SIM_DT, TrackerConfig, densify_plan, rollout
from editwm_env.forecast.base import ExpertPlan, Forecast, Forecaster
from editwm_env.forecast.exact import accel_in_force

__all__ = ["ReactiveForecaster", "TrafficParams", "react", "track_plans", "REACT_RADIUS", "CANDIDATE_REACH",
           "ON_LANE_MARGIN", "SETTLED", "TRY_OUT"]

REACT_RADIUS = 200.0
"""[m] IDM vehicles this close to the ego now are re-integrated (farther ones keep the shared future)."""
CANDIDATE_REACH = 150.0
"""[m] a road user is a possible leader of a vehicle if it is ever on one of the vehicle's lanes this far ahead."""
SETTLED = 0.1
TRY_OUT = 0.3
"""[m] a vehicle this far from its lane's centreline (having left it from at most :data:`SETTLED`) has started a
lane change, completed in the horizon or not."""
"""[m] a vehicle at most this far from its lane's centreline towards the next lane has not left it (an aborted try at
a lane change that ends farther out is still under way when the next try starts)."""
ON_LANE_MARGIN = 1.0
"""[m] highway-env's neighbour search counts a road user on a lane within width / 2 + this of its centreline."""
_NOT_ZERO = 1e-2  # highway_env.utils.not_zero's eps


class TrafficParams:
    """Per road user (M, in forecast order) what the re-integration needs, read from the highway-env objects.

    Fields, each ``(M,)``: ``idm`` bool (an IDM driver to re-integrate: ``IDMVehicle``, not crashed, not scripted),
    ``abort`` bool (aborts a lane change when the ego becomes its new follower: the scenes' ``TrafficVehicle``),
    ``target_speed`` [m/s], ``acc_max``, ``comfort_max``, ``comfort_min`` [m/s^2], ``distance_wanted`` [m],
    ``time_wanted`` [s], ``delta`` [], ``min_gain`` [m/s^2] MOBIL's ``LANE_CHANGE_MIN_ACC_GAIN``, ``lc_delay`` [s]
    its ``LANE_CHANGE_DELAY``; ``tau_back`` [s] how fast an aborted lane change returns to its lane. For lane changes
    a plan triggers (MOBIL firing every ``LANE_CHANGE_DELAY``): ``mobil`` bool (an IDM driver that changes lanes
    by MOBIL's incentive: ``enable_lane_change``, no route lane, ``POLITENESS`` 0), ``timer`` [s] its lane-change
    timer now, ``max_braking`` [m/s^2] ``LANE_CHANGE_MAX_BRAKING_IMPOSED``, and the steering of
    ``ControlledVehicle``: ``kp_lateral``, ``kp_heading`` [1/s], ``max_steering`` [rad].
    """

    FIELDS = ("idm", "abort", "target_speed", "acc_max", "comfort_max", "comfort_min", "distance_wanted",
              "time_wanted", "delta", "min_gain", "lc_delay", "tau_back", "mobil", "timer", "max_braking",
              "kp_lateral", "kp_heading", "max_steering")

    def __init__(self, **arrays: np.ndarray):
        if set(arrays) != set(self.FIELDS):
            raise ValueError(f"TrafficParams needs exactly {self.FIELDS}, got {sorted(arrays)}")
        shapes = {np.shape(a) for a in arrays.values()}
        if len(shapes) != 1 or len(next(iter(shapes))) != 1:
            raise ValueError(f"TrafficParams fields must all be (M,), got shapes {sorted(shapes)}")
        for k, v in arrays.items():
            setattr(self, k, np.asarray(v, dtype=bool if k in ("idm", "abort", "mobil") else np.float64))

    @staticmethod
    def from_road(road, ego) -> "TrafficParams":
        from highway_env.vehicle.behavior import IDMVehicle

        from editwm_env.scenarios.world import TrafficVehicle

        users = road_users(road, exclude=ego)
        get = lambda name, default=0.0: np.array([float(getattr(u, name, default) or 0.0) for u in users])  # noqa
        idm = np.array([isinstance(u, IDMVehicle) and not u.crashed and getattr(u, "script", None) is None
                        for u in users], dtype=bool)
        free = np.array([bool(getattr(u, "enable_lane_change", False)) and not (u.route and u.route[0][2] is not None)
                         if isinstance(u, IDMVehicle) else False for u in users], dtype=bool)
        return TrafficParams(
            idm=idm, mobil=idm & free & (get("POLITENESS") == 0.0), timer=get("timer"),
            max_braking=get("LANE_CHANGE_MAX_BRAKING_IMPOSED", 2.0), kp_lateral=get("KP_LATERAL"),
            kp_heading=get("KP_HEADING"), max_steering=get("MAX_STEERING_ANGLE"),
            abort=np.array([isinstance(u, TrafficVehicle) for u in users], dtype=bool),
            target_speed=get("target_speed"), acc_max=get("ACC_MAX"), comfort_max=get("COMFORT_ACC_MAX"),
            comfort_min=get("COMFORT_ACC_MIN", -5.0), distance_wanted=get("DISTANCE_WANTED"),
            time_wanted=get("TIME_WANTED"), delta=get("DELTA", 4.0), min_gain=get("LANE_CHANGE_MIN_ACC_GAIN", 0.2),
            lc_delay=get("LANE_CHANGE_DELAY", 1.0),
            tau_back=get("TAU_LATERAL", 0.6) + get("TAU_HEADING", 0.2),
        )


class _Lanes:
    """The shared scene in lane coordinates: every object and ego position in every lane (L lanes)."""

    def __init__(self, roadmap: RoadMap, speed_limits: np.ndarray):
        self.map = roadmap
        self.half = np.array([g.width / 2 for g in roadmap.lanes]) + ON_LANE_MARGIN  # (L,)
        self.length = np.array([g.length for g in roadmap.lanes])
        self.limit = speed_limits  # (L,) [m/s], inf where the lane has none
        segments = {g.index[:2]: None for g in roadmap.lanes}
        ids = {seg: i for i, seg in enumerate(segments)}
        self.segment = np.array([ids[g.index[:2]] for g in roadmap.lanes])  # (L,) road segment (from, to) id
        self.width = np.array([g.width for g in roadmap.lanes])
        # RoadNetwork.side_lanes in its order: the lane id - 1, then id + 1 of the same segment (-1: none)
        at = {tuple(g.index): i for i, g in enumerate(roadmap.lanes)}
        self.sides = np.array([[at.get((a, b, j + d), -1) for d in (-1, 1)] for a, b, j in at], dtype=np.int64)  # (L, 2)
        self.side = np.zeros((len(at),) * 2, bool)  # (L, L): side[l, l2] l2 is a side lane of l
        for l, pair in enumerate(self.sides):
            self.side[l, pair[pair >= 0]] = True

    def closest(self, xy: np.ndarray, heading: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """highway-env's ``get_closest_lane_index`` for ``xy (..., 2)``, ``heading (...)``: lane ``(...)`` int, and
        ``s``, ``r``, lane heading, each ``(L, ...)`` for every lane."""
        s, r = self.map.local_all(xy)
        lh = np.stack([g.heading_at(s[i]) for i, g in enumerate(self.map.lanes)])
        length = self.length.reshape((-1,) + (1,) * (s.ndim - 1))
        dist = np.abs(r) + np.maximum(s - length, 0) + np.maximum(-s, 0) + np.abs(wrap_angle(heading[None] - lh))
        return dist.argmin(axis=0), s, r, lh


def _not_zero(x: np.ndarray) -> np.ndarray:
    return np.where(np.abs(x) > _NOT_ZERO, x, np.where(x >= 0, _NOT_ZERO, -_NOT_ZERO))


def _idm(p: TrafficParams, u: np.ndarray, v: np.ndarray, v0: np.ndarray, gap: np.ndarray, v_front: np.ndarray,
         has_front: np.ndarray) -> np.ndarray:
    """highway-env's ``IDMVehicle.acceleration`` for vehicles ``u (U,)`` (broadcast with the rest, (..., U)):
    own speed ``v``, desired speed ``v0`` [m/s], centre gap along the lane to the front ``gap`` [m], the front's
    speed along the vehicle's direction ``v_front`` [m/s] (used where ``has_front``)."""
    ca, cmin = p.comfort_max[u], p.comfort_min[u]
    acc = ca * (1 - np.power(np.maximum(v, 0) / np.abs(_not_zero(v0)), p.delta[u]))
    d_star = p.distance_wanted[u] + v * p.time_wanted[u] + v * (v - v_front) / (2 * np.sqrt(-ca * cmin))
    return acc - np.where(has_front, ca * np.power(d_star / _not_zero(gap), 2), 0.0)


def _firing(timer: np.ndarray, delay: np.ndarray, mob: np.ndarray, T: int) -> np.ndarray:
    """``(T, U)`` bool: the states at which each MOBIL driver's lane-change policy runs while it keeps its lane
    (IDMVehicle.change_lane_policy: ``do_every(LANE_CHANGE_DELAY, timer)``, the timer reset there and advanced by
    every sub-step's ``step``), from its ``timer`` now."""
    fire = np.zeros((T, timer.size), bool)
    timer = timer.copy()
    for t in range(T - 1):
        fire[t] = mob & (delay < timer)
        timer = np.where(fire[t], 0.0, timer) + SIM_DT
    return fire


def _steer_to(p: TrafficParams, u: np.ndarray, r: np.ndarray, h: np.ndarray, v: np.ndarray, length: np.ndarray,
              n: int) -> tuple[np.ndarray, np.ndarray]:
    """A lane change of vehicles ``u (P,)`` on a straight lane: ControlledVehicle.steering_control toward the
    target lane's centreline and the kinematic bicycle of Vehicle.step, from lateral position ``r`` [m] and heading
    ``h`` [rad] relative to the target lane, at constant speed ``v``, for ``n`` sub-steps. Returns ``(P, n + 1)``
    lateral positions and relative headings (column 0 the start), and ``(P, n)`` how much less than ``v dt`` each
    sub-step moves along the lane [m]."""
    rs, hs, short = [r], [h], []
    half = length / 2
    for _ in range(n):
        heading_command = np.arcsin(np.clip(-p.kp_lateral[u] * r / _not_zero(v), -1, 1))
        heading_rate = p.kp_heading[u] * wrap_angle(np.clip(heading_command, -np.pi / 4, np.pi / 4) - h)
        slip = np.arcsin(np.clip(half / _not_zero(v) * heading_rate, -1, 1))
        steering = np.clip(np.arctan(2 * np.tan(slip)), -p.max_steering[u], p.max_steering[u])
        beta = np.arctan(0.5 * np.tan(steering))
        short.append(v * (np.cos(h + beta) - 1) * SIM_DT)
        r = r + v * np.sin(h + beta) * SIM_DT
        h = h + v * np.sin(beta) / half * SIM_DT
        rs.append(r)
        hs.append(h)
    return np.stack(rs, axis=1), np.stack(hs, axis=1), np.stack(short, axis=1).reshape(len(u), n)


def _motion_start(offset: np.ndarray, t: int) -> int:
    """The last state at or before ``t`` from which ``offset`` (a vehicle's lateral position towards its next lane,
    per state) grew by more than 5 mm per state all the way to ``t``."""
    while t > 0 and offset[t] - offset[t - 1] > 0.005:
        t -= 1
    return t


def _try_without_crossing(lu: np.ndarray, rl: np.ndarray, lanes: _Lanes):
    """A lane change that a vehicle starts in the shared future but never completes in it (aborted, or still under
    way at the horizon), from its lane per state ``lu (T,)`` and lateral positions on every lane ``rl (L, T)``: the
    first time it is more than :data:`TRY_OUT` off its lane's centreline, having left it from at most
    :data:`SETTLED`. Returns ``(l1, l2, start, end)`` (the lane, the side lane it steered to, the state the motion
    started at and the state it stopped moving out) or None."""
    T = lu.size
    r = rl[lu, np.arange(T)]  # on its own lane
    out = np.flatnonzero(np.abs(r) > TRY_OUT)
    if out.size == 0:
        return None
    te = int(out[0])
    toward = np.sign(r[te])
    offset = r * toward
    start = _motion_start(offset, te)
    l1 = lu[start]
    if offset[start] > SETTLED or lu[te] != l1:  # already off the centreline when the horizon starts: undecidable
        return None
    sides = [l2 for l2 in lanes.sides[l1] if l2 >= 0 and np.sign(rl[l1, start] - rl[l2, start]) == toward]
    if not sides:
        return None
    end = te
    while end + 1 < T and offset[end + 1] - offset[end] > 0.005:
        end += 1
    return l1, sides[0], start, end + 1


def _lane_changes(lane, S, Rl, Se, Re, U, params: TrafficParams, lanes: _Lanes):
    """The first lane change of each vehicle ``U`` in the shared future and the plans whose ego vetoes it.

    Returns ``tgt (T, U)`` the lane each vehicle steers to in the shared future (its next lane from the start of
    the change to the crossing), the changes ``[(k, l1, l2, first, td, crosses)]`` (td: the state the motion that
    crosses started at; first: the state MOBIL first decided at, earlier than td where an aborted try preceded it;
    ``crosses`` False for a try that never reaches l2 in the horizon, :func:`_try_without_crossing`), and the
    safety vetoes ``[(k, l1, ta (R,) first vetoed state, -1 for none)]``.
    """
    T, M = lane.shape
    tgt = lane[:, U].copy()
    vetoes, events = [], []
    for k, u in enumerate(U):
        lu = lane[:, u]
        change = np.flatnonzero((lu[1:] != lu[:-1]) & (lanes.segment[lu[1:]] == lanes.segment[lu[:-1]])) + 1
        if change.size == 0:
            found = _try_without_crossing(lu, Rl[:, :, u], lanes)
            if found is None:
                continue
            l1, l2, td, tc = found
            tgt[td:tc, k] = l2
            events.append((k, l1, l2, td, td, False))
            first = td
        else:
            tc = int(change[0])
            l1, l2 = lu[tc - 1], lu[tc]
            toward = np.sign(Rl[l1, tc, u] - Rl[l1, tc - 1, u])
            td = _motion_start(Rl[l1, :tc, u] * toward, tc - 1)  # the last state before the motion towards l2
            tgt[td:tc, k] = l2
            # an earlier try that was aborted (the vehicle had not settled back on l1 when this one started): MOBIL's
            # first decision is where that try left the lane, and a plan that vetoes it keeps the vehicle on l1
            # from there on (without this, every plan kept the aborted excursion of the expert's future)
            first = td
            offset = Rl[l1, :td + 1, u] * toward  # from l1's centreline, positive towards l2
            if offset[td] > SETTLED and (offset <= SETTLED).any():
                first = _motion_start(offset, int(np.flatnonzero(offset <= SETTLED)[-1]))
            events.append((k, l1, l2, first, td, True))
        window = np.arange(first, tc if params.abort[u] else first + 1)  # MOBIL decides once; TrafficVehicle re-checks
        s_u = S[l2, window, u]  # (W,)
        behind = (np.abs(Re[l2][:, window]) <= lanes.half[l2]) & (Se[l2][:, window] < s_u)  # (R, W)
        on2 = (np.abs(Rl[l2, window]) <= lanes.half[l2]) & (np.arange(M) != u)  # (W, M)
        between = on2[None] & (S[l2, window][None] > Se[l2][:, window, None]) & (S[l2, window][None] < s_u[:, None])
        veto = behind & ~between.any(axis=-1)  # (R, W): plan r's ego is the new follower in l2
        if veto.any():
            vetoes.append((k, l1, np.where(veto.any(axis=1), window[veto.argmax(axis=1)], -1)))
    return tgt, events, vetoes


def _candidates(lane, tgt, S, Rl, U, lanes: _Lanes, mob: np.ndarray):
    """Possible leaders of each vehicle: road users ever on one of its lanes, from 1 m behind it to
    :data:`CANDIDATE_REACH` ahead. A vehicle that a plan may make change lanes (``mob (U,)``) also looks at its
    side lanes and is counted on them as a possible leader of the others. Returns ``cand (U, C)`` object indices
    (padded with the vehicle itself), ``pad (U, C)``, ``used (U, L)`` (the lanes each vehicle is on or steers to)
    and ``side (U, C)``: the candidate is one only through a side lane (it matters where a plan makes a lane
    change)."""
    T = lane.shape[0]
    nU = U.size
    used = np.zeros((nU, len(lanes.half)), bool)
    used[np.repeat(np.arange(nU), T), lane[:, U].T.ravel()] = True
    used[np.repeat(np.arange(nU), T), tgt.T.ravel()] = True
    on_any = np.abs(Rl) <= lanes.half[:, None, None] + 0.5  # (L, T, M)
    gap = S[:, :, None, :] - S[:, :, U, None]  # (L, T, U, M) along each lane, from u
    near = (gap >= -1.0) & (gap <= CANDIDATE_REACH)
    mask = (on_any[:, :, None, :] & near & used.T[:, None, :, None]).any(axis=(0, 1))  # (U, M)
    full = mask
    if mob.any():
        looks = used.copy()
        looks[mob] |= (used[mob].astype(np.int64) @ lanes.side.astype(np.int64)) > 0
        counted = on_any.copy()
        counted[:, :, U[mob]] |= lanes.side[lane[:, U[mob]]].transpose(2, 0, 1)
        full = (counted[:, :, None, :] & near & looks.T[:, None, :, None]).any(axis=(0, 1))
    full[np.arange(nU), U] = False
    cand = np.tile(U[:, None], (1, max(1, int(full.sum(axis=1).max()))))
    side = np.zeros(cand.shape, bool)
    for k in range(nU):
        c = np.flatnonzero(full[k])
        cand[k, :c.size] = c
        side[k, :c.size] = ~mask[k, c]
    return cand, cand == U[:, None], used, side


def _ego_ahead(Se, Re, S, U, used, lanes: _Lanes) -> np.ndarray:
    """``(R, U)`` bool: the ego (``Se``/``Re (L, R, T)``) is ever on one of vehicle k's lanes, ahead within reach."""
    out = np.zeros((Se.shape[1], U.size), bool)
    for l in np.flatnonzero(used.any(axis=0)):
        g = Se[l][:, :, None] - S[l][None, :, U]  # (R, T, U)
        m = (np.abs(Re[l]) <= lanes.half[l])[:, :, None] & (g >= -1.0) & (g <= CANDIDATE_REACH)
        out |= m.any(axis=1) & used[:, l][None]
    return out


def _mobil_roles(fire, lane, S, Rl, Se, Re, Sx, Rx, U, lanes: _Lanes) -> np.ndarray:
    """``(R, U)`` bool: at one of vehicle k's MOBIL firings (``fire (T, U)``), plan r's ego is one of the road users
    MOBIL weighs -- the nearest ahead on the vehicle's lane, the nearest ahead or behind on one of its side lanes
    (the others at their shared positions; ahead within :data:`CANDIDATE_REACH`) -- or the expert is, which can make
    every plan's decision differ from the shared one."""
    R, M = Se.shape[1], S.shape[2]
    t_e, k_e = np.nonzero(fire)
    hits = np.zeros((U.size, R), np.int64)
    if t_e.size == 0:
        return hits.T > 0
    u_e = U[k_e]
    l1 = lane[t_e, u_e]
    for l, side in ((l1, False), (lanes.sides[l1, 0], True), (lanes.sides[l1, 1], True)):
        ok = l >= 0
        l = np.where(ok, l, l1)
        s_u = S[l, t_e, u_e]  # (E,)
        gap = S[l, t_e] - s_u[:, None]  # (E, M)
        on = (np.abs(Rl[l, t_e]) <= lanes.half[l][:, None]) & (np.arange(M)[None] != u_e[:, None])
        front = np.minimum(np.where(on & (gap >= 0), gap, np.inf).min(axis=1, initial=np.inf), CANDIDATE_REACH)
        rear = np.where(on & (gap < 0), -gap, np.inf).min(axis=1, initial=np.inf)
        for se, re, expert in ((Se[l, :, t_e], Re[l, :, t_e], False), (Sx[l, t_e][:, None], Rx[l, t_e][:, None], True)):
            g = se - s_u[:, None]  # (E, R) or (E, 1)
            on_e = (np.abs(re) <= lanes.half[l][:, None]) & ok[:, None]
            role = on_e & (g >= -1.0) & (g <= front[:, None])
            if side:
                role |= on_e & (g < 0) & (-g <= rear[:, None])
            np.add.at(hits, k_e, np.broadcast_to(role, (t_e.size, R)).astype(np.int64))
    return hits.T > 0


def react(shared: Forecast, ego_states: np.ndarray, params: TrafficParams, lanes: _Lanes,
          radius: float = REACT_RADIUS) -> Forecast:
    """The per-plan futures: ``shared`` (the expert's, one future) with the IDM vehicles re-integrated against
    the ego of every plan, ``ego_states (R, 41, 4)`` world (x, y, heading, speed). Returns R futures."""
    if shared.per_plan:
        raise ValueError("react() starts from the shared expert future; got a per-plan forecast")
    ego_states = np.asarray(ego_states, dtype=np.float64)
    T, M = DENSE_STEPS, shared.num_objects
    if ego_states.ndim != 3 or ego_states.shape[1:] != (T, 4):
        raise ValueError(f"ego_states must be (R, {T}, 4), got {ego_states.shape}")
    if np.shape(params.idm) != (M,):
        raise ValueError(f"params describe {np.shape(params.idm)[0]} road users, the forecast {M}")
    R = ego_states.shape[0]
    xy, hd, sp = shared.xy, shared.heading, shared.speed
    out_xy, out_h, out_v = (np.repeat(a[None], R, axis=0) for a in (xy, hd, sp))
    result = lambda: Forecast(out_xy, out_h, out_v, shared.length, shared.width, shared.kind,  # noqa: E731
                              shared.expert_states, shared.pruned)
    pruned = np.zeros(M, bool) if shared.pruned is None else shared.pruned
    near = (np.hypot(*(xy[0] - ego_states[0, 0, :2]).T) <= radius) if M else np.zeros(0, bool)
    U = np.flatnonzero(params.idm & (shared.kind == 0) & ~pruned & near)
    if U.size == 0:
        return result()
    nU, ts = U.size, np.arange(T)
    lane, S, Rl, LH = lanes.closest(xy, hd)  # (T, M), (L, T, M) x 3
    Se, Re = lanes.map.local_all(ego_states[..., :2])  # (L, R, T)
    Sx, Rx = lanes.map.local_all(shared.expert_states[:, :2])  # (L, T)
    C = np.cos(hd[None] - LH)  # (L, T, M): how an object's own motion projects on each lane

    tgt, events, vetoes = _lane_changes(lane, S, Rl, Se, Re, U, params, lanes)
    # MOBIL drivers that keep their lane in the shared future: a plan may make them change (the ego in front of
    # them is slow, or no longer blocks the lane they want); their lane-change timers fire as in highway-env
    mob = params.mobil[U].copy()
    mob[[e[0] for e in events]] = False
    fire = _firing(params.timer[U], params.lc_delay[U], mob, T)  # (T, U)
    roles = _mobil_roles(fire, lane, S, Rl, Se, Re, Sx, Rx, U, lanes)  # (R, U)
    mob &= roles.any(axis=0)
    cand, pad, used, side = _candidates(lane, tgt, S, Rl, U, lanes, mob)

    S_t, R_t, C_t = (np.ascontiguousarray(a.transpose(1, 0, 2)).reshape(T, -1) for a in (S, Rl, C))  # (T, L * M)
    Se_t, Re_t = (np.ascontiguousarray(a.transpose(2, 0, 1)).reshape(T, -1) for a in (Se, Re))  # (T, L * R)


    def at(a_t: np.ndarray, t, idx: np.ndarray) -> np.ndarray:
        """``a_t[t].take(idx)`` for a state t, or per row for states ``t (P,)`` (``idx (P, ...)``)."""
        if np.ndim(t) == 0:
            return a_t[t].take(idx)
        return a_t.take(np.reshape(t, (-1,) + (1,) * (np.ndim(idx) - 1)) * a_t.shape[1] + idx)

    LM = S_t.shape[1]

    def scene(t, l_q, uu, cc, padv, ds_c, ds_u, dv_c, dr_c, s_e, r_e, v_e, h_e):
        """IDM inputs at state t (or per row, states ``t (P,)``) of vehicles ``uu (P,)`` on lanes ``l_q (P,)``,
        candidates ``cc (P, C)`` and the ego (``s_e, r_e`` on that lane, speed ``v_e``, heading ``h_e``, each (P,)),
        with the plan's corrections ``ds_c, dv_c, dr_c (P, C)``, ``ds_u (P,)`` -> gap [m] (inf: none), front speed
        along the vehicle [m/s], has front, the front is the ego; all (P,)."""
        fc = l_q[:, None] * M + cc
        fu = l_q * M + uu
        if np.ndim(t) == 0:  # one state: its rows
            S_r, R_r, C_r, sp_r, hd_r, ob = S_t[t], R_t[t], C_t[t], sp[t], hd[t], 0
        else:  # a state per row: flat indices
            S_r, R_r, C_r, sp_r, hd_r, ob = S_t, R_t, C_t, sp, hd, t * M
            fc, fu = fc + (t * LM)[:, None], fu + t * LM
        c_c = C_r.take(fc)
        s_self = S_r.take(fu) + ds_u * C_r.take(fu)
        s_all = np.concatenate([S_r.take(fc) + ds_c * c_c, s_e[:, None]], axis=1)
        r_all = np.concatenate([R_r.take(fc) + dr_c * c_c + padv, r_e[:, None]], axis=1)
        ok = (np.abs(r_all) <= lanes.half[l_q][:, None]) & (s_all >= s_self[:, None])
        d = np.where(ok, s_all - s_self[:, None], np.inf)
        j = d.argmin(axis=1)
        rows = np.arange(j.size)
        gap = d[rows, j]
        ego = j == cc.shape[1]
        jc = np.minimum(j, cc.shape[1] - 1)
        obj = cc[rows, jc]
        v_f = np.where(ego, v_e, sp_r.take(obj + ob) + dv_c[rows, jc])
        h_f = np.where(ego, h_e, hd_r.take(obj + ob))
        has = np.isfinite(gap)
        return gap, np.where(has, v_f * np.cos(h_f - hd_r.take(uu + ob)), 0.0), has, ego & has

    def accel(uu, l_cur, cur, tgt_inputs, v, changing):
        v0 = np.minimum(np.maximum(params.target_speed[uu], 0.0), lanes.limit[l_cur])
        a = _idm(params, uu, v, v0, *cur[:3])
        if tgt_inputs is not None:
            a = np.where(changing, np.minimum(a, _idm(params, uu, v, v0, *tgt_inputs[:3])), a)
        return np.clip(a, -params.acc_max[uu], params.acc_max[uu])

    pad_inf = np.where(pad, np.inf, 0.0)
    # MOBIL's incentive with the ego: where the plan's ego (or, in the shared future, the expert) is the vehicle's
    # front on its lane or on the target lane when it decided, the change happens in plan r only if it still gains
    # LANE_CHANGE_MIN_ACC_GAIN (POLITENESS is 0 in highway-env)
    for k, l1, l2, td, *_ in events:
        uu, cc, pv = np.full(R, U[k]), np.tile(cand[k], (R, 1)), np.tile(pad_inf[k], (R, 1))
        z = np.zeros(cc.shape)
        ins = [scene(td, np.full(R, l), uu, cc, pv, z, np.zeros(R), z, z, Se_t[td].take(l * R + np.arange(R)),
                     Re_t[td].take(l * R + np.arange(R)), ego_states[:, td, 3], ego_states[:, td, 2])
               for l in (l1, l2)]
        expert_front = any(scene(td, np.array([l]), uu[:1], cc[:1], pv[:1], z[:1], np.zeros(1), z[:1], z[:1],
                                 Sx[l, td:td + 1], Rx[l, td:td + 1], shared.expert_states[td:td + 1, 3],
                                 shared.expert_states[td:td + 1, 2])[3][0] for l in (l1, l2))
        ego_front = ins[0][3] | ins[1][3] | expert_front
        if not ego_front.any():
            continue
        v, v0 = sp[td, U[k]], min(max(params.target_speed[U[k]], 0.0), lanes.limit[l1])
        gain = _idm(params, U[k], v, v0, *ins[1][:3]) - _idm(params, U[k], v, v0, *ins[0][:3])
        refuse = ego_front & (gain < params.min_gain[U[k]])
        if refuse.any():
            vetoes.append((k, l1, np.where(refuse, td, -1)))

    def _may_change(r: int, k: int, t: int, l1: int, l2: int) -> bool:
        """MOBIL for vehicle k at state t in plan r, where only the ego differs from the shared decision: not
        when the ego would be the new follower on l2, nor when the ego in front takes the gain away."""
        u, z = U[k], np.zeros((1, cand.shape[1]))
        s_u, se, re = S[l2, t, u], Se[l2, r, t], Re[l2, r, t]
        if abs(re) <= lanes.half[l2] and se < s_u:
            others = (np.abs(Rl[l2, t]) <= lanes.half[l2]) & (S[l2, t] > se) & (S[l2, t] < s_u)
            others[u] = False
            if not others.any():
                return False
        ins = [scene(t, np.array([l]), np.array([u]), cand[k:k + 1], pad_inf[k:k + 1], z, np.zeros(1), z, z,
                     np.array([Se[l, r, t]]), np.array([Re[l, r, t]]), ego_states[r:r + 1, t, 3],
                     ego_states[r:r + 1, t, 2]) for l in (l1, l2)]
        if not (ins[0][3][0] or ins[1][3][0]):
            return True
        v, v0 = sp[t, u], min(max(params.target_speed[u], 0.0), lanes.limit[l1])
        return bool(_idm(params, u, v, v0, *ins[1][:3]) - _idm(params, u, v, v0, *ins[0][:3]) >= params.min_gain[u])

    # -- the (plan, vehicle) pairs that can differ from the shared future: the plan's or the expert's ego is ever
    # a possible leader, a lane change is vetoed, or (chains) a possible leader is such a vehicle
    active = _ego_ahead(Se, Re, S, U, used, lanes) | _ego_ahead(Sx[:, None], Rx[:, None], S, U, used, lanes)
    dR = np.zeros((R, T, M))  # lateral correction [m] of a vetoed lane change
    lane_q_all = np.repeat(lane[None][:, :, U], R, axis=0)  # (R, T, U)
    tgt_q_all = np.repeat(tgt[None], R, axis=0)
    first: dict[int, tuple] = {}  # k -> (l1, first vetoed state per plan)
    for k, l1, ta in vetoes:
        if k in first:
            old = first[k][1]
            ta = np.where((old >= 0) & ((ta < 0) | (old < ta)), old, ta)
        first[k] = (l1, ta)
    changes = {k: (l2, first, td, crosses) for k, _, l2, first, td, crosses in events}
    gained = np.zeros((R, T, nU))  # along the lane [m] per sub-step a vetoed change does not lose to its heading
    for k, (l1, ta) in first.items():
        u = U[k]
        l2, first_decision, td, crosses = changes[k]
        lost = sp[:, u] * (1 - np.cos(hd[:, u] - LH[lane[:, u], ts, u])) * SIM_DT  # (T,) in the shared future
        for r in np.flatnonzero(ta >= 0):
            after = ts >= ta[r]
            lane_q_all[r, after, k] = tgt_q_all[r, after, k] = l1
            back = Rl[l1, ta[r], u] * np.exp(-(ts[after] - ta[r]) * SIM_DT / params.tau_back[u])
            dR[r, after, u] = back - Rl[l1, after, u]
            gained[r, after, k] = lost[after]
            active[r, k] = True
            # MOBIL looks again every LANE_CHANGE_DELAY: the change starts over (the shared one, delayed) once
            # plan r's ego neither is the new follower nor takes the gain away (a try that never crossed in the
            # shared future has no crossing to replay: vetoed, the vehicle keeps its lane)
            step = max(1, int(round(params.lc_delay[u] / SIM_DT)))
            for t2 in range(first_decision + step, T, step) if crosses else ():
                if t2 <= ta[r] or abs(back[t2 - ta[r]]) > 0.3 or not _may_change(r, k, t2, l1, l2):
                    continue
                later = ts >= t2
                src = np.minimum(ts[later] - (t2 - td), T - 1)  # the crossing try, from t2 on (the last state held)
                lane_q_all[r, later, k], tgt_q_all[r, later, k] = lane[src, u], tgt[src, k]
                dR[r, later, u] = Rl[l1, src, u] - Rl[l1, later, u]
                gained[r, later, k] = 0.0
                break
    is_u = cand[:, :, None] == U[None, None, :]  # (U, C, U)
    leads = (is_u & ~side[:, :, None]).any(axis=1).astype(np.int64)  # (U, U): k is a leader of k'
    side_leads = (is_u & side[:, :, None]).any(axis=1).astype(np.int64)  # ... through a side lane

    def closure(pairs: np.ndarray, changers: np.ndarray) -> np.ndarray:
        """Chains: a vehicle whose possible leader can differ from the shared future in plan r can differ too;
        through a side lane only where the leader may change lanes in plan r (``changers (R, U)``)."""
        while True:
            grown = (pairs | ((pairs.astype(np.int64) @ leads.T) > 0)
                     | (((pairs & changers).astype(np.int64) @ side_leads.T) > 0))
            if (grown == pairs).all():
                return pairs
            pairs = grown

    def mobil(t, uu, kk, l1, l2, corr, s_e, r_e, v_e, h_e, self_a):
        """IDMVehicle.mobil (no route, POLITENESS 0) at state t (or per row) for vehicles ``uu`` (``kk`` in U) from
        lane l1 to its side lane l2, the ego at ``s_e, r_e`` on l2 with speed ``v_e``, heading ``h_e``, the plan's
        corrections ``corr`` as in ``scene``, ``self_a`` the vehicle's IDM on l1: does it change? The new follower
        is the ego or the nearest other road user behind on l2 at its shared position."""
        ds_c, ds_u, dv_c, dr_c, dv_u, dr_u = corr
        v = sp[t, uu] + dv_u
        v0 = np.minimum(np.maximum(params.target_speed[uu], 0.0), lanes.limit[l1])
        s2 = at(S_t, t, l2 * M + uu) + ds_u * at(C_t, t, l2 * M + uu)
        r2 = at(R_t, t, l2 * M + uu) + dr_u
        reach = ((np.abs(r2) <= 2 * lanes.width[l2]) & (s2 >= 0) & (s2 < lanes.length[l2] + 5.0)
                 & (np.abs(v) >= 1))  # RoadNetwork.is_reachable_from, and only while moving
        front = scene(t, l2, uu, cand[kk], pad_inf[kk], ds_c, ds_u, dv_c, dr_c, s_e, r_e, v_e, h_e)
        gain = _idm(params, uu, v, v0, *front[:3]) - self_a
        s_o = S[l2, t]  # (n, M)
        behind = ((np.abs(Rl[l2, t]) <= lanes.half[l2][:, None]) & (s_o < s2[:, None])
                  & (np.arange(M)[None] != uu[:, None]))
        s_rear = np.where(behind, s_o, -np.inf).max(axis=1, initial=-np.inf)
        m = np.where(behind, s_o, -np.inf).argmax(axis=1) if M else np.zeros(uu.size, np.int64)
        ego_rear = (np.abs(r_e) <= lanes.half[l2]) & (s_e < s2) & (s_e > s_rear)
        other = np.isfinite(s_rear) & ~ego_rear & (shared.kind[m] == 0)
        v_m = np.where(ego_rear, v_e, sp[t, m])
        v0_m = np.where(ego_rear, 0.0, np.minimum(np.maximum(params.target_speed[m], 0.0), lanes.limit[lane[t, m]]))
        h_m = np.where(ego_rear, h_e, hd[t, m])
        brake = _idm(params, uu, v_m, v0_m, s2 - np.where(ego_rear, s_e, s_rear), v * np.cos(hd[t, uu] - h_m),
                     np.ones(uu.size, bool))
        unsafe = (ego_rear | other) & (brake < -params.max_braking[uu])
        return reach & ~unsafe & ~(gain < params.min_gain[uu])

    def choice(t, kk, l1, corr, ego) -> np.ndarray:
        """Per row, the side lane MOBIL picks at state t (or per row) for vehicles ``kk`` (in U) on lanes l1 with
        the corrections ``corr``: RoadNetwork.side_lanes' order, the last lane accepted; -1 for none. ``ego(l, t,
        i)`` gives the ego's (s, r, speed, heading) on lanes l for rows i."""
        uu, n = U[kk], kk.size
        ds_c, ds_u, dv_c, dr_c, dv_u, dr_u = corr
        v0 = np.minimum(np.maximum(params.target_speed[uu], 0.0), lanes.limit[l1])
        cur = scene(t, l1, uu, cand[kk], pad_inf[kk], ds_c, ds_u, dv_c, dr_c, *ego(l1, t, np.arange(n)))
        self_a = _idm(params, uu, sp[t, uu] + dv_u, v0, *cur[:3])
        two = lambda x: np.concatenate([x, x])  # noqa: E731 -- both side lanes at once
        t2 = t if np.ndim(t) == 0 else two(t)
        l2 = lanes.sides[l1].T.ravel()  # every row's side 0, then its side 1
        ok = l2 >= 0
        l2 = np.where(ok, l2, two(l1))
        yes = ok & mobil(t2, two(uu), two(kk), two(l1), l2, tuple(two(x) for x in corr),
                         *ego(l2, t2, two(np.arange(n))), two(self_a))
        l2, yes = l2.reshape(2, n), yes.reshape(2, n)
        return np.where(yes[1], l2[1], np.where(yes[0], l2[0], -1))

    shared_pick = np.full((T, nU), -1)  # MOBIL's pick in the shared scene at each firing of a vehicle that may
    # change lanes in a plan (the expert as the ego, no corrections: the same for every plan)
    t_e, k_e = np.nonzero(fire & mob[None])
    if t_e.size:
        z, z1 = np.zeros((t_e.size, cand.shape[1])), np.zeros(t_e.size)
        expert_ego = lambda l, t_, i: (Sx[l, t_], Rx[l, t_], shared.expert_states[t_, 3],  # noqa: E731
                                       shared.expert_states[t_, 2])
        shared_pick[t_e, k_e] = choice(t_e, k_e, lane[t_e, U[k_e]], (z, z1, z, z, z1, z1), expert_ego)

    def decide(t, kk, rr, l1, corr) -> np.ndarray:
        """MOBIL's decision at state t (or per row) for vehicles ``kk`` (in U) on lanes l1 in plan ``rr``'s scene
        (corrections ``corr``), where the shared scene's (the expert as the ego, no corrections) keeps the lane:
        the side lane it changes to, else -1."""
        plan_ego = lambda l, t_, i: (at(Se_t, t_, l * R + rr[i]), at(Re_t, t_, l * R + rr[i]),  # noqa: E731
                                     ego_states[rr[i], t_, 3], ego_states[rr[i], t_, 2])
        return np.where(shared_pick[t, kk] >= 0, -1, choice(t, kk, l1, corr, plan_ego))

    # -- MOBIL drivers whose decision plan r's ego may change (``roles``): at each firing, the decision with the
    # shared scene and plan r's ego. The pairs that would change are active, and so are the vehicles that follow
    # them on the lane they would take; inside the loop the decision is taken again with the corrections in force
    # (a change it makes that this screen missed has no followers reacting to it on its new lane)
    may = roles & mob[None]  # (R, U)
    changers = np.zeros_like(active)
    t_e, k_e = np.nonzero(fire & may.any(axis=0)[None])
    if t_e.size:
        e, r_l = np.nonzero(may[:, k_e].T)  # (event, plan) rows
        t_l, k_l = t_e[e], k_e[e]
        zc_l, z_l = np.zeros((e.size, cand.shape[1])), np.zeros(e.size)
        go = decide(t_l, k_l, r_l, lane[t_l, U[k_l]], (zc_l, z_l, zc_l, zc_l, z_l, z_l)) >= 0
        changers[r_l[go], k_l[go]] = True
    active = closure(active | changers, changers)
    r_q, k_q = np.nonzero(active)
    if r_q.size == 0:
        return result()
    u_q, c_q = U[k_q], cand[k_q]  # (Q,), (Q, C)
    lane_q, tgt_q = lane_q_all[r_q, :, k_q], tgt_q_all[r_q, :, k_q]  # (Q, T)
    rc = r_q[:, None] * M + c_q  # flat (plan, object) of the candidates
    ru = r_q * M + u_q

    zc, zu = np.zeros(cand.shape), np.zeros(nU)
    ds, dv = np.zeros(R * M), np.zeros(R * M)  # flat (plan, object) corrections: along the lane [m], speed [m/s]
    dR_flat = dR.transpose(1, 0, 2).reshape(T, R * M)
    out_ds, out_dv = np.zeros((r_q.size, T)), np.zeros((r_q.size, T))
    fire_q = fire[:, k_q].T & may[r_q, k_q][:, None]  # (Q, T)
    h_over = np.full((r_q.size, T), np.nan)  # the heading of a vehicle changing lanes as a plan made it
    triggered = np.zeros(r_q.size, bool)
    ds_step = gained[r_q, :, k_q]  # along the lane [m] per sub-step: a vetoed change's gain, a triggered one's loss

    def change(t, i, l2, dr_u, dv_u) -> None:
        """Pairs ``i`` start a lane change to ``l2`` at state t (lateral correction ``dr_u``, speed correction
        ``dv_u`` now): highway-env's steering (:func:`_steer_to`) from t on."""
        uu, rr, l1 = u_q[i], r_q[i], lane_q[i, t]
        triggered[i] = True
        tgt_q[i, t:] = l2[:, None]
        r_sim, h_sim, ds_step[i, t:T - 1] = _steer_to(params, uu, Rl[l2, t, uu] + dr_u, hd[t, uu] - LH[l2, t, uu],
                                                      sp[t, uu] + dv_u, shared.length[uu], T - 1 - t)
        later = ts[t + 1:]
        corr_r = r_sim[:, 1:] - Rl[l2[:, None], later[None], uu[:, None]]
        dR[rr[:, None], later[None], uu[:, None]] = corr_r
        dR_flat[later[None], (rr * M + uu)[:, None]] = corr_r
        l1_in_l2 = (Rl[l2, t, uu] - Rl[l1, t, uu])[:, None]  # l1's centreline in l2's frame
        lane_q[i[:, None], later[None]] = np.where(np.abs(r_sim[:, 1:]) < np.abs(r_sim[:, 1:] - l1_in_l2),
                                                   l2[:, None], lane_q[i[:, None], later[None]])
        h_over[i[:, None], later[None]] = LH[l2[:, None], later[None], uu[:, None]] + h_sim[:, 1:]

    a_shared_all = (sp[1:] - sp[:-1]) / SIM_DT  # (T - 1, M) what highway-env applied
    for t in range(T - 1):
        # the shared scene (the expert is the ego), for every vehicle of U
        lc, lt = lane[t, U], tgt[t]
        ve, he = shared.expert_states[t, 3], shared.expert_states[t, 2]
        x_in = lambda l: scene(t, l, U, cand, pad_inf, zc, zu, zc, zc, Sx[l, t], Rx[l, t],  # noqa: E731
                               np.full(nU, ve), np.full(nU, he))
        sh_changing = lt != lc
        sh_cur, sh_tgt = x_in(lc), (x_in(lt) if sh_changing.any() else None)
        a_sh = accel(U, lc, sh_cur, sh_tgt, sp[t, U], sh_changing)
        # plan r's scene, for the active pairs
        lcq, ltq = lane_q[:, t], tgt_q[:, t]
        ds_c, dv_c, dr_c = ds.take(rc), dv.take(rc), dR_flat[t].take(rc)
        ds_u, dv_u = ds.take(ru), dv.take(ru)
        ve_q, he_q = ego_states[r_q, t, 3], ego_states[r_q, t, 2]
        p_in = lambda l: scene(t, l, u_q, c_q, pad_inf[k_q], ds_c, ds_u, dv_c, dr_c,  # noqa: E731
                               Se_t[t].take(l * R + r_q), Re_t[t].take(l * R + r_q), ve_q, he_q)
        pr_cur = p_in(lcq)
        q = np.flatnonzero(fire_q[:, t] & (ltq == lcq) & ~triggered)
        if q.size:  # pairs whose corrections are all 0 decide as the screen did: only the changers among them
            q = q[changers[r_q[q], k_q[q]] | (ds_u[q] != 0) | (dv_u[q] != 0) | (dR_flat[t].take(ru[q]) != 0)
                  | (ds_c[q] != 0).any(axis=1) | (dv_c[q] != 0).any(axis=1) | (dr_c[q] != 0).any(axis=1)]
        if q.size:  # MOBIL fires: the changes plan r's ego makes a driver take, where the shared scene's did not
            dr_u = dR_flat[t].take(ru[q])
            start = decide(t, k_q[q], r_q[q], lcq[q], (ds_c[q], ds_u[q], dv_c[q], dr_c[q], dv_u[q], dr_u))
            go = start >= 0
            if go.any():
                change(t, q[go], start[go], dr_u[go], dv_u[q[go]])
                ltq = tgt_q[:, t]
        pr_changing = ltq != lcq
        pr_tgt = p_in(ltq) if pr_changing.any() else None
        a_pr = accel(u_q, lcq, pr_cur, pr_tgt, sp[t, u_q] + dv_u, pr_changing)
        # unchanged inputs leave the shared acceleration exactly as it was
        same = (lcq == lc[k_q]) & (ltq == lt[k_q]) & (ds_u == 0) & (dv_u == 0) & (dR_flat[t].take(ru) == 0)
        for x, y in ((pr_cur, sh_cur), (pr_tgt, sh_tgt)):
            if x is None or y is None:
                same &= ~(pr_changing if x is not None else sh_changing[k_q])
            else:
                same &= (x[0] == y[0][k_q]) & (x[1] == y[1][k_q]) & (x[2] == y[2][k_q])
        a_s = a_shared_all[t, u_q]
        lim = params.acc_max[u_q]
        da = np.where(same, 0.0, np.clip(a_s + a_pr - a_sh[k_q], -lim, lim) - a_s)
        ds[ru] = ds_u + dv_u * SIM_DT + ds_step[:, t]
        dv[ru] = np.maximum(dv_u + da * SIM_DT, -sp[t + 1, u_q])  # never reversing
        out_ds[:, t + 1], out_dv[:, t + 1] = ds[ru], dv[ru]

    # -- the futures: shifted along the lane by ds, across it by dR, at the shared speed + dv
    h_lane = LH[lane[:, u_q], ts[:, None], u_q].T  # (Q, T) lane heading at the shared position
    along = np.stack([np.cos(h_lane), np.sin(h_lane)], -1)
    across = np.stack([-np.sin(h_lane), np.cos(h_lane)], -1)  # highway-env's direction_lateral
    dr_q = dR[r_q, :, u_q]  # (Q, T)
    out_xy[r_q, :, u_q] += out_ds[..., None] * along + dr_q[..., None] * across
    out_v[r_q, :, u_q] += out_dv
    vetoed = dr_q != 0
    if vetoed.any():
        out_h[r_q, :, u_q] = np.where(vetoed, LH[lane_q, ts[None], u_q[:, None]], out_h[r_q, :, u_q])
    changed = np.isfinite(h_over)
    if changed.any():
        out_h[r_q, :, u_q] = np.where(changed, h_over, out_h[r_q, :, u_q])
    return result()


class ReactiveForecaster(Forecaster):
    """One future per plan: the shared expert future with the IDM / MOBIL traffic reacting to each plan's ego.

    Args:
        tracker_cfg: the tracker simulating each plan's ego (the env's ``config.tracker``; the registry builds the
            default one).
        radius: IDM vehicles within this distance of the ego are re-integrated [m].
    """

    per_plan = True
    simulates_ego = True

    def __init__(self, tracker_cfg: TrackerConfig | None = None, radius: float = REACT_RADIUS):
        self.tracker_cfg = tracker_cfg if tracker_cfg is not None else TrackerConfig()
        self.radius = float(radius)
        self._lanes: tuple | None = None  # (network, _Lanes) of the current scene

    def reset(self) -> None:
        self._lanes = None

    def lanes_of(self, network) -> _Lanes:
        if self._lanes is None or self._lanes[0] is not network:
            limits = []
            for a, tos in network.graph.items():
                for b, group in tos.items():
                    limits += [np.inf if ln.speed_limit is None else float(ln.speed_limit) for ln in group]
            self._lanes = (network, _Lanes(RoadMap.from_network(network), np.array(limits)))
        return self._lanes[1]

    def forecast(self, world, ego, plans_world: np.ndarray | None, expert: ExpertPlan) -> Forecast:
        if plans_world is None or np.ndim(plans_world) != 3 or np.shape(plans_world)[1:] != (8, 3):
            raise ValueError(f"ReactiveForecaster needs plans_world (R, 8, 3), got "
                             f"{None if plans_world is None else np.shape(plans_world)}")
        if expert.world_future is None:
            raise ValueError("ReactiveForecaster starts from the expert planner's shared future, but this ExpertPlan "
                             "has no world_future; plan with editwm_env.forecast.ExpertPlanner")
        if type(world.road) is not Road:
            raise NotImplementedError(
                f"the reactive forecaster re-runs IDM/MOBIL on highway-env's plain Road; this scene's road is a "
                f"{type(world.road).__name__} (e.g. the intersection's junction priorities and routes), which it does "
                f"not model: use forecast='expert' or 'exact' there")
        return react(expert.world_future, track_plans(self.tracker_cfg, ego, plans_world),
                     TrafficParams.from_road(world.road, ego), self.lanes_of(world.road.network), self.radius)


def track_plans(tracker_cfg: TrackerConfig, ego, plans_world: np.ndarray) -> np.ndarray:
    """``(R, 41, 4)`` world states (x, y, heading, speed) at 10 Hz of the ego tracking each of ``plans_world
    (R, 8, 3)`` from its state now, with the metrics' tracker and the acceleration command in force: the ego of
    every plan's reactive future (step 1 of the module docstring)."""
    state = ego_state_of(ego)
    ref = densify_plan(plans_world, state[:3], state[3])
    states, _, _ = rollout(tracker_cfg, np.broadcast_to(state, (len(plans_world), 4)).copy(), ref,
                           accel0=accel_in_force(ego))
    return states
