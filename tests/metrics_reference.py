"""A slow, obviously-correct reference of the proxy EPDMS (the scene builders the metrics tests share are in
tests/metrics_scenes.py and re-exported here).

The reference scores one plan at a time with plain Python loops over states, objects and lanes. It reads lanes
from highway-env's own lane objects (not :class:`~editwm_env.core.roadmap.RoadMap`), tests overlaps by projecting
polygon corners on edge normals (no shapely), follows NAVSIM's per-time-step loops with explicit ignore lists for
NC and TTC, and fits Savitzky-Golay polynomials with ``np.polyfit`` point by point. Only the tracker (the system
under simulation, not the metric) is shared with the vectorised implementation.
"""

from __future__ import annotations

import math

import numpy as np
from highway_env.road.road import RoadNetwork

from editwm_env.forecast import Forecast
from editwm_env.core.frames import pose_ego_to_world
from editwm_env.metrics import MetricConfig
from editwm_env.core.tracker import DENSE_STEPS, SIM_DT, TrackerConfig, densify_plan, rollout

from metrics_scenes import (  # noqa: F401  (re-exported: the tests import them from here)
    two_way_network,
    straight_network,
    constant_velocity,
    straight_states,
    make_forecast,
    vehicle,
    history_for,
    lateral_plan,
)

NAMES = ("NC", "DAC", "DDC", "TL", "EP", "TTC", "LK", "HC", "EC")


# =====================================================================================================================
# the reference metric
# =====================================================================================================================
def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _corners(x: float, y: float, h: float, length: float, width: float) -> list[tuple[float, float]]:
    c, s = math.cos(h), math.sin(h)
    pts = []
    for lon, lat in (
        (length / 2, -width / 2),
        (length / 2, width / 2),
        (-length / 2, width / 2),
        (-length / 2, -width / 2),
    ):
        pts.append((x + c * lon - s * lat, y + s * lon + c * lat))
    return pts


def _axes(poly: list[tuple[float, float]]) -> list[tuple[float, float]]:
    axes = []
    n = len(poly)
    for i in range(n):
        (x0, y0), (x1, y1) = poly[i], poly[(i + 1) % n]
        ex, ey = x1 - x0, y1 - y0
        axes.append((-ey, ex))
        if n == 2:
            axes.append((ex, ey))
    return axes


def convex_overlap(p: list, q: list) -> bool:
    """Separating-axis test of two convex polygons (lists of corners; a 2-point list is a segment). Touching
    counts as overlapping."""
    for ax, ay in _axes(p) + _axes(q):
        pp = [x * ax + y * ay for x, y in p]
        qq = [x * ax + y * ay for x, y in q]
        if max(pp) < min(qq) or max(qq) < min(pp):
            return False
    return True


def swept_overlap(p: list, q: list, disp: tuple[float, float]) -> bool:
    """highway-env's "will intersect" test (``utils.are_polygons_intersecting``) of convex polygons ``p``, ``q``
    with ``disp`` = p's displacement minus q's: on every edge normal of p and q, p's projection stretched by the
    displacement's projection meets q's. Touching counts."""
    for ax, ay in _axes(p) + _axes(q):
        pp = [x * ax + y * ay for x, y in p]
        qq = [x * ax + y * ay for x, y in q]
        d = disp[0] * ax + disp[1] * ay
        if max(pp) + max(d, 0.0) < min(qq) or max(qq) < min(pp) + min(d, 0.0):
            return False
    return True


def _lanes(network: RoadNetwork) -> list:
    return [lane for tos in network.graph.values() for ids in tos.values() for lane in ids]


def _in_lane(lane, x: float, y: float) -> bool:
    lon, lat = lane.local_coordinates(np.array([x, y]))
    return abs(lat) <= lane.width_at(lon) / 2 and 0.0 <= lon <= lane.length


def _bearing(ex: float, ey: float, eh: float, ox: float, oy: float) -> float:
    return abs(math.degrees(_wrap(math.atan2(oy - ey, ox - ex) - eh)))


