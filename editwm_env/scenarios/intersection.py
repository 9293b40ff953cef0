"""'intersection': highway-env's 4-way junction (``intersection-v0``'s road network, traffic and priorities), the ego
on the south approach with a seeded route -- left, straight or right -- given as NAVSIM's driving command.

The road is highway-env 1.12.1's ``IntersectionEnv._make_road`` transcribed (:func:`make_network`): per corner
(0 south, 1 west, 2 north, 3 east) a 100 m incoming lane ``o{c} -> ir{c}``, the three connectors through the junction
(right turn ``ir{c} -> il{c-1}``, radius 9 m; straight ``ir{c} -> il{c+2}``; left turn ``ir{c} -> il{c+1}``, radius
13 m) and a 100 m exit ``il{c} -> o{c}``, all one lane at 10 m/s; on a ``RegulatedRoad``, whose rule enforcement
makes the lower-priority vehicle of every predicted conflict yield (target speed 0): the horizontal road (west / east)
has priority 3 for straight and right, 2 for left turns; the vertical one 1 and 0. The ego comes from the south: it
gives way to the horizontal road, and on a left turn to oncoming straight traffic too.

Traffic is highway-env's (``_make_vehicles`` / ``_spawn_vehicle`` / ``_clear_vehicles``): IDM drivers
(:class:`JunctionVehicle`, highway-env's constants of this scene as class attributes of a subclass, not patched into
``IDMVehicle`` for the whole process) on random approaches with random routes (``plan_route_to``), 3 s simulated
before the ego is placed, one "challenger" driving straight, nobody within 20 m of the ego; then, once a second
(:class:`Traffic`, a step hook), vehicles that reached the end of their exit leave and a new one arrives at the start
of a random approach with probability 0.6, as in highway-env's ``step``.

Deviations from ``intersection-v0``, each for the EditWM env: the ego starts 25-40 m along its approach (highway-env:
about 65 m) so that after the warm-up its first decisions come some seconds before the junction; its speed is
``scene.ego_speed``; the route's destination is drawn like highway-env's random destination (``o1`` left, ``o2``
straight, ``o3`` right). ``scene.vehicles`` is highway-env's ``initial_vehicle_count``; the fields this road and its
traffic do not read (``traffic_speed``: highway-env's 8 +- 1 m/s, ``speed_limit``, ``lanes``, ``behind_fraction``,
``ego_start``: :data:`EGO_START`) are the scenario's ``fixed``: another value is refused at ``gym.make``.

What the rest of the env does with the route (:attr:`SceneWorld.ego_route`): the candidates follow it with the
junction profiles go / creep / yield / stop (:mod:`editwm_env.core.candidates`), EP is measured along it, DDC ignores
the junction connectors (:attr:`SceneWorld.junction_lanes`), the junction's box is drivable (:data:`JUNCTION_BOX`, as
an intersection is part of a map's drivable area: no lane strip covers its corners, which a right turn's inner rear
corner sweeps), the expert follows it (highway-env's route following
and priorities in the forecast copy), and ``obs["ego"]`` carries the command
(:func:`editwm_env.core.route.route_command`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from editwm_env.scenarios.registry import register_scenario

if TYPE_CHECKING:
    from editwm_env.scenarios.world import SceneWorld

__all__ = ["build_intersection", "make_network", "junction_lanes", "spawn_vehicle", "Traffic", "DESTINATIONS",
           "INTERSECTION", "ACCESS_LENGTH", "SPEED_LIMIT", "SPAWN_PROBABILITY", "EGO_START", "JUNCTION_BOX"]  # + JunctionVehicle

ACCESS_LENGTH = 100.0  # [m] highway-env's access_length = 50 + 50
SPEED_LIMIT = 10.0  # [m/s] of every lane (highway-env's)
SPAWN_PROBABILITY = 0.6  # highway-env's spawn_probability, per second
EGO_START = (25.0, 40.0)  # [m] along the south approach
_OUTER = 4.0 + 5.0 + 4.0 / 2  # [m] highway-env's outer_distance: where the approaches end
JUNCTION_BOX = (-_OUTER, -_OUTER, _OUTER, _OUTER)
"""The junction's box (x_min, y_min, x_max, y_max) [m]: drivable (as an intersection is in a map's drivable area),
also in its corners that no lane strip covers -- a car turning right sweeps its inner rear corner over them."""
DESTINATIONS = {"o1": "left", "o2": "straight", "o3": "right"}
"""The ego's destinations (highway-env's node names) and the turn each takes from the south approach."""


def make_network():
    """highway-env 1.12.1's ``IntersectionEnv._make_road`` network (the lanes, their line types and priorities)."""
    from highway_env.road.lane import AbstractLane, CircularLane, LineType, StraightLane
    from highway_env.road.road import RoadNetwork

    lane_width = AbstractLane.DEFAULT_WIDTH
    right_turn_radius = lane_width + 5  # [m]
    left_turn_radius = right_turn_radius + lane_width  # [m]
    outer_distance = right_turn_radius + lane_width / 2
    access_length = ACCESS_LENGTH
    net = RoadNetwork()
    n, c, s = LineType.NONE, LineType.CONTINUOUS, LineType.STRIPED
    for corner in range(4):
        angle = np.radians(90 * corner)
        is_horizontal = corner % 2
        priority = 3 if is_horizontal else 1
        rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        # incoming
        start = rotation @ np.array([lane_width / 2, access_length + outer_distance])
        end = rotation @ np.array([lane_width / 2, outer_distance])
        net.add_lane("o" + str(corner), "ir" + str(corner),
                     StraightLane(start, end, line_types=[s, c], priority=priority, speed_limit=SPEED_LIMIT))
        # right turn
        r_center = rotation @ (np.array([outer_distance, outer_distance]))
        net.add_lane("ir" + str(corner), "il" + str((corner - 1) % 4),
                     CircularLane(r_center, right_turn_radius, angle + np.radians(180), angle + np.radians(270),
                                  line_types=[n, c], priority=priority, speed_limit=SPEED_LIMIT))
        # left turn
        l_center = rotation @ (np.array([-left_turn_radius + lane_width / 2, left_turn_radius - lane_width / 2]))
        net.add_lane("ir" + str(corner), "il" + str((corner + 1) % 4),
                     CircularLane(l_center, left_turn_radius, angle + np.radians(0), angle + np.radians(-90),
                                  clockwise=False, line_types=[n, n], priority=priority - 1, speed_limit=SPEED_LIMIT))
        # straight
        start = rotation @ np.array([lane_width / 2, outer_distance])
        end = rotation @ np.array([lane_width / 2, -outer_distance])
        net.add_lane("ir" + str(corner), "il" + str((corner + 2) % 4),
                     StraightLane(start, end, line_types=[s, n], priority=priority, speed_limit=SPEED_LIMIT))
        # exit
        start = rotation @ np.flip([lane_width / 2, access_length + outer_distance], axis=0)
        end = rotation @ np.flip([lane_width / 2, outer_distance], axis=0)
        net.add_lane("il" + str((corner - 1) % 4), "o" + str((corner - 1) % 4),
                     StraightLane(end, start, line_types=[n, c], priority=priority, speed_limit=SPEED_LIMIT))
    return net


