"""The one entry point of the proxy EPDMS: score candidate plans, the expert plan and extra plans in one pass.

Every row (candidates, then the expert, then extras) is densified and simulated with the same tracker from the
ego's current state, then scored on its 41 simulated states against the forecast and the map. The score of a row
depends only on (its plan, forecast, map, history, previous plan) -- except EP, whose normaliser is the best
admissible progress among the candidates and the expert (NAVSIM's pool normalisation).

The forecast is shared by every row or holds one future per row (:mod:`editwm_env.forecast.base`): then row r --
in the order candidates, expert, extras -- is scored against future r, and R identical futures score exactly like
the shared one.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from editwm_env.forecast.base import Forecast
from editwm_env.core.frames import pose_ego_to_world, wrap_angle
from editwm_env.metrics.collision import no_at_fault_collision
from editwm_env.metrics.comfort import extended_comfort, history_comfort
from editwm_env.metrics.config import MetricConfig
from editwm_env.metrics.direction import driving_direction_compliance, oncoming_distance
from editwm_env.metrics.drivable import drivable_area_compliance
from editwm_env.metrics.epdms import COMPONENTS, INDEX, epdms, human_filter, multiplier_product
from editwm_env.metrics.geometry import box_corners, centre_on_map, ego_areas
from editwm_env.metrics.lane_keeping import lane_keeping, longest_deviation
from editwm_env.metrics.progress import ego_progress, progress_lane, raw_progress
from editwm_env.metrics.traffic_lights import traffic_light_compliance
from editwm_env.metrics.ttc import time_to_collision
from editwm_env.core.roadmap import RoadMap
from editwm_env.core.tracker import DENSE_STEPS, PLAN_STEPS, TrackerConfig, densify_plan, rollout

__all__ = ["RowDetails", "PlanScores", "ScoringInputs", "score_plans", "simulate_plans", "current_accel",
           "raw_components"]

_NC = len(COMPONENTS)


@dataclass(frozen=True)
class RowDetails:
    """Per-row diagnostics; every field ``(R,)``, rows in the order candidates (K), expert (1), extras (E)."""

    collision_index: np.ndarray
    """First state of an at-fault collision, -1 if none."""
    collision_object: np.ndarray
    """Forecast object index of that collision, -1 if none."""
    ttc_index: np.ndarray
    """First state with an at-fault TTC overlap, -1 if none."""
    ttc_horizon: np.ndarray
    """Smallest projection [s] of that overlap (0 means an actual contact), inf if none."""
    off_road_steps: np.ndarray
    """States with a corner off the drivable area."""
    oncoming_distance: np.ndarray
    """Largest distance driven in the oncoming region within any DDC window [m]."""
    lane_deviation_steps: np.ndarray
    """Longest run of states > 0.5 m from every lane centreline."""
    progress: np.ndarray
    """Raw progress along the ego's lane [m]."""
    ec_rms: np.ndarray
    """(R, 4) RMS differences against the previous plan: acceleration, jerk, yaw rate, yaw acceleration."""


@dataclass(frozen=True)
class PlanScores:
    """Proxy EPDMS of K candidates, the expert and E extra plans. Sub-score columns are :data:`COMPONENTS`.

    ``raw`` rows are scored without the human filter (EP normalised among rows with non-zero raw multipliers);
    ``filtered`` rows are the official ones: the human filter applied with the expert's raw row as reference
    where ``human_filter_applied`` (EP normalised among rows with non-zero filtered multipliers), else equal to
    ``raw`` -- the official score is ``epdms``, computed from ``filtered``.
    """

    raw: np.ndarray  # (K, 9)
    filtered: np.ndarray  # (K, 9)
    epdms: np.ndarray  # (K,) from filtered: the official score
    epdms_raw: np.ndarray  # (K,) from raw
    expert_raw: np.ndarray  # (9,)
    expert_filtered: np.ndarray  # (9,) the expert filtered against itself (what an identical candidate scores)
    expert_epdms: float  # from expert_filtered
    expert_epdms_raw: float  # from expert_raw
    extra_raw: np.ndarray  # (E, 9)
    extra_filtered: np.ndarray  # (E, 9)
    extra_epdms: np.ndarray  # (E,)
    extra_epdms_raw: np.ndarray  # (E,)
    states: np.ndarray  # (K, 41, 4) simulated candidates, world (x, y, heading, speed)
    expert_states: np.ndarray  # (41, 4) simulated expert plan
    extra_states: np.ndarray  # (E, 41, 4)
    progress_normaliser: float  # [m] best admissible (filtered) progress; EP is 1 for all if <= 5 m
    details: RowDetails  # per-row diagnostics, R = K + 1 + E rows
    human_filter_applied: bool = True  # False: the ego's state was not the expert's own, filtered == raw

    @property
    def num_candidates(self) -> int:
        return self.raw.shape[0]


