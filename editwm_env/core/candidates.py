"""The candidate generator: 96 road-aware plans per decision, a lattice in the current lane's Frenet frame.

6 lateral modes x 16 longitudinal profiles (candidate index = 16 * mode + profile):

* lateral modes: keep lane (re-centre), hold the current lateral offset, lane change to the driver's left (fast,
  slow) and right (fast, slow). Where an adjacent lane does not exist, its two modes become nudges of
  ``CandidateConfig.nudge`` towards that side inside the current lane. The lateral move is a quintic in distance
  driven, from the current offset and heading to the target offset with zero slope, so a stopping plan never moves
  sideways on the spot. ``CandidateConfig.lateral_replan`` says how a move re-made in mid-change starts: ``restart``
  (zero curvature, the full lane-change time) or ``continue`` (the ego's curvature, the time the offset left needs;
  docs/DESIGN.md section 2).
* longitudinal profiles: brake to stop at each of ``stop_decels``; reach ``v0 + delta`` for each of
  ``speed_deltas`` (clipped to [0, max_speed]) within ``accel`` / ``decel``; and follow the leader of the target
  lane (IDM against a constant-speed prediction of that leader). All start from the current acceleration and
  change it at a bounded jerk.

Plans are deterministic functions of the state, never reverse, and are returned in the ego frame.

**Along a route** (the junction scenarios give the ego one, :class:`editwm_env.core.route.RoutePath`) the lattice
lives in the route's chained frame instead of the current lane's, so every plan follows the approach, the turn and
the exit, and the follow profile's leader is the nearest road user in the route's strip ahead (a vehicle crossing
the junction in front of the ego included). Four of the speed-keeping profiles become the alternatives a planner
needs at a junction (:func:`junction_speed_profiles`): the two lowest speed deltas become *yield* (stop with the front
bumper :data:`YIELD_MARGINS` before the stop line; inside the junction: clear it, then stop), the two highest
*creep* (:data:`CREEP_SPEEDS`); the stops (*stop*), the other speed targets and the follow profile (*go*) stay,
every speed target capped at the route's speed limit. Without a route nothing changes.
"""

from __future__ import annotations

import numpy as np

from editwm_env.config import CandidateConfig
from editwm_env.core.frames import pose_world_to_ego, wrap_angle
from editwm_env.core.roadmap import RoadMap
from editwm_env.core.route import RoutePath
from editwm_env.core.scene import Boxes
from editwm_env.core.tracker import PLAN_DT, PLAN_STEPS

__all__ = ["NUM_CANDIDATES", "LATERAL_MODES", "generate_candidates", "speed_profiles", "junction_speed_profiles",
           "junction_profile_names", "YIELD_MARGINS", "CREEP_SPEEDS", "YIELD_DECEL"]

NUM_CANDIDATES = 96
NUM_PROFILES = 16
LATERAL_MODES = ("keep", "hold", "left_fast", "left_slow", "right_fast", "right_slow")

# IDM parameters of the follow profile (highway-env's IDMVehicle defaults)
_IDM_A, _IDM_B, _IDM_D0, _IDM_T, _IDM_DELTA = 3.0, 5.0, 10.0, 1.5, 4.0

# the junction profiles (route mode)
YIELD_MARGINS = (1.0, 4.0)  # [m] front bumper before the stop line where the two yield profiles stop
CREEP_SPEEDS = (2.0, 4.0)  # [m/s] target speeds of the two creep profiles
YIELD_DECEL = 2.0  # [m/s^2] a yield profile brakes once stopping at its point needs this much (it adapts after)
MAX_CURVATURE = 0.01  # [1/m] bound of the initial lateral curvature a "continue" move takes over (4 m/s^2 at 20 m/s)
_HALF_LENGTH = 2.5  # [m] half the ego length (highway-env's 5 m vehicle): stop points are bumper positions


