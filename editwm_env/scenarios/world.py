"""The world every scenario is built into: highway-env's road and IDM/MOBIL traffic, with our ego and drivers.

:class:`SceneWorld` is a small :class:`highway_env.envs.common.abstract.AbstractEnv` subclass that only builds the
road network and places vehicles (through the builder of its registered scenario); highway-env's road network,
``IDMVehicle`` (IDM + MOBIL) traffic and collision handling do the rest. The EditWM environment owns the simulation
loop, so highway-env's own ``step``, observation and reward are never used.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.road.lane import StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from editwm_env.config import SceneConfig, highway_config
from editwm_env.scenarios.registry import get_scenario

__all__ = ["EgoVehicle", "RoutedEgoVehicle", "TrafficVehicle", "ScriptedVehicle", "SceneWorld", "make_world",
           "LANE_WIDTH"]

LANE_WIDTH = StraightLane.DEFAULT_WIDTH  # [m]


def _safe_speed_margin(gap: float, braking: float = 2.0, jam: float = 10.0) -> float:
    """How much faster than its leader a vehicle ``gap`` m behind (centre to centre) may start [m/s]."""
    return float(np.sqrt(2.0 * braking * max(gap - jam, 0.0)))


class EgoVehicle(Vehicle):
    """The ego: highway-env's kinematic bicycle, commanded every sub-step by the tracker; never reverses."""

    def step(self, dt: float) -> None:
        super().step(dt)
        if self.speed < 0.0:  # highway-env's Vehicle allows reversing down to -40 m/s; a car on a highway does not
            self.speed = 0.0


class RoutedEgoVehicle(EgoVehicle):
    """The ego of a scenario that gives it a route (``route``: lane indices in driving order). Two things follow the
    route instead of the nearest lane, because at a junction several connectors overlap:

    * its ``lane_index`` (what highway-env's junction priorities read) is the route's lane nearest to it
      (:func:`editwm_env.core.route.route_lane_index`; off the route, highway-env's nearest lane);
    * ``predict_trajectory_constant_speed`` (highway-env's conflict test at junctions) runs along the route at constant
      speed, as for highway-env's own route-following vehicles (``ControlledVehicle``).
    """

    route: tuple = ()

    def __init__(self, road, position, heading: float = 0.0, speed: float = 0.0, route=()):
        self.route = tuple(tuple(i) for i in route)
        super().__init__(road, position, heading, speed)

    def on_state_update(self) -> None:
        from editwm_env.core.route import route_lane_index

        if self.road and self.route:
            index = route_lane_index(self.road.network, self.route, self.position, self.heading)
            lane = self.road.network.get_lane(index)
            if lane.distance(self.position) > lane.width:  # left the route: the nearest lane, as highway-env's
                index = self.road.network.get_closest_lane_index(self.position, self.heading)
                lane = self.road.network.get_lane(index)
            self.lane_index, self.lane = index, lane
            if self.road.record_history:
                self.history.appendleft(self.create_from(self))
        else:
            super().on_state_update()

    def predict_trajectory_constant_speed(self, times):
        from editwm_env.core.route import route_ahead

        route = route_ahead(self.route, self.lane_index) or [self.lane_index]
        s = self.lane.local_coordinates(self.position)[0]
        pos_heads = [self.road.network.position_heading_along_route(route, s + self.speed * t, 0, self.lane_index)
                     for t in times]
        return tuple(zip(*pos_heads))


class TrafficVehicle(IDMVehicle):
    """highway-env's IDM + MOBIL driver with two safety fixes that its merges need:

    * it never reverses (plain IDM backs into the car behind when stopped close to a leader, e.g. at a ramp end);
    * a lane change already under way is aborted when MOBIL's own safety criterion fails for the new follower
      (highway-env checks it only when deciding, so a fast car arriving from behind hits the lane changer).
    """

    def step(self, dt: float) -> None:
        super().step(dt)
        if self.speed < 0.0:
            self.speed = 0.0

    def change_lane_policy(self) -> None:
        if self.lane_index != self.target_lane_index and self.lane_index[:2] == self.target_lane_index[:2]:
            _, new_following = self.road.neighbour_vehicles(self, self.target_lane_index)
            if new_following is not None:
                braking = self.acceleration(ego_vehicle=new_following, front_vehicle=self)
                if braking < -self.LANE_CHANGE_MAX_BRAKING_IMPOSED:
                    self.target_lane_index = self.lane_index
                    return
        super().change_lane_policy()


