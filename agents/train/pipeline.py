"""Regenerate everything from scratch with the project's own commands: data, encoder, world model, scorers,
evaluations. Every stage is one of the documented commands (printed before it runs, so any stage can be rerun by
hand), every stage resumes, and a stage that finished with the same command line is skipped (``--force`` reruns
it, and then every later stage that builds on it; ``<root>/pipeline/<stage>.json`` records what finished:
agents.train.marks).

    python -m agents.train.pipeline --preset default --workers 2      # the shipped checkpoints/default (hours on 2 cores)
    python -m agents.train.pipeline --preset debug                    # the whole pipeline in minutes (tests use it)
    python -m agents.train.pipeline --preset default --stages eval    # only the evaluations
    # all seven registered scenarios (not shipped; its own data, checkpoint and runs folders)
    python -m agents.train.pipeline --preset default --scenarios all --data data/all --root ckpt/all --runs runs/all

Stages, in order (``--stages`` takes a comma-separated subset or a group: data, encoder, world_model, scorer, eval):

    collect          python -m agents.data.collect             -> <data>/manifest.json
    encoder          python -m agents.train.encoder       -> <root>/encoder/encoder.safetensors (+ features/)
    normal           python -m agents.train.world_model normal
    calibrate        python -m agents.train.world_model calibrate
    editwm           python -m agents.train.world_model editwm   -> <root>/world_model/editwm.safetensors
    scorer_nofuture  python -m agents.train.scorer nofuture      -> <root>/scorer/nofuture.safetensors
    scorer_normal    python -m agents.train.scorer normal
    scorer_editwm    python -m agents.train.scorer editwm
    wm_eval          python -m agents.train.wm_eval                     -> <runs>/wm_eval/wm_eval.json
    open_loop        python -m benchmarks.open_loop               -> <runs>/open_loop/
    closed_loop      python -m benchmarks.closed_loop             -> <runs>/closed_loop/
    compare          python -m benchmarks.compare                 -> <runs>/closed_loop/compare/

On-policy (DAgger) rounds, ``--dagger-rounds R`` (the preset's ``dagger_rounds``: 3 for default and paper, 0 for
debug), run after the scorer stages and before the evaluations (the base data then trains only the scorers round
1's driver loads: NoFuture's, by default); round r = 1 .. R:

    round<r>_driver           python -m agents.train.snapshot --agent nofuture
                                                              -> <root>/rounds/round<r>_driver/ (what collects it)
    round<r>_collect          python -m agents.data.collect --driver nofuture --round r --expert-mix 0.5^r
                                  (the last round: --dagger-final-mix where set; 0 lets the planner drive alone)
                                                              -> <data>_round<r>/manifest.json
    round<r>_features         python -m agents.train.encoder --data <data>,<data>_round1..r --cache-only
    round<r>_scorer_nofuture  the driver's scorer again (--fresh), on the aggregate: what round r + 1 drives with
    round<r>_normal, _calibrate, _editwm    (with --dagger-world-model) the world model again, on the aggregate
    round<r>_scorer_normal, _editwm         the other scorers again (--fresh), on the aggregate

The current planner drives (the expert takes each decision with probability 0.5^r), every visited scene is
labelled under the closed-loop rule, and the next stages retrain on the base data plus rounds 1 .. r (val stays
the base's expert episodes). Round r's driver is the planner of round r - 1, so a round before the last retrains
only what the next driver needs (NoFuture: its scorer; Normal-only / EditWM: the NoFuture scorer they adapt from,
their own, and with --dagger-world-model the world model); the last round retrains every stage.

A run resumes on another machine from its checkpoint root alone (final weights, round drivers, stage marks): the
collections are collected again (a stage whose mark recorded other bytes of them reruns, ``--accept-recollected``
keeps it), and a stage that reads features it lacks caches them first (docs/DESIGN.md, "Resuming on another
machine").

The settings that made the shipped ``checkpoints/default`` are this module's defaults for ``--preset default``
(``SETTINGS``); seeds are the commands' defaults (0); ``--train-seed N`` seeds every training stage with N instead
(a training-seed replicate: its own ``--data``, ``--root`` and ``--runs``).
"""

