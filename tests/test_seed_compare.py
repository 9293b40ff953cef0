"""benchmarks.seed_compare and its statistics: variance components of a crossed (training seed x episode) design,
the episodes a target half-width needs, the hierarchical interval over training seeds."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from benchmarks import seed_compare
from benchmarks.stats import episodes_for_half_width, variance_components

Z95 = 1.959963984540054  # the two-sided 95 % normal quantile (a table value, not computed by the code under test)


def test_variance_components_known_answers():
    a, b = np.array([0.0, 0.2, -0.2]), np.array([0.1, -0.1, 0.3, -0.3])
    c = variance_components(0.5 + a[:, None] + b[None])  # no residual: each effect's sample variance exactly
    assert c["seed"] == pytest.approx(0.04) and c["episode"] == pytest.approx(np.var(b, ddof=1))
    assert c["residual"] == pytest.approx(0.0, abs=1e-15)
    # a large simulated design recovers the spread of the effects it was drawn with (their sample variances: the
    # estimator's error, not the draw's, is what is checked) and the residual's
    rng = np.random.default_rng(0)
    seed_fx, ep_fx = rng.normal(0, 0.05, (40, 1)), rng.normal(0, 0.2, (1, 400))
    c = variance_components(seed_fx + ep_fx + rng.normal(0, 0.1, (40, 400)))
    assert math.sqrt(c["seed"]) == pytest.approx(seed_fx.std(ddof=1), rel=0.05)
    assert math.sqrt(c["episode"]) == pytest.approx(ep_fx.std(ddof=1), rel=0.02)
    assert math.sqrt(c["residual"]) == pytest.approx(0.1, rel=0.02)
    one = variance_components(np.array([[0.1, 0.3, 0.5]]))  # one seed: its variance is unknown
    assert math.isnan(one["seed"]) and one["episode"] == pytest.approx(0.04)
    with pytest.raises(ValueError, match="finite"):
        variance_components(np.array([[0.1, np.nan]]))


def test_episodes_for_a_half_width_known_answers():
    # one seed, episode variance 1: n = z^2 / h^2 = 384.1 -> 385 for h = 0.1
    assert episodes_for_half_width({"seed": float("nan"), "episode": 1.0, "residual": 0.0}, 1, 0.1) == 385
    # three seeds: z^2 (3e-5 / 3 + (0.01 + 0.003 / 3) / P) <= 0.01^2 -> P = 0.011 / (1e-4 / z^2 - 1e-5) = 686.2
    comps = {"seed": 3e-5, "episode": 0.01, "residual": 0.003}
    assert episodes_for_half_width(comps, 3, 0.01) == math.ceil(0.011 / (1e-4 / Z95 ** 2 - 1e-5)) == 687
    # the seeds alone exceed the target: more seeds, not more episodes
    assert episodes_for_half_width({"seed": 0.01, "episode": 0.01, "residual": 0.0}, 3, 0.01) == math.inf
    with pytest.raises(ValueError):
        episodes_for_half_width(comps, 0, 0.01)


def _run(path, seed_shift: float, rng, episodes: int = 30):
    """One training seed's closed-loop rows: editwm = normal_only + 0.02 + this seed's shift + episode noise."""
    rows = []
    for scenario in ("highway", "merge"):
        for s in range(episodes):
            base = 0.8 + 0.05 * np.sin(s)
            for agent, v in (("normal_only", base), ("editwm", base + 0.02 + seed_shift + rng.normal(0, 0.01))):
                rows.append({"agent": agent, "scenario": scenario, "seed": 10000 + s, "metric_version": "v",
                             "EPDMS": float(v)})
    path.mkdir()
    (path / "episodes.json").write_text(json.dumps(rows))
    return str(path)


def test_seed_compare_widens_the_interval_by_the_seed_variance(tmp_path, capsys):
    rng = np.random.default_rng(1)
    dirs = [_run(tmp_path / f"s{i}", shift, rng) for i, shift in enumerate((-0.01, 0.0, 0.015))]
    result = seed_compare.main([*dirs, "--pairs", "editwm-normal_only", "--bootstrap", "2000",
                                "--out", str(tmp_path / "out")])
    s = result["editwm-normal_only"][-1]
    assert s["scenario"] == "all" and s["seeds"] == 3 and s["episodes"] == 60
    assert s["diff"] == pytest.approx(0.02 + 0.005 / 3, abs=0.004)
    (hl, hh), (el, eh) = s["ci_hierarchical"], s["ci_episodes"]
    assert hh - hl > 2 * (eh - el)  # the seeds' spread dominates the episodes'
    assert s["episodes_needed"] == math.inf  # three seeds this far apart cannot give +-0.01
    assert "more seeds" in capsys.readouterr().out
    assert json.loads((tmp_path / "out" / "seed_compare.json").read_text())["pairs"]["editwm-normal_only"]
    assert (tmp_path / "out" / "seed_compare.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    single = seed_compare.main([dirs[0], "--pairs", "editwm-normal_only", "--half-width", "0.005"])
    need = single["editwm-normal_only"][-1]["episodes_needed"]
    assert math.isfinite(need) and need > 0 and "a lower bound" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="given twice"):
        seed_compare.main([dirs[0], dirs[0], "--pairs", "editwm-normal_only"])
    with pytest.raises(SystemExit, match="no episodes of 'nofuture'|unknown agent|nofuture"):
        seed_compare.main([*dirs, "--pairs", "editwm-nofuture"])
