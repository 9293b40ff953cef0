"""Speed: one EditWM ``env.step`` broken into its phases, against raw highway-env on the same scene, in one run.

    python -m benchmarks.speed --scenario highway --steps 30 --seed 0 --json runs/speed.json
    python -m benchmarks.speed --sweep --seed 100 --json runs/prune_fidelity.json   # the pruning margin's evidence

Per decision step, on the same world:

* **raw highway-env**: 0.5 s of simulation (5 sub-steps of ``road.act(); road.step(0.1)``) on a deep copy of the
  env's world with the same vehicles, on highway-env's own ``Road``;
* **EditWM env.step**, timed by wrapping the env's own pieces (in this process only; env.py is not changed):
  simulate (the 5 tracked sub-steps), cameras, forecast (the expert planner's ``run_forecast`` and the
  forecaster), candidates (``generate_candidates``), scoring (``score_plans``), and the rest ("other": action
  checks, observation, info);
* **the forecast before / after**: highway-env's loop on a deep copy of the whole env (``accelerated=False``, what
  the forecast was) against the default, on the same states, plus the accelerated road without pruning, which
  must agree with highway-env bit for bit, and the vectorised rollout (:mod:`editwm_env.forecast.vector_road`,
  the default where it applies), which must agree with the accelerated road bit for bit where numpy's array math
  is its scalar math;
* **pruning fidelity**: the largest position error, against the unpruned forecast, of the vehicles that come
  within 30 m of the (expert-driven) ego during the 4 s, and of the expert's own states;
* ``score_plans`` alone for the 96 candidates + the expert plan.

``--sweep`` instead measures the pruning fidelity over every scenario, two drivers (the expert, the keep-lane
candidate) and many states, for several margins: the evidence behind ``editwm_env.forecast.PRUNE_MARGIN``.

Prints a table of every figure with its target and PASS / MISS (with the factor it misses by), and writes the
figures and the machine (CPU model, cores, numpy / torch / highway-env versions) to ``--json``.
Timings are wall-clock on a possibly shared machine: compare ratios from one run, not ms across machines.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import platform
import sys
import time
from dataclasses import dataclass
from typing import Callable

import gymnasium as gym
import numpy as np
from highway_env.road.road import Road
from tqdm import tqdm

import editwm_env  # noqa: F401  (registers the environments)
from agents.cli import dataclass_parser, parse_config, parse_list, run_cli
import editwm_env.env as env_module
from editwm_env import forecast as forecast_module
from editwm_env.forecast import PRUNE_MARGIN, max_position_error
from editwm_env.forecast.vector_road import array_math_is_scalar_math, vector_forecast
from editwm_env.io import write_json
from editwm_env.scenarios import ENV_ID_BY_NAME, get_scenario

SCENARIO_IDS = ENV_ID_BY_NAME  # name -> Gymnasium id, a live view of the scenario registry
PHASES = ("simulate", "cameras", "forecast", "candidates", "scoring")
FIDELITY_NEAR = 30.0  # [m] vehicles that come this close to the ego during the forecast are the ones compared
FIDELITY_TOLERANCE = 1e-3  # [m] the bound tests/test_forecast.py holds the pruned forecast to
KEEP_LANE = 9  # candidate index: keep lane, speed delta 0 (16 x mode 'keep' + 4 brake profiles + delta index 5)


@dataclass
class Args:
    """Speed of the EditWM env step, phase by phase, against raw highway-env on the same scene."""

    scenario: str = "highway"
    """A registered scenario (editwm_env.scenarios: highway, merge, two_way, ...) or its id, e.g. EditWM/Highway-v0."""
    steps: int = 30
    """Decision steps to time (after reset); the episode is reset if it ends earlier."""
    seed: int = 0
    """Episode seed."""
    json: str = ""
    """Write the figures and the machine info to this JSON file (empty: do not)."""
    config: str = "{}"
    """JSON overrides of the environment config, e.g. '{"scene": {"vehicles": 30}}'."""
    score_repeats: int = 20
    """Repetitions of the standalone score_plans timing."""
    progress: bool = True
    """Show a progress bar."""
    sweep: bool = False
    """Instead of timing one scene: measure pruning fidelity over every scenario, two drivers and --sweep-seeds
    episodes each, for every margin in --sweep-margins (slow: minutes)."""
    sweep_margins: str = "150,250,350"
    """Comma-separated pruning margins [m] for --sweep."""
    sweep_seeds: int = 8
    """Episodes per scenario and driver for --sweep (seeds --seed ... --seed + N - 1)."""
    sweep_every: int = 5
    """--sweep compares the forecasts at every this many decisions."""
    forecasts: str = "reactive"
    """Other forecast modes (editwm_env.forecast.FORECASTERS) whose full env.step is also timed, each beside raw
    highway-env on its own states (same seed and steps, the oracle driving); empty skips them."""
    rl_steps: int = 30
    """Steps of the RL-throughput rows (EditWM with kinematics observations and no privileged info -- the reward's
    fast path -- and with the full 96-candidate scoring, beside highway-env's highway-v0 at the same 2 Hz decisions,
    10 Hz simulation, lanes and vehicle count; random actions, resets not timed); 0 skips them."""


def parse_args(argv=None) -> Args:
    p = dataclass_parser(Args)
    args = Args(**vars(p.parse_args(argv)))
    parse_list(args.sweep_margins, "--sweep-margins", float)
    if args.scenario not in SCENARIO_IDS and args.scenario not in SCENARIO_IDS.values():
        p.error(f"--scenario must be one of {', '.join(SCENARIO_IDS)} or their ids, got {args.scenario!r}")
    if args.steps < 1:
        p.error(f"--steps must be >= 1, got {args.steps}")
    parse_config(args.config)
    from editwm_env.forecast import FORECASTERS

    modes = parse_list(args.forecasts, "--forecasts", str, nonempty=False, choices=sorted(FORECASTERS), item="forecast")
    spec = get_scenario(args.scenario)
    unsupported = [m for m in modes if not spec.supports_forecast(m)]
    explicit = any(a == "--forecasts" or a.startswith("--forecasts=") for a in (argv if argv is not None else sys.argv[1:]))
    if unsupported and explicit:
        raise SystemExit(f"--forecasts {args.forecasts}: {', '.join(unsupported)} not available on scenario "
                         f"{spec.name!r} (it supports {', '.join(spec.forecasts)})")
    if unsupported:  # the default list: time the modes this scenario has
        print(f"note: scenario {spec.name!r} has no {', '.join(unsupported)} forecast; its row is skipped")
        args = dataclasses.replace(args, forecasts=",".join(m for m in modes if m not in unsupported))
    return args


# -- timers ---------------------------------------------------------------------------------------------------------
class Timers:
    """Wall time of named calls within the current step ([s], summed over calls)."""

    def __init__(self):
        self.now: dict[str, float] = {}

    def wrap(self, name: str, fn):
        def timed(*a, **kw):
            t0 = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                self.now[name] = self.now.get(name, 0.0) + time.perf_counter() - t0
        return timed


def instrument(env, timers: Timers) -> Callable[[], None]:
    """Wrap the env's phases with timers (this env instance and env.py's module globals); returns an undo."""
    u = env.unwrapped
    saved = {name: getattr(env_module, name) for name in ("generate_candidates", "score_plans")}
    planner, forecaster = u._expert_planner, u._forecaster  # the expert rollout and the forecast: one phase
    planner.plan = timers.wrap("forecast", planner.plan)
    forecaster.forecast = timers.wrap("forecast", forecaster.forecast)
    env_module.generate_candidates = timers.wrap("candidates", saved["generate_candidates"])
    env_module.score_plans = timers.wrap("scoring", saved["score_plans"])
    u._simulate = timers.wrap("simulate", u._simulate)
    u._render_cameras = timers.wrap("cameras", u._render_cameras)

    def undo() -> None:
        for name, fn in saved.items():
            setattr(env_module, name, fn)
        del u._simulate, u._render_cameras, planner.plan, forecaster.forecast
    return undo


def raw_step_ms(world, substeps: int = 5, dt: float = 0.1) -> float:
    """highway-env alone: ``substeps`` of road.act(); road.step(dt) on a deep copy of ``world``'s road [ms]."""
    sim = copy.deepcopy(world)
    road = sim.road
    if type(road) is not Road and issubclass(type(road), Road) and type(road).__module__.startswith("editwm_env"):
        road.__class__ = Road  # measure highway-env's own loop even if the scene adopts a faster road
    t0 = time.perf_counter()
    for _ in range(substeps):
        road.act()
        road.step(dt)
    return (time.perf_counter() - t0) * 1e3


