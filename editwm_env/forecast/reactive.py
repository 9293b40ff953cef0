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
   A try that never reaches the other lane in the shared future (more than :data:`TRY_OUT` out, then aborted or
   still under way at 4 s) is vetoed the same way; where the expert made it abort (the expert its new follower,
   nobody else behind who would brake too hard: :func:`~editwm_env.forecast.lane_model.aborted_by_expert`), the
   plans that do not veto it let it go on to the other lane, and in the plans that veto a try MOBIL looks again on
   the vehicle's timer (:func:`~editwm_env.forecast.lane_model.refirings`) and, once the ego no longer stops it,
   the change is made: the shared one delayed where it crossed, steered as highway-env steers where it did not.
4. **Lane changes a plan triggers.** A MOBIL driver (``enable_lane_change``, no route lane, ``POLITENESS`` 0) that
   keeps its lane in the shared future runs MOBIL when its own lane-change timer fires (every
   ``LANE_CHANGE_DELAY``, from the timer it has now), as in highway-env. Where plan r's ego is one of the road
   users MOBIL weighs there (the nearest ahead on its lane, the nearest ahead or behind on a side lane), or the
   expert is, the decision is taken in plan r's scene -- the incentive ``IDM(new front) - IDM(old front) >=
   LANE_CHANGE_MIN_ACC_GAIN``, the safety of the new follower (the ego as the new follower always vetoes) -- and
   where plan r's says change and the shared scene's does not, the vehicle steers to that lane from then on with
   highway-env's ``steering_control`` and bicycle (:func:`~editwm_env.forecast.lane_model.steer_to_lane`, at its
   speed then), and the vehicles behind it on that lane follow it.
5. **IDM car-following re-integrated** for the IDM vehicles within :data:`REACT_RADIUS` of the ego: at every
   0.1 s the leader is the nearest road user ahead on the vehicle's lane (and on its target lane during a lane
   change; highway-env takes the smaller acceleration) among the others and *the ego of plan r*, and the
   acceleration changes by ``IDM(plan r's scene) - IDM(shared scene with the expert ego)`` with
   highway-env's IDM (``IDMVehicle``: ``COMFORT_ACC_MAX``/``MIN``, ``DISTANCE_WANTED``, ``TIME_WANTED``, ``DELTA``,
   ``ACC_MAX``, each vehicle's ``target_speed`` under its lane's speed limit). Chains follow: a vehicle whose
   leader slowed in future r slows too.

