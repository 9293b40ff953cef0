"""Plan densification, the trajectory tracker, and the kinematic bicycle it drives -- vectorised over plans.

The same code drives the real ego in the environment (K = 1, one control per 0.1 s sub-step, integrated by
highway-env's own ``Vehicle.step``) and simulates every candidate for the metrics (K = 97, integrated by
:func:`bicycle_step`, which is highway-env's ``Vehicle.step`` formula written for arrays).

Everything here is in highway-env's world frame. A *state* is ``(x, y, heading, speed)`` in [m, m, rad, m/s].

Plans are time-indexed: pose ``j`` of an ``(8, 3)`` plan is where the ego should be at ``0.5 (j + 1)`` s.
:func:`densify_plan` turns plan + current pose into a reference at 10 Hz (41 states, 0 .. 4 s): the path is the
polyline through the poses, and the distance along it follows a monotone cubic (PCHIP) in time, starting at the
ego's current speed -- so a plan that stops never makes the reference roll backwards.

Tracker: speed by feed-forward acceleration + PI-free proportional terms on speed and along-track position error,
steering by pure pursuit on the reference path; both clipped to :class:`TrackerConfig`'s limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from editwm_env.fields import check_fields, checked

__all__ = [
    "TrackerConfig",
    "DensePlan",
    "densify_plan",
    "control",
    "prepare",
    "bicycle_step",
    "rollout",
    "limit_jerk",
    "PLAN_DT",
    "SIM_DT",
    "PLAN_STEPS",
    "DENSE_STEPS",
]

PLAN_DT = 0.5  # [s] between plan poses
SIM_DT = 0.1  # [s] simulation sub-step
PLAN_STEPS = 8  # poses per plan (4 s)
DENSE_STEPS = 41  # 10 Hz states over 0 .. 4 s, including t = 0


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker gains and the physical limits of the ego vehicle."""

    lookahead_time: float = checked(0.5, ge=0.0, le=5.0)
    """Pure-pursuit look-ahead distance per unit speed [s]."""
    min_lookahead: float = checked(2.5, gt=0.0, le=50.0)
    """Minimum pure-pursuit look-ahead distance [m]."""
    k_speed: float = checked(1.5, ge=0.0, le=20.0)
    """Proportional gain on speed error [1/s]."""
    k_position: float = checked(1.5, ge=0.0, le=20.0)
    """Proportional gain on along-track position error [1/s^2]."""
    max_accel: float = checked(4.0, gt=0.0, le=20.0)
    """Largest acceleration the ego can command [m/s^2]."""
    min_accel: float = checked(-9.0, ge=-20.0, lt=0.0)
    """Hardest braking the ego can command [m/s^2]."""
    max_steer: float = checked(np.pi / 4, gt=0.0, lt=np.pi / 2)
    """Largest front-wheel steering angle [rad]."""
    length: float = checked(5.0, gt=0.0, le=30.0)
    """Vehicle length used by highway-env's bicycle model (heading rate = v sin(beta) / (length / 2)) [m]."""
    max_speed: float = checked(40.0, gt=0.0, le=100.0)
    """highway-env's Vehicle.MAX_SPEED [m/s]."""
    max_jerk: float = checked(4.0, gt=0.0, le=200.0)
    """Largest change of the acceleration command per second [m/s^3] (a drivetrain is not a step function;
    nuPlan's comfort bound on longitudinal jerk is 4.13)."""
    emergency_jerk: float = checked(20.0, gt=0.0, le=1000.0)
    """Jerk allowed when the command brakes harder than ``emergency_accel`` [m/s^3]."""
    emergency_accel: float = checked(-4.05, ge=-20.0, lt=0.0)
    """Below this command [m/s^2] braking is an emergency and may build up at ``emergency_jerk``."""

    def __post_init__(self) -> None:
        check_fields(self, "tracker")