def speed_profiles(cfg: CandidateConfig, v0: float, leader_gap: np.ndarray, leader_speed: np.ndarray,
                   target_speed: float, a0: float = 0.0) -> np.ndarray:
    """Distance driven at 0.5 .. 4 s for every (lateral mode, profile).

    Every profile is integrated at 10 Hz from the current speed *and acceleration*, with the acceleration moving
    towards the profile's wish at a bounded jerk (``cfg.jerk``; ``cfg.emergency_jerk`` for stops at >= 5 m/s^2),
    so the pool continues the ego's motion smoothly, as a real trajectory generator's proposals do.

    Args:
        v0: current speed [m/s]; a0: current longitudinal acceleration [m/s^2].
        leader_gap: (6,) bumper-to-bumper gap to the leader in each mode's target lane [m] (inf: none).
        leader_speed: (6,) its speed [m/s].
        target_speed: desired speed of the follow profile [m/s].

    Returns:
        (6, 16, 8) distance along the path [m], non-decreasing.
    """
    dt = 0.1
    n = int(round(PLAN_STEPS * PLAN_DT / dt))
    n_stop, n_speed = len(cfg.stop_decels), len(cfg.speed_deltas)
    stop_d = np.asarray(cfg.stop_decels, dtype=np.float64)  # (4,)
    v_goal = np.clip(v0 + np.asarray(cfg.speed_deltas, dtype=np.float64), 0.0, cfg.max_speed)  # (11,)
    jerk = np.concatenate([np.where(stop_d >= 5.0, cfg.emergency_jerk, cfg.jerk), np.full(n_speed + 1, cfg.jerk)])
    v = np.full((6, NUM_PROFILES), max(v0, 0.0))
    a = np.full((6, NUM_PROFILES), float(np.clip(a0, -stop_d.max(), cfg.accel)))
    s = np.zeros((6, NUM_PROFILES))
    gap = np.asarray(leader_gap, dtype=np.float64).copy()  # (6,)
    lv = np.asarray(leader_speed, dtype=np.float64)
    v_des = max(min(target_speed, cfg.max_speed), 0.1)
    out = np.empty((6, NUM_PROFILES, n))
    # np.clip(x, lo, hi) as minimum(maximum(x, lo), hi) below: the same values (lo <= hi), less dispatch
    follow = np.arange(NUM_PROFILES) == NUM_PROFILES - 1
    want = np.empty((6, NUM_PROFILES))
    want[:, :n_stop] = -stop_d
    for k in range(n):
        want[:, n_stop:n_stop + n_speed] = np.minimum(np.maximum(
            cfg.speed_gain * (v_goal - v[:, n_stop:n_stop + n_speed]), -cfg.decel), cfg.accel)
        vf = v[:, -1]  # follow: IDM against a constant-speed leader
        d_star = _IDM_D0 + vf * _IDM_T + vf * (vf - lv) / (2 * np.sqrt(_IDM_A * _IDM_B))
        inter = np.where(np.isfinite(gap), (np.maximum(d_star, 0.0) / np.maximum(gap, 0.5)) ** 2, 0.0)
        want[:, -1] = np.minimum(np.maximum(_IDM_A * (1.0 - (vf / v_des) ** _IDM_DELTA - inter), -8.0), _IDM_A)
        # IDM braking hard behind a slow leader is an emergency too
        j = np.where(follow & (want < -5.0), cfg.emergency_jerk, jerk)
        step = j * dt
        a = a + np.minimum(np.maximum(want - a, -step), step)
        v_new = np.minimum(np.maximum(v + a * dt, 0.0), cfg.max_speed)
        a = np.where(v_new <= 0.0, np.maximum(a, 0.0), a)  # stopped: no braking into reverse
        s = s + 0.5 * (v + v_new) * dt
        gap = gap + (lv - 0.5 * (vf + v_new[:, -1])) * dt
        v = v_new
        out[..., k] = s
    return np.maximum.accumulate(out, axis=-1)[..., 4::5]  # (6, 16, 8) at 0.5 .. 4 s


def junction_profile_names(cfg: CandidateConfig) -> tuple[str, ...]:
    """Names of the 16 longitudinal profiles along a route, in index order: 'stop@8.0', ..., 'yield@1.0m',
    'yield@4.0m', 'go+-3.0', ..., 'creep@2.0', 'creep@4.0', 'follow'."""
    deltas = cfg.speed_deltas[2:-2]
    return (tuple(f"stop@{d}" for d in cfg.stop_decels) + tuple(f"yield@{m}m" for m in YIELD_MARGINS)
            + tuple(f"go{d:+}" for d in deltas) + tuple(f"creep@{v}" for v in CREEP_SPEEDS) + ("follow",))


