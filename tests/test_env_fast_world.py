"""The real world's sub-steps -- on arrays (editwm_env.forecast.vector_world) where they apply, else on the
accelerated classes (editwm_env.forecast.fast_road.step_road) -- give highway-env's own loop's episodes bit for bit:
every observation, reward, info and every vehicle's state after every decision, on every registered scenario, with
random candidates (lane changes, events, collisions)."""

from __future__ import annotations

import numpy as np
import pytest

import editwm_env
from editwm_env.forecast import fast_road, vector_world
from editwm_env.forecast.fast_road import plain_step_road  # bound here: the test patches fast_road.step_road
from editwm_env.forecast.vector_road import array_math_is_scalar_math

from envtools import assert_tree_equal, nearest_to_expert

# the default traffic (events need it), kinematics observations (no cameras to render), 12 decisions
CONFIG = {"observation": {"type": "kinematics"}, "scene": {"duration": 6.0, "warmup": 1.5}}
STEPS = 12
CONFIG_CRASH, STEPS_CRASH = {**CONFIG, "scene": {"duration": 10.0, "warmup": 1.5}}, 20


def world_state(env) -> list:
    """Every road user's state, in the road's order."""
    road = env.unwrapped.world.road
    return [(type(v).__name__, v.position.tolist(), float(v.heading), float(v.speed), v.lane_index,
             getattr(v, "target_lane_index", None), getattr(v, "target_speed", None), bool(v.crashed),
             getattr(v, "timer", None), None if v.impact is None else v.impact.tolist(),
             dict(getattr(v, "action", {}) or {}), v.lane is v.road.network.get_lane(v.lane_index))
            for v in road.vehicles + road.objects]


def random_candidates(seed: int):
    rng = np.random.default_rng(seed)
    return lambda obs, info: int(rng.integers(len(obs["candidates"])))


def fastest(obs, info) -> int:
    """The candidate furthest ahead, near its lane: rear-ends whatever brakes in front."""
    c = obs["candidates"]
    return int(np.argmax(c[:, -1, 0] - 5 * np.abs(c[:, -1, 1])))


# per scenario (seed, policy, what must happen): random candidates by default; an event scenario's seed and policy
# chosen so that its event (and for SuddenBrake the ego's crash into the braking lead) happens in the 12 decisions
EPISODES = {"EditWM/CutIn-v0": (2, lambda seed: nearest_to_expert, {"events"}),
            "EditWM/SuddenBrake-v0": (1, lambda seed: fastest, {"events", "collision"})}


def swerving(seed: int):
    """Mostly the candidate furthest ahead with the most lateral motion (else a random one): side-swipes and
    rear-ends within about 15 decisions on the plain roads."""
    rng = np.random.default_rng(seed)

    def policy(obs, info) -> int:
        c = obs["candidates"]
        return int(np.argmax(c[:, -1, 0] + 3 * np.abs(c[:, -1, 1]))) if rng.random() < 0.7 else int(
            rng.integers(len(c)))
    return policy


def episode(make_env, env_id: str, crash: bool = False) -> tuple[list, set]:
    seed, policy, _ = EPISODES.get(env_id, (3, random_candidates, set())) if not crash else (1, swerving, set())
    policy = policy(seed)
    env = make_env(env_id, CONFIG_CRASH if crash else CONFIG, small=False)
    obs, info = env.reset(seed=seed)
    out, seen = [(obs, info, world_state(env))], set()
    for _ in range(STEPS_CRASH if crash else STEPS):
        step = env.step(policy(obs, info))
        obs, info = step[0], step[4]
        seen |= {k for k in ("events", "collision") if info.get(k)}
        out.append((*step, world_state(env)))
        if step[2] or step[3]:
            break
    return out, seen


# the roads whose decisions run on arrays (VectorWorld): no junction, no step hooks
VECTORISED = {"EditWM/Highway-v0", "EditWM/Merge-v0", "EditWM/TwoWay-v0"}


