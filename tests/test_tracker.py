"""editwm_env.core.tracker: plan densification, the tracker and the bicycle model, against hand-computed answers.

Everything is in highway-env's world frame; a state is (x, y, heading, speed). Plans are (K, 8, 3) poses at
0.5 .. 4.0 s; dense references and rollouts have 41 states at 10 Hz, so plan pose j is dense index 5 (j + 1).
"""

from __future__ import annotations

import numpy as np
import pytest

from editwm_env.core.frames import pose_world_to_ego
from editwm_env.scenarios import EgoVehicle
from editwm_env.core.tracker import (
    DENSE_STEPS,
    PLAN_STEPS,
    SIM_DT,
    TrackerConfig,
    bicycle_step,
    control,
    densify_plan,
    limit_jerk,
    rollout,
)

CFG = TrackerConfig()
T_PLAN = np.arange(1, PLAN_STEPS + 1) * 0.5  # (8,) [s]
KNOTS = np.arange(1, PLAN_STEPS + 1) * 5  # dense index of each plan pose


def straight_plan(x0: float, y0: float, heading: float, speed: float) -> np.ndarray:
    """(1, 8, 3) world plan driving straight along ``heading`` at constant ``speed``."""
    d = speed * T_PLAN
    return np.stack([x0 + d * np.cos(heading), y0 + d * np.sin(heading), np.full(8, heading)], axis=-1)[None]


def lane_change_plan(speed: float, offset: float, duration: float = 4.0) -> np.ndarray:
    """(1, 8, 3) plan at constant forward speed with a quintic lateral move of ``offset`` over ``duration``."""
    u = np.clip(T_PLAN / duration, 0.0, 1.0)
    y = offset * (10 * u**3 - 15 * u**4 + 6 * u**5)
    dy_dt = offset * (30 * u**2 - 60 * u**3 + 30 * u**4) / duration
    return np.stack([speed * T_PLAN, y, np.arctan2(dy_dt, speed)], axis=-1)[None]


def brake_plan(v0: float, decel: float) -> np.ndarray:
    """(1, 8, 3) straight plan braking at ``decel`` from ``v0`` to a stop at v0^2 / (2 decel), then standing."""
    t = np.minimum(T_PLAN, v0 / decel)
    s = v0 * t - 0.5 * decel * t**2
    return np.stack([s, np.zeros(8), np.zeros(8)], axis=-1)[None]


# -- straight, lane change, stop ----------------------------------------------------------------------------------
@pytest.mark.parametrize("heading", [0.0, 0.4, -2.5])
@pytest.mark.parametrize("speed", [5.0, 25.0])
def test_straight_constant_speed_stays_on_the_line(heading, speed):
    x0, y0 = 100.0, -3.0
    ref = densify_plan(straight_plan(x0, y0, heading, speed), np.array([x0, y0, heading]), speed)
    states, accel, steer = rollout(CFG, np.array([[x0, y0, heading, speed]]), ref)
    assert states.shape == (1, DENSE_STEPS, 4) and accel.shape == steer.shape == (1, DENSE_STEPS - 1)
    d = states[0, :, :2] - [x0, y0]
    along = d @ [np.cos(heading), np.sin(heading)]
    lateral = d @ [-np.sin(heading), np.cos(heading)]
    np.testing.assert_allclose(lateral, 0.0, atol=1e-6)
    np.testing.assert_allclose(states[0, :, 3], speed, atol=1e-6)
    np.testing.assert_allclose(along, speed * np.arange(DENSE_STEPS) * SIM_DT, atol=1e-6)
    np.testing.assert_allclose(states[0, :, 2], heading, atol=1e-9)


@pytest.mark.parametrize("speed", [20.0, 25.0, 30.0])
@pytest.mark.parametrize("offset", [4.0, -4.0])
def test_lane_change_tracked_within_30_cm(speed, offset):
    plan = lane_change_plan(speed, offset)
    ref = densify_plan(plan, np.zeros(3), speed)
    states, _, _ = rollout(CFG, np.array([[0.0, 0.0, 0.0, speed]]), ref)
    err = np.linalg.norm(states[0, KNOTS, :2] - plan[0, :, :2], axis=-1)  # (8,)
    assert err.max() < 0.3, f"tracking error {err.round(3)} m at the 8 waypoints"
    assert states[0, -1, 1] == pytest.approx(offset, abs=0.3)