def forecast_args(u) -> tuple:
    sc = u.config.scene
    return (u.world, u._ego, sc.expert_target_speed, sc.lane_change_expert, u._intent)


def time_ms(fn, *a, **kw):
    t0 = time.perf_counter()
    out = fn(*a, **kw)
    return (time.perf_counter() - t0) * 1e3, out


def bitwise_equal(a, b) -> bool:
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("xy", "heading", "speed", "expert_states"))


def machine() -> dict:
    from editwm_env.provenance import cpu_info, package_version

    return {"cpu": cpu_info()["model"], "cores": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform(), "numpy": np.__version__, "torch": package_version("torch"),
            "highway_env": package_version("highway-env"), "gymnasium": package_version("gymnasium")}


def stats(values) -> dict:
    a = np.asarray(values, dtype=np.float64)
    return {"median": float(np.median(a)), "mean": float(a.mean()), "n": int(a.size)}


# -- the run --------------------------------------------------------------------------------------------------------
def run(args: Args) -> dict:
    env_id = SCENARIO_IDS.get(args.scenario, args.scenario)
    cfg = parse_config(args.config)
    cfg.setdefault("privileged_info", True)  # the oracle's choice needs every candidate's score (scored anyway)
    env = gym.make(env_id, config=cfg)
    u = env.unwrapped
    obs, info = env.reset(seed=args.seed)

    timers = Timers()
    rows: dict[str, list] = {k: [] for k in ("raw", "step", *PHASES, "other", "forecast_reference",
                                             "forecast_unpruned", "forecast_vectorised", "forecast_default")}
    fidelity, expert_fidelity, pruned_counts, bitwise, vector_bitwise = [], [], [], True, True
    undo = instrument(env, timers)
    try:
        for _ in tqdm(range(args.steps), desc=f"speed {env_id}", disable=not args.progress):
            # the same state, three ways: highway-env's loop on a full deep copy, accelerated unpruned, default
            fa = forecast_args(u)
            t_ref, (f_ref, _) = time_ms(forecast_module.run_forecast, *fa, prune_margin=None, accelerated=False)
            t_acc, (f_acc, _) = time_ms(forecast_module.run_forecast, *fa, prune_margin=None, vectorised=False)
            t_vec, vec = time_ms(vector_forecast, *fa)
            t_def, (f_def, _) = time_ms(forecast_module.run_forecast, *fa)
            rows["forecast_reference"].append(t_ref)
            rows["forecast_unpruned"].append(t_acc)
            rows["forecast_default"].append(t_def)
            bitwise &= bitwise_equal(f_ref, f_acc)
            if vec is not None:
                rows["forecast_vectorised"].append(t_vec)
                vector_bitwise &= bitwise_equal(f_acc, vec[0])
            err, err_expert = max_position_error(f_acc, f_def, near=FIDELITY_NEAR)
            fidelity.append(err)
            expert_fidelity.append(err_expert)
            pruned_counts.append(int(f_def.pruned.sum()) if f_def.pruned is not None else 0)
            rows["raw"].append(raw_step_ms(u.world))

            action = int(np.argmax(info["candidate_epdms"]))  # the oracle keeps the episode going
            timers.now = {}
            t0 = time.perf_counter()
            obs, _, terminated, truncated, info = env.step(action)
            total = (time.perf_counter() - t0) * 1e3
            phase = {k: timers.now.get(k, 0.0) * 1e3 for k in PHASES}
            rows["step"].append(total)
            for k in PHASES:
                rows[k].append(phase[k])
            rows["other"].append(total - sum(phase.values()))
            if terminated or truncated:
                obs, info = env.reset(seed=args.seed + 1000 + len(rows["step"]))
    finally:
        undo()

    # score_plans alone, 96 candidates + the expert, on the last state, called exactly as the env calls it
    # and, alternating with it, the same call with every lane evaluated at every corner (no lane boxes,
    # metrics.geometry.lanes_near): the boxes' gain, and a check that they change no score
    from editwm_env.metrics import geometry

    near = geometry.lanes_near
    u._score_all()  # warm
    score_ms, every_ms, same = [], [], True
    for _ in range(args.score_repeats):
        ms, boxed = time_ms(u._score_all)
        score_ms.append(ms)
        geometry.lanes_near = lambda *a, **k: None
        try:
            ms, every = time_ms(u._score_all)
        finally:
            geometry.lanes_near = near
        every_ms.append(ms)
        same &= bool(np.array_equal(boxed.raw, every.raw) and np.array_equal(boxed.epdms, every.epdms))
    n_lanes = len(u.roadmap.lanes)
    n_vehicles = len(u.world.road.vehicles) - 1
    env.close()

    s = {k: stats(v) for k, v in rows.items() if v}
    without = np.asarray(rows["step"]) - np.asarray(rows["forecast"]) - np.asarray(rows["scoring"])
    s["step_without_forecast_scoring"] = stats(without)
    s["score_plans_alone"] = stats(score_ms)
    s["score_plans_every_lane"] = stats(every_ms)
    raw = s["raw"]["median"]
    result = {
        "env_id": env_id,
        "seed": args.seed,
        "steps": args.steps,
        "config": cfg,
        "other_vehicles": n_vehicles,
        "candidates": int(u._candidates.shape[0]),
        "lanes": n_lanes,
        "lane_boxes_change_no_score": same,
        "prune_margin": PRUNE_MARGIN,
        "ms": s,
        "steps_per_s": 1e3 / s["step"]["median"],
        "steps_per_s_without_forecast_scoring": 1e3 / s["step_without_forecast_scoring"]["median"],
        "raw_steps_per_s": 1e3 / raw,
        "ratio_without_forecast_scoring_vs_raw": s["step_without_forecast_scoring"]["median"] / raw,
        "ratio_full_vs_raw": s["step"]["median"] / raw,
        "forecast_speedup": s["forecast_reference"]["median"] / s["forecast_default"]["median"],
        "forecast_unpruned_bitwise_equal_to_highway_env": bool(bitwise),
        "forecast_vectorised_states": len(rows["forecast_vectorised"]),
        "forecast_vectorised_bitwise_equal_to_accelerated": bool(vector_bitwise),
        "vectorised_speedup": (s["forecast_unpruned"]["median"] / s["forecast_vectorised"]["median"]
                               if rows["forecast_vectorised"] else None),
        "array_math_is_scalar_math": array_math_is_scalar_math(),
        "fidelity_max_error_m": float(max(fidelity)),
        "fidelity_expert_max_error_m": float(max(expert_fidelity)),
        "fidelity_near_m": FIDELITY_NEAR,
        "pruned_vehicles_mean": float(np.mean(pruned_counts)),
        "machine": machine(),
    }
    return result


