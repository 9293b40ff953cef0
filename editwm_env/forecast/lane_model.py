"""What the reactive forecast (:mod:`editwm_env.forecast.reactive`) reads off the shared expert future, and the
driver models it re-runs there: highway-env's IDM (``IDMVehicle.acceleration``), the MOBIL lane-change timer, the
steering of a lane change (``ControlledVehicle.steering_control`` and the kinematic bicycle), the lane changes and
aborted tries of the shared future and the plans whose ego vetoes them, and which road users can lead which.

Everything is arrays over the road users M of the forecast (in its order), the lanes L of the road and the states
T = 41 at 10 Hz; the lane coordinates come from :class:`Lanes` (highway-env's ``get_closest_lane_index`` for arrays).
"""

from __future__ import annotations

import numpy as np

from editwm_env.core.frames import wrap_angle
from editwm_env.core.roadmap import RoadMap
from editwm_env.core.scene import road_users
from editwm_env.core.tracker import SIM_DT

__all__ = ["TrafficParams", "Lanes", "idm", "desired_speed", "not_zero", "firing_states", "refirings", "steer_to_lane",
           "motion_start", "try_without_crossing", "lane_changes", "aborted_by_expert", "possible_leaders", "ego_ahead",
           "mobil_roles", "CANDIDATE_REACH", "SETTLED", "TRY_OUT", "ON_LANE_MARGIN"]

CANDIDATE_REACH = 150.0
"""[m] a road user is a possible leader of a vehicle if it is ever on one of the vehicle's lanes this far ahead."""
SETTLED = 0.1
"""[m] a vehicle at most this far from its lane's centreline towards the next lane has not left it (an aborted try at
a lane change that ends farther out is still under way when the next try starts)."""
TRY_OUT = 0.3
"""[m] a vehicle this far from its lane's centreline (having left it from at most :data:`SETTLED`) has started a
lane change, completed in the horizon or not."""
ON_LANE_MARGIN = 1.0
"""[m] highway-env's neighbour search counts a road user on a lane within width / 2 + this of its centreline."""
NOT_ZERO_EPS = 1e-2  # highway_env.utils.not_zero's eps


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
    ``ControlledVehicle``: ``kp_lateral``, ``kp_heading`` [1/s], ``max_steering`` [rad]. ``scripted`` bool: an event's
    vehicle under its script (not crashed): the scripts of CutIn and SuddenBrake apply the smaller of their own and
    the IDM's acceleration and switch MOBIL off, so it is re-integrated for braking only and its lane changes are
    the script's (never vetoed).
    """

    FIELDS = ("idm", "abort", "target_speed", "acc_max", "comfort_max", "comfort_min", "distance_wanted",
              "time_wanted", "delta", "min_gain", "lc_delay", "tau_back", "mobil", "timer", "max_braking",
              "kp_lateral", "kp_heading", "max_steering", "scripted")

    def __init__(self, **arrays: np.ndarray):
        if set(arrays) != set(self.FIELDS):
            raise ValueError(f"TrafficParams needs exactly {self.FIELDS}, got {sorted(arrays)}")
        shapes = {np.shape(a) for a in arrays.values()}
        if len(shapes) != 1 or len(next(iter(shapes))) != 1:
            raise ValueError(f"TrafficParams fields must all be (M,), got shapes {sorted(shapes)}")
        for k, v in arrays.items():
            setattr(self, k, np.asarray(v, dtype=bool if k in ("idm", "abort", "mobil", "scripted") else np.float64))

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
        scripted = np.array([isinstance(u, IDMVehicle) and not u.crashed and getattr(u, "script", None) is not None
                             for u in users], dtype=bool)
        return TrafficParams(
            idm=idm, scripted=scripted, mobil=idm & free & (get("POLITENESS") == 0.0), timer=get("timer"),
            max_braking=get("LANE_CHANGE_MAX_BRAKING_IMPOSED", 2.0), kp_lateral=get("KP_LATERAL"),
            kp_heading=get("KP_HEADING"), max_steering=get("MAX_STEERING_ANGLE"),
            abort=np.array([isinstance(u, TrafficVehicle) for u in users], dtype=bool),
            target_speed=get("target_speed"), acc_max=get("ACC_MAX"), comfort_max=get("COMFORT_ACC_MAX"),
            comfort_min=get("COMFORT_ACC_MIN", -5.0), distance_wanted=get("DISTANCE_WANTED"),
            time_wanted=get("TIME_WANTED"), delta=get("DELTA", 4.0), min_gain=get("LANE_CHANGE_MIN_ACC_GAIN", 0.2),
            lc_delay=get("LANE_CHANGE_DELAY", 1.0),
            tau_back=get("TAU_LATERAL", 0.6) + get("TAU_HEADING", 0.2),
        )


class Lanes:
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
        self.forbidden = np.array([g.forbidden for g in roadmap.lanes], bool)  # (L,) never reachable
        # (L, 2) RoadNetwork.side_lanes in its order: the lane id - 1, then id + 1 of the same segment (-1: none)
        at = {tuple(g.index): i for i, g in enumerate(roadmap.lanes)}
        self.sides = np.array([[at.get((a, b, j + d), -1) for d in (-1, 1)] for a, b, j in at], dtype=np.int64)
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


def not_zero(x: np.ndarray) -> np.ndarray:
    """highway_env.utils.not_zero, elementwise: x, or +-eps where |x| <= eps."""
    return np.where(np.abs(x) > NOT_ZERO_EPS, x, np.where(x >= 0, NOT_ZERO_EPS, -NOT_ZERO_EPS))


def desired_speed(p: TrafficParams, u, limit):
    """IDMVehicle.acceleration's desired speed of road users ``u``: their ``target_speed``, at least 0, at most the
    speed ``limit`` of their lane (inf where it has none)."""
    return np.minimum(np.maximum(p.target_speed[u], 0.0), limit)


def idm(p: TrafficParams, u: np.ndarray, v: np.ndarray, v0: np.ndarray, gap: np.ndarray, v_front: np.ndarray,
         has_front: np.ndarray) -> np.ndarray:
    """highway-env's ``IDMVehicle.acceleration`` for vehicles ``u (U,)`` (broadcast with the rest, (..., U)):
    own speed ``v``, desired speed ``v0`` [m/s], centre gap along the lane to the front ``gap`` [m], the front's
    speed along the vehicle's direction ``v_front`` [m/s] (used where ``has_front``)."""
    ca, cmin = p.comfort_max[u], p.comfort_min[u]
    acc = ca * (1 - np.power(np.maximum(v, 0) / np.abs(not_zero(v0)), p.delta[u]))
    d_star = p.distance_wanted[u] + v * p.time_wanted[u] + v * (v - v_front) / (2 * np.sqrt(-ca * cmin))
    return acc - np.where(has_front, ca * np.power(d_star / not_zero(gap), 2), 0.0)


