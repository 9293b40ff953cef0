"""The agent interface, as small as NAVSIM's ``AbstractAgent``."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

__all__ = ["Agent"]


class Agent(ABC):
    """Drives an EditWM environment.

    Class attributes tell the runner how to build the environment for the agent:

    * ``action_mode``: 'candidate' (returns an index into ``obs["candidates"]``) or 'trajectory' (returns an
      (8, 3) ego-frame plan);
    * ``privileged``: True if :meth:`act` reads ``info`` beyond what a real planner sees (the expert plan, the
      candidates' true scores). Such agents are references (expert, oracle), never planners to compare.
    """

    name: str = "agent"
    action_mode: str = "candidate"
    privileged: bool = False

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode; ``seed`` seeds any randomness of the agent itself."""

    @abstractmethod
    def act(self, obs: dict, info: dict | None = None) -> Any:
        """The action for this decision. ``info`` is the env's info from the same step; only privileged agents
        may read it."""
