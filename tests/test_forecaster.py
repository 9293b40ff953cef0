"""The forecaster seam: a forecast shared by every plan or one future per plan, scored by the metrics either way.

* per-plan futures are scored plan by plan: in a hand-built scene each plan collides only with the obstacle of its
  own future, although every plan drives the same path;
* a per-plan forecast of R identical futures scores exactly like the shared one (random scenes, the golden scenes,
  and whole env episodes through a per-plan forecaster registered for the test);
* the env takes its forecaster from the ``forecast`` config field and the registry; its public
  ``scoring_inputs()`` reproduces the scores it reports;
* scoring needs no highway-env: importing the metrics does not load it.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
from metrics_reference import (
    expert_states_from_plan,
    history_for,
    lateral_plan,
    make_forecast,
    random_scene,
    straight_network,
    vehicle,
)

from editwm_env.config import ConfigError
from editwm_env.core.roadmap import RoadMap
from editwm_env.core.tracker import DENSE_STEPS
from editwm_env.forecast import (
    FORECASTERS,
    ExpertForecaster,
    ExpertPlan,
    Forecast,
    Forecaster,
    make_forecaster,
)
from editwm_env.metrics import INDEX, golden, score_plans
from editwm_env.metrics.score import PlanScores

STRAIGHT = RoadMap.from_network(straight_network(3))


def assert_scores_identical(a: PlanScores, b: PlanScores) -> None:
    for f in dataclasses.fields(PlanScores):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if dataclasses.is_dataclass(x):
            for g in dataclasses.fields(x):
                np.testing.assert_array_equal(getattr(x, g.name), getattr(y, g.name), err_msg=f"details.{g.name}")
        else:
            np.testing.assert_array_equal(x, y, err_msg=f.name)


# -- the metrics on per-plan futures --------------------------------------------------------------------------------
def two_futures_scene():
    """Two identical keep-lane plans at 15 m/s from (100, 4); object 0 is stopped 30 m ahead in future 0 only,
    object 1 in future 1 only (elsewhere each is parked 400 m away); the expert's future (row 2) has neither."""
    ego = np.array([100.0, 4.0, 0.0, 15.0])
    plan = lateral_plan(15.0)
    ahead, away = vehicle(130.0, 4.0, 0.0), vehicle(500.0, 8.0, 0.0)
    expert = expert_states_from_plan(ego, lateral_plan(15.0, accel=-6.0))  # brakes: its row is clean anyway
    futures = [make_forecast([ahead, away], expert), make_forecast([away, ahead], expert),
               make_forecast([away, away], expert)]
    return np.stack([plan, plan]), ego, Forecast.stack(futures)


def test_each_plan_collides_only_with_the_obstacle_of_its_own_future():
    plans, ego, forecast = two_futures_scene()
    assert forecast.per_plan and forecast.num_plans == 3 and forecast.xy.shape == (3, DENSE_STEPS, 2, 2)
    out = score_plans(plans, ego, history_for(ego), forecast, STRAIGHT)
    d = out.details
    assert out.raw[:, INDEX["NC"]].tolist() == [0.0, 0.0]  # rear-ending a stopped car: at fault
    assert d.collision_object.tolist() == [0, 1, -1]  # plan 0 hits object 0, plan 1 object 1, the expert nothing
    assert d.collision_index[0] == d.collision_index[1] > 0  # the same path meets each obstacle at the same time
    assert out.raw[:, INDEX["TTC"]].tolist() == [0.0, 0.0] and d.ttc_index[2] == -1
    assert out.expert_raw[INDEX["NC"]] == 1.0 and out.expert_raw[INDEX["TTC"]] == 1.0
    # scored alone against its own future as a shared forecast, each plan gets the same row
    for r in range(2):
        alone = score_plans(plans[r:r + 1], ego, history_for(ego), forecast.plan(r), STRAIGHT)
        assert alone.details.collision_object[0] == r and alone.raw[0, INDEX["NC"]] == 0.0


def test_a_shared_future_gives_every_plan_the_same_obstacles():
    plans, ego, forecast = two_futures_scene()
    out = score_plans(plans, ego, history_for(ego), forecast.plan(0), STRAIGHT)  # future 0 for everyone
    assert out.details.collision_object.tolist() == [0, 0, -1]


@pytest.mark.parametrize("seed", range(8))
def test_identical_per_plan_futures_score_exactly_like_the_shared_one_random(seed):
    scene = random_scene(seed)
    network = scene.pop("network")
    shared = scene["forecast"]
    R = scene["plans_ego"].shape[0] + 1 + (0 if scene["extra_plans_ego"] is None else scene["extra_plans_ego"].shape[0])
    a = score_plans(**scene, roadmap=RoadMap.from_network(network))
    b = score_plans(**{**scene, "forecast": shared.repeat(R)}, roadmap=RoadMap.from_network(network))
    assert_scores_identical(a, b)


def test_identical_per_plan_futures_score_exactly_like_the_shared_one_golden():
    scenes, _ = golden.load_scenes()
    for scene in scenes:
        inputs = scene["inputs"]
        R = inputs["plans_ego"].shape[0] + 1
        a = score_plans(**inputs)
        b = score_plans(**{**inputs, "forecast": inputs["forecast"].repeat(R)})
        assert_scores_identical(a, b)