# -- validation -----------------------------------------------------------------------------------------------------
def _array(value, name: str, shape: tuple, hint: str) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        dims = ["N" if s is None else str(s) for s in shape]
        want = f"({dims[0]},)" if len(dims) == 1 else "(" + ", ".join(dims) + ")"
        raise ValueError(f"{name} must have shape {want} ({hint}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(
            f"{name} must be finite ({hint}); it holds NaN or inf at {np.argwhere(~np.isfinite(a))[:3].tolist()}"
        )
    return a


def _validate_history(history: np.ndarray, ego_state: np.ndarray, cfg: MetricConfig) -> np.ndarray:
    n = cfg.history_steps + 1
    history = _array(history, "history", (None, 4), f"world states at {cfg.dt} s ending with the current state")
    if history.shape[0] < n:
        raise ValueError(
            f"history must hold at least {n} states ({cfg.history_length} s at {cfg.dt} s, last = current), "
            f"got {history.shape[0]}; warm the scene up before the first decision instead of padding"
        )
    last = history[-1]
    if not (
        np.allclose(last[[0, 1, 3]], ego_state[[0, 1, 3]], atol=1e-6) and abs(wrap_angle(last[2] - ego_state[2])) < 1e-6
    ):
        raise ValueError(f"history[-1] must be the current ego state {ego_state.tolist()}, got {last.tolist()}")
    return history


# -- the pipeline ---------------------------------------------------------------------------------------------------
def simulate_plans(plans_world: np.ndarray, ego_state: np.ndarray, tracker_cfg: TrackerConfig,
                   accel0: float | None = None) -> np.ndarray:
    """Densify and track ``plans_world (R, 8, 3)`` from ``ego_state (4,)`` -> ``(R, 41, 4)`` simulated states.
    ``accel0`` is the acceleration command in force now (the tracker is jerk-limited against it)."""
    R = plans_world.shape[0]
    ref = densify_plan(plans_world, ego_state[:3], ego_state[3])
    states, _, _ = rollout(tracker_cfg, np.broadcast_to(ego_state, (R, 4)).copy(), ref, accel0=accel0)
    return states


def current_accel(history: np.ndarray, dt: float) -> float:
    """The acceleration command of the last sub-step, from the last two history states (R, 4) [m/s^2]: the
    bicycle integrates v += a dt exactly, so this is the command itself (while the speed is above 0)."""
    return float((history[-1, 3] - history[-2, 3]) / dt)


def raw_components(
    states: np.ndarray,
    forecast: Forecast,
    roadmap: RoadMap,
    history: np.ndarray,
    prev_states: np.ndarray | None,
    ego_state: np.ndarray,
    cfg: MetricConfig = MetricConfig(),
) -> tuple[np.ndarray, dict]:
    """Every component except EP for simulated ``states (R, 41, 4)``.

    Returns:
        (R, 9) sub-scores with the EP column left at NaN, and a dict of (R,) diagnostics (see :class:`RowDetails`).
    """
    R = states.shape[0]
    corners = box_corners(states[..., :2], states[..., 2], cfg.ego_length, cfg.ego_width)  # (R, 41, 4, 2)
    areas = ego_areas(corners, roadmap)
    nc = no_at_fault_collision(states, forecast, areas, cfg)
    ttc = time_to_collision(states, forecast, areas, nc.ignore_from, cfg)
    centre = centre_on_map(states, roadmap)
    onc = oncoming_distance(states, centre.oncoming, cfg=cfg)
    dev = longest_deviation(centre.centreline_distance, cfg)
    ec, ec_rms = extended_comfort(states, prev_states, cfg)
    sub = np.full((R, _NC), np.nan)
    sub[:, INDEX["NC"]] = nc.score
    sub[:, INDEX["DAC"]] = drivable_area_compliance(areas)
    sub[:, INDEX["DDC"]] = driving_direction_compliance(onc, cfg)
    sub[:, INDEX["TL"]] = traffic_light_compliance(states)
    sub[:, INDEX["TTC"]] = ttc.score
    sub[:, INDEX["LK"]] = lane_keeping(dev, cfg)
    sub[:, INDEX["HC"]] = history_comfort(states, history, cfg)
    sub[:, INDEX["EC"]] = ec
    details = dict(
        collision_index=nc.time_index,
        collision_object=nc.object_index,
        ttc_index=ttc.time_index,
        ttc_horizon=ttc.horizon,
        off_road_steps=areas.off_road.sum(axis=1),
        oncoming_distance=onc,
        lane_deviation_steps=dev,
        progress=raw_progress(states, progress_lane(roadmap, ego_state)),
        ec_rms=ec_rms,
    )
    return sub, details