from __future__ import annotations

import importlib
import json
import math
import shlex
import time
from dataclasses import dataclass
from pathlib import Path

from agents.cli import dataclass_cli, merge_nested, parse_config, parse_list, parse_scenarios, run_cli
from agents.train import marks as stage_marks
from agents.train.recipe import (CLOSED_LOOP_AGENTS, COMPARE_AGENTS, COMPARE_PAIRS, EVAL_INPUTS, GROUPS, ORDER,
                                 RECIPE_SCENARIOS, SETTINGS)
from agents.train.rounds import cache_argv, dagger_rounds, driver_needs, round_commands, round_stages
from editwm_env.io import write_json

__all__ = ["Args", "SETTINGS", "stage_commands", "main", "GROUPS"]


@dataclass
class Args:
    """Run the whole EditWM pipeline (or some stages of it) with the project's own commands."""

    preset: str = "debug"
    """debug | default | paper: model sizes (agents.editwm.presets) and the budgets of SETTINGS."""
    data: str = ""
    """Collection directory (default: data/<preset>)."""
    root: str = ""
    """Checkpoint root (default: checkpoints/<preset>): encoder/, world_model/, scorer/."""
    runs: str = ""
    """Evaluation output directory (default: runs/<preset>)."""
    stages: str = "all"
    """Comma-separated stages or groups (data, encoder, world_model, scorer, eval), or 'all'."""
    force: bool = False
    """Rerun finished stages (each still resumes from its own last checkpoint)."""
    workers: int = 1
    """Worker processes for collection and closed-loop evaluation."""
    threads: int = 0
    """torch threads for the training stages (0: torch's default)."""
    closed_loop_seeds: int = 0
    """Closed-loop episodes per scenario and agent (0: the preset's setting)."""
    scenarios: str = RECIPE_SCENARIOS
    """Comma-separated registered scenarios to collect and evaluate (the shipped recipe's three by default), or
    'all': every registered scenario (the event scenarios and the junctions too)."""
    collect_config: str = "{}"
    """JSON environment overrides for the collection (e.g. a shorter scene for smoke runs)."""
    closed_loop_config: str = "{}"
    """JSON environment overrides for the closed-loop evaluation."""
    closed_loop_agents: str = CLOSED_LOOP_AGENTS
    """Comma-separated agents of the closed-loop evaluation (a training-seed replicate needs only the learned
    three, nofuture,normal_only,editwm: the others do not depend on the training seed); the comparison takes the
    agents and pairs of the recipe's that are among them."""
    dry_run: bool = False
    """Print the commands without running them."""
    accept_recollected: bool = False
    """Keep the results of stages whose collections were collected again to other bytes (on another machine, whose
    floating point may differ in the last bit) and record the new digests, instead of rerunning them: a deliberate
    choice, printed per stage, for resuming a long run on a different CPU."""
    dagger_rounds: int = -1
    """On-policy (DAgger) rounds after the scorer stages (-1: the preset's, 3 in the shipped default recipe; 0:
    none)."""
    dagger_driver: str = "nofuture"
    """The agent that drives in the rounds (an agents.registry name; a learned one uses --root's checkpoints). The
    shipped recipe's NoFuture is the cheapest to retrain between rounds (no world model in its loop)."""
    dagger_episodes: int = 0
    """Fit episodes per scenario and round (0: a quarter of the preset's, at least 1)."""
    dagger_mix: float = 0.5
    """DAgger's beta: round r hands each decision to the expert with probability dagger_mix ** r."""
    dagger_final_mix: float = -1.0
    """The last round's expert mix instead of dagger_mix ** R (-1: that schedule, as in the shipped recipe; 0: the
    planner alone drives the last round, into the states its own mistakes lead to: README, "A first such run")."""
    dagger_world_model: bool = False
    """Also retrain the world model (Normal, calibration, EditWM) on each round's aggregate, not only the scorers."""
    dagger_keep_unfinished: bool = False
    """Round collections keep the decisions without a complete 4 s future (agents.data.collect --keep-unfinished):
    the ones before a collision, where the driver's mistakes are, become scorer labels. Off in the shipped recipe,
    which drops them (README, "The seed-1 replicate")."""
    train_seed: int = 0
    """Seeds every training stage (``--seed`` of the encoder, world-model and scorer commands; 0: their default, the
    shipped recipe). A training-seed replicate for ``benchmarks.seed_compare``: give it its own --data, --root and
    --runs (the rounds' collections depend on the planners, so they are the replicate's own too)."""
    counterfactuals: int = 0
    """Counterfactual futures per scene (agents.data.collect --counterfactuals): collected with the data (and the
    rounds), trained on by the world-model stages and reported by wm_eval. 0: none, as in the shipped recipe."""
    fact_weight: float = 0.0
    """The encoder's auxiliary fact objective (agents.train.encoder --fact-weight): the base collection stores every
    frame's traffic facts (agents.data.collect --facts) and the encoder learns to read them from its slots. 0: off,
    as in the shipped recipe (README, "What the tokens know about traffic": 0.1 with a 40 deg front camera,
    ``--collect-config '{"camera": {"front_fov_deg": 40}}'``). Another encoder is another recipe: its own --data,
    --root and --runs."""
    encoder_from: str = ""
    """A trained checkpoint root (e.g. checkpoints/default) whose frozen encoder this run shares instead of
    training its own: copied by agents.train.snapshot --encoder-only (stage encoder_copy), then the encoder stage
    only caches its features. For a training-seed replicate that varies the world model, the scorers and the rounds
    they drive over one frozen encoder, as over a pretrained backbone."""
    alpha_rule: str = "mse"
    """How the editwm stage picks alpha on validation (agents.train.world_model --alpha-rule): mse (the shipped
    recipe) or share (the most improved scenes within the MSE target). Another rule is another recipe: give it its
    own --root and --runs (a finished stage is skipped by its own command line only, so the scorers of a root
    whose world model was redone would stand on the old one)."""


