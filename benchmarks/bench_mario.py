#!/usr/bin/env python
"""Speed of the Mario feature env against the raw emulator, and sync vs async vector envs.

    .venv/bin/python benchmarks/bench_mario.py [--steps 1500] [--frame-skip 4]

* raw (native): nes-py's native ``frame_advance`` called ``frame_skip`` times per agent
  step with the same action bytes -- no features, no reward, no termination checks;
* raw (package): ``SuperMarioBrosEnv.step`` ``frame_skip`` times (the package's own
  per-frame reward/info bookkeeping, what a naive frame-skip wrapper would pay);
* feature env: ``MarioFeaturesEnv.step`` (features + points reward + termination);
* overhead = raw(native) steps/s / feature-env steps/s (target <= 1.10);
* vector: agent steps/s summed over 2 members, SyncVectorEnv vs AsyncVectorEnv (2 procs).

All runs replay the same action sequence (right-biased random, seed 0); an episode that
ends is reset (its reset is timed too, in every variant).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from introspective_dqn.envs import mario_features as mf  # noqa: E402
from introspective_dqn.envs.mario import ACTION_BYTES, MarioFeaturesEnv, make_mario_vector_env  # noqa: E402


def actions(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a = rng.integers(0, 12, size=n)
    right = rng.random(n) < 0.6
    a[right] = rng.choice([4, 5, 6, 7], size=int(right.sum()))
    return a


def bench_raw_native(acts, frame_skip, world=1, stage=1):
    from gym_super_mario_bros import SuperMarioBrosEnv

    env = SuperMarioBrosEnv(target=(world, stage))
    env.reset()
    native, ram = env._env, env.ram
    t = time.perf_counter()
    for a in acts:
        b = ACTION_BYTES[a]
        for _ in range(frame_skip):
            native.frame_advance(b)
        if ram[0x0E] == 0x0B or ram[0xB5] > 1:  # same end-of-episode rule, else the
            env.reset()                          # runs would play different game states
    dt = time.perf_counter() - t
    env.close()
    return len(acts) / dt


def bench_raw_package(acts, frame_skip, world=1, stage=1):
    from gym_super_mario_bros import SuperMarioBrosEnv

    env = SuperMarioBrosEnv(target=(world, stage))
    env.reset()
    t = time.perf_counter()
    for a in acts:
        b = ACTION_BYTES[a]
        for _ in range(frame_skip):
            _, _, term, trunc, _ = env.step(b)
            if term or trunc:
                env.reset()
                break
    dt = time.perf_counter() - t
    env.close()
    return len(acts) / dt


def bench_feature(acts, frame_skip):
    env = MarioFeaturesEnv(frame_skip=frame_skip)
    env.reset(seed=0)
    t = time.perf_counter()
    for a in acts:
        _, _, term, trunc, _ = env.step(int(a))
        if term or trunc:
            env.reset()
    dt = time.perf_counter() - t
    env.close()
    return len(acts) / dt


def bench_extract(n=20000):
    env = MarioFeaturesEnv()
    env.reset(seed=0)
    for _ in range(30):
        env.step(4)
    out = np.zeros(27, np.float32)
    t = time.perf_counter()
    for _ in range(n):
        mf.extract_features(env.ram, 1, 0, out)
    dt = time.perf_counter() - t
    env.close()
    return dt / n * 1e6


def bench_vector(acts, frame_skip, mode, num_envs=2):
    venv = make_mario_vector_env(num_envs, seeds=list(range(num_envs)), mode=mode, frame_skip=frame_skip)
    venv.reset()
    n = len(acts) // num_envs
    A = acts[: n * num_envs].reshape(n, num_envs)
    t = time.perf_counter()
    for row in A:
        _, _, term, trunc, _ = venv.step(row)
        done = term | trunc
        if done.any():
            venv.reset(options={"reset_mask": done})
    dt = time.perf_counter() - t
    venv.close()
    return n * num_envs / dt


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--frame-skip", type=int, default=4)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    acts = actions(args.steps)
    fs = args.frame_skip
    best = {"native": 0.0, "package": 0.0, "feature": 0.0}
    for _ in range(args.repeats):  # interleaved, best of N (the machine is shared)
        best["native"] = max(best["native"], bench_raw_native(acts, fs))
        best["package"] = max(best["package"], bench_raw_package(acts, fs))
        best["feature"] = max(best["feature"], bench_feature(acts, fs))
    print(f"frame_skip={fs}, {args.steps} agent steps, best of {args.repeats}")
    print(f"raw emulator (native frame_advance): {best['native']:8.1f} agent steps/s "
          f"({best['native'] * fs:.0f} frames/s)")
    print(f"raw emulator (package env.step)    : {best['package']:8.1f} agent steps/s")
    print(f"MarioFeaturesEnv                   : {best['feature']:8.1f} agent steps/s")
    ratio = best["native"] / best["feature"]
    print(f"overhead vs native  : {ratio:.3f}x  (target <= 1.10: {'OK' if ratio <= 1.10 else 'MISSED'})")
    print(f"overhead vs package : {best['package'] / best['feature']:.3f}x")
    print(f"feature extraction  : {bench_extract():.1f} us per call")
    sync = bench_vector(acts, fs, "sync")
    asyn = bench_vector(acts, fs, "async")
    print(f"vector env, 2 members: sync {sync:.1f} agent steps/s, async {asyn:.1f} agent steps/s "
          f"(async/sync = {asyn / sync:.2f}, cores = {os.cpu_count()})")


if __name__ == "__main__":
    main()
