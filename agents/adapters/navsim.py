"""Run an agent written to NAVSIM's interface in EditWM-Env, without depending on navsim.

A NAVSIM agent (``navsim/agents/abstract_agent.py``) implements ``compute_trajectory(agent_input) -> Trajectory``
where ``agent_input`` holds the ego statuses of the last frames (pose in the current ego frame, velocity,
acceleration, driving command) and the camera images of those frames; the trajectory is 8 poses at 0.5 s (4 s) in
the ego frame (x forward, y left, heading counter-clockwise, NAVSIM's frame, which is this env's). The dataclasses
below have the field names and shapes of navsim's (``navsim/common/dataclasses.py``), so such an agent runs here
unchanged as long as it only reads those fields; :class:`NavsimAdapter` turns it into an :class:`agents.Agent`:

    from agents.adapters.navsim import ConstantVelocityNavsimAgent, NavsimAdapter
    agent = NavsimAdapter(ConstantVelocityNavsimAgent())        # or --agents
    # python -m benchmarks.closed_loop --agents 'agents.adapters.navsim:constant_velocity_navsim'

What maps to what: our four views front / left / right / rear are NAVSIM's ``cam_f0`` / ``cam_l0`` / ``cam_r0`` /
``cam_b0`` (the other four cameras are empty, as in NAVSIM with those sensors off); the ego history comes from the
ego's own localisation (``info["ego_state_world"]``, what a car knows; nothing privileged is read); velocity is
(speed, 0) and acceleration (longitudinal, lateral) in the ego frame. A trajectory sampled otherwise (e.g. 10 Hz)
is interpolated at 0.5 .. 4.0 s.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from agents.base import Agent
from editwm_env.core.frames import pose_world_to_ego
from editwm_env.core.tracker import PLAN_DT, PLAN_STEPS

__all__ = ["EgoStatus", "Camera", "Cameras", "AgentInput", "TrajectorySampling", "Trajectory", "AbstractAgent",
           "NavsimAdapter", "ConstantVelocityNavsimAgent", "constant_velocity_navsim", "NUM_HISTORY"]

NUM_HISTORY = 4  # NAVSIM's default: the current frame and 3 before it, 0.5 s apart


@dataclass
class EgoStatus:
    """One frame of the ego's state, in the ego frame of the *current* frame (NAVSIM's ``in_global_frame=False``)."""

    ego_pose: np.ndarray  # (3,) x [m], y [m], heading [rad]
    ego_velocity: np.ndarray  # (2,) [m/s]
    ego_acceleration: np.ndarray  # (2,) [m/s^2]
    driving_command: np.ndarray  # (4,) one-hot: left, straight, right, unknown
    in_global_frame: bool = False


@dataclass
class Camera:
    """One camera image (H, W, 3) uint8, or None where the sensor is off."""

    image: np.ndarray | None = None


@dataclass
class Cameras:
    """NAVSIM's eight cameras of one frame."""

    cam_f0: Camera = field(default_factory=Camera)
    cam_l0: Camera = field(default_factory=Camera)
    cam_l1: Camera = field(default_factory=Camera)
    cam_l2: Camera = field(default_factory=Camera)
    cam_r0: Camera = field(default_factory=Camera)
    cam_r1: Camera = field(default_factory=Camera)
    cam_r2: Camera = field(default_factory=Camera)
    cam_b0: Camera = field(default_factory=Camera)


@dataclass
class AgentInput:
    """What a NAVSIM agent sees: per history frame (oldest first) an ego status and the cameras."""

    ego_statuses: list[EgoStatus]
    cameras: list[Cameras]


@dataclass(frozen=True)
class TrajectorySampling:
    """``num_poses`` poses ``interval_length`` apart [s] (NAVSIM's default: 8 at 0.5 s = 4 s)."""

    num_poses: int = PLAN_STEPS
    interval_length: float = PLAN_DT

    @property
    def time_horizon(self) -> float:
        return self.num_poses * self.interval_length


@dataclass
class Trajectory:
    """Poses (num_poses, 3) in the current ego frame at ``interval_length`` .. ``time_horizon`` s."""

    poses: np.ndarray
    trajectory_sampling: TrajectorySampling = field(default_factory=TrajectorySampling)

    def __post_init__(self) -> None:
        n = self.trajectory_sampling.num_poses
        self.poses = np.asarray(self.poses, dtype=np.float64)
        if self.poses.shape != (n, 3):
            raise ValueError(f"Trajectory.poses must be ({n}, 3) = (x, y, heading) per pose of its sampling, got "
                             f"{self.poses.shape}")


class AbstractAgent(ABC):
    """The part of NAVSIM's ``AbstractAgent`` this env can serve: ``name``, ``initialize``, ``compute_trajectory``."""

    requires_cameras: bool = False
    """True if ``compute_trajectory`` reads the camera images (the env then renders them)."""

    def name(self) -> str:
        return type(self).__name__

    def initialize(self) -> None:
        """Load weights etc. (called once, before the first episode)."""

    @abstractmethod
    def compute_trajectory(self, agent_input: AgentInput) -> Trajectory:
        """The planned trajectory for the current (last) frame of ``agent_input``."""


