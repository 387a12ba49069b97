"""Paired comparisons of two models on the same scenes and seeds (report/stats.py), against an
independent computation: the bootstrap by an explicit loop, the t interval by scipy."""

import random
import statistics

import pytest

from socialnav_moe.report import stats


def _models(n_scenes=40, seeds=(0, 1, 2), shift=0.1, noise=0.3, rng_seed=1):
    rng = random.Random(rng_seed)
    a, b = {}, {}
    for s in seeds:
        base = {f"s{i}": rng.random() for i in range(n_scenes)}
        a[s] = {k: v + shift + rng.gauss(0, noise) for k, v in base.items()}
        b[s] = {k: v + rng.gauss(0, noise) for k, v in base.items()}
    return a, b


def test_paired_bootstrap_matches_an_explicit_resampling_loop():
    a, b = _models()
    got = stats.paired_bootstrap(a, b, resamples=500, seed=3)
    import numpy as np

    rng = np.random.default_rng(3)
    diffs = [np.array([a[s][k] - b[s][k] for k in sorted(a[s])]) for s in sorted(a)]
    draws = [rng.integers(0, len(d), size=(500, len(d))) for d in diffs]   # same order of draws
    boots = [statistics.fmean(float(d[idx[r]].mean()) for d, idx in zip(diffs, draws)) for r in range(500)]
    lo, hi = np.percentile(boots, [2.5, 97.5])
    assert got.diff == pytest.approx(statistics.fmean(float(d.mean()) for d in diffs))
    assert (got.lo, got.hi) == (pytest.approx(lo), pytest.approx(hi))
    assert (got.seeds, got.scenes, got.method) == (3, 40, "bootstrap")


def test_pairing_narrows_the_interval_and_finds_a_real_shift():
    a, b = _models(n_scenes=200, shift=0.1, noise=0.05)
    p = stats.paired_bootstrap(a, b)
    assert p.lo > 0 and p.half < 0.05                      # scene effects cancel in the pairs
    assert stats.paired_bootstrap(b, a).hi < 0


def test_scenes_and_seeds_only_one_model_scored_are_left_out():
    a = {0: {"x": 1.0, "y": 0.0, "z": None}, 1: {"x": 1.0}}
    b = {0: {"x": 0.0, "y": 0.0, "z": 1.0, "w": 1.0}}
    p = stats.paired_bootstrap(a, b, resamples=50)
    assert (p.diff, p.seeds, p.scenes) == (0.5, 1, 2)
    assert stats.paired_bootstrap({0: {"x": None}}, {0: {"x": 1.0}}) is None


def test_paired_t_is_the_t_interval_of_per_seed_differences():
    sp = pytest.importorskip("scipy.stats")
    a, b = _models()
    per_seed = [statistics.fmean(a[s][k] - b[s][k] for k in a[s]) for s in sorted(a)]
    got = stats.paired_t(a, b)
    lo, hi = sp.t.interval(0.95, len(per_seed) - 1, loc=statistics.fmean(per_seed), scale=sp.sem(per_seed))
    assert (got.diff, got.lo, got.hi) == (pytest.approx(statistics.fmean(per_seed)), pytest.approx(lo),
                                          pytest.approx(hi))
    one = stats.paired_t({0: a[0]}, {0: b[0]})
    assert one.lo is None and one.half is None


# ----------------------------------------------------------------------------- training variance
def test_training_variance_is_the_pooled_between_seed_variance():
    import numpy as np

    groups = [[0.60, 0.62, 0.58, 0.65, 0.61], [0.50, 0.47, 0.55, 0.52, 0.49, 0.51], [0.9, 0.1]]   # the last: too few
    tv = stats.training_variance(groups, min_seeds=5)
    used = groups[:2]
    ss = sum(np.var(g, ddof=1) * (len(g) - 1) for g in used)
    assert (tv.df, tv.recipes) == (9, 2) and tv.s2 == pytest.approx(ss / 9)
    assert stats.training_variance([[0.5, 0.6]], min_seeds=5) is None
    assert stats.seed_means({1: {"a": 1.0, "b": 0.0, "c": None}, 0: {"a": 0.5}}) == [0.5, 0.5]


def test_training_variance_widens_the_interval_by_2_s2_over_n():
    sp = pytest.importorskip("scipy.stats")
    p = stats.Paired(0.05, 0.02, 0.08, 3, 500, "bootstrap")
    tv = stats.TrainingVariance(0.022 ** 2, 8, 2)
    got = stats.with_training_variance(p, tv)
    z = sp.norm.ppf(0.975)
    v_scenes, v_train = (0.03 / z) ** 2, 2 * 0.022 ** 2 / 3
    df = int((v_scenes + v_train) ** 2 / (v_train ** 2 / 8))
    half = sp.t.ppf(0.975, df) * (v_scenes + v_train) ** 0.5
    assert (got.lo, got.hi) == (pytest.approx(0.05 - half), pytest.approx(0.05 + half))
    assert got.diff == 0.05 and got.method == "bootstrap+seeds" and got.half > p.half
    assert stats.with_training_variance(stats.Paired(0.1, None, None, 1, 5, "bootstrap"), tv).lo is None
