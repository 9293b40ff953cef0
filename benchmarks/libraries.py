"""The hand-written pieces kept instead of a library call, timed side by side with that library in one run.

    python -m benchmarks.libraries                 # prints each pair and the speed ratio
    python -m benchmarks.libraries --pairs 2000 --repeats 3

* Savitzky-Golay: ``metrics.comfort.savgol_matrix`` applied to every plan as one matrix product vs
  ``scipy.signal.savgol_filter(mode="interp")`` on the same (plans, T) array (scipy filters along the last axis).
* Box overlap: ``metrics.geometry.boxes_overlap`` (vectorised separating axes) vs shapely polygons' ``intersects``
  pair by pair (shapely 2 has no broadcast intersects of rotated rectangles without building every polygon).
Agreement is checked by tests/test_against_libraries.py; here only the time. Times are medians of ``--repeats``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from scipy.signal import savgol_filter

from agents.cli import run_cli
from editwm_env.metrics.comfort import savgol_matrix
from editwm_env.metrics.geometry import box_corners, boxes_overlap
from editwm_env.provenance import cpu_info

__all__ = ["main"]


def _median_s(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--plans", type=int, default=97, help="rows filtered at once (96 candidates + expert)")
    p.add_argument("--pairs", type=int, default=20_000, help="box pairs for the overlap test")
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)
    if min(args.plans, args.pairs, args.repeats) < 1:
        p.error("--plans, --pairs and --repeats must be positive integers")
    rng = np.random.default_rng(0)
    y = rng.normal(size=(args.plans, 56))  # 1.5 s history + 4 s plan at 10 Hz
    m = savgol_matrix(56, 15, 2, 1, 0.1)
    sg_ours = _median_s(lambda: y @ m.T, args.repeats)
    sg_ref = _median_s(lambda: savgol_filter(y, 15, 2, deriv=1, delta=0.1, mode="interp", axis=-1), args.repeats)
    n = args.pairs
    b = rng.uniform(-4.5, 4.5, (n, 2))
    ha, hb = rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi, np.pi, n)
    la, wa, lb, wb = rng.uniform(1, 6, n), rng.uniform(0.5, 2.5, n), rng.uniform(1, 6, n), rng.uniform(0.5, 2.5, n)
    box_ours = _median_s(lambda: boxes_overlap(b, ha, la / 2, wa / 2, hb, lb / 2, wb / 2), args.repeats)
    rows = {"savgol": (sg_ours, sg_ref)}
    try:
        import shapely
    except ImportError:
        print("shapely is not installed (pip install shapely): box overlap not compared")
    else:
        za = np.zeros(2)

        def ref():
            return [shapely.Polygon(box_corners(za, ha[i], la[i], wa[i])).intersects(
                shapely.Polygon(box_corners(b[i], hb[i], lb[i], wb[i]))) for i in range(n)]

        rows["box_overlap"] = (box_ours, _median_s(ref, max(1, args.repeats // 2)))
    cpu = cpu_info()
    print(f"CPU {cpu['model']}; medians of {args.repeats} calls")
    print(f"{'what':12} {'ours [ms]':>10} {'library [ms]':>13} {'library / ours':>15}")
    for name, (ours, lib) in rows.items():
        print(f"{name:12} {1e3 * ours:10.3f} {1e3 * lib:13.3f} {lib / ours:14.1f}x")
    return {k: {"ours_s": o, "library_s": r} for k, (o, r) in rows.items()}


if __name__ == "__main__":
    run_cli(main)
