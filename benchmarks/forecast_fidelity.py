"""Fidelity of the forecast modes against the ground truth: ``reactive`` vs ``exact`` and ``expert`` vs ``exact``.

    python -m benchmarks.forecast_fidelity --pairs 500 --json runs/forecast_fidelity.json

(state, plan) pairs from every scenario with both per-plan modes: states from episodes driven by ``--driver``
(seeds ``--seed`` ...; ``expert``: the expert plan executed at every decision, ``oracle``: the candidate of the best
per-step EPDMS, whose states are the risky ones a closed-loop agent drives to) at seeded decision times, plans drawn
uniformly from that decision's 96 candidates. For each pair the plan's future of the other road users is forecast three ways -- ``exact`` (a
highway-env copy rolled 4 s with the ego tracking the plan: the truth), ``reactive`` and the shared ``expert``
future -- and compared:

* **position error at 4 s** [m] of the vehicles within ``--near`` m of the ego now: median, p95 and max over
  every (pair, vehicle);
* **NC and TTC agreement**: the share of pairs whose plan gets the same raw (unfiltered) NC, and TTC, against the
  mode's future as against the exact one (target >= 99 %);
* the same on the **interacting** pairs only: those where the exact future differs from the shared one by more
  than 0.1 m for a near vehicle (the pairs a reactive forecast exists for; most pairs are not).

Exact rollouts cost 0.1-0.4 s each, so 500 pairs take about 5-10 minutes on one core.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import editwm_env  # noqa: F401  (registers the environments)
from agents.cli import dataclass_parser, merge_nested, parse_config, parse_list, run_cli
from editwm_env.forecast import Forecast
from editwm_env.forecast.exact import ExactForecaster
from editwm_env.forecast.reactive import ReactiveForecaster
from editwm_env.io import write_json
from editwm_env.metrics import INDEX, score_plans
from editwm_env.scenarios import ENV_ID_BY_NAME, get_scenario

__all__ = ["Args", "collect", "summarise", "main"]

MODES = ("reactive", "expert")
DRIVERS = ("expert", "oracle")
INTERACTION_M = 0.1  # [m] a pair interacts if the exact future moves a near vehicle this far from the shared one


def _measurable(name: str) -> bool:
    """Whether scenario ``name`` has both per-plan modes compared here (the junctions have neither reactive ...)."""
    spec = get_scenario(name)
    return spec.supports_forecast("reactive") and spec.supports_forecast("exact")


@dataclass
class Args:
    """Reactive and shared-expert futures against exact per-plan rollouts, over (state, plan) pairs."""

    pairs: int = 500
    """(state, plan) pairs in all (split evenly over the scenarios)."""
    scenarios: str = ",".join(n for n in ENV_ID_BY_NAME if _measurable(n))
    """Comma-separated registered scenarios that have the reactive and exact forecasts (the default: all of
    those)."""
    plans_per_state: int = 4
    """Candidates drawn (without replacement) at each state."""
    states_per_episode: int = 3
    """Decision times drawn per episode."""
    driver: str = "expert"
    """Who drives the episodes the states come from: expert (the expert plan) or oracle (the candidate with the
    best per-step EPDMS under the default forecast: agent-driven states, closer ones)."""
    seed: int = 20_000
    """First episode seed (episode seeds are consecutive); also seeds the draws."""
    near: float = 50.0
    """[m] vehicles this close to the ego now are the ones whose 4 s position error is measured."""
    config: str = "{}"
    """JSON overrides of the env config, e.g. '{"scene": {"vehicles": 5}}' (the default: each scenario's own scene)."""
    json: str = ""
    """Write the per-pair records and the summary to this JSON file (empty: do not)."""
    progress: bool = True
    """Show a progress bar."""


def parse_args(argv=None) -> Args:
    p = dataclass_parser(Args)
    args = Args(**vars(p.parse_args(argv)))
    for name in parse_list(args.scenarios, "--scenarios", str):
        if name not in ENV_ID_BY_NAME:
            p.error(f"--scenarios: unknown scenario {name!r}; registered: {', '.join(ENV_ID_BY_NAME)}")
        if not _measurable(name):
            raise SystemExit(f"--scenarios: scenario {name!r} has no reactive or no exact forecast (it supports "
                             f"{', '.join(get_scenario(name).forecasts)}); scenarios with both: {Args.scenarios}")
    if args.pairs < 1 or args.plans_per_state < 1 or args.states_per_episode < 1:
        p.error("--pairs, --plans-per-state and --states-per-episode must be >= 1")
    if args.plans_per_state > 96:
        p.error(f"--plans-per-state must be <= 96 (the candidates), got {args.plans_per_state}")
    if args.driver not in DRIVERS:
        raise SystemExit(f"--driver must be one of {', '.join(DRIVERS)}, got {args.driver!r}")
    parse_config(args.config)  # a clear error before any work
    return args


def _nc_ttc(inputs, idx: np.ndarray, future: Forecast) -> np.ndarray:
    """Raw NC and TTC ``(P, 2)`` of the candidates ``idx (P,)`` against ``future`` (per plan with P futures, or
    shared); the expert row (needed by score_plans, not reported) gets the shared future."""
    if future.per_plan:
        shared = inputs.forecast.plan(0) if inputs.forecast.per_plan else inputs.forecast
        future = Forecast.stack([future.plan(k) for k in range(len(idx))] + [shared])
    kw = {**inputs.kwargs(), "plans_ego": inputs.plans_ego[idx], "forecast": future, "apply_human_filter": False}
    raw = score_plans(**kw).raw
    return raw[:, [INDEX["NC"], INDEX["TTC"]]]


def pair_records(env, rng: np.random.Generator, args: Args, scenario: str, seed: int, decision: int) -> list[dict]:
    """The records of the plans drawn at the current state of ``env`` (an EditWM env with the default forecast)."""
    u = env.unwrapped
    inputs = u.scoring_inputs()
    idx = np.sort(rng.choice(inputs.plans_ego.shape[0], size=args.plans_per_state, replace=False))
    plans = u._plans_world()[idx]
    shared = u._expert.world_future
    t0 = time.perf_counter()
    exact = ExactForecaster(u.config.tracker).forecast(u.world, u._ego, plans, u._expert)
    t1 = time.perf_counter()
    reactive = ReactiveForecaster(u.config.tracker).forecast(u.world, u._ego, plans, u._expert)
    t2 = time.perf_counter()
    futures = {"exact": exact, "reactive": reactive, "expert": shared}
    scores = {name: _nc_ttc(inputs, idx, f) for name, f in futures.items()}
    ego0 = inputs.ego_state[:2]
    near = (np.linalg.norm(shared.xy[0] - ego0, axis=-1) <= args.near) & (shared.kind == 0)
    records = []
    for k, i in enumerate(idx):
        truth = exact.xy[k, -1][near]
        rec = {"scenario": scenario, "seed": seed, "decision": decision, "candidate": int(i),
               "near_vehicles": int(near.sum()), "exact_ms": (t1 - t0) * 1e3 / len(idx),
               "reactive_ms": (t2 - t1) * 1e3 / len(idx),
               "interacting": bool(near.any() and np.linalg.norm(exact.xy[k][:, near] - shared.xy[:, near],
                                                                  axis=-1).max() > INTERACTION_M),
               "nc_exact": float(scores["exact"][k, 0]), "ttc_exact": float(scores["exact"][k, 1])}
        for mode in MODES:
            xy = futures[mode].xy[k, -1] if futures[mode].per_plan else futures[mode].xy[-1]
            rec[f"err_{mode}"] = np.linalg.norm(xy[near] - truth, axis=-1).tolist()
            rec[f"nc_{mode}"], rec[f"ttc_{mode}"] = float(scores[mode][k, 0]), float(scores[mode][k, 1])
        records.append(rec)
    return records


def collect(args: Args) -> list[dict]:
    """Drive expert episodes per scenario and record ``--pairs`` (state, plan) pairs."""
    scenarios = parse_list(args.scenarios, "--scenarios", str)
    per_scenario = -(-args.pairs // len(scenarios))
    rng = np.random.default_rng(args.seed)
    records: list[dict] = []
    bar = tqdm(total=per_scenario * len(scenarios), desc="forecast fidelity", disable=not args.progress)
    config = merge_nested(parse_config(args.config), {"render_cameras": False, "action_mode": "trajectory",
                                                      "privileged_info": args.driver == "oracle"})
    for scenario in scenarios:
        got, seed = 0, args.seed
        env = gym.make(ENV_ID_BY_NAME[scenario], config=config)
        while got < per_scenario:
            obs, info = env.reset(seed=seed)
            decisions = env.unwrapped.config.scene.decisions
            times = set(rng.choice(decisions, size=min(args.states_per_episode, decisions), replace=False).tolist())
            for t in range(decisions):
                if t in times and got < per_scenario:
                    new = pair_records(env, rng, args, scenario, seed, t)[:per_scenario - got]
                    records += new
                    got += len(new)
                    bar.update(len(new))
                plan = (info["expert_plan"] if args.driver == "expert"
                        else obs["candidates"][int(np.argmax(info["candidate_epdms"]))])
                obs, _, terminated, truncated, info = env.step(plan)
                if terminated or truncated or got >= per_scenario:
                    break
            seed += 1
        env.close()
    bar.close()
    return records[:args.pairs]


def summarise(records: list[dict]) -> dict:
    """Position errors (median, p95, max) and NC / TTC agreement per mode, on all pairs and the interacting ones."""
    out = {"pairs": len(records), "interacting_pairs": sum(r["interacting"] for r in records),
           "scenarios": sorted({r["scenario"] for r in records}),
           "exact_ms_mean": float(np.mean([r["exact_ms"] for r in records])) if records else float("nan"),
           "reactive_ms_mean": float(np.mean([r["reactive_ms"] for r in records])) if records else float("nan")}
    for subset, rows in (("all", records), ("interacting", [r for r in records if r["interacting"]])):
        for mode in MODES:
            err = np.concatenate([np.asarray(r[f"err_{mode}"], dtype=np.float64) for r in rows]) if rows else \
                np.zeros(0)
            cell = {"vehicles": int(err.size)}
            for name, q in (("median", 50), ("p95", 95)):
                cell[f"err_{name}_m"] = float(np.percentile(err, q)) if err.size else float("nan")
            cell["err_max_m"] = float(err.max()) if err.size else float("nan")
            for metric in ("nc", "ttc"):
                agree = [r[f"{metric}_{mode}"] == r[f"{metric}_exact"] for r in rows]
                cell[f"{metric}_agreement"] = float(np.mean(agree)) if agree else float("nan")
            out[f"{subset}/{mode}"] = cell
    return out


def table(s: dict) -> str:
    lines = [f"forecast fidelity vs exact: {s['pairs']} (state, plan) pairs ({s['interacting_pairs']} interacting) "
             f"from {', '.join(s['scenarios'])}, {s.get('driver', 'expert')}-driven states; exact "
             f"{s['exact_ms_mean']:.0f} ms / plan, reactive "
             f"{s['reactive_ms_mean']:.1f} ms / plan (for these few plans)",
             f"{'pairs':<12}{'mode':<10}{'vehicles':>9}{'err med':>10}{'err p95':>10}{'err max':>10}{'NC agree':>10}"
             f"{'TTC agree':>11}", "-" * 82]
    for subset in ("all", "interacting"):
        for mode in MODES:
            c = s[f"{subset}/{mode}"]
            lines.append(f"{subset:<12}{mode:<10}{c['vehicles']:>9}{c['err_median_m']:>9.2f}m{c['err_p95_m']:>9.2f}m"
                         f"{c['err_max_m']:>9.2f}m{100 * c['nc_agreement']:>9.1f}%{100 * c['ttc_agreement']:>10.1f}%")
    lines.append("target: NC and TTC agreement >= 99 % (reactive vs exact, all pairs)")
    return "\n".join(lines)


def main(argv=None) -> dict:
    args = parse_args(argv)
    records = collect(args)
    summary = {**summarise(records), "driver": args.driver}
    print(table(summary))
    if args.json:
        from editwm_env.provenance import provenance

        out = write_json(args.json, {"summary": summary, "records": records,
                                     "provenance": provenance(config=dataclasses.asdict(args))}, indent=2)
        print(f"wrote {out}")
    return summary


if __name__ == "__main__":
    run_cli(main)
