"""Typed, frozen configuration of the environment, and its conversion from user dicts.

``gym.make("EditWM/Highway-v0", config={...})`` takes a dict with the fields of :class:`EnvConfig`; nested
sections (``scene``, ``camera``, ``tracker``, ``candidates``) take dicts of their own fields. The metric
thresholds are not configurable per environment: they are NAVSIM's, versioned by ``METRIC_VERSION``. An
unknown key raises :class:`ConfigError` naming it and listing the valid keys.

highway-env itself is configured with an untyped dict; :func:`highway_config` is the one place that builds it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from editwm_env.core.tracker import TrackerConfig
from editwm_env.fields import ConfigError, check_fields, checked
from editwm_env.render.cameras import CameraConfig
from editwm_env.scenarios.registry import get_scenario, scenario_names

__all__ = [
    "ConfigError",
    "SceneConfig",
    "CandidateConfig",
    "ObservationConfig",
    "EnvConfig",
    "from_dict",
    "to_dict",
    "highway_config",
]


@dataclass(frozen=True)
class SceneConfig:
    """The highway-env scene: road, traffic and timing."""

    scenario: str = "highway"
    """A registered scenario (``editwm_env.scenarios.scenario_names()``): built in are 'highway' (straight
    multi-lane), 'merge' (on-ramp) and 'two_way' (oncoming traffic)."""
    lanes: int = checked(3, ge=1, le=6)
    """Same-direction lanes (highway, merge; two_way always has 1 + an overtaking lane on the oncoming one)."""
    vehicles: int = checked(20, ge=0, le=200)
    """Other vehicles in the scene."""
    behind_fraction: float = checked(0.3, ge=0.0, le=1.0)
    """Share of the same-direction traffic spawned behind the ego."""
    ego_start: float = checked(300.0, ge=0.0, le=1000.0)
    """Where the ego starts along its road [m] (room for the traffic behind it; the two-way road is 3 km long,
    and 30 s at the tracker's 40 m/s plus the 4 s forecast must stay on it)."""
    ego_speed: tuple[float, float] = checked((22.0, 27.0), ge=0.0, le=40.0, ordered=True)
    """Initial ego speed range (low, high) [m/s] (at most the tracker's 40 m/s)."""
    traffic_speed: tuple[float, float] = checked((19.0, 27.0), ge=0.0, le=40.0, ordered=True)
    """Initial (and desired) speed range (low, high) of other vehicles [m/s]."""
    speed_limit: float = checked(30.0, gt=0.0, le=60.0)
    """Lane speed limit; IDM drivers never aim above it [m/s]."""
    duration: float = checked(30.0, ge=0.5, le=3600.0, note="at least one 0.5 s decision")
    """Episode length after warm-up [s]; the episode truncates after ``duration * policy_frequency`` decisions."""
    warmup: float = checked(3.0, ge=1.5, le=60.0, note="it must cover the 1.5 s of camera and comfort history")
    """Real history simulated (expert driving) before the first decision [s]; must cover the 1.5 s of camera and
    comfort history, and a little more lets spawn transients (a driver settling behind its leader) pass."""
    simulation_frequency: int = checked(10, choices=(10,), note="the metrics and the tracker run at 10 Hz")
    """Sub-steps per second [Hz]. The metrics and tracker assume 10."""
    policy_frequency: int = checked(2, choices=(2,), note="plans are 8 poses at 0.5 s")
    """Decisions per second [Hz]. Plans have 0.5 s spacing, so this is 2."""
    expert_target_speed: float = checked(30.0, gt=0.0, le=40.0)
    """Desired speed of the IDM expert [m/s]."""
    expert_lane_change: bool | None = None
    """Let the expert change lanes (MOBIL). None: the scenario's rule (``Scenario.expert_lane_change``): yes,
    except on 'two_way' (no overtaking into oncoming traffic)."""

    def __post_init__(self) -> None:
        check_fields(self, "scene")
        if self.scenario not in scenario_names():
            raise ConfigError(f"scene.scenario must be a registered scenario, one of {scenario_names()} (add one "
                              f"with editwm_env.scenarios.register_scenario); got {self.scenario!r}")

    @property
    def decisions(self) -> int:
        """Decisions per episode."""
        return int(round(self.duration * self.policy_frequency))

    @property
    def lane_change_expert(self) -> bool:
        """Whether the expert may change lanes: ``expert_lane_change``, or the scenario's rule when it is None."""
        if self.expert_lane_change is None:
            return get_scenario(self.scenario).expert_lane_change
        return self.expert_lane_change


@dataclass(frozen=True)
class CandidateConfig:
    """The road-aware lattice of 96 candidate plans (6 lateral modes x 16 longitudinal profiles)."""

    lane_change_time: tuple[float, float] = checked((3.0, 4.5), gt=0.0, le=20.0, ordered=True)
    """Fast and slow lane-change durations at the current speed [s]; the lateral move spans the distance driven."""
    lateral_replan: str = checked("restart", choices=("restart", "continue"))
    """How a decision's lateral moves start when the ego is already moving sideways (a plan re-made in mid-change).
    ``continue``: the move starts with the ego's current lateral offset, slope *and* curvature (from its yaw rate),
    and its duration is ``lane_change_time`` x sqrt(offset still to cover / offset of the whole move) -- the same
    peak lateral acceleration as a whole change -- so the plan that continues a manoeuvre keeps its pace.
    ``restart`` (the default, the lattice the shipped planners were trained on): zero initial curvature and the full
    ``lane_change_time`` for whatever offset is left, so every re-plan lags the plan it continues; the greedy oracle
    then drove into states with no TTC-safe candidate (docs/DESIGN.md section 2, "Candidates")."""
    min_lane_change_length: float = checked(12.0, gt=0.0, le=200.0)
    """Shortest lateral-move length, so slow plans do not swerve [m]."""
    nudge: float = checked(0.8, ge=0.0, le=2.0, note="half a 4 m lane at most")
    """Lateral offset used inside the lane where an adjacent lane does not exist [m]."""
    stop_decels: tuple[float, ...] = checked((8.0, 5.0, 3.0, 1.5), gt=0.0, le=15.0)
    """Decelerations of the brake-to-stop profiles [m/s^2]."""
    speed_deltas: tuple[float, ...] = checked((-8.0, -5.0, -3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0, 5.0, 8.0),
                                              ge=-40.0, le=40.0)
    """Target speed changes of the speed-keeping profiles [m/s]."""
    accel: float = checked(2.0, gt=0.0, le=10.0)
    """Largest acceleration of the speed profiles [m/s^2] (inside nuPlan's 2.40 comfort bound)."""
    decel: float = checked(3.5, gt=0.0, le=15.0)
    """Largest deceleration of the speed profiles [m/s^2] (inside nuPlan's 4.05 comfort bound)."""
    max_speed: float = checked(35.0, gt=0.0, le=40.0, note="the tracker's top speed is 40 m/s")
    """No profile exceeds this speed [m/s]."""
    speed_gain: float = checked(1.0, gt=0.0, le=10.0)
    """Speed profiles ask for speed_gain x (target - v), clipped to [-decel, accel] [1/s]."""
    jerk: float = checked(4.0, gt=0.0, le=100.0)
    """Largest rate of change of a profile's acceleration [m/s^3] (nuPlan's comfort bound is 4.13)."""
    emergency_jerk: float = checked(20.0, gt=0.0, le=200.0)
    """Jerk of the hard brake-to-stop profiles (decel >= 5 m/s^2) [m/s^3]."""

    def __post_init__(self) -> None:
        check_fields(self, "candidates")
        n = len(self.stop_decels) + len(self.speed_deltas) + 1
        if n != 16:
            raise ConfigError(
                f"candidates: stop_decels + speed_deltas + 1 follow profile must make 16 profiles, got {n}"
            )


@dataclass(frozen=True)
class ObservationConfig:
    """What the observation holds (highway-env style ``{"observation": {"type": ...}}``; editwm_env.observation)."""

    type: str = checked("cameras", choices=("cameras", "kinematics"))
    """'cameras': {cameras, ego, candidates} (no ``cameras`` key when ``render_cameras`` is False);
    'kinematics': {vehicles, ego, candidates}, a table of the nearest road users instead of cameras (nothing is
    rendered; with ``privileged_info`` off only the executed plan is scored: the same reward, faster)."""
    vehicles_count: int = checked(10, ge=0, le=200)
    """Rows of the kinematics table: the road users nearest to the ego, zero-padded (presence 0)."""

    def __post_init__(self) -> None:
        check_fields(self, "observation")


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines an EditWM environment."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    candidates: CandidateConfig = field(default_factory=CandidateConfig)
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    action_mode: str = checked("candidate", choices=("candidate", "trajectory", "trajectory_params"))
    """'candidate': action = index into this step's 96 candidates (Discrete(96)).
    'trajectory': action = an (8, 3) float plan in the ego frame (x fwd, y left, heading CCW) at 0.5 .. 4 s.
    'trajectory_params': action = (8, 2) controls in [-1, 1] mapped to a plan that is always valid
    (editwm_env.actions)."""
    privileged_info: bool = False
    """Put every candidate's and the expert's scores into ``info`` (for labels, oracles and analysis)."""
    reward: str = checked("epdms", choices=("epdms", "none"))
    """'epdms': reward = the executed plan's EPDMS; 'none': reward 0 (pure evaluation)."""
    render_cameras: bool = True
    """Render the four camera views (False: no ``cameras`` in the observation; for fast metric-only runs)."""
    forecast: str = "expert"
    """The forecaster that predicts the other road users for scoring, a name in ``editwm_env.forecast.FORECASTERS``:
    'expert' = one future shared by every plan, the world rolled 4 s with the expert driving the ego (non-reactive)."""
    human_filter: str = checked("expert_states", choices=("expert_states", "always", "never"))
    """Where the human filter (NAVSIM v2's: a rule the expert plan breaks too is not held against a candidate)
    applies. 'expert_states': only while the ego's state is the expert's own -- every plan executed since reset was
    the expert plan (``info["expert_plan"]``, as data collection drives), like NAVSIM's original log frames; never
    on states an agent drove to. 'always' / 'never': at every decision / at none. ``info["human_filter_applied"]``
    says what each decision used; the raw scores are always reported beside the official ones."""

    def __post_init__(self) -> None:
        check_fields(self)


def from_dict(cls, data: dict[str, Any] | None, base=None, path: str = ""):
    """Build dataclass ``cls`` from ``data`` (nested dicts for nested dataclasses), starting from ``base``.

    Raises:
        ConfigError: on an unknown key (naming it and the valid keys) or a wrong type of section.
    """
    base = base if base is not None else cls()
    if data is None:
        return base
    if dataclasses.is_dataclass(data):
        data = to_dict(data)
    if not isinstance(data, dict):
        raise ConfigError(f"config{path or ''} must be a dict, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    changes = {}
    for key, value in data.items():
        if key not in fields:
            where = f" in section '{path.lstrip('.')}'" if path else ""
            raise ConfigError(f"unknown config key {key!r}{where}; valid keys: {', '.join(sorted(fields))}")
        current = getattr(base, key)
        if dataclasses.is_dataclass(current):
            changes[key] = from_dict(type(current), value, current, f"{path}.{key}")
        else:
            changes[key] = _tuples(value) if isinstance(current, tuple) else value
    return dataclasses.replace(base, **changes)


def _tuples(value):
    """Lists (e.g. from JSON) -> tuples, recursively, for tuple-typed fields."""
    return tuple(_tuples(v) for v in value) if isinstance(value, (list, tuple)) else value


def to_dict(cfg) -> dict[str, Any]:
    """A JSON-friendly nested dict of a config dataclass."""
    return dataclasses.asdict(cfg)


def highway_config(scene: SceneConfig) -> dict[str, Any]:
    """The untyped dict highway-env's ``AbstractEnv`` wants. The only place it is built."""
    return {
        "simulation_frequency": scene.simulation_frequency,
        "policy_frequency": scene.policy_frequency,
        "duration": scene.duration,
        "lanes_count": scene.lanes,
        "vehicles_count": scene.vehicles,
        "other_vehicles_type": "highway_env.vehicle.behavior.IDMVehicle",
        "offscreen_rendering": True,
        "show_trajectories": False,
        "neighbour_vehicles_connected_lanes": True,
        # our observation/actions replace highway-env's; keep its own as cheap as possible
        "observation": {"type": "Kinematics", "vehicles_count": 1},
        "action": {"type": "ContinuousAction"},
    }
