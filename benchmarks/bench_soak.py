"""Memory held flat: a long run's resident memory must not grow (no leak in queue, buffer, logger).

Runs each case as a real training subprocess (the CLI, with its queue, recorder, replay buffer,
metrics.csv and TensorBoard writer), samples the child's RSS from /proc every ``--every``
seconds, and prints the growth from the end of the first 10 % of the run (after allocation and
warm-up) to the end. Target: growth <= 5 %.

    python benchmarks/bench_soak.py                         # both cases at full length
    python benchmarks/bench_soak.py --only q_lambda --scale 0.1

Cases:
* ``q_lambda``: introspective tile Q(λ), P = 32, >= 2M agent-steps (62,500 env steps per member).
* ``dqn``: introspective DQN (raw similarity), 200k frames.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CASES = {
    "q_lambda": (["agent=q_lambda", "shaping=introspective", "population=32", "train.episodes=null"], 62_500),
    "dqn": (["agent=dqn", "qfunction=mlp", "shaping=introspective", "similarity=raw", "env.max_steps=500",
             "train.episodes=null"], 200_000),
}


def rss_kib(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def soak(name: str, scale: float, every: float) -> tuple[float, list[tuple[float, int]]]:
    args, frames = CASES[name]
    frames = max(1000, int(frames * scale))
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "introspective_dqn.train", *args, f"train.frames={frames}",
               "logging.progress=false", f"hydra.run.dir={out}"]
        print("$", " ".join(cmd), flush=True)
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        samples: list[tuple[float, int]] = []
        while proc.poll() is None:
            r = rss_kib(proc.pid)
            if r is not None:
                samples.append((time.perf_counter() - t0, r))
            time.sleep(every)
        tail = proc.stdout.read() if proc.stdout else ""
        if proc.returncode != 0:
            raise SystemExit(f"bench_soak: {name} failed ({proc.returncode}):\n{tail[-2000:]}")
    wall = time.perf_counter() - t0
    return wall, samples


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", action="append", choices=sorted(CASES))
    ap.add_argument("--scale", type=float, default=1.0, help="fraction of the full run length")
    ap.add_argument("--every", type=float, default=2.0, help="seconds between RSS samples")
    args = ap.parse_args()
    for name in args.only or list(CASES):
        wall, samples = soak(name, args.scale, args.every)
        if len(samples) < 5:
            print(f"{name}: too short to measure ({len(samples)} samples in {wall:.0f} s)")
            continue
        ref = samples[max(0, len(samples) // 10 - 1)][1]
        end = samples[-1][1]
        peak = max(r for _, r in samples)
        growth = end / ref - 1.0
        print(f"{name}: {wall:.0f} s, {len(samples)} samples; RSS at 10% {ref / 1024:.1f} MiB, "
              f"end {end / 1024:.1f} MiB, peak {peak / 1024:.1f} MiB; growth {100 * growth:+.1f}% "
              f"({'within' if growth <= 0.05 else 'ABOVE'} the 5% target)")


if __name__ == "__main__":
    main()
