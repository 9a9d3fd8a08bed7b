"""DQN frames/s: unshaped vs introspective (raw and embedding similarity) at queue capacity C.

    python benchmarks/bench_dqn.py [--frames 15000] [--capacity 10000] [--repeats 1] [--population P]
    python benchmarks/bench_dqn.py --population P --floor-only

With ``--repeats N`` the cases run round-robin N times and each case's best run counts.

Each case runs the real ``train_dqn`` loop (collector, transform, replay, DQNLoss) on
CartPole-v1 with one thread; learning starts at a third of the run so both sampling and
training are timed.  Targets (the shaping overhead): raw ≤ 1.15× and embedding ≤ 1.3× the unshaped
time.  ``--population P`` adds the stacked learner (``agent.learner=stacked``) with P
members per process: its aggregate frames/s (P × frames / wall) against one member of the TorchRL
learner and one of the stacked learner (target: ≥ 4× at P = 8, unshaped), and its shaping overheads
at P (targets as above).  ``--env-steps`` also times one-step-per-member TorchRL env stepping for the neural
Q(λ): ``step_and_maybe_reset`` directly vs a ``Collector`` with ``frames_per_batch=P``.

With ``--population P`` it also times, in the same run, the embedding Φ query's GEMM alone (a
``QueuePotential.phi`` over a full queue of H-wide keys: the log-domain ``[P, T, H+1+A] x
[P, H+1+A, C]`` product and its max over C, T = ``train_frequency`` rows per member, H = the
penultimate width) against one unshaped stacked batch: the embedding overhead cannot fall below
``1 + GEMM / batch`` however cheap the rest of the shaping is.  It then times the same query with
T/2, 2T and 4T rows per member: how much of its cost is per query rather than per row.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hydra import compose, initialize_config_dir  # noqa: E402

from introspective_dqn.config import register_configs, to_object  # noqa: E402
from introspective_dqn.runners import run_training  # noqa: E402

CONF = str(Path(__file__).resolve().parents[1] / "conf")
CASES = {
    "unshaped": ["shaping=none"],
    "introspective/raw": ["shaping=introspective", "similarity=raw"],
    "introspective/embedding": ["shaping=introspective", "similarity=embedding"],
}


def run_case(overrides: list[str], frames: int, capacity: int, population: int = 1) -> float:
    """Aggregate frames/s (all members) of one run."""
    register_configs()
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = to_object(compose("config", overrides=[
            "agent=dqn", "qfunction=mlp", f"train.frames={frames}", f"agent.learning_starts={frames // 3}",
            f"shaping.capacity={capacity}", "logging.progress=false", "logging.tensorboard=false",
            f"population={population}", *overrides]))
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        res = run_training(cfg, d)
        wall = time.perf_counter() - t0
    print(f"    sampling {res['time_sampling']:.1f}s training {res['time_training']:.1f}s "
          f"refreshes {res['embedding_refreshes']}", flush=True)
    return population * frames / wall


def phi_query_floor(P: int, capacity: int, rows: int, dim: int, n_actions: int = 2, repeats: int = 30) -> float:
    """Seconds of one Φ query of ``rows`` steps per member over a full queue of ``dim``-wide states,
    through the project's own log-domain path (``QueuePotential.phi``), best of 5 rounds.  With
    ``dim`` the penultimate width this is the embedding query's ``[P, rows, dim+1+A] x [P, dim+1+A, C]``
    GEMM and its max (the entries' embeddings cached), without the embedding of the queries."""
    from introspective_dqn.core.potential import QueuePotential
    from introspective_dqn.core.queue import ExperienceQueue
    from introspective_dqn.core.similarity import GaussianSimilarity

    g = torch.Generator().manual_seed(0)
    queue = ExperienceQueue(capacity, dim, population=P)
    queue.insert(torch.randn(P, capacity, dim, generator=g), torch.randint(0, n_actions, (P, capacity), generator=g),
                 torch.rand(P, capacity, generator=g) + 1.0)
    potential = QueuePotential(queue, GaussianSimilarity(sigma=1.0), n_actions=n_actions)
    obs, act = torch.randn(P, rows, dim, generator=g), torch.randint(0, n_actions, (P, rows), generator=g)
    potential.phi(obs, act)  # prepares (and caches) the keys
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(repeats):
            potential.phi(obs, act)
        best = min(best, (time.perf_counter() - t0) / repeats)
    return best


def bench_env_steps(P: int = 4, steps: int = 2000) -> None:
    from torchrl.collectors import Collector

    from introspective_dqn.envs.torchrl_env import make_torchrl_env

    env = make_torchrl_env(num_envs=P, max_steps=500, seed=0)
    td = env.reset()
    t0 = time.perf_counter()
    for _ in range(steps):
        td["action"] = env.action_spec.rand()
        _, td = env.step_and_maybe_reset(td)
    direct = steps / (time.perf_counter() - t0)
    col = Collector(make_torchrl_env(num_envs=P, max_steps=500, seed=0), None, frames_per_batch=P,
                    total_frames=P * steps)
    t0 = time.perf_counter()
    for _ in col:
        pass
    via = steps / (time.perf_counter() - t0)
    col.shutdown()
    print(f"env steps/s (P={P}, one step per member per call): direct {direct:.0f}, "
          f"Collector(frames_per_batch=P) {via:.0f}  ({direct / via:.2f}x)")


def floor_report(P: int, capacity: int, unshaped_fps: float | None) -> None:
    """The embedding Φ query alone (:func:`phi_query_floor`) at T = ``train_frequency`` rows per
    member, against one unshaped stacked batch where its frames/s is given, and at T/2, 2T, 4T rows."""
    register_configs()
    with initialize_config_dir(config_dir=CONF, version_base=None):
        c = compose("config", overrides=["agent=dqn", "qfunction=mlp"])
    T, H, A = int(c.agent.train_frequency), int(c.qfunction.hidden[-1]), 2  # CartPole: 2 actions
    gemm = phi_query_floor(P, capacity, T, H, A)
    head = (f"Φ query over {H}-wide keys (the embedding's GEMM [{P}, {T}, {H + 1 + A}] x [{P}, {H + 1 + A}, {capacity}]"
            f" + max): {gemm * 1e3:.2f} ms")
    if unshaped_fps is None:
        print(head)
    else:
        batch = T / unshaped_fps * P  # seconds of one unshaped stacked batch (T frames of each of P members)
        print(f"{head} against {batch * 1e3:.2f} ms for one unshaped stacked P={P} batch: "
              f"the embedding overhead is at least {1 + gemm / batch:.2f}x from this GEMM alone")
    rows = {n: phi_query_floor(P, capacity, n, H, A) for n in (max(1, T // 2), 2 * T, 4 * T)}
    print("the same query with other numbers of rows per member: "
          + ", ".join(f"{n} rows {t * 1e3:.2f} ms" for n, t in sorted({T: gemm, **rows}.items()))
          + f" ({rows[4 * T] / gemm:.2f}x the time for 4x the rows: much of the cost is per query, in the pass "
          "over the keys, not per row)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=15000)
    ap.add_argument("--capacity", type=int, default=10000)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--population", type=int, default=None,
                    help="also time the stacked learner with this many members per process")
    ap.add_argument("--env-steps", action="store_true")
    ap.add_argument("--floor-only", action="store_true",
                    help="with --population: time only the embedding Φ query (no training runs)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.floor_only:
        if args.population is None:
            ap.error("--floor-only needs --population P")
        floor_report(args.population, args.capacity, None)
        return
    cases = {name: (ov, 1) for name, ov in CASES.items()}
    P = args.population
    if P is not None:
        cases["unshaped stacked P=1"] = (["shaping=none", "agent.learner=stacked"], 1)
        for name, ov in CASES.items():
            cases[f"{name} stacked P={P}"] = ([*ov, "agent.learner=stacked"], P)
    runs: dict[str, list[float]] = {name: [] for name in cases}
    for r in range(args.repeats):  # round robin, so that a slow phase of a shared machine hits every case
        for name, (ov, n) in cases.items():
            print(f"{name} (C={args.capacity}, {args.frames} frames per member, repeat {r + 1}/{args.repeats})",
                  flush=True)
            runs[name].append(run_case(ov, args.frames, args.capacity, n))
            print(f"  {runs[name][-1]:.0f} frames/s", flush=True)
    fps = {name: max(v) for name, v in runs.items()}  # best of the repeats: the least disturbed run
    print("frames/s (all members, best of repeats): " + ", ".join(f"{k} {v:.0f}" for k, v in fps.items()))

    def overheads(base: str, suffix: str = "") -> None:
        for name in list(CASES)[1:]:
            target = 1.15 if name.endswith("raw") else 1.3
            ratio = fps[base] / fps[name + suffix]
            print(f"time ratio {name + suffix} / {base} = {ratio:.2f}x (target <= {target}x): "
                  f"{'OK' if ratio <= target else 'MISS'}")

    overheads("unshaped")
    if P is not None:
        mine = fps[f"unshaped stacked P={P}"]
        for ref in ("unshaped", "unshaped stacked P=1"):
            ratio = mine / fps[ref]
            print(f"aggregate frames/s, unshaped stacked P={P} / {ref} = {ratio:.2f}x (target >= 4x at P=8): "
                  f"{'OK' if ratio >= 4 else 'MISS'}")
        overheads(f"unshaped stacked P={P}", f" stacked P={P}")
        floor_report(P, args.capacity, mine)
    if args.env_steps:
        bench_env_steps()


if __name__ == "__main__":
    main()
