"""The DQN learner from TorchRL parts (Mnih et al. 2015; CleanRL's CartPole settings).

* exploration — ``EGreedyModule``: ε linear from ``eps_start`` to ``eps_end`` over
  ``exploration_fraction`` of the run, stepped by the frames collected;
* ``ReplayBuffer`` + ``LazyTensorStorage`` (``RandomSampler``; ``SliceSampler`` for the
  TD(λ) estimator, which needs ``[B, T]`` trajectories);
* ``DQNLoss`` (``double_dqn`` option) with a TD0 or TDLambda value estimator, Adam, and
  ``HardUpdate`` (``tau = 1``, a sync every ``target_update`` frames) or ``SoftUpdate``.

Shaping is not the learner's business: the loop hands it transitions whose
``("next", "reward")`` is already r + F (:mod:`introspective_dqn.runners.dqn`).  Target
syncs are counted here (``n_updates`` modulo the sync interval), so the loop knows when
the embedding snapshot must follow the target network.
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictSequential
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers import RandomSampler, SliceSampler
from torchrl.modules import EGreedyModule
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate, ValueEstimators

__all__ = ["DQNLearner"]


class DQNLearner:
    """ε-greedy exploration, replay, DQNLoss, target updates and Adam for one member.

    Args:
        a: the ``agent=dqn`` config (:class:`~introspective_dqn.config.DQNConfig`).
        actor: ``observation -> action`` (the Q-network and ``QValueModule``).
        action_spec: the env's (batched) action spec, for ε-greedy.
        frames: the run's length in frames (ε's schedule spans a fraction of it).
        device: where the replay buffer lives.
    """

    def __init__(self, a, actor: TensorDictSequential, action_spec, frames: int, device: torch.device):
        self.a = a
        self.actor = actor
        self.exploration = EGreedyModule(action_spec, eps_init=float(a.eps_start), eps_end=float(a.eps_end),
                                         annealing_num_steps=max(1, int(a.exploration_fraction * frames)))
        self.policy = TensorDictSequential(actor, self.exploration)
        if a.estimator == "td_lambda":
            sampler = SliceSampler(slice_len=a.slice_len, traj_key=("collector", "traj_ids"), strict_length=False)
        else:
            sampler = RandomSampler()
        self.rb = ReplayBuffer(storage=LazyTensorStorage(a.buffer_size, device=device), sampler=sampler,
                               batch_size=a.batch_size)
        self.loss_module = DQNLoss(actor, action_space="categorical", delay_value=True, double_dqn=a.double_dqn)
        if a.estimator == "td_lambda":
            self.loss_module.make_value_estimator(ValueEstimators.TDLambda, gamma=a.gamma, lmbda=a.lmbda)
        else:
            self.loss_module.make_value_estimator(ValueEstimators.TD0, gamma=a.gamma)
        self.sync_every = max(1, a.target_update * getattr(a, 'gradient_steps', 1) // a.train_frequency)  # in gradient steps
        self.hard = a.tau >= 1.0
        self.updater = (HardUpdate(self.loss_module, value_network_update_interval=self.sync_every) if self.hard
                        else SoftUpdate(self.loss_module, tau=a.tau))
        self.optim = torch.optim.Adam(self.loss_module.parameters(), lr=a.lr)
        self.n_updates = 0

    @property
    def epsilon(self) -> float:
        return float(self.exploration.eps)

    def ready(self, collected: int) -> bool:
        """Learning starts once ``learning_starts`` frames and a batch are in the buffer."""
        return collected >= self.a.learning_starts and len(self.rb) >= self.a.batch_size

    def update(self):
        """One gradient step on a replay sample; returns ``(loss, sample, synced)``, where
        ``synced`` says the target network was just copied from the online one."""
        sample = self.rb.sample()
        if self.a.estimator == "td_lambda":
            sample = sample.unsqueeze(0)  # [1, B]: slice ends are marked truncated by the sampler
        out = self.loss_module(sample)
        self.optim.zero_grad(set_to_none=True)
        out["loss"].backward()
        if self.a.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(self.loss_module.parameters(), self.a.max_grad_norm)
        self.optim.step()
        self.updater.step()
        self.n_updates += 1
        synced = self.hard and self.n_updates % self.sync_every == 0
        return float(out["loss"].detach()), sample, synced

    @torch.no_grad()
    def mean_q(self, sample) -> float:
        """Mean Q of the chosen actions over a sample's observations (``losses/q_values``)."""
        return float(self.actor(sample.select("observation").clone())["chosen_action_value"].mean())

    def state_dict(self) -> dict:
        return {"loss_module": self.loss_module.state_dict(), "optim": self.optim.state_dict(),
                "exploration": self.exploration.state_dict(), "replay_buffer": self.rb.state_dict(),
                "n_updates": self.n_updates}

    def load_state_dict(self, state: dict) -> None:
        self.loss_module.load_state_dict(state["loss_module"])
        self.optim.load_state_dict(state["optim"])
        self.exploration.load_state_dict(state["exploration"])
        self.rb.load_state_dict(state["replay_buffer"])
        self.n_updates = int(state["n_updates"])
        if self.hard:  # HardUpdate copies on every sync_every-th step() since its counter was 0
            self.updater.counter = self.n_updates % self.sync_every