def savgol_reference(y: np.ndarray, window: int, order: int, deriv: int, dt: float) -> np.ndarray:
    """scipy's ``savgol_filter(mode="interp")`` by fitting a polynomial around every sample with ``np.polyfit``."""
    T = len(y)
    w = min(window, T if T % 2 else T - 1)
    half = w // 2
    out = np.empty(T)
    for i in range(T):
        lo = 0 if i < half else (T - w if i >= T - half else i - half)
        idx = np.arange(lo, lo + w)
        coef = np.polyfit((idx - i) * dt, y[idx], order)
        out[i] = np.polyval(np.polyder(coef, deriv), 0.0) if deriv else np.polyval(coef, 0.0)
    return out


def _comfort(series: np.ndarray, cfg: MetricConfig) -> dict:
    v = series[:, 3]
    psi = np.unwrap(series[:, 2])
    a_lon = savgol_reference(v, cfg.sg_raw_window, 2, 1, cfg.dt)
    a_lat = v * savgol_reference(psi, cfg.sg_raw_window, 2, 1, cfg.dt)
    a_mag = np.array([math.hypot(a, b) for a, b in zip(a_lon, a_lat)])
    sm = lambda z: savgol_reference(z, cfg.sg_accel_window, cfg.sg_accel_order, 0, cfg.dt)  # noqa: E731
    d1 = lambda z: savgol_reference(z, cfg.sg_deriv_window, cfg.sg_deriv_order, 1, cfg.dt)  # noqa: E731
    return dict(
        lon_accel=sm(a_lon),
        lat_accel=sm(a_lat),
        accel=sm(a_mag),
        jerk=d1(a_mag),
        lon_jerk=d1(a_lon),
        yaw_rate=d1(psi),
        yaw_accel=savgol_reference(psi, cfg.sg_deriv_window, cfg.sg_second_deriv_order, 2, cfg.dt),
    )


