"""Generate the 10 CartPole "human" demonstrations of paper §4.1 with a scripted controller.

The paper seeds the queue (and the RLfD baseline) with 10 human demonstrations
"with sub-optimal performance between 450 to 700 steps of keeping the pole up".
Nobody here plays CartPole, so a noisy heuristic controller stands in:

* **PD balance + cart-centering term.**  Push right (action 1) iff
  ``u = K_TH * theta + K_OM * theta_dot + K_X * x + K_V * x_dot > 0``.  The angle
  terms keep the pole up; the weak position/velocity terms pull the cart back
  towards the centre (the classic linear-policy form for CartPole).
* **Human-like mistakes.**  With probability ``EPS`` per step the action is
  replaced by a uniformly random one.  The noise makes the cart drift and
  eventually leave the track or drop the pole, so episodes *fail* (terminated,
  never truncated) after a few hundred steps.
* **Rejection to the paper's band.**  Episodes are tried on reset seeds
  ``SEED, SEED+1, ...`` (one numpy generator seeded with ``SEED`` drives the
  noise) and kept only if they terminate with a length in ``[450, 700]``; the
  first 10 kept ones are written.  Tries and kept seeds are printed.

Environment: ``gymnasium.make("CartPole-v1", max_episode_steps=1000)`` (the paper
preset's 1000-step cap).  The file (docs/demo-format.md) stores, for every step,
the observation ``s_t`` *before* the action, the action ``a_t``, reward 1 and the
episode index; the terminal observation is not stored (it has no action).

Usage::

    python scripts/make_cartpole_demos.py [--out data/demos/cartpole_10.npz] [--seed 0]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

from introspective_dqn.core.demos import load_demos, save_demos

K_TH, K_OM, K_X, K_V = 10.0, 1.5, 0.05, 0.025
EPS = 0.3
SEED = 0
BAND = (450, 700)
N_EPISODES = 10
MAX_STEPS = 1000
MAX_TRIES = 1000


def controller(obs: np.ndarray) -> int:
    x, x_dot, theta, theta_dot = (float(v) for v in obs)
    return int(K_TH * theta + K_OM * theta_dot + K_X * x + K_V * x_dot > 0.0)


def rollout(env: gym.Env, seed: int, rng: np.random.Generator, eps: float):
    obs, _ = env.reset(seed=seed)
    states, actions = [], []
    while True:
        a = controller(obs)
        if rng.random() < eps:
            a = int(rng.integers(2))
        states.append(np.asarray(obs, dtype=np.float32))
        actions.append(a)
        obs, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            return np.stack(states), np.asarray(actions, dtype=np.int64), bool(terminated)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("data/demos/cartpole_10.npz"))
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--eps", type=float, default=EPS)
    args = ap.parse_args()

    env = gym.make("CartPole-v1", max_episode_steps=MAX_STEPS)
    rng = np.random.default_rng(args.seed)
    kept_obs, kept_act, kept_ep, lengths, kept_seeds = [], [], [], [], []
    tries = 0
    while len(lengths) < N_EPISODES:
        if tries >= MAX_TRIES:
            raise SystemExit(
                f"only {len(lengths)} episodes in band after {tries} tries; change --eps/--seed"
            )
        ep_seed = args.seed + tries
        tries += 1
        obs, act, terminated = rollout(env, ep_seed, rng, args.eps)
        n = len(act)
        if terminated and BAND[0] <= n <= BAND[1]:
            kept_obs.append(obs)
            kept_act.append(act)
            kept_ep.append(np.full(n, len(lengths), dtype=np.int64))
            lengths.append(n)
            kept_seeds.append(ep_seed)
    env.close()

    obs = np.concatenate(kept_obs)
    save_demos(
        args.out,
        obs=obs,
        action=np.concatenate(kept_act),
        episode=np.concatenate(kept_ep),
        env_id="CartPole-v1",
        n_actions=2,
        reward=np.ones(len(obs), dtype=np.float32),
    )
    demos = load_demos(args.out, obs_dim=4, n_actions=2, env_id="CartPole-v1")
    print(
        f"controller: u = {K_TH}*theta + {K_OM}*theta_dot + {K_X}*x + {K_V}*x_dot, eps = {args.eps}, seed = {args.seed}"
    )
    print(
        f"tries: {tries} episodes rolled out, {len(lengths)} kept (terminated, length in {list(BAND)})"
    )
    print(f"kept reset seeds: {kept_seeds}")
    print(f"lengths: {demos.episode_lengths().tolist()}")
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes, {demos.n_steps} steps)")


if __name__ == "__main__":
    main()
