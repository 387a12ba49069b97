"""Across-seed summaries: the mean and a 95 % Student-t confidence interval, interval overlap,
and the best value of a table column.

A reproduced cell is the mean over the seeds that ran, with the two-sided 95 % t-interval
``mean +- t(0.975, n-1) * s / sqrt(n)`` (``s``: the sample standard deviation, ``ddof=1``).
With one seed there is no interval (``lo``/``hi`` are None): the cell shows the mean and
``CI n/a``.
"""

from __future__ import annotations

import dataclasses
import math
from statistics import NormalDist
from typing import Iterable, Mapping, Sequence

# t(0.975, df) for df = 1..30; used only when scipy is not installed.
_T975 = (12.706204736, 4.302652730, 3.182446305, 2.776445105, 2.570581836, 2.446911851,
         2.364624252, 2.306004135, 2.262157163, 2.228138852, 2.200985160, 2.178812830,
         2.160368656, 2.144786688, 2.131449546, 2.119905299, 2.109815578, 2.100922040,
         2.093024054, 2.085963447, 2.079613845, 2.073873068, 2.068657610, 2.063898562,
         2.059538553, 2.055529439, 2.051830516, 2.048407142, 2.045229642, 2.042272456)


def t_quantile(df: int, confidence: float = 0.95) -> float:
    """Two-sided Student-t critical value for ``df`` degrees of freedom."""
    try:
        from scipy import stats
        return float(stats.t.ppf(0.5 + confidence / 2, df))
    except ImportError:
        if confidence != 0.95:
            raise
        return _T975[df - 1] if df <= len(_T975) else 1.959963985


@dataclasses.dataclass(frozen=True)
class Summary:
    """Mean of ``n`` seeds and its 95 % interval (None with fewer than two seeds)."""

    mean: float
    lo: float | None
    hi: float | None
    n: int

    @property
    def half(self) -> float | None:
        return None if self.hi is None else self.hi - self.mean

    @property
    def has_ci(self) -> bool:
        return self.lo is not None


def summarize(values: Iterable[float | None], confidence: float = 0.95) -> Summary | None:
    """Summary of the finite values; None when there are none."""
    xs = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not xs:
        return None
    n = len(xs)
    mean = sum(xs) / n
    if n < 2:
        return Summary(mean, None, None, n)
    sd = math.sqrt(sum((x - mean) ** 2 for x in xs) / (n - 1))
    half = t_quantile(n - 1, confidence) * sd / math.sqrt(n)
    return Summary(mean, mean - half, mean + half, n)


def overlap(a: Summary, b: Summary) -> bool:
    """Whether the two intervals share a point (a single-seed summary is its mean)."""
    a_lo, a_hi = (a.lo, a.hi) if a.has_ci else (a.mean, a.mean)
    b_lo, b_hi = (b.lo, b.hi) if b.has_ci else (b.mean, b.mean)
    return a_lo <= b_hi and b_lo <= a_hi


def format_value(value: float, fmt: str) -> str:
    """``format(value, fmt)``; ``fmt="count"`` writes a count with a unit that reads:
    ``645K``, ``2.78B``, ``12`` (three significant digits)."""
    if fmt != "count":
        return format(value, fmt)
    for unit, size in (("T", 1e12), ("B", 1e9), ("M", 1e6), ("K", 1e3)):
        if abs(value) >= size:
            return f"{value / size:.3g}{unit}"
    return f"{value:.3g}"


def _shown(value: float, fmt: str) -> float:
    """The value as displayed, for comparisons (ties as the reader sees them)."""
    return float(format(value, ".3g" if fmt == "count" else fmt))


def best_rows(values: Sequence[float | None], better: str | None, fmt: str = ".3f") -> set[int]:
    """Indices of the best value(s) of a column: ``better`` is ``"high"``, ``"low"`` or None
    (no best). Values are compared as displayed, so shown ties all win."""
    if better not in ("high", "low"):
        return set()
    shown = {i: _shown(v, fmt) for i, v in enumerate(values)
             if v is not None and math.isfinite(v)}
    if not shown:
        return set()
    target = max(shown.values()) if better == "high" else min(shown.values())
    return {i for i, v in shown.items() if v == target}


# ----------------------------------------------------------------------------- paired comparisons
@dataclasses.dataclass(frozen=True)
class Paired:
    """The mean difference ``a - b`` of two models on the same test scenes and seeds, with a 95 %
    interval (None where it cannot be had), over ``seeds`` seeds and ``scenes`` scenes per seed."""

    diff: float
    lo: float | None
    hi: float | None
    seeds: int
    scenes: int
    method: str  # "bootstrap" (scenes resampled within seeds) or "t" (per-seed differences)

    @property
    def half(self) -> float | None:
        return None if self.lo is None else (self.hi - self.lo) / 2


