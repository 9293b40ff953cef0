"""Decision audit: what the per-step score knew at every decision an agent took, in closed loop.

    python -m benchmarks.audit --agent nofuture --checkpoints checkpoints/seed1 --scenarios highway --seed-start 30000 --num-seeds 10 --out runs/audit/seed1

The agent drives as in ``benchmarks.closed_loop`` (the same episode, bit for bit: scoring every candidate changes no
state), while the env also scores all 96 candidates with the privileged per-step EPDMS. An agent that is not
privileged never sees those scores: their keys (``editwm_env.env.PRIVILEGED_INFO``) are removed from ``info`` before
it acts (benchmarks.closed_loop.episode, which runs the episode). Per decision it records the chosen candidate's true EPDMS, NC and TTC, the best candidate's EPDMS (regret = best -
chosen), whether a candidate without a collision (NC = 1) was on offer, and, for an agent that exposes its own scores
(``last_scores``: the learned planners), its score for the chosen plan and for the best one.

Per episode and, in ``summary``, per scenario:

    unsafe_picks   share of decisions where the chosen plan collides at fault within 4 s (NC < 1) while a plan
                   that does not was on offer
    regret         mean best - chosen EPDMS
    foreseen       for an at-fault collision: the decisions in a row, up to the last, whose chosen plan had NC < 1
                   (how long before the crash the per-step score saw it coming)
    avoidable      an at-fault collision where, at the first of those decisions, a plan with NC = 1 was on offer

The agent must pick candidates (``action_mode="candidate"``): a plan of its own is not among the scored ones.
Writes ``<out>/audit.json`` (per-episode rows, each decision under ``trace``, the summary, provenance) and ``audit.png``
(timelines of the at-fault episodes: the best and the chosen plan's true EPDMS, the agent's own score of its pick).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import editwm_env  # noqa: F401  (registers the environments)
from agents import Agent, AgentError, agent_spec, env_config_for, make_agent
from agents.cli import dataclass_cli, parse_config, parse_scenarios, run_cli
from benchmarks.closed_loop import episode
from editwm_env.io import write_json
from editwm_env.metrics import INDEX
from editwm_env.provenance import provenance
from editwm_env.scenarios import ENV_ID_BY_NAME
from editwm_env.wrappers import RecordEpisodeMetrics

__all__ = ["Args", "audit_episode", "episode_verdict", "summarise", "main"]


@dataclass
class Args:
    """Audit an agent's closed-loop decisions against the privileged per-step scores of every candidate."""

    agent: str = "nofuture"
    """One agent that picks candidates: a registered name (agents.available_agents()) or package.module:Attribute."""
    scenarios: str = "highway"
    """Comma-separated registered scenarios (editwm_env.scenarios), or 'all'."""
    num_seeds: int = 10
    """Episodes per scenario."""
    seed_start: int = 30_000
    """First episode seed (default: the held-out seeds that are neither collected nor the README's benchmark)."""
    config: str = '{"camera": {"height": 64, "width": 128}, "scene": {"duration": 30.0}}'
    """JSON overrides of the environment config (default: the benchmark's camera size and episode length)."""
    checkpoints: str = "checkpoints/default"
    """Learned agents only: checkpoint root with encoder/, world_model/ and scorer/."""
    out: str = "runs/audit"
    """Output directory: audit.json and audit.png."""


def make_env(scenario: str, agent: Agent, overrides: dict) -> gym.Env:
    """``agent``'s env of ``scenario`` (its stated config merged with ``overrides``) that also scores every
    candidate: privileged_info on, which the agent's own config may not ask for (its info is stripped instead)."""
    cfg = env_config_for(agent, overrides, source="--config")
    cfg["privileged_info"] = True
    return RecordEpisodeMetrics(gym.make(ENV_ID_BY_NAME[scenario], config=cfg))