@pytest.mark.parametrize("v0, decel", [(20.0, 5.0), (15.0, 5.0), (25.0, 8.0), (10.0, 3.0)])
def test_brake_to_stop_stops_at_the_planned_point(v0, decel):
    plan = brake_plan(v0, decel)
    stop_x = v0**2 / (2 * decel)
    assert plan[0, -1, 0] == pytest.approx(stop_x)
    ref = densify_plan(plan, np.zeros(3), v0)
    states, _, _ = rollout(CFG, np.array([[0.0, 0.0, 0.0, v0]]), ref)
    x, v = states[0, :, 0], states[0, :, 3]
    assert v[-1] < 0.2
    assert abs(x[-1] - stop_x) < 0.5
    assert np.all(v >= 0.0)
    assert np.all(np.diff(x) >= 0.0), "the ego rolled backwards"
    # the reference itself never rolls back either
    assert np.all(np.diff(ref.s[0]) >= 0.0) and np.all(ref.speed >= 0.0)


# -- bicycle model ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "state0, commands",
    [
        ((10.0, 4.0, 0.0, 20.0), [(1.0, 0.05), (-2.0, -0.1), (0.5, 0.2), (0.0, 0.0), (3.0, -0.3)]),
        ((-5.0, 12.0, 2.0, 3.0), [(-1.0, 0.6), (2.0, -0.7), (4.0, 0.785), (-9.0, 0.1), (0.0, -0.4)]),
        ((0.0, 0.0, -1.0, 39.8), [(4.0, 0.01)] * 6),  # crosses MAX_SPEED = 40: acceleration is capped
    ],
)
def test_bicycle_step_equals_highway_env(state0, commands):
    x, y, h, v = state0
    vehicle = EgoVehicle(None, np.array([x, y]), heading=h, speed=v)
    state = np.array([state0], dtype=np.float64)
    for accel, steer in commands:
        vehicle.act({"acceleration": accel, "steering": steer})
        vehicle.step(SIM_DT)
        state = bicycle_step(CFG, state, np.array([accel]), np.array([steer]), SIM_DT)
        expected = [vehicle.position[0], vehicle.position[1], vehicle.heading, vehicle.speed]
        np.testing.assert_allclose(state[0], expected, atol=1e-9, rtol=0)
    if state0[3] > 39.0:  # highway-env lets one step overshoot MAX_SPEED, then pulls back at (40 - v) / s
        assert 40.0 < vehicle.speed < 40.2


def test_bicycle_never_reverses_like_the_ego():
    vehicle = EgoVehicle(None, np.array([0.0, 0.0]), heading=0.0, speed=0.5)
    state = np.array([[0.0, 0.0, 0.0, 0.5]])
    for _ in range(4):
        vehicle.act({"acceleration": -9.0, "steering": 0.0})
        vehicle.step(SIM_DT)
        state = bicycle_step(CFG, state, np.array([-9.0]), np.array([0.0]), SIM_DT)
        np.testing.assert_allclose(state[0], [*vehicle.position, vehicle.heading, vehicle.speed], atol=1e-9)
    assert state[0, 3] == 0.0 and vehicle.speed == 0.0
    assert state[0, 0] == pytest.approx(0.05)  # it moved 0.5 m/s x 0.1 s and then stood


def test_bicycle_hand_computed():
    # steer 0.2 rad: beta = atan(tan(0.2) / 2); 20 m/s, 0.1 s
    beta = np.arctan(0.5 * np.tan(0.2))
    out = bicycle_step(CFG, np.array([[0.0, 0.0, 0.0, 20.0]]), np.array([2.0]), np.array([0.2]), 0.1)[0]
    assert out == pytest.approx([2.0 * np.cos(beta), 2.0 * np.sin(beta), 20.0 * np.sin(beta) / 2.5 * 0.1, 20.2])


