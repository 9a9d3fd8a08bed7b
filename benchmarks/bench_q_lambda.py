"""Throughput of the population-batched tile-coded Watkins Q(λ) on CartPole.

Prints aggregate agent-steps/s for P = 1 and P = 32 (the whole training loop:
env, tile coding, ε-greedy, trace update, bookkeeping), the ratio of each to
stepping the same vectorised CartPole with random actions and no learning (the
environment's own limit), and P=32 against P=1 at the same total number of
agent-steps.  Ratios matter more than absolute figures on a noisy machine.

    python benchmarks/bench_q_lambda.py [--steps 320000] [--episodes 300] [--override shaping=introspective]
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
import torch
from hydra import compose, initialize_config_dir

from introspective_dqn.config import register_configs, to_object
from introspective_dqn.envs.cartpole import PopulationCartPole
from introspective_dqn.runners.q_lambda import train_q_lambda

CONF = str(__import__("pathlib").Path(__file__).resolve().parents[1] / "conf")
register_configs()


def env_only(P: int, total_steps: int, seed: int = 0) -> float:
    """Agent-steps/s of the vectorised env with random actions and resets, no learning."""
    env = PopulationCartPole(P, max_episode_steps=1000)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    n = total_steps // P
    actions = rng.integers(0, 2, size=(n, P))
    t0 = time.perf_counter()
    for i in range(n):
        _, _, term, trunc, _ = env.step(actions[i])
        done = term | trunc
        if done.any():
            env.reset(options={"reset_mask": done})
    return n * P / (time.perf_counter() - t0)


def learner(P: int, total_steps: int, overrides: list[str]) -> float:
    with initialize_config_dir(config_dir=CONF, version_base=None):
        d = compose("config", overrides=[f"population={P}", "train.episodes=null",
                                         f"train.frames={total_steps // P}", "logging.progress=false",
                                         "logging.tensorboard=false", *overrides])
    cfg = to_object(d)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        res = train_q_lambda(cfg, out)
        dt = time.perf_counter() - t0
    return res["agent_steps"] / dt


def whole_run(P: int, episodes: int, overrides: list[str]) -> tuple[float, int]:
    """Agent-steps/s over a whole P-member run of ``episodes`` episodes (episodes lengthen as
    the agents learn, so resets get rarer than in the fixed-step measurement).  The steps are the
    members' own (their episode lengths summed): a member that has finished its episodes retires
    and its later loop steps are skipped, so they are not counted."""
    with initialize_config_dir(config_dir=CONF, version_base=None):
        d = compose("config", overrides=[f"population={P}", f"train.episodes={episodes}",
                                         "logging.progress=false", "logging.tensorboard=false", *overrides])
    cfg = to_object(d)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        res = train_q_lambda(cfg, out)
        dt = time.perf_counter() - t0
    return res["episode_steps"] / dt, res["episode_steps"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=320_000, help="total agent-steps per case")
    ap.add_argument("--override", action="append", default=[], help="extra Hydra override")
    ap.add_argument("--episodes", type=int, default=300, help="episodes of the whole-run case (0: skip)")
    args = ap.parse_args()
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, total agent-steps per case {args.steps}")
    res = {}
    for P in (1, 32):
        steps = args.steps if P > 1 else max(args.steps // 8, 10_000)
        raw = env_only(P, steps)
        sps = learner(P, steps, args.override)
        res[P] = sps
        print(f"P={P:>3}: Q(λ) {sps:>10,.0f} agent-steps/s | random-action env {raw:>10,.0f} steps/s "
              f"| learner/env ratio {sps / raw:.3f}")
    print(f"P=32 vs P=1 aggregate throughput: {res[32] / res[1]:.1f}x")
    print(f"target: P=32 >= 50,000 agent-steps/s -> {'met' if res[32] >= 50_000 else 'NOT met'} "
          "(from scratch: ~20-step episodes, a reset on nearly every step)")
    if args.episodes:
        sps, steps = whole_run(32, args.episodes, args.override)
        print(f"whole run, P=32, {args.episodes} episodes per member ({steps:,} agent-steps): "
              f"{sps:,.0f} agent-steps/s -> target {'met' if sps >= 50_000 else 'NOT met'}")


if __name__ == "__main__":
    main()
