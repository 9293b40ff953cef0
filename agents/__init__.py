"""Agents for EditWM-Env: one small interface (:class:`Agent`), baselines, and the learned planners.

The learned planners (``nofuture``, ``normal_only``, ``editwm``; agents.editwm.agent) are imported lazily: by
``make_agent(name, checkpoints=...)`` or on first access of their class names here, so importing ``agents`` for
the baselines does not load the models.
"""

from agents.base import Agent
from agents.baselines import (
    BASELINES,
    LEARNED,
    ConstantVelocityAgent,
    ExpertAgent,
    KeepLaneAgent,
    OracleAgent,
    RandomAgent,
    available_agents,
    is_learned,
    make_agent,
)

__all__ = [
    "Agent",
    "BASELINES",
    "LEARNED",
    "ExpertAgent",
    "OracleAgent",
    "ConstantVelocityAgent",
    "KeepLaneAgent",
    "RandomAgent",
    "PlannerAgent",
    "NoFutureAgent",
    "NormalOnlyAgent",
    "EditWMAgent",
    "available_agents",
    "is_learned",
    "make_agent",
]

_LAZY = {"PlannerAgent", "NoFutureAgent", "NormalOnlyAgent", "EditWMAgent", "LEARNED_AGENTS"}


def __getattr__(name):
    if name in _LAZY:
        import agents.editwm.agent

        return getattr(agents.editwm.agent, name)
    raise AttributeError(f"module 'agents' has no attribute {name!r}")