def junction_speed_profiles(cfg: CandidateConfig, v0: float, leader_gap: np.ndarray, leader_speed: np.ndarray,
                            target_speed: float, a0: float, yield_distance: np.ndarray,
                            speed_limit: float | None = None) -> np.ndarray:
    """:func:`speed_profiles` with the junction alternatives: the profiles of the two lowest speed deltas become
    *yield* (stop after ``yield_distance`` [m] of travel of the ego centre), those of the two highest *creep*
    (:data:`CREEP_SPEEDS`). Integrated the same way (10 Hz, from the current speed and acceleration, bounded jerk).
    Every speed target, the follow profile's desired speed included, is at most ``speed_limit`` [m/s] (the route's:
    a plan faster than the junction's limit leaves the lane in the turn; IDM caps its drivers' desired speed there
    too); None: ``cfg.max_speed``.

    A yield profile keeps its speed (at least the faster creep speed, so a stopped ego edges up to the line, but
    never faster than stopping at half :data:`YIELD_DECEL` allows) until stopping at its point needs
    :data:`YIELD_DECEL`, then brakes as hard as that point needs (at most the hardest stop); a point already passed
    means braking at the hardest stop. Where the point can be reached comfortably, the plan stops within 0.3 m of
    it (the jerk limit makes the braking lag).

    Args:
        v0, a0, leader_gap, leader_speed, target_speed: as :func:`speed_profiles`.
        yield_distance: (2,) distance to travel to each yield point [m] (<= 0: passed).

    Returns:
        (6, 16, 8) distance along the path [m], non-decreasing.

    Raises:
        ValueError: fewer than 4 speed deltas (the profiles they give up are yield and creep).
    """
    n_stop, n_speed = len(cfg.stop_decels), len(cfg.speed_deltas)
    if n_speed < 4:
        raise ValueError(f"candidates along a route need at least 4 speed_deltas (2 become yield, 2 creep profiles); "
                         f"got {n_speed}")
    dt = 0.1
    n = int(round(PLAN_STEPS * PLAN_DT / dt))
    stop_d = np.asarray(cfg.stop_decels, dtype=np.float64)
    y0 = n_stop  # the first yield column
    v_max = cfg.max_speed if speed_limit is None else min(cfg.max_speed, float(speed_limit))
    v_goal = np.clip(v0 + np.asarray(cfg.speed_deltas, dtype=np.float64), 0.0, v_max)  # (n_speed,)
    v_goal[-2:] = np.minimum(CREEP_SPEEDS, v_max)
    speed_cols = np.r_[n_stop + 2:n_stop + n_speed]  # go and creep columns (speed targets)
    v_goal = v_goal[2:]
    jerk = np.concatenate([np.where(stop_d >= 5.0, cfg.emergency_jerk, cfg.jerk), np.full(n_speed + 1, cfg.jerk)])
    v = np.full((6, NUM_PROFILES), max(v0, 0.0))
    a = np.full((6, NUM_PROFILES), float(np.clip(a0, -stop_d.max(), cfg.accel)))
    s = np.zeros((6, NUM_PROFILES))
    gap = np.asarray(leader_gap, dtype=np.float64).copy()
    lv = np.asarray(leader_speed, dtype=np.float64)
    v_des = max(min(target_speed, v_max), 0.1)
    y_dist = np.asarray(yield_distance, dtype=np.float64)  # (2,)
    v_approach = min(max(v0, CREEP_SPEEDS[-1]), v_max)
    out = np.empty((6, NUM_PROFILES, n))
    for k in range(n):
        want = np.empty((6, NUM_PROFILES))
        want[:, :n_stop] = -stop_d
        want[:, speed_cols] = np.clip(cfg.speed_gain * (v_goal - v[:, speed_cols]), -cfg.decel, cfg.accel)
        vy = v[:, y0:y0 + 2]
        rem = y_dist - s[:, y0:y0 + 2]  # (6, 2) [m] still to go
        need = vy**2 / (2.0 * np.maximum(rem, 0.01))  # [m/s^2] deceleration that stops at the point
        braking = (need >= YIELD_DECEL) | (rem <= 0.0)
        # approach: at least the faster creep speed, never faster than stopping at half YIELD_DECEL allows
        cruise = np.clip(cfg.speed_gain * (np.minimum(v_approach, np.sqrt(YIELD_DECEL * np.maximum(rem, 0.0))) - vy),
                         -cfg.decel, cfg.accel)
        want[:, y0:y0 + 2] = np.where(braking, -np.minimum(np.where(rem <= 0.0, stop_d.max(), need), stop_d.max()),
                                      cruise)
        vf = v[:, -1]  # follow: IDM against a constant-speed leader
        d_star = _IDM_D0 + vf * _IDM_T + vf * (vf - lv) / (2 * np.sqrt(_IDM_A * _IDM_B))
        inter = np.where(np.isfinite(gap), (np.maximum(d_star, 0.0) / np.maximum(gap, 0.5)) ** 2, 0.0)
        want[:, -1] = np.clip(_IDM_A * (1.0 - (vf / v_des) ** _IDM_DELTA - inter), -8.0, _IDM_A)
        # hard braking (IDM behind a slow leader, a yield point close ahead) is an emergency too
        j = np.where((want < -5.0) & (np.arange(NUM_PROFILES) >= n_stop), cfg.emergency_jerk, jerk)
        a = a + np.clip(want - a, -j * dt, j * dt)
        v_new = np.clip(v + a * dt, 0.0, cfg.max_speed)
        a = np.where(v_new <= 0.0, np.maximum(a, 0.0), a)
        s = s + 0.5 * (v + v_new) * dt
        gap = gap + (lv - 0.5 * (vf + v_new[:, -1])) * dt
        v = v_new
        out[..., k] = s
    return np.maximum.accumulate(out, axis=-1)[..., 4::5]


