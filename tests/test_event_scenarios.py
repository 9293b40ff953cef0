"""The event scenarios 'cut_in' and 'sudden_brake' (editwm_env.scenarios.cut_in / .sudden_brake).

Short expert-driven episodes on fixed seeds (tuning seeds 20000+, outside the benchmark's 10000-10019) whose first
event comes early: the same seed giving the same episode bit for bit, the events being recorded in ``info`` (and by
the episode wrapper), the cut-in vehicle ending up just ahead of the ego in its lane, the brake lying in the stated
deceleration range, and the scene before the first event being the highway's. (Gymnasium's checker runs on every
registered id in test_env.)
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import editwm_env  # noqa: F401  (registers the ids)
from agents.baselines import ExpertAgent
from editwm_env.scenarios import cut_in, get_scenario, sudden_brake
from editwm_env.scenarios.events import EventSchedule, longitudinal_gap
from editwm_env.wrappers import RecordEpisodeMetrics

IDS = {"cut_in": "EditWM/CutIn-v0", "sudden_brake": "EditWM/SuddenBrake-v0"}
SEED = {"cut_in": 20004, "sudden_brake": 20002}  # first event 4.3 s / 3.1 s after the first decision
FAST = {"action_mode": "trajectory", "observation": {"type": "kinematics"}, "render_cameras": False}


def _object(env, index: int):
    """The road user behind an event's ``vehicle`` index (the order of boxes_from_road(road, exclude=ego))."""
    world = env.unwrapped.world
    return [v for v in world.road.vehicles if v is not world.ego][index]


def _run(name: str, duration: float, until_event: bool = False):
    """An expert episode of ``duration`` s; returns (env, list of (obs, reward, info) per step)."""
    env = RecordEpisodeMetrics(gym.make(IDS[name], config={**FAST, "scene": {"duration": duration}}))
    obs, info = env.reset(seed=SEED[name])
    agent, steps = ExpertAgent(), []
    while True:
        obs, reward, terminated, truncated, info = env.step(agent.act(obs, info))
        steps.append((obs, reward, info))
        if terminated or truncated or (until_event and info["events"]):
            return env, steps


def test_registry_entries():
    for name, env_id, label in (("cut_in", IDS["cut_in"], 3), ("sudden_brake", IDS["sudden_brake"], 4)):
        s = get_scenario(name)
        assert (s.env_id, s.label, dict(s.defaults)) == (env_id, label, {"lanes": 3})
        assert get_scenario(env_id) is s and get_scenario(label) is s
        assert gym.registry[env_id].kwargs == {"scenario": name}


def test_schedule_is_seeded_spaced_and_endless():
    class World:  # what EventSchedule reads of a SceneWorld
        def __init__(self, seed):
            self.np_random = np.random.default_rng(seed)

    def events(seed, n):
        schedule = EventSchedule(World(seed), (1.0, 3.0), (4.0, 7.0), {"gap": (6.0, 12.0), "drop": (0.5, 3.0)})
        return [schedule.next() for _ in range(n)]

    a = events(5, 1000)
    assert events(5, 3) == a[:3] and events(6, 3) != a[:3]  # seeded; the first events do not depend on how many
    times = np.array([e["time"] for e in a])
    assert 1.0 <= times[0] <= 3.0 and np.all((np.diff(times) >= 4.0) & (np.diff(times) <= 7.0))
    assert times[-1] > 3600.0  # events for an episode of any allowed length
    assert all(6.0 <= e["gap"] <= 12.0 and 0.5 <= e["drop"] <= 3.0 for e in a)


