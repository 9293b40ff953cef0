"""'roundabout': highway-env's two-lane roundabout (``roundabout-generic-v0``'s road network and traffic), the ego on
the south entry with a seeded exit -- the first (east), second (north) or third (west) -- given as NAVSIM's driving
command.

The road is highway-env 1.12.1's ``RoundaboutGenericEnv._make_road`` transcribed (:func:`make_network`) with its
defaults (radius 20 m, two ring lanes -- the ring of ``roundabout-v0``): the ring of eight ``CircularLane`` arcs per
lane between the entry / exit nodes ``se, ex, ee, nx, ne, wx, we, sx`` (driven counter-clockwise on screen,
right-hand traffic), and per side a straight access road and a ``SineLane`` into the outer ring lane (``ser -> ses ->
se``), a ``SineLane`` out of it and a straight exit road (``sx -> sxs -> sxr``). The generic network, not
``roundabout-v0``'s: there the entries and exits end 5.6-7.7 m short of the ring, so no route chains them
(:class:`~editwm_env.core.route.RoutePath` needs each lane to start where the previous one ends); the generic one
meets the outer ring lane exactly (with the ring's heading kink of 66 degrees at the joint, as in highway-env).

One addition: highway-env's roundabout is a plain ``Road`` without priorities (its IDM drivers, and an expert, drive
into the ring whoever circulates there); here it is highway-env's ``RegulatedRoad`` with the ring's lanes at priority
:data:`RING_PRIORITY` and every other lane at the default 0, so that whoever enters yields (target speed 0) to a
predicted conflict with circulating traffic -- the rule the intersection's junction uses -- with one deviation
from highway-env's rule (:class:`~editwm_env.scenarios.regulation.EntryYieldRoad`): the entering vehicle's conflict
check predicts it going (accelerating from its speed to its desired speed) instead of at its current speed, so
that a yielder stopped at the line stays yielding until the ring is clear for the entry it would make (with
highway-env's rule it predicted itself standing, was released at the next check 0.5 s later and entered in front of
the ring's traffic), and a released yielder resumes its own desired speed, not the lane's limit of 20 m/s. The
forecast road accelerates it, bit for bit.

Traffic is highway-env's ``RoundaboutGenericEnv._make_vehicles``: ``scene.vehicles`` (its ``vehicles_count``, 5)
IDM / MOBIL drivers (:class:`~editwm_env.scenarios.world.TrafficVehicle`: highway-env's ``IDMVehicle`` with the
no-reversing floor; this scene sets no IDM constants) on random spawn lanes (the ring near the south and north, the
east / north / west access roads) at 14 +- 2 m/s, each with a route to a random exit road (``plan_route_to``),
nobody within 7 m of another or of the ego (:class:`RoundaboutVehicle` fixes highway-env's constant-speed
prediction off the outer ring lane). Entering drivers yield to the ring (above). The ego's candidates have the
junction profiles: yield plans stop before the ring (its entry node ``se`` is the stop line).

The driving command (:func:`~editwm_env.core.route.route_command`): the turn from the approach to the exit road,
measured from the end of the lane before the ring to the start of the lane after it -- the first exit (east) is
'right', the second (north) 'straight', the third (west) 'left'; 'straight' once the ego has left the ring.

Deviations from highway-env, each for the EditWM env: the ego starts :data:`EGO_START` m along the south access
road (highway-env: 2.5 m before its end) so that its first decisions come some seconds before the ring; its speed is
``scene.ego_speed``; its exit is drawn from :data:`DESTINATIONS` (highway-env's ego always takes ``nxs``). The
fields this road and its traffic do not read (``traffic_speed``: highway-env's 14 +- 2 m/s, ``speed_limit``: its
lanes' 20 m/s, ``lanes``, ``behind_fraction``, ``ego_start``: :data:`EGO_START`) are the scenario's ``fixed``: another
value is refused at ``gym.make``.

What the rest of the env does with the route is the intersection's (:mod:`editwm_env.scenarios.intersection`): the
candidates follow it with the go / creep / yield / stop profiles, EP is measured along it, DDC ignores the ring lanes
(:attr:`SceneWorld.junction_lanes`: all one direction, overlapping the entries and exits where they join), the kinks
where entries and exits meet the ring are paved (:data:`FLARES`, as the intersection's box), the expert
follows it (highway-env's route following in the forecast copy), and ``obs["ego"]`` carries the command.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from editwm_env.scenarios.registry import register_scenario

if TYPE_CHECKING:
    from editwm_env.scenarios.world import SceneWorld

# + RoundaboutVehicle (defined on first use)
__all__ = ["build_roundabout", "make_network", "ring_lanes", "spawn_traffic", "DESTINATIONS", "ROUNDABOUT",
           "RADIUS", "RING_LANES", "EGO_START", "SPAWN_LANES", "TRAFFIC_DESTINATIONS", "RING_PRIORITY", "FLARES"]

RADIUS = 20.0  # [m] highway-env's roundabout_radius (the inner ring lane)
RING_LANES = 2  # highway-env's roundabout_lanes
RING_PRIORITY = 1  # the ring's lanes; every other lane has highway-env's default 0 (entering traffic yields)
ALPHA = 24.0  # [deg] half the angle of an entry / exit node pair
NODES = ("se", "ex", "ee", "nx", "ne", "wx", "we", "sx", "se")
"""The ring's nodes in driving order (s/e/n/w: south, east, north, west; e: entry, x: exit)."""
EGO_START = (60.0, 80.0)  # [m] along the south access road (90 m long)
DESTINATIONS = {"exr": "right", "nxr": "straight", "wxr": "left"}
"""The ego's exit roads (highway-env's node names) and the command of each: the first exit, the second, the third."""
TRAFFIC_DESTINATIONS = ("exr", "sxr", "nxr", "wxr")  # highway-env's destinations of the traffic
SPAWN_LANES = (("we", "sx"), ("sx", "se"), ("ee", "nx"), ("nx", "ne"), ("eer", "ees"), ("ner", "nes"),
               ("wer", "wes"))  # highway-env's spawn lanes