def junction_lanes(net) -> frozenset:
    """The connectors inside the junction: every lane from an ``ir`` node to an ``il`` node."""
    return frozenset((a, b, i) for a, tos in net.graph.items() for b, lanes in tos.items() for i in range(len(lanes))
                     if a.startswith("ir") and b.startswith("il"))


def _junction_vehicle_class():
    from editwm_env.scenarios.world import TrafficVehicle

    class JunctionVehicle(TrafficVehicle):
        """highway-env's traffic of ``intersection-v0``: IDM with the constants its ``_make_vehicles`` sets (on
        ``IDMVehicle`` itself there, for the whole process; here on this subclass only), plus
        :class:`~editwm_env.scenarios.world.TrafficVehicle`'s no-reversing floor."""

        DISTANCE_WANTED = 7.0  # [m] low jam distance
        COMFORT_ACC_MAX = 6.0  # [m/s^2]
        COMFORT_ACC_MIN = -3.0  # [m/s^2]

    JunctionVehicle.__module__ = __name__
    JunctionVehicle.__qualname__ = "JunctionVehicle"
    return JunctionVehicle


def __getattr__(name: str):  # JunctionVehicle: defined on first use, so that registering stays free of highway-env
    if name == "JunctionVehicle":
        cls = _junction_vehicle_class()
        globals()["JunctionVehicle"] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def spawn_vehicle(world: SceneWorld, longitudinal: float = 0.0, position_deviation: float = 1.0,
                  speed_deviation: float = 1.0, spawn_probability: float = SPAWN_PROBABILITY,
                  go_straight: bool = False):
    """highway-env's ``IntersectionEnv._spawn_vehicle``: with probability ``spawn_probability`` an IDM vehicle at the
    start of a random approach with a random other destination, unless within 15 m of a road user. Returns it or
    None. Draws from ``world.np_random`` in highway-env's order."""
    rng = world.np_random
    if rng.uniform() > spawn_probability:
        return None
    route = rng.choice(range(4), size=2, replace=False)
    route[1] = (route[0] + 2) % 4 if go_straight else route[1]
    cls = globals().get("JunctionVehicle") or __getattr__("JunctionVehicle")
    vehicle = cls.make_on_lane(world.road, ("o" + str(route[0]), "ir" + str(route[0]), 0),
                               longitudinal=longitudinal + 5.0 + rng.normal() * position_deviation,
                               speed=8.0 + rng.normal() * speed_deviation)
    for v in world.road.vehicles:
        if np.linalg.norm(v.position - vehicle.position) < 15:
            return None
    vehicle.plan_route_to("o" + str(route[1]))
    vehicle.randomize_behavior()
    world.road.vehicles.append(vehicle)
    return vehicle


