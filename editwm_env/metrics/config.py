"""Every threshold of the proxy EPDMS in one frozen dataclass, with units and provenance.

Provenance tags: *NAVSIM v2* is ``navsim/planning/simulation/planner/pdm_planner/scoring/pdm_scorer.py`` and its
``PDMScorerConfig``; *nuPlan* is ``nuplan/planning/metrics`` (collision classification, comfort bounds and the
Savitzky-Golay derivatives of ``state_extractors.py``), which NAVSIM reuses. *highway-env* marks values that come
from the simulator instead (ego box, time step). See docs/DESIGN.md section 4 for the metric table.
"""

from __future__ import annotations

from dataclasses import dataclass

from editwm_env.fields import ConfigError, check_fields, checked

__all__ = ["MetricConfig", "METRIC_VERSION"]

METRIC_VERSION = "epdms-proxy-2"
"""Bumped whenever a rule or default below (or the env's ``human_filter`` default) changes the scores (datasets and
tables record it). History: ``epdms-proxy-1`` the first proxy; ``epdms-proxy-2`` (issue 13) NC counts highway-env's
own crash rule (``contact_rule = "highway_env"``: boxes that will intersect within 0.1 s, the 2 cm pass of seed
10013), and the env applies the human filter only on expert states (``EnvConfig.human_filter = "expert_states"``),
never on states an agent drove to."""


