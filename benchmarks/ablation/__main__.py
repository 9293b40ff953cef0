"""``python -m benchmarks.ablation``: see the package docstring."""

from benchmarks.ablation import main

if __name__ == "__main__":
    main()
