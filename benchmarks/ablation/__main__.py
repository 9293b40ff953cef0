"""``python -m benchmarks.ablation``: see the package docstring."""

from agents.cli import run_cli
from benchmarks.ablation import main

if __name__ == "__main__":
    run_cli(main)
