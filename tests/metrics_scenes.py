"""Scene builders the metrics tests share: roads, constant-velocity objects, forecasts, ego histories and plans.

Split from tests/metrics_reference.py (which re-exports them): hand-built inputs, independent of the code under test
except for the tracker used to turn a plan into the expert's states.
"""

from __future__ import annotations

import math

import numpy as np
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import RoadNetwork

from editwm_env.forecast import Forecast
from editwm_env.core.tracker import DENSE_STEPS, SIM_DT

def two_way_network(length: float = 800.0) -> RoadNetwork:
    """highway-env's ``two-way-v0`` road: ("a","b",0) at y = 0 (overtaking lane, on top of the oncoming lane),
    ("a","b",1) at y = 4, and ("b","a",0) from [length, 0] to [0, 0]; all 4 m wide."""
    net = RoadNetwork()
    w = StraightLane.DEFAULT_WIDTH
    net.add_lane("a", "b", StraightLane([0, 0], [length, 0], line_types=(LineType.CONTINUOUS_LINE, LineType.STRIPED)))
    net.add_lane("a", "b", StraightLane([0, w], [length, w], line_types=(LineType.NONE, LineType.CONTINUOUS_LINE)))
    net.add_lane("b", "a", StraightLane([length, 0], [0, 0], line_types=(LineType.NONE, LineType.NONE)))
    return net


def straight_network(lanes: int = 3, length: float = 1000.0) -> RoadNetwork:
    """highway-env's ``straight_road_network``: lanes ("0","1",i) at y = 4 i, 4 m wide."""
    return RoadNetwork.straight_road_network(lanes=lanes, length=length)


def constant_velocity(xy0, heading, speed, n: int = DENSE_STEPS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Objects moving straight at constant speed: (M,2), (M,), (M,) -> xy (41, M, 2), heading (41, M), speed (41, M)."""
    xy0, heading, speed = (np.atleast_1d(np.asarray(a, dtype=np.float64)) for a in (xy0, heading, speed))
    xy0 = xy0.reshape(-1, 2)
    t = np.arange(n) * SIM_DT
    d = np.stack([np.cos(heading), np.sin(heading)], -1) * speed[:, None]  # (M, 2)
    xy = xy0[None] + t[:, None, None] * d[None]
    return xy, np.broadcast_to(heading, (n, heading.size)).copy(), np.broadcast_to(speed, (n, speed.size)).copy()


def straight_states(
    x0: float,
    y0: float,
    speed: float,
    accel: float = 0.0,
    n: int = DENSE_STEPS,
    dt: float = SIM_DT,
    heading: float = 0.0,
) -> np.ndarray:
    """(n, 4) states along heading with constant acceleration, never reversing."""
    t = np.arange(n) * dt
    v = np.maximum(speed + accel * t, 0.0)
    ds = np.concatenate([[0.0], np.cumsum((v[1:] + v[:-1]) / 2 * dt)])
    c, s = math.cos(heading), math.sin(heading)
    return np.stack([x0 + c * ds, y0 + s * ds, np.full(n, heading), v], -1)


def make_forecast(objects: list[dict], expert_states: np.ndarray) -> Forecast:
    """``objects``: dicts with xy (41, 2), heading (41,), speed (41,), length, width, kind."""
    T = DENSE_STEPS
    if not objects:
        z = np.zeros((T, 0))
        return Forecast(np.zeros((T, 0, 2)), z, z, np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64), expert_states)
    return Forecast(
        xy=np.stack([o["xy"] for o in objects], axis=1),
        heading=np.stack([o["heading"] for o in objects], axis=1),
        speed=np.stack([o["speed"] for o in objects], axis=1),
        length=np.array([o.get("length", 5.0) for o in objects], dtype=np.float64),
        width=np.array([o.get("width", 2.0) for o in objects], dtype=np.float64),
        kind=np.array([o.get("kind", 0) for o in objects], dtype=np.int64),
        expert_states=np.asarray(expert_states, dtype=np.float64),
    )


def vehicle(
    x: float, y: float, speed: float, heading: float = 0.0, kind: int = 0, length: float = 5.0, width: float = 2.0
) -> dict:
    """A constant-velocity object for :func:`make_forecast`."""
    xy, h, v = constant_velocity([x, y], heading, speed)
    return dict(xy=xy[:, 0], heading=h[:, 0], speed=v[:, 0], length=length, width=width, kind=kind)


def history_for(state: np.ndarray, n: int = 16, accel: float = 0.0) -> np.ndarray:
    """(n, 4) straight history ending at ``state`` (constant acceleration ``accel`` before it)."""
    x, y, h, v = state
    k = np.arange(n)[::-1] * SIM_DT  # time before now
    vk = v - accel * k
    ds = v * k - 0.5 * accel * k**2
    out = np.stack([x - math.cos(h) * ds, y - math.sin(h) * ds, np.full(n, h), np.maximum(vk, 0.0)], -1)
    out[-1] = state
    return out


def lateral_plan(v0: float, lateral: float = 0.0, accel: float = 0.0, duration: float = 3.0) -> np.ndarray:
    """(8, 3) ego-frame plan (x forward, y left): constant acceleration (never reversing) and a cosine-shaped
    lateral move of ``lateral`` metres (left positive) completed after ``duration`` seconds."""
    t = np.arange(1, 9) * 0.5
    v = np.maximum(v0 + accel * t, 0.0)
    t_move = np.minimum(t, v0 / -accel) if accel < 0 else t  # braking stops, never reverses
    x = v0 * t_move + 0.5 * accel * t_move**2
    y = lateral * 0.5 * (1 - np.cos(np.pi * np.minimum(t / duration, 1.0)))
    dy = lateral * 0.5 * np.pi / duration * np.sin(np.pi * np.minimum(t / duration, 1.0)) * (t < duration)
    h = np.arctan2(dy, np.maximum(v, 1e-3))
    return np.stack([x, y, h], -1)
