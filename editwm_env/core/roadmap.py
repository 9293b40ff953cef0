"""Vectorised lane geometry over highway-env's road network.

highway-env's lanes answer one point at a time. Cameras, candidates and metrics ask about thousands of points at
once, so :class:`RoadMap` re-expresses every lane of a :class:`highway_env.road.road.RoadNetwork` as arrays and
answers batched queries with the *same closed-form formulas* highway-env uses (``StraightLane``, ``SineLane``,
``CircularLane``). All positions are in highway-env's world frame (see :mod:`editwm_env.core.frames`).

Lane-local coordinates: ``s`` longitudinal along the centreline [m], ``r`` lateral [m], positive towards
highway-env's ``direction_lateral`` (the driver's right on a straight lane). ``line_types[0]`` is the line at
``r = -width/2``, ``line_types[1]`` the one at ``r = +width/2``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from editwm_env.core.frames import wrap_angle

if TYPE_CHECKING:  # highway-env is imported where lanes are read, so scoring given arrays never loads it
    from highway_env.road.lane import AbstractLane
    from highway_env.road.road import LaneIndex, RoadNetwork

__all__ = ["LaneGeometry", "RoadMap", "LineType", "in_rectangles"]

_STRAIGHT, _SINE, _CIRCULAR = 0, 1, 2


def __getattr__(name: str):  # LineType, re-exported from highway-env on first use
    if name == "LineType":
        from highway_env.road.lane import LineType

        return LineType
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class LaneGeometry:
    """One lane as plain numbers. Methods broadcast over any leading shape."""

    index: LaneIndex
    kind: int  # 0 straight, 1 sine, 2 circular
    length: float  # [m]
    width: float  # [m]
    line_types: tuple[int, int]
    forbidden: bool
    speed_limit: float  # [m/s]
    # straight / sine
    start: np.ndarray  # (2,) [m]
    direction: np.ndarray  # (2,) unit
    direction_lateral: np.ndarray  # (2,) unit
    heading: float  # [rad]
    amplitude: float = 0.0  # [m] (sine)
    pulsation: float = 0.0  # [rad/m] (sine)
    phase: float = 0.0  # [rad] (sine)
    # circular
    center: np.ndarray | None = None
    radius: float = 0.0
    start_phase: float = 0.0
    cw: float = 1.0  # +1 clockwise (highway-env's default), -1 counter-clockwise

    @staticmethod
    def from_lane(index: LaneIndex, lane: AbstractLane) -> "LaneGeometry":
        from highway_env.road.lane import CircularLane, SineLane, StraightLane

        common = dict(
            index=tuple(index),
            length=float(lane.length),
            width=float(lane.width_at(0.0)),
            line_types=(int(lane.line_types[0]), int(lane.line_types[1])),
            forbidden=bool(getattr(lane, "forbidden", False)),
            speed_limit=float(lane.speed_limit if lane.speed_limit is not None else 30.0),
        )
        if isinstance(lane, CircularLane):
            return LaneGeometry(
                kind=_CIRCULAR,
                start=np.zeros(2),
                direction=np.zeros(2),
                direction_lateral=np.zeros(2),
                heading=0.0,
                center=np.asarray(lane.center, dtype=np.float64),
                radius=float(lane.radius),
                start_phase=float(lane.start_phase),
                cw=float(lane.direction),
                **common,
            )
        if isinstance(lane, (StraightLane, SineLane)):
            sine = isinstance(lane, SineLane)
            return LaneGeometry(
                kind=_SINE if sine else _STRAIGHT,
                start=np.asarray(lane.start, dtype=np.float64),
                direction=np.asarray(lane.direction, dtype=np.float64),
                direction_lateral=np.asarray(lane.direction_lateral, dtype=np.float64),
                heading=float(lane.heading),
                amplitude=float(lane.amplitude) if sine else 0.0,
                pulsation=float(lane.pulsation) if sine else 0.0,
                phase=float(lane.phase) if sine else 0.0,
                **common,
            )
        raise NotImplementedError(
            f"lane {index} is a {type(lane).__name__}; RoadMap supports StraightLane, SineLane and CircularLane"
        )

    # -- highway-env's formulas, vectorised -------------------------------------------------------------------
    def local_coordinates(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., 2) world positions -> (s, r), each (...)."""
        xy = np.asarray(xy, dtype=np.float64)
        if self.kind == _CIRCULAR:
            d = xy - self.center
            phi = np.arctan2(d[..., 1], d[..., 0])
            phi = self.start_phase + wrap_angle(phi - self.start_phase)
            rad = np.hypot(d[..., 0], d[..., 1])
            return self.cw * (phi - self.start_phase) * self.radius, self.cw * (self.radius - rad)
        d = xy - self.start
        s = d @ self.direction
        r = d @ self.direction_lateral
        if self.kind == _SINE:
            r = r - self.amplitude * np.sin(self.pulsation * s + self.phase)
        return s, r

    def position(self, s: np.ndarray, r: np.ndarray | float = 0.0) -> np.ndarray:
        """Lane coordinates (...) -> (..., 2) world positions."""
        s = np.asarray(s, dtype=np.float64)
        r = np.broadcast_to(np.asarray(r, dtype=np.float64), s.shape)
        if self.kind == _CIRCULAR:
            phi = self.cw * s / self.radius + self.start_phase
            rad = self.radius - r * self.cw
            return self.center + rad[..., None] * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
        if self.kind == _SINE:
            r = r + self.amplitude * np.sin(self.pulsation * s + self.phase)
        return self.start + s[..., None] * self.direction + r[..., None] * self.direction_lateral

    def heading_at(self, s: np.ndarray) -> np.ndarray:
        """(...) longitudinal coordinates -> (...) world headings [rad]."""
        s = np.asarray(s, dtype=np.float64)
        if self.kind == _CIRCULAR:
            return self.cw * s / self.radius + self.start_phase + np.pi / 2 * self.cw
        h = np.full(s.shape, self.heading)
        if self.kind == _SINE:
            h = h + np.arctan(self.amplitude * self.pulsation * np.cos(self.pulsation * s + self.phase))
        return h

    def strip_bounds(self) -> np.ndarray:
        """(4,) world box ``(x_min, y_min, x_max, y_max)`` [m] holding the whole strip ``0 <= s <= length``,
        ``|r| <= width / 2`` (what :meth:`contains` accepts): exact for straight lanes; a sine lane's strip is
        boxed at its lateral offset widened by the amplitude; an arc's from its ends and the axis directions it
        sweeps, at the inner and outer radius."""
        half = self.width / 2
        if self.kind == _CIRCULAR:
            a0, a1 = sorted((self.start_phase, self.start_phase + self.cw * self.length / self.radius))
            k = np.arange(np.ceil(a0 / (np.pi / 2)), np.floor(a1 / (np.pi / 2)) + 1)  # axis directions swept
            phi = np.concatenate([[a0, a1], k * np.pi / 2])
            rad = np.array([max(self.radius - half, 0.0), self.radius + half])
            pts = self.center + (rad[:, None, None] * np.stack([np.cos(phi), np.sin(phi)], -1)).reshape(-1, 2)
        else:
            lateral = half + abs(self.amplitude)
            end = self.start + self.length * self.direction
            pts = np.array([p + sign * lateral * self.direction_lateral for p in (self.start, end) for sign in (-1, 1)])
        return np.concatenate([pts.min(axis=0), pts.max(axis=0)])

    def contains(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(..., 2) -> (...) bool: inside the lane strip, with *strict* longitudinal bounds [0, length]."""
        s, r = self.local_coordinates(xy)
        return (np.abs(r) <= self.width / 2 + margin) & (s >= 0.0) & (s <= self.length)


def in_rectangles(xy: np.ndarray, rects) -> np.ndarray:
    """(..., 2) -> (...) bool: inside (borders included) one of the axis-aligned ``rects``, (n, 4) rows of
    ``(x_min, y_min, x_max, y_max)`` [m]; all False for none."""
    xy = np.asarray(xy, dtype=np.float64)
    out = np.zeros(xy.shape[:-1], dtype=bool)
    for x0, y0, x1, y1 in np.asarray(rects, dtype=np.float64).reshape(-1, 4):
        out |= (xy[..., 0] >= x0) & (xy[..., 0] <= x1) & (xy[..., 1] >= y0) & (xy[..., 1] <= y1)
    return out


class RoadMap:
    """All lanes of a road network, with batched drivable-area, centreline and direction queries.

    Args:
        lanes: every lane of the network.
        route: the ego's route (lane indices in driving order, :mod:`editwm_env.core.route`), where the scenario
            gives it one (the junctions); ``route_path`` is then its chained frame, along which EP is measured.
        junction: indices of the junction connectors (the lanes inside a junction, where lanes of every direction
            cross): they never make a point *oncoming* for DDC. Empty on roads without junctions.
        areas: paved areas besides the lane strips, as axis-aligned rectangles ``(x_min, y_min, x_max, y_max)`` [m]
            (a junction's box, whose corners no lane strip covers): drivable, but no lane (they do not count for
            centrelines, directions or which lane holds the ego). Empty on roads without junctions.
    """

    def __init__(self, lanes: list[LaneGeometry], route=None, junction=(), areas=()):
        if not lanes:
            raise ValueError("RoadMap needs at least one lane")
        self.lanes = lanes
        self.index_of = {lane.index: i for i, lane in enumerate(lanes)}
        unknown = [tuple(i) for i in list(route or ()) + list(junction) if tuple(i) not in self.index_of]
        if unknown:
            raise ValueError(f"RoadMap: route / junction lanes {unknown} are not lanes of the network")
        self.junction = frozenset(tuple(i) for i in junction)
        self.areas = np.asarray(areas, dtype=np.float64).reshape(-1, 4)
        self.route = tuple(tuple(i) for i in route) if route else None
        self.route_path = None
        if self.route is not None:
            from editwm_env.core.route import RoutePath

            self.route_path = RoutePath(tuple(self.lane(i) for i in self.route),
                                        tuple(i in self.junction for i in self.route))
        # (n_lanes, 4) world boxes (x_min, y_min, x_max, y_max) holding each lane strip (LaneGeometry.strip_bounds)
        self.strip_bounds = np.array([lane.strip_bounds() for lane in lanes])
        # (n_lanes,) bool: lanes that may make a point oncoming (all but the junction connectors); None: all
        self._directional = (np.array([lane.index not in self.junction for lane in lanes])
                             if self.junction else None)

    @staticmethod
    def from_network(network: RoadNetwork, route=None, junction=(), areas=()) -> "RoadMap":
        lanes = [
            LaneGeometry.from_lane((a, b, i), lane)
            for a, tos in network.graph.items()
            for b, ids in tos.items()
            for i, lane in enumerate(ids)
        ]
        return RoadMap(lanes, route=route, junction=junction, areas=areas)

    def lane(self, index: LaneIndex) -> LaneGeometry:
        return self.lanes[self.index_of[tuple(index)]]

    def local_all(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., 2) -> (s, r), each (n_lanes, ...), for every lane."""
        sr = [lane.local_coordinates(xy) for lane in self.lanes]
        return np.stack([a for a, _ in sr]), np.stack([b for _, b in sr])

    def inside_mask(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) -> (n_lanes, ...) bool: strictly inside each lane strip."""
        s, r = self.local_all(xy)
        width = np.array([lane.width for lane in self.lanes]).reshape((-1,) + (1,) * (s.ndim - 1))
        length = np.array([lane.length for lane in self.lanes]).reshape(width.shape)
        return (np.abs(r) <= width / 2) & (s >= 0.0) & (s <= length)

    def drivable(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) -> (...) bool: inside the union of lane strips (no longitudinal slack) and paved ``areas``."""
        inside = self.inside_mask(xy).any(axis=0)
        return inside | self.in_area(xy) if len(self.areas) else inside

    def in_area(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) -> (...) bool: inside one of the paved ``areas`` (all False where there are none)."""
        return in_rectangles(xy, self.areas)

    def centreline_distance(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) -> (...) distance [m] to the nearest lane centreline, counted only on lanes whose
        longitudinal range contains the point (outside every lane's range: +inf)."""
        s, r = self.local_all(xy)
        length = np.array([lane.length for lane in self.lanes]).reshape((-1,) + (1,) * (s.ndim - 1))
        d = np.where((s >= 0.0) & (s <= length), np.abs(r), np.inf)
        return d.min(axis=0)

    def lane_headings(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) -> (n_lanes, ...) world heading of each lane at the point's longitudinal coordinate."""
        s, _ = self.local_all(xy)
        return np.stack([lane.heading_at(s[i]) for i, lane in enumerate(self.lanes)])

    def same_direction_cover(self, xy: np.ndarray, heading: np.ndarray, max_angle: float = np.pi / 2) -> np.ndarray:
        """(..., 2), (...) -> (...) bool: the point lies in some lane whose direction is within ``max_angle``
        of ``heading`` (a lane of the driver's direction)."""
        inside = self.inside_mask(xy)
        dh = np.abs(wrap_angle(self.lane_headings(xy) - np.asarray(heading)[None]))
        return (inside & (dh < max_angle)).any(axis=0)

    def opposite_direction_cover(self, xy: np.ndarray, heading: np.ndarray, max_angle: float = np.pi / 2) -> np.ndarray:
        """(..., 2), (...) -> (...) bool: the point lies in some lane whose direction is opposed to ``heading``
        (more than ``max_angle`` away). On two-way roads this is the oncoming region, even where a
        same-direction overtaking lane overlaps it. Junction connectors (``junction``) never count: inside a
        junction lanes of every direction cross."""
        inside = self.inside_mask(xy)
        dh = np.abs(wrap_angle(self.lane_headings(xy) - np.asarray(heading)[None]))
        opposed = inside & (dh >= max_angle)
        if self._directional is not None:
            opposed &= self._directional.reshape((-1,) + (1,) * (opposed.ndim - 1))
        return opposed.any(axis=0)
