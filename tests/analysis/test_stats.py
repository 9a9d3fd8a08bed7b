"""Tests of introspective_dqn.analysis.stats against scipy and against values computed by hand."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as hs

from introspective_dqn.analysis import stats as st

# ------------------------------------------------------------------------ Welch t-test

A = np.array([1.0, 2.0, 3.0, 4.0])
B = np.array([2.0, 4.0, 6.0, 8.0, 10.0])


def test_welch_by_hand():
    # mean 2.5, var 5/3 (ddof=1), n=4  vs  mean 6, var 10, n=5
    va, vb = 5.0 / 3.0 / 4.0, 10.0 / 5.0  # s^2 / n
    t = (2.5 - 6.0) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / 3 + vb**2 / 4)  # Welch-Satterthwaite
    p = 2.0 * scipy.stats.t.sf(abs(t), df)
    res = st.welch_test(A, B)
    assert res.t == pytest.approx(t, rel=1e-12)
    assert res.df == pytest.approx(df, rel=1e-12)
    assert res.p == pytest.approx(p, rel=1e-10)
    # the numbers themselves, worked out on paper
    assert t == pytest.approx(-2.25143, abs=1e-5)
    assert df == pytest.approx(5.52079, abs=1e-5)
    assert p == pytest.approx(0.069134, abs=1e-6)


def test_welch_matches_scipy_and_differs_from_student():
    res = st.welch_test(A, B)
    ref = scipy.stats.ttest_ind(A, B, equal_var=False)
    student = scipy.stats.ttest_ind(A, B, equal_var=True)
    assert res.p == pytest.approx(ref.pvalue)
    assert res.p != pytest.approx(student.pvalue)


def test_welch_vectorised_over_blocks_and_degenerate():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(6, 3)), rng.normal(1, 2, size=(7, 3))
    res = st.welch_test(a, b)
    for k in range(3):
        assert res.p[k] == pytest.approx(st.welch_test(a[:, k], b[:, k]).p)
    assert math.isnan(st.welch_test([1.0], [2.0, 3.0]).p)
    assert math.isnan(st.welch_test([1.0, 1.0], [1.0, 1.0]).p)


def test_blockwise_and_whole_run_welch():
    rng = np.random.default_rng(2)
    a = rng.normal(0, 1, size=(5, 250))
    b = rng.normal(0.5, 1, size=(6, 250))
    res = st.blockwise_welch(a, b, block=100)
    assert res.p.shape == (2,)  # the incomplete trailing block is dropped
    for k in range(2):
        ref = scipy.stats.ttest_ind(
            a[:, k * 100 : (k + 1) * 100].mean(1), b[:, k * 100 : (k + 1) * 100].mean(1), equal_var=False
        )
        assert res.p[k] == pytest.approx(ref.pvalue)
    whole = st.whole_run_welch(a, b)
    assert whole.p == pytest.approx(scipy.stats.ttest_ind(a.mean(1), b.mean(1), equal_var=False).pvalue)


# ------------------------------------------------------------------------------- IQM


def test_iqm_by_hand():
    # n=8: int(0.25*8)=2 cut from each end -> [3, 4, 5, 6]
    assert st.iqm([100.0, 1, 7, 2, 6, 3, 5, 4]) == pytest.approx(4.5)
    # n=10: int(2.5)=2 cut from each end -> [3..8]
    assert st.iqm([-50.0, 1, 3, 4, 5, 6, 7, 8, 9, 1000]) == pytest.approx((3 + 4 + 5 + 6 + 7 + 8) / 6)
    x = np.random.default_rng(0).normal(size=37)
    assert st.iqm(x) == pytest.approx(scipy.stats.trim_mean(x, 0.25))


# ---------------------------------------------------------- probability of improvement


def test_probability_of_improvement_by_hand():
    # pairs (x, y): 3>1, 3<4, 4>1, 4=4 (half), 5>1, 5>4  ->  (1+0+1+0.5+1+1) / 6
    assert st.probability_of_improvement([3, 4, 5], [1, 4]) == pytest.approx(4.5 / 6)
    assert st.probability_of_improvement([1, 4], [3, 4, 5]) == pytest.approx(1.5 / 6)
    assert st.probability_of_improvement([1, 2, 3], [2, 2]) == pytest.approx(0.5)
    assert st.probability_of_improvement([10, 11], [1, 2, 3]) == 1.0


@settings(max_examples=40, deadline=None)
@given(
    hs.lists(hs.integers(-5, 5), min_size=1, max_size=8),
    hs.lists(hs.integers(-5, 5), min_size=1, max_size=8),
)
def test_probability_of_improvement_counts_pairs(x, y):
    wins = sum((xi > yi) + 0.5 * (xi == yi) for xi in x for yi in y)
    assert st.probability_of_improvement(x, y) == pytest.approx(wins / (len(x) * len(y)))


# ------------------------------------------------------------------------ bootstrap CI


def test_bootstrap_ci_equals_scipy():
    x = np.random.default_rng(3).normal(size=20)
    lo, hi = st.bootstrap_ci([x], "mean", n_resamples=500, seed=7)
    ref = scipy.stats.bootstrap(
        (x,), np.mean, n_resamples=500, method="percentile", **{st._RNG_KW: np.random.default_rng(7)}
    ).confidence_interval
    assert (lo, hi) == pytest.approx((ref.low, ref.high))
    lo_i, hi_i = st.bootstrap_ci(x, "iqm", n_resamples=500, seed=7)
    assert lo_i < st.iqm(x) < hi_i


def test_bootstrap_ci_coverage_of_the_mean():
    rng = np.random.default_rng(12345)
    covered = 0
    reps = 200
    for i in range(reps):
        x = rng.normal(5.0, 2.0, size=30)
        lo, hi = st.bootstrap_ci([x], "mean", n_resamples=200, seed=i)
        covered += lo <= 5.0 <= hi
    assert 0.88 <= covered / reps <= 0.99


def test_bootstrap_is_stratified_by_task():
    # resampling within tasks keeps each task's mean fixed when each task is constant
    zeros, ones = np.zeros(5), np.ones(5)
    assert st.bootstrap_ci([zeros, ones], "mean", n_resamples=300) == pytest.approx((0.5, 0.5))
    # pooled IQM of 4 zeros and 4 tens is always mean([0, 0, 10, 10]) = 5
    assert st.bootstrap_ci([np.zeros(4), np.full(4, 10.0)], "iqm", n_resamples=300) == pytest.approx((5.0, 5.0))
    # tasks are resampled independently of each other, so they may differ in size
    lo, hi = st.bootstrap_ci([np.arange(5.0), np.arange(8.0)], "mean", n_resamples=300)
    assert lo < (2.0 + 3.5) / 2 < hi
    # a task with one run has no bootstrap distribution
    assert all(math.isnan(v) for v in st.bootstrap_ci([np.ones(1)], "mean"))
    with pytest.raises(ValueError, match="unknown statistic"):
        st.bootstrap_ci([zeros], "median")


def test_bootstrap_diff_ci():
    rng = np.random.default_rng(4)
    x, y = rng.normal(50, 5, size=20), rng.normal(0, 5, size=20)
    lo, hi = st.bootstrap_diff_ci(x, y, n_resamples=500)
    assert 40 < lo < x.mean() - y.mean() < hi < 60
    lo0, hi0 = st.bootstrap_diff_ci(y, rng.normal(0, 5, size=13), n_resamples=500)
    assert lo0 < 0 < hi0


# ------------------------------------------------------------------- per-curve metrics


def test_block_means():
    np.testing.assert_allclose(st.block_means(np.arange(250.0), 100), [49.5, 149.5])
    two = np.stack([np.arange(6.0), np.arange(6.0) * 2])
    np.testing.assert_allclose(st.block_means(two, 3), [[1.0, 4.0], [2.0, 8.0]])
    assert st.block_means(np.arange(50.0), 100).shape == (0,)


def test_running_mean_matches_pandas():
    x = np.random.default_rng(5).normal(size=57)
    ref = pd.Series(x).rolling(10, min_periods=1).mean().to_numpy()
    np.testing.assert_allclose(st.running_mean(x, 10), ref)
    full = st.running_mean(x, 10, min_periods=10)
    assert np.isnan(full[:9]).all()
    np.testing.assert_allclose(full[9:], ref[9:])


def test_episodes_to_threshold():
    curve = np.r_[np.zeros(50), np.ones(200)]
    # window ending at episode index i holds i-49 ones: mean 0.5 first at i=99 -> 100 episodes
    assert st.episodes_to_threshold(curve, 0.5, window=100) == 100
    assert st.episodes_to_threshold(curve, 1.0, window=100) == 150
    assert st.episodes_to_threshold(curve, 1.5, window=100) == math.inf
    assert st.episodes_to_threshold(np.ones(99), 0.5, window=100) == math.inf
    assert st.episodes_to_threshold([0, 5, 5], 5, window=2) == 3


def test_auc_and_final_performance():
    curve = np.r_[np.zeros(100), np.full(100, 10.0)]
    assert st.area_under_curve(curve) == pytest.approx(5.0)
    assert st.area_under_curve(curve, low=0.0, high=10.0) == pytest.approx(0.5)
    assert st.final_performance(curve, last=100) == pytest.approx(10.0)
    assert st.final_performance(curve, last=150) == pytest.approx(1000 / 150)
    assert st.final_performance(np.ones(20), last=100) == pytest.approx(1.0)
    np.testing.assert_allclose(st.area_under_curve(np.stack([curve, 2 * curve])), [5.0, 10.0])
    with pytest.raises(ValueError):
        st.area_under_curve(curve, low=0.0)


def test_cohens_d_by_hand():
    # means 2.5 and 6; pooled var = (3 * 5/3 + 4 * 10) / 7 = 45/7
    assert st.cohens_d(A, B) == pytest.approx(-3.5 / math.sqrt(45 / 7))
    assert math.isnan(st.cohens_d([1.0], B))
