"""The EPDMS formula, the human filter and the metric config: known answers and hypothesis properties."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from editwm_env.metrics import (
    COMPONENTS,
    FILTERED,
    INDEX,
    METRIC_VERSION,
    MULTIPLIERS,
    WEIGHTED,
    MetricConfig,
    epdms,
    human_filter,
    multiplier_product,
    weighted_mean,
)

CFG = MetricConfig()
DOMAIN = dict(
    NC=(0.0, 0.5, 1.0),
    DAC=(0.0, 1.0),
    DDC=(0.0, 0.5, 1.0),
    TL=(0.0, 1.0),
    TTC=(0.0, 1.0),
    LK=(0.0, 1.0),
    HC=(0.0, 1.0),
    EC=(0.0, 1.0),
)


def sub_rows(n_min: int = 1, n_max: int = 6):
    """Strategy: (K, 9) arrays whose components lie in their domains (EP anywhere in [0, 1])."""
    row = st.tuples(*[st.floats(0.0, 1.0) if name == "EP" else st.sampled_from(DOMAIN[name]) for name in COMPONENTS])
    return st.lists(row, min_size=n_min, max_size=n_max).map(lambda rows: np.array(rows, dtype=np.float64))


def test_component_order_and_groups():
    assert COMPONENTS == ("NC", "DAC", "DDC", "TL", "EP", "TTC", "LK", "HC", "EC")
    assert MULTIPLIERS == ("NC", "DAC", "DDC", "TL") and WEIGHTED == ("EP", "TTC", "LK", "HC", "EC")
    assert set(FILTERED) == {"NC", "DAC", "DDC", "TL", "TTC", "LK"}
    assert [INDEX[n] for n in COMPONENTS] == list(range(9))


def test_epdms_known_value():
    sub = np.array([1.0, 1.0, 0.5, 1.0, 0.8, 1.0, 0.0, 1.0, 1.0])
    assert multiplier_product(sub) == 0.5
    assert weighted_mean(sub, CFG) == pytest.approx((5 * 0.8 + 5 * 1 + 2 * 0 + 2 * 1 + 2 * 1) / 16)
    assert epdms(sub, CFG) == pytest.approx(0.5 * 13 / 16)
    assert epdms(np.ones(9), CFG) == 1.0


def test_epdms_uses_the_config_weights():
    sub = np.array([1.0, 1.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0])  # only EP is 0
    assert epdms(sub, CFG) == pytest.approx(11 / 16)
    assert epdms(sub, dataclasses.replace(CFG, weight_ep=0.0)) == pytest.approx(1.0)


def test_epdms_rejects_wrong_widths():
    with pytest.raises(ValueError, match=r"\(\.\.\., 9\)"):
        epdms(np.ones((3, 8)))


@pytest.mark.parametrize("name", ["NC", "DAC", "DDC", "TL", "TTC", "LK"])
def test_human_filter_lifts_a_component_the_expert_fails(name):
    j = INDEX[name]
    cand = np.ones((2, 9))
    cand[:, j] = [0.0, DOMAIN[name][1]]  # a failing and an intermediate / passing candidate
    expert = np.ones(9)
    expert[j] = 0.0
    out = human_filter(cand, expert)
    assert out[:, j].tolist() == [1.0, 1.0]
    np.testing.assert_array_equal(np.delete(out, j, axis=1), np.delete(cand, j, axis=1))


@pytest.mark.parametrize("name", ["EP", "HC", "EC"])
def test_human_filter_never_touches_ep_hc_ec(name):
    j = INDEX[name]
    cand = np.ones((1, 9))
    cand[0, j] = 0.0
    expert = np.ones(9)
    expert[j] = 0.0
    np.testing.assert_array_equal(human_filter(cand, expert), cand)


@pytest.mark.parametrize("name", ["NC", "DDC"])
def test_human_filter_keeps_the_candidate_when_the_expert_scores_half(name):
    j = INDEX[name]
    cand = np.ones((1, 9))
    cand[0, j] = 0.0
    expert = np.ones(9)
    expert[j] = 0.5  # not exactly 0: no lift
    np.testing.assert_array_equal(human_filter(cand, expert), cand)


def test_human_filter_with_a_perfect_expert_is_the_identity():
    cand = np.random.default_rng(0).random((5, 9))
    np.testing.assert_array_equal(human_filter(cand, np.ones(9)), cand)


@settings(max_examples=60, deadline=None)
@given(sub_rows(), st.sampled_from(range(9)).flatmap(lambda j: sub_rows(1, 1).map(lambda e: e[0])))
def test_properties_of_epdms_and_the_filter(sub, expert):
    score = epdms(sub, CFG)
    assert np.all((score >= 0.0) & (score <= 1.0))
    np.testing.assert_allclose(score, multiplier_product(sub) * weighted_mean(sub, CFG), rtol=0, atol=0)
    assert np.all(score[multiplier_product(sub) == 0.0] == 0.0)  # a zero multiplier zeroes the score
    filtered = human_filter(sub, expert)
    assert np.all(filtered >= sub)  # the filter never lowers a score ...
    assert np.all(epdms(filtered, CFG) >= score)  # ... so neither EPDMS
    np.testing.assert_array_equal(human_filter(filtered, expert), filtered)  # idempotent
    unfiltered = [INDEX[n] for n in ("EP", "HC", "EC")]
    np.testing.assert_array_equal(filtered[:, unfiltered], sub[:, unfiltered])


def test_config_holds_the_navsim_numbers():
    c = MetricConfig()
    assert METRIC_VERSION == "epdms-proxy-2" and c.contact_rule == "highway_env"  # issue 13
    assert (c.stopped_speed_threshold, c.static_collision_value, c.ttc_stopped_speed_threshold) == (0.05, 0.5, 0.005)
    assert (c.ddc_window, c.ddc_compliance_threshold, c.ddc_violation_threshold) == (1.0, 2.0, 6.0)
    assert c.ttc_steps == (0, 3, 6, 9) and c.ttc_num_states == 32 and c.ahead_angle == 30.0
    assert (c.progress_distance_threshold, c.lane_keeping_deviation_limit, c.lane_keeping_window) == (5.0, 0.5, 20)
    assert (c.min_lon_accel, c.max_lon_accel, c.max_abs_lat_accel) == (-4.05, 2.40, 4.89)
    assert (c.max_abs_jerk, c.max_abs_lon_jerk, c.max_abs_yaw_rate, c.max_abs_yaw_accel) == (8.37, 4.13, 0.95, 1.93)
    assert (c.ec_max_accel_rms, c.ec_max_jerk_rms, c.ec_max_yaw_rate_rms, c.ec_max_yaw_accel_rms) == (
        0.7,
        0.5,
        0.1,
        0.1,
    )
    assert c.weights == (5.0, 5.0, 2.0, 2.0, 2.0)
    assert (c.ego_length, c.ego_width, c.history_steps, c.ddc_window_steps) == (5.0, 2.0, 15, 10)
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.weight_ep = 1.0  # type: ignore[misc]


def test_config_rejects_even_savgol_windows():
    with pytest.raises(ValueError, match="odd"):
        MetricConfig(sg_deriv_window=14)
