"""Statistics for comparing learning curves across seeds and conditions.

Everything here is a thin, documented wrapper around scipy; nothing that scipy
already implements is re-implemented.

Robust aggregates and confidence intervals follow Agarwal et al. (2021), *Deep
Reinforcement Learning at the Edge of the Statistical Precipice* (NeurIPS; the
``rliable`` library):

* :func:`iqm` -- interquartile mean, ``scipy.stats.trim_mean(x, 0.25)`` (the
  mean of the middle 50 % of the runs; rliable's ``aggregate_iqm``).
* :func:`bootstrap_ci` -- stratified percentile bootstrap: every task (or
  condition) is passed to ``scipy.stats.bootstrap`` as its own sample, so runs
  are resampled *within* each task, never across tasks.
* :func:`probability_of_improvement` -- P(X > Y) + 0.5 P(X = Y), i.e. the
  Mann-Whitney U statistic divided by n*m (rliable's
  ``probability_of_improvement`` for a single task).

The significance test follows the statistics paragraph of the paper
(Introspective RL, §4): "The results of all curves have passed a t-test, in
which every 100 running results was averaged to be one sample and 30 samples
were involved in the test. The t-test was conducted every hundredth step".
The wording is ambiguous; the reading implemented here is:

* each *seed* (independent run) is one sample -- 30 seeds in the paper;
* each seed's per-episode returns are averaged over consecutive, non-overlapping
  100-episode blocks (:func:`block_means`);
* at every block k ("every hundredth step", steps = episodes) the per-seed
  block-k means of the two conditions are compared with Welch's unequal-variance
  t-test (:func:`welch_test`, :func:`blockwise_welch`).

In addition :func:`whole_run_welch` tests the whole-run mean per seed (one
number per seed, i.e. the per-seed :func:`area_under_curve`), which gives a
single p-value per comparison. No multiple-comparison correction is applied
across blocks; under the null hypothesis about 5 % of blocks are expected to be
"significant" at p < 0.05.

Effect sizes: the difference of the means (in the metric's units, e.g. return)
with a stratified bootstrap CI (:func:`bootstrap_diff_ci`) is the primary
effect; the standardised effect is Cohen's d with the pooled standard deviation
(:func:`cohens_d`).
"""

from __future__ import annotations

import inspect
import warnings
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
import scipy.stats

__all__ = [
    "WelchResult",
    "area_under_curve",
    "block_means",
    "blockwise_welch",
    "bootstrap_ci",
    "bootstrap_diff_ci",
    "cohens_d",
    "episodes_to_threshold",
    "final_performance",
    "iqm",
    "probability_of_improvement",
    "running_mean",
    "welch_test",
    "whole_run_welch",
]

# scipy >= 1.15 takes ``rng``; older releases only ``random_state``.
_RNG_KW = "rng" if "rng" in inspect.signature(scipy.stats.bootstrap).parameters else "random_state"


class WelchResult(NamedTuple):
    """Result of Welch's t-test: statistic, two-sided p-value and Welch-Satterthwaite df."""

    t: np.ndarray | float
    p: np.ndarray | float
    df: np.ndarray | float


# --------------------------------------------------------------------------- aggregates


def iqm(x, axis=None) -> float | np.ndarray:
    """Interquartile mean: ``scipy.stats.trim_mean(x, 0.25)`` (Agarwal et al., 2021).

    ``int(0.25 * n)`` values are cut from each end of the sorted data and the rest is
    averaged. With ``axis=None`` the input is flattened (pooled over everything).
    """
    return scipy.stats.trim_mean(np.asarray(x, dtype=float), 0.25, axis=axis)


def _pooled_iqm(*samples, axis=-1):
    return scipy.stats.trim_mean(np.concatenate(samples, axis=axis), 0.25, axis=axis)


def _mean_of_task_means(*samples, axis=-1):
    return np.mean([np.mean(s, axis=axis) for s in samples], axis=0)


_STATISTICS: dict[str, Callable] = {"iqm": _pooled_iqm, "mean": _mean_of_task_means}


