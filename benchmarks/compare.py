"""Compare two closed-loop result directories (or their episodes.json files) episode by episode.

    python -m benchmarks.compare runs/a runs/b [--metric EPDMS] [--agent-a editwm --agent-b normal]

Refuses to put numbers from different metric versions in one table. Pairs episodes by (scenario, seed); prints the
mean of each side, the paired difference B - A with a 95 % bootstrap confidence interval, and how many pairs
were found and missing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from editwm_env.metrics import COMPONENTS

__all__ = ["load_rows", "paired_bootstrap", "compare", "main"]


def load_rows(path: str | Path) -> tuple[list[dict], str]:
    """Rows and metric version of a result directory (episodes.json + summary.json) or an episodes.json file."""
    p = Path(path)
    rows_path = p / "episodes.json" if p.is_dir() else p
    if not rows_path.exists():
        raise SystemExit(f"{rows_path} not found: expected a closed-loop output directory or its episodes.json")
    rows = json.loads(rows_path.read_text())
    if not rows:
        raise SystemExit(f"{rows_path} holds no episodes")
    versions = {r.get("metric_version") for r in rows}
    if len(versions) != 1 or None in versions:
        raise SystemExit(f"{rows_path} mixes or lacks metric versions: {sorted(map(str, versions))}")
    return rows, versions.pop()


def paired_bootstrap(diff: np.ndarray, n: int = 10_000, seed: int = 0, level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of paired differences ``diff (P,)``."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(diff), size=(n, len(diff)))
    means = diff[idx].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(lo), float(hi)


def compare(rows_a: list[dict], rows_b: list[dict], agent_a: str, agent_b: str, metrics: list[str]) -> list[dict]:
    """Paired statistics per scenario and metric for ``agent_b - agent_a``."""
    def index(rows, agent):
        return {(r["scenario"], r["seed"]): r for r in rows if r["agent"] == agent}

    a, b = index(rows_a, agent_a), index(rows_b, agent_b)
    if not a or not b:
        raise SystemExit(f"no episodes of agent {agent_a if not a else agent_b!r} found")
    out = []
    for scenario in sorted({k[0] for k in a} | {k[0] for k in b}):
        keys = sorted(k for k in a if k[0] == scenario and k in b)
        missing = len({k for k in a if k[0] == scenario} ^ {k for k in b if k[0] == scenario})
        for m in metrics:
            if not keys:
                continue
            va = np.array([float(a[k][m]) for k in keys])
            vb = np.array([float(b[k][m]) for k in keys])
            lo, hi = paired_bootstrap(vb - va)
            out.append({"scenario": scenario, "metric": m, "pairs": len(keys), "unpaired": missing,
                        "a": float(va.mean()), "b": float(vb.mean()), "diff": float((vb - va).mean()),
                        "ci_low": lo, "ci_high": hi})
    return out


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("a", help="closed-loop output directory (or episodes.json) A")
    p.add_argument("b", help="closed-loop output directory (or episodes.json) B")
    p.add_argument("--agent-a", default=None, help="agent of A (default: the only one, or required)")
    p.add_argument("--agent-b", default=None, help="agent of B (default: the only one, or required)")
    p.add_argument("--metrics", default="EPDMS," + ",".join(COMPONENTS), help="comma-separated row fields")
    args = p.parse_args(argv)
    rows_a, va = load_rows(args.a)
    rows_b, vb = load_rows(args.b)
    if va != vb:
        raise SystemExit(f"refusing to compare metric versions {va!r} ({args.a}) and {vb!r} ({args.b}): "
                         "rerun one side with the same code")

    def only(rows, given, side):
        agents = sorted({r["agent"] for r in rows})
        if given is None and len(agents) != 1:
            raise SystemExit(f"{side} has agents {agents}: choose one with --agent-{side.lower()}")
        return given or agents[0]

    agent_a, agent_b = only(rows_a, args.agent_a, "A"), only(rows_b, args.agent_b, "B")
    stats = compare(rows_a, rows_b, agent_a, agent_b, [m.strip() for m in args.metrics.split(",") if m.strip()])
    print(f"{agent_b} (B) - {agent_a} (A), metric version {va}, paired by (scenario, seed); 95 % bootstrap CI")
    print(f"{'scenario':9s} {'metric':8s} {'pairs':>5s} {'A':>7s} {'B':>7s} {'B-A':>8s} {'95% CI':>19s}")
    for s in stats:
        print(f"{s['scenario']:9s} {s['metric']:8s} {s['pairs']:>5d} {s['a']:>7.4f} {s['b']:>7.4f} "
              f"{s['diff']:>+8.4f} [{s['ci_low']:+.4f}, {s['ci_high']:+.4f}]"
              + (f"  ({s['unpaired']} unpaired)" if s["unpaired"] else ""))
    return stats


if __name__ == "__main__":
    main(sys.argv[1:])
