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
]


# Every command's ``--help`` runs in one subprocess (one import of torch and highway-env, not 22): each module is run as
# ``__main__`` with ``--help`` and its exit code and output are reported back as JSON.
_HELP_SCRIPT = r"""
import contextlib, io, json, runpy, sys, warnings
warnings.simplefilter("ignore", RuntimeWarning)  # runpy: "found in sys.modules after import of package"
results = {}
for module in sys.argv[1:]:
    out, err = io.StringIO(), io.StringIO()
    sys.argv = [module, "--help"]
    code = "returned without exiting"
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            runpy.run_module(module, run_name="__main__", alter_sys=True)
        except SystemExit as e:
            code = e.code or 0
        except BaseException as e:  # noqa: BLE001  (reported to the test)
            code = repr(e)
    results[module] = [code, out.getvalue(), err.getvalue()[-2000:]]
sys.__stdout__.write(json.dumps(results))
"""


@pytest.fixture(scope="module")
def helps() -> dict[str, list]:
    modules = [m for m, _ in COMMANDS]
    out = subprocess.run([sys.executable, "-c", _HELP_SCRIPT, *modules], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout)


@pytest.mark.parametrize("module, flag", COMMANDS)
def test_help(helps, module, flag):
    code, stdout, stderr = helps[module]
    assert code == 0, stderr
    assert flag in stdout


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
