"""The sparse-reward study's table and effect-size figure (docs/results.md, "Sparse and delayed rewards").

    python scripts/sparse_figure.py ENV=ANALYSIS_DIR [ENV=ANALYSIS_DIR ...] --out studies/sparse

Each ANALYSIS_DIR is what ``python -m introspective_dqn.analyze`` wrote for one env's test sweep
(its ``summary.csv``, baseline ``shaping=none,agent.sil_weight=0``). Writes ``effects.csv`` (one row per
env × method: AUC and final differences against the baseline with their 95 % bootstrap CIs and
Welch p) and ``effects.png`` (the AUC differences with their CIs, one panel per env).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def method(condition: str) -> str:
    parts = dict(p.split("=", 1) for p in condition.split(",") if "=" in p)
    intro = parts.get("shaping") == "introspective"
    sil = float(parts.get("agent.sil_weight", "0")) > 0
    return {(True, False): "introspective", (False, True): "SIL", (True, True): "introspective + SIL"}.get(
        (intro, sil), "baseline")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", metavar="ENV=ANALYSIS_DIR")
    ap.add_argument("--out", type=Path, default=Path("studies/sparse"))
    a = ap.parse_args(argv)
    rows = []
    for spec in a.dirs:
        env, _, d = spec.partition("=")
        path = Path(d) / "summary.csv"
        if not env or not path.is_file():
            print(f"sparse_figure.py: {spec!r} is not ENV=DIR with DIR/summary.csv", file=sys.stderr)
            return 2
        with path.open() as f:
            table = list(csv.DictReader(f))
        base = next((r for r in table if r["is_baseline"] == "True"), None)
        if base is None:
            print(f"sparse_figure.py: {path} has no baseline row", file=sys.stderr)
            return 2
        rows += [{"env": env, "method": method(r["condition"]), "seeds": r["n_seeds"], "episodes": r["episodes"],
                  **{k: r[k] for k in ("auc_diff", "auc_diff_ci_low", "auc_diff_ci_high", "p_welch_run", "final_diff",
                                       "final_diff_ci_low", "final_diff_ci_high", "p_welch_last_block")},
                  "baseline_auc": base["auc_mean"], "baseline_final": base["final_mean"]}
                 for r in table if r is not base]
    a.out.mkdir(parents=True, exist_ok=True)
    with (a.out / "effects.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    envs = list(dict.fromkeys(r["env"] for r in rows))
    fig, axes = plt.subplots(1, len(envs), figsize=(4.2 * len(envs), 3.2), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        sub = [r for r in rows if r["env"] == env]
        y = range(len(sub))
        d = [float(r["auc_diff"]) for r in sub]
        lo = [float(r["auc_diff"]) - float(r["auc_diff_ci_low"]) for r in sub]
        hi = [float(r["auc_diff_ci_high"]) - float(r["auc_diff"]) for r in sub]
        ax.errorbar(d, list(y), xerr=[lo, hi], fmt="o", capsize=3)
        ax.axvline(0.0, color="grey", lw=0.8)
        ax.set_yticks(list(y), [f"{r['method']}\np = {float(r['p_welch_run']):.2g}" for r in sub])
        ax.set_title(f"{env} (baseline AUC {float(sub[0]['baseline_auc']):.1f})", fontsize=9)
        ax.set_xlabel("Δ AUC vs baseline [95 % CI]")
        ax.invert_yaxis()
    fig.suptitle("Tile Q(λ), test seeds 0–29: Δ AUC of each use of the queue", fontsize=9)
    fig.tight_layout()
    fig.savefig(a.out / "effects.png", dpi=130)
    print(f"wrote {a.out}/effects.csv and {a.out}/effects.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
