"""``score_plans`` agrees with the slow per-plan reference of ``tests/metrics_reference.py`` on random scenes."""

from __future__ import annotations

import numpy as np
import pytest
from metrics_reference import random_scene, reference_scores

from editwm_env.metrics import COMPONENTS, INDEX, score_plans
from editwm_env.core.roadmap import RoadMap

SEEDS = range(10)
_SEEN: list[np.ndarray] = []


def _all_rows(out, field):
    return np.concatenate([getattr(out, field), getattr(out, "expert_" + field)[None], getattr(out, "extra_" + field)])


@pytest.mark.parametrize("seed", SEEDS)
def test_score_plans_matches_the_reference(seed):
    scene = random_scene(seed)
    network = scene.pop("network")
    ref = reference_scores(network=network, **scene)
    out = score_plans(roadmap=RoadMap.from_network(network), **scene)
    states = np.concatenate([out.states, out.expert_states[None], out.extra_states])
    np.testing.assert_allclose(states, ref["states"], rtol=0, atol=1e-9)
    discrete = [INDEX[n] for n in COMPONENTS if n != "EP"]
    for field in ("raw", "filtered"):
        got = _all_rows(out, field)
        np.testing.assert_array_equal(got[:, discrete], ref[field][:, discrete], err_msg=f"{field} (seed {seed})")
        np.testing.assert_allclose(got[:, INDEX["EP"]], ref[field][:, INDEX["EP"]], rtol=0, atol=1e-9)
    epdms = np.concatenate([out.epdms, [out.expert_epdms], out.extra_epdms])
    np.testing.assert_allclose(epdms, ref["epdms"], rtol=0, atol=1e-9)
    epdms_raw = np.concatenate([out.epdms_raw, [out.expert_epdms_raw], out.extra_epdms_raw])
    np.testing.assert_allclose(epdms_raw, ref["epdms_raw"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.details.progress, ref["progress"], rtol=0, atol=1e-9)
    _SEEN.append(_all_rows(out, "raw"))


def test_reference_scenes_exercise_every_outcome():
    """The agreement above is only meaningful if the random scenes produce every value of every component."""
    rows = (
        np.concatenate(_SEEN)
        if len(_SEEN) == len(SEEDS)
        else np.concatenate(
            [
                _all_rows(score_plans(roadmap=RoadMap.from_network(s.pop("network")), **s), "raw")
                for s in (random_scene(seed) for seed in SEEDS)
            ]
        )
    )
    for name in COMPONENTS:
        values = set(np.unique(rows[:, INDEX[name]]).tolist())
        if name == "TL":
            assert values == {1.0}
        elif name == "EP":
            assert min(values) < 0.9 and 1.0 in values
        elif name in ("NC", "DDC"):
            assert values == {0.0, 0.5, 1.0}, (name, values)
        else:
            assert values == {0.0, 1.0}, (name, values)
