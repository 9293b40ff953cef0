"""Episode metrics, in the style of Gymnasium's ``RecordEpisodeStatistics``.

At the end of an episode ``info["episode_metrics"]`` holds two kinds of number:

* NAVSIM-style means over the decisions of the per-step scores of the executed plans: ``NC`` ... ``EC`` and
  ``EPDMS`` (after the human filter), and the same before it with a ``raw_`` prefix;
* what actually happened in closed loop: ``collision`` / ``collision_at_fault`` and ``collision_time`` [s],
  ``offroad_time`` [s], ``oncoming_distance`` [m] (wrong-way driving), ``progress`` [m] along the lanes,
  ``comfort_violation_time`` [s] (realised 10 Hz kinematics outside the HC bounds, nuPlan smoothing),
  ``min_ttc`` [s] (constant-velocity time to collision with a closing vehicle ahead), ``termination`` (reason),
  ``decisions`` and ``duration`` [s].

The progress ratio to the expert on the same seed needs the expert's episode; the closed-loop runner adds it.
Next to it, ``info["episode_events"]`` lists the episode's scripted events (every step's ``info["events"]``).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from editwm_env.metrics import COMPONENTS, MetricConfig
from editwm_env.metrics.comfort import comfort_signals, within_comfort_bounds

__all__ = ["RecordEpisodeMetrics", "realised_comfort_violations"]


def realised_comfort_violations(states: np.ndarray, cfg: MetricConfig = MetricConfig()) -> np.ndarray:
    """(T, 4) realised world states at 10 Hz -> (T,) bool: some nuPlan comfort bound is broken at that state."""
    if len(states) < 3:
        return np.zeros(len(states), dtype=bool)
    return ~within_comfort_bounds(comfort_signals(states, cfg), cfg)


class RecordEpisodeMetrics(gym.Wrapper):
    """Adds ``info["episode_metrics"]`` (a flat dict of floats, bools and a string) when an episode ends."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._reset_buffers()

    def _reset_buffers(self) -> None:
        self._scores: list[list[float]] = []
        self._raw: list[list[float]] = []
        self._epdms: list[float] = []
        self._states: list[np.ndarray] = []
        self._offroad = 0.0
        self._oncoming = 0.0
        self._progress = 0.0
        self._min_ttc = float("inf")
        self._events: list[dict] = []

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._reset_buffers()
        self._states.append(np.asarray(info["ego_state_world"])[None])
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        m, raw, r = info["metrics"], info["metrics_raw"], info["realised"]
        self._scores.append([m[c] for c in COMPONENTS])
        self._raw.append([raw[c] for c in COMPONENTS])
        self._epdms.append(m["EPDMS"])
        self._states.append(r["states"])
        self._offroad += r["offroad_time"]
        self._oncoming += r["oncoming_distance"]
        self._progress += r["progress"]
        self._min_ttc = min(self._min_ttc, r["min_ttc"])
        self._events.extend(info.get("events", ()))
        if terminated or truncated:
            info["episode_metrics"] = self._summary(info)
            info["episode_events"] = list(self._events)
        return obs, reward, terminated, truncated, info

    def _summary(self, info: dict) -> dict:
        from editwm_env.metrics import epdms as epdms_of

        scores = np.array(self._scores)
        raw = np.array(self._raw)
        out: dict = {c: float(v) for c, v in zip(COMPONENTS, scores.mean(axis=0))}
        out["EPDMS"] = float(np.mean(self._epdms))
        out.update({f"raw_{c}": float(v) for c, v in zip(COMPONENTS, raw.mean(axis=0))})
        out["raw_EPDMS"] = float(np.mean(epdms_of(raw)))
        collision = info.get("collision")
        states = np.concatenate(self._states)
        dt = 0.1
        out.update(
            decisions=len(self._epdms),
            duration=len(self._epdms) * 0.5,
            collision=collision is not None,
            collision_at_fault=bool(collision is not None and collision["at_fault"]),
            collision_time=float(collision["time"]) if collision is not None else float("nan"),
            offroad_time=float(self._offroad),
            oncoming_distance=float(self._oncoming),
            progress=float(self._progress),
            comfort_violation_time=float(dt * realised_comfort_violations(states).sum()),
            min_ttc=float(self._min_ttc),
            termination=str(info.get("termination")),
        )
        return out
