"""DQN sample efficiency at fixed frame budgets, in the public anchors' terms.

    python scripts/dqn_anchor.py SWEEP_DIR [SWEEP_DIR ...] [--at 50000 --at 100000] [--window 10000]
        [--baseline shaping=none] [--seeds A:B]

CleanRL and the SB3 zoo report DQN's episodic return "at N steps": the return of the episodes
that end around step N. Here, per seed: the mean return of the episodes that end in
``(N - window, N]`` env steps; then mean ± std over seeds, a 95 % percentile-bootstrap CI and a
Welch t-test against the baseline condition (``introspective_dqn.analysis.stats``). Conditions are
labelled as ``introspective_dqn.analyze`` labels them (the overrides minus the seed).
"""

from __future__ import annotations

import argparse
import sys

from introspective_dqn.analysis.stats import bootstrap_ci, welch_test
from introspective_dqn.analyze import load_sweep


def _p(p: float) -> str:
    """A p-value as the tables print it: two decimals, or one significant digit below 0.01."""
    return f"{p:.2f}" if p >= 0.01 else f"{p:.0e}"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweeps", nargs="+")
    ap.add_argument("--at", type=int, action="append", help="frame budgets (default 50000 and 100000)")
    ap.add_argument("--window", type=int, default=10_000, help="env steps before each budget")
    ap.add_argument("--baseline", default="shaping=none")
    ap.add_argument("--ignore", action="append", default=["experiment", "train.*"])
    ap.add_argument("--seeds", help="only the seeds A <= seed < B (A:B), e.g. a sweep's fresh seeds")
    args = ap.parse_args(argv)
    df = load_sweep(args.sweeps, ignore=args.ignore, progress=False)
    if args.seeds:
        try:
            lo, hi = (int(v) for v in args.seeds.split(":"))
        except ValueError:
            sys.exit(f"dqn_anchor: error: --seeds must be A:B (integers), got {args.seeds!r}")
        df = df[(df["seed"] >= lo) & (df["seed"] < hi)]
    budgets = args.at or [50_000, 100_000]
    conds = [args.baseline] + sorted(c for c in df["condition"].unique() if c != args.baseline)
    if args.baseline not in set(df["condition"]):
        sys.exit(f"dqn_anchor: error: no condition {args.baseline!r} (have {sorted(df['condition'].unique())})")
    print("| condition | seeds | " + " | ".join(f"return at {n // 1000}k (mean ± std) [95% CI] | p vs baseline"
                                            for n in budgets) + " |")
    print("|---|---|" + "---|---|" * len(budgets))
    per = {}
    for cond in conds:
        g = df[df["condition"] == cond]
        row = []
        for n in budgets:
            w = g[(g["env_steps"] > n - args.window) & (g["env_steps"] <= n)]
            per[cond, n] = w.groupby("seed")["return"].mean().to_numpy()
        for n in budgets:
            x = per[cond, n]
            lo, hi = bootstrap_ci(x, statistic="mean")
            p = "" if cond == args.baseline else _p(welch_test(x, per[args.baseline, n]).p)
            row.append(f"{x.mean():.1f} ± {x.std(ddof=1):.1f} [{lo:.0f}, {hi:.0f}] | {p}")
        print(f"| `{cond}` | {len(per[cond, budgets[0]])} | " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