@dataclass(frozen=True)
class MetricConfig:
    """Thresholds and weights of the proxy EPDMS. Defaults are NAVSIM v2's unless a field says otherwise."""

    # -- time base -------------------------------------------------------------------------------------------------
    dt: float = checked(0.1, choices=(0.1,), note="highway-env runs at 10 Hz")
    """Time between simulated states [s] (highway-env at 10 Hz; NAVSIM's proposal sampling is also 0.1 s)."""
    history_length: float = checked(1.5, ge=0.0, le=10.0)
    """Real ego history prepended for history comfort [s] (NAVSIM v2: 1.5 s; here 15 states at 10 Hz)."""

    # -- ego box ---------------------------------------------------------------------------------------------------
    ego_length: float = checked(5.0, gt=0.0, le=30.0)
    """Ego box length [m] (highway-env ``Vehicle.LENGTH``; the box is centred on the state's position)."""
    ego_width: float = checked(2.0, gt=0.0, le=10.0)
    """Ego box width [m] (highway-env ``Vehicle.WIDTH``)."""

    # -- NC: no at-fault collision ---------------------------------------------------------------------------------
    stopped_speed_threshold: float = checked(0.05, ge=0.0, le=5.0)
    """At or below this speed the ego / an object counts as stopped for collision classification [m/s]
    (nuPlan ``get_collision_type``, ``stopped_speed_threshold = 5e-2``)."""
    static_collision_value: float = checked(0.5, ge=0.0, le=1.0)
    """NC value of an at-fault collision with a static object (NAVSIM v2: non-agent objects score 0.5)."""
    behind_angle: float = checked(150.0, ge=0.0, le=180.0)
    """An object whose centre lies more than this angle from the ego heading is *behind* [deg]
    (nuPlan ``is_agent_behind``, ``angle_tolerance = 150``)."""
    contact_rule: str = checked("highway_env", choices=("overlap", "highway_env"))
    """What NC counts as a contact. 'overlap': the boxes overlap at a 10 Hz state (NAVSIM). 'highway_env': the
    simulator's crash rule -- at a state, the boxes will intersect within the next ``dt`` at constant velocity
    (highway-env 1.12.1 ``RoadObject.handle_collisions`` with ``Road.step``'s dt; its four-axis swept test counts
    some passes a few centimetres wide as crashes), so NC = 1 means no simulator crash against the forecast."""

    # -- DDC: driving direction compliance -------------------------------------------------------------------------
    ddc_window: float = checked(1.0, ge=0.1, le=10.0)
    """Window over which oncoming-region distance is summed [s] (NAVSIM v2 ``driving_direction_horizon``)."""
    ddc_compliance_threshold: float = checked(2.0, ge=0.0, le=100.0)
    """Below this oncoming distance in every window DDC = 1 [m] (NAVSIM ``driving_direction_compliance_threshold``)."""
    ddc_violation_threshold: float = checked(6.0, ge=0.0, le=100.0)
    """Below this DDC = 0.5, at or above it DDC = 0 [m] (NAVSIM ``driving_direction_violation_threshold``)."""

    # -- EP: ego progress ------------------------------------------------------------------------------------------
    progress_distance_threshold: float = checked(5.0, ge=0.0, le=100.0)
    """If the best admissible progress is at most this, every EP is 1 [m] (NAVSIM ``progress_distance_threshold``)."""

    # -- TTC: time to collision ------------------------------------------------------------------------------------
    ttc_horizons: tuple[float, ...] = checked((0.0, 0.3, 0.6, 0.9), ge=0.0, le=4.0)
    """Constant-velocity projections of the ego box [s] (NAVSIM: ``future_time_idcs = np.arange(0, 10, 3)``)."""
    ttc_num_states: int = checked(32, ge=1, le=41)
    """TTC is checked at states 0 .. ttc_num_states - 1, so that every projection stays inside the 4 s forecast."""
    ttc_stopped_speed_threshold: float = checked(0.005, ge=0.0, le=5.0)
    """States where the ego is slower than this are skipped by TTC [m/s] (NAVSIM ``stopped_speed_threshold = 5e-3``)."""
    ahead_angle: float = checked(30.0, ge=0.0, le=180.0)
    """An object whose centre lies within this angle of the ego heading is *ahead* [deg]
    (nuPlan ``is_agent_ahead``, ``angle_tolerance = 30``)."""

    # -- LK: lane keeping ------------------------------------------------------------------------------------------
    lane_keeping_deviation_limit: float = checked(0.5, gt=0.0, le=10.0)
    """Centre-to-centreline distance above which a state deviates [m] (NAVSIM v2 ``lane_keeping_deviation_limit``)."""
    lane_keeping_window: int = checked(20, ge=1, le=41)
    """Consecutive deviating states that set LK = 0 (NAVSIM v2 ``lane_keeping_horizon_window = 2.0`` s at 10 Hz)."""

    # -- HC: history comfort (nuPlan ``ego_is_comfortable`` bounds; strict inequalities) ---------------------------
    min_lon_accel: float = checked(-4.05, ge=-20.0, lt=0.0)
    """Lower bound of longitudinal acceleration [m/s^2] (nuPlan)."""
    max_lon_accel: float = checked(2.40, gt=0.0, le=20.0)
    """Upper bound of longitudinal acceleration [m/s^2] (nuPlan)."""
    max_abs_lat_accel: float = checked(4.89, gt=0.0, le=20.0)
    """Bound of |lateral acceleration| [m/s^2] (nuPlan)."""
    max_abs_jerk: float = checked(8.37, gt=0.0, le=100.0)
    """Bound of |jerk of the acceleration magnitude| [m/s^3] (nuPlan ``max_abs_mag_jerk``)."""
    max_abs_lon_jerk: float = checked(4.13, gt=0.0, le=100.0)
    """Bound of |longitudinal jerk| [m/s^3] (nuPlan)."""
    max_abs_yaw_rate: float = checked(0.95, gt=0.0, le=10.0)
    """Bound of |yaw rate| [rad/s] (nuPlan)."""
    max_abs_yaw_accel: float = checked(1.93, gt=0.0, le=50.0)
    """Bound of |yaw acceleration| [rad/s^2] (nuPlan)."""

    # -- EC: extended comfort (NAVSIM v2 ``ego_is_two_frame_extended_comfort``; RMS differences, <=) ---------------
    ec_overlap_shift: int = checked(5, ge=0, le=10)
    """The previous decision's states are shifted by this many states (0.5 s): prev[5:41] vs current[0:36]."""
    ec_max_accel_rms: float = checked(0.7, ge=0.0, le=100.0)
    """Bound of the RMS difference of acceleration magnitude [m/s^2] (NAVSIM v2)."""
    ec_max_jerk_rms: float = checked(0.5, ge=0.0, le=100.0)
    """Bound of the RMS difference of jerk magnitude [m/s^3] (NAVSIM v2)."""
    ec_max_yaw_rate_rms: float = checked(0.1, ge=0.0, le=100.0)
    """Bound of the RMS difference of yaw rate [rad/s] (NAVSIM v2)."""
    ec_max_yaw_accel_rms: float = checked(0.1, ge=0.0, le=100.0)
    """Bound of the RMS difference of yaw acceleration [rad/s^2] (NAVSIM v2)."""

    # -- Savitzky-Golay derivatives (nuPlan ``state_extractors.py``; scipy's default ``mode="interp"`` edges) -------
    sg_raw_window: int = checked(3, ge=1, le=31, odd=True)
    """Window of the central difference that stands in for the simulator's acceleration / yaw-rate *state*, which
    our (x, y, heading, speed) states lack (nuPlan reads them off the state) [samples]. A deviation: see
    :mod:`editwm_env.metrics`."""
    sg_accel_window: int = checked(7, ge=1, le=31, odd=True)
    """Smoothing window of accelerations [samples] (nuPlan: 8; an odd window keeps the filter centred)."""
    sg_accel_order: int = checked(2, ge=0, le=5)
    """Polynomial order of the acceleration smoothing (nuPlan: 2)."""
    sg_deriv_window: int = checked(15, ge=1, le=31, odd=True)
    """Window of jerk, yaw-rate and yaw-acceleration derivatives [samples] (nuPlan: 15)."""
    sg_deriv_order: int = checked(2, ge=0, le=5)
    """Polynomial order of first derivatives (jerk, yaw rate) (nuPlan: 2)."""
    sg_second_deriv_order: int = checked(3, ge=0, le=5)
    """Polynomial order of the yaw-acceleration second derivative (nuPlan: 3)."""

    # -- EPDMS weights (NAVSIM v2) ---------------------------------------------------------------------------------
    weight_ep: float = checked(5.0, ge=0.0, le=100.0)
    """Weight of ego progress."""
    weight_ttc: float = checked(5.0, ge=0.0, le=100.0)
    """Weight of time to collision."""
    weight_lk: float = checked(2.0, ge=0.0, le=100.0)
    """Weight of lane keeping."""
    weight_hc: float = checked(2.0, ge=0.0, le=100.0)
    """Weight of history comfort."""
    weight_ec: float = checked(2.0, ge=0.0, le=100.0)
    """Weight of extended comfort."""

    def __post_init__(self) -> None:
        check_fields(self, "MetricConfig")
        if self.ddc_window_steps < 1:
            raise ConfigError(f"MetricConfig.ddc_window must cover at least one step of {self.dt} s, "
                              f"got {self.ddc_window}", field="MetricConfig.ddc_window")
        for order, window in (("sg_accel_order", "sg_accel_window"), ("sg_deriv_order", "sg_deriv_window"),
                              ("sg_second_deriv_order", "sg_deriv_window")):
            if getattr(self, order) >= getattr(self, window):
                raise ConfigError(f"MetricConfig.{order} must be < {window} = {getattr(self, window)} (a "
                                  f"Savitzky-Golay polynomial needs fewer terms than samples), got "
                                  f"{getattr(self, order)}", field=f"MetricConfig.{order}")
        if self.ttc_num_states - 1 + max(self.ttc_steps, default=0) > 40:
            raise ConfigError(f"MetricConfig.ttc_num_states - 1 + the longest TTC projection ({max(self.ttc_steps)} "
                              f"states) must stay inside the 41-state forecast, got ttc_num_states = "
                              f"{self.ttc_num_states}", field="MetricConfig.ttc_num_states")
        if sum(self.weights) <= 0:
            raise ConfigError(f"MetricConfig.weight_ep .. weight_ec (the EPDMS weights) must have a positive sum, "
                              f"got {self.weights}", field="MetricConfig.weight_ep")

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
