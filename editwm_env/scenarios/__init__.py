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


def _safe_speed_margin(gap: float, braking: float = 2.0, jam: float = 10.0) -> float:
    """How much faster than its leader a vehicle ``gap`` m behind (centre to centre) may start [m/s]."""
    return float(np.sqrt(2.0 * braking * max(gap - jam, 0.0)))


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

    def _speed(self) -> float:
        lo, hi = self.scene.traffic_speed
        return float(self.np_random.uniform(lo, hi))

    def _spacing(self, v_follower: float, v_leader: float, slack: tuple[float, float] = (1.2, 2.0)) -> float:
        """Centre-to-centre spawn distance of a follower behind a leader: IDM's desired gap
        s* = s0 + v T + v dv / (2 sqrt(a b)) (highway-env's IDMVehicle constants) times a random slack, plus a
        vehicle length -- so nobody starts in a state IDM has to brake out of."""
        s0, T, a, b = IDMVehicle.DISTANCE_WANTED, IDMVehicle.TIME_WANTED, IDMVehicle.COMFORT_ACC_MAX, \
            -IDMVehicle.COMFORT_ACC_MIN
        s_star = s0 + v_follower * T + v_follower * max(v_follower - v_leader, 0.0) / (2.0 * np.sqrt(a * b))
        return s_star * float(self.np_random.uniform(*slack)) + Vehicle.LENGTH

    def _platoon(self, anchor_s: float, anchor_v: float, n_ahead: int, n_behind: int,
                 slack: tuple[float, float] = (1.2, 2.0), min_s: float = 10.0) -> list[tuple[float, float]]:
        """(s, speed) of ``n_ahead`` vehicles ahead of and ``n_behind`` behind an anchor at (anchor_s, anchor_v),
        each at an IDM-consistent distance from its neighbour. Vehicles that would start before ``min_s`` (off the
        start of the road) join the front of the platoon instead, so the count is always met."""
        behind = []
        s, v = anchor_s, anchor_v
        for _ in range(n_behind):
            v_follow = self._speed()
            s_follow = s - self._spacing(v_follow, v, slack)
            if s_follow < min_s:
                n_ahead += n_behind - len(behind)
                break
            s, v = s_follow, v_follow
            behind.append((s, v))
        ahead = []
        s, v = anchor_s, anchor_v
        for _ in range(n_ahead):
            v_lead = self._speed()
            s, v = s + self._spacing(v, v_lead, slack), v_lead
            ahead.append((s, v))
        return ahead + behind

    def _populate(self, lanes: list, ego_lane, ego_s: float, count: int, lane_change: bool = True) -> None:
        """``count`` vehicles over ``lanes``, about ``behind_fraction`` of them behind the ego, in platoons with
        IDM-consistent spacing (the ego is part of its lane's platoon)."""
        per_lane = {lane: [0, 0] for lane in lanes}  # [ahead, behind]
        for _ in range(count):
            lane = lanes[int(self.np_random.integers(len(lanes)))]
            per_lane[lane][int(self.np_random.random() < self.scene.behind_fraction)] += 1
        for lane in lanes:
            n_ahead, n_behind = per_lane[lane]
            if lane == ego_lane:
                spots = self._platoon(ego_s, self.ego.speed, n_ahead, n_behind)
            elif n_ahead + n_behind:
                first = (max(ego_s + float(self.np_random.uniform(-30.0, 30.0)), 10.0), self._speed())
                n_ahead, first_is_ahead = (n_ahead - 1, True) if n_ahead else (n_ahead, False)
                n_behind -= 0 if first_is_ahead else 1
                spots = [first] + self._platoon(*first, n_ahead, n_behind)
            else:
                spots = []
            for s, v in spots:
                self._traffic(lane, s, v, lane_change)

    # -- scenes ---------------------------------------------------------------------------------------------------
    def _build_highway(self) -> None:
        sc = self.scene
        self.road = self._road(RoadNetwork.straight_road_network(sc.lanes, length=10000.0, speed_limit=sc.speed_limit))
        lanes = [("0", "1", i) for i in range(sc.lanes)]
        ego_lane = lanes[int(self.np_random.integers(sc.lanes))]
        ego_s = sc.ego_start
        self._place_ego(ego_lane, ego_s)
        self._populate(lanes, ego_lane, ego_s, sc.vehicles)

    def _build_merge(self) -> None:
        """A straight highway with an on-ramp joining from the right; the ramp ends at an obstacle."""
        sc = self.scene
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
        self.road = self._road(net)
        self.road.objects.append(Obstacle(self.road, lbc.position(parallel, 0)))

        lanes = [("a", "b", i) for i in range(sc.lanes)]
        ego_lane = lanes[-1]
        ego_s = float(self.np_random.uniform(pre - 150.0, pre - 90.0))  # reaches the merge after ~6-9 s
        self._place_ego(ego_lane, ego_s)
        n_ramp = min(max(sc.vehicles // 5, 1), sc.vehicles)
        self._populate(lanes, ego_lane, ego_s, sc.vehicles - n_ramp)
        first = (float(self.np_random.uniform(pre - 60.0, pre - 10.0)), float(self.np_random.uniform(15.0, 22.0)))
        for s, speed in [first] + self._platoon(*first, 0, n_ramp - 1):
            v = self._traffic(("j", "k", 0), min(s, pre - 10.0), speed)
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
        ego_s = sc.ego_start
        self._place_ego(ego_lane, ego_s)
        n_same = sc.vehicles // 2
        self._populate([ego_lane], ego_lane, ego_s, n_same, lane_change=False)
        # oncoming traffic, loosely spaced from just ahead of the ego towards the far end so that it keeps coming
        # for the whole episode (s runs against world x)
        n_oncoming = sc.vehicles - n_same
        if n_oncoming:
            first = (length - ego_s - float(self.np_random.uniform(40.0, 120.0)), self._speed())
            for s, speed in [first] + self._platoon(*first, 0, n_oncoming - 1, slack=(1.5, 4.0)):
                v = self._traffic(("b", "a", 0), s, speed, enable_lane_change=False)
                v.target_lane_index = ("b", "a", 0)


def make_world(scene: SceneConfig) -> SceneWorld:
    return SceneWorld(scene)
