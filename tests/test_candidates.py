"""editwm_env.core.candidates: the 96-plan road-aware lattice, on hand-built scenes with known geometry.

Scene: highway-env's straight road (lane i centred at world y = 4 i, 4 m wide, heading 0), so lane 0 is the
driver's *leftmost* lane (smallest world y) and, in the ego frame (x forward, y left), the lane to the left is at
y = +4 and the lane to the right at y = -4. Candidate index = 16 * lateral mode + profile.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from highway_env.road.road import RoadNetwork

from editwm_env.core.candidates import LATERAL_MODES, NUM_CANDIDATES, generate_candidates
from editwm_env.config import CandidateConfig, SceneConfig
from editwm_env.core.frames import pose_ego_to_world
from editwm_env.core.roadmap import RoadMap
from editwm_env.scenarios import SceneWorld
from editwm_env.core.scene import Boxes

CFG = CandidateConfig()
MODE = {name: i for i, name in enumerate(LATERAL_MODES)}
N_STOP = len(CFG.stop_decels)
STOPS = list(range(N_STOP))  # brake-to-stop profiles
KEEP_SPEED = N_STOP + CFG.speed_deltas.index(0.0)  # reach v0 + 0: constant speed
FOLLOW = 15  # the last profile: IDM behind the target lane's leader
TARGET_SPEED = 30.0
X0 = 200.0


def road(lanes: int = 3) -> tuple[RoadNetwork, RoadMap]:
    net = RoadNetwork.straight_road_network(lanes)
    return net, RoadMap.from_network(net)


def vehicles(*specs) -> Boxes:
    """Boxes of 5 x 2 m vehicles from (x, y, speed) world specs, heading 0."""
    if not specs:
        return Boxes.empty()
    a = np.array(specs, dtype=np.float64)
    m = len(a)
    return Boxes(a[:, :2], np.zeros(m), np.full(m, 5.0), np.full(m, 2.0), a[:, 2], np.zeros(m, dtype=np.int64))


def pool(lane: int, speed: float, dy: float = 0.0, dh: float = 0.0, boxes: Boxes | None = None,
         lanes: int = 3, accel: float = 0.0) -> np.ndarray:
    """The (96, 8, 3) candidates of an ego in ``lane`` at ``speed``, ``dy`` m to the world +y (the driver's right)
    of the lane centre with heading ``dh`` (world, clockwise)."""
    net, rm = road(lanes)
    idx = ("0", "1", lane)
    state = np.array([X0, 4.0 * lane + dy, dh, speed])
    return generate_candidates(CFG, rm, idx, net.side_lanes(idx), state, boxes or Boxes.empty(), TARGET_SPEED,
                               accel=accel)


def by_mode(c: np.ndarray) -> np.ndarray:
    return c.reshape(len(LATERAL_MODES), 16, 8, 3)


def with_origin(c: np.ndarray) -> np.ndarray:
    """(K, 9, 3) in float64: the current pose (0, 0, 0) followed by the 8 plan poses."""
    c = np.asarray(c, dtype=np.float64)
    return np.concatenate([np.zeros(c.shape[:-2] + (1, 3)), c], axis=-2)


def forward_steps(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per step of each plan (including the first from the current pose): the displacement along and across the
    previous pose's heading. Each (K, 8)."""
    p = with_origin(c)
    d = np.diff(p[..., :2], axis=-2)
    h = p[..., :-1, 2]
    along = d[..., 0] * np.cos(h) + d[..., 1] * np.sin(h)
    across = -d[..., 0] * np.sin(h) + d[..., 1] * np.cos(h)
    return along, across


def segment_speeds(c: np.ndarray) -> np.ndarray:
    """(..., 8) average speed of each 0.5 s step [m/s]."""
    return np.linalg.norm(np.diff(with_origin(c)[..., :2], axis=-2), axis=-1) / 0.5


STATES = [  # (lane, speed, dy, dh, accel)
    (1, 25.0, 0.0, 0.0, 0.0),
    (0, 12.0, 0.0, 0.0, 0.0),
    (2, 33.0, 0.0, 0.0, 1.0),
    (1, 3.0, 0.7, 0.05, -2.0),
    (1, 22.0, -1.5, -0.08, 0.0),  # half way through a lane change to the left
    (1, 0.0, 0.0, 0.0, 0.0),
    (2, 0.0, -1.2, -0.1, 0.0),  # stopped mid-lane-change, turned to the left
]


# -- basics -------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("lane, speed, dy, dh, accel", STATES)
def test_shape_dtype_finite(lane, speed, dy, dh, accel):
    c = pool(lane, speed, dy, dh, vehicles((X0 + 40, 4.0 * lane, 20.0)), accel=accel)
    assert c.shape == (NUM_CANDIDATES, 8, 3) == (96, 8, 3)
    assert c.dtype == np.float32
    assert np.all(np.isfinite(c))


def test_deterministic_and_inputs_untouched():
    boxes = vehicles((X0 + 30, 4.0, 12.0), (X0 + 50, 0.0, 28.0), (X0 - 20, 8.0, 30.0))
    before = [a.copy() for a in (boxes.xy, boxes.heading, boxes.speed)]
    a = pool(1, 24.0, 0.3, 0.02, boxes)
    b = pool(1, 24.0, 0.3, 0.02, boxes)
    np.testing.assert_array_equal(a, b)
    for x, y in zip(before, (boxes.xy, boxes.heading, boxes.speed)):
        np.testing.assert_array_equal(x, y)
    # and it depends on the state: another speed gives another pool
    assert not np.array_equal(a, pool(1, 20.0, 0.3, 0.02, boxes))


@pytest.mark.parametrize("lane, speed, dy, dh, accel", STATES)
def test_never_reverses(lane, speed, dy, dh, accel):
    c = pool(lane, speed, dy, dh, vehicles((X0 + 25, 4.0 * lane, 5.0)), accel=accel)
    along, _ = forward_steps(c)
    assert along.min() >= -1e-6, f"plan {np.unravel_index(along.argmin(), along.shape)} moves backwards"


def test_never_reverses_on_the_merge_ramp():
    world = SceneWorld(SceneConfig(scenario="merge", lanes=2, vehicles=0))
    net = world.road.network
    rm = RoadMap.from_network(net)
    for idx, s in ((("k", "b", 0), 10.0), (("k", "b", 0), 40.0), (("b", "c", 2), 5.0), (("a", "b", 1), 200.0)):
        lane = net.get_lane(idx)
        for speed in (0.0, 8.0, 25.0):
            state = np.array([*lane.position(s, 0.3), lane.heading_at(s), speed])
            c = generate_candidates(CFG, rm, idx, net.side_lanes(idx), state, Boxes.empty(), TARGET_SPEED)
            assert np.all(np.isfinite(c))
            along, _ = forward_steps(c)
            assert along.min() >= -1e-6, (idx, s, speed)
    world.close()


# -- lateral modes ------------------------------------------------------------------------------------------------
def test_keep_lane_and_hold_on_the_centreline():
    m = by_mode(pool(1, 25.0))
    np.testing.assert_allclose(m[MODE["keep"], ..., 1], 0.0, atol=1e-3)
    np.testing.assert_allclose(m[MODE["hold"], ..., 1], 0.0, atol=1e-3)
    np.testing.assert_allclose(m[MODE["keep"], ..., 2], 0.0, atol=1e-3)


def test_keep_lane_recentres_and_hold_keeps_the_offset():
    # the ego drives 0.6 m right of the centre (world +y), heading along the lane: the centre is at ego y = +0.6
    m = by_mode(pool(1, 10.0, dy=0.6))
    keep_end = m[MODE["keep"], KEEP_SPEED, -1]
    assert keep_end[1] == pytest.approx(0.6, abs=1e-3)
    assert keep_end[0] == pytest.approx(40.0, abs=0.05)  # 4 s at 10 m/s
    np.testing.assert_allclose(m[MODE["hold"], ..., 1], 0.0, atol=1e-3)


def test_left_and_right_lane_changes_from_the_middle_lane():
    m = by_mode(pool(1, 25.0))
    # fast changes at constant speed end in the middle of the adjacent lane: left is +y in the ego frame
    left, right = m[MODE["left_fast"], KEEP_SPEED, -1], m[MODE["right_fast"], KEEP_SPEED, -1]
    assert left[1] == pytest.approx(4.0, abs=0.05) and left[2] == pytest.approx(0.0, abs=1e-3)
    assert right[1] == pytest.approx(-4.0, abs=0.05) and right[2] == pytest.approx(0.0, abs=1e-3)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        for speed_mode in ("fast", "slow"):
            y = sign * with_origin(m[MODE[f"{side}_{speed_mode}"]])[..., 1]  # (16, 9)
            assert np.all(np.diff(y, axis=-1) >= -1e-4), f"{side}_{speed_mode} wiggles back"
            assert np.all(y <= 4.0 + 1e-3)
        # the slow change is, at every pose, no further across than the fast one
        fast = sign * m[MODE[f"{side}_fast"], KEEP_SPEED, :, 1]
        slow = sign * m[MODE[f"{side}_slow"], KEEP_SPEED, :, 1]
        assert np.all(slow <= fast + 1e-4) and slow[-1] > 1.0


@pytest.mark.parametrize("lane, lanes, left_exists, right_exists", [
    (0, 3, False, True), (2, 3, True, False), (0, 1, False, False), (0, 2, False, True), (1, 2, True, False),
])
def test_no_lane_change_into_a_lane_that_does_not_exist(lane, lanes, left_exists, right_exists):
    c = pool(lane, 25.0, lanes=lanes)
    y = c[..., 1]
    if left_exists:
        assert np.isclose(y[:, -1], 4.0, atol=0.05).any()
    else:
        assert y.max() <= 1.0, f"a plan goes {y.max():.2f} m to the left where there is no lane"
    if right_exists:
        assert np.isclose(y[:, -1], -4.0, atol=0.05).any()
    else:
        assert y.min() >= -1.0, f"a plan goes {-y.min():.2f} m to the right where there is no lane"


# -- longitudinal profiles ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("speed", [12.0, 25.0])
def test_brake_to_stop(speed):
    m = by_mode(pool(1, speed))
    stops = m[MODE["keep"], STOPS]  # (4, 8, 3)
    v = segment_speeds(stops)  # (4, 8)
    assert np.all(np.diff(v, axis=-1) <= 1e-3), "a brake profile speeds up again"
    assert np.all(v[:, 0] < speed + 1e-3)
    stopped = np.linalg.norm(stops[:, -1, :2] - stops[:, -2, :2], axis=-1) < 1e-3  # last two poses coincide
    assert stopped.any(), f"no plan stops within 4 s from {speed} m/s"
    # no plan can stop shorter than the hardest braking allows: v0^2 / (2 max decel)
    assert stops[stopped, -1, 0].min() >= speed**2 / (2 * max(CFG.stop_decels)) - 1e-3
    assert np.all(stops[stopped, -1, 0] > 0.0)


def test_accelerating_plans_up_to_the_speed_cap():
    v = segment_speeds(by_mode(pool(1, 25.0))[MODE["keep"]])  # (16, 8)
    assert (v[:, -1] > 25.0 + 2.0).any(), "no accelerating plan"
    assert (v[:, -1] < 25.0 - 2.0).any(), "no slowing plan"
    assert v[KEEP_SPEED] == pytest.approx(np.full(8, 25.0), abs=1e-3)
    fast = segment_speeds(pool(1, 34.0))
    assert fast.max() <= CFG.max_speed + 1e-3


@pytest.mark.parametrize("gap, leader_v", [(30.0, 10.0), (40.0, 15.0), (60.0, 18.0)])
def test_follow_slows_behind_a_slow_leader(gap, leader_v):
    """Ego at 25 m/s, a leader ``gap`` m ahead (centre to centre) at ``leader_v`` in the same lane."""
    leader_x, v0 = X0 + gap, 25.0
    free = by_mode(pool(1, v0))[MODE["keep"], FOLLOW]
    m = by_mode(pool(1, v0, boxes=vehicles((leader_x, 4.0, leader_v))))[MODE["keep"]]
    slow = m[FOLLOW]
    assert segment_speeds(free)[-1] > v0  # no leader: towards the 30 m/s target
    assert segment_speeds(slow)[-1] < v0 - 5.0
    # staying behind the leader is possible (the hardest brake-to-stop plan does) ...
    leader_ego_x = leader_x - X0 + leader_v * np.arange(1, 9) * 0.5  # the leader keeps its speed
    bumper_gap = lambda plan: (leader_ego_x - 2.5) - (plan[:, 0] + 2.5)  # noqa: E731  (8,) [m]
    assert bumper_gap(m[0]).min() > 0.0
    # ... and the plan that follows this leader does too, at every pose
    assert bumper_gap(slow).min() > 0.0, f"the follow plan runs into its leader: gaps {bumper_gap(slow).round(2)} m"
    # a vehicle behind, or in another lane, is not a leader of this lane
    others = vehicles((X0 - 20.0, 4.0, 10.0), (X0 + gap, 0.0, 10.0))
    np.testing.assert_allclose(by_mode(pool(1, v0, boxes=others))[MODE["keep"], FOLLOW], free, atol=1e-5)


def test_follow_uses_the_leader_of_the_target_lane():
    v0 = 25.0
    free = by_mode(pool(1, v0))
    left_leader = by_mode(pool(1, v0, boxes=vehicles((X0 + 30.0, 0.0, 10.0))))  # lane 0 is the left lane
    assert segment_speeds(left_leader[MODE["left_fast"], FOLLOW])[-1] < segment_speeds(
        free[MODE["left_fast"], FOLLOW])[-1] - 5.0
    np.testing.assert_allclose(left_leader[MODE["right_fast"], FOLLOW], free[MODE["right_fast"], FOLLOW], atol=1e-5)


# -- standing still -----------------------------------------------------------------------------------------------
STANDING = [(0.0, 0.0), (-1.2, -0.1), (0.9, 0.08)]  # (dy, dh): on the centre; stopped mid-lane-change


@pytest.mark.parametrize("dy, dh", STANDING)
def test_at_speed_zero(dy, dh):
    c = pool(1, 0.0, dy, dh)
    assert np.all(np.isfinite(c))
    m = by_mode(c)
    # braking / slowing profiles stand still, in every lateral mode (no sideways move on the spot)
    np.testing.assert_allclose(m[:, :KEEP_SPEED + 1, :, :2], 0.0, atol=1e-5)
    # wherever a plan does not move forward, it does not move sideways either
    along, across = forward_steps(c)
    standing = along < 1e-6
    assert standing.any()
    assert np.all(np.abs(across[standing]) < 1e-6)
    # and some plans do drive off
    assert (c[:, -1, 0] > 1.0).any()


@pytest.mark.parametrize("dy, dh", STANDING)
def test_standing_plans_do_not_turn_on_the_spot(dy, dh):
    # a car that does not move cannot change its heading: a pose that has not moved keeps the previous heading
    c = pool(1, 0.0, dy, dh)
    along, _ = forward_steps(c)
    turn = np.abs(np.diff(with_origin(c)[..., 2], axis=-1))  # (96, 8) heading change per step [rad]
    standing = along < 1e-6
    bad = np.argwhere(standing & (turn > 1e-6))
    assert len(bad) == 0, (
        f"{len(bad)} standing poses turn, e.g. candidate {bad[0][0]} ({LATERAL_MODES[bad[0][0] // 16]}) by "
        f"{turn[tuple(bad[0])]:.3f} rad at pose {bad[0][1]}"
    )


# -- lateral_replan: how a plan re-made in mid-change starts its lateral move ----------------------------------------
CONTINUE = dataclasses.replace(CFG, lateral_replan="continue")


def _middle_lane(cfg: CandidateConfig, state: np.ndarray, yaw_rate: float = 0.0) -> np.ndarray:
    net, rm = road(3)
    idx = ("0", "1", 1)
    return generate_candidates(cfg, rm, idx, net.side_lanes(idx), state, Boxes.empty(), TARGET_SPEED,
                               yaw_rate=yaw_rate).astype(np.float64)


def test_continue_takes_the_time_the_remaining_offset_needs():
    # half-way to the left lane (2 of its 4 m), heading along the lane, 20 m/s: the fast change (3 s for a whole
    # lane) takes 3 s x sqrt(2 / 4) = 2.12 s = 42.4 m, so at 2.5 s (50 m) it is on the left lane's centre (ego y = +2)
    state = np.array([X0, 2.0, 0.0, 20.0])
    cont = by_mode(_middle_lane(CONTINUE, state))[MODE["left_fast"], KEEP_SPEED]
    restart = by_mode(_middle_lane(CFG, state))[MODE["left_fast"], KEEP_SPEED]
    assert cont[3, 1] < 2.0 - 1e-3 and cont[3, 0] == pytest.approx(40.0, abs=1e-3)  # pose 4, 2 s: not there yet
    assert cont[4, 1] == pytest.approx(2.0, abs=1e-4)
    assert restart[4, 1] < 1.95  # restart spreads the 2 m over the whole 3 s (60 m) again
    # from the lane centre nothing differs: the whole offset remains, and no yaw rate
    centre = np.array([X0, 4.0, 0.0, 20.0])
    np.testing.assert_array_equal(_middle_lane(CONTINUE, centre), _middle_lane(CFG, centre))


def test_continue_keeps_closer_to_the_plan_it_continues_and_restart_ignores_the_yaw_rate():
    v = 25.0
    start = np.array([X0, 4.0, 0.0, v])
    first = pose_ego_to_world(_middle_lane(CONTINUE, start)[16 * MODE["left_fast"] + KEEP_SPEED], start[:2], 0.0)
    now = np.array([first[0, 0], first[0, 1], first[0, 2], v])  # 0.5 s along it
    yaw_rate = (first[1, 2] - start[2]) / 1.0  # central difference over its poses at 0 and 1 s
    lag = {}
    for name, cfg in (("restart", CFG), ("continue", CONTINUE)):
        plans = _middle_lane(cfg, now, yaw_rate)
        again = pose_ego_to_world(plans[16 * MODE["left_fast"] + KEEP_SPEED], now[:2], now[2])
        lag[name] = np.abs(again[:-1, 1] - first[1:, 1]).max()  # against the first plan at the same times
        if name == "restart":
            np.testing.assert_array_equal(plans, _middle_lane(cfg, now, 0.0))
    assert lag["continue"] < 0.6 * lag["restart"], lag