def reference_row(
    states: np.ndarray,
    forecast: Forecast,
    network: RoadNetwork,
    history: np.ndarray,
    prev_states: np.ndarray | None,
    cfg: MetricConfig,
) -> dict:
    """Every component but EP of one simulated plan ``states (41, 4)``."""
    T = states.shape[0]
    lanes = _lanes(network)
    L, W = cfg.ego_length, cfg.ego_width
    M = forecast.num_objects
    corners = [_corners(*states[t, :3], L, W) for t in range(T)]
    in_lane = [[[_in_lane(lane, *pt) for pt in corners[t]] for lane in lanes] for t in range(T)]
    off_road = [any(not any(in_lane[t][j][c] for j in range(len(lanes))) for c in range(4)) for t in range(T)]
    straddling = [not any(all(in_lane[t][j]) for j in range(len(lanes))) for t in range(T)]

    # NC: NAVSIM's loop over time with an ignore list
    nc, ignored_at = 1.0, {}
    for t in range(T):
        x, y, h, v = states[t]
        for m in range(M):
            if m in ignored_at:
                continue
            ox, oy = forecast.xy[t, m]
            obj = _corners(ox, oy, forecast.heading[t, m], forecast.length[m], forecast.width[m])
            if cfg.contact_rule == "highway_env":  # highway-env's pre-check, then its swept test over 0.1 s
                om, vm = forecast.heading[t, m], forecast.speed[t, m]
                disp = ((v * math.cos(h) - vm * math.cos(om)) * cfg.dt, (v * math.sin(h) - vm * math.sin(om)) * cfg.dt)
                reach = math.hypot(L, W) / 2 + math.hypot(forecast.length[m], forecast.width[m]) / 2 + v * cfg.dt
                touches = lambda a, b: swept_overlap(a, b, disp)  # noqa: E731
                if math.hypot(ox - x, oy - y) > reach + 1e-6 or not touches(corners[t], obj):
                    continue
            else:
                touches = convex_overlap
                if not touches(corners[t], obj):
                    continue
            static = forecast.kind[m] == 1
            front = [corners[t][0], corners[t][1]]
            if v <= cfg.stopped_speed_threshold:
                fault = False
            elif static or forecast.speed[t, m] <= cfg.stopped_speed_threshold:
                fault = True
            elif _bearing(x, y, h, ox, oy) > cfg.behind_angle:
                fault = False
            elif touches(front, obj):
                fault = True
            else:
                fault = straddling[t]
            if fault:
                nc = min(nc, cfg.static_collision_value if static else 0.0)
            else:
                ignored_at[m] = t

    # TTC: NAVSIM's loop over (state, projection) with its own ignore list, plus NC's from the contact on
    ttc, ttc_ignored = 1.0, set()
    for i in range(cfg.ttc_num_states):
        x, y, h, v = states[i]
        for step in cfg.ttc_steps:
            dt = step * cfg.dt
            proj = _corners(x + math.cos(h) * v * dt, y + math.sin(h) * v * dt, h, L, W)
            for m in range(M):
                if forecast.kind[m] != 0:
                    continue
                ox, oy = forecast.xy[i + step, m]
                obj = _corners(ox, oy, forecast.heading[i + step, m], forecast.length[m], forecast.width[m])
                if not convex_overlap(proj, obj):
                    continue
                if m in ttc_ignored or (m in ignored_at and ignored_at[m] <= i) or v < cfg.ttc_stopped_speed_threshold:
                    continue
                b = _bearing(x, y, h, ox, oy)
                if b < cfg.ahead_angle or (straddling[i] and not b > cfg.behind_angle):
                    ttc = 0.0
                else:
                    ttc_ignored.add(m)

    dac = 0.0 if any(off_road) else 1.0

    # DDC
    def oncoming(t):
        x, y, h = states[t, :3]
        for lane in lanes:
            lon, _ = lane.local_coordinates(np.array([x, y]))
            if _in_lane(lane, x, y) and abs(_wrap(lane.heading_at(lon) - h)) >= math.pi / 2:
                return True
        return False

    steps = [math.hypot(*(states[t, :2] - states[t - 1, :2])) if oncoming(t) else 0.0 for t in range(1, T)]
    w = cfg.ddc_window_steps
    worst = max(sum(steps[j : j + w]) for j in range(len(steps) - w + 1))
    ddc = 1.0 if worst < cfg.ddc_compliance_threshold else (0.5 if worst < cfg.ddc_violation_threshold else 0.0)

    # LK
    run = best = 0
    for t in range(T):
        d = math.inf
        for lane in lanes:
            lon, lat = lane.local_coordinates(states[t, :2])
            if 0.0 <= lon <= lane.length:
                d = min(d, abs(lat))
        run = run + 1 if d > cfg.lane_keeping_deviation_limit else 0
        best = max(best, run)
    lk = 0.0 if best >= cfg.lane_keeping_window else 1.0

    # HC
    n = cfg.history_steps
    sig = _comfort(np.concatenate([history[-n - 1 : -1], states]), cfg)
    hc_ok = all(
        cfg.min_lon_accel < sig["lon_accel"][t] < cfg.max_lon_accel
        and abs(sig["lat_accel"][t]) < cfg.max_abs_lat_accel
        and abs(sig["jerk"][t]) < cfg.max_abs_jerk
        and abs(sig["lon_jerk"][t]) < cfg.max_abs_lon_jerk
        and abs(sig["yaw_rate"][t]) < cfg.max_abs_yaw_rate
        and abs(sig["yaw_accel"][t]) < cfg.max_abs_yaw_accel
        for t in range(len(sig["lon_accel"]))
    )

    # EC
    ec = 1.0
    if prev_states is not None:
        k = cfg.ec_overlap_shift
        a, b = _comfort(states[: T - k], cfg), _comfort(prev_states[k:], cfg)
        bounds = dict(
            accel=cfg.ec_max_accel_rms,
            jerk=cfg.ec_max_jerk_rms,
            yaw_rate=cfg.ec_max_yaw_rate_rms,
            yaw_accel=cfg.ec_max_yaw_accel_rms,
        )
        for f, bound in bounds.items():
            rms = math.sqrt(sum((p - q) ** 2 for p, q in zip(a[f], b[f])) / len(a[f]))
            if rms > bound:
                ec = 0.0
    return dict(NC=nc, DAC=dac, DDC=ddc, TL=1.0, TTC=ttc, LK=lk, HC=1.0 if hc_ok else 0.0, EC=ec)


