"""benchmarks.compare: paired differences with bootstrap intervals; refuses mixed metric versions."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks import compare


def _write(path, agent, version, values):
    rows = [{"agent": agent, "scenario": "highway", "seed": s, "metric_version": version, "EPDMS": v}
            for s, v in enumerate(values)]
    path.mkdir()
    (path / "episodes.json").write_text(json.dumps(rows))
    return path


def test_paired_difference_and_interval(tmp_path):
    a = _write(tmp_path / "a", "normal", "v1", [0.5, 0.6, 0.7, 0.8])
    b = _write(tmp_path / "b", "editwm", "v1", [0.6, 0.7, 0.8, 0.9])
    (s,) = compare.main([str(a), str(b), "--metrics", "EPDMS"])
    assert s["diff"] == pytest.approx(0.1) and s["pairs"] == 4
    assert s["ci_low"] == pytest.approx(0.1) and s["ci_high"] == pytest.approx(0.1)  # a constant difference


def test_two_directories_pick_an_agent_by_a_part_of_its_name(tmp_path):
    a = _write(tmp_path / "a", "editwm", "v1", [0.5, 0.6, 0.7, 0.8])
    rows = [{"agent": agent, "scenario": "highway", "seed": s, "metric_version": "v1", "EPDMS": v}
            for agent, off in (("agents.adapters.sb3:SB3Agent?model=/x/runs/rl/ppo", 0.1), ("expert", 0.2),
                               ("keep_lane", 0.0)) for s, v in enumerate(np.array([0.5, 0.6, 0.7, 0.8]) + off)]
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "episodes.json").write_text(json.dumps(rows))
    (s,) = compare.main([str(a), str(tmp_path / "b"), "--agent-b", "sb3", "--metrics", "EPDMS"])
    assert s["diff"] == pytest.approx(0.1)
    with pytest.raises(SystemExit, match="is part of several agents of B"):
        compare.main([str(a), str(tmp_path / "b"), "--agent-b", "e", "--metrics", "EPDMS"])
    with pytest.raises(SystemExit, match="names no agent of B; it has"):
        compare.main([str(a), str(tmp_path / "b"), "--agent-b", "oracle", "--metrics", "EPDMS"])


def test_interval_covers_the_mean():
    rng = np.random.default_rng(0)
    diff = rng.normal(0.05, 0.1, 200)
    lo, hi = compare.paired_bootstrap(diff)
    assert lo < diff.mean() < hi and hi - lo < 0.05


def test_refuses_different_metric_versions(tmp_path):
    a = _write(tmp_path / "a", "normal", "v1", [0.5])
    b = _write(tmp_path / "b", "editwm", "v2", [0.6])
    with pytest.raises(SystemExit, match="refusing to compare metric versions"):
        compare.main([str(a), str(b)])


def test_empty_results_are_an_error(tmp_path):
    (tmp_path / "e").mkdir()
    (tmp_path / "e" / "episodes.json").write_text("[]")
    with pytest.raises(SystemExit, match="no episodes"):
        compare.load_rows(tmp_path / "e")


# ------------------------------------------------------------------------------ one directory holding several agents
METRICS = ["EPDMS", *compare.COMPONENTS]


def _multi_agent_rows(seeds=6, failed_seed=None):
    """normal_only: random values; editwm = normal_only + 0.1 on every metric of every episode; nofuture: noisy;
    oracle: 1.0 everywhere. Two scenarios, the same seeds in each."""
    rng = np.random.default_rng(0)
    rows = []
    for scenario in ("highway", "merge"):
        for seed in range(100, 100 + seeds):
            base = {m: float(rng.uniform(0.0, 0.8)) for m in METRICS}
            for agent, values in (("normal_only", base), ("editwm", {m: v + 0.1 for m, v in base.items()}),
                                  ("nofuture", {m: float(np.clip(v + rng.normal(0, 0.1), 0, 1))
                                                for m, v in base.items()}),
                                  ("oracle", {m: 1.0 for m in METRICS})):
                rows.append({"agent": agent, "scenario": scenario, "seed": seed, "metric_version": "v1",
                             "failed": False, **values})
    if failed_seed is not None:
        rows.append({"agent": "nofuture", "scenario": "highway", "seed": failed_seed, "metric_version": "v1",
                     "failed": True, "error": "RuntimeError: boom"})
    return rows


def test_one_directory_paired_differences_plots_and_json(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    rows = _multi_agent_rows(failed_seed=999)
    (run / "episodes.json").write_text(json.dumps(rows))
    out = tmp_path / "cmp"
    result = compare.main([str(run), "--agents", "editwm,normal_only,nofuture", "--pairs",
                           "editwm-normal_only,editwm-nofuture", "--out", str(out), "--bootstrap", "2000"])
    # a known paired difference: editwm = normal_only + 0.1 on every metric and episode
    for s in result["pairs"]["editwm-normal_only"]:
        assert s["diff"] == pytest.approx(0.1) and s["ci_low"] <= 0.1 + 1e-9 and s["ci_high"] >= 0.1 - 1e-9
        assert s["pairs"] == (12 if s["scenario"] == compare.ALL else 6)
    # a noisy difference: the mean matches a recomputation from the rows and lies inside its interval
    idx = {(r["agent"], r["scenario"], r["seed"]): r for r in rows if not r["failed"]}
    for s in result["pairs"]["editwm-nofuture"]:
        keys = [k for k in idx if k[0] == "editwm" and s["scenario"] in (compare.ALL, k[1])]
        diff = [idx[k][s["metric"]] - idx[("nofuture", *k[1:])][s["metric"]] for k in keys]
        assert s["diff"] == pytest.approx(np.mean(diff)) and s["ci_low"] <= s["diff"] <= s["ci_high"]
        assert s["ci_high"] - s["ci_low"] > 1e-3  # not a constant difference
    # per-agent table: the failed episode is counted and left out; the mean matches the rows
    cell = next(e for e in result["agents"] if e["agent"] == "nofuture" and e["scenario"] == "highway")
    assert cell["episodes"] == 6 and cell["failed"] == 1
    assert cell["EPDMS"]["mean"] == pytest.approx(np.mean([idx[("nofuture", "highway", s)]["EPDMS"]
                                                           for s in range(100, 106)]))
    assert cell["EPDMS"]["ci_low"] <= cell["EPDMS"]["mean"] <= cell["EPDMS"]["ci_high"]
    # oracle present: the gap oracle - agent, paired
    gap = next(g for g in result["gaps"] if g["agent"] == "editwm" and g["scenario"] == compare.ALL)
    assert gap["reference"] == "oracle" and gap["pairs"] == 12
    assert gap["gap"] == pytest.approx(1.0 - np.mean([r["EPDMS"] for r in rows if r["agent"] == "editwm"]))
    # files
    for name in ("agents.png", "pair_editwm_vs_normal_only.png", "pair_editwm_vs_nofuture.png"):
        assert (out / name).stat().st_size > 5000, name
    saved = json.loads((out / "compare.json").read_text())
    assert saved["metric_version"] and saved["source"]["metric_version"] == "v1" and saved["git"] is not None
    assert saved["pairs"]["editwm-normal_only"][0]["diff"] == pytest.approx(0.1)
    assert {e["agent"] for e in saved["agents"]} == {"editwm", "normal_only", "nofuture"}


def test_one_directory_defaults_and_errors(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "episodes.json").write_text(json.dumps(_multi_agent_rows(seeds=3)))
    result = compare.main([str(run), "--metrics", "EPDMS", "--bootstrap", "200"])  # every agent, default pairs
    assert set(result["pairs"]) == {"editwm-normal_only", "editwm-nofuture"}
    assert {g["agent"] for g in result["gaps"]} == {"editwm", "normal_only", "nofuture"}
    with pytest.raises(SystemExit, match="no episodes in"):
        compare.main([str(run), "--agents", "editwm,ghost"])
    with pytest.raises(SystemExit, match="A-B"):
        compare.main([str(run), "--pairs", "editwm"])
    with pytest.raises(SystemExit, match="not among the compared agents"):
        compare.main([str(run), "--agents", "editwm,normal_only", "--pairs", "editwm-nofuture"])


def test_bootstrap_in_chunks_matches_the_moments():
    rng = np.random.default_rng(1)
    x = rng.normal(0.3, 1.0, 3000)  # 3000 x 10 000 resample indices: drawn in chunks
    lo, hi = compare.bootstrap_ci(x)
    half = 1.96 * x.std() / np.sqrt(len(x))
    assert lo == pytest.approx(x.mean() - half, abs=0.01) and hi == pytest.approx(x.mean() + half, abs=0.01)
    assert np.isnan(compare.bootstrap_ci(np.array([]))[0])


def test_bca_interval_for_small_cells_and_percentile_kept():
    from scipy.stats import bootstrap

    x = np.random.default_rng(3).normal(0.9, 0.05, 20)  # a 20-episode cell
    res = bootstrap((x,), np.mean, n_resamples=10_000, method="BCa", rng=np.random.default_rng(0))
    ci = res.confidence_interval
    assert compare.bootstrap_ci(x) == pytest.approx((ci.low, ci.high), abs=1e-12)  # auto -> BCa for small cells
    lo, hi = compare.bootstrap_ci(x, method="percentile")
    assert lo < x.mean() < hi and (lo, hi) != compare.bootstrap_ci(x)
    assert compare.bootstrap_ci(np.full(5, 0.2), method="bca") == (pytest.approx(0.2), pytest.approx(0.2))
    with pytest.raises(ValueError, match="'auto', 'bca' or 'percentile'"):
        compare.bootstrap_ci(x, method="normal")


# ------------------------------------------------------------------ refusals (issue 14, item 5): settings, rows, CLI
def _run_dir(path, agent, values, config=None, resolved=None, seeds=None):
    """A result directory: episodes.json rows (highway, seeds 0.. unless given, optional raw --config) and, with
    ``resolved``, a summary.json holding it as the resolved env config."""
    rows = [{"agent": agent, "scenario": "highway", "seed": s, "metric_version": "v1", "EPDMS": v, "config": config}
            for s, v in zip(seeds or range(len(values)), values)]
    path.mkdir()
    (path / "episodes.json").write_text(json.dumps(rows))
    if resolved is not None:
        (path / "summary.json").write_text(json.dumps({"config": {"resolved": {"highway": resolved}}}))
    return path


def test_refuses_runs_of_different_env_configs(tmp_path):
    a = _run_dir(tmp_path / "a", "normal", [0.5, 0.6], resolved={"scene": {"vehicles": 20}, "render_cameras": True})
    b = _run_dir(tmp_path / "b", "editwm", [0.6, 0.7], resolved={"scene": {"vehicles": 10}, "render_cameras": False})
    with pytest.raises(SystemExit, match=r"different env configs .*highway\.scene\.vehicles: 20 vs 10"):
        compare.main([str(a), str(b)])
    c = _run_dir(tmp_path / "c", "editwm", [0.6, 0.7], resolved={"scene": {"vehicles": 20}, "render_cameras": False})
    (s,) = compare.main([str(a), str(c), "--metrics", "EPDMS"])  # cameras change no score: not a difference
    assert s["pairs"] == 2
    d = _run_dir(tmp_path / "d", "normal", [0.5], config='{"scene": {"vehicles": 9}}')
    e = _run_dir(tmp_path / "e", "editwm", [0.6], config="{}")
    with pytest.raises(SystemExit, match="different env configs"):
        compare.main([str(d), str(e)])


def test_refuses_rows_of_several_configs_in_one_directory(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    rows = [{"agent": "editwm", "scenario": "highway", "seed": 1, "metric_version": "v1", "EPDMS": 0.5, "config": c}
            for c in ("{}", '{"scene": {"vehicles": 9}}')]
    rows[1]["agent"] = "normal_only"
    (run / "episodes.json").write_text(json.dumps(rows))
    with pytest.raises(SystemExit, match="2 different --config values"):
        compare.main([str(run)])


def test_refuses_different_seeds(tmp_path):
    a = _run_dir(tmp_path / "a", "normal", [0.5, 0.6], seeds=[10000, 10001])
    b = _run_dir(tmp_path / "b", "editwm", [0.6, 0.7], seeds=[10002, 10003])
    with pytest.raises(SystemExit, match=r"different episodes: 2 \(scenario, seed\) only in A"):
        compare.main([str(a), str(b)])


def test_duplicated_rows_are_dropped_or_refused(tmp_path, capsys):
    a = _write(tmp_path / "a", "normal", "v1", [0.5, 0.6])
    b = _write(tmp_path / "b", "editwm", "v1", [0.6, 0.8])
    rows = json.loads((b / "episodes.json").read_text())
    (b / "episodes.json").write_text(json.dumps(rows + rows))  # every episode twice: n 2 -> 4 before
    (s,) = compare.main([str(a), str(b), "--metrics", "EPDMS"])
    assert s["pairs"] == 2 and "dropped an exact duplicate row" in capsys.readouterr().err
    (b / "episodes.json").write_text(json.dumps(rows + [{**rows[0], "EPDMS": 0.1}]))
    with pytest.raises(SystemExit, match=r"episode \('highway', 'editwm', 0\) appears twice with different values"):
        compare.main([str(a), str(b)])


def test_unknown_metric_is_an_error(tmp_path):
    a = _write(tmp_path / "a", "normal", "v1", [0.5])
    b = _write(tmp_path / "b", "editwm", "v1", [0.6])
    with pytest.raises(SystemExit, match="unknown metric 'EPMDS' in --metrics.*available: EPDMS"):
        compare.main([str(a), str(b), "--metrics", "EPMDS"])
    run = tmp_path / "run"
    run.mkdir()
    (run / "episodes.json").write_text(json.dumps(_multi_agent_rows(seeds=2)))
    with pytest.raises(SystemExit, match="unknown metric 'nope'"):
        compare.main([str(run), "--metrics", "EPDMS,nope"])


@pytest.mark.parametrize("text, message", [
    ('[{"agent": "editwm", "scenario": "highway", "seed": 1, "metr', "not valid JSON"),  # truncated by a kill
    ('{"agent": "editwm"}', "expected a JSON list of episode rows"),
    ('[{"agent": "editwm", "seed": 1}]', "expected a JSON list of episode rows"),
])
def test_truncated_or_malformed_episodes_json_is_one_clear_line(tmp_path, text, message):
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "episodes.json").write_text(text)
    with pytest.raises(SystemExit, match=message):
        compare.main([str(tmp_path / "r")])


def test_out_that_is_a_file_fails_before_any_work(tmp_path):
    a = _write(tmp_path / "a", "normal", "v1", [0.5])
    (tmp_path / "f").write_text("a file")
    with pytest.raises(SystemExit, match="--out .* is a file; expected a directory"):
        compare.main([str(a), str(a), "--out", str(tmp_path / "f")])


def test_cluster_bootstrap_resamples_whole_groups():
    from benchmarks.stats import bootstrap_ci, cluster_bootstrap_ci

    rng = np.random.default_rng(3)
    x = rng.normal(size=300)
    # groups of one value: the percentile bootstrap of the mean under the same draws
    assert cluster_bootstrap_ci(x, np.arange(300), 2000, 5) == pytest.approx(
        bootstrap_ci(x, 2000, 5, method="percentile"), abs=1e-12)
    # 30 groups of 10 identical values: no more information than 30 values, so the interval is the 30 group
    # means' interval, about sqrt(10) wider than treating the 300 values as independent
    g = np.repeat(np.arange(30), 10)
    y = np.repeat(x[:30], 10)
    lo, hi = cluster_bootstrap_ci(y, g, 4000, 1)
    assert (lo, hi) == pytest.approx(bootstrap_ci(x[:30], 4000, 1, method="percentile"), abs=1e-12)
    naive = bootstrap_ci(y, 4000, 1, method="percentile")
    assert (hi - lo) > 2.5 * (naive[1] - naive[0])
    assert cluster_bootstrap_ci(np.full(8, 0.25), [0, 0, 1, 1, 2, 2, 3, 3]) == pytest.approx((0.25, 0.25))
    assert np.isnan(cluster_bootstrap_ci(np.array([]), [])[0])
    with pytest.raises(ValueError, match="one group label each"):
        cluster_bootstrap_ci(x, np.arange(3))
