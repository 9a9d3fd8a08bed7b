"""Core-hours of Mario Figs. 5 and 6 at the paper's scale, from measured rates.

Two measurements, both read from rows on disk:

* the cost of an agent-step: each job of ``--rate-sweep`` (a run with one member per population,
  each population on its own core, e.g. the reduced run on a local Ray cluster) gives its
  env steps over its wall time;
* the steps per episode: each condition of ``--lengths-sweep`` (the 10 seeds × 300 episodes
  study) gives its mean episode length over its first ``E`` episodes and over its last 100.

The paper scale is ``--seeds`` seeds × ``--episodes`` episodes for each of the five conditions of
Figs. 5 and 6.  Episodes past the measured ones are priced at the last-100 mean (a learning curve
still rising would cost more, one capped at ``env.max_steps`` less); the worst case prices every
episode at ``--max-steps``.

    python scripts/mario_cluster_cost.py --rate-sweep studies/mario_ray_reduced \\
        --lengths-sweep studies/mario_local/paper_mario_fig5 studies/mario_local/paper_mario_fig6
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np


def job_dirs(sweeps: list[str]) -> list[Path]:
    return sorted(p.parent for s in sweeps for p in Path(s).glob("*/metrics.csv"))


def read(job: Path) -> dict[str, np.ndarray]:
    with open(job / "metrics.csv") as fh:
        r = list(csv.DictReader(fh))
    return {k: np.array([float(x[k]) for x in r]) for k in ("member", "episode", "env_steps", "length", "wall_time")}


def condition(job: Path) -> str:
    for line in (job / ".hydra" / "overrides.yaml").read_text().splitlines():
        if "experiment/condition=" in line:
            return line.split("=", 1)[1].strip()
    return job.name


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate-sweep", nargs="+", required=True)
    ap.add_argument("--lengths-sweep", nargs="+", required=True)
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--max-steps", type=int, default=2000)
    args = ap.parse_args()

    rates = []
    for job in job_dirs(args.rate_sweep):
        m = read(job)
        if len(np.unique(m["member"])) != 1:
            raise SystemExit(f"{job}: the rate needs one member per population (hydra.launcher.max_members=1)")
        rates.append(m["env_steps"].max() / m["wall_time"].max())
    if not rates:
        raise SystemExit(f"no metrics.csv under {args.rate_sweep}")
    rate = float(np.median(rates))
    print(f"agent-steps/s per core: median {rate:.0f} over {len(rates)} jobs (range {min(rates):.0f}-{max(rates):.0f})")

    total = worst = 0.0
    print(f"\n{'condition':24s} {'mean len, measured':>19s} {'last 100':>9s} {'M steps':>9s} {'core-h':>7s}")
    for job in job_dirs(args.lengths_sweep):
        m = read(job)
        eps = int(m["episode"].max()) + 1
        per_member = [m["length"][m["member"] == k] for k in np.unique(m["member"])]
        first = float(np.mean([x.sum() for x in per_member]))  # steps of one member's measured episodes
        last100 = float(np.mean([x[-100:].mean() for x in per_member]))
        steps = args.seeds * (first + max(args.episodes - eps, 0) * last100)
        total += steps
        worst += args.seeds * args.episodes * args.max_steps
        print(f"{condition(job):24s} {first / eps:19.0f} {last100:9.0f} {steps / 1e6:9.1f} {steps / rate / 3600:7.0f}")
    print(f"\n{args.seeds} seeds x {args.episodes} episodes, all conditions: {total / 1e6:.0f} M agent-steps, "
          f"{total / rate / 3600:.0f} core-hours; worst case (every episode {args.max_steps} steps): "
          f"{worst / rate / 3600:.0f} core-hours")


if __name__ == "__main__":
    main()