def reference_progress_lane(network: RoadNetwork, ego_state: np.ndarray):
    """The lane of :func:`editwm_env.metrics.progress.progress_lane`, chosen with a loop over highway-env lanes."""
    best, best_cost = None, math.inf
    for lane in _lanes(network):
        lon, lat = lane.local_coordinates(np.asarray(ego_state[:2]))
        cost = abs(lat) + max(0.0, -lon) + max(0.0, lon - lane.length)
        if abs(_wrap(lane.heading_at(lon) - ego_state[2])) >= math.pi / 2:
            cost += 1e6
        if abs(lat) > lane.width_at(lon) / 2:
            cost += 1e3
        if cost < best_cost:
            best, best_cost = lane, cost
    return best


def reference_scores(
    plans_ego,
    ego_state,
    history,
    forecast,
    network,
    cfg=MetricConfig(),
    tracker_cfg=TrackerConfig(),
    prev_states=None,
    extra_plans_ego=None,
) -> dict:
    """Reference of :func:`editwm_env.metrics.score_plans`, one plan at a time.

    Returns dict with ``raw``/``filtered`` (R, 9) and ``epdms``/``epdms_raw`` (R,) over rows [candidates, expert,
    extras], and ``states`` (R, 41, 4).
    """
    plans_ego = np.asarray(plans_ego, dtype=np.float64)
    extra = np.zeros((0, 8, 3)) if extra_plans_ego is None else np.asarray(extra_plans_ego, dtype=np.float64)
    K = len(plans_ego)
    rows = [pose_ego_to_world(p, ego_state[:2], ego_state[2]) for p in plans_ego]
    rows.append(forecast.expert_plan_world())
    rows += [pose_ego_to_world(p, ego_state[:2], ego_state[2]) for p in extra]
    lane = reference_progress_lane(network, ego_state)
    subs, progress, all_states = [], [], []
    for plan in rows:
        ref = densify_plan(plan[None], ego_state[:3], ego_state[3])
        accel0 = (history[-1][3] - history[-2][3]) / cfg.dt  # the command in force (jerk-limited tracker)
        states = rollout(tracker_cfg, np.array(ego_state, dtype=np.float64)[None], ref, accel0=accel0)[0][0]
        comp = reference_row(states, forecast, network, history, prev_states, cfg)
        s0, _ = lane.local_coordinates(states[0, :2])
        s1, _ = lane.local_coordinates(states[-1, :2])
        subs.append(comp)
        progress.append(max(s1 - s0, 0.0))
        all_states.append(states)
    expert = subs[K]
    weights = dict(EP=cfg.weight_ep, TTC=cfg.weight_ttc, LK=cfg.weight_lk, HC=cfg.weight_hc, EC=cfg.weight_ec)

    def finish(comps: list[dict]) -> tuple[np.ndarray, np.ndarray]:
        mult = [c["NC"] * c["DAC"] * c["DDC"] * c["TL"] for c in comps]
        pool = [progress[r] for r in range(K + 1) if mult[r] > 0]
        best = max(pool) if pool else 0.0
        table, score = [], []
        for r, c in enumerate(comps):
            ep = 1.0 if best <= cfg.progress_distance_threshold else min(max(progress[r] / best, 0.0), 1.0)
            row = dict(c, EP=ep)
            table.append([row[n] for n in NAMES])
            score.append(mult[r] * sum(weights[n] * row[n] for n in weights) / sum(weights.values()))
        return np.array(table), np.array(score)

    raw, epdms_raw = finish(subs)
    filtered_comps = []
    for c in subs:
        f = dict(c)
        for n in ("NC", "DAC", "DDC", "TL", "TTC", "LK"):
            if expert[n] == 0.0:
                f[n] = 1.0
        filtered_comps.append(f)
    filtered, epdms_f = finish(filtered_comps)
    return dict(
        raw=raw,
        filtered=filtered,
        epdms=epdms_f,
        epdms_raw=epdms_raw,
        states=np.stack(all_states),
        progress=np.array(progress),
    )


