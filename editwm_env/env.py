"""The EditWM closed-loop environment: highway-env traffic presented the way NAVSIM presents real logs.

One decision step (0.5 s = 5 simulation sub-steps at 10 Hz), see docs/DESIGN.md section 2::

    step(action) -> plan -> tracker x 5 sub-steps (highway-env road.act / road.step) -> cameras
                 -> forecast (expert look-ahead) -> 96 candidates -> proxy EPDMS of every candidate
                 -> obs {cameras, ego, candidates}, reward, terminated, truncated, info

The reward of a step is the EPDMS of the plan executed in it, scored at decision time against the forecast made
then (as NAVSIM scores a plan against the logged future). Nothing privileged is in the observation; the expert
plan and, with ``privileged_info=True``, every candidate's scores are in ``info``.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np

from editwm_env.actions import TrajectoryParams, action_space, params_to_plan
from editwm_env.render.cameras import VIEW_NAMES, CameraRig
from editwm_env.core.candidates import NUM_CANDIDATES, generate_candidates
from editwm_env.config import ConfigError, EnvConfig, from_dict
from editwm_env.forecast import ExpertPlan, ExpertPlanner, Forecast, make_forecaster
from editwm_env.forecast.vector_world import open_substeps
from editwm_env.core.frames import pose_ego_to_world, wrap_angle
from editwm_env.metrics import COMPONENTS, MetricConfig, score_plans
from editwm_env.metrics.score import ScoringInputs, current_accel
from editwm_env.observation import has_cameras, kinematics_table, observation_space
from editwm_env.outcomes import classify_collision, substep_outcomes
from editwm_env.reward import score_executed
from editwm_env.core.roadmap import RoadMap
from editwm_env.core.route import COMMANDS, route_command
from editwm_env.scenarios import SCENE_DEFAULTS_BY_NAME, SceneWorld, UnknownScenarioError, get_scenario
from editwm_env.core.scene import boxes_from_road, ego_state_of
from editwm_env.core.tracker import PLAN_STEPS, SIM_DT, control, densify_plan, prepare

__all__ = ["EditWMEnv", "EGO_FIELDS", "InvalidActionError", "HISTORY_FRAMES", "PRIVILEGED_INFO", "SCENARIO_DEFAULTS",
           "validate_plan", "without_privileged"]

HISTORY_FRAMES = 4  # camera frames in the observation: t - 1.5 s ... t at 2 Hz
HISTORY_STATES = 16  # ego states kept for comfort: t - 1.5 s ... t at 10 Hz
SUBSTEPS = 5  # simulation sub-steps per decision

EGO_FIELDS = (
    "speed",  # [m/s]
    "accel_lon",  # [m/s^2] over the last sub-step
    "accel_lat",  # [m/s^2] speed x yaw rate
    "yaw_rate",  # [rad/s] counter-clockwise positive (ego frame)
    "cmd_left",  # driving command, one-hot (NAVSIM order: left, straight, right, unknown)
    "cmd_straight",
    "cmd_right",
    "cmd_unknown",
)

# name -> the scene section of a registered scenario, e.g. {"scenario": "merge", "lanes": 2} (a live view of
# editwm_env.scenarios' registry, which is where scenarios and their defaults are written)
SCENARIO_DEFAULTS = SCENE_DEFAULTS_BY_NAME

# what a plan may physically ask for (ego frame): anything beyond is rejected
_MAX_PLAN_SPEED = 50.0  # [m/s] between successive poses
_MAX_BACKWARD = 0.5  # [m] backwards per 0.5 s (numerical slack; the tracker never reverses)
_MAX_LATERAL = 30.0  # [m]
_MAX_HEADING = np.pi / 2  # [rad] relative to the current heading


PRIVILEGED_INFO = ("candidate_scores", "candidate_scores_raw", "candidate_epdms", "expert_scores", "expert_epdms")
"""The keys ``info`` holds only with ``privileged_info=True``: every candidate's and the expert plan's true scores."""


def without_privileged(info: dict) -> dict:
    """``info`` as an env without ``privileged_info`` gives it (the :data:`PRIVILEGED_INFO` keys left out)."""
    return {k: v for k, v in info.items() if k not in PRIVILEGED_INFO}


class InvalidActionError(ValueError):
    """The action is not an index into the current candidates, or not a physically possible (8, 3) plan."""


def validate_plan(plan: Any) -> np.ndarray:
    """Check an ego-frame plan and return it as float64 (8, 3). Raises :class:`InvalidActionError`."""
    arr = np.asarray(plan)
    if arr.shape != (PLAN_STEPS, 3):
        raise InvalidActionError(
            f"a trajectory action must have shape ({PLAN_STEPS}, 3) = poses (x fwd [m], y left [m], heading [rad]) "
            f"at 0.5 .. 4.0 s in the ego frame; got shape {arr.shape}"
        )
    if not np.issubdtype(arr.dtype, np.floating) and not np.issubdtype(arr.dtype, np.integer):
        raise InvalidActionError(f"a trajectory action must be numeric; got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise InvalidActionError(f"the plan has a non-finite value at pose {bad[0]}, field {bad[1]}: {arr[tuple(bad)]}")
    pts = np.concatenate([np.zeros((1, 2)), arr[:, :2]])
    step = np.diff(pts, axis=0)
    speed = np.linalg.norm(step, axis=1) / 0.5
    if speed.max() > _MAX_PLAN_SPEED:
        j = int(speed.argmax())
        raise InvalidActionError(
            f"the plan asks for {speed[j]:.1f} m/s between poses {j - 1} and {j} (limit {_MAX_PLAN_SPEED} m/s)"
        )
    heading_prev = np.concatenate([[0.0], arr[:-1, 2]])
    along = step[:, 0] * np.cos(heading_prev) + step[:, 1] * np.sin(heading_prev)
    if along.min() < -_MAX_BACKWARD:
        j = int(along.argmin())
        raise InvalidActionError(f"the plan reverses {-along[j]:.2f} m at pose {j}; the ego does not drive backwards")
    if np.abs(arr[:, 1]).max() > _MAX_LATERAL:
        raise InvalidActionError(f"the plan moves {np.abs(arr[:, 1]).max():.1f} m sideways (limit {_MAX_LATERAL} m)")
    if np.abs(wrap_angle(arr[:, 2])).max() > _MAX_HEADING:
        raise InvalidActionError("the plan turns more than 90 degrees from the current heading within 4 s")
    return arr


def _heading_rate(history: np.ndarray) -> float:
    """The ego's heading rate over the last sub-step [rad/s], world frame (clockwise), from history (R, 4) states."""
    return wrap_angle(history[-1, 2] - history[-2, 2]) / SIM_DT


