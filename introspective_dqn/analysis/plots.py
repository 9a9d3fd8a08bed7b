"""Learning-curve plotting helpers (numpy / matplotlib level).

The pandas-facing entry point is :func:`introspective_dqn.analyze.plot_curves`, which
turns a tidy table into per-condition ``[n_seeds, n_points]`` arrays and calls
:func:`draw_curves`.

* Curves are smoothed per seed with a trailing running mean over ``smooth`` episodes
  (:func:`introspective_dqn.analysis.stats.running_mean`, partial windows at the start).
* The line is the mean over seeds; the band is a 95 % percentile-bootstrap CI of that
  mean, resampling *seeds* with replacement (Agarwal et al., 2021). The bootstrap is
  vectorised: a resample is a multinomial weight vector over seeds, so all resamples of
  all x-positions are one matrix product (:func:`bootstrap_band`).
* For an env-step x-axis every seed's smoothed per-episode curve is linearly
  interpolated (:func:`interp_to_grid`) onto a common grid spanning the env-step range
  covered by *all* seeds of the condition.

Figures are built with :class:`matplotlib.figure.Figure` (no pyplot state), so this
works with the Agg backend in scripts and displays inline in notebooks.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure

__all__ = ["bootstrap_band", "draw_curves", "interp_to_grid", "new_figure"]


def bootstrap_band(
    curves,
    confidence: float = 0.95,
    n_resamples: int = 1000,
    seed: int | None = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds and its percentile-bootstrap CI at every x-position.

    ``curves`` is ``[n_seeds, n_points]``. Seeds are resampled with replacement
    ``n_resamples`` times; resample b is represented by multinomial counts ``w_b`` over the
    seeds, and its mean curve is ``w_b @ curves / n_seeds`` -- one ``[n_resamples, n_points]``
    matrix product instead of a Python loop. Returns ``(mean, low, high)``; with a single
    seed the band collapses onto the mean.
    """
    c = np.atleast_2d(np.asarray(curves, dtype=float))
    n = c.shape[0]
    mean = c.mean(axis=0)
    if n < 2:
        return mean, mean.copy(), mean.copy()
    rng = np.random.default_rng(seed)
    weights = rng.multinomial(n, np.full(n, 1.0 / n), size=n_resamples) / n  # [B, n]
    boot = weights @ c  # [B, n_points]
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(boot, [alpha, 1.0 - alpha], axis=0)
    return mean, low, high


def interp_to_grid(
    xs: list[np.ndarray], ys: list[np.ndarray], n_points: int = 500
) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate several ``(x, y)`` curves (x increasing) onto one common grid.

    The grid runs from the largest first x to the smallest last x -- the range covered by
    every curve -- in ``n_points`` evenly spaced points, so nothing is extrapolated.
    Returns ``(grid, values [n_curves, n_points])``; an empty grid when the ranges do not
    overlap.
    """
    lo = max(float(x[0]) for x in xs)
    hi = min(float(x[-1]) for x in xs)
    if not hi >= lo:
        return np.empty(0), np.empty((len(xs), 0))
    grid = np.linspace(lo, hi, n_points) if hi > lo else np.array([lo])
    values = np.stack([np.interp(grid, x, y) for x, y in zip(xs, ys, strict=True)])
    return grid, values


def new_figure(figsize=(7.0, 4.2)) -> Figure:
    """A pyplot-free figure with one axes."""
    fig = Figure(figsize=figsize, layout="constrained")
    fig.add_subplot(1, 1, 1)
    return fig


def draw_curves(
    ax,
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    confidence: float = 0.95,
    n_resamples: int = 1000,
    seed: int | None = 0,
    xlabel: str = "episode",
    ylabel: str = "return",
    title: str | None = None,
) -> None:
    """Draw mean ± bootstrap-CI bands, one per condition.

    ``curves`` maps a condition label to ``(x [n_points], values [n_seeds, n_points])``,
    already smoothed and aligned.
    """
    for label, (x, values) in curves.items():
        if len(x) == 0:
            continue
        mean, low, high = bootstrap_band(values, confidence, n_resamples, seed)
        n = np.atleast_2d(values).shape[0]
        (line,) = ax.plot(x, mean, lw=1.5, label=f"{label} (n={n})")
        ax.fill_between(x, low, high, color=line.get_color(), alpha=0.25, lw=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    if curves:
        ax.legend(fontsize=8, loc="best")
