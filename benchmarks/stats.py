"""Interval estimates shared by the benchmarks: bootstrap intervals of a mean (percentile and BCa), the
two-level (training seed x test scene) bootstrap of a crossed design, and the Student-t interval over seeds.

``benchmarks.compare`` (closed-loop episodes), ``benchmarks.open_loop`` (the exploratory table) and
``benchmarks.ablation`` (seeds x scenes) use these; every resample is drawn from a generator seeded by the caller,
so an interval is the same on every rerun. Resamples are drawn in chunks of at most ``_BOOTSTRAP_CELLS`` indices,
so memory stays bounded for long arrays.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["bootstrap_ci", "bootstrap_means", "cluster_bootstrap_ci", "paired_bootstrap", "hierarchical_means",
           "hierarchical_bootstrap", "scene_bootstrap", "seed_t_interval", "t_quantile", "variance_components",
           "episodes_for_half_width", "BCA_MAX_CELL", "LEVEL"]

LEVEL = 0.95
_BOOTSTRAP_CELLS = 4_000_000  # resample indices drawn at once (bounds the memory of a bootstrap)

BCA_MAX_CELL = 100  # cells of at most this many values get BCa intervals under method="auto"


def bootstrap_ci(values: np.ndarray, n: int = 10_000, seed: int = 0, level: float = 0.95,
                 method: str = "auto") -> tuple[float, float]:
    """Bootstrap interval of the mean of ``values (P,)`` from ``n`` resamples with replacement (seed ``seed``).

    ``method``: 'percentile' (quantiles of the resampled means, drawn in chunks so memory stays bounded), 'bca'
    (bias-corrected and accelerated, ``scipy.stats.bootstrap``: better coverage for small cells such as 20
    episodes), or 'auto' (BCa for P <= ``BCA_MAX_CELL``, percentile above). (nan, nan) for an empty array; a
    constant array (to 1e-12, where BCa is undefined) falls back to the percentile method.
    """
    if method not in ("auto", "bca", "percentile"):
        raise ValueError(f"method must be 'auto', 'bca' or 'percentile', got {method!r}")
    x = np.asarray(values, dtype=np.float64)
    if method == "auto":
        method = "bca" if x.ndim == 1 and len(x) <= BCA_MAX_CELL else "percentile"
    if method == "bca" and x.ndim == 1 and len(x) > 1 and np.ptp(x) > 1e-12 * max(1.0, np.abs(x).max()):
        from scipy.stats import bootstrap

        res = bootstrap((x,), np.mean, n_resamples=n, confidence_level=level, method="BCa",
                        rng=np.random.default_rng(seed), vectorized=True, batch=max(1, _BOOTSTRAP_CELLS // len(x)))
        return float(res.confidence_interval.low), float(res.confidence_interval.high)
    means = bootstrap_means(x, n, np.random.default_rng(seed))
    if means is None:
        return float("nan"), float("nan")
    lo, hi = np.quantile(means, [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(lo), float(hi)


def bootstrap_means(values: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray | None:
    """Means (n,) of ``n`` resamples with replacement of ``values (P,)`` drawn from ``rng`` (in chunks of at most
    a few million indices); None for an empty array."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1:
        raise ValueError(f"values must be 1-D (P,), got shape {values.shape}")
    if not len(values):
        return None
    chunk = max(1, _BOOTSTRAP_CELLS // len(values))
    return np.concatenate([values[rng.integers(0, len(values), size=(min(chunk, n - i), len(values)))].mean(axis=1)
                           for i in range(0, n, chunk)])  # (n,)


def cluster_bootstrap_ci(values: np.ndarray, groups, n: int = 10_000, seed: int = 0,
                         level: float = LEVEL) -> tuple[float, float]:
    """Percentile interval of the mean of ``values (P,)`` when they come in correlated groups (``groups (P,)``
    labels, e.g. the scenes of one episode): each resample draws whole groups with replacement and takes the mean
    over all their values. (nan, nan) for an empty array. With groups of one value it is :func:`bootstrap_ci`'s
    percentile interval under the same draws."""
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 1 or len(groups) != len(x):
        raise ValueError(f"values must be 1-D with one group label each, got {x.shape} values and {len(groups)} labels")
    if not len(x):
        return float("nan"), float("nan")
    _, inv = np.unique(np.asarray(groups), return_inverse=True)
    sums, counts = np.bincount(inv, weights=x), np.bincount(inv).astype(np.float64)  # (G,) each
    rng, g = np.random.default_rng(seed), len(sums)
    chunk, means = max(1, _BOOTSTRAP_CELLS // g), []
    for k in range(0, n, chunk):
        pick = rng.integers(0, g, size=(min(chunk, n - k), g))  # whole groups, as bootstrap_means draws values
        means.append(sums[pick].sum(1) / counts[pick].sum(1))
    means = np.concatenate(means)  # (n,)
    lo, hi = np.quantile(means, [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(lo), float(hi)


def paired_bootstrap(diff: np.ndarray, n: int = 10_000, seed: int = 0, level: float = 0.95,
                     method: str = "auto") -> tuple[float, float]:
    """Bootstrap interval of the mean of paired differences ``diff (P,)`` (see :func:`bootstrap_ci`)."""
    return bootstrap_ci(diff, n, seed, level, method)


def hierarchical_means(values: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Grand means (n,) of ``n`` two-level resamples of ``values (S, P)`` (training seed x test scene): each draws
    S seeds and P scenes with replacement; the drawn scenes are the same for every drawn seed (the seeds score the
    same scenes: a crossed design)."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2 or 0 in values.shape:
        raise ValueError(f"values must be a non-empty (seeds, scenes) matrix, got shape {values.shape}")
    S, P = values.shape
    chunk = max(1, _BOOTSTRAP_CELLS // (S * P))
    means = []
    for i in range(0, n, chunk):
        m = min(chunk, n - i)
        seeds = rng.integers(0, S, size=(m, S))
        scenes = rng.integers(0, P, size=(m, P))
        per_seed = values[:, scenes].mean(-1).T  # (m, S): each seed's mean over the drawn scenes
        means.append(np.take_along_axis(per_seed, seeds, axis=1).mean(1))
    return np.concatenate(means)


def hierarchical_bootstrap(values: np.ndarray, n: int = 10_000, seed: int = 0, level: float = LEVEL
                           ) -> tuple[float, float]:
    """Percentile interval of the grand mean of ``values (S, P)`` under :func:`hierarchical_means`."""
    lo, hi = np.quantile(hierarchical_means(values, n, np.random.default_rng(seed)),
                         [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(lo), float(hi)


def scene_bootstrap(values: np.ndarray, n: int = 10_000, seed: int = 0, level: float = LEVEL
                    ) -> tuple[float, float]:
    """The naive interval: the seeds held fixed, the bootstrap over scenes of the seed-averaged values (S, P)."""
    return bootstrap_ci(np.asarray(values, dtype=np.float64).mean(0), n, seed, level)


def t_quantile(level: float, df: int) -> float:
    """The two-sided Student-t quantile t((1 + level) / 2, df) (scipy.stats.t.ppf), rounded to 3 decimals as
    printed t-tables give it (t(0.975, 2) = 4.303), so intervals match the table this replaces."""
    from scipy.stats import t

    return round(float(t.ppf((1 + level) / 2, df)), 3)


def seed_t_interval(values: np.ndarray, level: float = LEVEL) -> tuple[float, float]:
    """Student-t interval (``level``, default 95 %) of the mean of the per-seed means of ``values (S, P)``, the
    scenes held fixed; (nan, nan) with fewer than 2 seeds."""
    m = np.asarray(values, dtype=np.float64).mean(1)
    if len(m) < 2:
        return float("nan"), float("nan")
    half = t_quantile(level, len(m) - 1) * m.std(ddof=1) / math.sqrt(len(m))
    return float(m.mean() - half), float(m.mean() + half)


def variance_components(values: np.ndarray) -> dict[str, float]:
    """Two-way random-effects decomposition of a crossed ``values (S, P)`` matrix (training seed x episode, one value
    per cell): ``x_sp = mu + a_s + b_p + e_sp``. Returns the ANOVA estimates ``seed`` (var a), ``episode`` (var b)
    and ``residual`` (var e), each clipped at 0; ``seed`` is nan with one seed, ``episode`` with one episode."""
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 2 or 0 in x.shape or not np.isfinite(x).all():
        raise ValueError(f"values must be a finite, non-empty (seeds, episodes) matrix, got shape {x.shape}")
    S, P = x.shape
    grand, rows, cols = x.mean(), x.mean(1), x.mean(0)
    if S == 1:  # one seed: the episode variance holds the residual
        return {"seed": float("nan"), "episode": float(x.var(ddof=1)) if P > 1 else float("nan"), "residual": 0.0}
    if P == 1:
        return {"seed": float(x.var(ddof=1)), "episode": float("nan"), "residual": 0.0}
    ms_seed = P * ((rows - grand) ** 2).sum() / (S - 1)
    ms_ep = S * ((cols - grand) ** 2).sum() / (P - 1)
    ms_res = ((x - rows[:, None] - cols[None] + grand) ** 2).sum() / ((S - 1) * (P - 1))
    return {"seed": float(max((ms_seed - ms_res) / P, 0.0)), "episode": float(max((ms_ep - ms_res) / S, 0.0)),
            "residual": float(ms_res)}


def episodes_for_half_width(components: dict[str, float], seeds: int, half_width: float, level: float = LEVEL
                            ) -> float:
    """Episodes P at which the normal-approximation interval of the grand mean over ``seeds`` training seeds and P
    episodes (all seeds on the same episodes) has at most ``half_width``: z^2 (var_a / S + (var_b + var_e / S) / P)
    <= h^2. inf where the seeds alone already exceed it (more seeds are needed, not more episodes); with an
    unknown seed variance (one seed measured) it is taken as 0, so the figure is a lower bound."""
    from scipy.stats import norm

    if seeds < 1 or not half_width > 0:
        raise ValueError(f"need seeds >= 1 and half_width > 0, got {seeds}, {half_width}")
    z2 = float(norm.ppf((1 + level) / 2)) ** 2
    seed_var = 0.0 if math.isnan(components["seed"]) else components["seed"]
    room = half_width ** 2 / z2 - seed_var / seeds
    if room <= 0:
        return float("inf")
    return float(math.ceil((components["episode"] + components["residual"] / seeds) / room))