# -- pruning fidelity over many states ------------------------------------------------------------------------------
def sweep(args: Args) -> dict:
    """Largest pruned-vs-full error (near vehicles, expert) per scenario, driver and margin; forecast ms. On the
    accelerated road (the vectorised rollout, the default where it applies, prunes nothing)."""
    margins = parse_list(args.sweep_margins, "--sweep-margins", float)
    overrides = parse_config(args.config)
    rows = []
    for name, env_id in SCENARIO_IDS.items():
        for driver in ("expert", "keep_lane"):
            cfg = {**overrides, "render_cameras": False, "action_mode": "trajectory" if driver == "expert" else
                   "candidate"}
            near = {m: [] for m in margins}
            expert = {m: [] for m in margins}
            ms = {m: [] for m in [None, *margins]}
            pruned = {m: [] for m in margins}
            seeds = range(args.seed, args.seed + args.sweep_seeds)
            for seed in tqdm(seeds, desc=f"sweep {name} {driver}", disable=not args.progress):
                env = gym.make(env_id, config=cfg)
                u = env.unwrapped
                _, info = env.reset(seed=seed)
                for t in range(u.config.scene.decisions):
                    if t % args.sweep_every == 0:
                        fa = forecast_args(u)
                        t_full, (full, _) = time_ms(forecast_module.run_forecast, *fa, prune_margin=None,
                                                    vectorised=False)
                        ms[None].append(t_full)
                        for m in margins:
                            t_m, (f, _) = time_ms(forecast_module.run_forecast, *fa, prune_margin=m, vectorised=False)
                            e_near, e_expert = max_position_error(full, f, near=FIDELITY_NEAR)
                            near[m].append(e_near)
                            expert[m].append(e_expert)
                            ms[m].append(t_m)
                            pruned[m].append(int(f.pruned.sum()))
                    action = info["expert_plan"] if driver == "expert" else KEEP_LANE
                    _, _, terminated, truncated, info = env.step(action)
                    if terminated or truncated:
                        break
                env.close()
            for m in margins:
                rows.append({"scenario": name, "driver": driver, "margin": m, "states": len(near[m]),
                             "near_max": max(near[m]), "expert_max": max(expert[m]),
                             "pruned_mean": float(np.mean(pruned[m])), "ms_mean": float(np.mean(ms[m])),
                             "ms_unpruned_mean": float(np.mean(ms[None]))})
    summary = {m: {"near_max": max(r["near_max"] for r in rows if r["margin"] == m),
                   "expert_max": max(r["expert_max"] for r in rows if r["margin"] == m),
                   "states": sum(r["states"] for r in rows if r["margin"] == m)} for m in margins}
    return {"rows": rows, "summary": summary, "default_margin": PRUNE_MARGIN, "near_m": FIDELITY_NEAR,
            "seeds": list(range(args.seed, args.seed + args.sweep_seeds)), "every": args.sweep_every,
            "machine": machine()}


