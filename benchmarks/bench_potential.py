"""Time a QueuePotential query (paper eq. 4) against queue capacity C.

Cases: C in {1k, 10k, 100k} x P in {1, 32} x B in {1, 32} (B = 1 is the Q(lambda)
per-step case: one query per member per environment step).  Each case reports
the median wall time of one ``phi`` call after warm-up, the time per query
(per member and batch item), and the ratio to the C = 1k time of the same (P, B)
-- ideal linear scaling in C gives ratios 10 and 100.

Usage::

    python benchmarks/bench_potential.py [--mode max_product|nearest] [--device cpu|cuda]
        [--budget-s 0.25] [--threads N]

It then measures the whole-training throughput ratio (agent-steps/s, unshaped /
introspective) of the tile-coded Q(λ) loop on CartPole with P = 32 members, queue
potential at C = 1k and 10k (target ≤ 1.5× at C = 1k), in two regimes:

* ``from scratch``: ``--train-frames`` env steps per member from the start, where
  episodes last ~10-30 steps and some member ends an episode on almost every step
  (the episode-end work -- eq. 3, FILTER, re-preparing that member's keys, the new
  episode's first Φ -- runs nearly every step): the worst case;
* ``whole run``: ``--whole-episodes`` episodes per member (0: skip), as a real run
  goes; episodes lengthen as the agents learn, so the per-step Φ dominates.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

from introspective_dqn.core.potential import QueuePotential
from introspective_dqn.core.queue import ExperienceQueue
from introspective_dqn.core.similarity import GaussianSimilarity

CAPACITIES = (1_000, 10_000, 100_000)
POPULATIONS = (1, 32)
BATCHES = (1, 32)
OBS_DIM = 4  # CartPole


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_query(P: int, B: int, C: int, mode: str, device: torch.device, budget_s: float) -> float:
    """Median seconds of one ``QueuePotential.phi`` call on a full queue."""
    gen = torch.Generator().manual_seed(0)
    queue = ExperienceQueue(C, OBS_DIM, population=P, device=device)
    queue.insert(
        torch.randn(P, C, OBS_DIM, generator=gen).to(device),
        torch.randint(0, 2, (P, C), generator=gen).to(device),
        torch.rand(P, C, generator=gen).to(device) * 500,
    )
    pot = QueuePotential(
        queue, GaussianSimilarity(sigma=torch.tensor([0.5, 1.0, 0.05, 0.5])), rho=0.2, mode=mode
    )
    obs = torch.randn(P, B, OBS_DIM, generator=gen).to(device)
    act = torch.randint(0, 2, (P, B), generator=gen).to(device)
    for _ in range(3):  # warm-up (also fills the whitened-key cache)
        pot.phi(obs, act)
    _sync(device)
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < 5 or (time.perf_counter() - start < budget_s and len(times) < 2000):
        t0 = time.perf_counter()
        pot.phi(obs, act)
        _sync(device)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_potential(
    mode: str, device: torch.device, budget_s: float
) -> dict[tuple[int, int, int], float]:
    results: dict[tuple[int, int, int], float] = {}
    print(
        f"QueuePotential.phi, mode={mode}, device={device}, threads={torch.get_num_threads()}, d={OBS_DIM}"
    )
    print(f"{'P':>3} {'B':>3} {'C':>7} {'median':>11} {'per query':>11} {'vs C=1k':>8}")
    for P in POPULATIONS:
        for B in BATCHES:
            for C in CAPACITIES:
                t = time_query(P, B, C, mode, device, budget_s)
                results[(P, B, C)] = t
                ratio = t / results[(P, B, CAPACITIES[0])]
                print(
                    f"{P:>3} {B:>3} {C:>7} {t * 1e6:>9.1f}us {t / (P * B) * 1e6:>9.2f}us {ratio:>7.1f}x"
                )
    print("scaling (time ratio C=10k/1k, C=100k/1k; linear would be 10x, 100x):")
    for P in POPULATIONS:
        for B in BATCHES:
            base = results[(P, B, CAPACITIES[0])]
            r = [results[(P, B, C)] / base for C in CAPACITIES[1:]]
            print(f"  P={P:<2} B={B:<2}: {r[0]:.1f}x, {r[1]:.1f}x")
    return results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", default="max_product", choices=["max_product", "nearest"])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--budget-s", type=float, default=0.25, help="timing budget per case (seconds)")
    ap.add_argument(
        "--threads",
        type=int,
        default=os.cpu_count() or 1,
        help="torch threads (default: all cores)",
    )
    ap.add_argument("--train-frames", type=int, default=4000, help="env steps per member, training ratio")
    ap.add_argument("--skip-training", action="store_true")
    ap.add_argument("--whole-episodes", type=int, default=200, help="episodes per member, whole-run ratio")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    with torch.inference_mode():
        bench_potential(args.mode, torch.device(args.device), args.budget_s)
    if not args.skip_training:
        bench_training(args.train_frames, args.mode, whole_episodes=args.whole_episodes)


def bench_training(frames: int, mode: str, P: int = 32, whole_episodes: int = 200) -> None:
    """Training agent-steps/s, introspective vs unshaped, P members: from scratch and a whole run."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_q_lambda import learner, whole_run

    cases = [("from scratch", f"{frames} env steps per member",
              lambda ov: (learner(P, P * frames, ov), P * frames))]
    if whole_episodes:
        cases.append(("whole run", f"{whole_episodes} episodes per member", lambda ov: whole_run(P, whole_episodes, ov)))
    for name, what, run in cases:
        print(f"\ntraining, {name}: tile Q(λ) on CartPole, P={P}, {what}, threads=1")
        base, n = run(["shaping=none"])
        print(f"  unshaped              {base:>9,.0f} agent-steps/s  ({n:,} agent-steps)")
        for C in (1_000, 10_000):
            sps, n = run(["shaping=introspective", f"shaping.capacity={C}", f"shaping.mode={mode}"])
            print(f"  introspective C={C:<6} {sps:>9,.0f} agent-steps/s  ({n:,} agent-steps)   "
                  f"time ratio vs unshaped {base / sps:.2f}x" + ("   (target <= 1.5x)" if C == 1_000 else ""))


if __name__ == "__main__":
    main()