def _paths(args: Args) -> tuple[Path, Path, Path]:
    return (Path(args.data or f"data/{args.preset}"), Path(args.root or f"checkpoints/{args.preset}"),
            Path(args.runs or f"runs/{args.preset}"))


def _closed_loop_config(args: Args) -> str:
    """The closed-loop env overrides: the preset's camera size (the encoder's input) and episode length, then
    ``--closed-loop-config``."""
    from agents.editwm.presets import get_preset

    p = get_preset(args.preset)
    cfg = {"camera": {"height": p.image_height, "width": p.image_width}, "scene": {"duration": p.episode_duration}}
    cfg = merge_nested(cfg, parse_config(args.closed_loop_config, "--closed-loop-config"))
    return json.dumps(cfg, sort_keys=True)


def _closed_loop_agents(args: Args) -> list[str]:
    """``--closed-loop-agents`` as a list; an unknown agent is a SystemExit before any stage runs."""
    from agents.registry import AgentError, agent_spec

    agents = parse_list(args.closed_loop_agents, "--closed-loop-agents")
    for name in agents:
        try:
            agent_spec(name)
        except AgentError as e:
            raise SystemExit(f"--closed-loop-agents: {e}") from e
    return agents


def _scenarios(args: Args) -> str:
    """``--scenarios`` as the stages get it: 'all' becomes every registered scenario, comma-separated; an unknown
    name is a SystemExit before any stage runs."""
    return ",".join(parse_scenarios(args.scenarios))


