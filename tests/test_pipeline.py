"""End to end: the whole pipeline on the debug preset -- collect, encoder, Normal, calibration, EditWM, the three
scorers, the world-model evaluation, open loop, closed loop and the paired comparison -- with the project's own
commands, then a rerun that skips every finished stage."""

from __future__ import annotations

import json

import pytest
import torch

from agents.data.manifest import data_digest
from agents.train import marks as stage_marks
from agents.train import pipeline


@pytest.fixture
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_debug_pipeline_end_to_end(tmp_path, one_thread, capsys):
    # two scenarios and 6 vehicles instead of the recipe's three and 20 (collection and closed loop): every stage
    # still runs on real data of more than one scenario, chained as in the recipe, in half the time
    argv = ["--preset", "debug", "--data", str(tmp_path / "data"), "--root", str(tmp_path / "ckpt"),
            "--runs", str(tmp_path / "runs"), "--closed-loop-seeds", "1", "--scenarios", "highway,two_way",
            "--collect-config", json.dumps({"scene": {"vehicles": 6, "warmup": 1.5}}),
            "--closed-loop-config", json.dumps({"scene": {"duration": 2.0, "vehicles": 6, "warmup": 1.5}}),
            "--dagger-rounds", "1", "--dagger-episodes", "1"]
    timings = pipeline.main(argv)
    every = pipeline.order(pipeline.dataclass_cli(pipeline.Args, argv))
    assert list(timings) == every  # every stage ran, in order: the on-policy round before the evaluations
    # the base data trains only the round-1 driver's scorer (NoFuture); the last round trains all three
    assert every[every.index("scorer_nofuture"):every.index("wm_eval")] == [
        "scorer_nofuture", "round1_driver", "round1_collect", "round1_features", "round1_scorer_nofuture", "round1_scorer_normal",
        "round1_scorer_editwm"]
    round1 = json.loads((tmp_path / "data_round1" / "manifest.json").read_text())
    assert round1["args"]["driver"] == "nofuture" and {sh["seed"] for sh in round1["shards"]} == {1000}
    # round 1 collected with a copy of its driver (the base NoFuture), which its own training then replaced
    driver = tmp_path / "ckpt" / "rounds" / "round1_driver"
    assert round1["args"]["checkpoints"] == str(driver)
    assert (driver / "scorer" / "nofuture.safetensors").read_bytes() != \
        (tmp_path / "ckpt" / "scorer" / "nofuture.safetensors").read_bytes()
    assert (tmp_path / "ckpt" / "encoder" / "features" / "fit" / "highway-01000.safetensors").is_file()
    from agents.editwm import checkpoint

    for variant in ("nofuture", "normal", "editwm"):  # the shipped scorers are the round's, trained on the aggregate
        args = checkpoint.load_config(tmp_path / "ckpt" / "scorer" / f"{variant}.safetensors")["args"]
        assert args["data"] == f"{tmp_path / 'data'},{tmp_path / 'data_round1'}", (variant, args["data"])

    root, runs = tmp_path / "ckpt", tmp_path / "runs"
    for path in ("encoder/encoder.safetensors", "world_model/editwm.safetensors", "scorer/nofuture.safetensors",
                 "scorer/normal.safetensors", "scorer/editwm.safetensors"):
        assert (root / path).is_file(), path
    wm = json.loads((runs / "wm_eval" / "wm_eval.json").read_text())
    assert wm["stage"] == "editwm" and set(wm["splits"]) == {"val", "test"}
    open_loop = json.loads((runs / "open_loop" / "open_loop.json").read_text())
    assert open_loop["metric_version"] and open_loop["summary"]
    rows = json.loads((runs / "closed_loop" / "episodes.json").read_text())
    agents = {r["agent"] for r in rows}
    assert {"nofuture", "normal_only", "editwm", "constant_velocity", "oracle"} <= agents
    assert not any(r["failed"] for r in rows), [r["error"] for r in rows if r["failed"]]
    learned = [r for r in rows if r["agent"] in ("nofuture", "normal_only", "editwm")]
    assert all(r["decision_ms_mean"] > 0 for r in learned)
    assert (runs / "closed_loop" / "compare" / "compare.json").is_file()

    capsys.readouterr()
    assert pipeline.main(argv) == {}  # a rerun finds every stage done
    assert capsys.readouterr().out.count("] done (") == len(every)
    _resume_on_a_fresh_machine(tmp_path, argv)


