"""Shared fixtures of the environment tests: a small, fast configuration and an env factory that closes its envs.

A default ``env.step`` costs ~150-200 ms (forecast + scoring of 96 candidates dominate, both grow with the vehicle
count); the small config below costs ~50-70 ms and keeps every property that does not depend on scene size.
"""

from __future__ import annotations

import copy
from typing import Any, Callable

import gymnasium as gym
import pytest

import editwm_env  # noqa: F401  (registers the ids)

# 8 vehicles (2 behind, 6 ahead at behind_fraction 0.3), a 5 s episode = 10 decisions, 32 x 64 camera images
SMALL_CONFIG: dict[str, Any] = {
    "scene": {"vehicles": 8, "duration": 5.0},
    "camera": {"height": 32, "width": 64},
}


def merge_config(base: dict, extra: dict | None) -> dict:
    """``base`` updated with ``extra``, one level of nested sections deep (a new dict; inputs untouched)."""
    out = copy.deepcopy(base)
    for key, value in (extra or {}).items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = {**out[key], **value}
        else:
            out[key] = copy.deepcopy(value)
    return out


@pytest.fixture
def small_config() -> dict:
    """A fresh copy of :data:`SMALL_CONFIG` (tests may modify it)."""
    return copy.deepcopy(SMALL_CONFIG)


@pytest.fixture
def make_env() -> Callable[..., gym.Env]:
    """``make_env(env_id, extra_config=None, small=True, **make_kwargs)``: ``gym.make`` with the small config
    (updated by ``extra_config``); every env made is closed at teardown."""
    made: list[gym.Env] = []

    def _make(env_id: str, extra_config: dict | None = None, small: bool = True, **kwargs) -> gym.Env:
        config = merge_config(SMALL_CONFIG if small else {}, extra_config)
        env = gym.make(env_id, config=config, **kwargs)
        made.append(env)
        return env

    yield _make
    for env in made:
        env.close()
