"""The two tile Q(λ) backends on one study: where their trajectories part, and whether their statistics differ.

Runs a preset's sweep once per backend (``agent.backend=torch`` and ``agent.backend=numba``, the
same seeds), or reads two sweeps already run, and prints:

* for each condition and each of the first ``--divergence-seeds`` seeds, the first episode whose
  length or return differs between the backends (the trajectories are the same until a rounding
  difference changes an action), and over all common rows the largest difference of the shaped
  returns (Φ rounds differently, so F's sums do);
* for each condition, the final performance (mean over each seed's last ``--last`` episodes) and
  the AUC (mean over all episodes) on each backend, with 95 % bootstrap CIs of the mean over seeds
  and Welch's t-test between the backends; the backends agree on a condition when p > 0.05 and
  each mean lies inside the other's CI.

    python scripts/compare_backends.py --preset paper_cartpole_fig1 --episodes 300 --out runs/backends
    python scripts/compare_backends.py --torch runs/backends/torch --numba runs/backends/numba

It writes ``comparison.csv`` (one row per condition and metric) beside the sweeps when it ran them.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from introspective_dqn.analysis.stats import bootstrap_ci, welch_test  # noqa: E402
from introspective_dqn.analyze import condition_label, find_jobs, read_metrics, read_overrides  # noqa: E402

IGNORE = ("experiment", "agent.backend", "train.episodes", "hydra.sweep.dir", "logging.tensorboard")


def run_sweep(preset: str, backend: str, out: Path, episodes: int | None, extra: list[str]) -> float:
    cmd = [sys.executable, "-m", "introspective_dqn.train", "-m", f"+experiment={preset}", f"agent.backend={backend}",
           f"hydra.sweep.dir={out}", "logging.tensorboard=false", *extra]
    if episodes is not None:
        cmd.append(f"train.episodes={episodes}")
    t0 = time.perf_counter()
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"compare_backends: the {backend} sweep failed: {res.stderr.strip().splitlines()[-1:]}")
    return time.perf_counter() - t0


def load(root: Path) -> dict[str, pd.DataFrame]:
    """Each condition's rows (label from the job's overrides, backend and run length ignored)."""
    out: dict[str, list[pd.DataFrame]] = {}
    for job in find_jobs(root):
        label, _ = condition_label(read_overrides(job), IGNORE)
        out.setdefault(label, []).append(read_metrics(job / "metrics.csv"))
    return {k: pd.concat(v, ignore_index=True) for k, v in out.items()}


def first_divergence(a: pd.DataFrame, b: pd.DataFrame, seed: int) -> int | None:
    """The first episode of ``seed`` whose length or return differs (None: every common episode agrees)."""
    x = a[a.seed == seed].sort_values("episode").reset_index(drop=True)
    y = b[b.seed == seed].sort_values("episode").reset_index(drop=True)
    n = min(len(x), len(y))
    same = (x.length[:n].values == y.length[:n].values) & (x["return"][:n].values == y["return"][:n].values)
    bad = np.flatnonzero(~same)
    return int(bad[0]) if bad.size else None


def shaped_gap(a: pd.DataFrame, b: pd.DataFrame) -> float:
    """The largest |shaped return difference| / max(1, |shaped return|) over the rows both hold."""
    m = a.merge(b, on=["seed", "episode"], suffixes=("_t", "_n"))
    return float((np.abs(m.shaped_return_t - m.shaped_return_n) / np.maximum(1.0, np.abs(m.shaped_return_n))).max())


def per_seed(df: pd.DataFrame, last: int) -> tuple[np.ndarray, np.ndarray]:
    """Per seed: mean length over its last ``last`` episodes, and over all episodes (the AUC)."""
    g = df.sort_values("episode").groupby("seed")["length"]
    return g.apply(lambda s: s.values[-last:].mean()).values, g.mean().values


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper_cartpole_fig1")
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "backends")
    ap.add_argument("--torch", type=Path, help="a torch sweep already run (with --numba: run nothing)")
    ap.add_argument("--numba", type=Path)
    ap.add_argument("--last", type=int, default=100, help="episodes of the final-performance window")
    ap.add_argument("--divergence-seeds", type=int, default=10)
    ap.add_argument("overrides", nargs="*", help="Hydra overrides for both sweeps")
    args = ap.parse_args(argv)
    if (args.torch is None) != (args.numba is None):
        ap.error("give both --torch and --numba, or neither")
    if args.torch is None:
        args.torch, args.numba = args.out / "torch", args.out / "numba"
        for backend, path in (("numba", args.numba), ("torch", args.torch)):
            dt = run_sweep(args.preset, backend, path, args.episodes, args.overrides)
            print(f"{backend}: {args.preset} in {dt:.0f} s")
    ta, nb = load(args.torch), load(args.numba)
    if set(ta) != set(nb):
        raise SystemExit(f"compare_backends: the sweeps hold different conditions: {sorted(ta)} vs {sorted(nb)}")
    rows = []
    for cond in sorted(ta):
        a, b = ta[cond], nb[cond]
        seeds = sorted(set(a.seed) & set(b.seed))
        div = [first_divergence(a, b, s) for s in seeds[:args.divergence_seeds]]
        gap = shaped_gap(a, b)
        print(f"\n{cond}: first episode whose length or return differs, seeds {seeds[0]}–"
              f"{seeds[:args.divergence_seeds][-1]}: " + ", ".join("none" if d is None else str(d) for d in div)
              + f"; largest relative shaped-return difference {gap:.1e}")
        for metric, (xa, xb) in zip(("final", "auc"), zip(per_seed(a, args.last), per_seed(b, args.last),
                                                          strict=True), strict=True):
            ca, cb = bootstrap_ci(xa, "mean"), bootstrap_ci(xb, "mean")
            p = welch_test(xa, xb).p
            agree = p > 0.05 and cb[0] <= xa.mean() <= cb[1] and ca[0] <= xb.mean() <= ca[1]
            print(f"  {metric:5s} torch {xa.mean():8.2f} [{ca[0]:.2f}, {ca[1]:.2f}]  numba {xb.mean():8.2f} "
                  f"[{cb[0]:.2f}, {cb[1]:.2f}]  Welch p = {p:.3f}  {'agree' if agree else 'DIFFER'}")
            rows.append({"condition": cond, "metric": metric, "seeds": len(seeds), "torch": xa.mean(),
                         "torch_lo": ca[0], "torch_hi": ca[1], "numba": xb.mean(), "numba_lo": cb[0],
                         "numba_hi": cb[1], "welch_p": p, "agree": agree,
                         "first_divergence": ";".join("none" if d is None else str(d) for d in div),
                         "shaped_gap": gap})
    out = args.numba.parent / "comparison.csv"
    pd.DataFrame(rows).to_csv(out, index=False)
    print(f"\nwritten: {out}")


if __name__ == "__main__":
    main()
