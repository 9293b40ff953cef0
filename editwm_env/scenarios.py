"""highway-env scenes with traffic ahead of *and* behind the ego.

Each scene is a small :class:`highway_env.envs.common.abstract.AbstractEnv` subclass that only builds the road
network and places vehicles; highway-env's road network, ``IDMVehicle`` (IDM + MOBIL) traffic and collision
handling do the rest. The EditWM environment owns the simulation loop, so highway-env's own ``step``,
observation and reward are never used.
"""

from __future__ import annotations

import numpy as np
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.road.lane import LineType, SineLane, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Obstacle

from editwm_env.config import SceneConfig, highway_config

__all__ = ["EgoVehicle", "TrafficVehicle", "SceneWorld", "make_world"]

LANE_WIDTH = StraightLane.DEFAULT_WIDTH  # [m]


class EgoVehicle(Vehicle):
    """The ego: highway-env's kinematic bicycle, commanded every sub-step by the tracker; never reverses."""

    def step(self, dt: float) -> None:
        super().step(dt)
        if self.speed < 0.0:  # highway-env's Vehicle allows reversing down to -40 m/s; a car on a highway does not
            self.speed = 0.0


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


class SceneWorld(AbstractEnv):
    """A highway-env world built from a :class:`SceneConfig`. ``scene`` must be set before ``reset``."""

    scene: SceneConfig

    def __init__(self, scene: SceneConfig) -> None:
        self.scene = scene
        self.ego: EgoVehicle | None = None
        super().__init__(config=highway_config(scene))

    # -- AbstractEnv hooks ----------------------------------------------------------------------------------------
    def _reset(self) -> None:
        builder = {"highway": self._build_highway, "merge": self._build_merge, "two_way": self._build_two_way}
        builder[self.scene.scenario]()

    def _is_terminated(self) -> bool:  # not used: the EditWM env decides
        return False

    def _is_truncated(self) -> bool:
        return False

    def _reward(self, action) -> float:
        return 0.0

    # -- helpers --------------------------------------------------------------------------------------------------
    def _road(self, net: RoadNetwork) -> Road:
        # connected-lane neighbour search (highway-env >= 1.12): without it, drivers are blind to vehicles on the
        # next / previous segment of their lane, which makes MOBIL cut in unsafely at the merge's segment joints
        return Road(network=net, np_random=self.np_random, record_history=False,
                    neighbour_vehicles_connected_lanes=True)

    def _place_ego(self, lane_index, s: float) -> None:
        lane = self.road.network.get_lane(lane_index)
        lo, hi = self.scene.ego_speed
        ego = EgoVehicle(self.road, lane.position(s, 0.0), lane.heading_at(s), float(self.np_random.uniform(lo, hi)))
        # what other drivers' IDM/MOBIL assume the ego wants (highway-env reads `target_speed` off any vehicle)
        ego.target_speed = self.scene.expert_target_speed
        self.road.vehicles.append(ego)
        self.ego = ego
        self.vehicle = ego

    def _traffic(self, lane_index, s: float, speed: float, enable_lane_change: bool = True) -> TrafficVehicle:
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

    def _spawn_positions(self, lanes: list, count: int, lo: float, hi: float, taken: dict) -> list:
        """Up to ``count`` (lane_index, s) with s in [lo, hi], at least ``min_gap`` from anything in that lane."""
        out = []
        gap = self.scene.min_gap
        for _ in range(count):
            for _try in range(30):
                lane = lanes[int(self.np_random.integers(len(lanes)))]
                s = float(self.np_random.uniform(lo, hi))
                if all(abs(s - t) >= gap for t in taken.setdefault(lane, [])):
                    taken[lane].append(s)
                    out.append((lane, s))
                    break
        return out

    def _speed(self) -> float:
        lo, hi = self.scene.traffic_speed
        return float(self.np_random.uniform(lo, hi))

    def _populate_range(self, lanes: list, count: int, lo: float, hi: float, lane_change: bool = True) -> None:
        """``count`` vehicles over ``lanes`` with s in [lo, hi], no ego among them."""
        spots = self._spawn_positions(lanes, count, lo, hi, {})
        self._add_traffic(lanes, spots, None, None, lane_change)

    def _populate(self, lanes: list, ego_lane, ego_s: float, count: int, lane_change: bool = True) -> None:
        """``count`` vehicles over ``lanes``, ``behind_fraction`` of them behind the ego."""
        taken = {ego_lane: [ego_s]}
        n_behind = int(round(count * self.scene.behind_fraction))
        spots = self._spawn_positions(lanes, n_behind, max(ego_s - self.scene.spawn_behind, 0.0), ego_s, taken)
        spots += self._spawn_positions(lanes, count - n_behind, ego_s, ego_s + self.scene.spawn_ahead, taken)
        self._add_traffic(lanes, spots, ego_lane, ego_s, lane_change)

    def _add_traffic(self, lanes: list, spots: list, ego_lane, ego_s, lane_change: bool) -> None:
        speeds = {spot: self._speed() for spot in spots}
        # no spawn in a state IDM cannot brake out of: a follower starts at most (gap - 10 m) / 2 s faster than
        # its leader (the ego included)
        for lane in lanes:
            chain = sorted([(s, spot) for spot in spots if spot[0] == lane for s in [spot[1]]], reverse=True)
            lead_s, lead_v = (ego_s, self.ego.speed) if ego_lane is not None and lane == ego_lane else (None, None)
            ahead = [(s, spot) for s, spot in chain if lead_s is None or s > lead_s]
            behind = [(s, spot) for s, spot in chain if lead_s is not None and s <= lead_s]
            for group, start in ((ahead, (None, None)), (behind, (lead_s, lead_v))):
                ls, lv = start
                for s, spot in group:
                    if ls is not None:
                        speeds[spot] = float(min(speeds[spot], lv + max(ls - s - 10.0, 0.0) / 2.0))
                    ls, lv = s, speeds[spot]
        for lane_index, s in sorted(spots, key=lambda p: (p[1], p[0])):
            self._traffic(lane_index, s, speeds[(lane_index, s)], lane_change)

    # -- scenes ---------------------------------------------------------------------------------------------------
    def _build_highway(self) -> None:
        sc = self.scene
        self.road = self._road(RoadNetwork.straight_road_network(sc.lanes, length=10000.0, speed_limit=sc.speed_limit))
        lanes = [("0", "1", i) for i in range(sc.lanes)]
        ego_lane = lanes[int(self.np_random.integers(sc.lanes))]
        ego_s = sc.spawn_behind + 20.0
        self._place_ego(ego_lane, ego_s)
        self._populate(lanes, ego_lane, ego_s, sc.vehicles)

    def _build_merge(self) -> None:
        """A straight highway with an on-ramp joining from the right; the ramp ends at an obstacle."""
        sc = self.scene
        pre, converge, parallel, after = 150.0, 80.0, 80.0, 2000.0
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
        self.road = self._road(net)
        self.road.objects.append(Obstacle(self.road, lbc.position(parallel, 0)))

        lanes = [("a", "b", i) for i in range(sc.lanes)]
        ego_lane = lanes[-1]
        ego_s = float(self.np_random.uniform(60.0, 110.0))
        self._place_ego(ego_lane, ego_s)
        n_ramp = min(max(sc.vehicles // 5, 1), sc.vehicles)
        self._populate(lanes, ego_lane, ego_s, sc.vehicles - n_ramp)
        taken: dict = {}
        for lane_index, s in self._spawn_positions([("j", "k", 0)], n_ramp, 10.0, pre - 10.0, taken):
            v = self._traffic(lane_index, s, float(self.np_random.uniform(15.0, 22.0)))
            v.target_speed = sc.speed_limit

    def _build_two_way(self) -> None:
        """One lane each way; the overtaking lane ("a", "b", 0) lies exactly on the oncoming lane ("b", "a", 0)."""
        sc = self.scene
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
        self.road = self._road(net)
        ego_lane = ("a", "b", 1)
        ego_s = sc.spawn_behind + 20.0
        self._place_ego(ego_lane, ego_s)
        n_same = sc.vehicles // 2
        self._populate([ego_lane], ego_lane, ego_s, n_same, lane_change=False)
        # oncoming traffic, spread far ahead so that it keeps coming for the whole episode (s runs against x)
        far = ego_s + sc.spawn_ahead + 2.0 * sc.duration * sc.traffic_speed[1]
        self._populate_range([("b", "a", 0)], sc.vehicles - n_same, length - far, length - ego_s, lane_change=False)


def make_world(scene: SceneConfig) -> SceneWorld:
    return SceneWorld(scene)