_ENTRY_NODES, _EXIT_NODES = ("se", "ee", "ne", "we"), ("ex", "nx", "wx", "sx")
_NODE_ANGLE = {"se": 90 - ALPHA, "ex": ALPHA, "ee": -ALPHA, "nx": -90 + ALPHA, "ne": -90 - ALPHA, "wx": -180 + ALPHA,
               "we": 180 - ALPHA, "sx": 90 + ALPHA}  # [deg] of each joint on the ring


def _flare(angle_lo: float, angle_hi: float, r_lo: float = 25.0, r_hi: float = 28.5) -> tuple:
    a = np.deg2rad(np.linspace(angle_lo, angle_hi, 25))
    pts = np.concatenate([np.stack([r * np.cos(a), r * np.sin(a)], axis=-1) for r in (r_lo, r_hi)])
    return tuple(float(v) for v in (*pts.min(axis=0), *pts.max(axis=0)))


FLARES = tuple(_flare(_NODE_ANGLE[n] - 12.0, _NODE_ANGLE[n] + 2.0) for n in _ENTRY_NODES) + \
    tuple(_flare(_NODE_ANGLE[n] - 2.0, _NODE_ANGLE[n] + 12.0) for n in _EXIT_NODES)
"""Paved flares (x_min, y_min, x_max, y_max) [m] where the entries and exits meet the outer ring lane at highway-env's
66 degree kink: a car's outer corners sweep up to about 2 m beyond the ring's edge there, which no lane strip covers
(as the intersection's box). Each bounds the ring's apron (radius 25-28.5 m) over 14 degrees on the side of the joint
that the turn sweeps: after an entry, before an exit; the islands between an entry and its exit stay grass."""