def _pairs(a: Mapping[int, Mapping[str, float | None]], b: Mapping[int, Mapping[str, float | None]]
           ) -> dict[int, list[tuple[float, float]]]:
    """Per seed both models ran: the (a, b) values of the scenes both scored, in a fixed order."""
    out = {}
    for seed in sorted(set(a) & set(b)):
        ids = sorted(k for k in set(a[seed]) & set(b[seed]) if a[seed][k] is not None and b[seed][k] is not None)
        if ids:
            out[seed] = [(float(a[seed][k]), float(b[seed][k])) for k in ids]
    return out


def paired_bootstrap(a: Mapping[int, Mapping[str, float | None]], b: Mapping[int, Mapping[str, float | None]],
                     resamples: int = 2000, seed: int = 0, confidence: float = 0.95) -> Paired | None:
    """Paired bootstrap of the mean difference ``a - b`` over scenes, within seeds.

    ``a[seed][scene] = value`` (a scene's SMS, or 1 / 0 for an exact action; None: not scored).
    The statistic is the mean over seeds of each seed's mean scene difference; each resample
    draws every seed's scenes with replacement (the same draw for both models, so the pairing
    holds); the interval is the percentile interval of the resampled statistic. None when no
    seed has a scene both models scored.
    """
    import numpy as np

    pairs = _pairs(a, b)
    if not pairs:
        return None
    diffs = [np.array([x - y for x, y in p]) for p in pairs.values()]
    stat = float(np.mean([d.mean() for d in diffs]))
    rng = np.random.default_rng(seed)
    boots = np.mean([d[rng.integers(0, len(d), size=(resamples, len(d)))].mean(axis=1) for d in diffs], axis=0)
    tail = (1 - confidence) / 2 * 100
    lo, hi = np.percentile(boots, [tail, 100 - tail])
    return Paired(stat, float(lo), float(hi), len(diffs), min(len(d) for d in diffs), "bootstrap")


def paired_t(a: Mapping[int, Mapping[str, float | None]], b: Mapping[int, Mapping[str, float | None]],
             confidence: float = 0.95) -> Paired | None:
    """The mean of the per-seed mean differences ``a - b`` with a Student-t interval over seeds
    (no interval with one seed)."""
    pairs = _pairs(a, b)
    if not pairs:
        return None
    per_seed = [sum(x - y for x, y in p) / len(p) for p in pairs.values()]
    s = summarize(per_seed, confidence)
    return Paired(s.mean, s.lo, s.hi, s.n, min(len(p) for p in pairs.values()), "t")


# ----------------------------------------------------------------------------- training variance
@dataclasses.dataclass(frozen=True)
class TrainingVariance:
    """``s2``: the variance of one model's mean test score between training seeds (the test scenes
    held fixed), pooled over ``recipes`` recipes with ``df`` degrees of freedom."""

    s2: float
    df: int
    recipes: int

    @property
    def sd(self) -> float:
        return math.sqrt(self.s2)


def seed_means(scores: Mapping[int, Mapping[str, float | None]]) -> list[float]:
    """Each seed's mean score over the scenes it scored (``scores[seed][scene]``)."""
    out = []
    for seed in sorted(scores):
        xs = [float(v) for v in scores[seed].values() if v is not None]
        if xs:
            out.append(sum(xs) / len(xs))
    return out


def training_variance(groups: Sequence[Sequence[float]], min_seeds: int = 5) -> TrainingVariance | None:
    """The pooled between-seed variance of the groups with at least ``min_seeds`` seeds each (a group:
    one recipe's per-seed mean scores): ``s2 = sum_r sum_k (m_rk - mean_r)^2 / sum_r (n_r - 1)``.
    None where no group has enough seeds."""
    used = [[float(x) for x in g] for g in groups if len(g) >= min_seeds]
    if not used:
        return None
    ss = sum(sum((x - sum(g) / len(g)) ** 2 for x in g) for g in used)
    df = sum(len(g) - 1 for g in used)
    return TrainingVariance(ss / df, df, len(used))


def with_training_variance(p: Paired, tv: TrainingVariance, confidence: float = 0.95) -> Paired:
    """The paired difference's interval widened by training variance.

    ``var(d) = v_scenes + 2 s2 / n``: ``v_scenes`` the scene-sampling variance of the paired
    bootstrap (its half-width over the normal quantile, squared), ``2 s2 / n`` the variance of a
    difference of two independently trained models, each the mean of ``n = p.seeds`` seeds. The
    critical value is Student's t at the Welch-Satterthwaite degrees of freedom (the scene part
    counted as exact): ``df = var(d)^2 / ((2 s2 / n)^2 / tv.df)``.
    """
    if p.lo is None:
        return p
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    v_scenes = (p.half / z) ** 2
    v_train = 2 * tv.s2 / p.seeds
    var = v_scenes + v_train
    df = max(1, int(var ** 2 / (v_train ** 2 / tv.df))) if v_train > 0 else 10 ** 6
    half = t_quantile(df, confidence) * math.sqrt(var)
    return Paired(p.diff, p.diff - half, p.diff + half, p.seeds, p.scenes, "bootstrap+seeds")
