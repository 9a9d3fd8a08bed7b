"""Reporting a sweep: the learning curves, the figure titles, and the ``analyze`` command line
that writes the tidy table, the summaries and the figures (:mod:`introspective_dqn.analyze`)."""

from __future__ import annotations

import argparse
import re
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from introspective_dqn.analysis import plots
from introspective_dqn.analysis import stats as st
from introspective_dqn.analysis.errors import AnalysisError, one_line, warn
from introspective_dqn.analysis.summary import (
    choose_baseline,
    first_episodes,
    ordered_conditions,
    run_matrix,
    summarize,
    summary_markdown,
    truncate_common,
)
from introspective_dqn.analysis.sweep import METRICS, condition_names, load_sweep

# --------------------------------------------------------------------------- plotting


def plot_curves(
    df: pd.DataFrame,
    metric: str = "return",
    x: str = "episodes",
    smooth: int = 100,
    baseline: str | None = None,
    confidence: float = 0.95,
    n_resamples: int = 1000,
    seed: int = 0,
    n_points: int = 500,
    title: str | None = None,
    ax=None,
    quiet: bool = True,
):
    """Learning curves, mean over seeds with bootstrap CI bands, one line per condition.

    The legend shows each condition's display name (the table's ``name`` column, if any).

    ``x="episodes"``: per condition on its common episode count (:func:`truncate_common`).
    ``x="env_steps"``: each seed's (untruncated) smoothed curve interpolated onto the env-step
    range covered by all seeds of the condition. Smoothing: trailing running mean over
    ``smooth`` episodes (``1`` = none). Returns the matplotlib Figure (drawn on ``ax`` if given).
    """
    if x not in ("episodes", "env_steps"):
        raise ValueError("x must be 'episodes' or 'env_steps'")
    data = df.dropna(subset=[metric])
    base = choose_baseline(data["condition"], baseline, df.attrs.get("constant_overrides", ())) if len(data) else None
    conds = ordered_conditions(data["condition"], base)
    names = condition_names(data) if len(data) else {}
    curves = {}
    if x == "episodes":
        trunc = truncate_common(data, quiet=quiet)
        for c in conds:
            values = st.running_mean(run_matrix(trunc, c, metric)[1], smooth)
            curves[names[c]] = (np.arange(1, values.shape[1] + 1), values)
        xlabel = "episode"
    else:
        for c in conds:
            sub = data[data["condition"] == c].sort_values(["seed", "episode"])
            xs, ys = [], []
            for _, g in sub.groupby("seed", sort=True):
                xs.append(g["env_steps"].to_numpy(dtype=float))
                ys.append(st.running_mean(g[metric].to_numpy(dtype=float), smooth))
            grid, values = plots.interp_to_grid(xs, ys, n_points)
            if grid.size == 0:
                warn(f"condition {c!r}: seeds' env-step ranges do not overlap; not plotted")
            curves[names[c]] = (grid, values)
        xlabel = "environment steps"
    if ax is None:
        fig = plots.new_figure()
        ax = fig.axes[0]
    else:
        fig = ax.figure
    smooth_txt = f", running mean over {smooth} episodes" if smooth > 1 else ""
    plots.draw_curves(
        ax, curves, confidence, n_resamples, seed, xlabel=xlabel,
        ylabel=f"{metric}{smooth_txt}", title=title,
    )
    return fig


