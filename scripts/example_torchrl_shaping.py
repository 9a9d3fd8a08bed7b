"""Drop introspective shaping into a hand-written TorchRL pipeline (issue 4).

    python scripts/example_torchrl_shaping.py [--frames 2000]

A plain ``Collector`` over a ``TransformedEnv`` with the
:class:`~introspective_dqn.transforms.IntrospectiveShaping` transform and a
random policy: every collected step carries Φ(s_t, a_t) under ``("next", "phi")``;
:class:`~introspective_dqn.transforms.TakenShapingStream` completes
F = γΦ(s', a') − Φ(s, a) with a' the next action taken; finished episodes fill
the queue with their Monte Carlo returns.  Swap the random policy for any
TorchRL policy (e.g. a ``QValueActor`` + ``EGreedyModule``) and feed the
returned batches (``("next", "shaped_reward")``) to any loss.
"""

from __future__ import annotations

import argparse

import torch
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv

from introspective_dqn.envs.torchrl_env import make_torchrl_env
from introspective_dqn.potential import QueuePotential
from introspective_dqn.queue import ExperienceQueue
from introspective_dqn.shaping import IntrospectionRecorder
from introspective_dqn.similarity import GaussianSimilarity
from introspective_dqn.transforms import IntrospectiveShaping, TakenShapingStream


def main(frames: int = 2000, num_envs: int = 2, gamma: float = 0.99, seed: int = 0) -> dict:
    torch.manual_seed(seed)
    base = make_torchrl_env("cartpole", num_envs=num_envs, max_steps=200, seed=seed)
    queue = ExperienceQueue(capacity=500, obs_dim=4, population=num_envs)  # one queue per sub-env
    recorder = IntrospectionRecorder(queue, gamma, max_len=200)
    potential = QueuePotential(queue, GaussianSimilarity(sigma=torch.tensor([0.48, 0.6, 0.0419, 0.7])), rho=0.2)
    env = TransformedEnv(base, IntrospectiveShaping(potential, recorder, gamma, n_actions=2))
    collector = Collector(env, None, frames_per_batch=20 * num_envs, total_frames=frames)  # None: random policy
    stream = TakenShapingStream(gamma)
    n, sum_abs_f, episodes = 0, 0.0, 0
    for batch in collector:
        done = stream.push(batch)  # steps whose F is complete
        n += done.numel()
        sum_abs_f += float(done["next", "shaping"].abs().sum())
        episodes += int(done["next", "done"].sum())
    collector.shutdown()
    out = {"steps": n, "episodes": episodes, "mean_abs_F": sum_abs_f / max(n, 1),
           "queue_size": queue.size.tolist(), "queue_q_max": queue.stats()["q_max"].tolist()}
    print(out)
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2000)
    main(ap.parse_args().frames)
