"""Every command explains itself: ``--help`` works and names its flags."""

from __future__ import annotations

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


@pytest.mark.parametrize("module, flag", COMMANDS)
def test_help(module, flag):
    out = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert flag in out.stdout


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