# -------------------------------------------------------------------------------- CLI


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m introspective_dqn.analyze",
        description="Summarise and plot Hydra sweeps of introspective-dqn training runs.",
    )
    p.add_argument("sweep_dirs", nargs="+", metavar="SWEEP_DIR", help="multirun, run, or any folder tree of jobs")
    p.add_argument("--baseline", metavar="KEY=VALUE[,...]",
                   help="baseline condition: the one whose overrides include these (default: the one with "
                        "shaping=none or experiment/condition=plain)")
    p.add_argument("--out", help="output folder (default: FIRST_SWEEP_DIR/analysis)")
    p.add_argument("--metric", choices=METRICS, default="return")
    p.add_argument("--threshold", type=float, help="report episodes until the running mean reaches this")
    p.add_argument("--window", type=int, default=100, help="running-mean window for --threshold (100)")
    p.add_argument("--episodes", type=int, metavar="N",
                   help="use only each run's first N episodes (conditions compared at one budget)")
    p.add_argument("--block", type=int, default=100, help="episodes per t-test block (100)")
    p.add_argument("--last", type=int, default=100, help="episodes averaged for final performance (100)")
    p.add_argument("--smooth", type=int, default=100, help="running-mean window of the plotted curves (100)")
    p.add_argument("--ignore", action="append", default=[], metavar="KEY",
                   help="override key (fnmatch pattern) to leave out of condition labels; repeatable")
    p.add_argument("--keep-constant", action="store_true",
                   help="keep overrides that every job shares in the condition labels")
    p.add_argument("--x", choices=("episodes", "env_steps", "both"), default="both", help="curve x-axis")
    p.add_argument("--figure", help="draw all sweeps into one figure with this name")
    p.add_argument("--n-boot", type=int, default=2000, help="bootstrap resamples (2000)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap RNG seed")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def figure_title(df: pd.DataFrame, baseline: str | None = None, presets: dict | None = None) -> str:
    """The study that the rows of ``df`` show, for a figure's title: the preset
    (``experiment=NAME``) that every job of ``df`` was run with, else its conditions' display
    names in the legend's order (the ``baseline`` label first if ``df`` has it, else the one
    :func:`choose_baseline` picks), joined by " vs ".  ``presets`` maps ``(sweep, job)`` to a
    job's preset (default ``df.attrs["presets"]``, from :func:`load_sweep`)."""
    presets = df.attrs.get("presets", {}) if presets is None else presets
    found = {presets.get(k) for k in df[["sweep", "job"]].drop_duplicates().itertuples(index=False, name=None)}
    if len(found) == 1 and None not in found:
        return found.pop()
    if baseline not in set(df["condition"]):
        baseline = choose_baseline(df["condition"])
    names = condition_names(df)
    return " vs ".join(names[c] for c in ordered_conditions(df["condition"], baseline))


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", text).strip("_") or "sweep"


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"analyze: warning: {one_line(message)}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns 0, or raises ``SystemExit(2)`` after a one-line error."""
    import matplotlib

    matplotlib.use("Agg")
    args = _parser().parse_args(argv)
    old_show = warnings.showwarning
    warnings.showwarning = _show_warning
    try:
        return _run(args)
    except AnalysisError as e:
        print(f"analyze: error: {one_line(e)}", file=sys.stderr)
        raise SystemExit(2) from None
    finally:
        warnings.showwarning = old_show


def _run(args: argparse.Namespace) -> int:
    for flag in ("block", "last", "window", "smooth", "n_boot"):
        if getattr(args, flag) < 1:
            raise AnalysisError(f"--{flag.replace('_', '-')} must be >= 1")
    if args.episodes is not None and args.episodes < 1:
        raise AnalysisError("--episodes must be >= 1")
    for d in args.sweep_dirs:
        if not Path(d).is_dir():
            raise AnalysisError(f"{d}: not a directory")
    out = Path(args.out) if args.out else Path(args.sweep_dirs[0]) / "analysis"
    if out.exists() and not out.is_dir():
        raise AnalysisError(f"--out {out}: exists and is not a directory")

    df = load_sweep(args.sweep_dirs, ignore=args.ignore, metric=args.metric,
                    progress=not args.no_progress, exclude=out, drop_constant=not args.keep_constant)
    if args.episodes is not None:
        df = first_episodes(df, args.episodes)
    # fail before writing anything
    base = choose_baseline(df["condition"], args.baseline, df.attrs["constant_overrides"])
    summary = summarize(
        df, baseline=base, metric=args.metric, block=args.block, last=args.last,
        threshold=args.threshold, window=args.window, n_resamples=args.n_boot, seed=args.seed,
    )

    out.mkdir(parents=True, exist_ok=True)
    written = []
    df.to_csv(out / "tidy.csv", index=False)
    written.append(out / "tidy.csv")
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        pass
    else:
        df.to_parquet(out / "tidy.parquet", index=False)
        written.append(out / "tidy.parquet")
    summary.to_csv(out / "summary.csv", index=False)
    md = summary_markdown(summary)
    (out / "summary.md").write_text(md)
    written += [out / "summary.csv", out / "summary.md"]

    if args.figure:
        groups = [(_safe_name(args.figure), args.figure, df)]
    else:
        groups, used = [], set()
        for sweep, g in df.groupby("sweep", sort=False):
            name = _safe_name(Path(sweep).resolve().name)
            while name in used:
                name += "_"
            used.add(name)
            groups.append((name, figure_title(g, base, df.attrs.get("presets", {})), g))
    xs = ("episodes", "env_steps") if args.x == "both" else (args.x,)
    for name, title, g in groups:
        for x in xs:
            # a sweep without the baseline condition still gets its figure
            fig = plot_curves(g, metric=args.metric, x=x, smooth=args.smooth,
                              baseline=base if (g["condition"] == base).any() else None,
                              n_resamples=min(args.n_boot, 1000), seed=args.seed, title=title)
            for ext in ("png", "pdf"):
                path = out / f"curves_{name}_{x}.{ext}"
                fig.savefig(path, dpi=150)
                written.append(path)
    print(md)
    print("wrote: " + ", ".join(str(p) for p in written))
    return 0
