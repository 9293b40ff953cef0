"""Agents for EditWM-Env: one small interface (:class:`Agent`), baselines, and (later) the learned planners."""

from agents.base import Agent
from agents.baselines import (
    BASELINES,
    ConstantVelocityAgent,
    ExpertAgent,
    KeepLaneAgent,
    OracleAgent,
    RandomAgent,
    make_agent,
)

__all__ = [
    "Agent",
    "BASELINES",
    "ExpertAgent",
    "OracleAgent",
    "ConstantVelocityAgent",
    "KeepLaneAgent",
    "RandomAgent",
    "make_agent",
]