def yield_distances(path: RoutePath, s0: float, v0: float) -> np.ndarray:
    """(2,) travel of the ego centre [m] to the two yield points from arc length ``s0`` [m] of ``path``: the front
    bumper :data:`YIELD_MARGINS` before the stop line (the junction entry) while that is ahead; once past it,
    the rear bumper the margins beyond the junction exit (clear the junction, then stop); past the junction (or
    on a route without one), the comfortable stop at :data:`YIELD_DECEL`."""
    margins = np.asarray(YIELD_MARGINS, dtype=np.float64)
    span = path.junction_span
    front = s0 + _HALF_LENGTH
    if span is not None and front + margins[0] <= span[0]:
        d = span[0] - margins - front
        return np.where(d > 0.0, d, d[0])  # closer to the line than the larger margin: both stop at the smaller
    if span is not None and s0 - _HALF_LENGTH <= span[1]:
        return span[1] + margins + _HALF_LENGTH - s0
    return np.full(2, v0**2 / (2.0 * YIELD_DECEL)) + margins - margins[0]


def _quintic(x: np.ndarray, length: np.ndarray, r0: np.ndarray, slope0: np.ndarray, r1: np.ndarray,
             curv0: float = 0.0):
    """Lateral offset and slope dr/dx of a quintic from (r0, slope0, curv0) at x = 0 to (r1, 0, 0) at x = length
    (value, first and second derivative in x); constant r1 beyond. Broadcasts."""
    u = np.clip(x / length, 0.0, 1.0)
    # basis for position with p(0)=r0, p'(0)=slope0*L, p''(0)=curv0*L^2, p(1)=r1, p'(1)=0, p''(1)=0 in u
    h0 = 1 - 10 * u**3 + 15 * u**4 - 6 * u**5
    h1 = u - 6 * u**3 + 8 * u**4 - 3 * u**5
    h5 = 10 * u**3 - 15 * u**4 + 6 * u**5
    dh0 = (-30 * u**2 + 60 * u**3 - 30 * u**4) / length
    dh1 = (1 - 18 * u**2 + 32 * u**3 - 15 * u**4) / length
    dh5 = (30 * u**2 - 60 * u**3 + 30 * u**4) / length
    h2 = 0.5 * u**2 - 1.5 * u**3 + 1.5 * u**4 - 0.5 * u**5
    dh2 = (u - 4.5 * u**2 + 6 * u**3 - 2.5 * u**4) / length
    r = r0 * h0 + slope0 * length * h1 + r1 * h5 + curv0 * length**2 * h2
    dr = r0 * dh0 + slope0 * length * dh1 + r1 * dh5 + curv0 * length**2 * dh2
    return r, np.where(x < length, dr, 0.0)


