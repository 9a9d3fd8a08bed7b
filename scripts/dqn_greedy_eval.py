"""Greedy evaluation of a finished stacked-DQN run's members, the way the RL Zoo reports its anchors.

    python scripts/dqn_greedy_eval.py RUN_DIR --env ID [--episodes 20] [--seed 10000]

Loads ``RUN_DIR/checkpoint.pt`` (``agent=dqn agent.learner=stacked``), rebuilds each member's
Q-network (``qfunction.hidden`` from the run's config) and plays ``--episodes`` episodes of the
gymnasium env ``ID`` with the greedy action (ε = 0), member k's episode i seeded ``seed + 1000 k + i``.
Prints each member's mean return and the mean ± std over members.
"""

from __future__ import annotations

import argparse
import sys

import gymnasium as gym
import numpy as np
import torch

from introspective_dqn.qfunctions.mlp import MLPQ
from introspective_dqn.runners.checkpoint import load_checkpoint


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir")
    ap.add_argument("--env", required=True)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=10_000)
    a = ap.parse_args(argv)
    state = load_checkpoint(a.run_dir)
    if state is None:
        print(f"dqn_greedy_eval.py: no checkpoint in {a.run_dir}", file=sys.stderr)
        return 2
    params = state["parts"]["learner"]["params"]
    hidden = list(state["config"]["qfunction"]["hidden"])
    P = params["head.bias"].shape[0]
    env = gym.make(a.env)
    obs_dim, n_actions = env.observation_space.shape[0], env.action_space.n
    means = []
    for k in range(P):
        net = MLPQ(obs_dim, n_actions, hidden)
        net.load_state_dict({name: v[k] for name, v in params.items()})
        rets = []
        for i in range(a.episodes):
            obs, _ = env.reset(seed=a.seed + 1000 * k + i)
            done, ret = False, 0.0
            while not done:
                with torch.no_grad():
                    act = int(net(torch.as_tensor(obs, dtype=torch.float32)).argmax())
                obs, r, term, trunc, _ = env.step(act)
                ret += float(r)
                done = term or trunc
            rets.append(ret)
        means.append(float(np.mean(rets)))
        print(f"member {k}: greedy mean return {means[-1]:.1f} over {a.episodes} episodes")
    print(f"greedy: {np.mean(means):.1f} ± {np.std(means, ddof=1) if P > 1 else 0.0:.1f} over {P} members")
    return 0


if __name__ == "__main__":
    sys.exit(main())
