"""The hand-written pieces kept instead of a library call, checked against that library.

* ``metrics.comfort.savgol_matrix`` against ``scipy.signal.savgol_filter(mode="interp")``: one (T, T) matrix per
  series length applies the filter to every plan at once (the README's "Dependencies" says why it is kept).
* ``metrics.geometry.boxes_overlap`` (separating axes, vectorised over plans x times x objects) against shapely's
  polygon ``intersects`` on 20,000 random pairs, touching counted as overlapping by both.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import savgol_filter

from editwm_env.metrics.comfort import savgol_matrix
from editwm_env.metrics.geometry import box_corners, boxes_overlap


@pytest.mark.parametrize("T,window,order,deriv", [(56, 15, 2, 1), (56, 7, 2, 0), (56, 15, 3, 2), (41, 7, 3, 1),
                                                  (16, 15, 2, 1)])
def test_savgol_matrix_equals_scipy(T, window, order, deriv):
    rng = np.random.default_rng(T + window + order + deriv)
    y = rng.normal(size=(5, T))
    ours = y @ savgol_matrix(T, window, order, deriv, 0.1).T
    ref = savgol_filter(y, window, order, deriv=deriv, delta=0.1, mode="interp", axis=-1)
    # float64 sums of ~T terms of size |y| / dt^deriv: a few hundred ulps at most
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-9 * 10.0 ** deriv)


def test_box_overlap_agrees_with_shapely():
    shapely = pytest.importorskip("shapely")
    rng = np.random.default_rng(0)
    n = 20_000
    a_xy, b_xy = np.zeros((n, 2)), rng.uniform(-4.5, 4.5, (n, 2))
    ha, hb = rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi, np.pi, n)
    la, wa, lb, wb = rng.uniform(1, 6, n), rng.uniform(0.5, 2.5, n), rng.uniform(1, 6, n), rng.uniform(0.5, 2.5, n)
    ours = boxes_overlap(b_xy - a_xy, ha, la / 2, wa / 2, hb, lb / 2, wb / 2)
    ref = np.array([
        shapely.Polygon(box_corners(a_xy[i], ha[i], la[i], wa[i])).intersects(
            shapely.Polygon(box_corners(b_xy[i], hb[i], lb[i], wb[i])))
        for i in range(n)])
    assert 0.2 < ref.mean() < 0.8  # both outcomes well represented
    np.testing.assert_array_equal(ours, ref)


def test_libraries_benchmark_smoke(capsys):
    from benchmarks import libraries

    rows = libraries.main(["--plans", "4", "--pairs", "20", "--repeats", "1"])
    assert set(rows) >= {"savgol"} and all(v["ours_s"] > 0 and v["library_s"] > 0 for v in rows.values())
    assert "library / ours" in capsys.readouterr().out