def firing_states(timer: np.ndarray, delay: np.ndarray, mob: np.ndarray, T: int) -> np.ndarray:
    """``(T, U)`` bool: the states at which each MOBIL driver's lane-change policy runs while it keeps its lane
    (IDMVehicle.change_lane_policy: ``do_every(LANE_CHANGE_DELAY, timer)``, the timer reset there and advanced by
    every sub-step's ``step``), from its ``timer`` now."""
    fire = np.zeros((T, timer.size), bool)
    timer = timer.copy()
    for t in range(T - 1):
        fire[t] = mob & (delay < timer)
        timer = np.where(fire[t], 0.0, timer) + SIM_DT
    return fire


def refirings(delay: float, start: int, T: int) -> list[int]:
    """The states after ``start`` (where a vehicle's lane-change policy ran, resetting its timer) at which it runs
    again while the vehicle keeps its lane: every ``LANE_CHANGE_DELAY`` on highway-env's timer (0.1 s added per
    sub-step, so a 1 s delay fires every 11 states)."""
    out, timer = [], 0.0
    for t in range(start + 1, T):
        timer += SIM_DT
        if delay < timer:
            out.append(t)
            timer = 0.0
    return out


def steer_to_lane(p: TrafficParams, u: np.ndarray, r: np.ndarray, h: np.ndarray, v: np.ndarray, length: np.ndarray,
                  n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A lane change of vehicles ``u (P,)`` on a straight lane: ControlledVehicle.steering_control toward the
    target lane's centreline and the kinematic bicycle of Vehicle.step, from lateral position ``r`` [m] and heading
    ``h`` [rad] relative to the target lane, at constant speed ``v``, for ``n`` sub-steps. Returns ``(P, n + 1)``
    lateral positions and relative headings (column 0 the start), and ``(P, n)`` how much less than ``v dt`` each
    sub-step moves along the lane [m]."""
    rs, hs, short = [r], [h], []
    half = length / 2
    # what does not change along the way, once; np.clip as minimum(maximum()) (the same values: lo <= hi)
    neg_kp, kp_heading, v_nz = -p.kp_lateral[u], p.kp_heading[u], not_zero(v)
    max_steering = p.max_steering[u]
    for _ in range(n):
        heading_command = np.arcsin(np.minimum(np.maximum(neg_kp * r / v_nz, -1), 1))
        heading_rate = kp_heading * wrap_angle(np.minimum(np.maximum(heading_command, -np.pi / 4), np.pi / 4) - h)
        slip = np.arcsin(np.minimum(np.maximum(half / v_nz * heading_rate, -1), 1))
        steering = np.minimum(np.maximum(np.arctan(2 * np.tan(slip)), -max_steering), max_steering)
        beta = np.arctan(0.5 * np.tan(steering))
        short.append(v * (np.cos(h + beta) - 1) * SIM_DT)
        r = r + v * np.sin(h + beta) * SIM_DT
        h = h + v * np.sin(beta) / half * SIM_DT
        rs.append(r)
        hs.append(h)
    return np.stack(rs, axis=1), np.stack(hs, axis=1), np.stack(short, axis=1).reshape(len(u), n)


def motion_start(offset: np.ndarray, t: int) -> int:
    """The last state at or before ``t`` from which ``offset`` (a vehicle's lateral position towards its next lane,
    per state) grew by more than 5 mm per state all the way to ``t``."""
    while t > 0 and offset[t] - offset[t - 1] > 0.005:
        t -= 1
    return t


def try_without_crossing(lu: np.ndarray, rl: np.ndarray, lanes: Lanes):
    """A lane change that a vehicle starts in the shared future but never completes in it (aborted, or still under
    way at the horizon), from its lane per state ``lu (T,)`` and lateral positions on every lane ``rl (L, T)``: the
    first time it is more than :data:`TRY_OUT` off its lane's centreline, having left it from at most
    :data:`SETTLED`. Returns ``(l1, l2, start, end)`` (the lane, the side lane it steered to, the state the motion
    started at and the first state after it stopped moving out, at most T) or None."""
    T = lu.size
    r = rl[lu, np.arange(T)]  # on its own lane
    out = np.flatnonzero(np.abs(r) > TRY_OUT)
    if out.size == 0:
        return None
    te = int(out[0])
    toward = np.sign(r[te])
    offset = r * toward
    start = motion_start(offset, te)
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


def lane_changes(lane, S, Rl, Se, Re, U, params: TrafficParams, lanes: Lanes):
    """The first lane change of each vehicle ``U`` in the shared future and the plans whose ego vetoes it.

    Returns ``tgt (T, U)`` the lane each vehicle steers to in the shared future (its next lane from the start of
    the change to the crossing), the changes ``[(k, l1, l2, first, td, tc, crosses)]`` (td: the state the motion
    that crosses started at; first: the state MOBIL first decided at, earlier than td where an aborted try preceded
    it; tc: the first state on l2, or for a try that never reaches l2 in the horizon -- ``crosses`` False,
    :func:`try_without_crossing` -- the state it stopped moving out), and the safety vetoes ``[(k, l1, ta (R,)
    first vetoed state, -1 for none)]``.
    """
    T, M = lane.shape
    tgt = lane[:, U].copy()
    vetoes, events = [], []
    for k, u in enumerate(U):
        lu = lane[:, u]
        change = np.flatnonzero((lu[1:] != lu[:-1]) & (lanes.segment[lu[1:]] == lanes.segment[lu[:-1]])) + 1
        if params.scripted[u]:  # its script's lane change: the target lane while it moves, no MOBIL, no veto
            if change.size:
                tc = int(change[0])
                toward = np.sign(Rl[lu[tc - 1], tc, u] - Rl[lu[tc - 1], tc - 1, u])
                tgt[motion_start(Rl[lu[tc - 1], :tc, u] * toward, tc - 1):tc, k] = lu[tc]
            continue
        if change.size == 0:
            found = try_without_crossing(lu, Rl[:, :, u], lanes)
            if found is None:
                continue
            l1, l2, td, tc = found
            tgt[td:tc, k] = l2
            events.append((k, l1, l2, td, td, tc, False))
            first = td
        else:
            tc = int(change[0])
            l1, l2 = lu[tc - 1], lu[tc]
            toward = np.sign(Rl[l1, tc, u] - Rl[l1, tc - 1, u])
            td = motion_start(Rl[l1, :tc, u] * toward, tc - 1)  # the last state before the motion towards l2
            tgt[td:tc, k] = l2
            # an earlier try that was aborted (the vehicle had not settled back on l1 when this one started): MOBIL's
            # first decision is where that try left the lane, and a plan that vetoes it keeps the vehicle on l1
            # from there on (without this, every plan kept the aborted excursion of the expert's future)
            first = td
            offset = Rl[l1, :td + 1, u] * toward  # from l1's centreline, positive towards l2
            if offset[td] > SETTLED and (offset <= SETTLED).any():
                first = motion_start(offset, int(np.flatnonzero(offset <= SETTLED)[-1]))
            events.append((k, l1, l2, first, td, tc, True))
        window = np.arange(first, tc if params.abort[u] else first + 1)  # MOBIL decides once; TrafficVehicle re-checks
        s_u = S[l2, window, u]  # (W,)
        behind = (np.abs(Re[l2][:, window]) <= lanes.half[l2]) & (Se[l2][:, window] < s_u)  # (R, W)
        on2 = (np.abs(Rl[l2, window]) <= lanes.half[l2]) & (np.arange(M) != u)  # (W, M)
        between = on2[None] & (S[l2, window][None] > Se[l2][:, window, None]) & (S[l2, window][None] < s_u[:, None])
        veto = behind & ~between.any(axis=-1)  # (R, W): plan r's ego is the new follower in l2
        if veto.any():
            vetoes.append((k, l1, np.where(veto.any(axis=1), window[veto.argmax(axis=1)], -1)))
    return tgt, events, vetoes


def aborted_by_expert(u: int, l2: int, window: np.ndarray, lane, S, Rl, Sx, Rx, speed, heading,
                      params: TrafficParams, lanes: Lanes) -> bool:
    """Whether the expert made vehicle ``u`` abort its try for lane l2 in the shared future (the scenes'
    ``TrafficVehicle`` aborts when its new follower would brake harder than ``LANE_CHANGE_MAX_BRAKING_IMPOSED``):
    at one state of ``window`` the expert (``Sx``/``Rx (L, T)``) was its nearest follower on l2, and no other road
    user behind it there would brake that hard at any of them (without the expert, the change would have gone on)."""
    s_u = S[l2, window, u]  # (W,)
    on2 = (np.abs(Rl[l2, window]) <= lanes.half[l2]) & (np.arange(S.shape[2]) != u)  # (W, M)
    behind = on2 & (S[l2, window] < s_u[:, None])
    s_rear = np.where(behind, S[l2, window], -np.inf).max(axis=1, initial=-np.inf)
    expert_rear = (np.abs(Rx[l2, window]) <= lanes.half[l2]) & (Sx[l2, window] < s_u) & (Sx[l2, window] > s_rear)
    if not expert_rear.any():
        return False
    has = np.isfinite(s_rear) & behind.any(axis=1)
    m = np.where(behind, S[l2, window], -np.inf).argmax(axis=1) if S.shape[2] else np.zeros(window.size, np.int64)
    v0 = desired_speed(params, m, lanes.limit[lane[window, m]])
    brake = idm(params, np.full(window.size, u), speed[window, m], v0, s_u - np.where(has, s_rear, 0.0),
                speed[window, u] * np.cos(heading[window, u] - heading[window, m]), np.ones(window.size, bool))
    return not (has & params.idm[m] & (brake < -params.max_braking[u])).any()


def possible_leaders(lane, tgt, S, Rl, U, lanes: Lanes, mob: np.ndarray):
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


def ego_ahead(Se, Re, S, U, used, lanes: Lanes) -> np.ndarray:
    """``(R, U)`` bool: the ego (``Se``/``Re (L, R, T)``) is ever on one of vehicle k's lanes, ahead within reach."""
    out = np.zeros((Se.shape[1], U.size), bool)
    for l in np.flatnonzero(used.any(axis=0)):
        g = Se[l][:, :, None] - S[l][None, :, U]  # (R, T, U)
        m = (np.abs(Re[l]) <= lanes.half[l])[:, :, None] & (g >= -1.0) & (g <= CANDIDATE_REACH)
        out |= m.any(axis=1) & used[:, l][None]
    return out


def mobil_roles(fire, lane, S, Rl, Se, Re, Sx, Rx, U, lanes: Lanes) -> np.ndarray:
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