def generate_candidates(
    cfg: CandidateConfig,
    roadmap: RoadMap,
    lane_index: tuple,
    side_lanes: list[tuple],
    ego_state: np.ndarray,
    boxes: Boxes,
    target_speed: float,
    accel: float = 0.0,
    route: RoutePath | None = None,
    yaw_rate: float = 0.0,
) -> np.ndarray:
    """The 96 candidate plans of one decision.

    Args:
        lane_index: highway-env index of the ego's current lane (its Frenet frame).
        side_lanes: indices of the lanes beside it on the same road (highway-env ``network.side_lanes``).
        ego_state: (4,) world (x, y, heading, speed).
        boxes: other road users now (for the follow profile's leaders).
        target_speed: desired speed of the follow profile [m/s].
        accel: current longitudinal acceleration [m/s^2] (profiles start from it).
        route: the ego's route (``RoadMap.route_path``): the lattice follows it, with the junction profiles (see
            the module docstring); None: the current lane's frame.
        yaw_rate: the ego's current yaw rate [rad/s]; with ``cfg.lateral_replan == "continue"`` the lateral moves
            start on the path curvature it implies.

    Returns:
        (96, 8, 3) float32 plans in the ego frame.
    """
    lane = roadmap.lane(lane_index) if route is None else route
    xy0, h0, v0 = ego_state[:2], float(ego_state[2]), max(float(ego_state[3]), 0.0)
    s0, r0 = lane.local_coordinates(xy0)
    s0, r0 = float(s0), float(r0)
    slope0 = float(np.tan(np.clip(wrap_angle(h0 - lane.heading_at(np.array(s0))), -0.5, 0.5)))

    # lateral targets (offsets in the current lane's frame); left = negative r (highway-env's +r is the right)
    left = right = None
    for idx in side_lanes:
        side = roadmap.lane(idx)
        at = np.array(s0) if route is None else side.local_coordinates(xy0)[0]  # beside the ego, in the side lane
        _, r_adj = lane.local_coordinates(side.position(at, 0.0))
        if r_adj < 0 and (left is None or r_adj > left[1]):
            left = (idx, float(r_adj))
        elif r_adj > 0 and (right is None or r_adj < right[1]):
            right = (idx, float(r_adj))
    r_left = left[1] if left else -cfg.nudge
    r_right = right[1] if right else cfg.nudge
    targets = np.array([0.0, r0, r_left, r_left, r_right, r_right])  # (6,)
    fast, slow = cfg.lane_change_time
    times = np.array([fast, fast, fast, slow, fast, slow])
    curv0 = 0.0
    if cfg.lateral_replan == "continue":
        whole = np.array([max(abs(r_left), abs(r_right))] * 2 + [abs(r_left)] * 2 + [abs(r_right)] * 2)
        times = times * np.sqrt(np.clip(np.abs(targets - r0) / np.maximum(whole, 1e-9), 0.0, 1.0))
        if v0 > 1.0:  # d(slope)/ds now: the ego's path curvature relative to the lane's, on the slope's sec^2
            kappa = float(wrap_angle(lane.heading_at(np.array(s0 + 1.0)) - lane.heading_at(np.array(s0 - 1.0)))) / 2.0
            curv0 = float(np.clip((1.0 + slope0**2) * (yaw_rate / v0 - kappa), -MAX_CURVATURE, MAX_CURVATURE))
    lc_length = np.maximum(times * v0, cfg.min_lane_change_length)

    # leaders per mode: nearest box ahead whose centre lies in the mode's target lane
    target_lanes = [lane_index, lane_index, left[0] if left else lane_index, left[0] if left else lane_index,
                    right[0] if right else lane_index, right[0] if right else lane_index]
    gaps = np.full(6, np.inf)
    speeds = np.zeros(6)
    if len(boxes):
        for m, idx in enumerate(target_lanes):
            tl = roadmap.lane(idx) if route is None or idx != lane_index else route
            s_b, r_b = tl.local_coordinates(boxes.xy)
            s_e, _ = tl.local_coordinates(xy0)
            ahead = (np.abs(r_b) < tl.width / 2) & (s_b > s_e)
            if ahead.any():
                j = np.flatnonzero(ahead)[np.argmin(s_b[ahead])]
                gaps[m] = float(s_b[j] - s_e - 0.5 * (boxes.length[j] + 5.0))
                speeds[m] = float(boxes.speed[j]) * float(np.cos(boxes.heading[j] - tl.heading_at(s_b[j])))

    if route is None:
        dist = speed_profiles(cfg, v0, gaps, speeds, target_speed, accel)  # (6, 16, 8)
    else:
        dist = junction_speed_profiles(cfg, v0, gaps, speeds, target_speed, accel, yield_distances(route, s0, v0),
                                       route.speed_limit)
    r, dr = _quintic(dist, lc_length[:, None, None], r0, slope0, targets[:, None, None], curv0)
    s = s0 + dist
    # the hold mode keeps its offset exactly
    r[1], dr[1] = r0, 0.0
    xy = lane.position(s, r)  # (6, 16, 8, 2)
    heading = lane.heading_at(s) + np.arctan(dr)
    # a plan that has not moved keeps the current heading (no turning on the spot)
    heading = np.where(dist > 0.0, heading, h0)
    world = np.concatenate([xy, heading[..., None]], axis=-1).reshape(NUM_CANDIDATES, PLAN_STEPS, 3)
    return pose_world_to_ego(world, xy0, h0).astype(np.float32)