def stage_commands(args: Args) -> dict[str, tuple[str, list[str], Path]]:
    """stage -> (module, argv, output whose existence marks the stage done)."""
    if args.preset not in SETTINGS:
        raise SystemExit(f"unknown preset {args.preset!r}; available: {', '.join(SETTINGS)}")
    s = SETTINGS[args.preset]
    data, root, runs = _paths(args)
    feats, wm, sc = root / "encoder" / "features", root / "world_model", root / "scorer"
    common = ["--data", str(data), "--features", str(feats), "--preset", args.preset]
    if args.train_seed < 0:
        raise SystemExit(f"--train-seed must be >= 0, got {args.train_seed}")
    # the training commands' options: threads and (a replicate) the seed
    threads = (["--threads", str(args.threads)] if args.threads else []) + \
        (["--seed", str(args.train_seed)] if args.train_seed else [])
    seeds = args.closed_loop_seeds or s["closed_loop_seeds"]
    closed_cfg = _closed_loop_config(args)
    scenarios = _scenarios(args)
    agents = _closed_loop_agents(args)
    pairs = [p for p in COMPARE_PAIRS if set(p.split("-")) <= set(agents)]
    if not (math.isfinite(args.fact_weight) and args.fact_weight >= 0):
        raise SystemExit(f"--fact-weight must be a finite number >= 0 (0: off), got {args.fact_weight}")
    facts = ["--fact-weight", str(args.fact_weight)] if args.fact_weight else []
    enc = ["--data", str(data), "--preset", args.preset, "--out", str(root / "encoder"),
           "--steps", str(s["encoder_steps"]), *threads, *facts]
    if args.counterfactuals < 0:
        raise SystemExit(f"--counterfactuals must be >= 0, got {args.counterfactuals}")
    cf = ["--counterfactuals", str(args.counterfactuals)] if args.counterfactuals else []
    from agents.train.world_model import check_alpha_rule

    check_alpha_rule(args.alpha_rule)
    rule = ["--alpha-rule", args.alpha_rule] if args.alpha_rule != "mse" else []  # the shipped command lines as they were
    cmds = {
        "collect": ("agents.data.collect", ["--preset", args.preset, "--out", str(data), "--workers", str(args.workers),
                                            "--scenarios", scenarios, "--config", args.collect_config, *cf]
                    + (["--facts"] if facts else []),
                    data / "manifest.json"),
        "encoder": ("agents.train.encoder", enc, root / "encoder" / "metrics.json"),
        "normal": ("agents.train.world_model", ["normal", *common, "--out", str(wm),
                                                "--epochs", str(s["normal_epochs"]), *threads, *cf],
                   wm / "normal.safetensors"),
        "calibrate": ("agents.train.world_model", ["calibrate", *common, "--out", str(wm), *threads, *cf],
                      wm / "calibrated.safetensors"),
        "editwm": ("agents.train.world_model", ["editwm", *common, "--out", str(wm),
                                                "--epochs", str(s["editwm_epochs"]), *threads, *cf, *rule],
                   wm / "editwm.safetensors"),
        "wm_eval": ("agents.train.wm_eval", ["--data", str(data), "--features", str(feats), "--checkpoint", str(wm),
                                       "--out", str(runs / "wm_eval"), *cf], runs / "wm_eval" / "wm_eval.json"),
        "open_loop": ("benchmarks.open_loop", ["--data", str(data), "--features", str(feats),
                                               "--checkpoints", str(root), "--out", str(runs / "open_loop")]
                      + (["--max-scenes", str(s["eval_max_scenes"])] if s["eval_max_scenes"] else []),
                      runs / "open_loop" / "open_loop.json"),
        "closed_loop": ("benchmarks.closed_loop", ["--agents", ",".join(agents), "--scenarios", scenarios,
                                                   "--num-seeds", str(seeds),
                                                   "--checkpoints", str(root), "--workers", str(args.workers),
                                                   "--config", closed_cfg, "--out", str(runs / "closed_loop")],
                        runs / "closed_loop" / "summary.json"),
        "compare": ("benchmarks.compare", [str(runs / "closed_loop"), "--agents",
                                           ",".join([a for a in COMPARE_AGENTS if a in agents]
                                                    + [a for a in agents if a not in COMPARE_AGENTS]),
                                           *(["--pairs", ",".join(pairs)] if pairs else []),
                                           "--out", str(runs / "closed_loop" / "compare")],
                    runs / "closed_loop" / "compare" / "compare.json"),
    }
    for variant in ("nofuture", "normal", "editwm"):
        kind = "nofuture" if variant == "nofuture" else "adapt"
        argv = [variant, *common, "--out", str(sc), "--world-model", str(wm / "editwm.safetensors"),
                "--epochs", str(s[f"{kind}_epochs"]), *threads]
        if s[f"{kind}_max_scenes"]:
            argv += ["--max-scenes", str(s[f"{kind}_max_scenes"])]
        if kind == "adapt" and s.get("adapt_max_val_scenes"):
            argv += ["--max-val-scenes", str(s["adapt_max_val_scenes"])]
        if s.get("scorer_select"):  # a --select other than the command's default (loss)
            argv += ["--select", s["scorer_select"]]
        if kind == "adapt" and s.get("adapt_weights"):  # the shipped recipe adapts only the future branch
            argv += ["--adapt", s["adapt_weights"]]
        cmds[f"scorer_{variant}"] = ("agents.train.scorer", argv, sc / f"{variant}.safetensors")
    if args.encoder_from:  # a shared encoder: copied, then only its features cached
        from agents.editwm.planner import encoder_path

        if not encoder_path(args.encoder_from).is_file():  # an error now, not after the collection
            raise SystemExit(f"--encoder-from {args.encoder_from}: {encoder_path(args.encoder_from)} not found "
                             "(a checkpoint root with a trained encoder, e.g. checkpoints/default)")
        cmds["encoder_copy"] = ("agents.train.snapshot", ["--checkpoints", args.encoder_from, "--encoder-only",
                                                          "--out", str(root)], root / "encoder" / "encoder.safetensors")
        cmds["encoder"] = ("agents.train.encoder", enc + ["--cache-only"], root / "encoder" / "metrics.json")
    elif s["encoder_stop_after"]:  # a time-boxed encoder: train to stop_after, then cache features
        cmds["encoder"] = ("agents.train.encoder", enc + ["--stop-after", str(s["encoder_stop_after"])],
                           root / "encoder" / "metrics.json")
    cmds.update(round_commands(args, cmds, data, root, scenarios))
    return {k: cmds[k] for k in order(args)}


