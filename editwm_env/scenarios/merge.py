"""'merge': a straight highway (2 lanes by default) with an on-ramp joining from the right; the ramp ends at an
obstacle, and the ego drives the rightmost lane, which the ramp traffic merges into."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from editwm_env.scenarios.registry import register_scenario

if TYPE_CHECKING:
    from editwm_env.scenarios.world import SceneWorld

__all__ = ["build_merge", "MERGE"]


def build_merge(world: SceneWorld) -> None:
    """A straight highway with an on-ramp joining from the right; the ramp ends at an obstacle."""
    # here, so that registering stays free of highway-env
    from highway_env.road.lane import LineType, SineLane, StraightLane
    from highway_env.road.road import RoadNetwork
    from highway_env.vehicle.objects import Obstacle

    from editwm_env.scenarios.world import LANE_WIDTH

    sc = world.scene
    pre, converge, parallel, after = 350.0, 80.0, 80.0, 2000.0
    net = RoadNetwork()
    for a, b, start, length in (("a", "b", 0.0, pre + converge), ("b", "c", pre + converge, parallel),
                                ("c", "d", pre + converge + parallel, after)):
        RoadNetwork.straight_road_network(sc.lanes, start=start, length=length, nodes_str=(a, b),
                                          speed_limit=sc.speed_limit, net=net)
    amplitude = 3.25
    y_parallel = sc.lanes * LANE_WIDTH
    y_approach = y_parallel + 2 * amplitude
    c, s_, n = LineType.CONTINUOUS_LINE, LineType.STRIPED, LineType.NONE
    ljk = StraightLane([0, y_approach], [pre, y_approach], line_types=[c, c], forbidden=True,
                       speed_limit=sc.speed_limit)
    lkb = SineLane([pre, y_parallel + amplitude], [pre + converge, y_parallel + amplitude], amplitude,
                   2 * np.pi / (2 * converge), np.pi / 2, line_types=[c, c], forbidden=True,
                   speed_limit=sc.speed_limit)
    lbc = StraightLane([pre + converge, y_parallel], [pre + converge + parallel, y_parallel],
                       line_types=[s_, c], forbidden=True, speed_limit=sc.speed_limit)
    net.add_lane("j", "k", ljk)
    net.add_lane("k", "b", lkb)
    net.add_lane("b", "c", lbc)
    # the last highway lane's right line is striped where the ramp runs beside it
    net.get_lane(("b", "c", sc.lanes - 1)).line_types = [
        net.get_lane(("b", "c", sc.lanes - 1)).line_types[0], n]
    world.road = world.make_road(net)
    world.road.objects.append(Obstacle(world.road, lbc.position(parallel, 0)))

    lanes = [("a", "b", i) for i in range(sc.lanes)]
    ego_lane = lanes[-1]
    ego_s = float(world.np_random.uniform(pre - 150.0, pre - 90.0))  # reaches the merge after ~6-9 s
    world.place_ego(ego_lane, ego_s)
    n_ramp = min(max(sc.vehicles // 5, 1), sc.vehicles)
    world.populate(lanes, ego_lane, ego_s, sc.vehicles - n_ramp)
    first = (float(world.np_random.uniform(pre - 60.0, pre - 10.0)), float(world.np_random.uniform(15.0, 22.0)))
    for s, speed in [first] + world.platoon(*first, 0, n_ramp - 1):
        v = world.add_traffic(("j", "k", 0), min(s, pre - 10.0), speed)
        v.target_speed = sc.speed_limit


MERGE = register_scenario("merge", env_id="EditWM/Merge-v0", label=1, builder=build_merge,
                          defaults={"lanes": 2}, description="highway with an on-ramp merging from the right")