@dataclass(frozen=True)
class DensePlan:
    """A plan resampled at 10 Hz. Shapes: ``xy (K, 41, 2)``, the rest ``(K, 41)``; index ``i`` is ``t = 0.1 i`` s."""

    xy: np.ndarray  # [m]
    heading: np.ndarray  # [rad]
    speed: np.ndarray  # [m/s]
    accel: np.ndarray  # [m/s^2]
    s: np.ndarray  # [m] distance along the path from the current position


def _pchip_slopes(t: np.ndarray, y: np.ndarray, m0: np.ndarray) -> np.ndarray:
    """Monotone cubic slopes. ``t (n,)``, ``y (K, n)`` non-decreasing, ``m0 (K,)`` wanted start slope."""
    h = np.diff(t)  # (n-1,)
    delta = np.diff(y, axis=1) / h  # (K, n-1)
    m = np.zeros_like(y)
    # interior: the three-point derivative (exact for constant acceleration), zero at flat spots, then limited
    # to 3x the neighbouring secants -- Fritsch-Carlson's sufficient condition for a monotone cubic
    d0, d1 = delta[:, :-1], delta[:, 1:]
    m3 = (d0 * h[1:] + d1 * h[:-1]) / (h[1:] + h[:-1])
    m[:, 1:-1] = np.where((d0 > 0) & (d1 > 0), np.minimum(m3, 3.0 * np.minimum(d0, d1)), 0.0)
    m[:, 0] = np.clip(m0, 0.0, 3.0 * delta[:, 0])
    # end: quadratic extrapolation of the last two secants (exact for constant acceleration)
    m_end = delta[:, -1] + (delta[:, -1] - delta[:, -2]) * h[-1] / (h[-1] + h[-2])
    m[:, -1] = np.clip(m_end, 0.0, 3.0 * delta[:, -1])
    return m


def densify_plan(plan_world: np.ndarray, pose: np.ndarray, speed: np.ndarray) -> DensePlan:
    """Resample plans to 10 Hz.

    Args:
        plan_world: (K, 8, 3) world poses (x, y, heading) at 0.5 .. 4.0 s.
        pose: (K, 3) or (3,) current world pose.
        speed: (K,) or scalar current speed [m/s].

    Returns:
        :class:`DensePlan` with K plans of 41 states.
    """
    plan_world = np.asarray(plan_world, dtype=np.float64)
    K = plan_world.shape[0]
    pose = np.broadcast_to(np.asarray(pose, dtype=np.float64), (K, 3))
    speed = np.broadcast_to(np.asarray(speed, dtype=np.float64), (K,))
    pts = np.concatenate([pose[:, None, :], plan_world], axis=1)  # (K, 9, 3)
    seg = np.linalg.norm(np.diff(pts[:, :, :2], axis=1), axis=-1)  # (K, 8)
    S = np.concatenate([np.zeros((K, 1)), np.cumsum(seg, axis=1)], axis=1)  # (K, 9)
    t_knot = np.arange(PLAN_STEPS + 1) * PLAN_DT  # (9,)
    m = _pchip_slopes(t_knot, S, speed)  # (K, 9)

    t = np.arange(DENSE_STEPS) * SIM_DT  # (41,)
    j = np.minimum((t / PLAN_DT).astype(int), PLAN_STEPS - 1)  # knot interval of each dense time
    h = PLAN_DT
    u = (t - t_knot[j]) / h  # (41,)
    h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2
    s = h00 * S[:, j] + h10 * h * m[:, j] + h01 * S[:, j + 1] + h11 * h * m[:, j + 1]  # (K, 41)
    d00, d10, d01, d11 = (6 * u**2 - 6 * u) / h, 3 * u**2 - 4 * u + 1, (-6 * u**2 + 6 * u) / h, 3 * u**2 - 2 * u
    v = d00 * S[:, j] + d10 * m[:, j] + d01 * S[:, j + 1] + d11 * m[:, j + 1]  # (K, 41)
    e00, e10, e01, e11 = (12 * u - 6) / h**2, (6 * u - 4) / h, (-12 * u + 6) / h**2, (6 * u - 2) / h
    a = e00 * S[:, j] + e10 * m[:, j] + e01 * S[:, j + 1] + e11 * m[:, j + 1]  # (K, 41)
    s = np.maximum.accumulate(np.maximum(s, 0.0), axis=1)
    v = np.maximum(v, 0.0)

    xy, heading = _along_polyline(pts, S, s)
    return DensePlan(xy=xy, heading=heading, speed=v, accel=a, s=s)