def order(args: Args) -> list[str]:
    """Every stage of this run's recipe, in order: :data:`ORDER` with the rounds before the evaluations. With
    rounds, the base data trains only the scorers round 1's driver loads (the last round trains all three)."""
    evals = GROUPS["eval"]
    base = [s for g in _groups(args).values() for s in g if s not in evals]
    if dagger_rounds(args):
        base = [s for s in base if s not in GROUPS["scorer"] or s in driver_needs(args)]
    return base + round_stages(args) + evals


def _groups(args: Args | None) -> dict[str, list[str]]:
    """:data:`GROUPS` of this run: with ``--encoder-from`` the encoder group copies the encoder first."""
    if args is None or not args.encoder_from:
        return dict(GROUPS)
    return {**GROUPS, "encoder": ["encoder_copy", "encoder"]}


def selected(stages: str, args: Args | None = None) -> list[str]:
    every = order(args) if args is not None else list(ORDER)
    groups = {**_groups(args), "dagger": round_stages(args) if args is not None else []}
    if stages == "all":
        return every
    out = []
    for name in parse_list(stages, "--stages"):
        if name in groups:
            out += groups[name]
        elif name in every:
            out.append(name)
        elif name in ORDER and args is not None:  # a base scorer that the rounds train instead
            last = f"round{dagger_rounds(args)}_{name}"
            raise SystemExit(f"stage {name!r} is not part of this recipe: with on-policy rounds the base data trains "
                             f"only the scorers the rounds' driver ({args.dagger_driver}) loads; the last round's "
                             f"{last!r} trains it (or pass --dagger-rounds 0)")
        else:
            raise SystemExit(f"unknown stage {name!r}; stages: {', '.join(every)}; groups: {', '.join(groups)}")
    return [s for s in every if s in out]


