"""Where the introspective Q(λ) loop's extra time goes: the shaping parts switched on one by one.

Every case runs the *same* trajectory as the unshaped loop: ``shaping.rho=0`` makes F = 0,
and the queue is full from the first step (seeded with the CartPole demonstrations), so the
cases differ only in the shaping work done, never in what the agents learn.  Cases, each
adding to the one before:

1. ``bookkeeping``: Φ replaced by zeros; the loop still forms F and the shaped-return and
   |F| sums (the per-step cost that does not depend on the queue);
2. ``+ Φ per step``: the real eq. 4 query, one per member per step, on a frozen queue;
3. ``+ record``: the recorder's per-step write of (s, a, r) (Alg. 1 line 14);
4. ``+ episode ends``: Monte Carlo returns, FILTER, the cached keys' update and the new
   episodes' first Φ (Alg. 1 lines 18-22): the full introspective loop.

It prints each case's agent-steps/s and its time ratio to the unshaped loop, at P = 32 and
queue capacity C (default 1000; repeat with ``--capacity 10``: with a 10-entry queue the
per-step query's arithmetic is nil, which isolates the per-call overhead).

    python benchmarks/bench_shaping_parts.py [--episodes 100] [--capacity 1000]

Parts are switched off by replacing the methods for the duration of a case (restored after).
"""

from __future__ import annotations

import argparse
import sys
from contextlib import contextmanager
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_q_lambda import whole_run  # noqa: E402

from introspective_dqn.core import potential as potential_mod  # noqa: E402
from introspective_dqn.core import shaping as shaping_mod  # noqa: E402

DEMOS = Path(__file__).resolve().parents[1] / "data" / "demos" / "cartpole_10.npz"


@contextmanager
def switched_off(parts: set[str]):
    rec = shaping_mod.IntrospectionRecorder
    qp = potential_mod.QueuePotential
    saved = (rec.record, rec.end_rows, qp.phi_rows, qp.phi)
    try:
        if "record" in parts:
            rec.record = lambda self, *a, **k: None
        if "ends" in parts:
            rec.end_rows = lambda self, rows: None
            potential_mod.QueuePotential.phi_rows = lambda self, rows, obs, action: torch.zeros(obs.shape[:2])
        if "phi" in parts:
            qp.phi = lambda self, obs, action: torch.zeros(obs.shape[:2])
        yield
    finally:
        rec.record, rec.end_rows, qp.phi_rows, qp.phi = saved


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100, help="episodes per member")
    ap.add_argument("--capacity", type=int, default=1000)
    ap.add_argument("--population", type=int, default=32)
    args = ap.parse_args()
    torch.set_num_threads(1)
    P = args.population
    shaped = ["shaping=introspective", "shaping.rho=0.0", f"demos={DEMOS}", f"shaping.capacity={args.capacity}"]
    base, n = whole_run(P, args.episodes, ["shaping=none"])
    cases = [("bookkeeping (Φ = 0)", {"phi", "record", "ends"}), ("+ Φ per step", {"record", "ends"}),
             ("+ record", {"ends"}), ("+ episode ends (all)", set())]
    rows = []
    for name, off in cases:
        with switched_off(off):
            sps, m = whole_run(P, args.episodes, shaped)
        assert m == n, f"{name}: {m} agent-steps, the unshaped loop took {n}: not the same trajectory"
        rows.append((name, sps))
    print(f"\ntile Q(λ), CartPole, P={P}, {args.episodes} episodes per member ({n:,} agent-steps, the same "
          f"trajectory in every case), C={args.capacity}, threads=1")
    print(f"  {'unshaped':24s} {base:>9,.0f} agent-steps/s")
    for name, sps in rows:
        print(f"  {name:24s} {sps:>9,.0f} agent-steps/s   time ratio {base / sps:.2f}x")


if __name__ == "__main__":
    main()