def bootstrap_ci(
    samples_per_task: Sequence[np.ndarray] | np.ndarray,
    statistic: str | Callable = "iqm",
    n_resamples: int = 2000,
    confidence: float = 0.95,
    seed: int | None = 0,
) -> tuple[float, float]:
    """Stratified percentile-bootstrap confidence interval (Agarwal et al., 2021).

    ``samples_per_task`` is a list with one 1-D array per task (for one task, a list of
    one array, or just the array); each array holds one score per run (seed). Each task
    is passed to ``scipy.stats.bootstrap(..., method="percentile", paired=False)`` as its
    own sample, so runs are resampled with replacement *within* each task (stratified).

    ``statistic`` aggregates the resampled tasks into one number:

    * ``"iqm"`` (default): IQM of the scores of all tasks pooled together (rliable's
      ``aggregate_iqm``; for one task, the IQM of its runs);
    * ``"mean"``: the mean over tasks of each task's mean over runs (rliable's
      ``aggregate_mean``; equals the pooled mean when every task has the same number of
      runs);
    * a callable ``f(*samples, axis=-1)`` in ``scipy.stats.bootstrap``'s convention.

    Returns ``(low, high)``; ``(nan, nan)`` when a task has fewer than two runs.
    """
    if isinstance(samples_per_task, np.ndarray) and samples_per_task.ndim == 1:
        samples_per_task = [samples_per_task]
    samples = [np.asarray(s, dtype=float).ravel() for s in samples_per_task]
    if not samples or any(s.size < 2 for s in samples):
        return (float("nan"), float("nan"))
    if isinstance(statistic, str):
        try:
            fn = _STATISTICS[statistic]
        except KeyError:
            raise ValueError(f"unknown statistic {statistic!r}; use one of {sorted(_STATISTICS)}") from None
        vectorized = True
    else:
        fn, vectorized = statistic, None
    res = scipy.stats.bootstrap(
        samples,
        fn,
        n_resamples=n_resamples,
        confidence_level=confidence,
        method="percentile",
        paired=False,
        vectorized=vectorized,
        **{_RNG_KW: np.random.default_rng(seed)},
    )
    return (float(res.confidence_interval.low), float(res.confidence_interval.high))


def bootstrap_diff_ci(
    x,
    y,
    statistic: Callable = np.mean,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    seed: int | None = 0,
) -> tuple[float, float]:
    """Percentile-bootstrap CI of ``statistic(x) - statistic(y)``, stratified by condition.

    ``x`` and ``y`` (one score per seed) are independent samples: each is resampled with
    replacement on its own (``scipy.stats.bootstrap(paired=False)``).
    ``statistic`` must accept an ``axis`` keyword (``np.mean``, :func:`iqm`, ...).
    Returns ``(nan, nan)`` when either side has fewer than two seeds.
    """
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if x.size < 2 or y.size < 2:
        return (float("nan"), float("nan"))

    def diff(a, b, axis=-1):
        return statistic(a, axis=axis) - statistic(b, axis=axis)

    res = scipy.stats.bootstrap(
        (x, y),
        diff,
        n_resamples=n_resamples,
        confidence_level=confidence,
        method="percentile",
        paired=False,
        vectorized=True,
        **{_RNG_KW: np.random.default_rng(seed)},
    )
    return (float(res.confidence_interval.low), float(res.confidence_interval.high))


def probability_of_improvement(x, y) -> float:
    """P(X > Y) + 0.5 P(X = Y) for independent draws X from ``x`` and Y from ``y``.

    Computed as the Mann-Whitney U statistic of ``x`` (``scipy.stats.mannwhitneyu``)
    divided by ``len(x) * len(y)``; this is the single-task probability of improvement
    of Agarwal et al. (2021). 0.5 means no stochastic dominance either way.
    """
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if x.size == 0 or y.size == 0:
        return float("nan")
    u = scipy.stats.mannwhitneyu(x, y, alternative="two-sided").statistic
    return float(u) / (x.size * y.size)


def cohens_d(x, y) -> float:
    """Cohen's d = (mean(x) - mean(y)) / s_pooled.

    ``s_pooled = sqrt(((n_x - 1) s_x^2 + (n_y - 1) s_y^2) / (n_x + n_y - 2))`` with the
    unbiased (ddof=1) sample variances. NaN when it is undefined (fewer than two
    observations on a side, or both sides constant).
    """
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    nx, ny = x.size, y.size
    if nx < 2 or ny < 2:
        return float("nan")
    pooled = ((nx - 1) * x.var(ddof=1) + (ny - 1) * y.var(ddof=1)) / (nx + ny - 2)
    if pooled == 0:
        return float("nan")
    return float((x.mean() - y.mean()) / np.sqrt(pooled))


# ------------------------------------------------------------------ per-curve metrics


def running_mean(curve, window: int = 100, min_periods: int | None = 1) -> np.ndarray:
    """Trailing running mean over the last ``window`` episodes along the last axis.

    Entry i averages episodes ``max(0, i - window + 1) .. i``. The first ``window - 1``
    entries average the episodes available so far when they number at least
    ``min_periods`` (default 1: always) and are NaN otherwise (``min_periods=window``
    gives full windows only).
    """
    a = np.asarray(curve, dtype=float)
    if window < 1:
        raise ValueError("window must be >= 1")
    n = a.shape[-1]
    csum = np.cumsum(a, axis=-1)
    out = np.empty_like(csum)
    w = min(window, n)
    out[..., :w] = csum[..., :w]
    if n > window:
        out[..., window:] = csum[..., window:] - csum[..., :-window]
    counts = np.minimum(np.arange(1, n + 1), window)
    out = out / counts
    if min_periods is not None and min_periods > 1:
        out[..., counts < min_periods] = np.nan
    return out


