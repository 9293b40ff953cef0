"""TTC -- time to collision, NAVSIM v2's constant-velocity projection test.

At every state i = 0 .. 31 the ego box is pushed forward along its heading at its current speed by 0, 0.3, 0.6 and
0.9 s and compared with each *vehicle's* actual box at time i + projection. As in NAVSIM, states where the ego is
slower than 0.005 m/s are skipped, and for every (plan, vehicle) only the first overlap, in (state, projection)
order, is classified: it is at fault -- TTC = 0 -- if the vehicle centre is within 30 deg of the ego heading, or
if the ego straddles lanes (or is off-road) and the vehicle is not behind (bearing <= 150 deg); otherwise the
vehicle is ignored from then on. Vehicles touched without fault by NC are ignored from their contact state on.
Against a per-plan forecast plan k is projected against the vehicles of future k only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from editwm_env.forecast.base import Forecast
from editwm_env.metrics.collision import STATIC, object_overlaps
from editwm_env.metrics.config import MetricConfig
from editwm_env.metrics.geometry import EgoAreas, first_per_pair, first_per_row, relative_bearing

__all__ = ["TTCResult", "time_to_collision"]


@dataclass(frozen=True)
class TTCResult:
    """TTC of K plans.

    score: (K,) in {0, 1}.
    time_index: (K,) earliest state with an at-fault projected overlap, -1 if none.
    horizon: (K,) projection [s] of that overlap (the smallest one at that state), inf if none.
    """

    score: np.ndarray
    time_index: np.ndarray
    horizon: np.ndarray


def time_to_collision(
    states: np.ndarray,
    forecast: Forecast,
    areas: EgoAreas,
    ignore_from: np.ndarray,
    cfg: MetricConfig = MetricConfig(),
) -> TTCResult:
    """TTC of every plan.

    Args:
        states: (K, T, 4) simulated ego states, T = 41 at the forecast's times.
        forecast: other objects at the same times, shared or K futures (plan k against future k); only vehicles
            (kind 0) count.
        areas: ego areas of the same states, fields (K, T).
        ignore_from: (K, M) first state from which each object is ignored (NC's not-at-fault contacts; T = never).
        cfg: thresholds; ``ttc_steps`` (0, 3, 6, 9) and ``ttc_num_states`` (32).

    Returns:
        :class:`TTCResult`.
    """
    K, T, _ = states.shape
    M = forecast.num_objects
    steps = np.asarray(cfg.ttc_steps)  # (H,)
    H, S = steps.size, cfg.ttc_num_states
    if S + steps.max() > T:
        raise ValueError(f"TTC needs states 0..{S - 1} projected by {steps.max()} steps inside {T} forecast states")
    score = np.ones(K)
    time_index = np.full(K, -1)
    horizon = np.full(K, np.inf)
    if K == 0 or M == 0:
        return TTCResult(score, time_index, horizon)

    ego = states[:, :S]  # (K, S, 4)
    vel = ego[..., 3:4] * np.stack([np.cos(ego[..., 2]), np.sin(ego[..., 2])], axis=-1)  # (K, S, 2) [m/s]
    shift = (steps * cfg.dt)[None, None, :, None] * vel[:, :, None, :]  # (K, S, H, 2)
    ego_xy = (ego[:, :, None, :2] + shift).reshape(K, S * H, 2)  # slot n = i * H + h
    ego_h = np.repeat(ego[..., 2], H, axis=1)  # (K, S * H)
    t_obj = (np.arange(S)[:, None] + steps[None, :]).reshape(-1)  # (S * H,) object time of each slot
    vehicles = np.broadcast_to(forecast.kind != STATIC, (S * H, M))
    k, n, m = object_overlaps(
        ego_xy, ego_h, forecast.xy, forecast.heading, forecast, cfg, active=vehicles, obj_slot=t_obj
    )  # every projected overlap (plan, slot, vehicle)
    i = n // H
    moving = ego[..., 3] >= cfg.ttc_stopped_speed_threshold  # (K, S)
    valid = moving[k, i] & (i < ignore_from[k, m])
    if not valid.any():
        return TTCResult(score, time_index, horizon)
    kk, nn, mm = first_per_pair(k[valid], n[valid], m[valid])  # (Q,) first valid overlap per (plan, vehicle)
    ii = nn // H  # (Q,) state of that slot
    obj_at = forecast.objects_at(kk, t_obj[nn], mm)[0]  # (Q, 2)
    bearing = relative_bearing(states[kk, ii, :2], states[kk, ii, 2], obj_at)  # (Q,) [deg]
    at_fault = (bearing < cfg.ahead_angle) | (areas.straddling[kk, ii] & ~(bearing > cfg.behind_angle))
    score[kk[at_fault]] = 0.0
    if at_fault.any():
        kf, nf, _ = first_per_row(kk[at_fault], nn[at_fault])
        time_index[kf] = nf // H
        horizon[kf] = steps[nf % H] * cfg.dt
    return TTCResult(score, time_index, horizon)
