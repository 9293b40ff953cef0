"""The candidate generator: 96 road-aware plans per decision, a lattice in the current lane's Frenet frame.

6 lateral modes x 16 longitudinal profiles (candidate index = 16 * mode + profile):

* lateral modes: keep lane (re-centre), hold the current lateral offset, lane change to the driver's left (fast,
  slow) and right (fast, slow). Where an adjacent lane does not exist, its two modes become nudges of
  ``CandidateConfig.nudge`` towards that side inside the current lane. The lateral move is a quintic in distance
  driven, from the current offset and heading to the target offset with zero slope, so a stopping plan never moves
  sideways on the spot.
* longitudinal profiles: brake to stop at each of ``stop_decels``; reach ``v0 + delta`` for each of
  ``speed_deltas`` (clipped to [0, max_speed]) within ``accel`` / ``decel``; and follow the leader of the target
  lane (IDM against a constant-speed prediction of that leader). All start from the current acceleration and
  change it at a bounded jerk.

Plans are deterministic functions of the state, never reverse, and are returned in the ego frame.
"""

from __future__ import annotations

import numpy as np

from editwm_env.config import CandidateConfig
from editwm_env.core.frames import pose_world_to_ego, wrap_angle
from editwm_env.core.roadmap import RoadMap
from editwm_env.core.scene import Boxes
from editwm_env.core.tracker import PLAN_DT, PLAN_STEPS

__all__ = ["NUM_CANDIDATES", "LATERAL_MODES", "generate_candidates", "speed_profiles"]

NUM_CANDIDATES = 96
NUM_PROFILES = 16
LATERAL_MODES = ("keep", "hold", "left_fast", "left_slow", "right_fast", "right_slow")

# IDM parameters of the follow profile (highway-env's IDMVehicle defaults)
_IDM_A, _IDM_B, _IDM_D0, _IDM_T, _IDM_DELTA = 3.0, 5.0, 10.0, 1.5, 4.0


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
    for k in range(n):
        want = np.empty((6, NUM_PROFILES))
        want[:, :n_stop] = -stop_d
        want[:, n_stop:n_stop + n_speed] = np.clip(cfg.speed_gain * (v_goal - v[:, n_stop:n_stop + n_speed]),
                                                   -cfg.decel, cfg.accel)
        vf = v[:, -1]  # follow: IDM against a constant-speed leader
        d_star = _IDM_D0 + vf * _IDM_T + vf * (vf - lv) / (2 * np.sqrt(_IDM_A * _IDM_B))
        inter = np.where(np.isfinite(gap), (np.maximum(d_star, 0.0) / np.maximum(gap, 0.5)) ** 2, 0.0)
        want[:, -1] = np.clip(_IDM_A * (1.0 - (vf / v_des) ** _IDM_DELTA - inter), -8.0, _IDM_A)
        # IDM braking hard behind a slow leader is an emergency too
        j = np.where((np.arange(NUM_PROFILES) == NUM_PROFILES - 1) & (want < -5.0), cfg.emergency_jerk, jerk)
        a = a + np.clip(want - a, -j * dt, j * dt)
        v_new = np.clip(v + a * dt, 0.0, cfg.max_speed)
        a = np.where(v_new <= 0.0, np.maximum(a, 0.0), a)  # stopped: no braking into reverse
        s = s + 0.5 * (v + v_new) * dt
        gap = gap + (lv - 0.5 * (vf + v_new[:, -1])) * dt
        v = v_new
        out[..., k] = s
    return np.maximum.accumulate(out, axis=-1)[..., 4::5]  # (6, 16, 8) at 0.5 .. 4 s