def block_means(curve, block: int = 100) -> np.ndarray:
    """Means over consecutive, non-overlapping blocks of ``block`` episodes (last axis).

    ``curve`` is ``[n_episodes]`` or ``[n_seeds, n_episodes]``; the result is
    ``[n_blocks]`` or ``[n_seeds, n_blocks]`` with ``n_blocks = n_episodes // block``:
    block k covers episodes ``k*block .. (k+1)*block - 1``; an incomplete trailing block
    is dropped.
    """
    a = np.asarray(curve, dtype=float)
    if block < 1:
        raise ValueError("block must be >= 1")
    n_blocks = a.shape[-1] // block
    a = a[..., : n_blocks * block]
    return a.reshape(*a.shape[:-1], n_blocks, block).mean(axis=-1)


def final_performance(curve, last: int = 100) -> np.ndarray | float:
    """Mean of the last ``last`` episodes (all episodes if there are fewer), last axis."""
    a = np.asarray(curve, dtype=float)
    return a[..., -last:].mean(axis=-1)


def area_under_curve(curve, low: float | None = None, high: float | None = None):
    """Normalised area under the learning curve: the mean over episodes (last axis).

    This is the rectangle-rule area divided by the number of episodes, so it is in the
    metric's units and comparable across run lengths; it equals the whole-run mean
    return. With ``low`` and ``high`` (e.g. the random and the maximum return) it is
    further min-max normalised to ``(mean - low) / (high - low)``.
    """
    m = np.asarray(curve, dtype=float).mean(axis=-1)
    if low is not None or high is not None:
        if low is None or high is None or high == low:
            raise ValueError("area_under_curve needs both low and high, with high != low")
        m = (m - low) / (high - low)
    return m


def episodes_to_threshold(curve, threshold: float, window: int = 100) -> float:
    """Number of episodes until the running mean over ``window`` episodes reaches ``threshold``.

    Returns ``i + 1`` for the first episode index i (0-based) such that
    ``mean(curve[i - window + 1 : i + 1]) >= threshold``; only full windows count, so the
    result is at least ``window``. Returns ``inf`` when the threshold is never reached
    (including curves shorter than ``window``), so medians over seeds stay defined and
    "never" sorts last.
    """
    a = np.asarray(curve, dtype=float).ravel()
    if a.size < window:
        return float("inf")
    rm = running_mean(a, window)[window - 1 :]
    hits = np.flatnonzero(rm >= threshold)
    if hits.size == 0:
        return float("inf")
    return float(hits[0] + window)


# ------------------------------------------------------------------------------ tests


def welch_test(a, b, axis: int = 0) -> WelchResult:
    """Welch's unequal-variance two-sample t-test, ``scipy.stats.ttest_ind(equal_var=False)``.

    ``a`` is ``[n_a]`` or ``[n_a, K]`` and ``b`` is ``[n_b]`` or ``[n_b, K]``: samples (seeds)
    along ``axis``; with a second dimension one test per column is done (vectorised), e.g.
    one test per 100-episode block. Two-sided p-values; NaN where a test is undefined
    (fewer than two samples on a side, or zero variance on both sides).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = scipy.stats.ttest_ind(a, b, axis=axis, equal_var=False)
    t, p, df = (np.asarray(v, dtype=float) for v in (res.statistic, res.pvalue, res.df))
    df = np.where(np.isnan(p), np.nan, df)
    if t.ndim == 0:
        return WelchResult(float(t), float(p), float(df))
    return WelchResult(t, p, df)


def blockwise_welch(a_curves, b_curves, block: int = 100) -> WelchResult:
    """The paper's test "every hundredth step" (reading documented in the module docstring).

    ``a_curves`` ``[n_a seeds, n_episodes]`` and ``b_curves`` ``[n_b seeds, n_episodes]``
    (same number of episodes): each seed's curve is reduced to :func:`block_means`, then
    for every block k the per-seed block-k means of the two conditions are compared with
    :func:`welch_test`. Returns arrays of length ``n_episodes // block``.
    """
    a = block_means(np.atleast_2d(a_curves), block)
    b = block_means(np.atleast_2d(b_curves), block)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"curves have different numbers of blocks: {a.shape[1]} vs {b.shape[1]}")
    return welch_test(a, b, axis=0)


def whole_run_welch(a_curves, b_curves) -> WelchResult:
    """Welch's t-test on the whole-run mean of each seed (one number per seed)."""
    return welch_test(area_under_curve(np.atleast_2d(a_curves)), area_under_curve(np.atleast_2d(b_curves)))
