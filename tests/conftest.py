"""Shared fixtures and helpers of the tests: a small, fast env configuration and an env factory that closes its
envs, one torch thread for tiny-tensor tests, a free TCP port for torchrun workers, closed-loop rows without their
wall times.

A default ``env.step`` costs ~150-200 ms (forecast + scoring of 96 candidates dominate, both grow with the vehicle
count); the small config below costs ~50-70 ms and keeps every property that does not depend on scene size.
"""

from __future__ import annotations

import copy
import os
import socket
from pathlib import Path
from typing import Any, Callable

# The suite runs on two pytest-xdist workers (pyproject's addopts): one intra-op thread per worker, set before torch
# is imported anywhere (subprocesses inherit it), so two workers never oversubscribe two cores.
if os.environ.get("PYTEST_XDIST_WORKER"):
    for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")

import gymnasium as gym
import pytest
from hypothesis import settings

# Property tests draw the same examples on every run (a suite that never flakes); `--hypothesis-profile explore`
# draws new random ones, more of them, to hunt for counter-examples.
settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=1000)
settings.load_profile("ci")

import editwm_env  # noqa: F401  (registers the ids)
from agents.cli import merge_nested
from editwm_env.io import read_json

# 8 vehicles (2 behind, 6 ahead at behind_fraction 0.3), the shortest warm-up (1.5 s: 3 expert decisions before the
# first scored one, instead of 6), a 5 s episode = 10 decisions, 32 x 64 camera images
SMALL_CONFIG: dict[str, Any] = {
    "scene": {"vehicles": 8, "duration": 5.0, "warmup": 1.5},
    "camera": {"height": 32, "width": 64},
}


def merge_config(base: dict, extra: dict | None) -> dict:
    """``base`` updated with ``extra``, nested sections merged (a new dict; inputs untouched): agents.cli.merge_nested."""
    return merge_nested(base, extra)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free now (for ``torchrun --master_port``)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def episode_rows(out: Path) -> list[dict]:
    """The rows of a closed-loop run's ``episodes.json`` without their wall times (which differ between runs)."""
    rows = read_json(Path(out) / "episodes.json")
    for r in rows:
        r.pop("wall_time")
    return rows


# Tests that start processes of their own (torchrun workers, a local Ray cluster) run one after another on one xdist
# worker, so they never share the two cores with each other or race for a free port.
_MULTIPROCESS_MODULES = {"test_closed_loop_ray.py", "test_collect_ray.py", "test_distributed.py",
                         "test_distributed_scorer.py"}


def _shared_fixture_keys(item) -> list[str]:
    """The instances of costly fixtures ``item`` uses that its module shares between tests: module or session scope,
    defined in the test module itself (not conftest's, pytest's or a plugin's), one per parameter when parametrised."""
    info = getattr(item, "_fixtureinfo", None)
    params = item.callspec.params if hasattr(item, "callspec") else {}
    keys = []
    for name in item.fixturenames:
        defs = info.name2fixturedefs.get(name) if info is not None else None
        if defs and defs[-1].scope in ("module", "session") and defs[-1].baseid == item.nodeid.split("::")[0]:
            keys.append(f"{item.path.name}::{name}" + (f"={params[name]}" if name in params else ""))
    return keys


def _fixture_groups(items) -> dict:
    """item -> xdist group name (no '[' / ']' / '@' in it: xdist's loadgroup takes a node id ending in ']' for an
    ungrouped one): tests that share a fixture instance (directly or through a chain of tests) form one
    group, so each instance is built once, on one worker, instead of once on each (e.g. test_env.py's per-env-id
    episodes, ~10 s for the Roundabout under load)."""
    parent: dict[str, str] = {}

    def find(k: str) -> str:
        while parent.setdefault(k, k) != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    keys = {item: _shared_fixture_keys(item) for item in items}
    for ks in keys.values():
        for k in ks[1:]:
            parent[find(k)] = find(ks[0])
    return {item: find(ks[0]) for item, ks in keys.items() if ks}


def pytest_collection_modifyitems(config, items):
    groups = _fixture_groups(items)
    for item in items:
        if item.path.name in _MULTIPROCESS_MODULES:
            item.add_marker(pytest.mark.xdist_group("multiprocess"))
        elif item in groups:
            item.add_marker(pytest.mark.xdist_group(groups[item]))


@pytest.fixture
def one_thread():
    """One torch intra-op thread during the test (restored after): tiny tensors run faster on one, and far faster on
    a loaded machine (no spinning threads). Test modules use it with ``pytestmark =
    pytest.mark.usefixtures("one_thread")``."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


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