def sweep_table(r: dict) -> str:
    lines = [f"pruning fidelity: largest error vs the unpruned forecast, vehicles within {r['near_m']:g} m of the ego "
             f"and the expert's states; seeds {r['seeds'][0]}..{r['seeds'][-1]}, every {r['every']}th decision",
             f"{'scenario':<9}{'driver':<11}{'margin':>7}{'states':>7}{'pruned':>8}{'near err':>11}{'expert err':>12}"
             f"{'ms':>8}{'ms full':>9}", "-" * 82]
    for row in r["rows"]:
        lines.append(f"{row['scenario']:<9}{row['driver']:<11}{row['margin']:>6g} {row['states']:>7}"
                     f"{row['pruned_mean']:>8.1f}{row['near_max']:>11.2g}{row['expert_max']:>12.2g}"
                     f"{row['ms_mean']:>8.1f}{row['ms_unpruned_mean']:>9.1f}")
    lines.append("-" * 82)
    for m, v in r["summary"].items():
        mark = "  <- default" if m == r["default_margin"] else ""
        lines.append(f"margin {m:g} m: {v['states']} states, near err max {v['near_max']:.2g} m, expert err max "
                     f"{v['expert_max']:.2g} m, tolerance {FIDELITY_TOLERANCE:g} m: "
                     f"{verdict(max(v['near_max'], v['expert_max']), FIDELITY_TOLERANCE)}{mark}")
    return "\n".join(lines)