class Traffic:
    """The 'intersection' step hook: once a second (every 10 sub-steps) the vehicles at the end of their exit leave
    and one may arrive (highway-env's ``_clear_vehicles`` and ``_spawn_vehicle`` of ``step``). Nothing leaves in a
    sub-step where the ego crashed (the env classifies that crash against the road users of the sub-step)."""

    def __call__(self, world: SceneWorld) -> None:
        if world.steps % 10:
            return
        ego = world.ego
        if not ego.crashed:
            world.road.vehicles = [v for v in world.road.vehicles if v is ego or not _is_leaving(v)]
        spawn_vehicle(world)


def _is_leaving(vehicle) -> bool:
    """highway-env's ``_clear_vehicles`` rule: on an exit lane within 4 vehicle lengths of its end, or no route."""
    index = vehicle.lane_index
    return ("il" in index[0] and "o" in index[1]
            and vehicle.lane.local_coordinates(vehicle.position)[0] >= vehicle.lane.length - 4 * vehicle.LENGTH) \
        or getattr(vehicle, "route", ()) is None


def build_intersection(world: SceneWorld) -> None:
    """highway-env's intersection with its traffic; the ego on the south approach with a seeded route."""
    from highway_env.road.regulation import RegulatedRoad

    from editwm_env.forecast.fast_road import step_road

    sc = world.scene
    net = make_network()
    # highway-env's RegulatedRoad (the junction priorities), with the world's connected-lane neighbour search
    world.road = RegulatedRoad(network=net, np_random=world.np_random, record_history=False,
                               neighbour_vehicles_connected_lanes=True)
    world.junction_lanes = junction_lanes(net)
    world.paved_areas = (JUNCTION_BOX,)
    n_vehicles = sc.vehicles
    # highway-env's _make_vehicles: n - 1 random vehicles, 3 s of traffic, the challenger, then the ego
    for t in range(max(n_vehicles - 1, 0)):
        spawn_vehicle(world, float(np.linspace(0, 80, n_vehicles)[t]))
    for _ in range(3 * sc.simulation_frequency):
        step_road(world.road, 1.0 / sc.simulation_frequency)  # road.act(); road.step(dt), bit for bit
    if n_vehicles:
        spawn_vehicle(world, 60.0, spawn_probability=1.0, go_straight=True, position_deviation=0.1,
                      speed_deviation=0.0)
    destination = "o" + str(int(world.np_random.integers(1, 4)))
    ego_lane = ("o0", "ir0", 0)
    ego_s = float(world.np_random.uniform(*EGO_START))
    path = net.shortest_path("ir0", destination)
    route = [ego_lane] + [(path[i], path[i + 1], 0) for i in range(len(path) - 1)]
    world.place_ego(ego_lane, ego_s, route=route)
    ego = world.ego
    for v in list(world.road.vehicles):  # prevent early collisions (highway-env's rule)
        if v is not ego and np.linalg.norm(v.position - ego.position) < 20:
            world.road.vehicles.remove(v)
    world.step_hooks.append(Traffic())


INTERSECTION = register_scenario(
    "intersection", env_id="EditWM/Intersection-v0", label=5, builder=build_intersection,
    defaults={"lanes": 1, "vehicles": 10, "ego_speed": (7.0, 9.0), "traffic_speed": (7.0, 9.0), "speed_limit": 10.0,
              "expert_target_speed": 10.0, "duration": 15.0},
    expert_lane_change=False,
    description="highway-env's 4-way junction, the ego turning left / going straight / turning right",
    # 'reactive' re-runs IDM / MOBIL on a plain Road: it models neither the routes nor the junction priorities
    forecasts=("expert", "exact"),
    # highway-env's junction: one lane per arm, its 8 +- 1 m/s traffic, a 10 m/s limit; the ego's start is EGO_START
    fixed=("lanes", "behind_fraction", "ego_start", "traffic_speed", "speed_limit"))
