"""The forecast: the accelerated look-ahead is highway-env's own, bit for bit; pruning stays within a tolerance of
the full forecast for every vehicle near the ego; the real world is never modified.

Tolerance of the pruned forecast, ``TOLERANCE`` = 1 mm on the centre of every vehicle that comes within 30 m of
the expert ego during the 4 s, and on the expert's own states. ``python -m benchmarks.speed --sweep --seed 100``
(3 scenarios x 2 drivers x 8 episodes, every 5th decision: 488 states) measured at most 3.4e-5 m (near vehicles)
and 9.1e-5 m (expert) at the default margin (250 m); 150 m gave 4.8e-3 m and fails. 1 mm leaves the default an
order of magnitude of headroom and lies far below anything a metric resolves: boxes are 2-5 m, LK's threshold is
0.5 m, and an NC / TTC outcome flips only for a box edge within 1 mm of another, which highway-env's own 10 Hz
integration does not resolve either.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from highway_env.road.road import Road

from highway_env.vehicle.objects import Landmark

import editwm_env  # noqa: F401
from editwm_env.config import SceneConfig, from_dict
from editwm_env.env import SCENARIO_DEFAULTS
from editwm_env.forecast import PRUNE_MARGIN, Forecast, max_position_error, prune_radius, run_forecast
from editwm_env.forecast.fast_road import _FAST_CLASSES, _fast_class, _ForecastNetwork, _ForecastRoad, _Frame
from editwm_env.scenarios import SceneWorld
from editwm_env.core.scene import Boxes, boxes_from_road
from editwm_env.core.tracker import DENSE_STEPS

SCENARIOS = ("EditWM/Highway-v0", "EditWM/Merge-v0", "EditWM/TwoWay-v0")
SCENARIO_OF = {"EditWM/Highway-v0": "highway", "EditWM/Merge-v0": "merge", "EditWM/TwoWay-v0": "two_way"}
TOLERANCE = 1e-3  # [m], see the module docstring
NEAR = 30.0  # [m]


def forecast_args(world, intent=None) -> tuple:
    sc = world.scene
    return (world, world.ego, sc.expert_target_speed, sc.lane_change_expert, intent)


def world_snapshot(world) -> dict:
    """Everything a forecast could disturb in the real world: each road user's attributes (arrays copied,
    objects by identity), the road's lists and class, its random generator, the network's lanes."""
    road = world.road

    def attrs(obj) -> dict:
        out = {"__class__": type(obj)}
        for k, v in vars(obj).items():
            if isinstance(v, np.ndarray):
                out[k] = v.copy()
            elif isinstance(v, (int, float, str, bool, tuple, type(None), np.generic)):
                out[k] = v
            elif isinstance(v, (dict, list)) and k in ("action", "route"):
                out[k] = copy.deepcopy(v)
            else:
                out[k] = ("id", id(v))
        return out

    lanes = [(k1, k2, i, id(lane), lane.start.copy(), lane.end.copy())
             for k1, d in road.network.graph.items() for k2, group in d.items() for i, lane in enumerate(group)]
    return {
        "road_class": type(road),
        "network": id(road.network),
        "network_class": type(road.network),
        "vehicles": [id(v) for v in road.vehicles],
        "objects": [id(o) for o in road.objects],
        "users": [attrs(v) for v in road.vehicles + road.objects],
        "rng": copy.deepcopy(road.np_random.bit_generator.state),
        "lanes": lanes,
    }


def assert_same_snapshot(a: dict, b: dict) -> None:
    for key in a:
        if key == "users":
            for ua, ub in zip(a[key], b[key], strict=True):
                assert ua.keys() == ub.keys()
                for k in ua:
                    va, vb = ua[k], ub[k]
                    if isinstance(va, np.ndarray):
                        assert np.array_equal(va, vb), f"road user attribute {k} changed"
                    else:
                        assert va == vb or (va != va and vb != vb), f"road user attribute {k} changed: {va} -> {vb}"
        elif key == "lanes":
            for la, lb in zip(a[key], b[key], strict=True):
                assert la[:4] == lb[:4] and np.array_equal(la[4], lb[4]) and np.array_equal(la[5], lb[5])
        else:
            assert a[key] == b[key], f"{key} changed"


def bitwise_equal(a: Forecast, b: Forecast) -> bool:
    return all(np.array_equal(getattr(a, k), getattr(b, k))
               for k in ("xy", "heading", "speed", "length", "width", "kind", "expert_states"))


def dense_world(env_id: str, seed: int, vehicles: int = 40) -> SceneWorld:
    """The highway-env world of ``env_id`` with ``vehicles`` other vehicles, reset with ``seed`` (no EditWM env
    around it: the forecast only needs the world)."""
    scene = from_dict(SceneConfig, {**SCENARIO_DEFAULTS[SCENARIO_OF[env_id]], "vehicles": vehicles})
    world = SceneWorld(scene)
    world.reset(seed=seed)
    return world


@pytest.fixture(scope="module", params=SCENARIOS)
def episode_states(request):
    """(env id, [(state label, (forecast, intent) of highway-env's loop, of the accelerated road unpruned, of the
    accelerated road pruned at the default margin, the scene's boxes)]) at t = 0 and t = 2 s of two dense worlds per scenario (the ego holding its
    speed and heading in between; highway-env's reference loop at 2 s only). The real world is checked unchanged
    by every forecast."""
    env_id = request.param
    out = []
    for seed in (0, 1):
        world = dense_world(env_id, seed)
        intent = None
        for t in (0, 20):  # [sub-steps]
            for _ in range(t):  # 2 s of highway-env's own simulation since the first state
                world.road.act()
                world.road.step(0.1)
            args = forecast_args(world, intent)
            before = world_snapshot(world)
            ref = run_forecast(*args, prune_margin=None, accelerated=False) if t else None
            acc = run_forecast(*args, prune_margin=None, vectorised=False)
            default = run_forecast(*args, vectorised=False)  # the accelerated road's pruning (test_vector_road.py:
            # the vectorised rollout, unpruned, which run_forecast's default is where it applies)
            assert_same_snapshot(before, world_snapshot(world))
            out.append((f"seed {seed} t {t / 10:.1f} s", ref, acc, default, boxes_from_road(world.road, world.ego)))
            intent = acc[1]
        world.close()
    return env_id, out


def test_accelerated_forecast_is_highway_envs_bit_for_bit(episode_states):
    env_id, states = episode_states
    checked = 0
    for label, ref, (f_acc, i_acc), _, _ in states:
        if ref is None:
            continue
        f_ref, i_ref = ref
        checked += 1
        assert bitwise_equal(f_ref, f_acc), f"{env_id} {label}: accelerated forecast differs from highway-env's loop"
        assert i_ref == i_acc, f"{env_id} {label}: expert intent {i_acc} != {i_ref}"
        assert f_acc.pruned is None and f_ref.pruned is None
    assert checked == 2


def test_pruned_forecast_matches_full_near_the_ego(episode_states):
    env_id, states = episode_states
    pruned_total = 0
    for label, _, (f_full, i_full), (f_def, i_def), _ in states:
        near, expert = max_position_error(f_full, f_def, near=NEAR)
        assert near <= TOLERANCE, f"{env_id} {label}: a vehicle near the ego is {near:.3g} m off (tol {TOLERANCE})"
        assert expert <= TOLERANCE, f"{env_id} {label}: expert states {expert:.3g} m off (tol {TOLERANCE})"
        assert i_def == i_full
        assert f_def.pruned is not None and f_def.pruned.shape == (f_def.num_objects,)
        # a pruned vehicle is exactly one beyond the radius at t = 0 (and never an obstacle)
        assert not np.any(f_def.pruned & (f_def.kind == 1))
        pruned_total += int(f_def.pruned.sum())
    assert pruned_total > 0, f"{env_id}: no vehicle was pruned, the comparison tested nothing"


def test_forecast_objects_follow_the_scene_order(episode_states):
    """Object m of the forecast is road user m of ``boxes_from_road`` (what env and metrics index by)."""
    _, states = episode_states
    for label, _, _, (f_def, _), boxes in states:
        assert f_def.xy.shape == (DENSE_STEPS, len(boxes), 2)
        np.testing.assert_array_equal(f_def.xy[0], boxes.xy, err_msg=label)
        np.testing.assert_array_equal(f_def.heading[0], boxes.heading, err_msg=label)
        np.testing.assert_array_equal(f_def.length, boxes.length)
        np.testing.assert_array_equal(f_def.kind, boxes.kind)


def test_pruning_radius_and_ghosts():
    world = dense_world("EditWM/TwoWay-v0", seed=3)
    args = forecast_args(world)
    ego = world.ego
    f, _ = run_forecast(*args, vectorised=False)  # pruning is the accelerated road's (the vectorised one prunes none)
    radius = prune_radius(ego, world.road.vehicles, PRUNE_MARGIN)
    others = [v for v in world.road.vehicles if v is not ego]
    far = np.array([np.hypot(*(v.position - ego.position)) > radius for v in others])
    np.testing.assert_array_equal(f.pruned[: len(others)], far)
    assert far.any()
    # ghosts keep their lane offset and accelerate smoothly (free-road IDM), never backwards
    for m in np.flatnonzero(far):
        lane = others[m].lane
        offsets = [lane.local_coordinates(p)[1] for p in f.xy[:, m]]
        assert np.ptp(offsets) < 1e-6
        dv = np.diff(f.speed[:, m])
        assert np.all(f.speed[:, m] >= 0.0) and np.all(np.abs(dv) <= others[m].COMFORT_ACC_MAX * 0.1 + 1e-12)
    # the radius covers both the ego's and the fastest vehicle's reach, plus the margin
    fastest = max(max(v.speed, getattr(v, "target_speed", 0.0)) for v in world.road.vehicles)
    assert radius == pytest.approx(4.0 * (ego.speed + fastest) + PRUNE_MARGIN)
    f_none, _ = run_forecast(*args, prune_margin=None, vectorised=False)
    assert f_none.pruned is None


def test_pruning_needs_the_accelerated_road():
    world = dense_world("EditWM/Highway-v0", seed=0, vehicles=4)
    with pytest.raises(ValueError, match="prune_margin=None"):
        run_forecast(*forecast_args(world), prune_margin=50.0, accelerated=False)


@pytest.mark.parametrize("env_id", SCENARIOS)
def test_closest_lane_matches_highway_env(env_id):
    """The bounded search returns what highway-env's argmin over every lane does, ties included."""
    network = dense_world(env_id, seed=0, vehicles=2).road.network
    fast = _ForecastNetwork(network)
    rng = np.random.default_rng(0)
    lanes = [lane for d in network.graph.values() for group in d.values() for lane in group]
    points = []
    for lane in lanes:
        s = rng.uniform(-20.0, lane.length + 20.0, 60)
        r = rng.choice([-6.0, -4.0, -2.0, -1.0, 0.0, 1.0, 2.0, 4.0, 6.0], 60) + rng.normal(0.0, 0.3, 60) * (s > 0)
        points += [lane.position(si, ri) for si, ri in zip(s, r)]
    points += [np.array([x, y]) for x in (0.0, 50.0, 200.0, 1000.0) for y in (-2.0, 0.0, 2.0, 6.0, 10.0)]  # ties
    for p in points:
        for heading in (None, 0.0, np.pi, 0.3, -0.3, float(rng.uniform(-np.pi, np.pi))):
            assert fast.get_closest_lane_index(p, heading) == network.get_closest_lane_index(p, heading), (p, heading)


def test_max_position_error_known_answer():
    T = DENSE_STEPS
    states = np.zeros((T, 4))
    states[:, 0] = np.linspace(0.0, 100.0, T)  # the expert drives 100 m along x
    boxes = Boxes(xy=np.array([[20.0, 0.0], [500.0, 0.0]]), heading=np.zeros(2), length=np.full(2, 5.0),
                  width=np.full(2, 2.0), speed=np.zeros(2), kind=np.zeros(2, dtype=np.int64))
    ref = Forecast.static(states, boxes)
    xy = ref.xy.copy()
    xy[10:, 0, 1] += 0.25  # the near object strays 0.25 m sideways
    xy[:, 1, 0] += 7.0  # the far one (never within 30 m) 7 m
    es = states.copy()
    es[-1, 1] = 0.1
    other = Forecast(xy, ref.heading, ref.speed, ref.length, ref.width, ref.kind, es)
    near, expert = max_position_error(ref, other, near=30.0)
    assert near == pytest.approx(0.25)
    assert expert == pytest.approx(0.1)
    assert max_position_error(ref, other, near=1000.0)[0] == pytest.approx(7.0)
    with pytest.raises(ValueError, match="different scenes"):
        max_position_error(ref, Forecast.static(states, Boxes.empty()))


def test_forecast_validates_pruned_shape():
    boxes = Boxes(xy=np.zeros((2, 2)), heading=np.zeros(2), length=np.ones(2), width=np.ones(2), speed=np.zeros(2),
                  kind=np.zeros(2, dtype=np.int64))
    f = Forecast.static(np.zeros((DENSE_STEPS, 4)), boxes)
    with pytest.raises(ValueError, match="pruned"):
        Forecast(f.xy, f.heading, f.speed, f.length, f.width, f.kind, f.expert_states, np.zeros(3, dtype=bool))


def test_real_road_classes_untouched():
    """The forecast swaps classes of its copies only: highway-env's Road and the scene's vehicles keep theirs."""
    world = dense_world("EditWM/Merge-v0", seed=0, vehicles=6)
    classes = [type(v) for v in world.road.vehicles]
    run_forecast(*forecast_args(world))
    assert type(world.road) is Road
    assert [type(v) for v in world.road.vehicles] == classes
    assert not set(classes) & {c for c in _FAST_CLASSES.values() if c is not None}


def _accelerated_copy(road):
    """A deep copy of ``road`` on the accelerated classes (as run_forecast makes it), and a plain deep copy."""
    network = road.network
    fast = copy.deepcopy(road, {id(network): _ForecastNetwork(network)})
    fast.__class__ = _ForecastRoad
    for v in fast.vehicles:
        cls = _fast_class(type(v))
        if cls is not None:
            v.__class__ = cls
    return fast, copy.deepcopy(road)


@pytest.mark.parametrize("env_id", SCENARIOS)
def test_neighbour_search_matches_highway_env_ties_included(env_id):
    world = dense_world(env_id, seed=5)
    road = world.road
    # ties: a vehicle exactly level with another (same s, other lane where there is one) and one exactly on another
    a, b, c = road.vehicles[1], road.vehicles[2], road.vehicles[3]
    b.position = a.position + np.array([0.0, 4.0])
    c.position = a.position.copy()
    fast, plain = _accelerated_copy(road)
    fast._frame = _Frame([u for u in fast.vehicles + fast.objects if not isinstance(u, Landmark)])
    lanes = [(k1, k2, i) for k1, d in road.network.graph.items() for k2, g in d.items() for i in range(len(g))]
    for vf, vp in zip(fast.vehicles, plain.vehicles):
        for lane_index in [None] + lanes:
            got = fast.neighbour_vehicles(vf, lane_index)
            want = Road.neighbour_vehicles(plain, vp, lane_index)
            got_i = tuple(None if x is None else (fast.vehicles + fast.objects).index(x) for x in got)
            want_i = tuple(None if x is None else (plain.vehicles + plain.objects).index(x) for x in want)
            assert got_i == want_i, (lane_index, got_i, want_i)


def test_collision_prefilter_matches_highway_env():
    """Pairs placed from touching to beyond highway-env's spherical pre-check distance (and next to the ramp-end
    obstacle) get its crash flags and impacts, pair for pair in its order."""
    world = dense_world("EditWM/Merge-v0", seed=2, vehicles=6)
    road = world.road
    rng = np.random.default_rng(0)
    crashes = 0
    for trial in range(60):
        v = road.vehicles
        base = v[0].position.copy()
        # vehicle 1 from overlapping to past the pre-check radius (diagonal 5.39 m + speed x 0.1 s), from all sides
        angle = rng.uniform(0.0, 2 * np.pi)
        reach = v[0].diagonal + v[0].speed * 0.1
        v[1].position = base + rng.uniform(2.0, reach + 0.5) * np.array([np.cos(angle), np.sin(angle)])
        v[1].heading = v[0].heading + rng.normal(0.0, 0.3)
        v[2].position = v[1].position + rng.uniform(-6.0, 6.0, 2)  # a third, sometimes in the pile
        if road.objects and trial % 3 == 0:
            v[3].position = road.objects[0].position + np.array([rng.uniform(-5.0, -2.0), rng.uniform(-1.0, 1.0)])
        fast, plain = _accelerated_copy(road)
        for vf, vp in zip(fast.vehicles, plain.vehicles):
            vf.act({"steering": 0.0, "acceleration": 0.0})  # no decisions: collisions only
            vp.act({"steering": 0.0, "acceleration": 0.0})
        for _ in range(2):
            fast.step(0.1)
            Road.step(plain, 0.1)
            for vf, vp in zip(fast.vehicles + fast.objects, plain.vehicles + plain.objects):
                assert np.array_equal(vf.position, vp.position), trial
                assert (vf.crashed, vf.heading, vf.speed) == (vp.crashed, vp.heading, vp.speed), trial
                assert (vf.impact is None) == (vp.impact is None)
        crashes += plain.vehicles[1].crashed
    assert 10 <= crashes <= 50, f"vehicle 1 crashed in {crashes} of 60 trials: the placements miss the band"


def test_speed_benchmark_smoke(tmp_path, capsys):
    """benchmarks/speed.py runs end to end on a tiny scene, prints its table and writes its JSON."""
    import json

    from benchmarks import speed

    out = tmp_path / "speed.json"
    tiny = json.dumps({"scene": {"vehicles": 6, "duration": 5.0}, "camera": {"height": 16, "width": 32}})
    result = speed.main(["--scenario", "two_way", "--steps", "2", "--rl-steps", "2", "--config", tiny,
                         "--score-repeats", "1", "--no-progress", "--json", str(out)])
    text = capsys.readouterr().out
    for figure in ("raw highway-env", "env.step: forecast", "ratio env.step full / raw", "score_plans alone",
                   "bit for bit", "pruning error", "lane boxes change no score", "RL-throughput rows compare with"):
        assert figure in text
    saved = json.loads(out.read_text())
    assert saved["forecast_unpruned_bitwise_equal_to_highway_env"] is True and saved["lane_boxes_change_no_score"]
    # the RL rows (highway-v0 is their reference: --scenario highway only)
    rl = speed.rl_throughput(speed.Args(scenario="highway", rl_steps=2))
    assert set(rl) == {"editwm_kinematics_fast_reward", "editwm_full_scoring_no_cameras", "highway_env_highway_v0"}
    assert all(v > 0 for v in rl.values())
    assert saved["ms"]["step"]["n"] == 2 and saved["machine"]["cores"] >= 1
    assert result["ratio_full_vs_raw"] > 0