def test_a_per_plan_forecast_must_hold_one_future_per_row():
    plans, ego, forecast = two_futures_scene()
    with pytest.raises(ValueError, match=r"2 \+ 1 \+ 0 = 3, got 2 futures"):
        score_plans(plans, ego, history_for(ego), forecast.rows(np.array([0, 1])), STRAIGHT)


def test_forecast_shapes_stack_repeat_rows():
    _, _, f = two_futures_scene()
    again = Forecast.stack([f.plan(r) for r in range(3)])  # split into shared futures and stacked back
    for name in ("xy", "heading", "speed", "length", "width", "kind", "expert_states"):
        np.testing.assert_array_equal(getattr(again, name), getattr(f, name))
    np.testing.assert_array_equal(f.rows(np.array([2, 0])).xy, f.xy[[2, 0]])
    assert f.plan(1).boxes_at(0).xy.tolist() == f.boxes_at(0, plan=1).xy.tolist()
    with pytest.raises(ValueError, match="needs plan=r"):
        f.boxes_at(0)
    with pytest.raises(ValueError, match="already has 3 futures"):
        f.repeat(2)
    with pytest.raises(ValueError, match="other objects"):
        Forecast.stack([f.plan(0), make_forecast([vehicle(0.0, 0.0, 0.0)], f.expert_states)])
    with pytest.raises(ValueError, match=r"speed \(3, 41, 2\), heading \(3, 41, 1\) \(expected xy"):
        Forecast(f.xy[:, :, :1], f.heading[:, :, :1], f.speed, f.length[:1], f.width[:1], f.kind[:1], f.expert_states)
    with pytest.raises(ValueError, match="ExpertPlan.states must be"):
        ExpertPlan(np.zeros((8, 3)))


# -- the registry and the env ---------------------------------------------------------------------------------------
def test_registry_has_the_expert_forecaster_and_names_the_choices(make_env):
    f = make_forecaster("expert")
    assert type(f) is ExpertForecaster and not f.per_plan
    with pytest.raises(ValueError, match="registered: .*expert"):
        make_forecaster("psychic")
    with pytest.raises(ConfigError, match="'forecast'.*registered: .*expert"):
        make_env("EditWM/Highway-v0", {"forecast": "psychic"})


class RepeatedExpertForecaster(Forecaster):
    """A per-plan forecaster for the test: the expert rollout's shared future, once per plan."""

    per_plan = True
    rows_seen: list = []

    def forecast(self, world, ego, plans_world, expert):
        assert plans_world.shape[1:] == (8, 3)
        np.testing.assert_array_equal(plans_world[96], expert.plan_world())  # the expert plan is the row after K
        RepeatedExpertForecaster.rows_seen.append(plans_world.shape[0])
        return expert.world_future.repeat(plans_world.shape[0])


@pytest.mark.parametrize("action_mode", ["candidate", "trajectory"])
def test_a_per_plan_forecaster_plugs_in_and_identical_futures_give_the_same_episode(make_env, monkeypatch,
                                                                                   action_mode):
    monkeypatch.setitem(FORECASTERS, "repeated", RepeatedExpertForecaster)
    monkeypatch.setattr(RepeatedExpertForecaster, "rows_seen", [])
    cfg = {"privileged_info": True, "render_cameras": False, "action_mode": action_mode}
    runs = []
    for name in ("expert", "repeated"):
        env = make_env("EditWM/Highway-v0", {**cfg, "forecast": name})
        obs, info = env.reset(seed=4)
        run = [(obs["candidates"], info["candidate_scores"], info["expert_plan"])]
        for _ in range(4):
            a = int(info["candidate_epdms"].argmax()) if action_mode == "candidate" else info["expert_plan"] * 0.97
            obs, reward, term, trunc, info = env.step(a)
            run.append((obs["candidates"], info["candidate_scores"], info["expert_plan"], reward,
                        np.array(list(info["metrics"].values()))))
        runs.append(run)
    for x, y in zip(*runs):
        for u, v in zip(x, y):
            np.testing.assert_array_equal(u, v)
    seen = RepeatedExpertForecaster.rows_seen
    assert seen and set(seen) <= {97, 98} and ((98 in seen) == (action_mode == "trajectory"))  # extras: one more row


def test_scoring_inputs_reproduce_the_env_scores(make_env):
    env = make_env("EditWM/Merge-v0", {"privileged_info": True, "render_cameras": False})
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.scoring_inputs()
    obs, info = env.reset(seed=2)
    for t in range(3):
        inputs = env.unwrapped.scoring_inputs()
        assert (inputs.prev_states is None) == (t == 0)  # the first decision has no previous plan
        np.testing.assert_array_equal(inputs.plans_ego, obs["candidates"])
        np.testing.assert_array_equal(inputs.forecast.expert_plan_ego().astype(np.float32), info["expert_plan"])
        out = score_plans(**inputs.kwargs())
        np.testing.assert_array_equal(out.filtered.astype(np.float32), info["candidate_scores"])
        np.testing.assert_array_equal(out.epdms.astype(np.float32), info["candidate_epdms"])
        assert np.float32(out.expert_epdms) == np.float32(info["expert_epdms"])
        obs, _, _, _, info = env.step(int(info["candidate_epdms"].argmax()))


def test_the_metrics_import_no_highway_env():
    code = ("import sys, editwm_env.metrics, editwm_env.metrics.golden, editwm_env.forecast.base; "
            "print('highway_env' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