def random_scene(seed: int, num_plans: int = 6) -> dict:
    """A random busy scene with known structure: keyword arguments of ``score_plans`` plus ``network``."""
    rng = np.random.default_rng(seed)
    two_way = seed % 2 == 1
    network = two_way_network() if two_way else straight_network(3)
    lane_y = (0.0, 4.0) if two_way else (0.0, 4.0, 8.0)
    v0 = float(rng.uniform(4.0, 25.0))
    ego_y = 4.0 if two_way else float(rng.choice(lane_y))
    ego = np.array([200.0, ego_y + rng.normal(0, 0.2), rng.normal(0, 0.02), v0])
    objs = []
    # a slower or stopped car ahead in the ego lane, one in an adjacent lane, a faster one behind
    ahead_speed = 0.0 if rng.random() < 0.25 else float(rng.uniform(0.5 * v0, v0 + 2.0))
    objs.append(vehicle(ego[0] + rng.uniform(12, 45), ego_y, ahead_speed))
    objs.append(vehicle(ego[0] + rng.uniform(-6, 12), float(rng.choice(lane_y)), v0 + rng.normal(0, 3)))
    objs.append(vehicle(ego[0] - rng.uniform(9, 20), ego_y, v0 + rng.uniform(-2, 4)))
    if two_way:
        objs.append(vehicle(ego[0] + rng.uniform(40, 120), 0.0, rng.uniform(10, 25), heading=math.pi))
    if rng.random() < 0.6:
        objs.append(
            vehicle(ego[0] + rng.uniform(10, 60), float(rng.choice(lane_y)), 0.0, kind=1, length=2.0, width=2.0)
        )
    for o in objs:  # random small lateral drift
        o["xy"] = o["xy"] + np.array([0.0, 1.0]) * rng.normal(0, 0.1) * np.arange(DENSE_STEPS)[:, None] * SIM_DT
    history = history_for(ego, accel=float(rng.normal(0, 0.5)))
    # the expert keeps its lane at constant speed, or changes lane
    lat_e = 0.0 if rng.random() < 0.6 else float(rng.choice([-4.0, 4.0]))
    expert_states = expert_states_from_plan(ego, lateral_plan(v0, lat_e, float(rng.normal(0, 1))))
    plans = np.stack(
        [
            lateral_plan(v0, float(rng.uniform(-7, 7)), float(rng.uniform(-6, 2)), float(rng.uniform(1.5, 4)))
            for _ in range(num_plans)
        ]
    )
    prev_ref = densify_plan(
        pose_ego_to_world(
            lateral_plan(history[10, 3], float(rng.normal(0, 1)), float(rng.normal(0, 1))),
            history[10, :2],
            history[10, 2],
        )[None],
        history[10, :3],
        history[10, 3],
    )
    prev = rollout(TrackerConfig(), history[10][None], prev_ref)[0][0]
    return dict(
        plans_ego=plans,
        ego_state=ego,
        history=history,
        forecast=make_forecast(objs, expert_states),
        network=network,
        prev_states=prev if seed % 3 else None,
        extra_plans_ego=plans[:1] + rng.normal(0, 0.3, (1, 8, 3)) if seed % 2 == 0 else None,
    )


