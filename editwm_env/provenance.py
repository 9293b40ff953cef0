"""Where a number came from: metric version, code version, library versions, machine.

Every results file the project writes carries :func:`provenance` so that numbers from different metric versions,
commits or library versions are never silently put side by side.
"""

from __future__ import annotations

import functools
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["provenance", "git_state", "cpu_info"]

_PACKAGES = ("numpy", "torch", "gymnasium", "highway-env")
_REPO = Path(__file__).resolve().parent.parent


def git_state(repo: Path = _REPO) -> dict[str, Any]:
    """The commit of ``repo`` and whether its tracked files differ from it (None where git is unavailable)."""
    def run(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    commit = run("rev-parse", "HEAD")
    status = run("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def cpu_info() -> dict[str, Any]:
    """The CPU model and whether it multiplies bfloat16 natively (AVX512-BF16 or AMX-BF16 on x86, BF16 on Arm).

    Read from ``/proc/cpuinfo`` where it exists (Linux); elsewhere the model is ``platform.processor()`` and
    ``bf16_native`` is None (unknown). Latency figures name this model; the learned planners use bfloat16 only where
    ``bf16_native`` is True (on CPUs without it, bf16 matmuls run 7-12x slower than fp32). Read once per process
    (the CPU does not change under it); a fresh dict each call.
    """
    return dict(_cpu_info())


@functools.cache
def _cpu_info() -> dict[str, Any]:
    model, flags = platform.processor() or platform.machine(), None
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        text = ""
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip().lower()
        if key in ("model name", "hardware", "cpu model") and model in ("", platform.machine(), platform.processor()):
            model = value.strip()
        elif key in ("flags", "features") and flags is None:
            flags = set(value.split())
    native = None if flags is None else bool(flags & {"avx512_bf16", "amx_bf16", "bf16"})
    return {"model": model, "bf16_native": native}


def package_version(name: str) -> str | None:
    """The installed version of distribution ``name``, None where it is not installed."""
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def provenance(config: Any = None, seeds: Any = None) -> dict[str, Any]:
    """A JSON-friendly record: metric version, resolved config, seeds, git commit / dirty flag, versions."""
    from editwm_env.metrics import METRIC_VERSION

    return {
        "metric_version": METRIC_VERSION,
        "config": config,
        "seeds": seeds,
        "git": git_state(),
        "python": sys.version.split()[0],
        "versions": {name: package_version(name) for name in _PACKAGES},
        "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                    "cpu": cpu_info()},
    }
