"""Property-based tests of the config dataclasses (hypothesis), driven by the declared field types and ranges.

For every field of SceneConfig, CandidateConfig, CameraConfig, TrackerConfig, EnvConfig (top level) and
MetricConfig: a wrong-typed or out-of-range value always raises ConfigError naming the field's path, and whole
configs drawn from the declared ranges (with the few cross-field rules applied) never raise.
"""

from __future__ import annotations

import dataclasses
import math
import typing

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from editwm_env.config import CandidateConfig, ConfigError, EnvConfig, SceneConfig, from_dict
from editwm_env.core.tracker import TrackerConfig
from editwm_env.fields import Rule, rule_of
from editwm_env.metrics.config import MetricConfig
from editwm_env.render.cameras import CameraConfig
from editwm_env.scenarios.registry import scenario_names

# class -> how its fields are named in errors: every section of EnvConfig (built through from_dict as gym.make
# does), EnvConfig's own fields, and MetricConfig
SECTIONS = {typing.get_type_hints(EnvConfig)[f.name]: f.name for f in dataclasses.fields(EnvConfig)
            if dataclasses.is_dataclass(typing.get_type_hints(EnvConfig)[f.name])}
SECTIONS.update({EnvConfig: "", MetricConfig: "MetricConfig"})
# free-text str fields checked against a registry instead of a declared choice: their valid names
REGISTERED = {"scenario": scenario_names}
FIELDS = [(cls, f) for cls in SECTIONS for f in dataclasses.fields(cls)
          if not dataclasses.is_dataclass(typing.get_type_hints(cls)[f.name])]
SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
WHOLE = settings(SETTINGS, max_examples=30)  # a whole config draws every field: fewer examples
BIG = 1e12


def _hint(cls, f):
    return typing.get_type_hints(cls)[f.name]


def _build(cls, values: dict):
    """The config as a user gets it: env sections through from_dict (as gym.make), MetricConfig directly."""
    section = SECTIONS[cls]
    if cls is MetricConfig:
        return MetricConfig(**values)
    return from_dict(EnvConfig, {section: values} if section else values)


def _path(cls, name: str) -> str:
    return f"{SECTIONS[cls]}.{name}" if SECTIONS[cls] else name


# ------------------------------------------------------------------------------------------------ valid values
def _int_bounds(r: Rule) -> tuple[int, int]:
    lo = r.ge if r.ge is not None else (r.gt + 1 if r.gt is not None else -10**6)
    hi = r.le if r.le is not None else (r.lt - 1 if r.lt is not None else 10**6)
    return int(math.ceil(lo)), int(math.floor(hi))