def upstream_stages(stage: str, every: list[str], cmds: dict) -> list[str]:
    """The earlier stages of the recipe ``every`` whose results ``stage`` builds on (its mark records their
    outputs: agents.train.marks.upstream): every earlier training and snapshot stage, and for an evaluation also
    the evaluations it reads (:data:`EVAL_INPUTS`). Collections are not among them: a stage records the digests of
    the ones it reads itself (``inputs``), which ``--accept-recollected`` may keep."""
    earlier = every[:every.index(stage)]
    return [t for t in earlier if (cmds[t][0] != "agents.data.collect" and t not in GROUPS["eval"])
            or t in EVAL_INPUTS.get(stage, ())]


def stage_record(stage: str, cmds: dict, every: list[str], marks: Path) -> dict:
    """What a stage's mark must match for it to count as done (agents.train.marks.status): its module, command
    line, the digests of the collections it reads and the recorded outputs of the stages it builds on."""
    module, argv, _ = cmds[stage]
    return {"module": module, "argv": argv, "inputs": stage_marks.inputs(module, argv),
            "upstream": stage_marks.upstream(upstream_stages(stage, every, cmds), marks)}


def finished_record(record: dict, output: Path) -> dict:
    """The mark of a stage that has just written ``output``: its collections' digests as it read them, and its
    output's, which the later stages record as their upstream."""
    return {**record, "inputs": stage_marks.inputs(record["module"], record["argv"]),
            "output_digest": stage_marks.output_digest(record["module"], output)}


def _run(module: str, argv: list[str]) -> None:
    print(f"\n$ python -m {module} {shlex.join(argv)}", flush=True)
    importlib.import_module(module).main(argv)


def main(argv=None) -> dict[str, float]:
    args = dataclass_cli(Args, argv, description=__doc__)
    cmds = stage_commands(args)
    timings: dict[str, float] = {}
    marks = _paths(args)[1] / "pipeline"
    every = order(args)
    for stage in selected(args.stages, args):
        module, stage_argv, output = cmds[stage]
        mark = marks / f"{stage}.json"
        record = stage_record(stage, cmds, every, marks)
        status = "todo" if args.force else stage_marks.status(record, mark, output)
        why = ", ".join(stage_marks.stale_upstream(record, stage_marks.finished(mark))) if status == "stale" else ""
        if status == "changed" and args.accept_recollected and not args.dry_run:
            print(f"[{stage}] its collections were collected again to other bytes; kept (--accept-recollected), "
                  f"the new digests recorded")
            write_json(mark, {**record, "output_digest": stage_marks.finished(mark).get("output_digest")}, indent=1)
            continue
        if status == "done":
            print(f"[{stage}] done ({output}; --force reruns it)")
            continue
        if args.dry_run:
            print(f"[{stage}] python -m {module} {shlex.join(stage_argv)}")
            if why:
                print(f"  ({why} ran again since it ran: it would rerun)")
            continue
        later = stage_marks.superseded(stage, cmds, every, marks, timings)
        if later:
            raise SystemExit(f"[{stage}] {output} is missing, and the file it copies has since been overwritten by "
                             f"stage {later}: restore {output.parent.parent} (it is part of the checkpoints), or "
                             f"rerun the stages from the one that wrote it with --force")
        t0 = time.perf_counter()
        if stage_marks.features_missing(stage_argv):  # a fresh machine: the features of regenerated collections first
            _run("agents.train.encoder", cache_argv(cmds, stage_argv[stage_argv.index("--data") + 1]))
        _run(module, stage_marks.rerun_argv(stage, module, stage_argv, status, why))
        if stage == "encoder" and not output.exists():  # a time-boxed encoder stops before caching its features
            _run(module, stage_argv + ["--cache-only"])
        if not output.exists():
            raise SystemExit(f"[{stage}] finished without writing {output}")
        timings[stage] = time.perf_counter() - t0
        # the stage counts as done only once it returned and wrote its output
        write_json(mark, finished_record(record, output), indent=1)
        print(f"[{stage}] {timings[stage]:.0f} s")
    if timings:
        print("\nstage times: " + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items()))
    return timings


if __name__ == "__main__":
    run_cli(main)
