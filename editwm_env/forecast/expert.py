"""The expert driver: highway-env's IDM + MOBIL model put in the ego's place (the expert planner's policy).

:func:`make_expert` builds it at the ego's state, carrying over the MOBIL target lane and lane-change timer the
expert remembered from the previous decision (:class:`ExpertIntent`). Which world it drives in -- a rolled copy of
the real one, today -- is :mod:`editwm_env.forecast.rollout`'s business; the planner that keeps the intent between
decisions is :class:`editwm_env.forecast.forecasters.ExpertPlanner`.
"""

from __future__ import annotations

from dataclasses import dataclass

from highway_env.vehicle.behavior import IDMVehicle

__all__ = ["ExpertIntent", "ExpertVehicle", "make_expert", "stop_plan_at_crash"]


@dataclass
class ExpertIntent:
    """What the expert remembers between decisions: its MOBIL target lane and lane-change timer, and whether it was
    yielding (junction priorities) -- the last only on a road that carries the yield across decisions
    (:class:`~editwm_env.scenarios.regulation.EntryYieldRoad`: the roundabout; elsewhere always False)."""

    target_lane_index: tuple | None = None
    timer: float | None = None
    yielding: bool = False


class ExpertVehicle(IDMVehicle):
    """highway-env's IDM + MOBIL driver, with the ego's no-reversing floor (plain IDM backs away when stopped
    too close to a leader) and a comfortable free-road acceleration: highway-env's 3 m/s^2 breaks nuPlan's
    2.40 m/s^2 comfort bound, which would fail history comfort (HC) of every plan after the expert's warm-up."""

    COMFORT_ACC_MAX = 2.0  # [m/s^2]

    route_lanes: tuple = ()
    """The ego's whole route where it has one (highway-env's ``route`` is consumed as the lanes are driven): the
    expert's ``lane_index`` is then the route's lane nearest to it, as the routed ego's
    (:class:`editwm_env.scenarios.world.RoutedEgoVehicle`), so junction priorities read the lane it really drives."""

    def step(self, dt: float) -> None:
        super().step(dt)
        if self.speed < 0.0:
            self.speed = 0.0

    def follow_road(self) -> None:
        """highway-env's lane switch at a lane's end, except at the end of the ego's route: there the expert keeps
        following the route's last lane (its extension, as the candidate lattice's
        :class:`~editwm_env.core.route.RoutePath` does). highway-env would take the graph's next lane from the
        exit's end node, which at the intersection is the same leg's inbound lane: a U-turn plan (its own episodes
        remove vehicles before an exit's end; here the ego drives on)."""
        if self.route_lanes and tuple(self.target_lane_index) == tuple(self.route_lanes[-1]):
            return
        super().follow_road()

    def on_state_update(self) -> None:
        if self.road and self.route_lanes:
            from editwm_env.core.route import route_lane_index

            index = route_lane_index(self.road.network, self.route_lanes, self.position, self.heading)
            lane = self.road.network.get_lane(index)
            if lane.distance(self.position) > lane.width:  # off the route: highway-env's nearest lane
                index = self.road.network.get_closest_lane_index(self.position, self.heading)
                lane = self.road.network.get_lane(index)
            self.lane_index, self.lane = index, lane
        else:
            super().on_state_update()


def make_expert(ego, road, target_speed: float, enable_lane_change: bool, intent: ExpertIntent | None,
                route=None) -> IDMVehicle:
    """An ``IDMVehicle`` at the ego's state on ``road``; keeps a still-valid target lane from ``intent``.

    ``route``: the ego's route (lane indices in driving order) where the scenario gives it one: the expert starts
    on the route's lane nearest to the ego and follows the rest of the route (highway-env's ``route``), and keeps no
    lane-change intent. ``intent.yielding``: the expert starts yielding (:func:`_resume_yield`)."""
    expert = _make_expert(ego, road, target_speed, enable_lane_change, intent, route)
    if intent is not None and intent.yielding:
        _resume_yield(expert)
    return expert


def _resume_yield(expert) -> None:
    """Put ``expert`` in the yielding state the road's rule gives (desired speed 0 until the next rule check
    releases it, then its own desired speed): what the expert of the previous decision was doing when this one began
    (the rule checks twice a second and each decision's expert is new, so without it every plan's first 0.4 s
    ignored a yield the road had imposed 0.1 s before, and the ego crept into the ring at its approach speed)."""
    expert.yield_resume_speed = float(expert.target_speed)
    expert.color = type(expert.road).YIELDING_COLOR
    expert.target_speed = 0
    expert.is_yielding = True
    expert.yield_timer = 0


def _make_expert(ego, road, target_speed: float, enable_lane_change: bool, intent: ExpertIntent | None,
                 route=None) -> IDMVehicle:
    if route:
        from editwm_env.core.route import route_ahead, route_lane_index

        lane_index = route_lane_index(road.network, route, ego.position, ego.heading)
        expert = ExpertVehicle(road, ego.position.copy(), heading=float(ego.heading), speed=float(ego.speed),
                               target_lane_index=lane_index, target_speed=float(target_speed),
                               route=route_ahead(route, lane_index), enable_lane_change=enable_lane_change,
                               timer=intent.timer if intent is not None else None)
        expert.route_lanes = tuple(tuple(i) for i in route)
        expert.lane_index, expert.lane = lane_index, road.network.get_lane(lane_index)
        expert.LENGTH, expert.WIDTH = ego.LENGTH, ego.WIDTH
        return expert
    lane_index = road.network.get_closest_lane_index(ego.position, ego.heading)
    target = lane_index
    if intent is not None and intent.target_lane_index is not None:
        t = intent.target_lane_index
        if t[:2] == lane_index[:2] and abs(t[2] - lane_index[2]) <= 1:
            target = t
    expert = ExpertVehicle(
        road,
        ego.position.copy(),
        heading=float(ego.heading),
        speed=float(ego.speed),
        target_lane_index=target,
        target_speed=float(target_speed),
        enable_lane_change=enable_lane_change,
        timer=intent.timer if intent is not None else None,
    )
    expert.LENGTH, expert.WIDTH = ego.LENGTH, ego.WIDTH
    return expert


def stop_plan_at_crash(states, crashed_at: int | None) -> None:
    """The expert's plan (rollout states (T, 4): x, y, heading, speed) stops where it crashed: from state
    ``crashed_at`` on it keeps the last pose before the crash at speed 0 (highway-env pushes crashed vehicles
    apart; a plan does not follow). In place; nothing when it did not crash (None)."""
    if crashed_at is not None:
        states[crashed_at:, :3] = states[crashed_at - 1, :3]
        states[crashed_at:, 3] = 0.0