def fast_and_plain(make_env, env_id: str, monkeypatch, crash: bool = False) -> tuple[list, list, set]:
    """The episode on the env's own sub-steps and on highway-env's loop, and what happened in it; checks which
    decisions ran on arrays: all of them on the plain roads where numpy's array math is its scalar math, else none."""
    opened = []
    real_open = vector_world.VectorWorld.open
    with monkeypatch.context() as m:
        m.setattr(vector_world.VectorWorld, "open",
                  classmethod(lambda cls, w, e: opened.append(real_open(w, e)) or opened[-1]))
        fast, seen = episode(make_env, env_id, crash)
    with monkeypatch.context() as m:
        m.setattr(vector_world, "VECTORISED", False)  # the env's sub-steps on highway-env's objects ...
        m.setattr(fast_road, "step_road", plain_step_road)  # ... and classes (also the junctions' warm-up traffic)
        plain, _ = episode(make_env, env_id, crash)
    vectorised = [v for v in opened if v is not None]
    want = env_id in VECTORISED and array_math_is_scalar_math()
    assert opened and len(vectorised) == (len(opened) if want else 0), (len(vectorised), len(opened))
    return fast, plain, seen


@pytest.mark.parametrize("env_id", editwm_env.ENV_IDS)
def test_episodes_on_the_fast_substeps_are_highway_envs_bit_for_bit(make_env, env_id, monkeypatch):
    fast, plain, seen = fast_and_plain(make_env, env_id, monkeypatch)
    assert_tree_equal(fast, plain)
    assert EPISODES.get(env_id, (0, 0, set()))[2] <= seen, seen  # the event (and crash) this episode is for
    classes = {name for *_, world in fast for name, *_ in world}
    assert classes and not any(c.startswith("_") for c in classes), classes  # highway-env's classes between steps


@pytest.mark.parametrize("env_id", sorted(VECTORISED))
def test_a_collision_on_the_vectorised_substeps_is_highway_envs_bit_for_bit(make_env, env_id, monkeypatch):
    """The ego's crash (impacts, crash flags, the stopped sub-steps) written back from the arrays as highway-env
    leaves it."""
    fast, plain, seen = fast_and_plain(make_env, env_id, monkeypatch, crash=True)
    assert "collision" in seen
    assert_tree_equal(fast, plain)


def test_step_road_restores_the_classes_and_runs_other_roads_as_they_are():
    from highway_env.road.road import Road, RoadNetwork
    from editwm_env.scenarios.world import TrafficVehicle

    network = RoadNetwork.straight_road_network(lanes=2, length=500)
    road = Road(network=network, np_random=np.random.default_rng(0), record_history=False)
    for x in (10.0, 30.0):
        road.vehicles.append(TrafficVehicle(road, network.get_lane(("0", "1", 0)).position(x, 0), speed=25.0))
    reference = Road(network=network, np_random=np.random.default_rng(0), record_history=False)
    reference.vehicles = [TrafficVehicle(reference, v.position.copy(), v.heading, v.speed) for v in road.vehicles]
    for _ in range(20):
        fast_road.step_road(road, 0.1)
        plain_step_road(reference, 0.1)
    assert type(road) is Road and road.network is network and {type(v) for v in road.vehicles} == {TrafficVehicle}
    assert [v.position.tolist() for v in road.vehicles] == [v.position.tolist() for v in reference.vehicles]

    class OwnRoad(Road):  # a road class without an accelerated version: stepped by its own methods
        calls = 0

        def act(self):
            OwnRoad.calls += 1
            super().act()

    own = OwnRoad(network=network, np_random=np.random.default_rng(0), record_history=False)
    fast_road.step_road(own, 0.1)
    assert OwnRoad.calls == 1 and type(own) is OwnRoad