An event's scripted vehicle (CutIn, SuddenBrake) applies the smaller of its script's and its IDM's acceleration with
MOBIL off: it is re-integrated for braking only (plan r's IDM can lower its shared acceleration, never raise it),
and its script's lane change is never vetoed. A vehicle whose IDM inputs never differ from the shared scene's keeps
the shared future exactly (bit for bit), so vehicles far from the ego, static obstacles and pruned ghosts are the
shared future's. What is not modelled: a plan's ego crashing (it keeps its plan; in highway-env both then slow
down together), the abort of a change a plan triggered, a second lane change of
the same vehicle, and crashes among the other vehicles that differ from the shared future's.
``benchmarks.forecast_fidelity`` measures it against ``exact``.
"""

from __future__ import annotations

import numpy as np
from highway_env.road.road import Road

from editwm_env.core.roadmap import RoadMap
from editwm_env.core.scene import ego_state_of
from editwm_env.core.tracker import DENSE_STEPS, SIM_DT, TrackerConfig, densify_plan, rollout
from editwm_env.forecast.base import ExpertPlan, Forecast, Forecaster
from editwm_env.forecast.exact import accel_in_force
from editwm_env.forecast.lane_model import (CANDIDATE_REACH, ON_LANE_MARGIN, SETTLED, TRY_OUT, Lanes,
                                            TrafficParams, desired_speed, ego_ahead, firing_states, idm, lane_changes,
                                            mobil_roles, possible_leaders, refirings, steer_to_lane,
                                            aborted_by_expert)

__all__ = ["ReactiveForecaster", "TrafficParams", "react", "track_plans", "REACT_RADIUS", "CANDIDATE_REACH",
           "ON_LANE_MARGIN", "SETTLED", "TRY_OUT"]

REACT_RADIUS = 200.0
"""[m] IDM vehicles this close to the ego now are re-integrated (farther ones keep the shared future); an oncoming
one also where it can meet the ego within the 4 s at both their speeds now (plus 10 m)."""


class _Scene:
    """The tables of one :func:`react` call -- the shared future in lane coordinates (``lane``, ``S``, ``Rl``,
    ``LH``), every plan's ego (``Se``, ``Re``) and the expert's (``Sx``, ``Rx``), the shared future's lane changes
    and vetoes, the MOBIL drivers a plan may make change lanes and everyone's possible leaders -- and the driver
    models evaluated on them: the IDM inputs of plan r's scene (:meth:`scene`), the IDM acceleration
    (:meth:`accel`) and MOBIL's decisions (:meth:`incentive_vetoes`, :meth:`may_change`, :meth:`mobil`,
    :meth:`choice`, :meth:`decide`). Only ``vetoes`` grows after construction (:meth:`incentive_vetoes`)."""

    def __init__(self, shared: Forecast, ego_states: np.ndarray, params: TrafficParams, lanes: Lanes,
                 U: np.ndarray):
        self.shared, self.ego_states, self.params, self.lanes, self.U = shared, ego_states, params, lanes, U
        T, M, R, nU = DENSE_STEPS, shared.num_objects, ego_states.shape[0], U.size
        self.T, self.M, self.R, self.nU = T, M, R, nU
        xy, hd, sp = shared.xy, shared.heading, shared.speed
        self.sp, self.hd = sp, hd
        lane, S, Rl, LH = lanes.closest(xy, hd)  # (T, M), (L, T, M) x 3
        Se, Re = lanes.map.local_all(ego_states[..., :2])  # (L, R, T)
        Sx, Rx = lanes.map.local_all(shared.expert_states[:, :2])  # (L, T)
        C = np.cos(hd[None] - LH)  # (L, T, M): how an object's own motion projects on each lane
        tgt, events, vetoes = lane_changes(lane, S, Rl, Se, Re, U, params, lanes)
        # MOBIL drivers that keep their lane in the shared future: a plan may make them change (the ego in front of
        # them is slow, or no longer blocks the lane they want); their lane-change timers fire as in highway-env
        mob = params.mobil[U].copy()
        mob[[e[0] for e in events]] = False
        fire = firing_states(params.timer[U], params.lc_delay[U], mob, T)  # (T, U)
        roles = mobil_roles(fire, lane, S, Rl, Se, Re, Sx, Rx, U, lanes)  # (R, U)
        mob &= roles.any(axis=0)
        cand, pad, used, side = possible_leaders(lane, tgt, S, Rl, U, lanes, mob)
        S_t, R_t, C_t = (np.ascontiguousarray(a.transpose(1, 0, 2)).reshape(T, -1) for a in (S, Rl, C))  # (T, L * M)
        Se_t, Re_t = (np.ascontiguousarray(a.transpose(2, 0, 1)).reshape(T, -1) for a in (Se, Re))  # (T, L * R)
        self.lane, self.S, self.Rl, self.LH, self.Se, self.Re, self.Sx, self.Rx = lane, S, Rl, LH, Se, Re, Sx, Rx
        self.tgt, self.events, self.vetoes, self.mob, self.fire, self.roles = tgt, events, vetoes, mob, fire, roles
        self.cand, self.pad_inf, self.used, self.side = cand, np.where(pad, np.inf, 0.0), used, side
        self.S_t, self.R_t, self.C_t, self.Se_t, self.Re_t, self.LM = S_t, R_t, C_t, Se_t, Re_t, S_t.shape[1]
        # MOBIL's pick in the shared scene at each firing of a vehicle that may change lanes in a plan (the expert
        # as the ego, no corrections: the same for every plan)
        self.shared_pick = np.full((T, nU), -1)
        t_e, k_e = np.nonzero(fire & mob[None])
        if t_e.size:
            z, z1 = np.zeros((t_e.size, cand.shape[1])), np.zeros(t_e.size)
            expert_ego = lambda l, t_, i: (Sx[l, t_], Rx[l, t_], shared.expert_states[t_, 3],  # noqa: E731
                                           shared.expert_states[t_, 2])
            self.shared_pick[t_e, k_e] = self.choice(t_e, k_e, lane[t_e, U[k_e]], (z, z1, z, z, z1, z1), expert_ego)

    @staticmethod
    def at(a_t: np.ndarray, t, idx: np.ndarray) -> np.ndarray:
        """``a_t[t].take(idx)`` for a state t, or per row for states ``t (P,)`` (``idx (P, ...)``)."""
        if np.ndim(t) == 0:
            return a_t[t].take(idx)
        return a_t.take(np.reshape(t, (-1,) + (1,) * (np.ndim(idx) - 1)) * a_t.shape[1] + idx)

    def scene(self, t, l_q, uu, cc, padv, ds_c, ds_u, dv_c, dr_c, s_e, r_e, v_e, h_e):
        """IDM inputs at state t (or per row, states ``t (P,)``) of vehicles ``uu (P,)`` on lanes ``l_q (P,)``,
        candidates ``cc (P, C)`` and the ego (``s_e, r_e`` on that lane, speed ``v_e``, heading ``h_e``, each (P,)),
        with the plan's corrections ``ds_c, dv_c, dr_c (P, C)``, ``ds_u (P,)`` -> gap [m] (inf: none), front speed
        along the vehicle [m/s], has front, the front is the ego; all (P,)."""
        S_t, R_t, C_t, sp, hd, M, LM = self.S_t, self.R_t, self.C_t, self.sp, self.hd, self.M, self.LM
        lanes = self.lanes
        fc = l_q[:, None] * M + cc
        fu = l_q * M + uu
        if np.ndim(t) == 0:  # one state: its rows
            S_r, R_r, C_r, sp_r, hd_r, ob = S_t[t], R_t[t], C_t[t], sp[t], hd[t], 0
        else:  # a state per row: flat indices
            S_r, R_r, C_r, sp_r, hd_r, ob = S_t, R_t, C_t, sp, hd, t * M
            fc, fu = fc + (t * LM)[:, None], fu + t * LM
        c_c = C_r.take(fc)
        s_self = S_r.take(fu) + ds_u * C_r.take(fu)
        half = lanes.half[l_q]
        s_c = S_r.take(fc) + ds_c * c_c  # the candidates; the ego beats the nearest of them only when nearer
        ok = (np.abs(R_r.take(fc) + dr_c * c_c + padv) <= half[:, None]) & (s_c >= s_self[:, None])
        d = np.where(ok, s_c - s_self[:, None], np.inf)
        jc = d.argmin(axis=1)
        rows = np.arange(jc.size)
        gap_c = d[rows, jc]
        d_e = np.where((np.abs(r_e) <= half) & (s_e >= s_self), s_e - s_self, np.inf)
        ego = d_e < gap_c
        gap = np.where(ego, d_e, gap_c)
        obj = cc[rows, jc]
        v_f = np.where(ego, v_e, sp_r.take(obj + ob) + dv_c[rows, jc])
        h_f = np.where(ego, h_e, hd_r.take(obj + ob))
        has = np.isfinite(gap)
        return gap, np.where(has, v_f * np.cos(h_f - hd_r.take(uu + ob)), 0.0), has, ego & has

    def accel(self, uu, l_cur, cur, v, changing, tgt_inputs=None):
        """IDMVehicle.act's acceleration: the IDM on the current lane, the smaller with the target lane's for the
        rows ``changing`` (int indices; ``tgt_inputs`` are theirs alone), clipped to ACC_MAX."""
        params, lanes = self.params, self.lanes
        v0 = desired_speed(params, uu, lanes.limit[l_cur])
        a = idm(params, uu, v, v0, *cur[:3])
        if changing.size:
            u_c = uu[changing]
            a[changing] = np.minimum(a[changing], idm(params, u_c, v[changing], v0[changing], *tgt_inputs[:3]))
        return np.minimum(np.maximum(a, -params.acc_max[uu]), params.acc_max[uu])  # np.clip's values

    def incentive_vetoes(self) -> None:
        """MOBIL's incentive with the ego: where the plan's ego (or, in the shared future, the expert) is the
        vehicle's front on its lane or on the target lane when it decided, the change happens in plan r only if it
        still gains LANE_CHANGE_MIN_ACC_GAIN (POLITENESS is 0 in highway-env); the refusals join ``vetoes``."""
        U, R, cand, pad_inf, events, vetoes = self.U, self.R, self.cand, self.pad_inf, self.events, self.vetoes
        Se_t, Re_t, Sx, Rx, sp = self.Se_t, self.Re_t, self.Sx, self.Rx, self.sp
        shared, ego_states, params, lanes, scene = self.shared, self.ego_states, self.params, self.lanes, self.scene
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
            v, v0 = sp[td, U[k]], desired_speed(params, U[k], lanes.limit[l1])
            gain = idm(params, U[k], v, v0, *ins[1][:3]) - idm(params, U[k], v, v0, *ins[0][:3])
            refuse = ego_front & (gain < params.min_gain[U[k]])
            if refuse.any():
                vetoes.append((k, l1, np.where(refuse, td, -1)))

    def may_change(self, r: int, k: int, t: int, l1: int, l2: int) -> bool:
        """MOBIL for vehicle k at state t in plan r, where only the ego differs from the shared decision: not
        when the ego would be the new follower on l2, nor when the ego in front takes the gain away."""
        U, S, Rl, Se, Re, sp = self.U, self.S, self.Rl, self.Se, self.Re, self.sp
        cand, pad_inf, ego_states, params, lanes, scene = (self.cand, self.pad_inf, self.ego_states, self.params,
                                                           self.lanes, self.scene)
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
        v, v0 = sp[t, u], desired_speed(params, u, lanes.limit[l1])
        return bool(idm(params, u, v, v0, *ins[1][:3]) - idm(params, u, v, v0, *ins[0][:3]) >= params.min_gain[u])

    def mobil(self, t, uu, kk, l1, l2, corr, s_e, r_e, v_e, h_e, self_a):
        """IDMVehicle.mobil (no route, POLITENESS 0) at state t (or per row) for vehicles ``uu`` (``kk`` in U) from
        lane l1 to its side lane l2, the ego at ``s_e, r_e`` on l2 with speed ``v_e``, heading ``h_e``, the plan's
        corrections ``corr`` as in ``scene``, ``self_a`` the vehicle's IDM on l1: does it change? The new follower
        is the ego or the nearest other road user behind on l2 at its shared position."""
        S_t, R_t, C_t, S, Rl, sp, hd, M = self.S_t, self.R_t, self.C_t, self.S, self.Rl, self.sp, self.hd, self.M
        lane, cand, pad_inf, shared, params, lanes = (self.lane, self.cand, self.pad_inf, self.shared, self.params,
                                                      self.lanes)
        ds_c, ds_u, dv_c, dr_c, dv_u, dr_u = corr
        v = sp[t, uu] + dv_u
        v0 = desired_speed(params, uu, lanes.limit[l1])
        s2 = self.at(S_t, t, l2 * M + uu) + ds_u * self.at(C_t, t, l2 * M + uu)
        r2 = self.at(R_t, t, l2 * M + uu) + dr_u
        reach = (~lanes.forbidden[l2] & (np.abs(r2) <= 2 * lanes.width[l2]) & (s2 >= 0)
                 & (s2 < lanes.length[l2] + 5.0) & (np.abs(v) >= 1))  # is_reachable_from, and only while moving
        front = self.scene(t, l2, uu, cand[kk], pad_inf[kk], ds_c, ds_u, dv_c, dr_c, s_e, r_e, v_e, h_e)
        gain = idm(params, uu, v, v0, *front[:3]) - self_a
        s_o = S[l2, t]  # (n, M)
        behind = ((np.abs(Rl[l2, t]) <= lanes.half[l2][:, None]) & (s_o < s2[:, None])
                  & (np.arange(M)[None] != uu[:, None]))
        s_rear = np.where(behind, s_o, -np.inf).max(axis=1, initial=-np.inf)
        m = np.where(behind, s_o, -np.inf).argmax(axis=1) if M else np.zeros(uu.size, np.int64)
        ego_rear = (np.abs(r_e) <= lanes.half[l2]) & (s_e < s2) & (s_e > s_rear)
        other = np.isfinite(s_rear) & ~ego_rear & (shared.kind[m] == 0)
        v_m = np.where(ego_rear, v_e, sp[t, m])
        v0_m = np.where(ego_rear, 0.0, desired_speed(params, m, lanes.limit[lane[t, m]]))
        h_m = np.where(ego_rear, h_e, hd[t, m])
        brake = idm(params, uu, v_m, v0_m, s2 - np.where(ego_rear, s_e, s_rear), v * np.cos(hd[t, uu] - h_m),
                     np.ones(uu.size, bool))
        unsafe = (ego_rear | other) & (brake < -params.max_braking[uu])
        return reach & ~unsafe & ~(gain < params.min_gain[uu])

    def choice(self, t, kk, l1, corr, ego) -> np.ndarray:
        """Per row, the side lane MOBIL picks at state t (or per row) for vehicles ``kk`` (in U) on lanes l1 with
        the corrections ``corr``: RoadNetwork.side_lanes' order, the last lane accepted; -1 for none. ``ego(l, t,
        i)`` gives the ego's (s, r, speed, heading) on lanes l for rows i."""
        U, sp, cand, pad_inf, params, lanes = self.U, self.sp, self.cand, self.pad_inf, self.params, self.lanes
        uu, n = U[kk], kk.size
        ds_c, ds_u, dv_c, dr_c, dv_u, dr_u = corr
        v0 = desired_speed(params, uu, lanes.limit[l1])
        cur = self.scene(t, l1, uu, cand[kk], pad_inf[kk], ds_c, ds_u, dv_c, dr_c, *ego(l1, t, np.arange(n)))
        self_a = idm(params, uu, sp[t, uu] + dv_u, v0, *cur[:3])
        two = lambda x: np.concatenate([x, x])  # noqa: E731 -- both side lanes at once
        t2 = t if np.ndim(t) == 0 else two(t)
        l2 = lanes.sides[l1].T.ravel()  # every row's side 0, then its side 1
        ok = l2 >= 0
        l2 = np.where(ok, l2, two(l1))
        yes = ok & self.mobil(t2, two(uu), two(kk), two(l1), l2, tuple(two(x) for x in corr),
                              *ego(l2, t2, two(np.arange(n))), two(self_a))
        l2, yes = l2.reshape(2, n), yes.reshape(2, n)
        return np.where(yes[1], l2[1], np.where(yes[0], l2[0], -1))

    def decide(self, t, kk, rr, l1, corr) -> np.ndarray:
        """MOBIL's decision at state t (or per row) for vehicles ``kk`` (in U) on lanes l1 in plan ``rr``'s scene
        (corrections ``corr``), where the shared scene's (the expert as the ego, no corrections) keeps the lane:
        the side lane it changes to, else -1."""
        Se_t, Re_t, R, ego_states = self.Se_t, self.Re_t, self.R, self.ego_states
        plan_ego = lambda l, t_, i: (self.at(Se_t, t_, l * R + rr[i]), self.at(Re_t, t_, l * R + rr[i]),  # noqa: E731
                                     ego_states[rr[i], t_, 3], ego_states[rr[i], t_, 2])
        return np.where(self.shared_pick[t, kk] >= 0, -1, self.choice(t, kk, l1, corr, plan_ego))