def make_network():
    """highway-env 1.12.1's ``RoundaboutGenericEnv._make_road`` network with its defaults (radius 20 m, 2 lanes)."""
    from highway_env.road.lane import CircularLane, LineType, SineLane, StraightLane
    from highway_env.road.road import RoadNetwork

    center = [0, 0]
    alpha = ALPHA
    net = RoadNetwork()
    radii = [RADIUS + 4 * i for i in range(RING_LANES)]
    n, c, s = LineType.NONE, LineType.CONTINUOUS, LineType.STRIPED
    angles = [(90 - alpha, alpha), (alpha, -alpha), (-alpha, -90 + alpha), (-90 + alpha, -90 - alpha),
              (-90 - alpha, -180 + alpha), (-180 + alpha, -180 - alpha), (180 - alpha, 90 + alpha),
              (90 + alpha, 90 - alpha)]
    for lane in range(RING_LANES):
        if RING_LANES == 1:
            line_types = [c, c]
        elif lane == 0:
            line_types = [c, s]
        elif lane == RING_LANES - 1:
            line_types = [n, c]
        else:
            line_types = [n, s]
        for i in range(8):
            net.add_lane(NODES[i], NODES[i + 1],
                         CircularLane(center, radii[lane], np.deg2rad(angles[i][0]), np.deg2rad(angles[i][1]),
                                      clockwise=False, line_types=line_types, priority=RING_PRIORITY))
    outer_radius = radii[-1]

    def pt(angle_deg: float) -> list[float]:
        rad = np.deg2rad(angle_deg)
        return [outer_radius * np.cos(rad), outer_radius * np.sin(rad)]

    p_se, p_ex, p_ee, p_nx = pt(90 - alpha), pt(alpha), pt(-alpha), pt(-90 + alpha)
    p_ne, p_wx, p_we, p_sx = pt(-90 - alpha), pt(-180 + alpha), pt(180 - alpha), pt(90 + alpha)
    dev = max(100.0, 2 * outer_radius + 40.0)
    access = dev + 40.0
    # south entry / exit
    dy = dev / 2 - p_se[1]
    a = (p_se[0] - 2) / 2
    net.add_lane("ser", "ses", StraightLane([2, access], [2, dev / 2], line_types=(s, c)))
    net.add_lane("ses", "se", SineLane([2 + a, dev / 2], [2 + a, p_se[1]], a, np.pi / dy, -np.pi / 2,
                                       line_types=(c, c)))
    dy = dev / 2 - p_sx[1]
    a = (p_sx[0] + 2) / 2
    net.add_lane("sx", "sxs", SineLane([p_sx[0] - a, p_sx[1]], [p_sx[0] - a, dev / 2], a, np.pi / dy, -np.pi / 2,
                                       line_types=(c, c)))
    net.add_lane("sxs", "sxr", StraightLane([-2, dev / 2], [-2, access], line_types=(n, c)))
    # east entry / exit
    dx = dev / 2 - p_ee[0]
    a = (-2 - p_ee[1]) / 2
    net.add_lane("eer", "ees", StraightLane([access, -2], [dev / 2, -2], line_types=(s, c)))
    net.add_lane("ees", "ee", SineLane([dev / 2, -2 - a], [p_ee[0], -2 - a], a, np.pi / dx, -np.pi / 2,
                                       line_types=(c, c)))
    dx = dev / 2 - p_ex[0]
    a = (2 - p_ex[1]) / 2
    net.add_lane("ex", "exs", SineLane([p_ex[0], p_ex[1] + a], [dev / 2, p_ex[1] + a], a, np.pi / dx, -np.pi / 2,
                                       line_types=(c, c)))
    net.add_lane("exs", "exr", StraightLane([dev / 2, 2], [access, 2], line_types=(n, c)))
    # north entry / exit
    dy = p_ne[1] - (-dev / 2)
    a = (-2 - p_ne[0]) / 2
    net.add_lane("ner", "nes", StraightLane([-2, -access], [-2, -dev / 2], line_types=(s, c)))
    net.add_lane("nes", "ne", SineLane([-2 - a, -dev / 2], [-2 - a, p_ne[1]], a, np.pi / dy, -np.pi / 2,
                                       line_types=(c, c)))
    dy = p_nx[1] - (-dev / 2)
    a = (2 - p_nx[0]) / 2
    net.add_lane("nx", "nxs", SineLane([p_nx[0] + a, p_nx[1]], [p_nx[0] + a, -dev / 2], a, np.pi / dy, -np.pi / 2,
                                       line_types=(c, c)))
    net.add_lane("nxs", "nxr", StraightLane([2, -dev / 2], [2, -access], line_types=(n, c)))
    # west entry / exit
    dx = p_we[0] - (-dev / 2)
    a = (p_we[1] - 2) / 2
    net.add_lane("wer", "wes", StraightLane([-access, 2], [-dev / 2, 2], line_types=(s, c)))
    net.add_lane("wes", "we", SineLane([-dev / 2, 2 + a], [p_we[0], 2 + a], a, np.pi / dx, -np.pi / 2,
                                       line_types=(c, c)))
    dx = p_wx[0] - (-dev / 2)
    a = (p_wx[1] + 2) / 2
    net.add_lane("wx", "wxs", SineLane([p_wx[0], p_wx[1] - a], [-dev / 2, p_wx[1] - a], a, np.pi / dx, -np.pi / 2,
                                       line_types=(c, c)))
    net.add_lane("wxs", "wxr", StraightLane([-dev / 2, -2], [-access, -2], line_types=(n, c)))
    return net


def ring_lanes(net) -> frozenset:
    """The ring's lanes (every lane between two ring nodes): the roundabout's 'junction'."""
    ring = set(NODES)
    return frozenset((a, b, i) for a, tos in net.graph.items() for b, lanes in tos.items() for i in range(len(lanes))
                     if a in ring and b in ring)


