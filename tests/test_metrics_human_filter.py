"""The human filter rule: NAVSIM's filter applies only where the ego's state is the expert's own.

``EnvConfig.human_filter``: 'expert_states' (filter while every plan executed since reset was the expert plan),
'always', 'never'. ``score_plans(apply_human_filter=...)`` is the pure function underneath; collected data of
another metric version is refused by the datasets the training commands read.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from metrics_reference import (
    expert_states_from_plan,
    history_for,
    lateral_plan,
    make_forecast,
    straight_network,
    vehicle,
)

from agents.data.dataset import SceneDataset, ShardError
from editwm_env.core.roadmap import RoadMap
from editwm_env.metrics import INDEX, METRIC_VERSION, score_plans

ID = "EditWM/Highway-v0"


def _expert_also_crashes(apply: bool):
    """Two candidates, keep 15 m/s or brake at 7 m/s^2, behind a stopped car 35 m ahead; the expert plan keeps
    15 m/s and rear-ends it as well, so its raw NC is 0 (the filter then lifts every candidate's NC to 1)."""
    ego = np.array([100.0, 4.0, 0.0, 15.0])
    forecast = make_forecast([vehicle(135.0, 4.0, 0.0)], expert_states_from_plan(ego, lateral_plan(15.0)))
    plans = np.stack([lateral_plan(15.0), lateral_plan(15.0, accel=-7.0)])
    return score_plans(plans, ego, history_for(ego), forecast, RoadMap.from_network(straight_network(3)),
                       apply_human_filter=apply)


def test_score_plans_without_the_filter_reports_raw_as_official():
    on, off = _expert_also_crashes(True), _expert_also_crashes(False)
    nc = INDEX["NC"]
    assert on.expert_raw[nc] == 0.0 and on.raw[0, nc] == 0.0
    assert on.human_filter_applied and on.filtered[0, nc] == 1.0  # lifted: the expert breaks NC too
    assert not off.human_filter_applied and off.filtered[0, nc] == 0.0 and off.epdms[0] == 0.0
    np.testing.assert_array_equal(off.filtered, off.raw)
    np.testing.assert_array_equal(off.epdms, off.epdms_raw)
    np.testing.assert_array_equal(off.raw, on.raw)  # raw never depends on the rule


def test_apply_human_filter_must_be_a_bool():
    with pytest.raises(TypeError, match="apply_human_filter"):
        _expert_also_crashes("yes")


def _run(make_env, mode: str, actions: list, privileged: bool = True):
    """Reset (seed 3) and play ``actions`` ('expert' or an (8, 3) plan) in trajectory mode; the infos."""
    env = make_env(ID, {"action_mode": "trajectory", "privileged_info": privileged, "human_filter": mode,
                        "render_cameras": False})
    obs, info = env.reset(seed=3)
    infos, rewards = [info], []
    for a in actions:
        obs, r, term, trunc, info = env.step(info["expert_plan"] if isinstance(a, str) else a)
        infos.append(info)
        rewards.append(r)
        if term or trunc:
            break
    return env, infos, rewards


def _keep_speed(info) -> np.ndarray:
    t = np.arange(1, 9) * 0.5
    return np.stack([info["speed"] * t, np.zeros(8), np.zeros(8)], -1)


def test_expert_driven_episode_filters_every_decision(make_env):
    _, infos, _ = _run(make_env, "expert_states", ["expert"] * 4)
    assert all(i["expert_driven"] and i["human_filter_applied"] for i in infos)


def test_agent_driven_state_is_never_filtered(make_env):
    env, infos, _ = _run(make_env, "expert_states", ["expert"])
    assert infos[0]["human_filter_applied"] and infos[1]["human_filter_applied"]
    # the agent's own plan now (not the expert's): from the next decision on the state is the agent's
    obs, _, _, _, info = env.step(_keep_speed(infos[-1]))
    assert not info["expert_driven"] and not info["human_filter_applied"]
    np.testing.assert_array_equal(info["candidate_scores"], info["candidate_scores_raw"])
    obs, _, _, _, info = env.step(info["expert_plan"])  # the expert again: the state stays the agent's
    assert not info["expert_driven"] and not info["human_filter_applied"]
    np.testing.assert_array_equal(info["candidate_scores"], info["candidate_scores_raw"])


@pytest.mark.parametrize("mode, applied", [("always", True), ("never", False)])
def test_always_and_never(make_env, mode, applied):
    env, infos, _ = _run(make_env, mode, ["expert"])
    obs, _, _, _, info = env.step(_keep_speed(infos[-1]))
    for i in (*infos, info):
        assert i["human_filter_applied"] is applied
    if not applied:
        np.testing.assert_array_equal(info["candidate_scores"], info["candidate_scores_raw"])


def test_reward_fast_path_follows_the_rule(make_env):
    """Kinematics observations without privileged info score the executed plan alone (editwm_env.reward): the
    same rewards as the full pass, with the filter on (expert states) and off (after the agent drove)."""
    cfg = {"action_mode": "trajectory", "human_filter": "expert_states", "render_cameras": False,
           "observation": {"type": "kinematics"}}
    env_a = make_env(ID, {**cfg, "privileged_info": True})
    env_b = make_env(ID, {**cfg, "privileged_info": False})
    _, ia = env_a.reset(seed=3)
    _, ib = env_b.reset(seed=3)
    for k in range(4):
        plan = ia["expert_plan"] if k % 2 == 0 else _keep_speed(ia)  # expert, agent, expert (agent's state), agent
        _, ra, *_, ia = env_a.step(plan)
        _, rb, *_, ib = env_b.step(plan)
        assert ra == pytest.approx(rb, abs=1e-12)
        assert ia["human_filter_applied"] == ib["human_filter_applied"] == (k == 0)


def _manifest(root, version):
    root.mkdir(parents=True, exist_ok=True)
    (root / "manifest.json").write_text(json.dumps({"metric_version": version, "shards": [],
                                                    "args": {"preset": "debug", "config": {}}}))
    return root


def test_datasets_of_another_metric_version_are_refused_with_how_to_recollect(tmp_path):
    old = _manifest(tmp_path / "old", "epdms-proxy-0")
    with pytest.raises(ShardError, match=r"metric version 'epdms-proxy-0'.*recollect.*agents\.data\.collect "
                                         r"--preset debug"):
        SceneDataset(old, "fit", load_images=False)
    assert len(SceneDataset(_manifest(tmp_path / "new", METRIC_VERSION), "fit", load_images=False)) == 0
