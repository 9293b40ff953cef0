"""Agents for EditWM-Env: one small interface (:class:`Agent`), baselines, the learned planners, one registry.

Every agent is made through :mod:`agents.registry` (``make_agent(name_or_text, **options)``), which knows the
baselines, the learned planners (``nofuture``, ``normal_only``, ``editwm``) and agents of your own given as
``package.module:Attribute``. The learned planners (agents.editwm.agent) are imported lazily: by ``make_agent`` or
on first access of their class names here, so importing ``agents`` does not load torch or the models.
"""

from agents.base import Agent, EnvConfigConflict, env_config_for, merge_env_config
from agents.baselines import ConstantVelocityAgent, ExpertAgent, KeepLaneAgent, OracleAgent, RandomAgent
from agents.registry import (
    BASELINES,
    LEARNED,
    AgentError,
    AgentSpec,
    agent_spec,
    available_agents,
    is_learned,
    make_agent,
    variant_of,
)

__all__ = [
    "Agent",
    "AgentSpec",
    "AgentError",
    "EnvConfigConflict",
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
    "agent_spec",
    "available_agents",
    "env_config_for",
    "is_learned",
    "make_agent",
    "merge_env_config",
    "variant_of",
]

_LAZY = {"PlannerAgent", "NoFutureAgent", "NormalOnlyAgent", "EditWMAgent"}


def __getattr__(name):
    if name in _LAZY:
        import agents.editwm.agent

        return getattr(agents.editwm.agent, name)
    raise AttributeError(f"module 'agents' has no attribute {name!r}")
