"""Where the compiled step's time goes: each part of the fused tile Q(λ) step (``kernels/fused.py``),
timed alone in a compiled loop over P = 32 members, against the whole step and gymnasium's env.

Parts, each per member-step, on CartPole states from a random-action rollout (episodes of about
20 steps, as from scratch), the default tile coder (16 grid tilings of 10 bins) and ring
(λ = 0.25, γ = 1: K = 7 slots of 16 tiles):

* ``env step``: the kernel's CartPole equations (``kernels/cartpole.py``);
* ``tiles + Q(s')``: the active tiles of s′ and its two Q values (``kernels/tile.py``);
* ``ε-greedy``: the counter-based draws (``kernels/q_lambda.py``, ``kernels/rng.py``);
* ``Watkins update``: δ and the ring pass, every weight moved in the torch learner's order;
* ``Φ(s', a')``: eq. 4 on the log-domain path over a full queue of C = 1000 (``--capacity``)
  entries, about C/2 of them with the queried action (``kernels/potential.py``).

Then the whole step, as the training loop runs it (``agent.backend=numba``, P = 32 from scratch,
the summary's agent-steps/s, unshaped and shaped with C = 1000; episode ends, rows and all), and
gymnasium's random-action ``CartPoleVectorEnv(32)`` in the same invocation.  Only the ratios and the
shares mean anything: the machine's speed varies from day to day.

    python benchmarks/bench_kernel_parts.py [--steps 4000] [--repeats 3] [--capacity 1000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_numba import gym_env, loop_rate  # noqa: E402
from numba import njit  # noqa: E402

from introspective_dqn.kernels.cartpole import step as env_step  # noqa: E402
from introspective_dqn.kernels.potential import build_compact, build_keys, log_phi  # noqa: E402
from introspective_dqn.kernels.q_lambda import NEXT_ACTION, epsilon_greedy, watkins_update  # noqa: E402
from introspective_dqn.kernels.tile import linear_q, tile_rows  # noqa: E402

P, D, A = 32, 4, 2
T, BINS = 16, 10
K = 7  # the ring of λ = 0.25, γ = 1 under trace_threshold 1e-4


def rollout(n: int, seed: int = 0) -> np.ndarray:
    """``[n, P, 4]`` float32 states of random-action CartPole episodes (gymnasium's vector env)."""
    from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv

    env = CartPoleVectorEnv(num_envs=P)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = np.empty((n, P, D), np.float32)
    for t in range(n):
        out[t] = obs
        obs, *_ = env.step(rng.integers(0, A, P))
    return out


def coder() -> tuple:
    from introspective_dqn.kernels.tile import coder_arrays
    from introspective_dqn.qfunctions.tile import TileCoder

    low, high = [-2.4, -3.0, -0.2095, -3.5], [2.4, 3.0, 0.2095, 3.5]
    return coder_arrays(TileCoder(low, high, n_tilings=T, bins=BINS))


@njit
def part_env(n, state, steps, actions, max_steps, obs):
    s = np.float32(0.0)
    for t in range(n):
        for p in range(state.shape[1]):
            r, term, trunc = env_step(state, steps, p, actions[t % actions.shape[0], p], max_steps, obs)
            if term or trunc:
                for k in range(4):
                    state[k, p] = 0.01
                steps[p] = 0
            s += r
    return s


@njit
def part_tiles(n, states, coder, w, n_features, rows, qn, scaled):
    s = np.float32(0.0)
    for t in range(n):
        for p in range(states.shape[1]):
            tile_rows(coder, states[t % states.shape[0], p], p * n_features, rows, scaled)
            linear_q(w, rows, 2, qn)
            s += qn[0]
    return s


@njit
def part_eps(n, P, keys, qn, epsilon):
    s = 0
    for t in range(n):
        for p in range(P):
            a, _ = epsilon_greedy(qn, keys[p], t, NEXT_ACTION, epsilon)
            s += a
    return s


@njit
def part_watkins(n, states, coder, w, n_features, tr_row, tr_flat, trace, rows_all, scaled):
    for t in range(states.shape[0]):  # the active tiles, outside the timed part
        for p in range(states.shape[1]):
            tile_rows(coder, states[t, p], p * n_features, rows_all[t, p], scaled)
    s = np.float32(0.0)
    for t in range(n):
        for p in range(states.shape[1]):
            s += watkins_update(w, rows_all[t % states.shape[0], p], t & 1, 2, np.float32(1.0), np.float32(0.5),
                                np.float32(1.0), np.float32(0.0), False, tr_row[p], tr_flat[p], trace[p], K,
                                np.float32(0.25), t % K, np.float32(1.0 / 16))
    return s


@njit
def part_phi(n, states, ax, alog, an, inv, xw, e):
    s = np.float32(0.0)
    for t in range(n):
        for p in range(states.shape[1]):
            s += log_phi(ax, alog, an, p, states[t % states.shape[0], p], t & 1, inv, np.float32(0.2), xw, e)
    return s


def best_of(fn, args, n, repeats) -> float:
    fn(10, *args)  # compile, warm
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(n, *args)
        best = min(best, time.perf_counter() - t0)
    return best / (n * P) * 1e9  # ns per member-step


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--capacity", type=int, default=1000)
    args = ap.parse_args(argv)
    n, C = args.steps, args.capacity
    states = rollout(2048)
    cd = coder()
    n_features = int(np.prod([BINS + 1] * D)) * T
    w = np.zeros(P * n_features * A, np.float32)
    rows, qn, scaled = np.zeros(T, np.int64), np.zeros(A, np.float32), np.zeros(D, np.float32)
    rng = np.random.default_rng(1)
    # a full queue per member: states of the rollout, returns up to 200, actions alternating
    qobs = states[rng.integers(0, 2048, (P, C)), np.arange(P)[:, None]].astype(np.float32)
    qa = (np.arange(C)[None, :] % A).repeat(P, 0).astype(np.int64)
    qq = rng.uniform(1, 200, (P, C)).astype(np.float32)
    qv = np.ones((P, C), bool)
    inv = (1.0 / np.array([0.48, 0.6, 0.0419, 0.7], np.float32)).astype(np.float32)
    keys = (np.zeros((P, D, C), np.float32), np.zeros((P, C), np.float32), np.full((P, C), -1, np.int64),
            np.full((P, A, C), -1e30, np.float32), np.zeros(P, np.int64))
    build_keys(qobs, qa, qq, qv, inv[None], *keys)
    compact = (np.zeros((P, A, D, C), np.float32), np.zeros((P, A, C), np.float32), np.zeros((P, A), np.int64),
               np.full((P, C), -1, np.int64), np.zeros((P, A, C), np.int64))
    build_compact(keys[0], keys[2], keys[1], *compact)
    state = np.full((4, P), 0.01)
    parts = {
        "env step": best_of(part_env, (state, np.zeros(P, np.int32), rng.integers(0, A, (2048, P)), 1000,
                                       np.zeros(D, np.float32)), n, args.repeats),
        "tiles + Q(s')": best_of(part_tiles, (states, cd, w, n_features, rows, qn, scaled), n, args.repeats),
        "ε-greedy": best_of(part_eps, (P, np.arange(P, dtype=np.uint32) * 7919 + 1, qn, np.float32(0.05)), n,
                            args.repeats),
        "Watkins update": best_of(part_watkins, (states, cd, w, n_features, np.zeros((P, K * T), np.int64),
                                                 np.zeros((P, K * T), np.int64), np.zeros((P, K * T), np.float32),
                                                 np.zeros((2048, P, T), np.int64), scaled), n, args.repeats),
        f"Φ(s', a'), C = {C}": best_of(part_phi, (states, compact[0], compact[1], compact[2], inv,
                                                  np.zeros(D, np.float32), np.zeros(C, np.float32)), n,
                                       args.repeats),
    }
    frames = max(n // 2, 1000)
    env = max(gym_env(P, frames * P) for _ in range(args.repeats))
    unshaped = max(loop_rate(P, frames, "numba", ["shaping=none"]) for _ in range(args.repeats))
    shaped = max(loop_rate(P, frames, "numba", ["shaping=introspective", f"shaping.capacity={C}"])
                 for _ in range(args.repeats))
    env_ns, un_ns, sh_ns = 1e9 / env, 1e9 / unshaped, 1e9 / shaped
    print(f"P = {P}, {n} steps per part, best of {args.repeats}; ns per member-step")
    print(f"{'part':<24} {'ns':>8} {'share of unshaped step':>24} {'share of shaped step':>22}")
    for name, ns in parts.items():
        un = "" if name.startswith("Φ") else f"{ns / un_ns:.0%}"
        print(f"{name:<24} {ns:>8.0f} {un:>24} {ns / sh_ns:>22.0%}")
    per_step = sum(v for k, v in parts.items() if not k.startswith("Φ"))
    print(f"{'sum of the unshaped parts':<24} {per_step:>8.0f} {per_step / un_ns:>24.0%}")
    print(f"{'whole step, unshaped':<24} {un_ns:>8.0f}   ({unshaped:,.0f} agent-steps/s, {unshaped / env:.2f}x the env)")
    print(f"{'whole step, shaped':<24} {sh_ns:>8.0f}   ({shaped:,.0f} agent-steps/s, {shaped / env:.2f}x the env)")
    print(f"{'gymnasium env, P = 32':<24} {env_ns:>8.0f}   ({env:,.0f} agent-steps/s, random actions)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