def valid_scalar(tp, r: Rule, name: str, default):
    if r.choices is not None:
        return st.sampled_from(r.choices)
    if tp is bool:
        return st.booleans()
    if tp is str:  # a name looked up elsewhere (a registry): the registered names, else the default
        return st.sampled_from(REGISTERED[name]()) if name in REGISTERED else st.just(default)
    if tp is int:
        lo, hi = _int_bounds(r)
        return st.integers((lo - 1) // 2, (hi - 1) // 2).map(lambda k: 2 * k + 1) if r.odd else st.integers(lo, hi)
    assert tp is float, tp
    lo = r.ge if r.ge is not None else r.gt
    hi = r.le if r.le is not None else r.lt
    floats = st.floats(lo, hi, exclude_min=r.gt is not None, exclude_max=r.lt is not None, allow_nan=False)
    # ints are accepted for floats: the integers inside the range, where there are any
    ilo = math.ceil(lo) if r.gt is None else math.floor(lo) + 1
    ihi = math.floor(hi) if r.lt is None else math.ceil(hi) - 1
    return st.one_of(floats, st.integers(ilo, ihi)) if ilo <= ihi else floats


def valid_value(tp, r: Rule, name: str, default):
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if type(None) in args:
        inner = next(a for a in args if a is not type(None))
        return st.one_of(st.none(), valid_value(inner, r, name, default))
    if origin is tuple:
        inner = dataclasses.replace(r, length=None, ordered=False)
        if len(args) == 2 and args[1] is Ellipsis:
            # variable length: the declared length, else the default's (the 16-profile rule of the candidates)
            n = r.length if r.length is not None else len(default)
            elems = [valid_value(args[0], inner, name, default[0] if default else None)] * n
        else:
            elems = [valid_value(t, inner, name, None) for t in args]
        tup = st.tuples(*elems)
        return tup.map(lambda t: tuple(sorted(t))) if r.ordered else tup
    return valid_scalar(tp, r, name, default)


def _repair(cls, values: dict) -> dict:
    """The cross-field rules each class checks after its per-field ranges."""
    v = dict(values)
    if cls is CameraConfig:
        v["fog_start"] = min(v["fog_start"], v["max_distance"])
        if np.linalg.norm(v["light_dir"]) < 1e-6:
            v["light_dir"] = CameraConfig().light_dir
    if cls is MetricConfig:
        for order, window in (("sg_accel_order", "sg_accel_window"), ("sg_deriv_order", "sg_deriv_window"),
                              ("sg_second_deriv_order", "sg_deriv_window")):
            v[order] = min(v[order], v[window] - 1)
        longest = max(int(round(h / v["dt"])) for h in v["ttc_horizons"])
        v["ttc_num_states"] = min(v["ttc_num_states"], 41 - longest)
        if sum(v[k] for k in ("weight_ep", "weight_ttc", "weight_lk", "weight_hc", "weight_ec")) <= 0:
            v["weight_ep"] = 1.0
    return v


def _default(f: dataclasses.Field):
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def _valid(cls, f: dataclasses.Field):
    return valid_value(_hint(cls, f), rule_of(f), f.name, _default(f))


def _check_built(cls, values: dict) -> None:
    cfg = _build(cls, values)
    got = cfg if cls is MetricConfig else (getattr(cfg, SECTIONS[cls]) if SECTIONS[cls] else cfg)
    for name, value in values.items():
        assert getattr(got, name) == value  # stored as given (lists as tuples)
    hash(got)


@pytest.mark.parametrize("cls", list(SECTIONS), ids=lambda c: c.__name__)
@WHOLE
@given(data=st.data())
def test_valid_whole_configs_never_raise(cls, data):
    fields = [f for c, f in FIELDS if c is cls]
    values = data.draw(st.fixed_dictionaries({f.name: _valid(cls, f) for f in fields}))
    _check_built(cls, _repair(cls, values))


@SETTINGS
@given(data=st.data())
def test_one_valid_field_never_raises(data):
    cls, f = data.draw(st.sampled_from(FIELDS), label="field")
    value = data.draw(_valid(cls, f), label="value")
    values = _repair(cls, {**{g.name: _default(g) for c, g in FIELDS if c is cls}, f.name: value})
    _check_built(cls, values)


# ---------------------------------------------------------------------------------------------- invalid values
def _outside(tp, r: Rule):
    """Numbers just or far outside the range (empty when unbounded)."""
    out = []
    if tp is int:
        lo, hi = _int_bounds(r)
        out += [st.integers(-10**9, lo - 1), st.integers(hi + 1, 10**9)]
        if r.odd:
            out.append(st.integers(lo, hi).filter(lambda x: x % 2 == 0))
        if r.choices is not None:
            out.append(st.integers(-1000, 1000).filter(lambda x: x not in r.choices))
        return out
    if r.choices is not None:
        return [st.floats(-BIG, BIG).filter(lambda x: x not in r.choices)]
    for bound, below in ((r.ge, True), (r.gt, True), (r.le, False), (r.lt, False)):
        if bound is None:
            continue
        closed = (r.ge if below else r.le) is not None
        if below:
            out.append(st.floats(-BIG, bound, exclude_max=closed))
        else:
            out.append(st.floats(bound, BIG, exclude_min=closed))
    return out


def wrong_scalar(tp, r: Rule, name: str):
    if tp is bool:
        return st.sampled_from([0, 1, "no", "true", None, 1.0, np.float64(0.0), [True]])
    if tp is str:
        bad = st.one_of(st.integers(), st.none(), st.booleans(), st.just(["candidate"]))
        if r.choices is not None:
            return st.one_of(bad, st.text(max_size=12).filter(lambda s: s not in r.choices))
        if name in REGISTERED:
            return st.one_of(bad, st.text(max_size=12).filter(lambda s: s not in REGISTERED[name]()))
        return bad
    wrong_type = [st.booleans(), st.none(), st.sampled_from(["5", "1.0", "nan", b"1"]), st.just({"value": 1})]
    if tp is int:
        wrong_type.append(st.floats())  # also 2.0: ints only ints
    if tp is float:
        wrong_type.append(st.sampled_from([math.nan, math.inf, -math.inf, np.float32("nan")]))
    return st.one_of(*wrong_type, *_outside(tp, r))


def wrong_value(tp, r: Rule, name: str, default):
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if type(None) in args:  # None is valid: the wrong values of the inner type (other than None)
        inner = next(a for a in args if a is not type(None))
        return wrong_value(inner, r, name, default).filter(lambda x: x is not None)
    if origin is tuple:
        n = len(default)
        good = valid_value(tp, r, name, default)
        inner = dataclasses.replace(r, length=None, ordered=False)
        elem_t = args[0]
        # not a sequence; a wrong length (fixed or declared lengths only); one bad element in a good tuple
        cases = [st.sampled_from([1.0, "ab", None, True])]
        if not (len(args) == 2 and args[1] is Ellipsis) or r.length is not None:
            cases.append(st.lists(st.just(default[0]), max_size=n + 3).filter(lambda x: len(x) != n))
        cases.append(st.tuples(good, st.integers(0, n - 1), wrong_value(elem_t, inner, name, default[0]))
                     .map(lambda t: tuple(t[0][:t[1]]) + (t[2],) + tuple(t[0][t[1] + 1:])))
        if r.ordered:
            cases.append(good.filter(lambda t: t[0] != t[-1]).map(lambda t: tuple(sorted(t, reverse=True))))
        return st.one_of(*cases)
    return wrong_scalar(tp, r, name)


@SETTINGS
@given(data=st.data())
def test_wrong_values_raise_config_error_naming_the_field(data):
    cls, f = data.draw(st.sampled_from(FIELDS), label="field")
    bad = data.draw(wrong_value(_hint(cls, f), rule_of(f), f.name, _default(f)), label="value")
    path = _path(cls, f.name)
    with pytest.raises(ConfigError) as err:
        _build(cls, {f.name: bad})
    assert path in str(err.value), f"{path!r} not named in: {err.value}"
    assert err.value.field is None or err.value.field.startswith(path)


def test_every_number_has_a_declared_range():
    # "every field checked": bools and strs by type (names also by a choice or a registry), numbers by a range
    assert {SceneConfig, CandidateConfig, CameraConfig, TrackerConfig} <= set(SECTIONS)
    for cls, f in FIELDS:
        tp, r = _hint(cls, f), rule_of(f)
        while typing.get_origin(tp) is tuple:
            tp = typing.get_args(tp)[0]
        if tp in (int, float) and r.choices is None:
            assert (r.ge, r.gt) != (None, None) and (r.le, r.lt) != (None, None), \
                f"{cls.__name__}.{f.name} needs a lower and an upper bound"
