"""'two_way': one lane each way; the ego may overtake on the oncoming lane, so its expert keeps its lane by
default (no MOBIL overtaking into oncoming traffic)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from editwm_env.scenarios.registry import register_scenario

if TYPE_CHECKING:
    from editwm_env.scenarios.world import SceneWorld

__all__ = ["build_two_way", "TWO_WAY"]


def build_two_way(world: SceneWorld) -> None:
    """One lane each way; the overtaking lane ("a", "b", 0) lies exactly on the oncoming lane ("b", "a", 0)."""
    # here, so that registering stays free of highway-env
    from highway_env.road.lane import LineType, StraightLane
    from highway_env.road.road import RoadNetwork

    from editwm_env.scenarios.world import LANE_WIDTH

    sc = world.scene
    length = 3000.0
    net = RoadNetwork()
    net.add_lane("a", "b", StraightLane([0, 0], [length, 0], line_types=(LineType.CONTINUOUS_LINE,
                                                                          LineType.STRIPED),
                                        speed_limit=sc.speed_limit))
    net.add_lane("a", "b", StraightLane([0, LANE_WIDTH], [length, LANE_WIDTH],
                                        line_types=(LineType.NONE, LineType.CONTINUOUS_LINE),
                                        speed_limit=sc.speed_limit))
    net.add_lane("b", "a", StraightLane([length, 0], [0, 0], line_types=(LineType.NONE, LineType.NONE),
                                        speed_limit=sc.speed_limit))
    world.road = world.make_road(net)
    ego_lane = ("a", "b", 1)
    ego_s = sc.ego_start
    world.place_ego(ego_lane, ego_s)
    n_same = sc.vehicles // 2
    world.populate([ego_lane], ego_lane, ego_s, n_same, lane_change=False)
    # oncoming traffic, loosely spaced from just ahead of the ego towards the far end so that it keeps coming
    # for the whole episode (s runs against world x)
    n_oncoming = sc.vehicles - n_same
    if n_oncoming:
        first = (length - ego_s - float(world.np_random.uniform(40.0, 120.0)), world.sample_speed())
        for s, speed in [first] + world.platoon(*first, 0, n_oncoming - 1, slack=(1.5, 4.0)):
            v = world.add_traffic(("b", "a", 0), s, speed, enable_lane_change=False)
            v.target_lane_index = ("b", "a", 0)


TWO_WAY = register_scenario("two_way", env_id="EditWM/TwoWay-v0", label=2, builder=build_two_way,
                            defaults={"lanes": 1}, expert_lane_change=False,
                            description="one lane each way, overtaking on the oncoming lane")
