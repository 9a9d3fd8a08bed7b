"""Summarising a sweep: runs cut to common lengths, the baseline chosen, and the statistics of
every condition against it (see :mod:`introspective_dqn.analyze`, "Truncation", "Baseline" and
"Statistics"; the formulas are :mod:`introspective_dqn.analysis.stats`')."""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
import pandas as pd

from introspective_dqn.analysis import stats as st
from introspective_dqn.analysis.conditions import kept_overrides, label_pairs, split_label
from introspective_dqn.analysis.errors import AnalysisError, warn
from introspective_dqn.analysis.sweep import condition_names

# ------------------------------------------------------------------------- reshaping


def _seed_sizes(df: pd.DataFrame) -> pd.DataFrame:
    sizes = df.groupby(["condition", "seed"]).size().rename("n").reset_index()
    return sizes.groupby("condition")["n"].agg(["count", "min", "max"])


def truncate_common(df: pd.DataFrame, quiet: bool = False) -> pd.DataFrame:
    """Cut every run of a condition to that condition's smallest episode count.

    Adds ``idx``, the 0-based episode position within the run (row order after sorting by
    episode). Warns (unless ``quiet``) for every condition whose seeds differ in length.
    """
    df = df.sort_values(["condition", "seed", "episode"], kind="stable").copy()
    df["idx"] = df.groupby(["condition", "seed"]).cumcount()
    sizes = _seed_sizes(df)
    if not quiet:
        for cond, r in sizes[sizes["min"] != sizes["max"]].iterrows():
            warn(
                f"condition {cond!r}: seeds have {r['min']}..{r['max']} episodes; "
                f"truncating all {r['count']} seeds to {r['min']}"
            )
    n_common = df["condition"].map(sizes["min"])
    return df[df["idx"] < n_common].reset_index(drop=True)


def first_episodes(df: pd.DataFrame, n: int) -> pd.DataFrame:
    """Each run's (condition and seed's) first ``n`` episodes, in episode order (``--episodes``)."""
    df = df.sort_values(["condition", "seed", "episode"], kind="stable")
    return df[df.groupby(["condition", "seed"]).cumcount() < n].reset_index(drop=True)


def run_matrix(df: pd.DataFrame, condition: str, column: str = "return", n: int | None = None):
    """``(seeds, values [n_seeds, n_episodes])`` of one condition of a :func:`truncate_common` table.

    ``n`` cuts further to the first ``n`` episodes.
    """
    sub = df[df["condition"] == condition]
    if sub.empty:
        raise AnalysisError(f"condition {condition!r} not in the data")
    wide = sub.pivot(index="seed", columns="idx", values=column).sort_index()
    values = wide.to_numpy(dtype=float)
    if n is not None:
        values = values[:, :n]
    return wide.index.to_numpy(), values


def ordered_conditions(conditions: Iterable[str], baseline: str | None) -> list[str]:
    conds = sorted(set(conditions))
    if baseline in conds:
        conds.remove(baseline)
        conds.insert(0, baseline)
    return conds


def _unshaped(label: str) -> bool:
    pairs = label_pairs(label)
    return "shaping=none" in pairs or "experiment/condition=plain" in pairs


def choose_baseline(
    conditions: Iterable[str], baseline: str | None = None, constant: Iterable[str] = ()
) -> str:
    """The baseline condition label.

    Given ``baseline`` (``key=value[,key=value...]``): a label equal to it, or else the
    one condition whose overrides include all of its pairs (any order; pairs listed in
    ``constant``, the overrides every job shares, are not needed in the label). No match,
    or several, is an :class:`AnalysisError` naming the conditions. Otherwise: the unique
    condition with ``shaping=none`` (or ``experiment/condition=plain``), or failing that
    the first label alphabetically.
    """
    conds = sorted(set(conditions))
    if not conds:
        raise AnalysisError("no conditions in the data")
    if baseline is not None:
        if baseline in conds:
            return baseline
        want = frozenset(kept_overrides(split_label(baseline), ())) - frozenset(constant)
        matches = [c for c in conds if want <= label_pairs(c)]
        if len(matches) == 1:
            return matches[0]
        if matches:
            raise AnalysisError(
                f"baseline {baseline!r} matches {len(matches)} conditions: {' | '.join(matches)}; "
                "add key=value pairs to pick one"
            )
        raise AnalysisError(f"baseline {baseline!r} not found; conditions are: {' | '.join(conds)}")
    none = [c for c in conds if _unshaped(c)]
    return none[0] if len(none) == 1 else conds[0]


# ------------------------------------------------------------------------ statistics