def expert_states_from_plan(ego_state: np.ndarray, plan_ego: np.ndarray) -> np.ndarray:
    """(41, 4) ``Forecast.expert_states`` whose :meth:`~Forecast.expert_plan_world` is ``plan_ego (8, 3)`` (only
    the 0.5 s rows and the first one are read by the metric)."""
    out = np.zeros((DENSE_STEPS, 4))
    out[:] = ego_state
    out[5::5, :3] = pose_ego_to_world(np.asarray(plan_ego, dtype=np.float64), ego_state[:2], ego_state[2])
    return out


def reference_rollout(cfg: TrackerConfig, state0: np.ndarray, ref, accel0: float | None = None) -> np.ndarray:
    """The tracker as first written (before its vectorised fast path): the same control law evaluated with
    plain per-plan Python, one sub-step at a time. ``state0 (K, 4)`` -> states ``(K, 41, 4)``."""
    K = state0.shape[0]
    out = np.empty((K, DENSE_STEPS, 4))
    for k in range(K):
        x, y, h, v = state0[k]
        prev = accel0
        out[k, 0] = state0[k]
        S = ref.s[k] + np.arange(DENSE_STEPS) * 1e-9
        for step in range(DENSE_STEPS - 1):
            nxt = min(step + 1, DENSE_STEPS - 1)
            rx, ry, hr = ref.xy[k, step, 0], ref.xy[k, step, 1], ref.heading[k, step]
            along = (rx - x) * math.cos(hr) + (ry - y) * math.sin(hr)
            accel = ref.accel[k, step] + cfg.k_speed * (ref.speed[k, nxt] - v) + cfg.k_position * along
            accel = min(max(accel, cfg.min_accel), cfg.max_accel)
            if prev is not None:  # jerk limit: braking harder than emergency_accel may build up faster
                rate = (cfg.emergency_jerk if accel < cfg.emergency_accel else cfg.max_jerk) * SIM_DT
                accel = prev + min(max(accel - prev, -rate), rate)
            prev = accel
            d2 = [(ref.xy[k, j, 0] - x) ** 2 + (ref.xy[k, j, 1] - y) ** 2 for j in range(DENSE_STEPS)]
            i = int(np.argmin(d2))
            s_t = ref.s[k, i] + max(cfg.min_lookahead, cfg.lookahead_time * max(v, 0.0))
            j = min(max(sum(1 for sj in S if sj <= s_t) - 1, 0), DENSE_STEPS - 2)
            seg = S[j + 1] - S[j]
            w = min(max((s_t - S[j]) / seg, 0.0), 1.0) if seg > 1e-9 else 1.0
            tx = ref.xy[k, j, 0] + w * (ref.xy[k, j + 1, 0] - ref.xy[k, j, 0])
            ty = ref.xy[k, j, 1] + w * (ref.xy[k, j + 1, 1] - ref.xy[k, j, 1])
            beyond = max(s_t - S[-1], 0.0)
            tx += beyond * math.cos(ref.heading[k, -1])
            ty += beyond * math.sin(ref.heading[k, -1])
            dx, dy = tx - x, ty - y
            alpha = math.atan2(dy, dx) - h
            curvature = 2.0 * math.sin(alpha) / max(math.hypot(dx, dy), 1e-3)
            beta = math.asin(min(max(curvature * cfg.length / 2.0, -0.99), 0.99))
            steer = min(max(math.atan(2.0 * math.tan(beta)), -cfg.max_steer), cfg.max_steer)
            # highway-env's Vehicle.step with the no-reversing floor
            a = min(accel, cfg.max_speed - v) if v > cfg.max_speed else accel
            b = math.atan(0.5 * math.tan(steer))
            x, y, h, v = (
                x + v * math.cos(h + b) * SIM_DT,
                y + v * math.sin(h + b) * SIM_DT,
                h + v * math.sin(b) / (cfg.length / 2) * SIM_DT,
                max(v + a * SIM_DT, 0.0),
            )
            out[k, step + 1] = (x, y, h, v)
    return out
