"""HC and EC -- comfort, from Savitzky-Golay derivatives of the ego states (nuPlan's ``state_extractors``).

nuPlan reads acceleration off the simulator state and differentiates it; our states are (x, y, heading, speed), so
the "state" acceleration and yaw rate are central differences (``sg_raw_window = 3``) of speed and heading, and the
lateral acceleration is speed x yaw rate. From there on the pipeline is nuPlan's:

* longitudinal / lateral acceleration and acceleration magnitude: the raw values smoothed (window 7, order 2);
* jerk (of the acceleration magnitude) and longitudinal jerk: first derivative of the raw values (window 15, order 2);
* yaw rate: first derivative of the unwrapped heading (window 15, order 2);
* yaw acceleration: second derivative of the unwrapped heading (window 15, order 3).

Each filter is scipy's ``savgol_filter`` with its default ``mode="interp"`` (the edge samples are read off a
polynomial fitted to the first / last window), written as a (T, T) matrix in numpy.

HC: 1.5 s of real history prepended, every nuPlan bound must hold at every state.
EC: the previous decision's simulated states shifted by 0.5 s (prev[5:41]) against the current ones (cur[0:36]);
the RMS differences of acceleration magnitude, jerk, yaw rate and yaw acceleration must stay within NAVSIM v2's
bounds. Without a previous decision EC is 1.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from math import factorial

import numpy as np

from editwm_env.metrics.config import MetricConfig

__all__ = ["savgol_matrix", "ComfortSignals", "comfort_signals", "within_comfort_bounds", "history_comfort",
           "extended_comfort"]


@lru_cache(maxsize=64)
def _savgol_matrix(T: int, window: int, order: int, deriv: int, dt: float) -> np.ndarray:
    w = min(window, T if T % 2 else T - 1)
    if w <= order:
        raise ValueError(f"Savitzky-Golay needs more than {order} samples in the window, got {w} (series of {T})")
    half = w // 2
    pos = np.arange(w, dtype=np.float64)
    fit = np.linalg.pinv(pos[:, None] ** np.arange(order + 1)[None, :])  # (order+1, w): samples -> coefficients

    def row_at(x: float) -> np.ndarray:
        # d-th derivative of the fitted polynomial at position x, as weights on the window's samples
        p = np.arange(deriv, order + 1)
        scale = np.array([factorial(k) / factorial(k - deriv) for k in p]) * float(x) ** (p - deriv)
        return scale @ fit[deriv:] / dt**deriv  # (w,)

    M = np.zeros((T, T))
    centre = row_at(half)
    for i in range(T):
        if i < half:
            M[i, :w] = row_at(i)
        elif i >= T - half:
            M[i, T - w :] = row_at(i - (T - w))
        else:
            M[i, i - half : i + half + 1] = centre
    M.setflags(write=False)
    return M


def savgol_matrix(T: int, window: int, order: int, deriv: int, dt: float) -> np.ndarray:
    """(T, T) matrix of scipy's ``savgol_filter(y, window, order, deriv, delta=dt, mode="interp")``: the filtered
    series is ``y @ M.T`` for ``y (..., T)``. Windows longer than the series shrink to it (nuPlan does the same).
    Read-only and cached."""
    return _savgol_matrix(int(T), int(window), int(order), int(deriv), float(dt))


@dataclass(frozen=True)
class ComfortSignals:
    """Smoothed kinematics of a state series; every field ``(..., T)``, units [m/s^2], [m/s^3], [rad/s], [rad/s^2]."""

    lon_accel: np.ndarray
    lat_accel: np.ndarray
    accel: np.ndarray  # magnitude
    jerk: np.ndarray  # derivative of the acceleration magnitude
    lon_jerk: np.ndarray
    yaw_rate: np.ndarray
    yaw_accel: np.ndarray


def comfort_signals(states: np.ndarray, cfg: MetricConfig = MetricConfig()) -> ComfortSignals:
    """``states (..., T, 4)`` at ``cfg.dt`` -> :class:`ComfortSignals`."""
    T = states.shape[-2]
    dt = cfg.dt
    v = states[..., 3]  # (..., T)
    psi = np.unwrap(states[..., 2], axis=-1)
    raw = savgol_matrix(T, cfg.sg_raw_window, 2, 1, dt).T
    smooth = savgol_matrix(T, cfg.sg_accel_window, cfg.sg_accel_order, 0, dt).T
    d1 = savgol_matrix(T, cfg.sg_deriv_window, cfg.sg_deriv_order, 1, dt).T
    d2 = savgol_matrix(T, cfg.sg_deriv_window, cfg.sg_second_deriv_order, 2, dt).T
    a_lon = v @ raw  # "state" longitudinal acceleration
    a_lat = v * (psi @ raw)  # "state" lateral acceleration: speed x yaw rate
    a_mag = np.hypot(a_lon, a_lat)
    return ComfortSignals(
        lon_accel=a_lon @ smooth,
        lat_accel=a_lat @ smooth,
        accel=a_mag @ smooth,
        jerk=a_mag @ d1,
        lon_jerk=a_lon @ d1,
        yaw_rate=psi @ d1,
        yaw_accel=psi @ d2,
    )


def within_comfort_bounds(sig: ComfortSignals, cfg: MetricConfig = MetricConfig()) -> np.ndarray:
    """(..., T) bool: every nuPlan comfort bound holds at that state."""
    return (
        (sig.lon_accel > cfg.min_lon_accel)
        & (sig.lon_accel < cfg.max_lon_accel)
        & (np.abs(sig.lat_accel) < cfg.max_abs_lat_accel)
        & (np.abs(sig.jerk) < cfg.max_abs_jerk)
        & (np.abs(sig.lon_jerk) < cfg.max_abs_lon_jerk)
        & (np.abs(sig.yaw_rate) < cfg.max_abs_yaw_rate)
        & (np.abs(sig.yaw_accel) < cfg.max_abs_yaw_accel)
    )


def history_comfort(states: np.ndarray, history: np.ndarray, cfg: MetricConfig = MetricConfig()) -> np.ndarray:
    """HC of every plan.

    Args:
        states: (K, T, 4) simulated states; ``states[:, 0]`` is the current state.
        history: (H, 4) real states ending with the current one (H >= cfg.history_steps + 1, 16 by default);
            the ``cfg.history_steps`` before the current one are prepended.

    Returns:
        (K,) in {0, 1}.
    """
    n = cfg.history_steps
    past = np.broadcast_to(history[-n - 1 : -1], (states.shape[0], n, 4))
    sig = comfort_signals(np.concatenate([past, states], axis=1), cfg)  # fields (K, n + T)
    return np.where(within_comfort_bounds(sig, cfg).all(axis=1), 1.0, 0.0)


def extended_comfort(
    states: np.ndarray, prev_states: np.ndarray | None, cfg: MetricConfig = MetricConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """EC of every plan against the previous decision's simulated executed states.

    Args:
        states: (K, T, 4) simulated states of this decision.
        prev_states: (T, 4) simulated states of the plan executed 0.5 s earlier, or None (first decision).

    Returns:
        (K,) EC in {0, 1}, and (K, 4) RMS differences of (acceleration, jerk, yaw rate, yaw acceleration)
        (zeros without a previous decision).
    """
    K, T, _ = states.shape
    if prev_states is None:
        return np.ones(K), np.zeros((K, 4))
    shift = cfg.ec_overlap_shift
    cur = comfort_signals(states[:, : T - shift], cfg)  # fields (K, T - shift)
    prev = comfort_signals(prev_states[shift:], cfg)  # fields (T - shift,)
    rms = np.stack(
        [
            np.sqrt(np.mean((getattr(cur, f) - getattr(prev, f)) ** 2, axis=-1))
            for f in ("accel", "jerk", "yaw_rate", "yaw_accel")
        ],
        axis=-1,
    )  # (K, 4)
    bounds = np.array([cfg.ec_max_accel_rms, cfg.ec_max_jerk_rms, cfg.ec_max_yaw_rate_rms, cfg.ec_max_yaw_accel_rms])
    return np.where((rms <= bounds).all(axis=-1), 1.0, 0.0), rms