def react(shared: Forecast, ego_states: np.ndarray, params: TrafficParams, lanes: Lanes,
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
    # within `radius` of the ego now, or oncoming and able to meet it within the horizon at both speeds
    horizon = (T - 1) * SIM_DT
    oncoming = np.cos(hd[0] - ego_states[0, 0, 2]) < 0
    reach = np.where(oncoming, np.maximum(radius, (abs(ego_states[0, 0, 3]) + np.abs(sp[0])) * horizon + 10.0), radius)
    near = (np.hypot(*(xy[0] - ego_states[0, 0, :2]).T) <= reach) if M else np.zeros(0, bool)
    U = np.flatnonzero((params.idm | params.scripted) & (shared.kind == 0) & ~pruned & near)
    if U.size == 0:
        return result()
    nU, ts = U.size, np.arange(T)
    sc = _Scene(shared, ego_states, params, lanes, U)
    sc.incentive_vetoes()
    lane, S, Rl, LH, Se, Re, Sx, Rx = sc.lane, sc.S, sc.Rl, sc.LH, sc.Se, sc.Re, sc.Sx, sc.Rx
    tgt, events, vetoes, mob, fire, roles = sc.tgt, sc.events, sc.vetoes, sc.mob, sc.fire, sc.roles
    cand, pad_inf, used, side, Se_t, Re_t = sc.cand, sc.pad_inf, sc.used, sc.side, sc.Se_t, sc.Re_t
    scene, accel, decide, may_change = sc.scene, sc.accel, sc.decide, sc.may_change

    # -- the (plan, vehicle) pairs that can differ from the shared future: the plan's or the expert's ego is ever
    # a possible leader, a lane change is vetoed, or (chains) a possible leader is such a vehicle
    active = ego_ahead(Se, Re, S, U, used, lanes) | ego_ahead(Sx[:, None], Rx[:, None], S, U, used, lanes)
    dR = np.zeros((R, T, M))  # lateral correction [m] of a vetoed lane change
    lane_q_all = np.repeat(lane[None][:, :, U], R, axis=0)  # (R, T, U)
    tgt_q_all = np.repeat(tgt[None], R, axis=0)
    first: dict[int, tuple] = {}  # k -> (l1, first vetoed state per plan)
    for k, l1, ta in vetoes:
        if k in first:
            old = first[k][1]
            ta = np.where((old >= 0) & ((ta < 0) | (old < ta)), old, ta)
        first[k] = (l1, ta)
    changes = {k: (l2, first, td, crosses) for k, _, l2, first, td, _, crosses in events}
    # along the lane [m] per sub-step that each vehicle's heading off its lane costs it in the shared future
    lost = sp * (1 - np.cos(hd - LH[lane, ts[:, None], np.arange(M)[None]])) * SIM_DT  # (T, M)
    gained = np.zeros((R, T, nU))  # ... that a vetoed change does not lose
    complete_at = np.full((R, nU), -1)  # the state a try that never crossed in the shared future goes on from
    for k, (l1, ta) in first.items():
        u = U[k]
        l2, first_decision, td, crosses = changes[k]
        for r in np.flatnonzero(ta >= 0):
            after = ts >= ta[r]
            lane_q_all[r, after, k] = tgt_q_all[r, after, k] = l1
            back = Rl[l1, ta[r], u] * np.exp(-(ts[after] - ta[r]) * SIM_DT / params.tau_back[u])
            dR[r, after, u] = back - Rl[l1, after, u]
            gained[r, after, k] = lost[after, u]
            active[r, k] = True
            # MOBIL looks again every LANE_CHANGE_DELAY: the change starts over (the shared one, delayed) once
            # plan r's ego neither is the new follower nor takes the gain away (a try that never crossed in the
            # shared future has no crossing to replay: its change is steered as highway-env steers, from then on)
            for t2 in refirings(params.lc_delay[u], first_decision, T):
                if t2 <= ta[r] or abs(back[t2 - ta[r]]) > 0.3 or not may_change(r, k, t2, l1, l2):
                    continue
                if not crosses:
                    complete_at[r, k] = t2
                    break
                later = ts >= t2
                src = np.minimum(ts[later] - (t2 - td), T - 1)  # the crossing try, from t2 on (the last state held)
                lane_q_all[r, later, k], tgt_q_all[r, later, k] = lane[src, u], tgt[src, k]
                dR[r, later, u] = Rl[l1, src, u] - Rl[l1, later, u]
                gained[r, later, k] = 0.0
                break
    # a try that the expert made a TrafficVehicle abort in the shared future (the expert its new follower there, no
    # one else who would brake too hard) goes on to the other lane in every plan that does not veto it
    for k, l1, l2, _, td, tc, crosses in events:
        window = np.arange(td, min(tc + 1, T))
        if not crosses and params.abort[U[k]] and aborted_by_expert(U[k], l2, window, lane, S, Rl, Sx, Rx, sp, hd,
                                                                   params, lanes):
            plans = first[k][1] < 0 if k in first else np.ones(R, bool)
            complete_at[plans, k] = td
    active |= complete_at >= 0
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
    changers |= complete_at >= 0
    active = closure(active | changers, changers)
    r_q, k_q = np.nonzero(active)
    if r_q.size == 0:
        return result()
    u_q, c_q = U[k_q], cand[k_q]  # (Q,), (Q, C)
    lane_q, tgt_q = lane_q_all[r_q, :, k_q], tgt_q_all[r_q, :, k_q]  # (Q, T)
    rc = r_q[:, None] * M + c_q  # flat (plan, object) of the candidates
    ru = r_q * M + u_q

    ds, dv = np.zeros(R * M), np.zeros(R * M)  # flat (plan, object) corrections: along the lane [m], speed [m/s]
    dR_flat = dR.transpose(1, 0, 2).reshape(T, R * M)
    out_ds, out_dv = np.zeros((r_q.size, T)), np.zeros((r_q.size, T))
    fire_q = fire[:, k_q].T & may[r_q, k_q][:, None]  # (Q, T)
    h_over = np.full((r_q.size, T), np.nan)  # the heading of a vehicle changing lanes as a plan made it
    triggered = np.zeros(r_q.size, bool)
    ds_step = gained[r_q, :, k_q]  # along the lane [m] per sub-step: a vetoed change's gain, a triggered one's loss
    complete_q = complete_at[r_q, k_q]  # (Q,) the state an aborted try goes on from, -1: none
    scripted_q = params.scripted[u_q]
    complete_l2 = {k: l2 for k, _, l2, *_ in events}

    def change(t, i, l2, dr_u, dv_u) -> None:
        """Pairs ``i`` start a lane change to ``l2`` at state t (lateral correction ``dr_u``, speed correction
        ``dv_u`` now): highway-env's steering (:func:`steer_to_lane`) from t on."""
        uu, rr, l1 = u_q[i], r_q[i], lane_q[i, t]
        triggered[i] = True
        tgt_q[i, t:] = l2[:, None]
        r_sim, h_sim, short = steer_to_lane(params, uu, Rl[l2, t, uu] + dr_u, hd[t, uu] - LH[l2, t, uu],
                                            sp[t, uu] + dv_u, shared.length[uu], T - 1 - t)
        ds_step[i, t:T - 1] = short + lost[t:T - 1, uu].T  # its own heading's cost instead of the shared one's
        later = ts[t + 1:]
        corr_r = r_sim[:, 1:] - Rl[l2[:, None], later[None], uu[:, None]]
        dR[rr[:, None], later[None], uu[:, None]] = corr_r
        dR_flat[later[None], (rr * M + uu)[:, None]] = corr_r
        l1_in_l2 = (Rl[l2, t, uu] - Rl[l1, t, uu])[:, None]  # l1's centreline in l2's frame
        lane_q[i[:, None], later[None]] = np.where(np.abs(r_sim[:, 1:]) < np.abs(r_sim[:, 1:] - l1_in_l2),
                                                   l2[:, None], lane_q[i[:, None], later[None]])
        h_over[i[:, None], later[None]] = LH[l2[:, None], later[None], uu[:, None]] + h_sim[:, 1:]

    a_shared_all = (sp[1:] - sp[:-1]) / SIM_DT  # (T - 1, M) what highway-env applied
    # the shared scene (the expert is the ego) of every vehicle of U at every state, in one batch: (T - 1, U) each
    t_a, k_a = np.repeat(ts[:-1], nU), np.tile(np.arange(nU), T - 1)
    u_a, z_a = U[k_a], np.zeros((k_a.size, cand.shape[1]))
    x_all = lambda l: scene(t_a, l, u_a, cand[k_a], pad_inf[k_a], z_a, z_a[:, 0], z_a, z_a,  # noqa: E731
                            Sx[l, t_a], Rx[l, t_a], shared.expert_states[t_a, 3], shared.expert_states[t_a, 2])
    lc_a, lt_a = lane[t_a, u_a], tgt[t_a, k_a]
    sh_cur_a = x_all(lc_a)
    ch_a = np.flatnonzero(lt_a != lc_a)
    sh_tgt_a = x_all(lt_a)
    a_sh_a = accel(u_a, lc_a, sh_cur_a, sp[t_a, u_a], ch_a, tuple(x[ch_a] for x in sh_tgt_a))
    sh_cur_a, sh_tgt_a = ([x.reshape(T - 1, nU) for x in y] for y in (sh_cur_a, sh_tgt_a))
    a_sh_a = a_sh_a.reshape(T - 1, nU)
    for t in range(T - 1):
        lc, lt = lane[t, U], tgt[t]
        sh_changing = lt != lc
        sh_cur = [x[t] for x in sh_cur_a]
        sh_tgt = [x[t] for x in sh_tgt_a] if sh_changing.any() else None
        a_sh = a_sh_a[t]
        # plan r's scene, for the active pairs
        lcq, ltq = lane_q[:, t], tgt_q[:, t]
        ds_c, dv_c, dr_c = ds.take(rc), dv.take(rc), dR_flat[t].take(rc)
        ds_u, dv_u = ds.take(ru), dv.take(ru)
        ve_q, he_q = ego_states[r_q, t, 3], ego_states[r_q, t, 2]
        p_in = lambda l, i=slice(None): scene(  # noqa: E731 -- rows i of the pairs on lanes l (of those rows)
            t, l, u_q[i], c_q[i], pad_inf[k_q[i]], ds_c[i], ds_u[i], dv_c[i], dr_c[i],
            Se_t[t].take(l * R + r_q[i]), Re_t[t].take(l * R + r_q[i]), ve_q[i], he_q[i])
        pr_cur = p_in(lcq)
        c = np.flatnonzero(complete_q == t)
        if c.size:  # an aborted try goes on
            change(t, c, np.array([complete_l2[k] for k in k_q[c]]), dR_flat[t].take(ru[c]), dv_u[c])
            ltq = tgt_q[:, t]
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
        ch = np.flatnonzero(pr_changing)
        pr_tgt = p_in(ltq[ch], ch) if ch.size else None  # the target lane's inputs, for the changing pairs only
        a_pr = accel(u_q, lcq, pr_cur, sp[t, u_q] + dv_u, ch, pr_tgt)
        # unchanged inputs leave the shared acceleration exactly as it was (where neither the pair nor the shared
        # vehicle changes lanes the target lane's inputs are the current lane's)
        same = (lcq == lc[k_q]) & (ltq == lt[k_q]) & (ds_u == 0) & (dv_u == 0) & (dR_flat[t].take(ru) == 0)
        same &= (pr_cur[0] == sh_cur[0][k_q]) & (pr_cur[1] == sh_cur[1][k_q]) & (pr_cur[2] == sh_cur[2][k_q])
        if pr_tgt is None or sh_tgt is None:
            same &= ~(pr_changing if pr_tgt is not None else sh_changing[k_q])
        else:
            k_c = k_q[ch]
            same[ch] &= (pr_tgt[0] == sh_tgt[0][k_c]) & (pr_tgt[1] == sh_tgt[1][k_c]) & (pr_tgt[2] == sh_tgt[2][k_c])
        a_s = a_shared_all[t, u_q]
        lim = params.acc_max[u_q]
        a_r = a_s + a_pr - a_sh[k_q]  # the shared acceleration with plan r's IDM difference
        # an event's vehicle applies min(its script's, its IDM's): where the script bound it (a_s below the IDM),
        # plan r's IDM can only lower it; where the IDM did, it follows plan r's IDM down, never above a_s
        a_r = np.where(scripted_q, np.minimum(a_s, a_pr + np.maximum(0.0, a_s - a_sh[k_q])), a_r)
        da = np.where(same, 0.0, np.minimum(np.maximum(a_r, -lim), lim) - a_s)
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
        self._lanes: tuple | None = None  # (network, Lanes) of the current scene

    def reset(self) -> None:
        self._lanes = None

    def lanes_of(self, network) -> Lanes:
        if self._lanes is None or self._lanes[0] is not network:
            limits = []
            for a, tos in network.graph.items():
                for b, group in tos.items():
                    limits += [np.inf if ln.speed_limit is None else float(ln.speed_limit) for ln in group]
            self._lanes = (network, Lanes(RoadMap.from_network(network), np.array(limits)))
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