class EditWMEnv(gym.Env):
    """Closed-loop driving on highway-env with multi-view cameras, 96 candidate plans and proxy-EPDMS rewards.

    Args:
        scenario: a registered scenario's name, e.g. 'highway', 'merge' or 'two_way' (the registered ids fix it;
            see :mod:`editwm_env.scenarios`).
        config: a dict (or :class:`EnvConfig`) overriding the scenario's defaults; see :mod:`editwm_env.config`.
        render_mode: None or 'rgb_array' (a top-down view with the candidates beside the four camera images).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, scenario: str = "highway", config: dict | EnvConfig | None = None,
                 render_mode: str | None = None):
        try:
            spec = get_scenario(scenario)
        except UnknownScenarioError as e:
            raise ConfigError(str(e)) from e
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        base = from_dict(EnvConfig, {"scene": spec.scene_overrides()})
        self.config: EnvConfig = from_dict(EnvConfig, config, base)
        self.render_mode = render_mode
        self.metric_config = MetricConfig()
        # the expert plan and the other road users' futures, each from one place (editwm_env.forecast)
        sc = self.config.scene
        self._expert_planner = ExpertPlanner(sc.expert_target_speed, sc.lane_change_expert)
        try:
            self._forecaster = make_forecaster(self.config.forecast, self.config.tracker)
        except ValueError as e:
            raise ConfigError(f"config key 'forecast': {e}") from e
        in_effect = base.scene  # the scenario's defaults, typed
        unknown = [name for name in spec.fixed if not hasattr(in_effect, name)]
        if unknown:  # the scenario's own mistake (registering does not import the config to check it)
            raise ConfigError(f"scenario {spec.name!r}: its 'fixed' names unknown scene field(s) {unknown}")
        for name in spec.fixed:
            if getattr(sc, name) != getattr(in_effect, name):
                raise ConfigError(f"config key 'scene.{name}': scenario {spec.name!r} ({spec.env_id}) does not read "
                                  f"it (its road and traffic are highway-env's; see its module docstring), so it "
                                  f"must stay at its default {getattr(in_effect, name)!r}; got {getattr(sc, name)!r}")
        if not spec.supports_forecast(self.config.forecast):
            raise ConfigError(f"config key 'forecast': {self.config.forecast!r} is not available on scenario "
                              f"{spec.name!r} ({spec.env_id}); it supports {', '.join(spec.forecasts)}")
        cam = self.config.camera
        obs_cfg = self.config.observation
        self._cameras_on = has_cameras(obs_cfg.type, self.config.render_cameras)
        self.observation_space = observation_space(
            obs_cfg.type, self.config.render_cameras, (HISTORY_FRAMES, len(VIEW_NAMES), cam.height, cam.width, 3),
            len(EGO_FIELDS), (NUM_CANDIDATES, PLAN_STEPS, 3), obs_cfg.vehicles_count)
        # a raw 'trajectory' Box cannot express "no reversing" between poses: its samples may be plans that
        # validate_plan rejects ('trajectory_params' is the space in which every sample is valid)
        low = np.tile(np.array([-_MAX_BACKWARD, -_MAX_LATERAL, -_MAX_HEADING]), (PLAN_STEPS, 1))
        high = np.tile(np.array([_MAX_PLAN_SPEED * 4.0, _MAX_LATERAL, _MAX_HEADING]), (PLAN_STEPS, 1))
        self.action_space = action_space(self.config.action_mode, low, high)
        self.trajectory_params = TrajectoryParams()
        # score all 96 candidates only where someone reads them (privileged info, the rendered colours, the
        # cameras-type observation as before) or a per-plan forecast ties the rows together; else only the
        # executed plan (editwm_env.reward: the same reward)
        self._score_every_candidate = (self.config.privileged_info or render_mode is not None
                                       or obs_cfg.type != "kinematics" or self._forecaster.per_plan)
        if self.config.scene.scenario != spec.name:
            raise ConfigError(
                f"scene.scenario {self.config.scene.scenario!r} contradicts the environment's scenario {scenario!r}; "
                "make the id of the scenario you want instead"
            )
        self.world = SceneWorld(self.config.scene)
        self._reset_state()
        self._ego = None  # highway-env builds a scene on construction; ours starts at reset()

    # -- Gymnasium API --------------------------------------------------------------------------------------------
    @classmethod
    def default_config(cls) -> dict:
        """The default configuration as a plain nested dict (highway-env's convention): edit and pass it as
        ``gym.make(id, config=...)``. The scene section is the 'highway' scenario's; other ids override it."""
        from editwm_env.config import to_dict

        return to_dict(EnvConfig())

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if options:  # None and {} are the only options: configure the env when making it
            raise ValueError(f"unknown reset option(s) {sorted(options)!r}: EditWMEnv.reset takes no options "
                             "(pass None or {}); set the configuration with gym.make(id, config={...})")
        super().reset(seed=seed)
        self.world.reset(seed=int(self.np_random.integers(2**31 - 1)))
        self._reset_state()
        # a scenario with an ego route (the junctions) puts it and its junction connectors on the map (EP along the
        # route, DDC ignoring the connectors); the others have neither
        self.roadmap = RoadMap.from_network(self.world.road.network, route=self.world.ego_route or None,
                                            junction=self.world.junction_lanes, areas=self.world.paved_areas)
        self.rig = CameraRig(self.config.camera, self.roadmap) if self._cameras_on else None
        self._record_state()
        self._frames.append(self._render_cameras())
        for _ in range(int(round(self.config.scene.warmup * self.config.scene.policy_frequency))):
            self._decide(score=False)
            plan = self._expert.plan_ego()
            self._simulate(plan)
            self._frames.append(self._render_cameras())
        self._prev_states = None  # the first scored decision has no previous plan (EC = 1)
        self._decide()
        return self._observation(), self._info(reset=True)

    def step(self, action):
        if self._ego is None:
            raise RuntimeError("call reset() before step()")
        if self._done:
            raise RuntimeError("the episode has ended (terminated or truncated); call reset()")
        plan, row = self._resolve(action)
        executed = self._score_executed(plan, row)
        self._expert_driven = self._expert_driven and self._is_expert_plan(plan)
        self._prev_states = executed["states"]
        self._chosen_plan = plan
        n_events = len(self.world.events)
        collision = self._simulate(plan)
        self._frames.append(self._render_cameras())
        self._t += 1
        self._decide()
        terminated = collision is not None
        truncated = (not terminated) and self._t >= self.config.scene.decisions
        self._done = terminated or truncated
        reward = float(executed["epdms"]) if self.config.reward == "epdms" else 0.0
        info = self._info()
        info["executed_plan"] = plan.astype(np.float32)
        info["metrics"] = executed["metrics"]
        info["metrics_raw"] = executed["metrics_raw"]
        info["collision"] = collision
        info["crashed"] = collision is not None  # highway-env's key: the ego collided in this step
        info["realised"] = self._realised
        info["termination"] = (
            ("collision_at_fault" if collision["at_fault"] else "collision_not_at_fault") if terminated
            else ("time_limit" if truncated else None)
        )
        # events the scenario started in this step: {"type", "vehicle" (object index, as in info["collision"]),
        # "time" [s, info["time"]'s clock], ...} (editwm_env.scenarios.world.SceneWorld.record_event)
        info["events"] = [dict(e) for e in self.world.events[n_events:]]
        return self._observation(), reward, terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from editwm_env.render.topdown import compose, render_topdown

        ego = ego_state_of(self._ego)
        top = render_topdown(
            self.roadmap, ego[:3], boxes_from_road(self.world.road, exclude=self._ego),
            plans_ego=self._candidates, scores=self._scores.epdms,
            chosen=self._chosen_plan, expert=self._expert.plan_ego(),
        )
        return compose(top, self._frames[-1], title=f"t = {self._t * 0.5:.1f} s")

    def close(self):
        self.world.close()

    # -- the step, in named pieces --------------------------------------------------------------------------------
    def _reset_state(self) -> None:
        self._ego = self.world.ego
        self._t = 0
        self._done = False
        self._frames: deque = deque(maxlen=HISTORY_FRAMES)
        self.depth_frames: list = []  # with record_depth: every frame's depth image since reset
        self._history: deque = deque(maxlen=HISTORY_STATES)
        self._expert_planner.reset()
        self._forecaster.reset()
        self._view_forecasters: dict = {}  # future_views' forecasters by name, made on first use
        self._expert: ExpertPlan | None = None
        self._prev_states = None
        self._chosen_plan = None
        self._forecast = None
        self._candidates = None
        self._scores = None
        self._realised = None
        self._expert_driven = True  # every plan executed since reset was the expert's (the warm-up is)

    def _record_state(self) -> None:
        self._history.append(ego_state_of(self._ego))

    def _resolve(self, action) -> tuple[np.ndarray, int | None]:
        """The (8, 3) ego-frame plan an action stands for, and its candidate row (None for a free trajectory)."""
        if self.config.action_mode == "candidate":
            if isinstance(action, (bool, np.bool_)) or not np.issubdtype(np.asarray(action).dtype, np.integer) \
                    or np.ndim(action) != 0:
                raise InvalidActionError(
                    f"action must be an integer index in [0, {NUM_CANDIDATES}) into obs['candidates']; got "
                    f"{action!r} (use action_mode='trajectory' to pass an (8, 3) plan)"
                )
            i = int(action)
            if not 0 <= i < NUM_CANDIDATES:
                raise InvalidActionError(f"candidate index must be in [0, {NUM_CANDIDATES}), got {i}")
            return self._candidates[i].astype(np.float64), i
        if self.config.action_mode == "trajectory_params":
            try:
                return validate_plan(params_to_plan(action, self._ego.speed, self.trajectory_params)), None
            except ValueError as e:
                raise InvalidActionError(str(e)) from e
        return validate_plan(action), None

    def scoring_inputs(self) -> ScoringInputs:
        """What this decision's candidates are scored with (candidates, ego state, history, forecast, the plan
        executed 0.5 s ago, map, metric and tracker configs): ``score_plans(**env.scoring_inputs().kwargs())`` gives
        the scores of ``info["candidate_scores"]``. Valid after ``reset()`` and after every ``step()``."""
        if self._candidates is None:
            raise RuntimeError("call reset() before scoring_inputs()")
        return ScoringInputs(
            plans_ego=self._candidates.astype(np.float64), ego_state=ego_state_of(self._ego),
            history=self._history_array(), forecast=self._forecast, roadmap=self.roadmap,
            prev_states=self._prev_states, cfg=self.metric_config, tracker_cfg=self.config.tracker,
            apply_human_filter=self._human_filter_applies(),
        )

    def future_views(self, plans_ego: np.ndarray, forecast: str = "reactive"):
        """The camera views 4 s ahead if the ego drove each of ``plans_ego (R, 8, 3)`` (ego frame, as
        ``obs["candidates"]``), the other road users from the registered forecaster ``forecast``: a
        :class:`~editwm_env.render.futures.FutureViews` (``frames (R, 4, H, W, 3)`` uint8). Counterfactual targets
        for the world model (``agents.data.collect --counterfactuals``); reads the world, changes nothing."""
        from editwm_env.render.futures import future_views

        if self._candidates is None:
            raise RuntimeError("call reset() before future_views()")
        if self.rig is None:
            raise RuntimeError("future_views needs the cameras: render_cameras is off")
        if forecast not in self._view_forecasters:
            self._view_forecasters[forecast] = make_forecaster(forecast, self.config.tracker)
        return future_views(self.rig, self.world, self._ego, self._expert, plans_ego, self.config.tracker,
                            self._view_forecasters[forecast])

    @property
    def _intent(self):
        """The expert's intent carried to the next decision (its planner's; for tests and benchmarks)."""
        return self._expert_planner.intent

    def _plans_world(self, extra: np.ndarray | None = None) -> np.ndarray:
        """(K + 1 + E, 8, 3) world poses of the rows ``score_plans`` scores: candidates, the expert plan, extras."""
        state = ego_state_of(self._ego)
        to_world = lambda p: pose_ego_to_world(np.asarray(p, np.float64), state[:2], state[2])  # noqa: E731
        rows = [to_world(self._candidates), self._expert.plan_world()[None]]
        return np.concatenate(rows + ([] if extra is None else [to_world(extra)]))

    def _forecast_rows(self, extra: np.ndarray | None = None) -> Forecast:
        """The forecaster's futures for this decision's rows (a per-plan forecaster gets the plans, in row order)."""
        plans = self._plans_world(extra) if self._forecaster.per_plan else None
        return self._forecaster.forecast(self.world, self._ego, plans, self._expert)

    def _score_all(self, extra: np.ndarray | None = None):
        # a per-plan forecast has no future for an extra plan yet: ask again with it as the last row
        forecast = self._forecast if extra is None or not self._forecast.per_plan else self._forecast_rows(extra)
        return score_plans(
            self._candidates, ego_state_of(self._ego), self._history_array(), forecast, self.roadmap,
            cfg=self.metric_config, tracker_cfg=self.config.tracker, prev_states=self._prev_states,
            extra_plans_ego=extra, apply_human_filter=self._human_filter_applies(),
        )

    def _human_filter_applies(self) -> bool:
        """The human filter rule (``config.human_filter``) at this decision: 'expert_states' filters only while
        the ego's state is the expert's own (:meth:`_is_expert_plan` held for every executed plan since reset)."""
        mode = self.config.human_filter
        return mode == "always" or (mode == "expert_states" and self._expert_driven)

    def _is_expert_plan(self, plan: np.ndarray) -> bool:
        """Whether an executed (8, 3) ego-frame plan is this decision's expert plan, to 0.1 mm / 0.1 mrad (the
        float32 rounding of ``info["expert_plan"]``, which is what the expert agent and data collection play)."""
        return bool(np.allclose(plan, self._expert.plan_ego(), rtol=0.0, atol=1e-4))

    def _score_executed(self, plan: np.ndarray, row: int | None) -> dict:
        if not self._score_every_candidate:  # the reward's fast path: the same values, for this row only
            e = score_executed(self._candidates, row, plan, ego_state_of(self._ego), self._history_array(),
                               self._forecast, self.roadmap, self.metric_config, self.config.tracker,
                               self._prev_states, apply_human_filter=self._human_filter_applies())
            filtered, raw, epdms, states = e["filtered"], e["raw"], e["epdms"], e["states"]
        elif row is not None:
            s = self._scores
            filtered, raw, epdms, states = s.filtered[row], s.raw[row], s.epdms[row], s.states[row]
        else:
            s = self._score_all(extra=plan[None])
            filtered, raw, epdms, states = s.extra_filtered[0], s.extra_raw[0], s.extra_epdms[0], s.extra_states[0]
        metrics = {name: float(v) for name, v in zip(COMPONENTS, filtered)}
        metrics["EPDMS"] = float(epdms)
        metrics_raw = {name: float(v) for name, v in zip(COMPONENTS, raw)}
        return {"metrics": metrics, "metrics_raw": metrics_raw, "epdms": float(epdms), "states": states}

    def _decide(self, score: bool = True) -> None:
        """Everything the next decision needs: expert plan, candidates, the forecast for them, and their scores."""
        world, ego = self.world, self._ego
        sc = self.config.scene
        self._expert = self._expert_planner.plan(world, ego)
        lane_index = world.ego_lane_index()
        side = world.road.network.side_lanes(lane_index)
        self._lane_index = lane_index
        if not score:  # warm-up: the expert drives; nothing is chosen or scored
            return
        h = self._history_array()
        self._candidates = generate_candidates(
            self.config.candidates, self.roadmap, lane_index, side, ego_state_of(ego),
            boxes_from_road(world.road, exclude=ego), sc.expert_target_speed,
            accel=float((h[-1, 3] - h[-3, 3]) / (2 * SIM_DT)), route=self.roadmap.route_path,
            yaw_rate=float(_heading_rate(h)),
        )
        self._forecast = self._forecast_rows()
        self._scores = self._score_all() if self._score_every_candidate else None

    def _simulate(self, plan_ego: np.ndarray) -> dict | None:
        """Track ``plan_ego`` for 5 sub-steps in the real world. Returns a collision record or None; the realised
        sub-step states and outcomes go to ``self._realised``."""
        ego = self._ego
        state = ego_state_of(ego)
        plan_world = pose_ego_to_world(plan_ego, state[:2], state[2])
        ref = prepare(densify_plan(plan_world[None], state[:3], state[3]))  # laid out once for the 5 commands
        prevs, states, after = [], [], []  # per sub-step: the ego before and after, the others after
        crashed_at = None
        # the command in force, exactly as the metrics' rollout sees it (jerk limiting continues from it)
        accel = np.array([current_accel(self._history_array(), SIM_DT)])
        # highway-env's road.act() and road.step(), bit for bit: on arrays where they apply, else on its objects
        world = open_substeps(self.world, ego)
        boxes = world.boxes()  # highway-env's crash rule looks one sub-step back
        for k in range(SUBSTEPS):
            prev, prev_boxes = state, boxes
            accel, d = control(self.config.tracker, prev[None], ref, k, prev_accel=accel)
            world.drive(accel[0], d[0])
            world.step(SIM_DT)
            self.world.steps += 1
            self.world.time += SIM_DT
            self.world.after_substep()  # the scenario's step hooks (event scenarios start their events there)
            state = world.ego_state()
            self._history.append(state)
            boxes = world.boxes()
            prevs.append(prev)
            states.append(state)
            after.append(boxes)
            if world.ego_crashed():
                crashed_at = (k, prev, prev_boxes)
                break
        world.close()  # the objects hold the new state from here on
        collision = None if crashed_at is None else self._collision_record(*crashed_at)
        outcomes = substep_outcomes(np.array(prevs), np.array(states), after, self.roadmap)
        self._realised = {
            "states": np.array(states),
            "offroad_time": SIM_DT * sum(o.offroad for o in outcomes),  # [s]
            "oncoming_distance": sum(o.oncoming_distance for o in outcomes),  # [m]
            "progress": sum(o.progress for o in outcomes),  # [m]
            "min_ttc": min(o.ttc for o in outcomes),  # [s]
        }
        return collision

    def _collision_record(self, substep: int, prev: np.ndarray, prev_boxes) -> dict:
        """Who the ego hit in the real world, and whether it was at fault (NAVSIM's rules, on the actual state;
        ``prev`` / ``prev_boxes``: the sub-step before, where highway-env's crash look-ahead may have fired)."""
        ego = self._ego
        boxes = boxes_from_road(self.world.road, exclude=ego)
        at_fault, other = classify_collision(ego_state_of(ego), boxes, self.roadmap, self.metric_config,
                                             prev=(prev, prev_boxes))
        return {"time": self._t * 0.5 + (substep + 1) * SIM_DT, "at_fault": bool(at_fault), "object": other}

    def _history_array(self) -> np.ndarray:
        h = np.array(self._history)
        if len(h) < HISTORY_STATES:
            h = np.concatenate([np.repeat(h[:1], HISTORY_STATES - len(h), axis=0), h])
        return h

    record_depth: bool = False
    """Set True (before ``reset``) to keep, beside every camera frame, the road users' depth image of its views
    (:meth:`CameraRig.render`'s ``depth``): ``depth_frames``, a list growing from the first warm-up frame, one
    (4, H, W) float32 array per frame [m, inf where no road user]. For the training data's auxiliary targets
    (``agents.data.collect``); not part of the observation."""

    def _render_cameras(self) -> np.ndarray:
        cam = self.config.camera
        if self.rig is None:
            return np.zeros((len(VIEW_NAMES), cam.height, cam.width, 3), np.uint8)
        ego = ego_state_of(self._ego)
        boxes = boxes_from_road(self.world.road, exclude=self._ego)
        if not self.record_depth:
            return self.rig.render(ego[:3], boxes)
        frame, depth = self.rig.render(ego[:3], boxes, depth=True)
        self.depth_frames.append(depth)
        return frame

    def _ego_vector(self) -> np.ndarray:
        h = self._history_array()
        v = h[-1, 3]
        accel = current_accel(h, SIM_DT)
        yaw_rate = -_heading_rate(h)  # world heading is clockwise; ego frame is CCW
        cmd = np.zeros(len(COMMANDS))
        cmd[COMMANDS.index(self._command())] = 1.0
        return np.concatenate([[v, accel, v * yaw_rate, yaw_rate], cmd]).astype(np.float32)

    def _command(self) -> str:
        """NAVSIM's driving command now (one of :data:`editwm_env.core.route.COMMANDS`): along a route, the turn it
        takes through the junction until the ego has left the junction, then 'straight'
        (:func:`~editwm_env.core.route.route_command`); without a route, 'left' on a forbidden lane (a merge ramp)
        and 'straight' elsewhere."""
        path = self.roadmap.route_path
        if path is not None:
            s, _ = path.local_coordinates(self._ego.position)
            return route_command(path, float(s))
        return "left" if self.roadmap.lane(self._lane_index).forbidden else "straight"

    def _observation(self) -> dict:
        """The observation of :mod:`editwm_env.observation`'s type (keys in the space's order)."""
        obs: dict[str, np.ndarray] = {}
        if self._cameras_on:
            obs["cameras"] = np.stack(list(self._frames))
        if self.config.observation.type == "kinematics":
            boxes = boxes_from_road(self.world.road, exclude=self._ego)
            obs["vehicles"] = kinematics_table(boxes, ego_state_of(self._ego), self.config.observation.vehicles_count)
        obs["ego"] = self._ego_vector()
        obs["candidates"] = self._candidates.copy()
        return obs

    def _info(self, reset: bool = False) -> dict:
        s = self._scores
        info: dict[str, Any] = {
            "time": self._t * 0.5,  # [s] since the first decision
            "decision": self._t,
            "expert_plan": self._expert.plan_ego().astype(np.float32),
            "ego_state_world": ego_state_of(self._ego),
            "speed": float(self._ego.speed),
            "lane_index": self._lane_index,
            "expert_driven": self._expert_driven,  # every plan executed since reset was the expert plan
            "human_filter_applied": self._human_filter_applies(),  # in this decision's scores (config.human_filter)
        }
        if self.config.privileged_info:
            info["candidate_scores"] = s.filtered.astype(np.float32)
            info["candidate_scores_raw"] = s.raw.astype(np.float32)
            info["candidate_epdms"] = s.epdms.astype(np.float32)
            info["expert_scores"] = s.expert_raw.astype(np.float32)
            info["expert_epdms"] = float(s.expert_epdms)
        return info
