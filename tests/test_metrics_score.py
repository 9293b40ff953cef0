"""``score_plans``: shapes, invariants on random scenes (hypothesis), determinism and input validation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from metrics_reference import random_scene

from editwm_env.metrics import FILTERED, INDEX, MetricConfig, PlanScores, epdms, multiplier_product, score_plans
from editwm_env.metrics.benchmark import synthetic_scene
from editwm_env.core.roadmap import RoadMap

CFG = MetricConfig()


def _scene(seed: int, num_plans: int = 5) -> dict:
    scene = random_scene(seed, num_plans)
    scene["roadmap"] = RoadMap.from_network(scene.pop("network"))
    return scene


def _check_domains(sub: np.ndarray) -> None:
    assert np.all(np.isin(sub[:, INDEX["NC"]], (0.0, 0.5, 1.0)))
    assert np.all(np.isin(sub[:, INDEX["DDC"]], (0.0, 0.5, 1.0)))
    for name in ("DAC", "TL", "TTC", "LK", "HC", "EC"):
        assert np.all(np.isin(sub[:, INDEX[name]], (0.0, 1.0))), name
    ep = sub[:, INDEX["EP"]]
    assert np.all((ep >= 0.0) & (ep <= 1.0))


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 6))
def test_invariants_on_random_scenes(seed, num_plans):
    out = score_plans(**_scene(seed, num_plans))
    K = num_plans
    E = out.extra_raw.shape[0]
    assert out.raw.shape == out.filtered.shape == (K, 9) and out.epdms.shape == out.epdms_raw.shape == (K,)
    assert (
        out.states.shape == (K, 41, 4) and out.expert_states.shape == (41, 4) and out.extra_states.shape == (E, 41, 4)
    )
    for sub in (out.raw, out.filtered, out.expert_raw[None], out.extra_raw, out.extra_filtered):
        _check_domains(sub)
    # recombined terms equal the score (to a last-bit difference: score_plans combines all rows in one batch)
    np.testing.assert_allclose(out.epdms, epdms(out.filtered, CFG), rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.epdms_raw, epdms(out.raw, CFG), rtol=0, atol=1e-12)
    assert np.all(out.epdms[multiplier_product(out.filtered) == 0] == 0)
    flt = [INDEX[n] for n in FILTERED]
    assert np.all(out.filtered[:, flt] >= out.raw[:, flt])  # the filter never lowers a filtered component
    for name in ("HC", "EC"):
        np.testing.assert_array_equal(out.filtered[:, INDEX[name]], out.raw[:, INDEX[name]])
    assert np.all((out.epdms >= 0) & (out.epdms <= 1))
    # diagnostics agree with the components
    d = out.details
    assert d.collision_index.shape == (K + 1 + E,)
    np.testing.assert_array_equal(d.collision_index[:K] >= 0, out.raw[:, INDEX["NC"]] < 1)
    np.testing.assert_array_equal(d.ttc_index[:K] >= 0, out.raw[:, INDEX["TTC"]] == 0)
    np.testing.assert_array_equal(d.off_road_steps[:K] > 0, out.raw[:, INDEX["DAC"]] == 0)


def test_expert_as_a_candidate_scores_like_the_expert():
    scene = _scene(4)
    e = scene["forecast"].expert_plan_ego()
    scene["plans_ego"] = np.concatenate([scene["plans_ego"], e[None]])
    out = score_plans(**scene)
    np.testing.assert_allclose(out.raw[-1], out.expert_raw, atol=1e-9)
    np.testing.assert_allclose(out.filtered[-1], out.expert_filtered, atol=1e-9)
    assert out.epdms[-1] == pytest.approx(out.expert_epdms)


def test_candidate_rows_do_not_depend_on_each_other_except_through_ep():
    scene = _scene(2, 6)
    full = score_plans(**scene)
    part = score_plans(**dict(scene, plans_ego=scene["plans_ego"][2:4]))
    not_ep = [i for i in range(9) if i != INDEX["EP"]]
    np.testing.assert_array_equal(part.raw[:, not_ep], full.raw[2:4, not_ep])
    np.testing.assert_array_equal(part.states, full.states[2:4])


def test_deterministic_and_inputs_untouched():
    scene = _scene(5)
    before = {k: np.copy(v) for k, v in scene.items() if isinstance(v, np.ndarray)}
    a, b = score_plans(**scene), score_plans(**scene)
    for f in ("raw", "filtered", "epdms", "states"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    for k, v in before.items():
        np.testing.assert_array_equal(scene[k], v)


def test_benchmark_scene_scores_96_candidates_and_no_extras():
    out = score_plans(**synthetic_scene())
    assert isinstance(out, PlanScores) and out.raw.shape == (96, 9) and out.num_candidates == 96
    assert out.extra_raw.shape == (0, 9) and out.extra_epdms.shape == (0,) and out.extra_states.shape == (0, 41, 4)
    assert 0 < out.epdms.max() <= 1 and out.epdms.min() == 0


def test_no_objects_and_no_candidates():
    scene = _scene(0)
    f = scene["forecast"]
    empty = type(f)(
        f.xy[:, :0], f.heading[:, :0], f.speed[:, :0], f.length[:0], f.width[:0], f.kind[:0], f.expert_states
    )
    out = score_plans(**dict(scene, forecast=empty))
    assert np.all(out.raw[:, INDEX["NC"]] == 1) and np.all(out.raw[:, INDEX["TTC"]] == 1)
    none = score_plans(**dict(scene, plans_ego=np.zeros((0, 8, 3)), extra_plans_ego=scene["plans_ego"][:2]))
    assert none.raw.shape == (0, 9) and none.extra_raw.shape == (2, 9)


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(plans_ego=np.zeros((3, 7, 3))), r"plans_ego must have shape \(N, 8, 3\)"),
        (dict(plans_ego=np.full((2, 8, 3), np.nan)), "plans_ego must be finite"),
        (dict(ego_state=np.zeros(3)), r"ego_state must have shape \(4,\)"),
        (dict(history=np.zeros((10, 4))), "history must hold at least 16 states"),
        (dict(prev_states=np.zeros((40, 4))), r"prev_states must have shape \(41, 4\)"),
        (dict(extra_plans_ego=np.zeros((8, 3))), r"extra_plans_ego must have shape \(N, 8, 3\)"),
        (dict(prev_states=np.full((41, 4), np.inf)), "prev_states must be finite"),
    ],
)
def test_input_validation(change, match):
    scene = _scene(1)
    with pytest.raises(ValueError, match=match):
        score_plans(**dict(scene, **change))


def test_history_must_end_at_the_current_state():
    scene = _scene(1)
    history = scene["history"].copy()
    history[-1, 0] += 1.0
    with pytest.raises(ValueError, match=r"history\[-1\] must be the current ego state"):
        score_plans(**dict(scene, history=history))


def test_wrong_types_are_rejected():
    scene = _scene(1)
    with pytest.raises(TypeError, match="Forecast"):
        score_plans(**dict(scene, forecast=None))
    with pytest.raises(TypeError, match="RoadMap"):
        score_plans(**dict(scene, roadmap=None))
