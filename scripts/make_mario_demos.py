#!/usr/bin/env python
"""Make the Mario demonstration set: 20 rule-based episodes on 1-1 scoring 400-650.

The paper seeded Mario with 20 human episodes scoring 400-650 points. Nobody here plays,
so a rule-based demonstrator stands in. It sees ONLY the env's 27 features (no RAM, no
screen) and acts like a cautious beginner:

* default: run right (``right`` -- action 4; with probability ``p_run`` ``right+B``, 5);
* jump (``right+A``, 6, held for ``jump_hold`` steps while in the air) when it can jump and
  - an obstacle is in front at foot or head height (features obstacle_front_1/2), or
  - the ground in front is missing (obstacle_front_3 == 0: a gap), or
  - an enemy is to the east within 1 cell (near E/NE/SE) or 2-3 cells (mid E/SE),
    or the closest enemy is 1..``enemy_dx`` cells ahead on Mario's row;
* when on the ground but unable to jump (A still held from the last jump) it releases A
  for one step (``right``) so the next jump can start;
* with probability ``epsilon`` per step it instead takes a uniformly random action
  (a human's slips), drawn from a ``numpy`` generator seeded with ``--seed``.

Episodes run on 1-1 with frame_skip 4 under the default reward weights until Mario dies
or reaches the flag (episodes truncated at ``--max-steps`` are discarded: the demo format
assumes every episode ends in an end state). The first ``--episodes`` episodes whose score
(the sum of the env's reward) lies in [--low, --high] are kept and saved in the project's
demo format (docs/demo-format.md) as a compressed npz, then validated with
``introspective_dqn.core.demos.load_demos``.

    .venv/bin/python scripts/make_mario_demos.py            # writes data/demos/mario_1-1_20.npz
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from introspective_dqn.envs import mario_features as mf  # noqa: E402
from introspective_dqn.envs.mario import ENV_ID, N_ACTIONS, MarioFeaturesEnv  # noqa: E402

RIGHT, RIGHT_B, RIGHT_A = 4, 5, 6


class RuleDemonstrator:
    """Acts on the 27 features only (see the module docstring)."""

    def __init__(self, rng: np.random.Generator, epsilon: float = 0.3, p_run: float = 0.0,
                 jump_hold: int = 6, enemy_dx: int = 3):
        self.rng = rng
        self.epsilon = epsilon
        self.p_run = p_run
        self.jump_hold = jump_hold
        self.enemy_dx = enemy_dx
        self.holding = 0

    def reset(self) -> None:
        self.holding = 0

    def act(self, obs: np.ndarray) -> int:
        if self.rng.random() < self.epsilon:
            self.holding = 0
            return int(self.rng.integers(N_ACTIONS))
        can_jump = obs[mf.I_CAN_JUMP] > 0
        on_ground = obs[mf.I_ON_GROUND] > 0
        if self.holding > 0 and not on_ground:
            self.holding -= 1
            return RIGHT_A
        self.holding = 0
        ob = obs[mf.I_OBSTACLE : mf.I_OBSTACLE + 4]
        near = obs[mf.I_NEAR : mf.I_NEAR + 8]
        mid = obs[mf.I_MID : mf.I_MID + 8]
        dx, dy = obs[mf.I_DX], obs[mf.I_DY]
        # direction order N, NE, E, SE, S, SW, W, NW
        danger = near[1] or near[2] or near[3] or mid[2] or mid[3]
        danger = danger or (0 < dx <= self.enemy_dx and dy == 0)
        blocked = ob[1] or ob[2]
        gap = on_ground and not ob[3]
        if (blocked or gap or danger) and can_jump:
            self.holding = self.jump_hold
            return RIGHT_A
        if on_ground and not can_jump:
            return RIGHT  # release A
        return RIGHT_B if self.rng.random() < self.p_run else RIGHT


def run_episode(env: MarioFeaturesEnv, agent: RuleDemonstrator):
    obs, _ = env.reset(seed=0)
    agent.reset()
    obs_l, act_l, rew_l = [], [], []
    while True:
        a = agent.act(obs)
        obs_l.append(obs)
        act_l.append(a)
        obs, r, term, trunc, info = env.step(a)
        rew_l.append(r)
        if term or trunc:
            return np.array(obs_l, np.float32), np.array(act_l, np.int64), np.array(rew_l, np.float32), term, info


_WORKER = {}


def _episode(job):
    """Episode k with its own generator default_rng([seed, k]): the result depends on
    (seed, k) only, not on the number of worker processes."""
    seed, k, epsilon, p_run, max_steps = job
    if "env" not in _WORKER:
        _WORKER["env"] = MarioFeaturesEnv(world=1, stage=1, frame_skip=4, max_steps=max_steps)
    agent = RuleDemonstrator(np.random.default_rng([seed, k]), epsilon=epsilon, p_run=p_run)
    o, a, r, term, info = run_episode(_WORKER["env"], agent)
    return k, o, a, r, term, info["x_pos"], info["end_reason"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="data/demos/mario_1-1_20.npz")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--low", type=float, default=400.0)
    p.add_argument("--high", type=float, default=650.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--epsilon", type=float, default=0.3)
    p.add_argument("--p-run", type=float, default=0.0)
    p.add_argument("--max-steps", type=int, default=300)
    p.add_argument("--max-tries", type=int, default=600)
    p.add_argument("--workers", type=int, default=2, help="processes (the result does not depend on it)")
    args = p.parse_args(argv)

    jobs = [(args.seed, k, args.epsilon, args.p_run, args.max_steps) for k in range(args.max_tries)]
    kept, scores, tried, t0 = [], [], 0, time.time()
    all_scores = []
    if args.workers > 1:
        import multiprocessing as mp

        pool = mp.get_context("fork").Pool(args.workers)
        results = pool.imap(_episode, jobs)  # ordered by k
    else:
        pool, results = None, map(_episode, jobs)
    for k, o, a, r, term, x, reason in results:
        tried += 1
        score = float(r.astype(np.float64).sum())
        all_scores.append(score)
        if term and args.low <= score <= args.high:
            kept.append((o, a, r))
            scores.append(score)
            print(f"kept {len(kept):2d}/{args.episodes}: episode {k}, score {score:7.1f}, "
                  f"{len(a)} steps, x {x}, end {reason}", flush=True)
            if len(kept) == args.episodes:
                break
    if pool is not None:
        pool.terminate()
    print(f"{tried} episodes in {time.time() - t0:.1f} s; all scores: "
          f"min {min(all_scores):.0f} median {np.median(all_scores):.0f} max {max(all_scores):.0f}")
    if len(kept) < args.episodes:
        print(f"only {len(kept)} of {args.episodes} episodes in [{args.low}, {args.high}]", file=sys.stderr)
        return 1
    obs = np.concatenate([k[0] for k in kept])
    action = np.concatenate([k[1] for k in kept])
    reward = np.concatenate([k[2] for k in kept])
    episode = np.concatenate([np.full(len(k[1]), i, np.int64) for i, k in enumerate(kept)])
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    arrays = dict(obs=obs, action=action, reward=reward, episode=episode,
                  env_id=np.array(ENV_ID), n_actions=np.array(N_ACTIONS, np.int64))
    # compressed npz (np.load reads it like a plain one): ~10x smaller than savez
    np.savez_compressed(args.out + ".tmp.npz", **arrays)
    os.replace(args.out + ".tmp.npz", args.out)
    try:
        from introspective_dqn.core.demos import load_demos
    except ImportError:
        print("introspective_dqn.core.demos not available: file not validated by load_demos")
    else:
        d = load_demos(args.out, obs_dim=27, n_actions=N_ACTIONS, env_id=ENV_ID)
        assert d.n_episodes == args.episodes
    print(f"wrote {args.out}: {len(action)} steps, {len(kept)} episodes, scores "
          f"{[round(s) for s in scores]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