def summarize(
    df: pd.DataFrame,
    baseline: str | None = None,
    metric: str = "return",
    block: int = 100,
    last: int = 100,
    threshold: float | None = None,
    window: int = 100,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
    quiet: bool = False,
) -> pd.DataFrame:
    """One row per condition (baseline first) with per-condition and versus-baseline statistics.

    ``condition`` is the label (the key ``baseline`` is matched against, see
    :func:`choose_baseline`), ``name`` its display name (the table's ``name`` column, or the
    label). Per condition (on its own common episode count): ``n_seeds``, ``episodes`` (common),
    ``episodes_min``/``episodes_max`` (before truncation), ``final_mean`` with
    ``final_ci_low``/``final_ci_high`` (bootstrap CI of the mean over seeds), ``final_iqm``,
    ``auc_mean`` with its CI; with ``threshold``: ``ett_median`` (episodes to threshold,
    median over seeds, ``inf`` = not reached), ``ett_reached`` (fraction of seeds),
    ``steps_to_threshold_median`` (env steps at that episode).

    Versus the baseline (NaN in the baseline's row), on the first
    ``episodes_compared = min(episodes, baseline episodes)`` episodes of both:
    ``final_diff``/``auc_diff`` (condition minus baseline, difference of means over seeds)
    with stratified bootstrap CIs, ``final_cohens_d``/``auc_cohens_d``, ``p_welch_run``
    (Welch on per-seed whole-run means), ``p_welch_last_block`` (Welch on the last full
    ``block``), ``poi_final``/``poi_auc`` (probability of improvement), ``n_blocks`` and
    ``frac_blocks_significant`` (fraction of blocks with Welch p < 0.05, uncorrected).
    """
    if metric not in df.columns:
        raise AnalysisError(f"metric {metric!r} is not a column of the data")
    data = df.dropna(subset=[metric])
    if data.empty:
        raise AnalysisError(f"metric {metric!r} has no values")
    constant = list(df.attrs.get("constant_overrides", ()))
    base = choose_baseline(data["condition"], baseline, constant)
    names = condition_names(data)
    sizes = _seed_sizes(data)
    trunc = truncate_common(data, quiet=quiet)
    conds = ordered_conditions(trunc["condition"], base)
    mats = {c: run_matrix(trunc, c, metric)[1] for c in conds}
    steps = {c: run_matrix(trunc, c, "env_steps")[1] for c in conds}
    boot = dict(n_resamples=n_resamples, confidence=confidence, seed=seed)

    few = [c for c in conds if mats[c].shape[0] < 2]
    if few and not quiet:
        warn(f"fewer than 2 seeds (no CI or t-test) for: {', '.join(few)}")
    rows = []
    for c in conds:
        m = mats[c]
        final = st.final_performance(m, last)
        auc = st.area_under_curve(m)
        row = {
            "condition": c,
            "name": names.get(c, c),
            "is_baseline": c == base,
            "n_seeds": m.shape[0],
            "episodes": m.shape[1],
            "episodes_min": int(sizes.loc[c, "min"]),
            "episodes_max": int(sizes.loc[c, "max"]),
            "final_mean": float(final.mean()),
        }
        row["final_ci_low"], row["final_ci_high"] = st.bootstrap_ci([final], "mean", **boot)
        row["final_iqm"] = float(st.iqm(final))
        row["auc_mean"] = float(auc.mean())
        row["auc_ci_low"], row["auc_ci_high"] = st.bootstrap_ci([auc], "mean", **boot)
        if threshold is not None:
            ett = np.array([st.episodes_to_threshold(r, threshold, window) for r in m])
            reached = np.isfinite(ett)
            at = [s[int(e) - 1] if np.isfinite(e) else np.inf for s, e in zip(steps[c], ett, strict=True)]
            row["ett_median"] = float(np.median(ett))
            row["ett_reached"] = float(reached.mean())
            row["steps_to_threshold_median"] = float(np.median(at))
        row.update(_compare(m, mats[base], last, block, boot) if c != base else {})
        rows.append(row)
    out = pd.DataFrame(rows)
    cmp_cols = list(_compare(mats[base], mats[base], last, block, boot).keys())
    for col in cmp_cols:
        if col not in out.columns:
            out[col] = np.nan
    out.attrs.update(
        baseline=base, baseline_name=names.get(base, base), constant_overrides=constant,
        metric=metric, block=block, last=last, threshold=threshold,
        window=window, n_resamples=n_resamples, confidence=confidence,
    )
    return out


def _compare(m: np.ndarray, b: np.ndarray, last: int, block: int, boot: dict) -> dict:
    """Statistics of condition curves ``m`` versus baseline curves ``b`` ([seeds, episodes])."""
    n = min(m.shape[1], b.shape[1])
    m, b = m[:, :n], b[:, :n]
    fm, fb = st.final_performance(m, last), st.final_performance(b, last)
    am, ab = st.area_under_curve(m), st.area_under_curve(b)
    r: dict = {"episodes_compared": n}
    r["final_diff"] = float(fm.mean() - fb.mean())
    r["final_diff_ci_low"], r["final_diff_ci_high"] = st.bootstrap_diff_ci(fm, fb, np.mean, **boot)
    r["final_cohens_d"] = st.cohens_d(fm, fb)
    r["auc_diff"] = float(am.mean() - ab.mean())
    r["auc_diff_ci_low"], r["auc_diff_ci_high"] = st.bootstrap_diff_ci(am, ab, np.mean, **boot)
    r["auc_cohens_d"] = st.cohens_d(am, ab)
    r["p_welch_run"] = float(st.whole_run_welch(m, b).p)
    blocks = st.blockwise_welch(m, b, block) if n >= block else None
    r["n_blocks"] = 0 if blocks is None else len(blocks.p)
    r["p_welch_last_block"] = float(blocks.p[-1]) if r["n_blocks"] else float("nan")
    r["frac_blocks_significant"] = float(np.mean(blocks.p < 0.05)) if r["n_blocks"] else float("nan")
    r["poi_final"] = st.probability_of_improvement(fm, fb)
    r["poi_auc"] = st.probability_of_improvement(am, ab)
    return r