# -- the table ------------------------------------------------------------------------------------------------------
def verdict(value: float, target: float | None) -> str:
    if target is None:
        return ""
    if value <= target:
        return "PASS"
    return f"MISS (x{value / target:.2f})"


def table(r: dict) -> str:
    s = r["ms"]
    lines = [f"EditWM speed, {r['env_id']}, seed {r['seed']}, {r['steps']} steps, {r['other_vehicles']} other "
             f"vehicles, {r['candidates']} candidates; {r['machine']['cpu']} ({r['machine']['cores']} cores)",
             f"{'figure':<50}{'median':>11}{'mean':>11}{'target':>11}  status"]
    rule = "-" * 96
    lines.append(rule)

    def row(name, key, unit="ms", target=None, value=None):
        med = s[key]["median"] if value is None else value
        mean = s[key]["mean"] if value is None else float("nan")
        fmt = (lambda x: f"{x:.2f} {unit}") if unit else (lambda x: f"{x:.2f}")
        mean_s = "" if np.isnan(mean) else fmt(mean)
        tgt = "" if target is None else f"<= {target:g} {unit}".rstrip()
        lines.append(f"{name:<50}{fmt(med):>11}{mean_s:>11}{tgt:>11}  {verdict(med, target)}")

    row("raw highway-env, 0.5 s (5 sub-steps)", "raw")
    row("env.step: simulate (5 tracked sub-steps)", "simulate")
    row("env.step: cameras (4 views)", "cameras")
    row("env.step: forecast (4 s look-ahead)", "forecast")
    row("env.step: candidates (96)", "candidates")
    row("env.step: scoring (96 + expert)", "scoring")
    row("env.step: other (actions, observation, info)", "other")
    row("env.step total", "step")
    row("env.step without forecast and scoring", "step_without_forecast_scoring")
    lines.append(rule)
    for name, key in (("steps/s: env.step", "steps_per_s"),
                      ("steps/s: env.step without forecast and scoring", "steps_per_s_without_forecast_scoring"),
                      ("steps/s: raw highway-env", "raw_steps_per_s")):
        lines.append(f"{name:<50}{r[key]:>11.1f}")
    ratio_wo, ratio_full = r["ratio_without_forecast_scoring_vs_raw"], r["ratio_full_vs_raw"]
    lines.append(f"{'ratio env.step w/o forecast+scoring / raw':<50}{ratio_wo:>10.2f}x{'':>11}{'<= 1.5x':>11}  "
                 f"{verdict(ratio_wo, 1.5)}")
    lines.append(f"{'ratio env.step full / raw':<50}{ratio_full:>10.2f}x{'':>11}{'<= 3x':>11}  "
                 f"{verdict(ratio_full, 3.0)}")
    row("score_plans alone, 96 + expert", "score_plans_alone", target=10.0)
    row(f"score_plans, every one of {r['lanes']} lanes at every corner", "score_plans_every_lane")
    ok = r["lane_boxes_change_no_score"]
    lines.append(f"{'lane boxes change no score, bit for bit':<50}{'yes' if ok else 'NO':>11}{'':>11}{'yes':>11}  "
                 f"{'PASS' if ok else 'MISS'}")
    lines.append(rule)
    row("forecast before: highway-env loop, full deepcopy", "forecast_reference")
    row("forecast: accelerated road, no pruning", "forecast_unpruned")
    n_vec = r["forecast_vectorised_states"]
    if n_vec:
        row(f"forecast: vectorised ({n_vec} of {r['steps']} states)", "forecast_vectorised")
        lines.append(f"{'vectorised speed-up (accelerated / vectorised)':<50}{r['vectorised_speedup']:>10.2f}x")
        ok = r["forecast_vectorised_bitwise_equal_to_accelerated"]
        want = "yes" if r["array_math_is_scalar_math"] else "(rounding)"
        lines.append(f"{'vectorised == accelerated, bit for bit':<50}{'yes' if ok else 'NO':>11}{'':>11}{want:>11}  "
                     f"{'PASS' if ok or not r['array_math_is_scalar_math'] else 'MISS'}")
    else:
        lines.append(f"{'forecast: vectorised':<50}{'n/a':>11}  (this road is rolled on the accelerated road)")
    row(f"forecast after: default (prune margin {r['prune_margin']:g} m)", "forecast_default")
    lines.append(f"{'forecast speed-up (before / after, medians)':<50}{r['forecast_speedup']:>10.2f}x")
    lines.append(f"{'accelerated unpruned == highway-env, bit for bit':<50}"
                 f"{'yes' if r['forecast_unpruned_bitwise_equal_to_highway_env'] else 'NO':>11}{'':>11}{'yes':>11}  "
                 f"{'PASS' if r['forecast_unpruned_bitwise_equal_to_highway_env'] else 'MISS'}")
    lines.append(f"{'vehicles pruned per forecast (mean)':<50}{r['pruned_vehicles_mean']:>11.1f}")
    near = f"pruning error, vehicles within {r['fidelity_near_m']:g} m of ego (max)"
    for name, key in ((near, "fidelity_max_error_m"), ("pruning error, expert states (max)",
                                                        "fidelity_expert_max_error_m")):
        v = r[key]
        lines.append(f"{name:<50}{v:>9.2g} m{'':>11}{f'<= {FIDELITY_TOLERANCE:g} m':>11}  "
                     f"{verdict(v, FIDELITY_TOLERANCE)}")
    return "\n".join(lines)


