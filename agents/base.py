"""The agent interface, as small as NAVSIM's ``AbstractAgent``, and the env config an agent needs.

An agent states the env config it needs (:meth:`Agent.env_config`, the way NAVSIM agents declare their sensors);
runners merge it with the user's overrides through :func:`merge_env_config`: the user's config wins wherever it does
not contradict the agent, and a contradiction is an :class:`EnvConfigConflict` naming both values.
"""

from __future__ import annotations

import copy
from abc import ABC, abstractmethod
from typing import Any

__all__ = ["Agent", "EnvConfigConflict", "merge_env_config", "env_config_for"]


class Agent(ABC):
    """Drives an EditWM environment.

    Class attributes tell the runner how to build the environment for the agent (through :meth:`env_config`):

    * ``action_mode``: 'candidate' (returns an index into ``obs["candidates"]``) or 'trajectory' (returns an
      (8, 3) ego-frame plan);
    * ``privileged``: True if :meth:`act` reads ``info`` beyond what a real planner sees (the expert plan, the
      candidates' true scores). Such agents are references (expert, oracle), never planners to compare.
    """

    name: str = "agent"
    action_mode: str = "candidate"
    privileged: bool = False

    def env_config(self) -> dict:
        """The env config this agent needs, as a (nested) dict of ``editwm_env.config.EnvConfig`` fields: by default
        its action mode and whether it reads privileged info. Subclasses add what else they depend on (a learned
        planner: ``render_cameras`` True and the camera size of its encoder)."""
        return {"action_mode": self.action_mode, "privileged_info": bool(self.privileged)}

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode; ``seed`` seeds any randomness of the agent itself."""

    @abstractmethod
    def act(self, obs: dict, info: dict | None = None) -> Any:
        """The action for this decision. ``info`` is the env's info from the same step; only privileged agents
        may read it."""


class EnvConfigConflict(ValueError):
    """The user's env config contradicts what an agent needs (e.g. another camera size than its encoder's)."""


def merge_env_config(needs: dict, overrides: dict, agent: str = "the agent", source: str = "--config") -> dict:
    """``overrides`` (the user's env config dict) completed with ``needs`` (an agent's :meth:`Agent.env_config`),
    merged at every nesting level; a new dict, the inputs are untouched.

    A key only one side sets takes that side's value; a key both set must agree (``==``), else
    :class:`EnvConfigConflict` names the key, both values, ``agent`` and ``source`` (where the overrides came from).
    """
    if not isinstance(overrides, dict):
        raise TypeError(f"the env config overrides must be a dict, got {type(overrides).__name__}")
    out = copy.deepcopy(overrides)
    _fill(out, needs, (), agent, source)
    return out


def _fill(out: dict, needs: dict, path: tuple, agent: str, source: str) -> None:
    for key, want in needs.items():
        where = ".".join((*path, key))
        if key not in out:
            out[key] = copy.deepcopy(want)
        elif isinstance(want, dict) and isinstance(out[key], dict):
            _fill(out[key], want, (*path, key), agent, source)
        elif isinstance(want, dict) or isinstance(out[key], dict) or out[key] != want:
            raise EnvConfigConflict(
                f"{agent} needs the env config {where} = {want!r}, but {source} sets {where} = {out[key]!r}: "
                f"drop {where} from {source} (or set it to {want!r})")


def env_config_for(agent: Agent, overrides: dict, source: str = "--config") -> dict:
    """The env config dict to make ``agent``'s env with: ``overrides`` merged with ``agent.env_config()`` (see
    :func:`merge_env_config`)."""
    return merge_env_config(agent.env_config(), overrides, f"agent {getattr(agent, 'name', type(agent).__name__)!r}",
                            source)