def _quintic(x: np.ndarray, length: np.ndarray, r0: np.ndarray, slope0: np.ndarray, r1: np.ndarray):
    """Lateral offset and slope dr/dx of a quintic from (r0, slope0, 0) at x = 0 to (r1, 0, 0) at x = length;
    constant r1 beyond. Broadcasts."""
    u = np.clip(x / length, 0.0, 1.0)
    # basis for position with p(0)=r0, p'(0)=slope0*L, p''(0)=0, p(1)=r1, p'(1)=0, p''(1)=0 in u
    h0 = 1 - 10 * u**3 + 15 * u**4 - 6 * u**5
    h1 = u - 6 * u**3 + 8 * u**4 - 3 * u**5
    h5 = 10 * u**3 - 15 * u**4 + 6 * u**5
    dh0 = (-30 * u**2 + 60 * u**3 - 30 * u**4) / length
    dh1 = (1 - 18 * u**2 + 32 * u**3 - 15 * u**4) / length
    dh5 = (30 * u**2 - 60 * u**3 + 30 * u**4) / length
    r = r0 * h0 + slope0 * length * h1 + r1 * h5
    dr = r0 * dh0 + slope0 * length * dh1 + r1 * dh5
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
) -> np.ndarray:
    """The 96 candidate plans of one decision.

    Args:
        lane_index: highway-env index of the ego's current lane (its Frenet frame).
        side_lanes: indices of the lanes beside it on the same road (highway-env ``network.side_lanes``).
        ego_state: (4,) world (x, y, heading, speed).
        boxes: other road users now (for the follow profile's leaders).
        target_speed: desired speed of the follow profile [m/s].
        accel: current longitudinal acceleration [m/s^2] (profiles start from it).

    Returns:
        (96, 8, 3) float32 plans in the ego frame.
    """
    lane = roadmap.lane(lane_index)
    xy0, h0, v0 = ego_state[:2], float(ego_state[2]), max(float(ego_state[3]), 0.0)
    s0, r0 = lane.local_coordinates(xy0)
    s0, r0 = float(s0), float(r0)
    slope0 = float(np.tan(np.clip(wrap_angle(h0 - lane.heading_at(np.array(s0))), -0.5, 0.5)))

    # lateral targets (offsets in the current lane's frame); left = negative r (highway-env's +r is the right)
    left = right = None
    for idx in side_lanes:
        _, r_adj = lane.local_coordinates(roadmap.lane(idx).position(np.array(s0), 0.0))
        if r_adj < 0 and (left is None or r_adj > left[1]):
            left = (idx, float(r_adj))
        elif r_adj > 0 and (right is None or r_adj < right[1]):
            right = (idx, float(r_adj))
    r_left = left[1] if left else -cfg.nudge
    r_right = right[1] if right else cfg.nudge
    targets = np.array([0.0, r0, r_left, r_left, r_right, r_right])  # (6,)
    fast, slow = cfg.lane_change_time
    lc_length = np.maximum(np.array([fast, fast, fast, slow, fast, slow]) * v0, cfg.min_lane_change_length)

    # leaders per mode: nearest box ahead whose centre lies in the mode's target lane
    target_lanes = [lane_index, lane_index, left[0] if left else lane_index, left[0] if left else lane_index,
                    right[0] if right else lane_index, right[0] if right else lane_index]
    gaps = np.full(6, np.inf)
    speeds = np.zeros(6)
    if len(boxes):
        for m, idx in enumerate(target_lanes):
            tl = roadmap.lane(idx)
            s_b, r_b = tl.local_coordinates(boxes.xy)
            s_e, _ = tl.local_coordinates(xy0)
            ahead = (np.abs(r_b) < tl.width / 2) & (s_b > s_e)
            if ahead.any():
                j = np.flatnonzero(ahead)[np.argmin(s_b[ahead])]
                gaps[m] = float(s_b[j] - s_e - 0.5 * (boxes.length[j] + 5.0))
                speeds[m] = float(boxes.speed[j]) * float(np.cos(boxes.heading[j] - tl.heading_at(s_b[j])))

    dist = speed_profiles(cfg, v0, gaps, speeds, target_speed, accel)  # (6, 16, 8)
    r, dr = _quintic(dist, lc_length[:, None, None], r0, slope0, targets[:, None, None])
    s = s0 + dist
    # the hold mode keeps its offset exactly
    r[1], dr[1] = r0, 0.0
    xy = lane.position(s, r)  # (6, 16, 8, 2)
    heading = lane.heading_at(s) + np.arctan(dr)
    # a plan that has not moved keeps the current heading (no turning on the spot)
    heading = np.where(dist > 0.0, heading, h0)
    world = np.concatenate([xy, heading[..., None]], axis=-1).reshape(NUM_CANDIDATES, PLAN_STEPS, 3)
    return pose_world_to_ego(world, xy0, h0).astype(np.float32)