class ScriptedVehicle(TrafficVehicle):
    """A :class:`TrafficVehicle` that follows ``script`` while it has one; with ``script`` None it is exactly a
    TrafficVehicle. A step hook turns the one vehicle an event needs into one (``__class__`` swap, the same object:
    :func:`editwm_env.scenarios.events.script_vehicle`).

    A script (:class:`editwm_env.scenarios.events.Script`) has ``longitudinal(vehicle, dt)``, the acceleration
    [m/s^2] to apply this sub-step instead of IDM's (None: keep IDM's), ``clock`` [s], ``done`` and
    ``release(vehicle)``.
    Only ``step`` is overridden, so forecast copies keep their accelerated IDM for it, and a deep copy of the world
    carries the script: every forecast made after an event started plays the rest of it.
    """

    script = None

    def step(self, dt: float) -> None:
        script = self.script
        if script is not None and not self.crashed:
            accel = script.longitudinal(self, dt)
            if accel is not None:
                self.action["acceleration"] = float(accel)
            script.clock += dt
            if script.done:
                script.release(self)
                self.script = None
        super().step(dt)


class SceneWorld(AbstractEnv):
    """A highway-env world built from a :class:`SceneConfig`. ``scene`` must be set before ``reset``.

    ``reset`` calls the builder of the registered scenario ``scene.scenario`` (:mod:`editwm_env.scenarios.registry`),
    which sets ``road`` and places the ego and traffic with the public helpers below; every random draw comes from
    ``self.np_random`` (seeded by ``reset``), so a builder that draws in a fixed order gives the same scene per seed.

    A builder may also install ``step_hooks``: callables of the world that :meth:`after_substep` runs after every
    0.1 s sub-step of the real world (e.g. a script that starts events), and log what they do with
    :meth:`record_event`. Both are emptied by ``reset``.

    A builder that gives the ego a route (the junctions) sets ``ego_route`` (lane indices in driving order, through
    :meth:`place_ego`), ``junction_lanes`` (the junction connectors) and ``paved_areas`` (the junction's box, drivable
    where no lane strip reaches); all are empty otherwise.
    """

    scene: SceneConfig
    ego_route: tuple = ()
    junction_lanes: frozenset = frozenset()
    paved_areas: tuple = ()  # (x_min, y_min, x_max, y_max) [m] drivable beside the lanes (a junction's box)

    def __init__(self, scene: SceneConfig) -> None:
        self.scene = scene
        self.ego: EgoVehicle | None = None
        self.step_hooks: list[Callable[[SceneWorld], None]] = []
        self.events: list[dict[str, Any]] = []  # this episode's events, in order (see record_event)
        super().__init__(config=highway_config(scene))

    # -- AbstractEnv hooks ----------------------------------------------------------------------------------------
    def _reset(self) -> None:
        if getattr(self, "road", None) is not None:  # the last episode's road: freed now, not at a full collection
            for v in self.road.vehicles + self.road.objects:
                v.road = None  # each road object points back at its road: a cycle only the cyclic collector breaks
        self.step_hooks, self.events = [], []
        self.ego_route, self.junction_lanes, self.paved_areas = (), frozenset(), ()
        get_scenario(self.scene.scenario).builder(self)  # the road and vehicles of the registered scenario

    # -- the per-sub-step hook point and the event log -------------------------------------------------------------
    def after_substep(self) -> None:
        """Run the ``step_hooks`` once. The EditWM env calls this after each 0.1 s sub-step of the real world
        (``road.act()``, ``road.step(0.1)``, ``time`` advanced); forecast copies are rolled without it, so a hook
        acts on the real world only (what it sets on a vehicle is copied into later forecasts)."""
        for hook in self.step_hooks:
            hook(self)

    def record_event(self, kind: str, vehicle, **details: Any) -> dict[str, Any]:
        """Log an event of this episode in ``events`` and return it: ``{"type": kind, "vehicle": index, "time":
        t, **details}``, where ``index`` is the vehicle's row among the road users other than the ego (the order
        of ``boxes_from_road(road, exclude=ego)``: the object index of ``info["collision"]`` and of the forecast)
        and ``t`` [s] counts from the first decision (``info["time"]``'s clock; negative during warm-up)."""
        others = [v for v in self.road.vehicles if v is not self.ego]
        index = next((i for i, v in enumerate(others) if v is vehicle), None)
        if index is None:
            raise ValueError(f"record_event({kind!r}): the vehicle must be one of the road's vehicles other than "
                             f"the ego; got {vehicle!r}")
        warmup = round(self.scene.warmup * self.scene.policy_frequency) / self.scene.policy_frequency  # [s]
        event = {"type": str(kind), "vehicle": index, "time": round(float(self.time) - warmup, 6), **details}
        self.events.append(event)
        return event

    def _is_terminated(self) -> bool:  # not used: the EditWM env decides
        return False

    def _is_truncated(self) -> bool:
        return False

    def _reward(self, action) -> float:
        return 0.0

    # -- helpers for scenario builders ---------------------------------------------------------------------------------
    def make_road(self, net: RoadNetwork) -> Road:
        """A highway-env ``Road`` on ``net`` drawing from this world's RNG; a builder assigns it to ``self.road``."""
        # connected-lane neighbour search (highway-env >= 1.12): without it, drivers are blind to vehicles on the
        # next / previous segment of their lane, which makes MOBIL cut in unsafely at the merge's segment joints
        return Road(network=net, np_random=self.np_random, record_history=False,
                    neighbour_vehicles_connected_lanes=True)

    def place_ego(self, lane_index, s: float, route=None) -> None:
        """The ego at longitudinal position ``s`` [m] on ``lane_index`` (from, to, i), heading along the lane, at
        a speed drawn from ``scene.ego_speed`` [m/s]. Call it once, before placing traffic.

        ``route``: the lane indices the ego is to drive, starting with ``lane_index`` (a junction's approach, turn and
        exit); it becomes ``ego_route`` and the ego a :class:`RoutedEgoVehicle`."""
        lane = self.road.network.get_lane(lane_index)
        lo, hi = self.scene.ego_speed
        speed = float(self.np_random.uniform(lo, hi))
        if route:
            route = tuple(tuple(i) for i in route)
            if route[0] != tuple(lane_index):
                raise ValueError(f"place_ego: the route must start with the ego's lane {tuple(lane_index)}, "
                                 f"got {route}")
            ego = RoutedEgoVehicle(self.road, lane.position(s, 0.0), lane.heading_at(s), speed, route=route)
            self.ego_route = route
        else:
            ego = EgoVehicle(self.road, lane.position(s, 0.0), lane.heading_at(s), speed)
        # what other drivers' IDM/MOBIL assume the ego wants (highway-env reads `target_speed` off any vehicle)
        ego.target_speed = self.scene.expert_target_speed
        self.road.vehicles.append(ego)
        self.ego = ego
        self.vehicle = ego

    def ego_lane_index(self) -> tuple:
        """The ego's lane now: on a route, the route's lane nearest to it (:class:`RoutedEgoVehicle`); otherwise
        highway-env's ``get_closest_lane_index`` of its position and heading."""
        ego = self.ego
        if self.ego_route:
            from editwm_env.core.route import route_lane_index

            return route_lane_index(self.road.network, self.ego_route, ego.position, ego.heading)
        return self.road.network.get_closest_lane_index(ego.position, ego.heading)

    def add_traffic(self, lane_index, s: float, speed: float, enable_lane_change: bool = True) -> TrafficVehicle:
        """An IDM/MOBIL vehicle at (lane, s) that wants to keep its initial speed."""
        lane = self.road.network.get_lane(lane_index)
        v = TrafficVehicle(
            self.road,
            lane.position(s, 0.0),
            heading=lane.heading_at(s),
            speed=speed,
            target_lane_index=lane_index,
            target_speed=speed,
            enable_lane_change=enable_lane_change,
        )
        v.randomize_behavior()
        self.road.vehicles.append(v)
        return v

    def sample_speed(self) -> float:
        """A traffic speed drawn uniformly from ``scene.traffic_speed`` [m/s]."""
        lo, hi = self.scene.traffic_speed
        return float(self.np_random.uniform(lo, hi))

    def spacing(self, v_follower: float, v_leader: float, slack: tuple[float, float] = (1.2, 2.0)) -> float:
        """Centre-to-centre spawn distance of a follower behind a leader: IDM's desired gap
        s* = s0 + v T + v dv / (2 sqrt(a b)) (highway-env's IDMVehicle constants) times a random slack, plus a
        vehicle length -- so nobody starts in a state IDM has to brake out of."""
        s0, T, a, b = IDMVehicle.DISTANCE_WANTED, IDMVehicle.TIME_WANTED, IDMVehicle.COMFORT_ACC_MAX, \
            -IDMVehicle.COMFORT_ACC_MIN
        s_star = s0 + v_follower * T + v_follower * max(v_follower - v_leader, 0.0) / (2.0 * np.sqrt(a * b))
        return s_star * float(self.np_random.uniform(*slack)) + Vehicle.LENGTH

    def platoon(self, anchor_s: float, anchor_v: float, n_ahead: int, n_behind: int,
                slack: tuple[float, float] = (1.2, 2.0), min_s: float = 10.0) -> list[tuple[float, float]]:
        """(s, speed) of ``n_ahead`` vehicles ahead of and ``n_behind`` behind an anchor at (anchor_s, anchor_v),
        each at an IDM-consistent distance from its neighbour. Vehicles that would start before ``min_s`` (off the
        start of the road) join the front of the platoon instead, so the count is always met."""
        behind = []
        s, v = anchor_s, anchor_v
        for _ in range(n_behind):
            v_follow = self.sample_speed()
            s_follow = s - self.spacing(v_follow, v, slack)
            if s_follow < min_s:
                n_ahead += n_behind - len(behind)
                break
            s, v = s_follow, v_follow
            behind.append((s, v))
        ahead = []
        s, v = anchor_s, anchor_v
        for _ in range(n_ahead):
            v_lead = self.sample_speed()
            s, v = s + self.spacing(v, v_lead, slack), v_lead
            ahead.append((s, v))
        return ahead + behind

    def populate(self, lanes: list, ego_lane, ego_s: float, count: int, lane_change: bool = True) -> None:
        """``count`` vehicles over ``lanes``, about ``behind_fraction`` of them behind the ego, in platoons with
        IDM-consistent spacing (the ego is part of its lane's platoon)."""
        per_lane = {lane: [0, 0] for lane in lanes}  # [ahead, behind]
        for _ in range(count):
            lane = lanes[int(self.np_random.integers(len(lanes)))]
            per_lane[lane][int(self.np_random.random() < self.scene.behind_fraction)] += 1
        for lane in lanes:
            n_ahead, n_behind = per_lane[lane]
            if lane == ego_lane:
                spots = self.platoon(ego_s, self.ego.speed, n_ahead, n_behind)
            elif n_ahead + n_behind:
                first = (max(ego_s + float(self.np_random.uniform(-30.0, 30.0)), 10.0), self.sample_speed())
                n_ahead, first_is_ahead = (n_ahead - 1, True) if n_ahead else (n_ahead, False)
                n_behind -= 0 if first_is_ahead else 1
                spots = [first] + self.platoon(*first, n_ahead, n_behind)
            else:
                spots = []
            for s, v in spots:
                self.add_traffic(lane, s, v, lane_change)


def make_world(scene: SceneConfig) -> SceneWorld:
    """The world of ``scene`` (built once on construction; ``reset(seed=...)`` rebuilds it)."""
    return SceneWorld(scene)
