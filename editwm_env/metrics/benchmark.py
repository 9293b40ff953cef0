"""Timing of :func:`score_plans` on a synthetic highway scene: ``python -m editwm_env.metrics.benchmark``.

The scene: a straight 4-lane highway (highway-env's ``straight_road_network``), the ego at 25 m/s, ~20 vehicles
ahead and behind on constant-velocity futures, 96 lattice candidates (lateral targets over the lanes x
acceleration profiles) plus the expert (keep lane, constant speed), with a previous plan for EC.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from highway_env.road.road import RoadNetwork

from editwm_env.forecast.base import Forecast
from editwm_env.metrics.score import score_plans
from editwm_env.core.roadmap import RoadMap
from editwm_env.core.tracker import DENSE_STEPS, SIM_DT

__all__ = ["synthetic_scene", "main"]


def synthetic_scene(num_vehicles: int = 20, num_candidates: int = 96, seed: int = 0) -> dict:
    """Arguments of :func:`score_plans` for a busy straight highway (see the module docstring)."""
    rng = np.random.default_rng(seed)
    net = RoadNetwork.straight_road_network(lanes=4, length=2000.0)
    roadmap = RoadMap.from_network(net)
    v0 = 25.0
    ego = np.array([500.0, 4.0, 0.0, v0])
    t = np.arange(DENSE_STEPS) * SIM_DT  # (41,)
    # traffic: lanes 0..3 at y = 0, 4, 8, 12, spread 120 m behind to 200 m ahead
    lane = rng.integers(0, 4, num_vehicles)
    x0 = ego[0] + rng.uniform(-120, 200, num_vehicles)
    speed = rng.uniform(18, 30, num_vehicles)
    xy = np.stack([x0[None] + speed[None] * t[:, None], np.broadcast_to(4.0 * lane, (DENSE_STEPS, num_vehicles))], -1)
    expert = np.stack([ego[0] + v0 * t, np.full_like(t, ego[1]), np.zeros_like(t), np.full_like(t, v0)], -1)
    forecast = Forecast(
        xy=xy,
        heading=np.zeros((DENSE_STEPS, num_vehicles)),
        speed=np.broadcast_to(speed, (DENSE_STEPS, num_vehicles)).copy(),
        length=np.full(num_vehicles, 5.0),
        width=np.full(num_vehicles, 2.0),
        kind=np.zeros(num_vehicles, dtype=np.int64),
        expert_states=expert,
    )
    # candidates: 8 lateral targets x 12 acceleration profiles, ego frame (y left)
    tp = np.arange(1, 9) * 0.5  # (8,)
    lat = np.linspace(-8.0, 6.0, 8)
    acc = np.linspace(-6.0, 2.0, num_candidates // 8 + 1)[: num_candidates // 8]
    L, A = np.meshgrid(lat, acc, indexing="ij")
    L, A = L.reshape(-1)[:num_candidates], A.reshape(-1)[:num_candidates]
    xs = np.maximum(v0 * tp[None] + 0.5 * A[:, None] * tp[None] ** 2, 0.0)
    xs = np.maximum.accumulate(xs, axis=1)
    blend = 0.5 * (1 - np.cos(np.pi * np.minimum(tp / 3.0, 1.0)))  # lane change over 3 s
    ys = L[:, None] * blend[None]
    hs = np.arctan2(np.gradient(ys, axis=1), np.maximum(np.gradient(xs, axis=1), 1e-3))
    plans = np.stack([xs, ys, hs], -1)
    history = np.stack(
        [ego[0] + v0 * (np.arange(16) - 15) * SIM_DT, np.full(16, ego[1]), np.zeros(16), np.full(16, v0)], -1
    )
    prev = expert.copy()
    prev[:, 0] -= v0 * 0.5
    return dict(plans_ego=plans, ego_state=ego, history=history, forecast=forecast, roadmap=roadmap, prev_states=prev)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--vehicles", type=int, default=20)
    p.add_argument("--candidates", type=int, default=96)
    p.add_argument("--repeats", type=int, default=200)
    args = p.parse_args(argv)
    scene = synthetic_scene(args.vehicles, args.candidates)
    for _ in range(5):
        s = score_plans(**scene)
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        score_plans(**scene)
        times.append(time.perf_counter() - t0)
    ms = np.array(times) * 1e3
    print(
        f"score_plans: {args.candidates} candidates + expert, {args.vehicles} vehicles: "
        f"median {np.median(ms):.2f} ms, p10 {np.percentile(ms, 10):.2f} ms, p90 {np.percentile(ms, 90):.2f} ms"
    )
    print(
        "mean components:",
        dict(zip(("NC", "DAC", "DDC", "TL", "EP", "TTC", "LK", "HC", "EC"), s.filtered.mean(0).round(3))),
    )


if __name__ == "__main__":
    main()
