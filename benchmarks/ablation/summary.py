"""The numbers of the ablation's report (benchmarks.ablation): per variant and per paired difference, the
per-seed means, the mean over seeds, the across-seed spread and three intervals (benchmarks.stats): hierarchical
(seeds x scenes), scene-only and t over seeds; and the verdict each difference supports."""

from __future__ import annotations

import numpy as np

from benchmarks.ablation.plan import CLAIM, LABELS, PAIRS, lr_name
from benchmarks.stats import LEVEL, hierarchical_bootstrap, scene_bootstrap, seed_t_interval
from editwm_env.metrics import COMPONENTS

__all__ = ["LEVEL", "BOOTSTRAP_SEED", "common_scenes", "summarise", "coverage_notes"]

BOOTSTRAP_SEED = 0


def _std(x) -> float:
    return float(np.std(x, ddof=1)) if len(x) > 1 else float("nan")


def _intervals(values: np.ndarray, n_boot: int) -> dict:
    h = hierarchical_bootstrap(values, n_boot, BOOTSTRAP_SEED, LEVEL)
    s = scene_bootstrap(values, n_boot, BOOTSTRAP_SEED, LEVEL)
    t = seed_t_interval(values, LEVEL)
    width = lambda ci: ci[1] - ci[0]  # noqa: E731
    return {"ci_hierarchical": list(h), "ci_scenes_only": list(s), "ci_seed_t": list(t),
            "width_ratio_hierarchical_to_scenes": (width(h) / width(s)) if width(s) > 0 else None}


def common_scenes(results: dict) -> list[int]:
    """The test scenes every run in ``results`` scored (sorted)."""
    return sorted(set.intersection(*(set(r["scenes"]) for r in results.values()))) if results else []


def summarise(results: dict[tuple[str, int], dict], chosen: dict[str, float], variants: list[str], seeds: list[int],
              n_boot: int) -> dict:
    """Per variant and per pair, every number of the report, on the scenes every evaluated run scored."""
    runs = {k: v for k, v in results.items() if k[0] in variants and chosen.get(k[0]) is not None}
    if not runs:
        return {"scenes": 0, "variants": {}, "differences": {}}
    common = common_scenes(runs)
    pos = {k: {s: i for i, s in enumerate(r["scenes"])} for k, r in runs.items()}

    def column(k, field="EPDMS", comp=None):
        r = runs[k]
        src = r["components"][comp] if comp else r[field]
        return np.array([src[pos[k][s]] for s in common], dtype=np.float64)

    report = {"scenes": len(common), "variants": {}, "differences": {}}
    for v in variants:
        have = [s for s in seeds if (v, s) in runs]
        entry = {"label": LABELS[v], "lr": lr_name(chosen[v]) if chosen.get(v) else None, "seeds": have,
                 "seeds_missing": [s for s in seeds if s not in have], "per_seed": {}}
        if have:
            mat = np.stack([column((v, s)) for s in have])  # (S, P)
            for s, row in zip(have, mat):
                entry["per_seed"][str(s)] = {"EPDMS": float(row.mean()), "components": {
                    c: float(column((v, s), comp=c).mean()) for c in COMPONENTS}}
            per = [entry["per_seed"][str(s)] for s in have]
            entry.update(EPDMS=float(mat.mean()), std_over_seeds=_std([p["EPDMS"] for p in per]),
                         components={c: float(np.mean([p["components"][c] for p in per])) for c in COMPONENTS},
                         components_std_over_seeds={c: _std([p["components"][c] for p in per]) for c in COMPONENTS},
                         **_intervals(mat, n_boot))
        report["variants"][v] = entry
    for a, b in PAIRS:
        if a not in variants or b not in variants:
            continue
        paired = [s for s in seeds if (a, s) in runs and (b, s) in runs]
        entry = {"a": a, "b": b, "label": f"{LABELS[a]} - {LABELS[b]}", "seeds": paired,
                 "seeds_unpaired": [s for s in seeds if s not in paired]}
        if paired:
            diff = np.stack([column((a, s)) - column((b, s)) for s in paired])  # (S, P)
            per = diff.mean(1)
            entry.update(per_seed={str(s): float(d) for s, d in zip(paired, per)}, diff=float(diff.mean()),
                         std_over_seeds=_std(per), **_intervals(diff, n_boot))
            h, sc = entry["ci_hierarchical"], entry["ci_scenes_only"]
            entry["includes_zero"] = {"hierarchical": h[0] <= 0 <= h[1], "scenes_only": sc[0] <= 0 <= sc[1]}
            entry["verdict"] = _verdict(a, b, entry)
        report["differences"][f"{a}-{b}"] = entry
    return report


def _verdict(a: str, b: str, d: dict) -> str:
    lo, hi = d["ci_hierarchical"]
    ci = f"[{lo:+.4f}, {hi:+.4f}]"
    if lo <= 0 <= hi:
        text = (f"{d['label']}: {d['diff']:+.4f}, 95 % CI over seeds and scenes {ci} includes 0: no evidence that "
                f"{CLAIM[(a, b)]} at this budget")
        if not d["includes_zero"]["scenes_only"]:
            s = d["ci_scenes_only"]
            text += (f" (the scene-only CI [{s[0]:+.4f}, {s[1]:+.4f}] excludes 0: ignoring the training-seed spread "
                     "would have claimed a difference)")
    else:
        text = (f"{d['label']}: {d['diff']:+.4f}, 95 % CI over seeds and scenes {ci} excludes 0: "
                f"{LABELS[a]} is {'better' if lo > 0 else 'worse'} than {LABELS[b]} at this budget")
    if len(d["seeds"]) < 3:
        text += f"; only {len(d['seeds'])} paired seed(s): the seed part of the interval is unreliable"
    return text


def coverage_notes(report: dict) -> list[str]:
    """What the report leaves out: variants averaged over fewer seeds than asked, differences paired over fewer."""
    notes = []
    for v, e in report["variants"].items():
        if e["seeds_missing"]:
            notes.append(f"{LABELS[v]}: averaged over seeds {e['seeds']} only; seeds {e['seeds_missing']} have no "
                         "test result (see failures / missing)")
    for e in report["differences"].values():
        if e["seeds_unpaired"]:
            notes.append(f"{e['label']}: paired over seeds {e['seeds']} only; seeds {e['seeds_unpaired']} lack one "
                         "side")
    return notes