def _fmt(x, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if isinstance(x, float) and math.isinf(x):
        return "never" if x > 0 else "-inf"
    if isinstance(x, int | np.integer):
        return str(x)
    return f"{x:.{digits}g}"


def _fmt_p(p) -> str:
    if p is None or math.isnan(p):
        return "–"
    return f"{p:.2e}" if p < 1e-3 else f"{p:.3f}"


def _ci(mean, lo, hi) -> str:
    return f"{_fmt(mean)} [{_fmt(lo)}, {_fmt(hi)}]"


def _name_of(row) -> str:
    name = row.get("name") if hasattr(row, "get") else None
    return row.condition if name is None or (isinstance(name, float) and math.isnan(name)) else str(name)


def _cond_cell(name, label) -> str:
    """``name (`label`)``, or just ``label`` in code font when the name adds nothing."""
    return f"`{label}`" if name == label else f"{name} (`{label}`)"


def summary_markdown(summary: pd.DataFrame) -> str:
    """Render :func:`summarize`'s table (and its settings in ``attrs``) as Markdown."""
    a = summary.attrs
    pct = int(round(100 * a.get("confidence", 0.95)))
    base = a.get("baseline")
    base_name = a.get("baseline_name", base)
    common = a.get("constant_overrides") or []
    lines = [
        f"# Summary: metric `{a.get('metric', 'return')}`",
        "",
        f"Baseline: {_cond_cell(base_name, base)}. Final = mean of the last {a.get('last')} episodes per seed; "
        f"AUC = mean over all episodes per seed; [{pct}% percentile-bootstrap CI over seeds]; "
        f"IQM = interquartile mean over seeds.",
        "",
    ]
    if common:
        lines[-1:-1] = ["", "Common to every job (left out of the labels): "
                        + ", ".join(f"`{o}`" for o in common) + "."]
    has_ett = "ett_median" in summary.columns
    head = ["condition", "seeds", "episodes", "final mean", "final IQM", "AUC"]
    if has_ett:
        head += [f"episodes to {a.get('threshold'):g} (median)", "reached"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in summary.iterrows():
        eps = str(r.episodes) if r.episodes_min == r.episodes_max else f"{r.episodes} (of ≤{r.episodes_max})"
        cells = [
            _cond_cell(_name_of(r), r.condition) + (" (baseline)" if r.is_baseline else ""),
            str(r.n_seeds), eps,
            _ci(r.final_mean, r.final_ci_low, r.final_ci_high),
            _fmt(r.final_iqm),
            _ci(r.auc_mean, r.auc_ci_low, r.auc_ci_high),
        ]
        if has_ett:
            cells += [_fmt(r.ett_median), f"{r.ett_reached:.0%}"]
        lines.append("| " + " | ".join(cells) + " |")
    others = summary[~summary["is_baseline"]]
    if len(others):
        lines += [
            "",
            f"## Versus the baseline (condition − baseline; Welch t-tests over seeds, "
            f"blocks of {a.get('block')} episodes)",
            "",
        ]
        head = ["condition", "Δ final", "d (final)", "Δ AUC", "d (AUC)", "p (run mean)",
                "p (last block)", "P(improve) final", "blocks p<0.05"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for _, r in others.iterrows():
            blocks = "–" if not r.n_blocks else f"{r.frac_blocks_significant:.0%} of {int(r.n_blocks)}"
            lines.append("| " + " | ".join([
                _cond_cell(_name_of(r), r.condition),
                _ci(r.final_diff, r.final_diff_ci_low, r.final_diff_ci_high),
                _fmt(r.final_cohens_d),
                _ci(r.auc_diff, r.auc_diff_ci_low, r.auc_diff_ci_high),
                _fmt(r.auc_cohens_d),
                _fmt_p(r.p_welch_run),
                _fmt_p(r.p_welch_last_block),
                _fmt(r.poi_final),
                blocks,
            ]) + " |")
        lines += [
            "",
            "Blockwise test: each seed's episodes are averaged over consecutive "
            f"{a.get('block')}-episode blocks; at every block the per-seed block means of the two "
            "conditions are compared with Welch's t-test (no multiple-comparison correction: "
            "≈5% of blocks are expected below 0.05 when there is no effect).",
        ]
    return "\n".join(lines) + "\n"
