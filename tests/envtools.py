"""Helpers of the env tests (tests/test_env*.py): exact tree equality, a policy that keeps driving, rollouts."""

from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
import numpy as np


def assert_tree_equal(a: Any, b: Any, path: str = "") -> None:
    """Exact, recursive equality of dicts / lists / tuples / numpy arrays / scalars (NaN equals NaN)."""
    where = path or "<root>"
    if isinstance(a, dict):
        assert isinstance(b, dict), f"{where}: dict vs {type(b).__name__}"
        assert a.keys() == b.keys(), f"{where}: keys {sorted(a)} vs {sorted(b)}"
        for k in a:
            assert_tree_equal(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b), f"{where}: {type(a).__name__}[{len(a)}] vs {b!r}"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_tree_equal(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), f"{where}: ndarray vs {type(b).__name__}"
        assert a.dtype == b.dtype and a.shape == b.shape, f"{where}: {a.dtype}{a.shape} vs {b.dtype}{b.shape}"
        assert np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"), f"{where}: arrays differ"
    elif isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        pass
    else:
        assert type(a) is type(b), f"{where}: {type(a).__name__} vs {type(b).__name__}"
        assert a == b, f"{where}: {a!r} != {b!r}"


def nearest_to_expert(obs: dict, info: dict) -> int:
    """The candidate closest to the expert plan (a policy that depends on the observation and keeps driving)."""
    d = np.linalg.norm(obs["candidates"][..., :2] - info["expert_plan"][None, :, :2], axis=-1).sum(axis=1)
    return int(np.argmin(d))


Policy = Callable[[dict, dict], Any]


def rollout(env: gym.Env, seed: int | None, policy: Policy = nearest_to_expert, max_steps: int = 1000,
            render: bool = False) -> dict:
    """Reset with ``seed`` and play ``policy`` to the end (or ``max_steps``). Records everything returned."""
    obs, info = env.reset(seed=seed)
    out: dict = {"reset": (obs, info), "actions": [], "steps": [], "renders": []}
    if render:
        out["renders"].append(env.render())
    for _ in range(max_steps):
        action = policy(obs, info)
        obs, reward, terminated, truncated, info = env.step(action)
        out["actions"].append(action)
        out["steps"].append((obs, reward, terminated, truncated, info))
        if render:
            out["renders"].append(env.render())
        if terminated or truncated:
            break
    return out


def trajectory(out: dict) -> dict:
    """The parts of a rollout two runs must agree on."""
    return {"reset": out["reset"], "actions": out["actions"], "steps": out["steps"]}


def step_clones(envs: list, actions: list) -> list[list]:
    """Step every env with the same actions; returns per env the list of step results."""
    return [[env.step(a) for a in actions] for env in envs]
