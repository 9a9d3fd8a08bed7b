"""Wall time of a small study under ``hydra.launcher.engine=ray`` against ``engine=local``.

The study: four populations (``qfunction.bins`` does not batch) of 4 members × 300 episodes of
introspective tile Q(λ) on CartPole, on the torch backend so that each population trains for some
seconds.  ``local`` runs them in a pool of 2 processes; ``ray`` as Ray tasks of 1 CPU on a Ray of
2 CPUs that the launcher starts and stops (its start-up counts); ``ray (cluster)`` on a
2-worker-node cluster started before the run (its start-up not counted) and stopped after it.  The runs alternate, ``--repeats`` times each; the
ratios are of medians measured in this run, and every engine's rows are checked equal to local's.

    python benchmarks/bench_engines.py [--repeats 2] [--episodes 300]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def study(sweep: Path, episodes: int, *engine: str) -> float:
    cmd = [sys.executable, "-m", "introspective_dqn.train", "-m", "hydra/launcher=population", *engine,
           "shaping=introspective", "qfunction.bins=8,9,10,11", "population=4", f"train.episodes={episodes}",
           "agent.backend=torch", "logging.progress=false", "logging.tensorboard=false", f"hydra.sweep.dir={sweep}"]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(engine)} failed:\n{res.stderr[-2000:]}")
    return wall


def rows(sweep: Path) -> list[bytes]:
    out = []
    for j in sorted(p for p in sweep.iterdir() if p.name.isdigit()):
        lines = (j / "metrics.csv").read_bytes().splitlines()
        col = lines[0].split(b",").index(b"wall_time")
        out.append(b"\n".join(b",".join(c for k, c in enumerate(x.split(b",")) if k != col) for x in lines))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=300)
    args = ap.parse_args()
    from ray.cluster_utils import Cluster

    def cluster_up():
        c = Cluster(initialize_head=True, connect=False, head_node_args={"num_cpus": 0, "include_dashboard": False})
        for _ in range(2):
            c.add_node(num_cpus=1)
        c.wait_for_nodes()
        return c

    engines = {
        "local": lambda c: ["hydra.launcher.n_workers=2"],
        "ray": lambda c: ["hydra.launcher.engine=ray", "+hydra.launcher.ray.init.num_cpus=2"],
        "ray (cluster)": lambda c: ["hydra.launcher.engine=ray", f"hydra.launcher.ray.init.address={c.address}"],
    }
    walls: dict[str, list[float]] = {k: [] for k in engines}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for k, (name, engine) in enumerate(engines.items()):
                cluster = cluster_up() if name == "ray (cluster)" else None  # its start-up not timed
                try:
                    sweep = Path(tmp) / f"engine{k}_{r}"
                    walls[name].append(study(sweep, args.episodes, *engine(cluster)))
                finally:
                    if cluster is not None:
                        cluster.shutdown()
                if rows(sweep) != rows(Path(tmp) / f"engine0_{r}"):
                    raise SystemExit(f"{name}: rows differ from local's")
                print(f"repeat {r}: {name:14s} {walls[name][-1]:6.1f} s", flush=True)
    base = statistics.median(walls["local"])
    print(f"\n4 populations x 4 members x {args.episodes} episodes, {os.cpu_count()} cores; medians of {args.repeats}:")
    for name, w in walls.items():
        m = statistics.median(w)
        print(f"  {name:14s} {m:6.1f} s   {m / base:5.2f}x local")


if __name__ == "__main__":
    main()