def _resume_on_a_fresh_machine(tmp_path, argv):
    """Only the checkpoints and the pipeline's marks survive (a new machine): the collections are collected again
    to the same bytes (round 1 by its driver's snapshot), the features regenerated where a stage needs them, and
    no training stage reruns."""
    import shutil

    root = tmp_path / "ckpt"
    digests = {d: data_digest(tmp_path / d) for d in ("data", "data_round1")}
    weights = {p: p.read_bytes() for p in root.rglob("*.safetensors") if "features" not in p.parts}
    before = json.loads((tmp_path / "runs" / "open_loop" / "open_loop.json").read_text())["summary"]
    shutil.move(root / "rounds", tmp_path / "rounds")
    for d in ("data", "data_round1", "ckpt/encoder/features", "runs/open_loop"):
        shutil.rmtree(tmp_path / d)
    # without its snapshot, round 1's driver would be copied from the round's own retrained scorer: refused
    with pytest.raises(SystemExit, match="overwritten by stage round1_scorer_nofuture"):
        pipeline.main(argv)
    shutil.move(tmp_path / "rounds", root / "rounds")
    timings = pipeline.main(argv)
    assert set(timings) == {"round1_collect", "open_loop"}  # the base was collected again by the refused try
    assert {d: data_digest(tmp_path / d) for d in digests} == digests
    fit = root / "encoder" / "features" / "fit"  # the features of what open loop reads (the base), and only those
    assert (fit / "highway-00000.safetensors").is_file() and not (fit / "highway-01000.safetensors").exists()
    assert {p: p.read_bytes() for p in weights if p.name != "encoder.safetensors"} == \
        {p: b for p, b in weights.items() if p.name != "encoder.safetensors"}
    after = json.loads((tmp_path / "runs" / "open_loop" / "open_loop.json").read_text())["summary"]
    assert after == before


def test_unknown_stage_is_a_clear_error():
    with pytest.raises(SystemExit, match="unknown stage 'scorers'.*groups"):
        pipeline.main(["--stages", "scorers", "--dry-run"])


def test_dry_run_prints_every_command(tmp_path, capsys):
    pipeline.main(["--preset", "default", "--root", str(tmp_path), "--data", str(tmp_path / "d"), "--dry-run"])
    out = capsys.readouterr().out
    for module in ("agents.data.collect", "agents.train.encoder", "agents.train.world_model normal",
                   "agents.train.scorer editwm", "benchmarks.open_loop", "benchmarks.closed_loop"):
        assert f"python -m {module}" in out
    assert "--stop-after 900" in out  # the shipped default encoder's time box is part of the recipe
    assert "--seed" not in out  # the shipped recipe: every command's default seed


