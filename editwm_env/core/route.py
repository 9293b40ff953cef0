"""The ego's route through a junction: its lanes chained into one Frenet frame, and NAVSIM's driving command.

A *route* is a tuple of highway-env lane indices ``(from, to, id)`` that follow each other (the end node of one is
the start node of the next), e.g. the approach, the turn through the junction and the exit of
``EditWM/Intersection-v0``. :class:`RoutePath` chains their :class:`~editwm_env.core.roadmap.LaneGeometry` into one
arc-length frame with the lane interface (``local_coordinates``, ``position``, ``heading_at``, ``width``), so the
candidate lattice, ego progress (EP) and the leader search follow the route through the turn; before its first lane
and beyond its last the end lanes extend (a straight lane as a straight line). Lateral ``r`` keeps highway-env's sign
(positive to the driver's right) and is continuous across the joints, where the lanes meet tangentially.

Scenarios without a route (the highways) never build one, so nothing here changes their results.
No highway-env import: lanes are read through :class:`~editwm_env.core.roadmap.LaneGeometry` or a network's
``get_lane``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from editwm_env.core.frames import wrap_angle
from editwm_env.core.roadmap import LaneGeometry

__all__ = ["RoutePath", "COMMANDS", "route_command", "turn_of", "route_lane_index", "route_ahead"]

COMMANDS = ("left", "straight", "right", "unknown")
"""NAVSIM's driving commands, in the order of the one-hot in ``obs["ego"]`` (``cmd_left`` ... ``cmd_unknown``)."""
_TURN = np.pi / 4  # [rad] a heading change beyond this through the junction is a turn


