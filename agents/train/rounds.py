"""The on-policy (DAgger) rounds of ``agents.train.pipeline``: per round a snapshot of the driving planner, the
collection it drives (the expert taking each decision with the round's mix), the features of the aggregate, and the
training stages again on it (docs/DESIGN.md, section 6; the pipeline's docstring lists the stages)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from agents.train.recipe import GROUPS, SETTINGS

if TYPE_CHECKING:
    from agents.train.pipeline import Args

__all__ = ["DRIVER_STAGES", "round_commands", "dagger_rounds", "round_mix", "round_stages", "driver_needs",
           "cache_argv"]


def round_commands(args: Args, cmds: dict, data: Path, root: Path, scenarios: str) -> dict:
    """The on-policy rounds' stages: a collection driven by the current planner, the features of the aggregate,
    and the training stages again on it (from scratch: ``--fresh``), each a documented command."""
    from agents.editwm.presets import get_preset

    if args.dagger_episodes < 0:
        raise SystemExit(f"--dagger-episodes must be >= 0, got {args.dagger_episodes}")
    if dagger_rounds(args):
        from agents.registry import AgentError, agent_spec

        try:  # an unknown driver is an error now, not hours later when round 1's collection starts
            agent_spec(args.dagger_driver)
        except AgentError as e:
            raise SystemExit(f"--dagger-driver: {e}") from e
        if args.dagger_driver == "expert":
            raise SystemExit("--dagger-driver expert would collect the expert's own states again: on-policy rounds "
                             "need another driver (nofuture, normal_only, editwm, ...)")
    if not 0.0 <= args.dagger_mix <= 1.0:
        raise SystemExit(f"--dagger-mix must be a probability in [0, 1], got {args.dagger_mix}")
    if not (0.0 <= args.dagger_final_mix <= 1.0 or args.dagger_final_mix == -1.0):
        raise SystemExit(f"--dagger-final-mix must be a probability in [0, 1] (or -1: --dagger-mix's schedule), "
                         f"got {args.dagger_final_mix}")
    episodes = args.dagger_episodes or max(1, get_preset(args.preset).episodes_per_scenario // 4)
    out = {}
    for r in range(1, dagger_rounds(args) + 1):
        rdata = Path(f"{data}_round{r}")
        aggregate = ",".join([str(data)] + [f"{data}_round{i}" for i in range(1, r + 1)])
        driver = root
        if snapshots_driver(args):  # the round's driver copied first: training in place overwrites it later
            from agents.train.snapshot import planner_files

            driver = root / "rounds" / f"round{r}_driver"
            out[f"round{r}_driver"] = ("agents.train.snapshot", ["--checkpoints", str(root), "--agent",
                                                                 args.dagger_driver, "--out", str(driver)],
                                       driver / planner_files(args.dagger_driver)[1])
        out[f"round{r}_collect"] = (
            "agents.data.collect", ["--preset", args.preset, "--out", str(rdata), "--workers", str(args.workers),
                                    "--scenarios", scenarios, "--config", args.collect_config,
                                    "--driver", args.dagger_driver, "--checkpoints", str(driver), "--round", str(r),
                                    "--expert-mix", repr(round_mix(args, r)), "--fit-episodes", str(episodes)]
            + (["--counterfactuals", str(args.counterfactuals)] if args.counterfactuals else [])
            + (["--keep-unfinished"] if args.dagger_keep_unfinished else []),
            rdata / "manifest.json")
        out[f"round{r}_features"] = ("agents.train.encoder", cache_argv(cmds, aggregate), cmds["encoder"][2])
        for stage in retrained(args, r):
            module, argv, output = cmds[stage]
            fresh = [] if stage == "calibrate" else ["--fresh"]
            out[f"round{r}_{stage}"] = (module, with_data(argv, aggregate) + fresh, output)
    return out


def cache_argv(cmds: dict, data: str) -> list[str]:
    """The encoder stage's command line caching the features of ``data`` with the trained encoder (no training)."""
    enc = without(with_data(cmds["encoder"][1], data), "--stop-after")
    return [a for a in enc if a != "--cache-only"] + ["--cache-only"]


def without(argv: list[str], flag: str) -> list[str]:
    """``argv`` without ``flag`` and its value."""
    if flag not in argv:
        return list(argv)
    i = argv.index(flag)
    return argv[:i] + argv[i + 2:]


def with_data(argv: list[str], data: str) -> list[str]:
    """``argv`` with its ``--data`` value replaced."""
    out = list(argv)
    out[out.index("--data") + 1] = data
    return out


# the training stages (or groups) a learned driver needs before the next round (what it loads); any other driver, none
DRIVER_STAGES = {"nofuture": ("scorer_nofuture",), "normal_only": ("world_model", "scorer_nofuture", "scorer_normal"),
                 "editwm": ("world_model", "scorer_nofuture", "scorer_editwm")}


def snapshots_driver(args: Args) -> bool:
    """True where the rounds' driver is a learned planner the pipeline trains (:data:`DRIVER_STAGES`): each round
    then collects with a snapshot of it (stage round<r>_driver, ``<root>/rounds/round<r>_driver``)."""
    return args.dagger_driver in DRIVER_STAGES


def driver_needs(args: Args) -> set[str]:
    """The stages the rounds' driver loads, groups expanded (:data:`DRIVER_STAGES`)."""
    return {s for name in DRIVER_STAGES.get(args.dagger_driver, ()) for s in GROUPS.get(name, [name])}


def dagger_rounds(args: Args) -> int:
    """``--dagger-rounds`` resolved: -1 is the preset's setting; below -1 is a SystemExit."""
    if args.dagger_rounds < -1:
        raise SystemExit(f"--dagger-rounds must be >= 0 (or -1: the preset's), got {args.dagger_rounds}")
    if args.dagger_rounds == -1:
        return SETTINGS[args.preset].get("dagger_rounds", 0) if args.preset in SETTINGS else 0
    return args.dagger_rounds


def round_mix(args: Args, r: int) -> float:
    """Round ``r``'s expert mix: ``dagger_mix ** r``, the last round's ``--dagger-final-mix`` where one is set."""
    if r == dagger_rounds(args) and args.dagger_final_mix != -1.0:
        return args.dagger_final_mix
    return args.dagger_mix ** r


def retrained(args: Args, r: int) -> list[str]:
    """The training stages round ``r`` reruns on its aggregate: every one in the last round, before it only those
    the next round's driver loads (the world model only with ``--dagger-world-model``)."""
    wm = GROUPS["world_model"] if args.dagger_world_model else []
    every = [*wm, *GROUPS["scorer"]]
    if r == dagger_rounds(args):
        return every
    return [s for s in every if s in driver_needs(args)]


def round_stages(args: Args) -> list[str]:
    """The stages of the on-policy rounds, in order (none without ``--dagger-rounds``)."""
    first = ["driver"] if snapshots_driver(args) else []
    return [f"round{r}_{name}" for r in range(1, dagger_rounds(args) + 1)
            for name in [*first, "collect", "features", *retrained(args, r)]]