def test_a_training_seed_replicate_seeds_every_training_stage_and_nothing_else(tmp_path, capsys):
    pipeline.main(["--preset", "default", "--root", str(tmp_path), "--data", str(tmp_path / "d"), "--dry-run",
                   "--train-seed", "2"])
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[")]
    training = [line for line in lines if "agents.train.encoder" in line or "agents.train.world_model" in line
                or "agents.train.scorer" in line]
    assert len(training) >= 7 and all(line.count("--seed 2") == 1 for line in training)
    assert not any("--seed" in line for line in lines if line not in training)  # collections, evaluations
    with pytest.raises(SystemExit, match="--train-seed must be >= 0"):
        pipeline.main(["--dry-run", "--train-seed", "-1"])


def test_the_alpha_rule_reaches_every_editwm_stage_and_only_those(tmp_path, capsys):
    pipeline.main(["--preset", "default", "--root", str(tmp_path), "--data", str(tmp_path / "d"), "--dry-run",
                   "--alpha-rule", "share", "--dagger-world-model"])
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[")]
    editwm = [line for line in lines if "agents.train.world_model editwm" in line]
    assert len(editwm) >= 2 and all(line.count("--alpha-rule share") == 1 for line in editwm)  # base and rounds
    assert not any("--alpha-rule" in line for line in lines if line not in editwm)
    pipeline.main(["--preset", "default", "--root", str(tmp_path), "--data", str(tmp_path / "d"), "--dry-run"])
    assert "--alpha-rule" not in capsys.readouterr().out  # the shipped recipe's command lines as they were
    with pytest.raises(SystemExit, match="--alpha-rule must be one of"):
        pipeline.main(["--dry-run", "--alpha-rule", "median"])


def test_all_scenarios_reach_collection_and_closed_loop(tmp_path, capsys):
    from editwm_env.scenarios import scenario_names

    pipeline.main(["--preset", "default", "--root", str(tmp_path), "--data", str(tmp_path / "d"), "--dry-run",
                   "--scenarios", "all"])
    lines = [line for line in capsys.readouterr().out.splitlines() if "--scenarios" in line]
    # collection, the three on-policy rounds' collections and closed loop
    assert len(lines) == 5 and all(f"--scenarios {','.join(scenario_names())}" in line for line in lines)
    assert len(scenario_names()) == 7
    with pytest.raises(SystemExit, match="unknown scenario 'al' in --scenarios"):
        pipeline.main(["--dry-run", "--scenarios", "al"])


def _round_lines(capsys) -> list[str]:
    return [line for line in capsys.readouterr().out.splitlines() if line.startswith("[round")]


def test_dagger_rounds_retrain_on_the_aggregate(tmp_path, capsys):
    argv = ["--preset", "default", "--root", str(tmp_path / "c"), "--data", str(tmp_path / "d"), "--dry-run",
            "--dagger-world-model", "--stages", "dagger"]
    pipeline.main(argv)  # the default preset's three rounds, driven by NoFuture
    lines = _round_lines(capsys)
    every = ("normal", "calibrate", "editwm", "scorer_nofuture", "scorer_normal", "scorer_editwm")
    # before the last round only the next driver's scorer; the last round retrains every stage
    assert [line.split("]")[0][1:] for line in lines] == [
        "round1_driver", "round1_collect", "round1_features", "round1_scorer_nofuture", "round2_driver",
        "round2_collect", "round2_features", "round2_scorer_nofuture", "round3_driver", "round3_collect",
        "round3_features", *(f"round3_{s}" for s in every)]
    d, c = str(tmp_path / "d"), str(tmp_path / "c")
    # each round collects with a copy of its driver (the next round's training replaces the one in the root)
    assert f"snapshot --checkpoints {c} --agent nofuture --out {c}/rounds/round2_driver" in lines[4]
    assert "--driver nofuture" in lines[1] and f"--driver nofuture --checkpoints {c}/rounds/round2_driver" in lines[5]
    assert "--round 2 --expert-mix 0.25 --fit-episodes 25" in lines[5]  # beta = 0.5 ** r, a quarter of 100
    assert "--round 3 --expert-mix 0.125 --fit-episodes 25" in lines[9]
    assert not any("--keep-unfinished" in line for line in lines)  # the shipped recipe drops them
    assert f"--data {d},{d}_round1,{d}_round2" in lines[6] and lines[6].count("--cache-only") == 1
    assert "--stop-after" not in lines[6]  # the features of the trained encoder, no training
    assert all(line.endswith("--fresh") for line in lines if "scorer" in line or "_normal]" in line)
    # the shipped recipe: every scorer stage keeps its epoch by the command's default (--select loss), and stage 4
    # adapts only the future branch
    assert not any("--select" in line for line in lines)
    adapt = [line for line in lines if "scorer_normal]" in line or "scorer_editwm]" in line]
    assert len(adapt) == 2 and all("--adapt future" in line for line in adapt)
    assert not any("--adapt" in line for line in lines if "scorer_nofuture]" in line)
    pipeline.main([*argv, "--dagger-keep-unfinished"])
    kept = _round_lines(capsys)
    assert [line for line in kept if "_collect]" in line] == [f"{line} --keep-unfinished" for line in lines
                                                              if "_collect]" in line]
    with pytest.raises(SystemExit, match="--dagger-mix"):
        pipeline.main([*argv, "--dagger-mix", "2"])
    # a fourth round in which the planner alone drives: only the last round's mix changes
    pipeline.main([*argv, "--dagger-rounds", "4", "--dagger-final-mix", "0"])
    mixes = [line.split("--expert-mix ")[1].split()[0] for line in _round_lines(capsys) if "_collect]" in line]
    assert mixes == ["0.5", "0.25", "0.125", "0.0"]
    with pytest.raises(SystemExit, match="--dagger-final-mix must be a probability"):
        pipeline.main([*argv, "--dagger-final-mix", "-0.5"])
    with pytest.raises(SystemExit, match="--dagger-rounds must be >= 0"):
        pipeline.main([*argv, "--dagger-rounds", "-2"])
    with pytest.raises(SystemExit, match="--dagger-driver: unknown agent 'nofutre'"):
        pipeline.main([*argv, "--dagger-driver", "nofutre"])
    with pytest.raises(SystemExit, match="--dagger-driver expert"):
        pipeline.main([*argv, "--dagger-driver", "expert"])

    # an EditWM driver needs the world model and its own scorer (adapted from NoFuture's) before the next round
    pipeline.main([*argv, "--dagger-driver", "editwm", "--dagger-rounds", "3"])
    names = [line.split("]")[0][1:] for line in _round_lines(capsys)]
    for r in (1, 2):
        assert [n for n in names if n.startswith(f"round{r}_")] == [
            f"round{r}_{s}" for s in ("driver", "collect", "features", "normal", "calibrate", "editwm",
                                      "scorer_nofuture", "scorer_editwm")]
    assert [n for n in names if n.startswith("round3_")] == [f"round3_{s}" for s in ("driver", "collect", "features",
                                                                                     *every)]
    pipeline.main(["--preset", "debug", "--dry-run", "--stages", "dagger"])  # the debug preset has no rounds
    assert _round_lines(capsys) == []
    with pytest.raises(SystemExit, match="'round3_scorer_normal' trains it"):  # the rounds train it, not the base
        pipeline.main(["--preset", "default", "--dry-run", "--stages", "scorer_normal"])


def test_counterfactuals_reach_collection_world_model_and_its_evaluation(tmp_path, capsys):
    pipeline.main(["--preset", "default", "--root", str(tmp_path / "c"), "--data", str(tmp_path / "d"), "--dry-run",
                   "--counterfactuals", "4", "--dagger-rounds", "1", "--dagger-world-model"])
    lines = {line.split("]")[0][1:]: line for line in capsys.readouterr().out.splitlines() if line.startswith("[")}
    with_cf = {name for name, line in lines.items() if line.endswith("--counterfactuals 4")
               or "--counterfactuals 4 " in line}
    assert with_cf == {"collect", "normal", "calibrate", "editwm", "wm_eval", "round1_collect", "round1_normal",
                       "round1_calibrate", "round1_editwm"}, with_cf
    with pytest.raises(SystemExit, match="--counterfactuals must be >= 0"):
        pipeline.main(["--dry-run", "--counterfactuals", "-2"])


def test_the_fact_objective_reaches_the_base_collection_and_the_encoder_only(tmp_path, capsys):
    pipeline.main(["--preset", "default", "--root", str(tmp_path / "c"), "--data", str(tmp_path / "d"), "--dry-run",
                   "--fact-weight", "0.1", "--dagger-rounds", "1"])
    lines = {line.split("]")[0][1:]: line for line in capsys.readouterr().out.splitlines() if line.startswith("[")}
    assert {name for name, line in lines.items() if line.endswith(" --facts")} == {"collect"}  # the encoder's data
    # training and the rounds' caching (--cache-only: the flag only keeps the command line the encoder's own)
    assert {name for name, line in lines.items() if "--fact-weight 0.1" in line} == {"encoder", "round1_features"}
    pipeline.main(["--preset", "default", "--root", str(tmp_path / "c"), "--data", str(tmp_path / "d"), "--dry-run"])
    assert "--fact" not in capsys.readouterr().out  # the shipped recipe's command lines as they were
    with pytest.raises(SystemExit, match="--fact-weight must be a finite number >= 0"):
        pipeline.main(["--dry-run", "--fact-weight", "-1"])


def test_a_shared_encoder_is_copied_then_only_cached(tmp_path, capsys):
    c = str(tmp_path / "c")
    argv = ["--preset", "default", "--root", c, "--data", str(tmp_path / "d"), "--dry-run", "--train-seed", "1",
            "--encoder-from", "checkpoints/default", "--dagger-rounds", "1"]
    pipeline.main(argv)
    lines = {line.split("]")[0][1:]: line for line in capsys.readouterr().out.splitlines() if line.startswith("[")}
    assert list(lines)[:3] == ["collect", "encoder_copy", "encoder"]
    assert f"snapshot --checkpoints checkpoints/default --encoder-only --out {c}" in lines["encoder_copy"]
    for stage in ("encoder", "round1_features"):  # no training: the copied encoder's features only
        assert lines[stage].count("--cache-only") == 1 and "--stop-after" not in lines[stage]
    pipeline.main([*argv, "--stages", "encoder"])
    assert [line.split("]")[0][1:] for line in capsys.readouterr().out.splitlines()] == ["encoder_copy", "encoder"]
    with pytest.raises(SystemExit, match="--encoder-from checkpoints/nope: .*encoder.safetensors not found"):
        pipeline.main([*argv, "--encoder-from", "checkpoints/nope"])


def test_closed_loop_agents_reach_the_closed_loop_and_its_comparison(tmp_path, capsys):
    argv = ["--preset", "default", "--root", str(tmp_path / "c"), "--data", str(tmp_path / "d"), "--dry-run",
            "--stages", "closed_loop,compare"]
    pipeline.main([*argv, "--closed-loop-agents", "nofuture,normal_only,editwm"])
    closed, compare = capsys.readouterr().out.splitlines()
    assert "--agents nofuture,normal_only,editwm " in closed
    assert "--agents editwm,normal_only,nofuture --pairs editwm-normal_only,editwm-nofuture,normal_only-nofuture" \
        in compare
    pipeline.main([*argv, "--closed-loop-agents", "editwm,random"])  # no recipe pair: the agents alone
    assert "--agents editwm,random --out" in capsys.readouterr().out.splitlines()[1]
    with pytest.raises(SystemExit, match="--closed-loop-agents: unknown agent 'nofutre'"):
        pipeline.main([*argv, "--closed-loop-agents", "nofutre"])


def test_a_stage_on_recollected_data_reruns_unless_accepted(tmp_path, capsys):
    """The mark's digest of the collection a stage read decides: equal -> done (the same arrays, whatever code
    wrote them); other arrays -> rerun (or, with --accept-recollected, kept and the new digest recorded); a mark
    without digests counts by its command line."""
    import numpy as np
    from safetensors.numpy import save_file

    from agents.data.integrity import file_sha256

    data = tmp_path / "d"
    (data / "fit").mkdir(parents=True)

    def collect(value: float, source: str) -> None:  # one shard and its manifest, as agents.data.collect writes
        shard = data / "fit" / "a.safetensors"
        save_file({"labels": np.full((3, 2), value, np.float32)}, str(shard),
                  metadata={"editwm": json.dumps({"env_source_sha256": source})})
        (data / "manifest.json").write_text(json.dumps({"shards": [{"path": "fit/a.safetensors",
                                                                    "sha256": file_sha256(shard)}]}))

    collect(1.0, "code-1")
    argv = ["--preset", "debug", "--root", str(tmp_path / "c"), "--data", str(data), "--stages", "encoder"]
    module, stage_argv, output = pipeline.stage_commands(pipeline.dataclass_cli(pipeline.Args, argv))["encoder"]
    output.parent.mkdir(parents=True)
    output.write_text("{}")
    mark = tmp_path / "c" / "pipeline" / "encoder.json"
    mark.parent.mkdir(parents=True)
    digest = data_digest(data)
    for inputs, status in (({str(data): digest}, "done"), ({str(data): "0" * 64}, "changed"), (None, "done")):
        record = {"module": module, "argv": stage_argv, **({"inputs": inputs} if inputs is not None else {})}
        mark.write_text(json.dumps(record))
        assert stage_marks.status({**record, "inputs": {str(data): digest}}, mark, output) == status
    collect(1.0, "code-2")  # collected again by other code to the same arrays: the same data
    assert data_digest(data) == digest
    collect(2.0, "code-2")  # other arrays: another digest
    assert data_digest(data) != digest
    mark.write_text(json.dumps({"module": module, "argv": stage_argv, "inputs": {str(data): digest}}))
    pipeline.main([*argv, "--dry-run"])
    assert capsys.readouterr().out.startswith("[encoder] python -m agents.train.encoder")  # it would rerun
    assert pipeline.main([*argv, "--accept-recollected"]) == {}
    assert "kept (--accept-recollected)" in capsys.readouterr().out
    assert json.loads(mark.read_text())["inputs"] == {str(data): data_digest(data)}
    pipeline.main(argv)
    assert "[encoder] done" in capsys.readouterr().out

def test_a_stage_run_again_makes_every_later_stage_that_builds_on_it_rerun(tmp_path, capsys):
    """Marks written as main() writes them for a whole default recipe (outputs faked): a training stage run again
    makes every later stage stale, an evaluation only the ones that read it, a collection none by itself (its
    digest is the readers' ``inputs``); marks from before upstream was recorded count as done until an earlier
    stage runs again."""
    from editwm_env.io import read_json, write_json

    root = tmp_path / "c"
    argv = ["--preset", "default", "--root", str(root), "--data", str(tmp_path / "d"), "--runs", str(tmp_path / "r"),
            "--dry-run"]
    args = pipeline.dataclass_cli(pipeline.Args, argv)
    cmds, every, marks = pipeline.stage_commands(args), pipeline.order(args), root / "pipeline"

    def finish(stage: str, content: str) -> None:  # the stage ran and wrote `content`
        record = pipeline.stage_record(stage, cmds, every, marks)
        out = cmds[stage][2]
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(content)
        write_json(marks / f"{stage}.json", pipeline.finished_record(record, out))

    def to_run() -> list[str]:
        pipeline.main(argv)
        lines = capsys.readouterr().out.splitlines()
        return [line.split("]")[0][1:] for line in lines if line.startswith("[") and "] done (" not in line]

    for stage in every:
        finish(stage, "v1")
    assert to_run() == []
    assert not any(cmds[t][0] == "agents.data.collect" for s in every for t in pipeline.upstream_stages(s, every, cmds))
    i = every.index("round1_scorer_nofuture")
    finish("round1_scorer_nofuture", "v2")  # e.g. --force: round 2's driver, its collection, ... all build on it
    assert to_run() == every[i + 1:]
    pipeline.main(argv)
    assert "  (round1_scorer_nofuture ran again since it ran: it would rerun)" in capsys.readouterr().out
    for stage in every[i + 1:]:
        finish(stage, "v2")
    assert to_run() == []
    finish("closed_loop", "v3")  # the comparison reads it; no other stage does
    assert to_run() == ["compare"]
    finish("compare", "v3")
    finish("open_loop", "v3")
    assert to_run() == []

    for mark in marks.glob("*.json"):  # marks written before upstream was recorded: done by their command lines
        write_json(mark, {k: v for k, v in read_json(mark).items() if k not in ("upstream", "output_digest")})
    assert to_run() == []
    finish("normal", "v4")  # a stage that ran since, with this code: every later stage builds on it
    assert to_run() == every[every.index("normal") + 1:]