# -- command limits -----------------------------------------------------------------------------------------------
def test_commands_are_clipped_to_the_limits():
    cfg = TrackerConfig(max_accel=1.0, min_accel=-2.0, max_steer=0.1)
    states0 = np.array([
        [0.0, 0.0, 0.0, 0.0],  # standing; the plan wants 30 m/s at once -> full throttle
        [0.0, 0.0, 0.0, 30.0],  # 30 m/s; the plan stands still -> full brake
        [0.0, 0.0, 0.0, 10.0],  # the plan turns hard to one side ...
        [0.0, 0.0, 0.0, 10.0],  # ... and to the other
    ])
    plans = np.concatenate([
        straight_plan(0.0, 0.0, 0.0, 30.0),
        np.zeros((1, 8, 3)) + [0.01, 0.0, 0.0],
        np.stack([np.full(8, 2.0), 5.0 * T_PLAN, np.full(8, 1.2)], -1)[None],
        np.stack([np.full(8, 2.0), -5.0 * T_PLAN, np.full(8, -1.2)], -1)[None],
    ])
    ref = densify_plan(plans, states0[:, :3], states0[:, 3])
    accel, steer = control(cfg, states0, ref, 0)
    assert accel[0] == pytest.approx(1.0) and accel[1] == pytest.approx(-2.0)
    assert steer[2] == pytest.approx(0.1) and steer[3] == pytest.approx(-0.1)
    _, accels, steers = rollout(cfg, states0, ref)
    assert accels.max() <= 1.0 + 1e-12 and accels.min() >= -2.0 - 1e-12
    assert np.abs(steers).max() <= 0.1 + 1e-12
    # and with the defaults, the same demands hit the default limits
    accel, steer = control(CFG, states0, ref, 0)
    assert accel[0] == pytest.approx(CFG.max_accel) and accel[1] == pytest.approx(CFG.min_accel)
    assert abs(steer[2]) == pytest.approx(CFG.max_steer) and abs(steer[3]) == pytest.approx(CFG.max_steer)


def test_jerk_limit_hand_computed():
    # 4 m/s^3 normally, 20 m/s^3 when the command brakes harder than -4.05 m/s^2; 0.1 s per sub-step
    out = limit_jerk(CFG, np.array([3.0, -1.0, -8.0, 0.1, -3.0]), np.array([0.0, 0.0, 0.0, 0.0, -3.0]))
    assert out == pytest.approx([0.4, -0.4, -2.0, 0.1, -3.0])
    assert limit_jerk(CFG, np.array([3.0]), None) == pytest.approx([3.0])  # no previous command: no limit


def test_rollout_respects_the_jerk_limits():
    # from cruising (a = 0) into a hard stop and, separately, into a strong acceleration
    plans = np.concatenate([brake_plan(25.0, 8.0), straight_plan(0.0, 0.0, 0.0, 25.0)])
    plans[1, :, 0] = 25.0 * T_PLAN + 0.5 * 3.0 * T_PLAN**2
    states0 = np.array([[0.0, 0.0, 0.0, 25.0], [0.0, 0.0, 0.0, 25.0]])
    ref = densify_plan(plans, states0[:, :3], states0[:, 3])
    _, accels, _ = rollout(CFG, states0, ref, accel0=0.0)
    steps = np.diff(np.concatenate([np.zeros((2, 1)), accels], axis=1), axis=1)  # (2, 40) change per sub-step
    comfort, emergency = CFG.max_jerk * SIM_DT + 1e-9, CFG.emergency_jerk * SIM_DT + 1e-9
    assert np.all(np.abs(steps) <= emergency)
    assert np.all(np.abs(steps[1]) <= comfort)  # accelerating: never an emergency
    # a fast change is only allowed towards an emergency brake: easing off above -4.05 m/s^2 is comfortable
    fast_up = steps[0] > comfort
    assert np.all(accels[0, fast_up] < CFG.emergency_accel)
    assert accels[0, 0] == pytest.approx(-CFG.emergency_jerk * SIM_DT)  # hard braking builds up at 20 m/s^3
    assert accels[1, 0] == pytest.approx(CFG.max_jerk * SIM_DT)
    assert accels[0].min() < -6.0 and accels[1].max() > 2.5  # and the commands do get there