def _roundabout_vehicle_class():
    from editwm_env.scenarios.world import TrafficVehicle

    class RoundaboutVehicle(TrafficVehicle):
        """highway-env's traffic of the roundabout (:class:`~editwm_env.scenarios.world.TrafficVehicle`: its
        ``IDMVehicle`` with the no-reversing floor), whose constant-speed prediction (what the ``RegulatedRoad``'s
        conflict test reads) works off a two-lane ring: highway-env 1.12.1's ``position_heading_along_route`` keeps
        the current lane id on a route step without one if the *current* road has that lane, so a vehicle on the
        outer ring lane (id 1) looks up lane 1 of its one-lane exit (``IndexError``). Here each such step gets the
        current id if *its* road has that lane, else 0 -- the rule highway-env means; on one-lane roads the same."""

        def predict_trajectory_constant_speed(self, times):
            graph = self.road.network.graph
            current = self.lane_index[2]
            route = [(a, b, i if i is not None else (current if current < len(graph[a][b]) else 0))
                     for a, b, i in (self.route or [self.lane_index])]
            s = self.lane.local_coordinates(self.position)[0]
            pos_heads = [self.road.network.position_heading_along_route(route, s + self.speed * t, 0,
                                                                         self.lane_index) for t in times]
            return tuple(zip(*pos_heads))

    RoundaboutVehicle.__module__ = __name__
    RoundaboutVehicle.__qualname__ = "RoundaboutVehicle"
    return RoundaboutVehicle


def __getattr__(name: str):  # RoundaboutVehicle: defined on first use, so that registering stays free of highway-env
    if name == "RoundaboutVehicle":
        cls = _roundabout_vehicle_class()
        globals()["RoundaboutVehicle"] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def spawn_traffic(world: SceneWorld, count: int, ego_s: float) -> None:
    """highway-env's ``RoundaboutGenericEnv._make_vehicles`` after the ego: ``count`` vehicles, each in up to 10
    tries on a random spawn lane and ring lane at a random position 7 m or more from every vehicle placed (the ego
    included), with a random exit road. Draws from ``world.np_random`` in highway-env's order."""
    cls = globals().get("RoundaboutVehicle") or __getattr__("RoundaboutVehicle")
    rng = world.np_random
    net = world.road.network
    ego_lane = net.get_lane(("ser", "ses", 0))
    spawned_points = [ego_lane.position(ego_s, 0.0)]
    for _ in range(count):
        for _ in range(10):
            a, b = SPAWN_LANES[rng.integers(0, len(SPAWN_LANES))]
            lane_id = (a, b, int(rng.integers(0, len(net.graph[a][b]))))
            lane = net.get_lane(lane_id)
            longitudinal = rng.uniform(5.0, max(5.0, lane.length - 5.0))
            candidate = lane.position(longitudinal, 0.0)
            if all(np.linalg.norm(candidate - p) >= 7.0 for p in spawned_points):
                vehicle = cls.make_on_lane(world.road, lane_id, longitudinal=longitudinal,
                                           speed=14.0 + rng.normal() * 2.0)
                vehicle.plan_route_to(TRAFFIC_DESTINATIONS[rng.integers(0, len(TRAFFIC_DESTINATIONS))])
                vehicle.randomize_behavior()
                world.road.vehicles.append(vehicle)
                spawned_points.append(candidate)
                break


def build_roundabout(world: SceneWorld) -> None:
    """highway-env's roundabout with its traffic; the ego on the south entry with a seeded exit."""
    from editwm_env.scenarios.regulation import EntryYieldRoad

    sc = world.scene
    net = make_network()
    # highway-env's RegulatedRoad (the ring's priority over the entries) with a yield that holds until the ring is
    # clear (editwm_env.scenarios.regulation), connected-lane neighbour search
    world.road = EntryYieldRoad(network=net, np_random=world.np_random, record_history=False,
                               neighbour_vehicles_connected_lanes=True)
    world.junction_lanes = ring_lanes(net)
    world.paved_areas = FLARES
    destination = list(DESTINATIONS)[int(world.np_random.integers(0, len(DESTINATIONS)))]
    ego_lane = ("ser", "ses", 0)
    ego_s = float(world.np_random.uniform(*EGO_START))
    path = net.shortest_path("ses", destination)
    route = [ego_lane] + [(path[i], path[i + 1], RING_LANES - 1 if path[i] in NODES and path[i + 1] in NODES else 0)
                          for i in range(len(path) - 1)]
    world.place_ego(ego_lane, ego_s, route=route)
    spawn_traffic(world, sc.vehicles, ego_s)


ROUNDABOUT = register_scenario(
    "roundabout", env_id="EditWM/Roundabout-v0", label=6, builder=build_roundabout,
    defaults={"lanes": 1, "vehicles": 5, "ego_speed": (7.0, 9.0), "traffic_speed": (12.0, 16.0), "speed_limit": 20.0,
              "expert_target_speed": 8.0, "duration": 15.0},
    expert_lane_change=False,
    description="highway-env's two-lane roundabout, the ego taking the first / second / third exit",
    # 'reactive' re-runs IDM / MOBIL without the traffic's routes round the ring
    forecasts=("expert", "exact"),
    # highway-env's roundabout: its lanes, its 14 +- 2 m/s traffic, its lanes' 20 m/s limit; the ego starts at EGO_START
    fixed=("lanes", "behind_fraction", "ego_start", "traffic_speed", "speed_limit"))