def rl_throughput(args: Args) -> dict:
    """Env steps/s of the RL setting against highway-env's highway-v0 at the same decision rate and traffic. The
    variants are stepped in turn, one step each (the order rotating), so that the machine's drift falls on all of
    them alike; resets are not timed."""
    env_id = SCENARIO_IDS.get(args.scenario, args.scenario)
    scene = gym.make(env_id).unwrapped.config.scene
    highway = {"simulation_frequency": 10, "policy_frequency": 2, "lanes_count": scene.lanes,
               "vehicles_count": scene.vehicles, "duration": scene.duration}
    variants = {"editwm_kinematics_fast_reward": (env_id, {"observation": {"type": "kinematics"}}),
                "editwm_full_scoring_no_cameras": (env_id, {"render_cameras": False}),
                "highway_env_highway_v0": ("highway-v0", highway)}
    envs = {}
    for name, (gid, cfg) in variants.items():
        env = envs[name] = gym.make(gid, config=cfg)
        env.action_space.seed(args.seed)
        env.reset(seed=args.seed)
    spent, resets = dict.fromkeys(envs, 0.0), dict.fromkeys(envs, 0)
    names = list(envs)
    for k in range(args.rl_steps):
        for name in names[k % len(names):] + names[:k % len(names)]:
            env = envs[name]
            a = env.action_space.sample()
            t0 = time.perf_counter()
            _, _, terminated, truncated, _ = env.step(a)
            spent[name] += time.perf_counter() - t0
            if terminated or truncated:
                resets[name] += 1
                env.reset(seed=args.seed + 1 + resets[name])
    for env in envs.values():
        env.close()
    return {name: args.rl_steps / spent[name] for name in envs}