def _with_progress(sub: np.ndarray, progress: np.ndarray, n_pool: int, cfg: MetricConfig) -> tuple[np.ndarray, float]:
    """Fill the EP column of ``sub (R, 9)``; rows ``:n_pool`` may set the normaliser."""
    admissible = multiplier_product(sub) > 0
    admissible[n_pool:] = False
    ep, best = ego_progress(progress, admissible, cfg)
    out = sub.copy()
    out[:, INDEX["EP"]] = ep
    return out, best


def score_plans(
    plans_ego: np.ndarray,
    ego_state: np.ndarray,
    history: np.ndarray,
    forecast: Forecast,
    roadmap: RoadMap,
    cfg: MetricConfig = MetricConfig(),
    tracker_cfg: TrackerConfig = TrackerConfig(),
    prev_states: np.ndarray | None = None,
    extra_plans_ego: np.ndarray | None = None,
    apply_human_filter: bool = True,
) -> PlanScores:
    """Proxy EPDMS of K candidate plans (and the expert, and E extra plans), vectorised over all of them.

    Args:
        plans_ego: (K, 8, 3) candidate poses (x, y, heading) at 0.5 .. 4 s in the ego frame at t (x forward, y left).
        ego_state: (4,) current world state (x, y, heading, speed).
        history: (16, 4) world states at t - 1.5 .. t, 0.1 s apart; the last row is ``ego_state``.
        forecast: other objects' boxes at t .. t + 4 s and the expert's states (its plan is scored like the rest);
            shared by every row, or per plan with K + 1 + E futures (candidates, expert, extras: row r against
            future r).
        roadmap: lane geometry of the scene.
        cfg: metric thresholds; tracker_cfg: the tracker that simulates every plan.
        prev_states: (41, 4) simulated states of the plan executed at the previous decision (0.5 s ago), or None.
        extra_plans_ego: (E, 8, 3) more plans in the ego frame (e.g. an externally supplied executed trajectory):
            scored with the candidates' EP normaliser, never setting it.
        apply_human_filter: whether the expert plan is a human reference here, i.e. the ego's state is the
            expert's own (NAVSIM filters original log frames only): True for expert-driven scenes, False on states
            an agent drove to (the env decides, see ``EnvConfig.human_filter``). False: ``filtered`` equals ``raw``.

    Returns:
        :class:`PlanScores`.
    """
    if not isinstance(apply_human_filter, (bool, np.bool_)):
        raise TypeError(f"apply_human_filter must be a bool, got {apply_human_filter!r}")
    ego_state = _array(ego_state, "ego_state", (4,), "world x, y, heading, speed")
    plans_ego = _array(plans_ego, "plans_ego", (None, PLAN_STEPS, 3), "ego-frame x, y, heading at 0.5 .. 4 s")
    extra = (
        np.zeros((0, PLAN_STEPS, 3))
        if extra_plans_ego is None
        else _array(extra_plans_ego, "extra_plans_ego", (None, PLAN_STEPS, 3), "ego-frame plans, like plans_ego")
    )
    history = _validate_history(history, ego_state, cfg)
    if not isinstance(forecast, Forecast):
        raise TypeError(f"forecast must be an editwm_env.forecast.Forecast, got {type(forecast).__name__}")
    if not isinstance(roadmap, RoadMap):
        raise TypeError(f"roadmap must be an editwm_env.core.roadmap.RoadMap, got {type(roadmap).__name__}")
    if prev_states is not None:
        prev_states = _array(prev_states, "prev_states", (DENSE_STEPS, 4), "the previous decision's simulated states")
    expert_world = _array(forecast.expert_plan_world(), "forecast.expert_plan_world()", (PLAN_STEPS, 3), "world poses")
    K, E = plans_ego.shape[0], extra.shape[0]
    if forecast.per_plan and forecast.num_plans != K + 1 + E:
        raise ValueError(
            f"a per-plan forecast needs one future per scored row, in the order candidates, expert, extras: "
            f"{K} + 1 + {E} = {K + 1 + E}, got {forecast.num_plans} futures"
        )

    # -- all rows: candidates, expert, extras -> world -> one vectorised simulation
    to_world = lambda p: pose_ego_to_world(p, ego_state[:2], ego_state[2])  # noqa: E731
    plans_world = np.concatenate([to_world(plans_ego), expert_world[None], to_world(extra)], axis=0)  # (R, 8, 3)
    states = simulate_plans(plans_world, ego_state, tracker_cfg, current_accel(history, cfg.dt))  # (R, 41, 4)

    sub, det = raw_components(states, forecast, roadmap, history, prev_states, ego_state, cfg)
    e = K  # the expert's row
    raw, _ = _with_progress(sub, det["progress"], K + 1, cfg)
    official = human_filter(sub, sub[e]) if apply_human_filter else sub
    flt, best = _with_progress(official, det["progress"], K + 1, cfg)
    score_raw, score_flt = epdms(raw, cfg), epdms(flt, cfg)
    ex = slice(K + 1, K + 1 + E)
    return PlanScores(
        raw=raw[:K],
        filtered=flt[:K],
        epdms=score_flt[:K],
        epdms_raw=score_raw[:K],
        expert_raw=raw[e],
        expert_filtered=flt[e],
        expert_epdms=float(score_flt[e]),
        expert_epdms_raw=float(score_raw[e]),
        extra_raw=raw[ex],
        extra_filtered=flt[ex],
        extra_epdms=score_flt[ex],
        extra_epdms_raw=score_raw[ex],
        states=states[:K],
        expert_states=states[e],
        extra_states=states[ex],
        progress_normaliser=best,
        details=RowDetails(**det),
        human_filter_applied=bool(apply_human_filter),
    )


