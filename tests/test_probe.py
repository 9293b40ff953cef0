"""agents.train.probe: the traffic facts on a hand-built scene, the ridge probe on synthetic data, the command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from agents.data.facts import traffic_facts
from agents.train import probe
from editwm_env.core.scene import Boxes


def _scene(rows):
    """Boxes from (x fwd, y left, heading CCW, speed, length, kind) in the frame of an ego at the origin heading 0.
    highway-env's world frame has y to the right of the ego's heading (and clockwise headings), so y and heading
    flip sign."""
    a = np.array(rows, dtype=np.float64)
    return Boxes(xy=np.stack([a[:, 0], -a[:, 1]], -1), heading=-a[:, 2], length=a[:, 4], width=np.full(len(a), 2.0),
                 speed=a[:, 3], kind=a[:, 5].astype(np.int64))


EGO = np.array([0.0, 0.0, 0.0, 20.0])  # world x, y, heading, speed


def test_facts_of_a_hand_built_scene():
    boxes = _scene([
        (30.0, 0.0, 0.0, 15.0, 5.0, 0),    # A: ahead in the ego lane, 5 m/s slower
        (-20.0, 4.0, 0.0, 25.0, 5.0, 0),   # B: behind in the left lane, 5 m/s faster
        (2.0, -4.0, 0.0, 20.0, 5.0, 0),    # C: beside on the right, same speed
        (10.0, 0.0, 0.0, 0.0, 2.0, 1),     # an obstacle: not a vehicle, ignored
        (100.0, 0.0, 0.0, 10.0, 5.0, 0),   # beyond 60 m: absent
    ])
    f = traffic_facts(EGO, 5.0, boxes, max_range=60.0)
    assert f["ahead_gap"] == pytest.approx(30.0 - 5.0)  # bumper to bumper: 30 - 2.5 - 2.5
    assert f["ahead_closing"] == pytest.approx(5.0)
    assert f["front_present"] == 1.0
    assert f["front_distance"] == pytest.approx(30.0)
    assert f["front_closing"] == pytest.approx(5.0)
    assert (f["occupied_ego"], f["occupied_left"], f["occupied_right"]) == (1.0, 0.0, 1.0)
    # B: bearing 168.7 deg, inside the rear view's +-45 deg; closing = -(p . v_rel) / |p| with v_rel = (5, 0)
    assert f["rear_present"] == 1.0
    assert f["rear_distance"] == pytest.approx(math.hypot(20.0, 4.0))
    assert f["rear_closing"] == pytest.approx(100.0 / math.hypot(20.0, 4.0))
    assert math.isnan(f["behind_gap"]) and math.isnan(f["behind_closing"])  # B is not in the ego lane
    # C: bearing -63.4 deg, 26.6 deg off the right view's axis; it keeps its distance
    assert f["right_present"] == 1.0
    assert f["right_distance"] == pytest.approx(math.hypot(2.0, 4.0))
    assert f["right_closing"] == pytest.approx(0.0, abs=1e-12)
    assert f["left_present"] == 0.0 and math.isnan(f["left_distance"])
    assert set(f) == set(probe.FACTS)


def test_a_follower_closing_in_and_an_empty_road():
    f = traffic_facts(EGO, 5.0, _scene([(-12.0, 0.5, 0.0, 26.0, 5.0, 0)]))
    assert f["behind_gap"] == pytest.approx(7.0) and f["behind_closing"] == pytest.approx(6.0)
    assert math.isnan(f["ahead_gap"]) and f["occupied_ego"] == 0.0
    empty = traffic_facts(EGO, 5.0, Boxes.empty())
    assert all(math.isnan(empty[k]) for k, (_, kind) in probe.FACTS.items() if kind == "value")
    assert all(empty[k] == 0.0 for k, (_, kind) in probe.FACTS.items() if kind == "binary")


def test_a_view_counts_what_its_field_of_view_holds():
    boxes = _scene([(17.3205, 10.0, 0.0, 20.0, 5.0, 0)])  # 20 m away at a bearing of 30 deg (left of ahead)
    wide = traffic_facts(EGO, 5.0, boxes)  # the default rig: 90 deg everywhere (front: +-45 deg)
    assert wide["front_present"] == 1.0 and wide["front_distance"] == pytest.approx(20.0, abs=0.01)
    narrow = traffic_facts(EGO, 5.0, boxes, fov_deg=(40.0, 90.0, 90.0, 90.0))  # front +-20 deg
    assert narrow["front_present"] == 0.0 and math.isnan(narrow["front_distance"])
    assert narrow["left_present"] == 0.0  # the left view starts at 45 deg: a blind wedge, reported as such


def test_ridge_path_equals_the_closed_form():
    rng = np.random.default_rng(0)
    for n, d in ((40, 7), (9, 30)):  # more rows than features (primal form) and fewer (kernel form)
        X, y, Xt = rng.normal(size=(n, d)), rng.normal(size=n), rng.normal(size=(5, d))
        Xs, Xts = X - X.mean(0), Xt - X.mean(0)
        got = probe._ridge_path(Xs, y, Xts, np.array([0.1, 10.0]))
        for row, alpha in zip(got, (0.1, 10.0)):
            w = np.linalg.solve(Xs.T @ Xs + alpha * np.eye(d), Xs.T @ (y - y.mean()))
            np.testing.assert_allclose(row, y.mean() + Xts @ w, rtol=1e-9, atol=1e-10)


def test_the_probe_finds_a_linear_fact_and_not_noise():
    rng = np.random.default_rng(1)
    n, d = 600, 50
    X = rng.normal(size=(n, d))
    groups = np.repeat(np.arange(12), n // 12)
    fit = groups % 2 == 0
    w = rng.normal(size=d)
    linear = X @ w + 0.1 * rng.normal(size=n)
    assert probe.ridge_probe(X, linear, groups, fit)["score"] > 0.95
    noise = probe.ridge_probe(X, rng.normal(size=n), groups, fit)
    assert noise["score"] < 0.05
    binary = probe.ridge_probe(X, (X @ w > 0).astype(float), groups, fit, kind="binary")
    assert binary["score"] > 0.85 and 0.3 < binary["base_rate"] < 0.7
    missing = linear.copy()
    missing[::2] = np.nan  # frames where the fact does not exist are left out
    assert probe.ridge_probe(X, missing, groups, fit)["n_fit"] == int((fit & np.isfinite(missing)).sum())


def test_pixel_features_average_areas():
    frames = np.zeros((1, 4, 8, 8, 3), np.uint8)
    frames[0, 2, :4, :4] = 255  # view 2: the top-left quarter white
    px = probe.pixel_features(frames, factor=4).reshape(1, 4, 2, 2, 3)
    assert px[0, 2, 0, 0].tolist() == [1.0, 1.0, 1.0] and px[0, 2].sum() == 3.0 and px[0, [0, 1, 3]].sum() == 0.0


@pytest.mark.parametrize("argv, message", [(["--episodes", "1"], "--episodes must be at least 2"),
                                           (["--scenarios", "highwya"], "highwya"),
                                           (["--range", "nan"], "--range"),
                                           (["--seed-start", "0"], "never the encoder's fit"),
                                           (["--seed-start", "9995"], "nor the benchmark's")])
def test_bad_arguments_fail_before_driving(argv, message, tmp_path):
    with pytest.raises((ValueError, SystemExit)) as e:
        probe.main(argv + ["--out", str(tmp_path), "--no-progress"])
    assert message in str(e.value)
    assert not (tmp_path / "probe.json").exists()


def test_command_on_the_shipped_encoder_and_its_cache(tmp_path, capsys):
    argv = ["--scenarios", "highway", "--episodes", "2", "--duration", "4", "--out", str(tmp_path), "--frames", str(tmp_path / "f.npz"),
            "--no-progress", "--threads", "1"]
    first = probe.main(argv)
    # 4 s episodes decide at 0, 0.5, ..., 3.5 s: 8 frames each
    assert first["frames"] == 16 and set(first["facts"]) == set(probe.FACTS)
    assert json.loads((tmp_path / "probe.json").read_text())["frames"] == 16
    assert (tmp_path / "probe.png").stat().st_size > 0
    capsys.readouterr()
    again = probe.main(argv)
    assert "reusing the frames and facts" in capsys.readouterr().out
    assert json.dumps(again["facts"], sort_keys=True) == json.dumps(first["facts"], sort_keys=True)  # NaN-safe


def test_patch_readout_probes_the_front_facts_from_the_backbone(tmp_path, capsys):
    """--patches adds, for the front view's facts only, a probe from the backbone's patch tokens before the slot
    pooling (flattened), and prints them beside the slot tokens' scores."""
    argv = ["--scenarios", "highway", "--episodes", "2", "--duration", "4", "--out", str(tmp_path), "--no-progress",
            "--threads", "1", "--patches"]
    report = probe.main(argv)
    front = {f for f, (view, _) in probe.FACTS.items() if view == "front"}
    assert {f for f, r in report["facts"].items() if "patches" in r} == front
    assert all(set(report["facts"][f]["patches"]) >= {"score", "n_fit", "n_eval"} for f in front)
    assert "before the slot pooling" in capsys.readouterr().out