def forecast_modes(args: Args) -> dict:
    """Per mode in ``--forecasts``: medians of the full privileged env.step, of raw highway-env on the same states
    and of the forecaster's own call [ms], and the step / raw ratio."""
    env_id = SCENARIO_IDS.get(args.scenario, args.scenario)
    out = {}
    for mode in parse_list(args.forecasts, "--forecasts", str, nonempty=False):
        env = gym.make(env_id, config={**parse_config(args.config), "privileged_info": True, "forecast": mode})
        u, timers = env.unwrapped, Timers()
        u._forecaster.forecast = timers.wrap("forecaster", u._forecaster.forecast)
        _, info = env.reset(seed=args.seed)
        rows: dict[str, list] = {"step": [], "raw": [], "forecaster": []}
        for k in range(args.steps):
            rows["raw"].append(raw_step_ms(u.world))
            timers.now = {}
            t, (_, _, terminated, truncated, info) = time_ms(env.step, int(np.argmax(info["candidate_epdms"])))
            rows["step"].append(t)
            rows["forecaster"].append(timers.now.get("forecaster", 0.0) * 1e3)
            if terminated or truncated:
                _, info = env.reset(seed=args.seed + 1000 + k)
        env.close()
        med = {k: float(np.median(v)) for k, v in rows.items()}
        out[mode] = {"step_ms": med["step"], "raw_ms": med["raw"], "forecaster_ms": med["forecaster"],
                     "ratio_full_vs_raw": med["step"] / med["raw"]}
    return out


def main(argv=None) -> dict:
    args = parse_args(argv)
    if args.sweep:
        result = sweep(args)
        print(sweep_table(result))
    else:
        result = run(args)
        print(table(result))
        if args.forecasts:
            result["forecast_modes"] = modes = forecast_modes(args)
            for mode, m in modes.items():
                print(f"forecast {mode!r}: env.step {m['step_ms']:.2f} ms (forecaster {m['forecaster_ms']:.2f} ms), raw "
                      f"highway-env {m['raw_ms']:.2f} ms on the same states: {m['ratio_full_vs_raw']:.2f}x "
                      f"(default forecast above: {result['ratio_full_vs_raw']:.2f}x)")
        if args.rl_steps and get_scenario(args.scenario).name != "highway":
            print("note: the RL-throughput rows compare with highway-env's highway-v0, so they run with --scenario "
                  "highway only (--rl-steps 0 silences this)")
        elif args.rl_steps:
            result["rl_steps_per_s"] = rl = rl_throughput(args)
            print("RL throughput, env steps/s (random actions, same decision rate and traffic, stepped in turn): "
                  + ", ".join(f"{k} {v:.1f}" for k, v in rl.items()))
            ratio = rl["editwm_kinematics_fast_reward"] / rl["highway_env_highway_v0"]
            result["rl_ratio_vs_highway_v0"] = ratio
            print(f"{'ratio RL steps/s (kinematics, fast reward) / highway-v0':<50}{ratio:>10.2f}x{'':>10}"
                  f"{'>= 1x':>11}  {'PASS' if ratio >= 1 else f'MISS (x{1 / ratio:.2f})'}")
    if args.json:
        from editwm_env.provenance import provenance

        record = {**result, "provenance": provenance(config=dataclasses.asdict(args))}
        out = write_json(args.json, record, indent=2, default=str)
        print(f"wrote {out}")
    return result


if __name__ == "__main__":
    run_cli(main)