@dataclass(frozen=True)
class RoutePath:
    """Route lanes chained into one frame: ``s`` is the arc length from the start of the first lane [m].

    Args:
        lanes: the route's lanes in driving order (each starting where the previous one ends).
        junction: for each lane, whether it is a junction connector (the turn / crossing between approach and exit).
    """

    lanes: tuple[LaneGeometry, ...]
    junction: tuple[bool, ...]

    def __post_init__(self) -> None:
        if not self.lanes or len(self.junction) != len(self.lanes):
            raise ValueError(f"RoutePath needs at least one lane and one junction flag per lane; got {len(self.lanes)} "
                             f"lanes and {len(self.junction)} flags")
        for a, b in zip(self.lanes[:-1], self.lanes[1:]):
            gap = float(np.hypot(*(a.position(np.array(a.length)) - b.position(np.array(0.0)))))
            if a.index[1] != b.index[0] or gap > 1e-3:
                raise ValueError(f"route lanes must follow each other: {a.index} ends {gap:.3f} m from the start of "
                                 f"{b.index} (the end node of one must be the start node of the next)")

    @property
    def index(self) -> tuple:
        """The route's lane indices."""
        return tuple(lane.index for lane in self.lanes)

    @property
    def offsets(self) -> np.ndarray:
        """(n,) arc length at the start of each lane [m]."""
        return np.concatenate([[0.0], np.cumsum([lane.length for lane in self.lanes[:-1]])])

    @property
    def length(self) -> float:
        return float(sum(lane.length for lane in self.lanes))

    @property
    def width(self) -> float:
        return self.lanes[0].width

    @property
    def speed_limit(self) -> float:
        """The lowest speed limit of the route's lanes [m/s]."""
        return float(min(lane.speed_limit for lane in self.lanes))

    @property
    def junction_span(self) -> tuple[float, float] | None:
        """(entry, exit) arc lengths of the junction connectors on the route [m] (the entry is the stop line), or
        None where the route crosses no junction."""
        idx = np.flatnonzero(self.junction)
        if not idx.size:
            return None
        off = self.offsets
        return float(off[idx[0]]), float(off[idx[-1]] + self.lanes[idx[-1]].length)

    def _segment(self, s: np.ndarray) -> np.ndarray:
        """Lane of each arc length: the last lane starting at or before it (the first lane before 0)."""
        return np.clip(np.searchsorted(self.offsets, s, side="right") - 1, 0, len(self.lanes) - 1)

    def local_coordinates(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., 2) world positions -> (s, r), each (...): on the lane holding the point with the smallest lateral
        offset (the first lane extends backwards, the last forwards)."""
        xy = np.asarray(xy, dtype=np.float64)
        n = len(self.lanes)
        s_all, r_all, cost = [], [], []
        for i, lane in enumerate(self.lanes):
            s, r = lane.local_coordinates(xy)
            before = np.maximum(0.0, -s) if i > 0 else 0.0
            after = np.maximum(0.0, s - lane.length) if i < n - 1 else 0.0
            s_all.append(s)
            r_all.append(r)
            cost.append(np.abs(r) + before + after)
        best = np.argmin(np.stack(cost), axis=0)
        s = np.choose(best, s_all) + self.offsets[best]
        r = np.choose(best, r_all)
        return s, r

    def position(self, s: np.ndarray, r: np.ndarray | float = 0.0) -> np.ndarray:
        """Route coordinates (...) -> (..., 2) world positions."""
        s = np.asarray(s, dtype=np.float64)
        r = np.broadcast_to(np.asarray(r, dtype=np.float64), s.shape)
        seg = self._segment(s)
        out = np.empty(s.shape + (2,))
        for i, lane in enumerate(self.lanes):
            m = seg == i
            if m.any():
                out[m] = lane.position(s[m] - self.offsets[i], r[m])
        return out

    def heading_at(self, s: np.ndarray) -> np.ndarray:
        """(...) arc lengths -> (...) world headings [rad]."""
        s = np.asarray(s, dtype=np.float64)
        seg = self._segment(s)
        out = np.empty(s.shape)
        for i, lane in enumerate(self.lanes):
            m = seg == i
            if m.any():
                out[m] = lane.heading_at(s[m] - self.offsets[i])
        return out


def turn_of(lanes) -> str:
    """'left', 'straight' or 'right': the heading change from the start of the first of ``lanes`` to the end of the
    last (objects with ``heading_at`` and ``length``, e.g. a route's junction connectors). highway-env's world
    frame has y to the driver's right, so a clockwise (positive) change is a right turn."""
    lanes = list(lanes)
    if not lanes:
        return "straight"
    change = float(wrap_angle(lanes[-1].heading_at(np.array(lanes[-1].length)) - lanes[0].heading_at(np.array(0.0))))
    return _turn(change)


def route_command(path: RoutePath, s: float) -> str:
    """NAVSIM's driving command at arc length ``s`` [m] of a route: the turn the route takes through its junction
    until the ego has left the junction (on the approach and inside it), 'straight' after it (and on a route without
    a junction). The turn is measured from the end of the lane before the junction to the start of the lane after
    it (the junction's own ends where the route starts or ends there): at the intersection the connectors meet
    approach and exit tangentially, so this is their own heading change; at the roundabout the ring meets the
    entry and exit at an angle, and the turn is the approach's to the exit road's (first exit right, second
    straight, third left)."""
    span = path.junction_span
    if span is None or s > span[1]:
        return "straight"
    idx = np.flatnonzero(path.junction)
    first, last = int(idx[0]), int(idx[-1])
    lanes = list(path.lanes[max(first - 1, 0):last + 2])
    h_in = lanes[0].heading_at(np.array(lanes[0].length if first > 0 else 0.0))
    end = lanes[-1]
    h_out = end.heading_at(np.array(0.0 if last + 1 < len(path.lanes) else end.length))
    return _turn(float(wrap_angle(h_out - h_in)))


def _turn(change: float) -> str:
    return "right" if change > _TURN else "left" if change < -_TURN else "straight"


def route_lane_index(network, route, position: np.ndarray, heading: float | None) -> tuple:
    """The lane of ``route`` (a sequence of lane indices of ``network``) closest to a pose, by highway-env's
    ``distance_with_heading``: the route's own lane where lanes overlap (at a junction several connectors start at
    the same point; highway-env's ``get_closest_lane_index`` picks any of them). The first minimum wins."""
    best, best_d = None, np.inf
    for index in route:
        d = network.get_lane(index).distance_with_heading(position, heading)
        if d < best_d:
            best, best_d = tuple(index), d
    return best


def route_ahead(route, lane_index) -> list:
    """The part of ``route`` from ``lane_index`` on (a new list; the whole route if the lane is not on it)."""
    route = [tuple(i) for i in route]
    lane_index = tuple(lane_index)
    return route[route.index(lane_index):] if lane_index in route else route
