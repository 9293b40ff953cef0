"""'highway': a straight multi-lane road (3 lanes by default), traffic ahead of and behind the ego in every lane."""

from __future__ import annotations

from typing import TYPE_CHECKING

from editwm_env.scenarios.registry import register_scenario

if TYPE_CHECKING:
    from editwm_env.scenarios.world import SceneWorld

__all__ = ["build_highway", "HIGHWAY"]


def build_highway(world: SceneWorld) -> None:
    """A 10 km straight road of ``scene.lanes`` lanes; the ego on a random lane at ``scene.ego_start`` [m]."""
    from highway_env.road.road import RoadNetwork  # here, so that registering stays free of highway-env

    sc = world.scene
    world.road = world.make_road(RoadNetwork.straight_road_network(sc.lanes, length=10000.0,
                                                                   speed_limit=sc.speed_limit))
    lanes = [("0", "1", i) for i in range(sc.lanes)]
    ego_lane = lanes[int(world.np_random.integers(sc.lanes))]
    ego_s = sc.ego_start
    world.place_ego(ego_lane, ego_s)
    world.populate(lanes, ego_lane, ego_s, sc.vehicles)


HIGHWAY = register_scenario("highway", env_id="EditWM/Highway-v0", label=0, builder=build_highway,
                            defaults={"lanes": 3}, description="straight multi-lane highway")