def _along_polyline(pts: np.ndarray, S: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points at arc lengths ``s (K, T)`` on polylines ``pts (K, n, 3)`` with cumulative lengths ``S (K, n)``;
    beyond the end the polyline is extended straight along its last pose heading."""
    K, n = S.shape
    idx = np.clip(np.sum(S[:, None, :] <= s[:, :, None], axis=-1) - 1, 0, n - 2)  # (K, T)
    rows = np.arange(K)[:, None]
    s0, s1 = S[rows, idx], S[rows, idx + 1]
    p0, p1 = pts[rows, idx, :2], pts[rows, idx + 1, :2]
    h0, h1 = pts[rows, idx, 2], pts[rows, idx + 1, 2]
    length = s1 - s0
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(length > 1e-9, np.clip((s - s0) / length, 0.0, 1.0), 1.0)
    xy = p0 + w[..., None] * (p1 - p0)
    dh = (h1 - h0 + np.pi) % (2 * np.pi) - np.pi
    heading = h0 + w * dh
    beyond = np.maximum(s - S[:, -1:], 0.0)  # (K, T)
    last_h = pts[:, -1, 2][:, None]
    xy = xy + beyond[..., None] * np.stack([np.cos(last_h), np.sin(last_h)], axis=-1) * (s > S[:, -1:])[..., None]
    return xy, heading


class _Reference:
    """Per-rollout invariants of a :class:`DensePlan`, laid out time-major ``(41, K)`` so that each sub-step reads
    contiguous rows, plus flat ``(K * 41,)`` copies for gathers. Pure speed-up: the values are the ones
    :func:`control` used to recompute at every call."""

    def __init__(self, ref: DensePlan):
        K = ref.xy.shape[0]
        self.K = K
        self.rows41 = np.arange(K) * DENSE_STEPS  # (K,) flat offset of each row
        self.rx = np.ascontiguousarray(ref.xy[:, :, 0])  # (K, 41)
        self.ry = np.ascontiguousarray(ref.xy[:, :, 1])  # (K, 41)
        self.rx_flat, self.ry_flat = self.rx.ravel(), self.ry.ravel()
        self.s_flat = np.ascontiguousarray(ref.s).ravel()  # (K * 41,)
        # the pure-pursuit path's arc lengths, made strictly increasing exactly as before
        self.S = ref.s + np.arange(DENSE_STEPS) * 1e-9  # (K, 41)
        self.S_flat = self.S.ravel()
        self.S_end = self.S[:, -1].copy()  # (K,)
        last_h = ref.heading[:, -1]
        self.end_dir = np.stack([np.cos(last_h), np.sin(last_h)])  # (2, K)
        hT = np.ascontiguousarray(ref.heading.T)  # (41, K)
        self.cos_hT, self.sin_hT = np.cos(hT), np.sin(hT)
        self.xT = np.ascontiguousarray(ref.xy[:, :, 0].T)  # (41, K)
        self.yT = np.ascontiguousarray(ref.xy[:, :, 1].T)
        self.accelT = np.ascontiguousarray(ref.accel.T)
        self.speedT = np.ascontiguousarray(ref.speed.T)
        self.buf_a = np.empty((K, DENSE_STEPS))
        self.buf_b = np.empty((K, DENSE_STEPS))
        self.buf_gt = np.empty((K, DENSE_STEPS), dtype=bool)
        self.gt_flat = self.buf_gt.ravel()


def _control(
    cfg: TrackerConfig, x: np.ndarray, y: np.ndarray, h: np.ndarray, v: np.ndarray, ref: _Reference, step: int
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`control` on a prepared reference; ``x, y, h, v`` each (K,)."""
    nxt = min(step + 1, DENSE_STEPS - 1)
    # -- longitudinal: feed-forward + speed error + along-track position error against the reference now
    dx = ref.xT[step] - x
    dy = ref.yT[step] - y
    along = dx * ref.cos_hT[step] + dy * ref.sin_hT[step]
    accel = ref.accelT[step] + cfg.k_speed * (ref.speedT[nxt] - v) + cfg.k_position * along
    accel = np.minimum(np.maximum(accel, cfg.min_accel), cfg.max_accel)

    # -- lateral: pure pursuit on the reference path
    a, b = ref.buf_a, ref.buf_b
    np.subtract(ref.rx, x[:, None], out=a)
    np.multiply(a, a, out=a)
    np.subtract(ref.ry, y[:, None], out=b)
    np.multiply(b, b, out=b)
    np.add(a, b, out=a)  # (K, 41) squared distances to the reference points
    i = a.argmin(axis=1)
    lookahead = np.maximum(cfg.min_lookahead, cfg.lookahead_time * np.maximum(v, 0.0))
    s_target = ref.s_flat.take(ref.rows41 + i) + lookahead  # (K,)
    # target point: interpolate the dense path at s_target (extend straight beyond its end)
    gt = np.greater(ref.S, s_target[:, None], out=ref.buf_gt)  # (K, 41)
    j = gt.argmax(axis=1)  # first knot beyond s_target (0 if none)
    count = np.where(ref.gt_flat.take(ref.rows41 + j), j, DENSE_STEPS)  # knots at or before s_target
    fi = ref.rows41 + np.minimum(np.maximum(count - 1, 0), DENSE_STEPS - 2)  # (K,) flat index of the segment
    fi1 = fi + 1
    s0 = ref.S_flat.take(fi)  # (K,) arc length at the segment's ends
    length = ref.S_flat.take(fi1) - s0
    valid = length > 1e-9
    w = np.where(valid, np.minimum(np.maximum((s_target - s0) / np.where(valid, length, 1.0), 0.0), 1.0), 1.0)
    beyond = np.maximum(s_target - ref.S_end, 0.0)
    px0, py0 = ref.rx_flat.take(fi), ref.ry_flat.take(fi)  # (K,) each: the segment's start
    tx = px0 + w * (ref.rx_flat.take(fi1) - px0) + beyond * ref.end_dir[0] - x
    ty = py0 + w * (ref.ry_flat.take(fi1) - py0) + beyond * ref.end_dir[1] - y
    dist = np.maximum(np.hypot(tx, ty), 1e-3)
    alpha = np.arctan2(ty, tx) - h
    curvature = 2.0 * np.sin(alpha) / dist
    sin_beta = np.minimum(np.maximum(curvature * cfg.length / 2.0, -0.99), 0.99)
    beta = np.arcsin(sin_beta)
    steer = np.minimum(np.maximum(np.arctan(2.0 * np.tan(beta)), -cfg.max_steer), cfg.max_steer)
    return accel, steer


def limit_jerk(cfg: TrackerConfig, accel: np.ndarray, prev_accel: np.ndarray | None, dt: float = SIM_DT) -> np.ndarray:
    """Rate-limit acceleration commands (K,) against the previous ones (K,) or None (no limit)."""
    if prev_accel is None:
        return accel
    rate = np.where(accel < cfg.emergency_accel, cfg.emergency_jerk, cfg.max_jerk) * dt
    return prev_accel + np.minimum(np.maximum(accel - prev_accel, -rate), rate)  # np.clip's value, less dispatch


def prepare(ref: DensePlan) -> _Reference:
    """``ref`` laid out for :func:`control` once, for a loop that calls it every sub-step on the same reference."""
    return _Reference(ref)


def control(cfg: TrackerConfig, state: np.ndarray, ref: DensePlan | _Reference, step: int,
            prev_accel: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Acceleration [m/s^2] and steering [rad] commands, each (K,), for states (K, 4) at reference index ``step``
    (t = 0.1 step s) of ``ref`` (a :class:`DensePlan`, or :func:`prepare`'s layout of one). The command is held for
    one sub-step; with ``prev_accel`` (K,) it is jerk-limited."""
    state = np.asarray(state, dtype=np.float64)
    prep = ref if isinstance(ref, _Reference) else _Reference(ref)
    a, d = _control(cfg, state[:, 0], state[:, 1], state[:, 2], state[:, 3], prep, step)
    return limit_jerk(cfg, a, prev_accel), d


def bicycle_step(cfg: TrackerConfig, state: np.ndarray, accel: np.ndarray, steer: np.ndarray, dt: float) -> np.ndarray:
    """highway-env's ``Vehicle.step`` for arrays, with the ego's no-reversing floor. (K, 4) -> (K, 4)."""
    return np.stack(_bicycle(cfg, state[:, 0], state[:, 1], state[:, 2], state[:, 3], accel, steer, dt), axis=1)


def _bicycle(
    cfg: TrackerConfig,
    x: np.ndarray,
    y: np.ndarray,
    h: np.ndarray,
    v: np.ndarray,
    accel: np.ndarray,
    steer: np.ndarray,
    dt: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`bicycle_step` on separate (K,) state components."""
    a = np.where(v > cfg.max_speed, np.minimum(accel, cfg.max_speed - v), accel)
    beta = np.arctan(0.5 * np.tan(steer))
    hb = h + beta
    x2 = x + v * np.cos(hb) * dt
    y2 = y + v * np.sin(hb) * dt
    h2 = h + v * np.sin(beta) / (cfg.length / 2) * dt
    v2 = np.maximum(v + a * dt, 0.0)
    return x2, y2, h2, v2


def rollout(
    cfg: TrackerConfig, state0: np.ndarray, ref: DensePlan, n_steps: int = DENSE_STEPS - 1, dt: float = SIM_DT,
    accel0: np.ndarray | float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Track ``ref`` from ``state0 (K, 4)`` for ``n_steps`` sub-steps. ``accel0`` is the acceleration command
    in force before the first step (scalar or (K,)); None leaves the first command unlimited.

    Returns:
        states (K, n_steps + 1, 4) including the start, accel (K, n_steps) and steer (K, n_steps) commands.
    """
    state0 = np.asarray(state0, dtype=np.float64)
    K = state0.shape[0]
    prep = _Reference(ref)
    statesT = np.empty((n_steps + 1, 4, K))  # time-major while integrating
    accels = np.empty((n_steps, K))
    steers = np.empty((n_steps, K))
    statesT[0] = state0.T
    x, y, h, v = statesT[0]
    prev = None if accel0 is None else np.broadcast_to(np.asarray(accel0, dtype=np.float64), (K,))
    for k in range(n_steps):
        a, d = _control(cfg, x, y, h, v, prep, k)
        a = limit_jerk(cfg, a, prev, dt)
        prev = a
        accels[k], steers[k] = a, d
        x, y, h, v = _bicycle(cfg, x, y, h, v, a, d, dt)
        statesT[k + 1, 0], statesT[k + 1, 1], statesT[k + 1, 2], statesT[k + 1, 3] = x, y, h, v
    states = np.ascontiguousarray(statesT.transpose(2, 0, 1))  # (K, n_steps + 1, 4)
    return states, np.ascontiguousarray(accels.T), np.ascontiguousarray(steers.T)
