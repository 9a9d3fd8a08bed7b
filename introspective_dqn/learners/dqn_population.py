"""P independent DQN members in one process: stacked networks, one replay storage, one Adam.

Each member k is the DQN of :class:`~introspective_dqn.learners.dqn.DQNLearner` (Mnih et al.
2015; CleanRL's CartPole settings; not in the paper, whose learner is the tile Q(λ) of Alg. 1):
its own online network θ_k and target network θ⁻_k, its own replay data, its own random
streams, and the TD0 loss exactly as TorchRL's ``DQNLoss`` computes it for one member
(``loss_function="l2"``, ``reduction="mean"``, ``TD0Estimator``):

    y_i   = r_i + γ · (1 − terminated_i) · Q(s′_i, b*_i; θ⁻_k),
            b*_i = argmax_b Q(s′_i, b; θ⁻_k)   (``double_dqn``: argmax_b Q(s′_i, b; θ_k))
    L_k   = (1/B) Σ_i (Q(s_i, a_i; θ_k) − y_i)²          (y_i is not differentiated)

No bootstrap past a terminal state; a time-limit truncation (``done`` without ``terminated``)
bootstraps, as in ``td0_return_estimate``.  The P losses are summed before ``backward``; since
θ_k enters only L_k, member k's gradient is ∇L_k alone (tested by perturbing the other members'
batches).  Then, per member:

* gradient clipping — ``clip_grad_norm_`` semantics with member k's own global norm
  (``torch.nn.utils.clip_grad_norm_`` over the stacked tensors would mix the members' norms);
* Adam — one ``torch.optim.Adam`` over the stacked tensors: it is elementwise and its step count
  is shared by members that update in lockstep, so it is P independent Adams;
* target update — a hard copy every ``sync_every`` updates (``HardUpdate``'s rule) or
  ``SoftUpdate``'s ``θ⁻ ← lerp(θ⁻, θ, 1 − (1 − τ))``.

What TorchRL/tensordict provide here: the parameter stack
(``TensorDict.from_modules(..., as_module=True)``, a ``TensorDictParams`` [P]), the functional
call under ``torch.vmap`` (``TensorDict.to_module``), and the replay storage
(``ReplayBuffer`` over a ``LazyTensorStorage`` whose every slot holds one transition per
member: shape ``[capacity, P]``).  What is written here: the vmapped TD0 loss (``DQNLoss``
holds one parameter set and cannot be vmapped over members), per-member clipping, per-member
replay indices, and ε-greedy acting with per-member streams.

Shared counters (all members advance in lockstep): the update count (target syncs, Adam's
step), the frames collected per member (ε's linear schedule, as ``EGreedyModule``'s), and the
act and replay counters of the random streams.  Member k's random numbers are
:mod:`introspective_dqn.core.rng` streams keyed by its seed alone, so member k's replay indices and
ε-greedy draws do not depend on the other members or on P.

Self-imitation (Oh et al. 2018; ``agent.sil_weight`` = w > 0, docs/deviations.md): with a queue
attached (:attr:`PopulationDQNLearner.sil_queue`, the members' introspective
:class:`~introspective_dqn.core.queue.ExperienceQueue`), each gradient step adds to L_k

    w · (1/B) Σ_j ½ · max(R_j − Q(s_j, a_j; θ_k), 0)²

over B = ``batch_size`` entries (s_j, a_j, R_j) drawn uniformly, with replacement, from member k's
queue (its own stream, ``rng.Purpose.SELF_IMITATION``, at counter ``n_updates``), R_j the
entry's Monte Carlo return (eq. 3, the agent's γ); nothing for a member whose queue is empty.

Two implementations of the forward pass give the same function (tested against each other
and against ``DQNLoss``): ``impl="vmap"`` (any module, ``vmap`` + ``to_module``) and
``impl="bmm"`` (the :class:`~introspective_dqn.qfunctions.mlp.MLPQ` of Linear/ReLU layers as
``baddbmm`` over the stacked weights, without ``vmap``'s per-call overhead); ``"auto"`` takes
``bmm`` for an ``MLPQ``.  See docs/deviations.md "Neural populations".
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.objectives.common import AUTO_LOSS_MASK_KEYS

from introspective_dqn.core import rng
from introspective_dqn.learners.q_lambda import draw_exploration, epsilon_greedy
from introspective_dqn.qfunctions.mlp import MLPQ

__all__ = ["PopulationDQNLearner", "member_grad_norms"]

#: lanes of the members' counter-based streams (counter = n * _LANES + lane)
_ACT, _REPLAY, _LANES = 0, 1, 2
#: the fewest rows a batched GEMM gets (smaller matrices are zero-padded to it; see ``_mlp``)
MIN_ROWS = 16
#: the keys of a transition the TD0 loss reads
_KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "terminated"))


def member_grad_norms(grads: Sequence[torch.Tensor]) -> torch.Tensor:
    """``[P]``: the global 2-norm of each member's gradient over all stacked tensors ``[P, ...]``
    (``clip_grad_norm_``'s total norm, member by member: the norm of the per-tensor norms)."""
    per_tensor = torch.stack([torch.linalg.vector_norm(g.flatten(1), 2, dim=1) for g in grads])  # [n, P]
    return torch.linalg.vector_norm(per_tensor, 2, dim=0)


def _mlp_layers(model: nn.Module) -> list[tuple[tuple[str, ...], bool]] | None:
    """``[(parameter prefix, ReLU after?)]`` of an :class:`MLPQ` made of Linear/ReLU, else ``None``."""
    if not isinstance(model, MLPQ) or not isinstance(model.head, nn.Linear):
        return None
    layers: list[tuple[tuple[str, ...], bool]] = []
    for name, m in model.trunk.named_children():
        if isinstance(m, nn.Linear) and m.bias is not None:
            layers.append((("trunk", name), False))
        elif isinstance(m, nn.ReLU) and layers and not layers[-1][1]:
            layers[-1] = (layers[-1][0], True)
        else:
            return None
    return layers + [(("head",), False)] if model.head.bias is not None else None


class PopulationDQNLearner:
    """ε-greedy acting, per-member replay, the TD0 DQN loss, target updates and Adam for P members.

    Args:
        a: the ``agent=dqn`` config (:class:`~introspective_dqn.config.DQNConfig`); only
            ``estimator=td0`` is supported.
        models: P modules of identical structure, ``obs [..., d] -> Q [..., A]`` (each member's
            initial network, e.g. :class:`~introspective_dqn.qfunctions.mlp.MLPQ` built under
            seed ``s + k``).  Their parameters are copied into the stack; the modules are not
            trained.
        n_actions: A.
        frames: the run's length in frames per member (ε's schedule spans a fraction of it).
        seeds: ``[P]`` member seeds for the replay and ε-greedy streams.
        device: where the replay storage lives (the parameters stay where ``models`` are).
        impl: ``"auto"``, ``"vmap"`` or ``"bmm"`` (see the module docstring).
    """

    def __init__(self, a, models: Sequence[nn.Module], n_actions: int, frames: int, seeds,
                 device: torch.device | str = "cpu", impl: str = "auto"):
        if a.estimator != "td0":
            raise ValueError(f"the population DQN learner implements the TD0 estimator only, got "
                             f"agent.estimator={a.estimator}")
        if len(models) < 1:
            raise ValueError("a population needs at least one member")
        seeds = torch.as_tensor(seeds, dtype=torch.int64).reshape(-1)
        if seeds.numel() != len(models):
            raise ValueError(f"{len(models)} members but {seeds.numel()} seeds")
        layers = _mlp_layers(models[0])
        if impl == "auto":
            impl = "bmm" if layers is not None else "vmap"
        if impl not in ("vmap", "bmm"):
            raise ValueError(f"impl must be auto, vmap or bmm, got {impl!r}")
        if impl == "bmm" and layers is None:
            raise ValueError("impl='bmm' needs an MLPQ of Linear (with bias) and ReLU layers")
        self.a, self.impl, self.population, self.n_actions = a, impl, len(models), int(n_actions)
        self.gamma = torch.tensor(float(a.gamma))  # a float32 tensor, as TD0Estimator's buffer
        self.double_dqn = bool(a.double_dqn)
        self.max_grad_norm = a.max_grad_norm

        # ONLINE AND TARGET NETWORKS: [P]-stacked parameters (new leaves; the models keep theirs)
        self.params = TensorDict.from_modules(*models, as_module=True)
        self.target = self.params.data.clone()
        self._base = copy.deepcopy(models[0]).to("meta")
        self._layers = layers
        if impl == "vmap":
            def q_one(p: TensorDictBase, obs: torch.Tensor) -> torch.Tensor:
                with p.to_module(self._base):
                    return self._base(obs)

            self._vq = torch.vmap(q_one)

        # REPLAY: slot t holds one transition per member ([capacity, P]); member k reads column k only
        self.rb = ReplayBuffer(storage=LazyTensorStorage(a.buffer_size, device=device), batch_size=a.batch_size)
        self.keys = rng.member_keys(seeds)
        self._members = torch.arange(self.population, device=device)[:, None]

        self.optim = torch.optim.Adam(self.params.parameters(), lr=a.lr)
        self.sync_every = max(1, a.target_update * getattr(a, 'gradient_steps', 1) // a.train_frequency)  # in gradient steps, as DQNLearner
        self.hard = a.tau >= 1.0
        self.annealing = max(1, int(a.exploration_fraction * frames))
        #: ``(obs [P, B, d], action [P, B], next_obs, terminated [P, B]) -> F [P, B]`` added to the
        #: replayed reward at each sample (None: the stored reward is used as it is)
        self.shaping_fn = None
        #: self-imitation (module docstring): the members' queue (None: off) and its weight, a float
        #: or ``[P]`` values; the last step's SIL loss ``[P]`` (None before one)
        self.sil_queue = None
        self.sil_weight: float | torch.Tensor = float(getattr(a, "sil_weight", 0.0))
        self.last_sil_loss: torch.Tensor | None = None
        self._sil_keys = rng.purpose_keys(self.keys, rng.Purpose.SELF_IMITATION)
        self.n_updates = 0  # gradient steps (each member takes one per update)
        self.n_acts = 0     # act() calls (one action per member each)
        self.frames = 0     # frames collected per member (ε's schedule)

    # ------------------------------------------------------------------ values
    def q_values(self, params: TensorDictBase, obs: torch.Tensor) -> torch.Tensor:
        """``obs [P, N, d] -> Q [P, N, A]`` under the stacked ``params`` (member k's on row k)."""
        if self.impl == "vmap":
            return self._vq(params, obs)
        return self._mlp(params, obs, self._layers)

    @staticmethod
    def _mlp(params: TensorDictBase, obs: torch.Tensor, layers) -> torch.Tensor:
        """The Linear/ReLU ``layers`` as ``baddbmm`` over the stacked weights.  Fewer than
        :data:`MIN_ROWS` rows are padded to it: MKL computes a row of a small GEMM (M < 12 here)
        in other kernels, with other roundings, depending on M and on the batch count, so a
        member's Φ and actions would depend on the other members (docs/deviations.md)."""
        n = obs.shape[-2]
        x = obs if n >= MIN_ROWS else torch.cat([obs, obs.new_zeros(*obs.shape[:-2], MIN_ROWS - n, obs.shape[-1])], -2)
        for prefix, relu in layers:
            w, b = params[prefix + ("weight",)], params[prefix + ("bias",)]
            x = torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))
            if relu:
                x = x.relu_()  # in place: baddbmm's backward does not read its output
        return x if n >= MIN_ROWS else x[..., :n, :]

    def embed(self, params: TensorDictBase, obs: torch.Tensor) -> torch.Tensor:
        """``obs [P, N, d] -> h [P, N, H]``: the penultimate activations (the trunk of an
        :class:`MLPQ`, what the head reads) under the stacked ``params``."""
        if self._layers is None:
            raise ValueError("embeddings need an MLPQ of Linear and ReLU layers")
        return self._mlp(params, obs, self._layers[:-1])

    @property
    def epsilon(self) -> float:
        """ε after ``frames`` frames: linear from ``eps_start`` to ``eps_end`` over the annealing span."""
        a = self.a
        return max(a.eps_end, a.eps_start - self.frames * (a.eps_start - a.eps_end) / self.annealing)

    def step_exploration(self, frames: int) -> None:
        """Advance ε's schedule by the frames each member collected (``EGreedyModule.step``)."""
        self.frames += int(frames)

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """ε-greedy actions ``[P]`` for ``obs [P, d]`` (one env per member); greedy ties broken
        uniformly; member k's draws are its stream at counter ``n_acts``."""
        q = self.q_values(self.params.data, obs.unsqueeze(1)).squeeze(1)
        u = rng.uniform(self.keys.to(q.device), self.n_acts * _LANES + _ACT, self.n_actions + 2)
        action, _ = epsilon_greedy(q, *draw_exploration(u, self.epsilon, self.n_actions))
        self.n_acts += 1
        return action

    # ------------------------------------------------------------------ replay
    def extend(self, batch: TensorDictBase) -> None:
        """Store transitions ``[P, T]`` (member-leading, as a collector over P envs gives them) or
        ``[P]`` (one step); row k is member k's.  Only the keys the loss reads are kept
        (observation, action, next observation, reward, terminated)."""
        if batch.batch_dims not in (1, 2) or batch.batch_size[0] != self.population:
            raise ValueError(f"extend expects transitions [P={self.population}, T] or [P], got {tuple(batch.batch_size)}")
        for key in AUTO_LOSS_MASK_KEYS:
            if key in batch.keys(True):
                raise ValueError(f"transitions carry the loss mask {key!r}, which this learner does not apply")
        missing = [k for k in _KEYS if k not in batch.keys(True)]
        if missing:
            raise ValueError(f"transitions lack {missing}")
        batch = batch.select(*_KEYS)  # only what the loss reads: sampling gathers every stored key
        self.rb.extend(batch.unsqueeze(0) if batch.batch_dims == 1 else batch.transpose(0, 1))

    def ready(self, collected: int) -> bool:
        """Learning starts once ``learning_starts`` frames (per member) and a batch are in the buffer."""
        return collected >= self.a.learning_starts and len(self.rb) >= self.a.batch_size

    def sample(self) -> TensorDictBase:
        """``[P, B]`` transitions: row k drawn uniformly with replacement from member k's own
        column, by member k's stream at counter ``n_updates``."""
        n = len(self.rb)
        if n == 0:
            raise RuntimeError("the replay buffer is empty")
        u = rng.uniform(self.keys, self.n_updates * _LANES + _REPLAY, self.a.batch_size)
        idx = (u * n).long().clamp_(max=n - 1).to(self._members.device)
        return self.rb.storage.get((idx, self._members.expand_as(idx)))

    # ------------------------------------------------------------------ loss and update
    def loss(self, sample: TensorDictBase) -> torch.Tensor:
        """``[P]``: each member's TD0 DQN loss on its own rows of ``sample [P, B]`` (graph to θ)."""
        obs, action = sample["observation"], sample["action"]
        nxt = sample["next"]
        pred = self.q_values(self.params, obs).gather(-1, action.unsqueeze(-1)).squeeze(-1)  # [P, B]
        with torch.no_grad():
            q_next = self.q_values(self.target, nxt["observation"])  # [P, B, A]
            if self.double_dqn:  # the online network picks b*, the target network values it
                b = self.q_values(self.params.data, nxt["observation"]).argmax(-1, keepdim=True)
            else:
                b = q_next.argmax(-1, keepdim=True)
            next_value = q_next.gather(-1, b)  # [P, B, 1]
            reward, terminated = nxt["reward"], nxt["terminated"]
            if self.shaping_fn is not None:  # F under the current potential (loss-side shaping)
                f = self.shaping_fn(obs, action, nxt["observation"], terminated.squeeze(-1))
                reward = reward + f.unsqueeze(-1).to(reward.dtype)
            target = (reward + self.gamma * (~terminated).int() * next_value).squeeze(-1)
        return F.mse_loss(pred, target, reduction="none").mean(-1)

    def sil_loss(self, queue) -> torch.Tensor:
        """``[P]``: each member's self-imitation loss (module docstring) on ``batch_size`` entries drawn
        from its own rows of ``queue`` by its stream at counter ``n_updates`` (graph to θ; 0 for a
        member whose queue is empty)."""
        u = rng.uniform(self._sil_keys, self.n_updates, self.a.batch_size)  # [P, B]
        obs, action, ret = queue.entries_at(queue.draw(u))  # [P, B, d], [P, B], [P, B]
        dev = self._members.device
        pred = self.q_values(self.params, obs.to(dev)).gather(-1, action.to(dev).unsqueeze(-1)).squeeze(-1)
        gap = (ret.to(dev) - pred).clamp(min=0.0)
        return torch.where(queue.size.to(dev) > 0, 0.5 * gap.square().mean(-1), torch.zeros((), device=dev))

    def update(self):
        """One gradient step for every member on its own replay sample (and its self-imitation loss,
        with a queue attached and a weight > 0: :attr:`last_sil_loss`); returns ``(TD loss [P],
        sample [P, B], synced)``, where ``synced`` says the target networks were just copied from
        the online ones."""
        sample = self.sample()
        loss = self.loss(sample)
        total = loss
        w = self.sil_weight
        if self.sil_queue is not None and (bool((w > 0).any()) if isinstance(w, torch.Tensor) else w > 0):
            sil = self.sil_loss(self.sil_queue)
            total = loss + sil * (w.to(sil) if isinstance(w, torch.Tensor) else w)
            self.last_sil_loss = sil.detach()
        self.optim.zero_grad(set_to_none=True)
        total.sum().backward()  # θ_k only enters L_k: member k's gradient is ∇L_k
        if self.max_grad_norm is not None:
            self._clip(self.max_grad_norm)
        self.optim.step()
        self.n_updates += 1
        synced = self.hard and self.n_updates % self.sync_every == 0
        with torch.no_grad():
            if synced:
                self.target.update_(self.params.data)
            elif not self.hard:
                self.target.lerp_(self.params.data, 1 - (1 - self.a.tau))
        return loss.detach(), sample, synced

    @torch.no_grad()
    def _clip(self, max_norm: float) -> None:
        """``clip_grad_norm_`` per member: g_k ← g_k · min(1, max_norm / (‖g_k‖ + 1e-6))."""
        grads = [p.grad for p in self.params.parameters() if p.grad is not None]
        coef = (max_norm / (member_grad_norms(grads) + 1e-6)).clamp(max=1.0)
        for g in grads:
            g.mul_(coef.view((-1,) + (1,) * (g.dim() - 1)))

    @torch.no_grad()
    def mean_q(self, sample: TensorDictBase) -> torch.Tensor:
        """``[P]``: each member's mean max-Q over its sample's observations (``losses/q_values``)."""
        return self.q_values(self.params.data, sample["observation"]).amax(-1).mean(-1)

    # ------------------------------------------------------------------ state
    def member_state_dict(self, k: int, target: bool = False) -> dict[str, torch.Tensor]:
        """Member k's online (or target) parameters, keyed as the model's ``state_dict``."""
        src = self.target if target else self.params.data
        return {key: v.clone() for key, v in src[k].flatten_keys(".").items()}

    def state_dict(self) -> dict:
        return {"params": self.params.data.flatten_keys(".").to_dict(), "target": self.target.flatten_keys(".").to_dict(),
                "optim": self.optim.state_dict(), "replay_buffer": self.rb.state_dict(),
                "n_updates": self.n_updates, "n_acts": self.n_acts, "frames": self.frames}

    def load_state_dict(self, state: dict) -> None:
        for name, dst in (("params", self.params.data), ("target", self.target)):
            src = state[name]
            if not isinstance(src, TensorDictBase):
                src = TensorDict(src, batch_size=dst.batch_size).unflatten_keys(".")
            dst.update_(src)
        self.optim.load_state_dict(state["optim"])
        self.rb.load_state_dict(state["replay_buffer"])
        self.n_updates, self.n_acts, self.frames = int(state["n_updates"]), int(state["n_acts"]), int(state["frames"])
