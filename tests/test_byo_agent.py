"""Bring your own agent: an Agent defined outside the package, named ``module:Attribute[?key=value]``, runs through
benchmarks.closed_loop (in spawned workers) exactly as the registered agent it imitates; bad texts fail early."""

from __future__ import annotations

import json
import textwrap

import pytest

from agents import AgentError, AgentSpec, agent_spec, available_agents, make_agent, merge_env_config, variant_of
from agents.base import EnvConfigConflict
from benchmarks import closed_loop
from editwm_env.metrics import COMPONENTS

MODULE = "byo_agents_for_test"
SOURCE = '''
"""Agents of "a researcher", outside the repository."""
import numpy as np

from agents import Agent


class FixedCandidate(Agent):
    """Always candidate ``index``."""

    name = "fixed"

    def __init__(self, index: int = 0):
        self.index = int(index)

    def act(self, obs, info=None):
        return self.index


class Greedy(Agent):
    """The oracle, re-implemented: needs privileged info, which it states through Agent.privileged."""

    privileged = True

    def act(self, obs, info=None):
        return int(np.argmax(info["candidate_epdms"]))


def make_keep_lane():
    """A factory returning an Agent."""
    return FixedCandidate(index=9)


def bad_factory():
    return object()


class Plain:
    pass
'''
SHORT = json.dumps({"scene": {"duration": 2, "warmup": 1.5}})  # 4 decisions


@pytest.fixture
def byo_module(tmp_path, monkeypatch):
    """A module written into tmp_path, importable here and (sys.path, PYTHONPATH) in spawned workers."""
    (tmp_path / f"{MODULE}.py").write_text(textwrap.dedent(SOURCE))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    yield MODULE


def _metrics(row: dict) -> str:
    """What the episode was (its scores and outcomes, not the row's bookkeeping such as agent name, wall time or
    resume key), as text (NaN, e.g. no collision time, equals NaN there)."""
    keys = ("scenario", "seed", "decisions", "termination", *COMPONENTS, "EPDMS", "raw_EPDMS", *closed_loop.OUTCOMES)
    assert set(keys) <= row.keys(), set(keys) - row.keys()
    return json.dumps({k: row[k] for k in keys}, sort_keys=True)


def test_own_agents_run_through_closed_loop_like_the_agents_they_copy(byo_module, tmp_path):
    mine = [f"{byo_module}:FixedCandidate?index=9", f"{byo_module}:make_keep_lane", f"{byo_module}:Greedy"]
    rows = closed_loop.main(["--agents", ",".join(["keep_lane", "oracle", *mine]), "--scenarios", "highway",
                             "--num-seeds", "1", "--config", SHORT, "--no-cameras", "--workers", "2",
                             "--out", str(tmp_path / "run")])
    by_agent = {r["agent"]: r for r in rows}
    assert set(by_agent) == {"keep_lane", "oracle", *mine}
    assert not any(r["failed"] for r in rows), [r["error"] for r in rows]
    # index 9 is the keep-lane, same-speed candidate: the same episode, bit for bit
    assert _metrics(by_agent[mine[0]]) == _metrics(by_agent["keep_lane"])
    assert _metrics(by_agent[mine[1]]) == _metrics(by_agent["keep_lane"])
    # privileged (stated by the agent) reached the env: the copied oracle drives the oracle's episode
    assert _metrics(by_agent[mine[2]]) == _metrics(by_agent["oracle"])
    assert by_agent["oracle"]["EPDMS"] != by_agent["keep_lane"]["EPDMS"]  # the comparison can tell agents apart


@pytest.mark.parametrize("attribute, message", [
    ("Missing", "has no attribute 'Missing'"),
    ("Plain", "is not an agents.Agent subclass"),
    ("bad_factory", "returned a object, not an agents.Agent"),
    ("FixedCandidate?speed=3", "cannot be made with options"),
    ("FixedCandidate?index", "KEY=VALUE"),
])
def test_clear_errors_before_any_episode(byo_module, tmp_path, attribute, message):
    with pytest.raises(SystemExit, match=message):
        closed_loop.main(["--agents", f"{byo_module}:{attribute}", "--scenarios", "highway", "--num-seeds", "1",
                          "--config", SHORT, "--no-cameras", "--out", str(tmp_path)])
    assert not (tmp_path / "episodes.jsonl").exists()


def test_a_module_that_does_not_import(tmp_path):
    with pytest.raises(SystemExit, match="cannot import module 'no_such_package_xyz.mod'.*PYTHONPATH"):
        closed_loop.main(["--agents", "no_such_package_xyz.mod:Agent", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="unknown agent 'nope'.*package.module:Attribute"):
        closed_loop.main(["--agents", "nope", "--out", str(tmp_path)])


def test_options_are_json_values_or_strings(byo_module):
    spec = agent_spec(f"{byo_module}:FixedCandidate?index=41")
    assert spec.options == {"index": 41} and spec.variant is None and not spec.learned
    assert make_agent(spec).act({}) == 41
    assert make_agent(f"{byo_module}:FixedCandidate?index=41", index=3).act({}) == 3  # call options win
    opts = agent_spec("expert?action_mode=candidate&x=true&y=null&z=a b").options
    assert opts == {"action_mode": "candidate", "x": True, "y": None, "z": "a b"}
    assert make_agent("expert?action_mode=candidate").env_config() == {"action_mode": "candidate",
                                                                       "privileged_info": True}


def test_registry_knows_every_agent_once_with_its_variant():
    names = available_agents()
    assert len(names) == len(set(names))
    assert names[:5] == ["expert", "oracle", "constant_velocity", "keep_lane", "random"]
    assert {n: variant_of(n) for n in names[5:]} == {"nofuture": "nofuture", "normal_only": "normal",
                                                      "editwm": "editwm"}
    assert variant_of("oracle") is None and agent_spec("oracle").privileged
    assert make_agent(AgentSpec("mine", lambda: make_agent("random"))).name == "random"
    with pytest.raises(AgentError, match="already registered"):
        from agents.registry import register

        register(AgentSpec("random", object))


def test_merge_env_config_user_wins_unless_it_contradicts():
    needs = {"action_mode": "trajectory", "camera": {"height": 32, "width": 64}}
    user = {"scene": {"duration": 2}, "camera": {"height": 32}}
    merged = merge_env_config(needs, user)
    assert merged == {"scene": {"duration": 2}, "camera": {"height": 32, "width": 64}, "action_mode": "trajectory"}
    assert user == {"scene": {"duration": 2}, "camera": {"height": 32}}  # inputs untouched
    with pytest.raises(EnvConfigConflict, match=r"camera.height = 32, but --config sets camera.height = 16"):
        merge_env_config(needs, {"camera": {"height": 16}})
    with pytest.raises(EnvConfigConflict, match="action_mode"):
        merge_env_config(needs, {"action_mode": "candidate"})