@dataclass(frozen=True)
class ScoringInputs:
    """What one decision's candidates are scored with: :func:`score_plans`' arguments as one value (the env's
    ``EditWMEnv.scoring_inputs()``; the golden scenes store them).

    plans_ego: (K, 8, 3) candidates in the ego frame (x fwd, y left, heading CCW) at 0.5 .. 4 s [m, m, rad].
    ego_state: (4,) world (x, y, heading, speed); history: (16, 4) world states at t - 1.5 .. t, the last = ego_state.
    forecast: the other road users' futures (shared or per plan) and the expert's states.
    prev_states: (41, 4) simulated states of the plan executed 0.5 s ago, or None (the first decision).
    """

    plans_ego: np.ndarray
    ego_state: np.ndarray
    history: np.ndarray
    forecast: Forecast
    roadmap: RoadMap
    prev_states: np.ndarray | None
    cfg: MetricConfig = MetricConfig()
    tracker_cfg: TrackerConfig = TrackerConfig()
    apply_human_filter: bool = True
    """Whether the ego's state is the expert's own, so the expert plan is a human reference (see score_plans)."""

    def __post_init__(self) -> None:
        for name, want in (("plans_ego", (None, PLAN_STEPS, 3)), ("ego_state", (4,)), ("history", (None, 4))):
            shape = np.shape(getattr(self, name))
            if len(shape) != len(want) or any(w is not None and w != n for w, n in zip(want, shape)):
                raise ValueError(f"ScoringInputs.{name} must have shape {want} (None: any), got {shape}")
        if not isinstance(self.forecast, Forecast):
            raise TypeError(f"ScoringInputs.forecast must be a Forecast, got {type(self.forecast).__name__}")

    def kwargs(self) -> dict:
        """The keyword arguments of :func:`score_plans`."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def score(self, extra_plans_ego: np.ndarray | None = None) -> PlanScores:
        """:func:`score_plans` of these inputs (and ``extra_plans_ego (E, 8, 3)``)."""
        return score_plans(**self.kwargs(), extra_plans_ego=extra_plans_ego)
