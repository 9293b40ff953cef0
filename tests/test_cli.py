"""Every command explains itself: ``--help`` works and names its flags."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass

import pytest

from agents.cli import dataclass_cli

COMMANDS = [
    ("benchmarks.closed_loop", "--num-seeds"),
    ("benchmarks.audit", "--num-seeds"),
    ("benchmarks.seed_compare", "--half-width"),
    ("benchmarks.compare", "--metrics"),
    ("benchmarks.speed", "--scenario"),
    ("benchmarks.world_model_speed", "--presets"),
    ("benchmarks.record", "--agent"),
    ("editwm_env.metrics.golden", "--regenerate"),
    ("agents.data.collect", "--preset"),
    ("agents.train.encoder", "--preset"),
    ("agents.train.world_model", "--preset"),
    ("agents.train.wm_eval", "--checkpoint"),
    ("agents.train.scorer", "--max-scenes"),
    ("agents.train.pipeline", "--stages"),
    ("agents.editwm.agent", "--variant"),
    ("benchmarks.open_loop", "--max-scenes"),
    ("benchmarks.video", "--agents"),
    ("benchmarks.ablation", "--skip-train"),
    ("benchmarks.scaling", "--workers"),
    ("benchmarks.soak", "--steps"),
    ("benchmarks.rl", "--algo"),
    ("benchmarks.libraries", "--pairs"),
    ("benchmarks.forecast_fidelity", "--pairs"),
    ("benchmarks.oracle_modes", "--modes"),
    ("benchmarks.fast_world", "--repeats"),
]


# Commands run in one subprocess (one import of torch and highway-env, not one per command): each module is run as
# ``__main__`` with its arguments, and its exit code, stdout and stderr come back as JSON.
_RUN_SCRIPT = r"""
import contextlib, io, json, runpy, sys, warnings
warnings.simplefilter("ignore", RuntimeWarning)  # runpy: "found in sys.modules after import of package"
results = []
for module, argv in json.loads(sys.argv[1]):
    out, err = io.StringIO(), io.StringIO()
    sys.argv = [module, *argv]
    code = "returned without exiting"
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            runpy.run_module(module, run_name="__main__", alter_sys=True)
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
            if not isinstance(e.code, (int, type(None))):
                err.write(str(e.code))
        except BaseException as e:  # noqa: BLE001  (reported to the test)
            code = "Traceback: " + repr(e)
    results.append([code, out.getvalue(), err.getvalue()[-2000:]])
sys.__stdout__.write(json.dumps(results))
"""


def run_commands(commands: list[tuple[str, list[str]]]) -> list[list]:
    """``[(module, argv), ...]`` -> ``[[exit code, stdout, stderr], ...]``, all run in one fresh interpreter."""
    out = subprocess.run([sys.executable, "-c", _RUN_SCRIPT, json.dumps(commands)], capture_output=True, text=True,
                         timeout=600)  # a hang guard only
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout)


@pytest.fixture(scope="module")
def helps() -> dict[str, list]:
    return dict(zip([m for m, _ in COMMANDS], run_commands([(m, ["--help"]) for m, _ in COMMANDS])))


@pytest.mark.parametrize("module, flag", COMMANDS)
def test_help(helps, module, flag):
    code, stdout, stderr = helps[module]
    assert code == 0, stderr
    assert flag in stdout


# bad input that used to end in a traceback: one line naming what is wrong, exit status 1, before any work
BAD_INPUT = [
    ("agents.data.collect", ["--preset", "nosuch"], "unknown preset 'nosuch'"),
    ("agents.train.encoder", ["--data", "/nonexistent/data"], "/nonexistent/data is not a complete collection"),
    ("agents.train.wm_eval", ["--checkpoint", "/nonexistent/w.safetensors"], "does not exist"),
    ("agents.train.scorer", ["nofuture", "--max-scenes", "-3"], "--max-scenes must be a finite number >= 0"),
    ("agents.train.world_model", ["normal", "--preset", "nosuch"], "unknown preset 'nosuch'"),
    ("agents.editwm.agent", ["--dtype", "fp16"], "--dtype must be one of auto, fp32, bf16; got 'fp16'"),
    ("agents.train.encoder", ["--batch-size", "0"], "--batch-size must be >= 1"),
    ("benchmarks.world_model_speed", ["--presets", "nosuch"], "unknown preset 'nosuch'"),
    ("benchmarks.world_model_speed", ["--repeats", "0"], "--repeats must be an integer >= 1, got 0"),
    ("benchmarks.speed", ["--forecasts", "nosuch"], "unknown forecast 'nosuch'"),
    ("benchmarks.speed", ["--scenario", "roundabout", "--forecasts", "reactive"],
     "reactive not available on scenario 'roundabout'"),
    ("benchmarks.forecast_fidelity", ["--scenarios", "highway,intersection"],
     "scenario 'intersection' has no reactive or no exact forecast"),
    ("benchmarks.forecast_fidelity", ["--driver", "random"], "--driver must be one of expert, oracle"),
    ("benchmarks.fast_world", ["--settings", "nosuch"], "unknown setting 'nosuch'"),
    ("benchmarks.rl", ["--scenario", "nosuch"], "--scenario must be one of highway"),
    ("benchmarks.closed_loop", ["--agents", "nosuch"], "unknown agent 'nosuch'"),
    ("benchmarks.audit", ["--agent", "constant_velocity"], "drives its own plans"),
    ("benchmarks.record", ["--agent", "expert", "--config", '{"scene": {"duration": -1}}'], "scene.duration"),
]


def test_bad_input_ends_in_one_clear_line_not_a_traceback():
    results = run_commands([(m, argv) for m, argv, _ in BAD_INPUT])
    for (module, argv, expected), (code, _, stderr) in zip(BAD_INPUT, results):
        assert code == 1, (module, argv, code, stderr)
        assert expected in stderr and "Traceback" not in stderr, (module, argv, stderr)
        assert len(stderr.strip().splitlines()) == 1, (module, argv, stderr)


def test_run_cli_keeps_the_traceback_of_a_bug(monkeypatch, capsys):
    from agents.cli import run_cli
    from editwm_env.fields import ConfigError

    def bad_config():
        raise ConfigError("scene.vehicles must be an int, got '5' (str)")

    with pytest.raises(SystemExit) as e:
        run_cli(bad_config)
    assert e.value.code == 1 and capsys.readouterr().err == "error: scene.vehicles must be an int, got '5' (str)\n"
    with pytest.raises(ZeroDivisionError):  # not a user error: the traceback stays
        run_cli(lambda: 1 / 0)
    monkeypatch.setenv("EDITWM_TRACEBACK", "1")
    with pytest.raises(ConfigError):
        run_cli(bad_config)


@dataclass
class _Args:
    """A tiny command."""

    share: float = 0.5
    """Share of things, in % of the total."""
    loud: bool = False
    """Talk more."""


def test_dataclass_cli_parses_and_escapes_percent_signs(capsys):
    assert dataclass_cli(_Args, ["--share", "0.25", "--loud"]) == _Args(0.25, True)
    with pytest.raises(SystemExit):
        dataclass_cli(_Args, ["--help"])
    assert "in % of the total" in capsys.readouterr().out