def audit_episode(env: gym.Env, agent: Agent, seed: int) -> dict:
    """One episode, run by :func:`benchmarks.closed_loop.episode` (which hides the privileged keys from an agent
    that is not privileged): the wrapper's episode metrics, its verdicts and ``trace``, one dict per decision (see
    the module)."""
    decisions = []

    def watch(a, info: dict) -> None:
        if not isinstance(a, (int, np.integer)):
            raise SystemExit(f"agent {getattr(agent, 'name', agent)!r} returned a plan, not a candidate index: the "
                             "audit scores candidates only (action_mode='candidate')")
        a = int(a)
        epdms, comp = np.asarray(info["candidate_epdms"]), np.asarray(info["candidate_scores"])
        best = int(np.argmax(epdms))
        d = {"t": float(info["time"]), "action": a, "best": best, "chosen_epdms": float(epdms[a]),
             "best_epdms": float(epdms[best]), "chosen_nc": float(comp[a, INDEX["NC"]]),
             "chosen_ttc": float(comp[a, INDEX["TTC"]]), "safe_on_offer": bool((comp[:, INDEX["NC"]] >= 1.0).any())}
        own = getattr(agent, "last_scores", None)
        if own is not None:
            d["own_chosen"], d["own_best"] = float(own[a]), float(own[best])
        decisions.append(d)

    row = episode(env, agent, seed, watch)
    return {**row, **episode_verdict(decisions, bool(row["collision_at_fault"])), "trace": decisions}


def episode_verdict(decisions: list[dict], at_fault: bool) -> dict:
    """unsafe_picks, regret, foreseen and avoidable of one episode's decisions (see the module)."""
    unsafe = [d["chosen_nc"] < 1.0 and d["safe_on_offer"] for d in decisions]
    foreseen = 0
    if at_fault:
        for d in reversed(decisions):
            if d["chosen_nc"] >= 1.0:
                break
            foreseen += 1
    first = decisions[len(decisions) - foreseen] if foreseen else None
    return {"unsafe_picks": float(np.mean(unsafe)) if decisions else float("nan"),
            "regret": float(np.mean([d["best_epdms"] - d["chosen_epdms"] for d in decisions])) if decisions
            else float("nan"),
            "foreseen": foreseen, "avoidable": bool(first is not None and first["safe_on_offer"])}


def _cell(value: float, spec: str, unit: str = "") -> str:
    """``value`` formatted to ``spec`` (+ ``unit``), or n/a right-aligned to the same width where it is NaN."""
    width = int(spec.split(".")[0]) + len(unit)
    return f"{'n/a':>{width}s}" if math.isnan(value) else f"{value:{spec}}{unit}"


def summarise(rows: list[dict]) -> list[dict]:
    """Per scenario (and 'all' over every row): episodes, at-fault rate, unsafe picks over all decisions, mean
    regret, the share of at-fault collisions that were avoidable, the median decisions foreseen, and the agent's
    mean own score of the chosen plan at its unsafe picks (NaN for an agent without scores)."""
    out = []
    for scenario in [*sorted({r["scenario"] for r in rows}), "all"]:
        rs = [r for r in rows if scenario in ("all", r["scenario"])]
        decs = [d for r in rs for d in r["trace"]]
        crashes = [r for r in rs if r["collision_at_fault"]]
        unsafe = [d for d in decs if d["chosen_nc"] < 1.0 and d["safe_on_offer"]]
        own = [d["own_chosen"] for d in unsafe if "own_chosen" in d]
        out.append({"scenario": scenario, "episodes": len(rs), "decisions": len(decs),
                    "at_fault": float(np.mean([bool(r["collision_at_fault"]) for r in rs])),
                    "EPDMS": float(np.mean([r["EPDMS"] for r in rs])),
                    "unsafe_picks": len(unsafe) / max(len(decs), 1),
                    "regret": float(np.mean([d["best_epdms"] - d["chosen_epdms"] for d in decs])),
                    "avoidable": float(np.mean([r["avoidable"] for r in crashes])) if crashes else float("nan"),
                    "foreseen_median": float(np.median([r["foreseen"] for r in crashes])) if crashes else float("nan"),
                    "own_score_at_unsafe_picks": float(np.mean(own)) if own else float("nan")})
    return out