def _cameras(frame: np.ndarray | None) -> Cameras:
    """Our (4, H, W, 3) views front / left / right / rear -> NAVSIM's cam_f0 / cam_l0 / cam_r0 / cam_b0."""
    if frame is None:
        return Cameras()
    f, left, right, rear = (Camera(np.asarray(v)) for v in frame)
    return Cameras(cam_f0=f, cam_l0=left, cam_r0=right, cam_b0=rear)


def resample(trajectory: Trajectory) -> np.ndarray:
    """A trajectory -> (8, 3) poses at 0.5 .. 4.0 s (linear in x, y and unwrapped heading; exact when it is sampled
    at 0.5 s already). Raises ValueError if it ends before 4 s."""
    s = trajectory.trajectory_sampling
    if s.num_poses == PLAN_STEPS and s.interval_length == PLAN_DT:
        return trajectory.poses.copy()
    if s.time_horizon < PLAN_STEPS * PLAN_DT - 1e-9:
        raise ValueError(f"the trajectory covers {s.time_horizon:g} s; the env needs {PLAN_STEPS * PLAN_DT:g} s")
    t = np.arange(0, s.num_poses + 1) * s.interval_length
    poses = np.concatenate([np.zeros((1, 3)), trajectory.poses])
    poses[:, 2] = np.unwrap(poses[:, 2])
    want = np.arange(1, PLAN_STEPS + 1) * PLAN_DT
    return np.stack([np.interp(want, t, poses[:, k]) for k in range(3)], axis=1)


class NavsimAdapter(Agent):
    """A NAVSIM-style agent as an :class:`agents.Agent` in trajectory mode (see the module docstring)."""

    action_mode = "trajectory"
    privileged = False

    def __init__(self, navsim_agent: AbstractAgent, history: int = NUM_HISTORY):
        if not hasattr(navsim_agent, "compute_trajectory"):
            raise TypeError(f"navsim_agent must have compute_trajectory(agent_input); got {type(navsim_agent)}")
        self.inner = navsim_agent
        self.history = int(history)
        self.name = f"navsim_{navsim_agent.name()}"
        navsim_agent.initialize()
        self.reset()

    def env_config(self) -> dict:
        cfg = {"action_mode": "trajectory", "privileged_info": False}
        if getattr(self.inner, "requires_cameras", False):
            cfg["render_cameras"] = True
        return cfg

    def reset(self, seed: int | None = None) -> None:
        self._poses: deque = deque(maxlen=self.history)  # world (x, y, heading)
        self._ego: deque = deque(maxlen=self.history)  # (8,) ego vectors
        self._frames: deque = deque(maxlen=self.history)

    def agent_input(self, obs: dict, info: dict) -> AgentInput:
        """Record this decision and build NAVSIM's input of the last ``history`` frames (the oldest known repeated
        where the episode is younger)."""
        if info is None or "ego_state_world" not in info:
            raise KeyError("NavsimAdapter needs info['ego_state_world'] (the ego's own pose) from the env")
        self._poses.append(np.asarray(info["ego_state_world"], np.float64)[:3])
        self._ego.append(np.asarray(obs["ego"], np.float64))
        cams = obs.get("cameras")
        self._frames.append(None if cams is None else cams[-1])
        pad = self.history - len(self._poses)
        poses, egos, frames = ([q[0]] * pad + list(q) for q in (self._poses, self._ego, self._frames))
        now = poses[-1]
        local = pose_world_to_ego(np.array(poses), now[:2], now[2])  # (history, 3)
        statuses = [EgoStatus(ego_pose=local[i], ego_velocity=np.array([e[0], 0.0]),
                              ego_acceleration=np.array([e[1], e[2]]), driving_command=e[4:8].copy())
                    for i, e in enumerate(egos)]
        return AgentInput(ego_statuses=statuses, cameras=[_cameras(f) for f in frames])

    def act(self, obs: dict, info: dict | None = None) -> np.ndarray:
        trajectory = self.inner.compute_trajectory(self.agent_input(obs, info))
        if not isinstance(trajectory, Trajectory):
            trajectory = Trajectory(np.asarray(trajectory))
        return resample(trajectory).astype(np.float32)


class ConstantVelocityNavsimAgent(AbstractAgent):
    """NAVSIM's constant-velocity baseline, written to its interface: straight ahead at the current speed."""

    def __init__(self, trajectory_sampling: TrajectorySampling = TrajectorySampling()):
        self.trajectory_sampling = trajectory_sampling

    def compute_trajectory(self, agent_input: AgentInput) -> Trajectory:
        s = self.trajectory_sampling
        speed = float(np.linalg.norm(agent_input.ego_statuses[-1].ego_velocity))
        t = np.arange(1, s.num_poses + 1) * s.interval_length
        return Trajectory(np.stack([speed * t, np.zeros_like(t), np.zeros_like(t)], axis=1), s)


def constant_velocity_navsim() -> NavsimAdapter:
    """The example agent for ``--agents agents.adapters.navsim:constant_velocity_navsim``."""
    return NavsimAdapter(ConstantVelocityNavsimAgent())