@pytest.mark.parametrize("name", sorted(IDS))
def test_same_seed_same_episode_and_events_recorded(name):
    runs = [_run(name, duration=5.0) for _ in range(2)]
    (env_a, a), (env_b, b) = runs
    assert len(a) == len(b) == 10
    for (obs_a, r_a, info_a), (obs_b, r_b, info_b) in zip(a, b):
        for key in obs_a:
            np.testing.assert_array_equal(obs_a[key], obs_b[key])
        assert r_a == r_b and info_a["events"] == info_b["events"]
    for va, vb in zip(env_a.unwrapped.world.road.vehicles, env_b.unwrapped.world.road.vehicles):
        np.testing.assert_array_equal(va.position, vb.position)
        assert va.speed == vb.speed
    events = [e for _, _, info in a for e in info["events"]]
    assert len(events) >= 1 and all(e["type"] == name for e in events)
    assert events == env_a.unwrapped.world.events == a[-1][2]["episode_events"]  # each step's, the log, the wrapper
    for (_, _, info) in a:  # recorded in the step it happened in, on info["time"]'s clock
        assert all(info["time"] - 0.5 < e["time"] <= info["time"] + 1e-9 for e in info["events"])
        assert all(0 <= e["vehicle"] < len(env_a.unwrapped.world.road.vehicles) - 1 for e in info["events"])


def test_cut_in_vehicle_ends_up_just_ahead_in_the_ego_lane():
    env, steps = _run("cut_in", duration=12.0, until_event=True)
    event = steps[-1][2]["events"][0]
    u = env.unwrapped
    v, ego = _object(env, event["vehicle"]), u.world.ego
    lane = tuple(event["lane"])
    assert lane == ego.lane_index and v.lane_index in u.world.road.network.side_lanes(lane)  # from the next lane
    assert cut_in.CUT_GAP[0] <= event["gap"] <= cut_in.CUT_GAP[1]
    assert event["speed"] < ego.speed + 1e-9  # at or below the ego's speed
    agent, obs, info = ExpertAgent(), steps[-1][0], steps[-1][2]
    gaps = []
    for _ in range(6):  # 3 s
        obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
        assert not terminated
        if v.lane_index == ego.lane_index:
            gaps.append(longitudinal_gap(u.world.road, ego.lane_index, ego, v))
    assert gaps, "the cut-in vehicle never reached the ego's lane"
    assert 0.0 < gaps[0] <= 15.0  # just ahead of the ego when it arrives


def test_sudden_brake_is_in_the_deceleration_range():
    env, steps = _run("sudden_brake", duration=12.0, until_event=True)
    event = steps[-1][2]["events"][0]
    lo, hi = sudden_brake.DECEL
    assert lo <= event["decel"] <= hi and sudden_brake.LOW_SPEED[0] <= event["speed"] <= sudden_brake.LOW_SPEED[1]
    u = env.unwrapped
    v, ego = _object(env, event["vehicle"]), u.world.ego
    assert v.lane_index == ego.lane_index and longitudinal_gap(u.world.road, ego.lane_index, ego, v) > 0  # the lead
    agent, obs, info = ExpertAgent(), steps[-1][0], steps[-1][2]
    speeds = [float(v.speed)]
    for _ in range(8):  # 4 s: down to the low speed from highway speed at >= 5 m/s^2
        obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
        assert not terminated
        speeds.append(float(v.speed))
    decel = -np.diff(speeds) / 0.5  # [m/s^2] per decision
    assert decel.max() == pytest.approx(event["decel"], abs=1e-3)  # a full decision at the drawn rate (logged to 1e-3)
    assert decel.max() <= hi + 1e-6
    assert min(speeds) == pytest.approx(event["speed"], abs=0.5)  # it reached the low speed


@pytest.mark.parametrize("name", sorted(IDS))
def test_the_scene_is_the_highway_until_the_first_event(name):
    obs = {}
    for env_id in ("EditWM/Highway-v0", IDS[name]):
        env = gym.make(env_id, config=FAST)
        obs[env_id], _ = env.reset(seed=SEED[name])
        env.close()
    for key in obs["EditWM/Highway-v0"]:
        np.testing.assert_array_equal(obs["EditWM/Highway-v0"][key], obs[IDS[name]][key])
