"""Rank the readings of a stage of the baseline's calibration by the pre-registered criterion.

    python scripts/calibration_table.py docs/calibration/stage1 [--cap 1000] [--frac 0.95]

Reads ``tidy.csv`` in the given folder (written by ``python -m introspective_dqn.analyze ...
--out FOLDER``) and writes ``ranking.csv`` and ``ranking.md`` next to it. Criterion
(docs/deviations.md, "Calibrating the baseline"), on episode length:

1. ``frac_final``: fraction of seeds whose last-100-episode mean is >= frac * cap (950);
2. ``ett_median``: median over seeds of the episodes until the trailing 100-episode mean first
   reaches that level (``inf`` for a seed that never does; the same rule as ``analyze
   --threshold``);
3. ``auc``: mean episode length over all episodes, averaged over seeds.

Ranked by (1) descending, (2) ascending, (3) descending. Also draws ``curves.png``: the mean
over seeds of the 20-episode running mean length, one panel per (layout, bounds) and one colour
per α (solid: Q₀ = 100, dashed: Q₀ = 0), or one curve per reading (``--flat``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from introspective_dqn.analysis import stats as st

#: condition-label keys shown as columns (short name, override key)
KEYS = (
    ("alpha", "agent.alpha"),
    ("lam", "agent.lam"),
    ("layout", "qfunction.layout"),
    ("bounds", "experiment/tile_bounds"),
    ("init", "qfunction.init"),
    ("reading", "experiment/reading"),
)


def parse_label(label: str) -> dict:
    kv = dict(part.split("=", 1) for part in label.split(",") if "=" in part)
    return {short: kv.get(key, "") for short, key in KEYS}


def rank(tidy: pd.DataFrame, cap: float, frac: float, last: int = 100, window: int = 100) -> pd.DataFrame:
    level = frac * cap
    rows = []
    for cond, g in tidy.groupby("condition", sort=False):
        curves = [s.sort_values("episode")["length"].to_numpy(float) for _, s in g.groupby("seed")]
        n_ep = min(len(c) for c in curves)
        m = np.stack([c[:n_ep] for c in curves])
        final = m[:, -last:].mean(1)
        ett = np.array([st.episodes_to_threshold(c, level, window) for c in m])
        rows.append({
            **parse_label(cond),
            "seeds": m.shape[0],
            "episodes": n_ep,
            "frac_final": float((final >= level).mean()),
            "ett_median": float(np.median(ett)),
            "ett_reached": int(np.isfinite(ett).sum()),
            "auc": float(m.mean(1).mean()),
            "final_mean": float(final.mean()),
            "final_min": float(final.min()),
            "condition": cond,
        })
    out = pd.DataFrame(rows)
    out = out.sort_values(["frac_final", "ett_median", "auc"], ascending=[False, True, False], kind="stable")
    out.insert(0, "rank", np.arange(1, len(out) + 1))
    return out.reset_index(drop=True)


def to_markdown(df: pd.DataFrame, level: float) -> str:
    cols = [c for c, _ in KEYS if (df[c] != "").any()]
    head = ["rank", *cols, "seeds", "episodes", f"seeds last-100 ≥ {level:g}", f"median episodes to {level:g}",
            "reached", "AUC", "final mean", "final min"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in df.itertuples():
        ett = "∞" if not np.isfinite(r.ett_median) else f"{r.ett_median:g}"
        vals = [str(r.rank), *[str(getattr(r, c)) for c in cols], str(r.seeds), str(r.episodes),
                f"{r.frac_final:.1f}", ett, f"{r.ett_reached}/{r.seeds}", f"{r.auc:.1f}", f"{r.final_mean:.1f}",
                f"{r.final_min:.1f}"]
        lines.append("| " + " | ".join(vals) + " |")
    return "\n".join(lines) + "\n"


def plot(tidy: pd.DataFrame, ranking: pd.DataFrame, path: Path, flat: bool, smooth: int = 20) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def curve(cond):
        g = tidy[tidy.condition == cond]
        m = g.pivot_table(index="seed", columns="episode", values="length").to_numpy(float)
        return st.running_mean(m.mean(0), smooth)

    rows = list(ranking.itertuples())
    if flat:
        fig, ax = plt.subplots(figsize=(8, 4.5))
        for r in rows:
            label = r.reading or f"α={r.alpha} {r.layout} {r.bounds} Q₀={r.init}" + (f" λ={r.lam}" if r.lam else "")
            ax.plot(np.arange(1, len(c := curve(r.condition)) + 1), c, label=label)
        axes = [ax]
        ax.legend(fontsize=7)
    else:
        panels = sorted({(r.layout, r.bounds) for r in rows})
        fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3.5), sharey=True, squeeze=False)
        axes = list(axes[0])
        alphas = sorted({r.alpha for r in rows}, key=float)
        colours = dict(zip(alphas, plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False))
        for ax, (layout, bounds) in zip(axes, panels, strict=True):
            for r in rows:
                if (r.layout, r.bounds) == (layout, bounds):
                    c = curve(r.condition)
                    ax.plot(np.arange(1, len(c) + 1), c, color=colours[r.alpha],
                            ls="-" if float(r.init or 0) != 0 else "--", label=f"α={r.alpha} Q₀={r.init}")
            ax.set_title(f"{layout}, {bounds}", fontsize=9)
            ax.set_xlabel("episode")
        axes[0].legend(fontsize=6)
    axes[0].set_ylabel(f"length ({smooth}-ep running mean, mean of seeds)")
    for ax in axes:
        ax.axhline(950, color="grey", lw=0.5)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folder", type=Path, help="analyze --out folder holding tidy.csv")
    p.add_argument("--cap", type=float, default=1000.0, help="episode cap (env.max_steps)")
    p.add_argument("--frac", type=float, default=0.95, help="fraction of the cap that counts as converged")
    p.add_argument("--flat", action="store_true", help="one curve per reading in one panel")
    args = p.parse_args(argv)
    path = args.folder / "tidy.csv"
    if not path.is_file():
        print(f"error: {path} not found (run python -m introspective_dqn.analyze ... --out {args.folder})",
              file=sys.stderr)
        return 2
    tidy = pd.read_csv(path)
    df = rank(tidy, args.cap, args.frac)
    df.to_csv(args.folder / "ranking.csv", index=False)
    md = to_markdown(df, args.frac * args.cap)
    (args.folder / "ranking.md").write_text(md)
    plot(tidy, df, args.folder / "curves.png", args.flat)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