# -- densification ------------------------------------------------------------------------------------------------
def random_forward_plans(rng: np.random.Generator, K: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """K random world plans that never reverse (some stop, some stand), with current poses and speeds."""
    pose = np.stack([rng.uniform(-100, 100, K), rng.uniform(-20, 20, K), rng.uniform(-np.pi, np.pi, K)], -1)
    speed = rng.uniform(0.0, 35.0, K)
    steps = rng.uniform(0.0, 18.0, (K, 8)) * (rng.uniform(size=(K, 8)) > 0.15)  # zero steps: standing
    steps[:3, 4:] = 0.0  # three plans stop half way
    turn = np.cumsum(rng.normal(0.0, 0.05, (K, 8)), axis=1)
    heading = pose[:, 2:3] + turn  # (K, 8)
    xy = pose[:, None, :2] + np.cumsum(steps[..., None] * np.stack([np.cos(heading), np.sin(heading)], -1), axis=1)
    return np.concatenate([xy, heading[..., None]], axis=-1), pose, speed


@pytest.mark.parametrize("seed", [0, 1])
def test_densify_is_monotone_and_passes_through_the_poses(seed):
    rng = np.random.default_rng(seed)
    plans, pose, speed = random_forward_plans(rng, 64)
    ref = densify_plan(plans, pose, speed)
    assert ref.xy.shape == (64, DENSE_STEPS, 2)
    for name in ("heading", "speed", "accel", "s"):
        assert getattr(ref, name).shape == (64, DENSE_STEPS)
    assert np.all(np.diff(ref.s, axis=1) >= 0.0)
    assert np.all(ref.s[:, 0] == 0.0) and np.all(ref.speed >= 0.0)
    np.testing.assert_allclose(ref.xy[:, 0], pose[:, :2], atol=1e-6)
    np.testing.assert_allclose(ref.xy[:, KNOTS], plans[:, :, :2], atol=1e-6)
    # the distance at each pose is the polyline length up to it
    seg = np.linalg.norm(np.diff(np.concatenate([pose[:, None, :2], plans[:, :, :2]], axis=1), axis=1), axis=-1)
    np.testing.assert_allclose(ref.s[:, KNOTS], np.cumsum(seg, axis=1), atol=1e-6)


def test_densify_constant_acceleration_is_exact():
    # s(t) = v0 t + a t^2 / 2 is a cubic the PCHIP reproduces: speed and acceleration come out exactly
    v0, a = 10.0, 1.5
    s = v0 * T_PLAN + 0.5 * a * T_PLAN**2
    ref = densify_plan(np.stack([s, np.zeros(8), np.zeros(8)], -1)[None], np.zeros(3), v0)
    t = np.arange(DENSE_STEPS) * SIM_DT
    np.testing.assert_allclose(ref.s[0], v0 * t + 0.5 * a * t**2, atol=1e-9)
    np.testing.assert_allclose(ref.speed[0], v0 + a * t, atol=1e-9)
    np.testing.assert_allclose(ref.accel[0], a, atol=1e-9)


# -- the real world -----------------------------------------------------------------------------------------------
def test_env_ego_follows_a_straight_plan_in_highway_env(make_env):
    # one lane and no traffic: the expert warm-up keeps the ego on the centreline, nothing can disturb it
    env = make_env("EditWM/Highway-v0", {"scene": {"lanes": 1, "vehicles": 0, "duration": 3.0},
                                          "action_mode": "trajectory", "render_cameras": False})
    _, info = env.reset(seed=4)
    base = env.unwrapped
    lane = base.roadmap.lane(info["lane_index"])
    speed0 = info["speed"]
    terminated = truncated = False
    offsets = []
    while not (terminated or truncated):
        state = info["ego_state_world"]
        s0, _ = lane.local_coordinates(state[:2])
        s = s0 + speed0 * T_PLAN
        plan_world = np.concatenate([lane.position(s, 0.0), lane.heading_at(s)[:, None]], axis=-1)
        plan = pose_world_to_ego(plan_world, state[:2], state[2])
        _, _, terminated, truncated, info = env.step(plan.astype(np.float32))
        offsets.extend(lane.local_coordinates(np.array(base._history)[-5:, :2])[1])
        # the warm-up expert was accelerating; the jerk-limited tracker eases that off within the first step
        assert info["speed"] == pytest.approx(speed0, abs=0.25)
    assert truncated and not terminated
    assert info["speed"] == pytest.approx(speed0, abs=0.05)
    assert len(offsets) == 5 * base.config.scene.decisions
    assert np.abs(offsets).max() < 0.05, f"lateral offsets up to {np.abs(offsets).max():.3f} m"
