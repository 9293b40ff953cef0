"""Every threshold of the proxy EPDMS in one frozen dataclass, with units and provenance.

Provenance tags: *NAVSIM v2* is ``navsim/planning/simulation/planner/pdm_planner/scoring/pdm_scorer.py`` and its
``PDMScorerConfig``; *nuPlan* is ``nuplan/planning/metrics`` (collision classification, comfort bounds and the
Savitzky-Golay derivatives of ``state_extractors.py``), which NAVSIM reuses. *highway-env* marks values that come
from the simulator instead (ego box, time step). See DESIGN.md section 4 for the metric table.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["MetricConfig", "METRIC_VERSION"]

METRIC_VERSION = "epdms-proxy-1"
"""Bumped whenever a rule or default below changes the scores (datasets and tables record it)."""


@dataclass(frozen=True)
class MetricConfig:
    """Thresholds and weights of the proxy EPDMS. Defaults are NAVSIM v2's unless a field says otherwise."""

    # -- time base -------------------------------------------------------------------------------------------------
    dt: float = 0.1
    """Time between simulated states [s] (highway-env at 10 Hz; NAVSIM's proposal sampling is also 0.1 s)."""
    history_length: float = 1.5
    """Real ego history prepended for history comfort [s] (NAVSIM v2: 1.5 s; here 15 states at 10 Hz)."""

    # -- ego box ---------------------------------------------------------------------------------------------------
    ego_length: float = 5.0
    """Ego box length [m] (highway-env ``Vehicle.LENGTH``; the box is centred on the state's position)."""
    ego_width: float = 2.0
    """Ego box width [m] (highway-env ``Vehicle.WIDTH``)."""

    # -- NC: no at-fault collision ---------------------------------------------------------------------------------
    stopped_speed_threshold: float = 0.05
    """At or below this speed the ego / an object counts as stopped for collision classification [m/s]
    (nuPlan ``get_collision_type``, ``stopped_speed_threshold = 5e-2``)."""
    static_collision_value: float = 0.5
    """NC value of an at-fault collision with a static object (NAVSIM v2: non-agent objects score 0.5)."""
    behind_angle: float = 150.0
    """An object whose centre lies more than this angle from the ego heading is *behind* [deg]
    (nuPlan ``is_agent_behind``, ``angle_tolerance = 150``)."""

    # -- DDC: driving direction compliance -------------------------------------------------------------------------
    ddc_window: float = 1.0
    """Window over which oncoming-region distance is summed [s] (NAVSIM v2 ``driving_direction_horizon``)."""
    ddc_compliance_threshold: float = 2.0
    """Below this oncoming distance in every window DDC = 1 [m] (NAVSIM ``driving_direction_compliance_threshold``)."""
    ddc_violation_threshold: float = 6.0
    """Below this DDC = 0.5, at or above it DDC = 0 [m] (NAVSIM ``driving_direction_violation_threshold``)."""

    # -- EP: ego progress ------------------------------------------------------------------------------------------
    progress_distance_threshold: float = 5.0
    """If the best admissible progress is at most this, every EP is 1 [m] (NAVSIM ``progress_distance_threshold``)."""

    # -- TTC: time to collision ------------------------------------------------------------------------------------
    ttc_horizons: tuple[float, ...] = (0.0, 0.3, 0.6, 0.9)
    """Constant-velocity projections of the ego box [s] (NAVSIM: ``future_time_idcs = np.arange(0, 10, 3)``)."""
    ttc_num_states: int = 32
    """TTC is checked at states 0 .. ttc_num_states - 1, so that every projection stays inside the 4 s forecast."""
    ttc_stopped_speed_threshold: float = 0.005
    """States where the ego is slower than this are skipped by TTC [m/s] (NAVSIM ``stopped_speed_threshold = 5e-3``)."""
    ahead_angle: float = 30.0
    """An object whose centre lies within this angle of the ego heading is *ahead* [deg]
    (nuPlan ``is_agent_ahead``, ``angle_tolerance = 30``)."""

    # -- LK: lane keeping ------------------------------------------------------------------------------------------
    lane_keeping_deviation_limit: float = 0.5
    """Centre-to-centreline distance above which a state deviates [m] (NAVSIM v2 ``lane_keeping_deviation_limit``)."""
    lane_keeping_window: int = 20
    """Consecutive deviating states that set LK = 0 (NAVSIM v2 ``lane_keeping_horizon_window = 2.0`` s at 10 Hz)."""

    # -- HC: history comfort (nuPlan ``ego_is_comfortable`` bounds; strict inequalities) ---------------------------
    min_lon_accel: float = -4.05
    """Lower bound of longitudinal acceleration [m/s^2] (nuPlan)."""
    max_lon_accel: float = 2.40
    """Upper bound of longitudinal acceleration [m/s^2] (nuPlan)."""
    max_abs_lat_accel: float = 4.89
    """Bound of |lateral acceleration| [m/s^2] (nuPlan)."""
    max_abs_jerk: float = 8.37
    """Bound of |jerk of the acceleration magnitude| [m/s^3] (nuPlan ``max_abs_mag_jerk``)."""
    max_abs_lon_jerk: float = 4.13
    """Bound of |longitudinal jerk| [m/s^3] (nuPlan)."""
    max_abs_yaw_rate: float = 0.95
    """Bound of |yaw rate| [rad/s] (nuPlan)."""
    max_abs_yaw_accel: float = 1.93
    """Bound of |yaw acceleration| [rad/s^2] (nuPlan)."""

    # -- EC: extended comfort (NAVSIM v2 ``ego_is_two_frame_extended_comfort``; RMS differences, <=) ---------------
    ec_overlap_shift: int = 5
    """The previous decision's states are shifted by this many states (0.5 s): prev[5:41] vs current[0:36]."""
    ec_max_accel_rms: float = 0.7
    """Bound of the RMS difference of acceleration magnitude [m/s^2] (NAVSIM v2)."""
    ec_max_jerk_rms: float = 0.5
    """Bound of the RMS difference of jerk magnitude [m/s^3] (NAVSIM v2)."""
    ec_max_yaw_rate_rms: float = 0.1
    """Bound of the RMS difference of yaw rate [rad/s] (NAVSIM v2)."""
    ec_max_yaw_accel_rms: float = 0.1
    """Bound of the RMS difference of yaw acceleration [rad/s^2] (NAVSIM v2)."""

    # -- Savitzky-Golay derivatives (nuPlan ``state_extractors.py``; scipy's default ``mode="interp"`` edges) -------
    sg_raw_window: int = 3
    """Window of the central difference that stands in for the simulator's acceleration / yaw-rate *state*, which
    our (x, y, heading, speed) states lack (nuPlan reads them off the state) [samples]. A deviation: see
    :mod:`editwm_env.metrics`."""
    sg_accel_window: int = 7
    """Smoothing window of accelerations [samples] (nuPlan: 8; an odd window keeps the filter centred)."""
    sg_accel_order: int = 2
    """Polynomial order of the acceleration smoothing (nuPlan: 2)."""
    sg_deriv_window: int = 15
    """Window of jerk, yaw-rate and yaw-acceleration derivatives [samples] (nuPlan: 15)."""
    sg_deriv_order: int = 2
    """Polynomial order of first derivatives (jerk, yaw rate) (nuPlan: 2)."""
    sg_second_deriv_order: int = 3
    """Polynomial order of the yaw-acceleration second derivative (nuPlan: 3)."""

    # -- EPDMS weights (NAVSIM v2) ---------------------------------------------------------------------------------
    weight_ep: float = 5.0
    """Weight of ego progress."""
    weight_ttc: float = 5.0
    """Weight of time to collision."""
    weight_lk: float = 2.0
    """Weight of lane keeping."""
    weight_hc: float = 2.0
    """Weight of history comfort."""
    weight_ec: float = 2.0
    """Weight of extended comfort."""

    def __post_init__(self) -> None:
        if self.dt <= 0:
            raise ValueError(f"MetricConfig.dt must be > 0 s, got {self.dt}")
        for name in ("sg_raw_window", "sg_accel_window", "sg_deriv_window"):
            w = getattr(self, name)
            if w < 1 or w % 2 == 0:
                raise ValueError(f"MetricConfig.{name} must be a positive odd number of samples, got {w}")
        if self.ddc_window_steps < 1:
            raise ValueError(
                f"MetricConfig.ddc_window must cover at least one step of {self.dt} s, got {self.ddc_window}"
            )
        if min(self.weights) < 0 or sum(self.weights) <= 0:
            raise ValueError(f"EPDMS weights must be >= 0 with a positive sum, got {self.weights}")

    # -- derived -----------------------------------------------------------------------------------------------
    @property
    def weights(self) -> tuple[float, float, float, float, float]:
        """Weights of (EP, TTC, LK, HC, EC), the order of :data:`editwm_env.metrics.epdms.WEIGHTED`."""
        return (self.weight_ep, self.weight_ttc, self.weight_lk, self.weight_hc, self.weight_ec)

    @property
    def history_steps(self) -> int:
        """History states prepended for HC (15)."""
        return int(round(self.history_length / self.dt))

    @property
    def ddc_window_steps(self) -> int:
        """Displacement increments per DDC window (10)."""
        return int(round(self.ddc_window / self.dt))

    @property
    def ttc_steps(self) -> tuple[int, ...]:
        """TTC projections in states (0, 3, 6, 9)."""
        return tuple(int(round(h / self.dt)) for h in self.ttc_horizons)