def test_a_dead_end_lane_change_mid_decision_hands_the_rest_to_the_objects():
    """A vehicle past the end of Highway's road whose MOBIL timer fires at the third sub-step: the arrays write the
    state of the first two back and the objects (accelerated classes) take the rest; every road user ends as on the
    objects throughout, bit for bit."""
    import copy

    from test_vector_road import world_of

    world = world_of("highway", seed=0, vehicles=6)
    v = next(x for x in world.road.vehicles if x is not world.ego)
    lane = world.road.network.get_lane(v.lane_index)
    v.position = lane.position(lane.length - 1.0, 0.0)
    v.on_state_update()
    v.target_lane_index, v.timer = v.lane_index, v.LANE_CHANGE_DELAY - 0.15
    reference = copy.deepcopy(world)
    arrays = vector_world.VectorWorld.open(world, world.ego)
    objects = vector_world.ObjectWorld(reference, reference.ego)
    assert arrays is not None or not array_math_is_scalar_math()
    if arrays is None:
        return
    for k in range(5):
        for w in (arrays, objects):
            w.drive(0.4, 0.01)
            w.step(0.1)
        assert np.array_equal(arrays.ego_state(), objects.ego_state()), k
        assert (arrays._objects is not None) == (k >= 2), k  # handed over at the third sub-step
    arrays.close()
    state = lambda w: [(type(u).__name__, u.position.tolist(), u.heading, u.speed, u.lane_index,  # noqa: E731
                        getattr(u, "target_lane_index", None), getattr(u, "timer", None), u.crashed)
                       for u in w.road.vehicles + w.road.objects]
    assert_tree_equal(state(world), state(reference))


def _substeps_as_highway_env(world, substeps: int = 5):
    """Step ``world`` on the arrays (the ego coasting) and a deep copy of it on highway-env's own loop; returns the
    states of both roads' vehicles (positions, headings, speeds, lanes, targets, timers, crash flags, actions) after
    the arrays wrote theirs back, or None where this CPU's array math rounds differently (the objects step: nothing
    to compare)."""
    import copy

    reference = copy.deepcopy(world)
    arrays = vector_world.VectorWorld.open(world, world.ego)
    if arrays is None:
        assert not array_math_is_scalar_math()
        return None
    for _ in range(substeps):
        arrays.drive(0.0, 0.0)
        arrays.step(0.1)
        reference.ego.act({"acceleration": 0.0, "steering": 0.0})
        plain_step_road(reference.road, 0.1)
    arrays.close()
    state = lambda w: [(u.position.tolist(), u.heading, u.speed, u.lane_index,  # noqa: E731
                        getattr(u, "target_lane_index", None), getattr(u, "timer", None), u.crashed, u.action)
                       for u in w.road.vehicles]
    return state(world), state(reference)


def test_the_ego_is_no_lane_changer_to_another_drivers_abort():
    """highway-env's IDM aborts its lane change for a ControlledVehicle changing into the same lane close ahead;
    the real ego is a plain Vehicle and never counts, even when its lane changes under a driven command (the
    arrays' ego row keeps the target lane it started the decision with). The other driver keeps changing lanes."""
    from test_vector_road import world_of

    world = world_of("highway", seed=0, vehicles=3)
    ego, road = world.ego, world.road
    other = next(v for v in road.vehicles if v is not ego)
    road.vehicles = [ego, other]
    _from, _to, _ = ego.lane_index
    lane1, lane2 = (road.network.get_lane((_from, _to, i)) for i in (1, 2))
    ego.position, ego.heading, ego.speed = lane1.position(300.0, -1.8), -0.1, 25.0  # crossing from lane 1 to 0
    other.position, other.heading, other.speed = lane2.position(285.0, 0.0), 0.0, 25.0  # heading for lane 1
    for v in (ego, other):
        v.on_state_update()
    other.target_lane_index, other.timer = (_from, _to, 1), 0.0
    states = _substeps_as_highway_env(world)
    if states is None:
        return
    assert ego.lane_index[2] != 1 and other.target_lane_index == (_from, _to, 1)  # the scene this is about
    assert_tree_equal(*states)


def test_no_driver_changes_onto_a_forbidden_lane():
    """Merge seed 10008, decision 1, as it was: a driver boxed in beside the ramp changed onto it on the arrays
    (MOBIL's reachability missed highway-env's forbidden-lane rule), where highway-env's loop keeps it on the road.
    The same scene in five real sub-steps: the arrays' states are highway-env's."""
    from test_vector_road import beside_the_ramp

    world, mover = beside_the_ramp()
    lane = mover.lane_index
    states = _substeps_as_highway_env(world)
    if states is None:
        return
    assert mover.target_lane_index == lane  # highway-env kept it in its lane
    assert_tree_equal(*states)