def plot(rows: list[dict], path: Path, title: str, most: int = 8) -> Path:
    """Timelines of up to ``most`` at-fault episodes: best and chosen true EPDMS, the agent's own score of its pick,
    and the decisions whose chosen plan had NC < 1 shaded."""
    from benchmarks.compare import _pyplot

    plt = _pyplot()
    crashes = [r for r in rows if r["collision_at_fault"]][:most] or rows[:1]
    cols = min(4, len(crashes))
    fig, axes = plt.subplots((len(crashes) + cols - 1) // cols, cols, figsize=(3.6 * cols, 2.6 * ((len(crashes)
                             + cols - 1) // cols)), squeeze=False)
    for ax, r in zip(axes.flat, crashes):
        t = [d["t"] for d in r["trace"]]
        ax.plot(t, [d["best_epdms"] for d in r["trace"]], color="0.5", lw=1.2, label="best candidate (true)")
        ax.plot(t, [d["chosen_epdms"] for d in r["trace"]], color="C3", lw=1.4, label="chosen (true)")
        if "own_chosen" in r["trace"][0]:
            ax.plot(t, [d["own_chosen"] for d in r["trace"]], color="C0", ls="--", lw=1.2,
                    label="chosen (agent's own score)")
        for d in r["trace"]:
            if d["chosen_nc"] < 1.0:
                ax.axvspan(d["t"] - 0.25, d["t"] + 0.25, color="C3", alpha=0.12, lw=0)
        ax.set_ylim(-0.05, 1.05)
        ax.set_title(f"{r['scenario']} {r['seed']}" + (" (at fault)" if r["collision_at_fault"] else ""), fontsize=9)
        ax.set_xlabel("time [s]", fontsize=8)
    for ax in list(axes.flat)[len(crashes):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=6, loc="lower left")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> dict:
    args = dataclass_cli(Args, argv, description=__doc__)
    scenarios = parse_scenarios(args.scenarios)
    if args.num_seeds < 1:
        raise SystemExit("--num-seeds must be >= 1")
    overrides = parse_config(args.config)
    try:
        spec = agent_spec(args.agent)
        agent = make_agent(spec, **spec.select({"checkpoints": str(Path(args.checkpoints).resolve())}))
        if agent.action_mode != "candidate":
            raise SystemExit(f"agent {args.agent!r} drives its own plans (action_mode={agent.action_mode!r}): the "
                             "audit scores candidates only")
        envs = {s: make_env(s, agent, overrides) for s in scenarios}
    except (AgentError, FileNotFoundError, ValueError, RuntimeError, TypeError) as e:
        raise SystemExit(f"agent {args.agent}: {e}") from e
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(s, seed) for s in scenarios for seed in range(args.seed_start, args.seed_start + args.num_seeds)]
    rows, t0 = [], time.perf_counter()
    for scenario, seed in tqdm(jobs, desc="episodes", unit="ep"):
        rows.append({"scenario": scenario, "seed": seed, **audit_episode(envs[scenario], agent, seed)})
    summary = summarise(rows)
    print(f"\n{args.agent} ({args.checkpoints}), {len(rows)} episodes, {time.perf_counter() - t0:.0f} s; per-step "
          f"scores of every candidate (privileged), never shown to the agent")
    print(f"{'scenario':9s} {'eps':>4s} {'EPDMS':>6s} {'at fault':>8s} {'unsafe picks':>12s} {'regret':>7s} "
          f"{'avoidable':>9s} {'foreseen':>8s} {'own score at unsafe':>19s}")
    for s in summary:
        print(f"{s['scenario']:9s} {s['episodes']:>4d} {s['EPDMS']:6.3f} {100 * s['at_fault']:7.0f}% "
              f"{100 * s['unsafe_picks']:11.1f}% {s['regret']:7.3f} {_cell(100 * s['avoidable'], '8.0f', '%')} "
              f"{_cell(s['foreseen_median'], '8.1f')} {_cell(s['own_score_at_unsafe_picks'], '19.3f')}")
    print("(n/a: no at-fault collision, or no unsafe pick, to measure it on)")
    write_json(out / "audit.json", {**provenance(config={"args": vars(args), "env": overrides}), "summary": summary,
                                    "episodes": rows})
    png = plot(rows, out / "audit.png", f"{args.agent} ({args.checkpoints})")
    print(f"wrote {out / 'audit.json'} and {png}")
    return {"summary": summary, "episodes": rows}


if __name__ == "__main__":
    run_cli(main)
