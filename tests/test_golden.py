"""The golden self-test passes on the shipped scenes and fails loudly when a score moves."""

from __future__ import annotations

import numpy as np

from editwm_env.metrics import golden


def test_shipped_golden_scenes_score_as_stored():
    assert golden.check(verbose=False) == []


def test_a_moved_score_is_caught(tmp_path):
    data = dict(np.load(golden.GOLDEN_PATH, allow_pickle=False))
    # pretend a dependency changed the scores: perturb one stored expected value
    data["0/expected.epdms"] = data["0/expected.epdms"].copy()
    data["0/expected.epdms"][5] += 1e-6
    path = tmp_path / "golden.npz"
    np.savez(path, **data)
    problems = golden.check(path, verbose=False)
    assert len(problems) == 1 and "epdms" in problems[0]


def test_scenes_cover_failing_components():
    scenes, meta = golden.load_scenes()
    raw = np.concatenate([s["expected"]["raw"] for s in scenes])
    # the stored scenes exercise both outcomes of the components that can fail in these scenes
    for j, name in enumerate(("NC", "DAC", "TTC", "LK", "HC", "EC")):
        col = raw[:, [0, 1, 5, 6, 7, 8][j]]
        assert (col < 1).any() and (col == 1).any(), name
    assert meta["count"] == len(scenes) >= 6
