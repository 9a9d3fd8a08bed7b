"""Online Watkins Q(λ) with a neural Q, batched over a population with ``torch.func``.

Semi-gradient Watkins Q(λ) (Sutton & Barto 2018, §12.10) with accumulating
traces over the network parameters θ of each member:

    δ_t = r_t + F_t + γ (1 − term_t) max_b Q(s_{t+1}, b; θ) − Q(s_t, a_t; θ)
    e   ← γλ e + ∇_θ Q(s_t, a_t; θ)
    θ   ← θ + α δ_t e
    e   ← 0  if a_{t+1} is exploratory or the episode ended

With ``optimizer="adam"`` (the default of ``qfunction=mlp``) the step θ ← θ + αδe is
replaced by one Adam step (Kingma & Ba 2015, Alg. 1; the same arithmetic as
``torch.optim.Adam``) on the update direction g = −δ e, i.e. Adam's per-parameter
normalisation applied to the semi-gradient TD(λ) step.  Plain SGD on raw CartPole
observations either never leaves the constant policy of the initial network or diverges
(docs/deviations.md, "Neural Q(λ)"); Adam is also the DQN path's optimiser.

No bootstrap at a terminal state; a time-limit truncation bootstraps.  The P
members' parameters are stacked (``torch.func.stack_module_state``) and every
quantity above is one ``vmap`` over members of ``functional_call`` /
``grad_and_value``; members never mix (tested).  The environment is the same
TorchRL env as DQN (GymWrapper over ``gym.make_vec``, sub-env k = member k),
stepped directly with ``step_and_maybe_reset`` — one step per member per update
(a ``Collector`` with ``frames_per_batch=P`` is slower per step; see
``benchmarks/bench_dqn.py``).  Shaping is Alg. 1's F with a′ the action chosen
in s′, exactly as in the tile Q(λ) loop; the loop is
:mod:`introspective_dqn.runners.q_lambda_neural`.

:class:`TrunkSnapshot` is the embedding similarity of the neural path (paper §5's
future work): the penultimate activations h(s) of each member's network under a
snapshot of its trunk parameters, refreshed by the loop every
``similarity.refresh_every`` steps.
"""

from __future__ import annotations

import copy

import torch
from torch.func import functional_call, grad_and_value, stack_module_state, vmap

from introspective_dqn.core import rng
from introspective_dqn.core.similarity import EmbeddingSimilarity
from introspective_dqn.learners.q_lambda import draw_exploration, epsilon_greedy

__all__ = ["NeuralWatkinsQLambda", "TrunkSnapshot"]


class NeuralWatkinsQLambda:
    """P independent neural Q-functions with eligibility traces over their parameters.

    Args:
        models: P modules of identical structure (each member's initial network).
        gamma, lam, alpha, epsilon: γ, λ, the step size α (SGD's, or Adam's learning rate), ε.
        seeds: member seeds ``[P]`` for the ε-greedy streams (:mod:`introspective_dqn.core.rng`).
        optimizer: ``"sgd"`` (θ ← θ + αδe, Sutton & Barto 2018 §12.10) or ``"adam"`` (see above).
        betas, adam_eps: Adam's β₁, β₂ and ε (``torch.optim.Adam``'s defaults).
    """

    OPTIMIZERS = ("sgd", "adam")

    def __init__(self, models: list[torch.nn.Module], gamma: float, lam: float, alpha: float, epsilon: float,
                 seeds, optimizer: str = "sgd", betas: tuple[float, float] = (0.9, 0.999), adam_eps: float = 1e-8):
        if optimizer not in self.OPTIMIZERS:
            raise ValueError(f"optimizer must be one of {self.OPTIMIZERS}, got {optimizer!r}")
        params, buffers = stack_module_state(models)
        self.params = {k: v.detach().clone() for k, v in params.items()}
        self.buffers = buffers
        self.base = copy.deepcopy(models[0]).to("meta")
        self.traces = {k: torch.zeros_like(v) for k, v in self.params.items()}
        self.gamma, self.lam, self.alpha, self.epsilon = float(gamma), float(lam), float(alpha), float(epsilon)
        self.keys = rng.member_keys(torch.as_tensor(seeds, dtype=torch.int64))
        self.population = len(models)
        self.t = 0
        self.optimizer, self.betas, self.adam_eps = optimizer, (float(betas[0]), float(betas[1])), float(adam_eps)
        # Adam's first and second moments, elementwise, so stacking the members keeps them separate
        self.adam_m = {k: torch.zeros_like(v) for k, v in self.params.items()} if optimizer == "adam" else {}
        self.adam_v = {k: torch.zeros_like(v) for k, v in self.params.items()} if optimizer == "adam" else {}

        def q_one(p, b, obs):
            return functional_call(self.base, (p, b), (obs,))

        def q_sa(p, b, obs, a):
            return functional_call(self.base, (p, b), (obs,)).gather(-1, a[None]).squeeze(-1)

        self._q = vmap(q_one)
        self._grad_q = vmap(grad_and_value(q_sa))

    # --------------------------------------------------------------- values
    @torch.no_grad()
    def q_values(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs [P, d]`` (or ``[P, N, d]``) → ``[P, A]`` (``[P, N, A]``) under each member's θ."""
        return self._q(self.params, self.buffers, obs)

    def act(self, q: torch.Tensor, purpose: rng.Purpose = rng.Purpose.NEXT_ACTION):
        """ε-greedy ``(action [P], exploratory [P])``; random numbers keyed by (member seed, step, purpose)."""
        u = rng.uniform(self.keys, self.t * rng.LANES_PER_STEP + int(purpose), q.shape[-1] + 2)
        return epsilon_greedy(q, *draw_exploration(u, self.epsilon, q.shape[-1]))

    # --------------------------------------------------------------- update
    @torch.no_grad()
    def update(self, obs, action, reward, max_q_next, term, cut, shaping=None) -> torch.Tensor:
        """One Watkins Q(λ) step for every member; returns δ ``[P]``.  ``cut [P]``: zero the traces after."""
        with torch.enable_grad():
            grads, q_sa = self._grad_q(self.params, self.buffers, obs, action)
        target = reward + self.gamma * max_q_next * (~term)
        if shaping is not None:
            target = target + shaping
        delta = (target - q_sa).detach()
        keep = (~cut).to(delta.dtype)
        b1, b2 = self.betas
        step = self.t + 1  # Adam's bias-correction count: every member takes one step per update
        for k, p in self.params.items():
            e = self.traces[k]
            shape = (-1,) + (1,) * (p.dim() - 1)
            e.mul_(self.gamma * self.lam).add_(grads[k])
            if self.optimizer == "sgd":
                p.add_(self.alpha * delta.view(shape) * e)
            else:  # Adam on g = -δe, written as torch.optim.Adam computes it
                g = -delta.view(shape) * e
                m, v = self.adam_m[k], self.adam_v[k]
                m.lerp_(g, 1.0 - b1)
                v.mul_(b2).addcmul_(g, g, value=1.0 - b2)
                denom = (v.sqrt() / (1.0 - b2 ** step) ** 0.5).add_(self.adam_eps)
                p.addcdiv_(m, denom, value=-self.alpha / (1.0 - b1 ** step))
            e.mul_(keep.view(shape))
        self.t += 1
        return delta

    def state_dict(self) -> dict:
        state = {"params": self.params, "traces": self.traces, "t": self.t}
        if self.optimizer == "adam":
            state["adam_m"], state["adam_v"] = self.adam_m, self.adam_v
        return state

    def load_state_dict(self, state: dict) -> None:
        if (self.optimizer == "adam") != ("adam_m" in state):
            raise ValueError(f"the checkpoint's neural Q(λ) was trained with a different optimizer than "
                             f"qfunction.optimizer={self.optimizer}")
        for k in self.params:
            self.params[k].copy_(state["params"][k])
            self.traces[k].copy_(state["traces"][k])
            if self.optimizer == "adam":
                self.adam_m[k].copy_(state["adam_m"][k])
                self.adam_v[k].copy_(state["adam_v"][k])
        self.t = int(state["t"])

    def member_module(self, prefix: str = "") -> dict[str, torch.Tensor]:
        """The stacked parameters whose names start with ``prefix`` (prefix stripped)."""
        return {k[len(prefix):]: v for k, v in self.params.items() if k.startswith(prefix)}


class TrunkSnapshot:
    """h(s) of every member's trunk (``MLPQ.trunk``) under a snapshot of its parameters.

    ``similarity`` is the :class:`~introspective_dqn.core.similarity.EmbeddingSimilarity` over it
    (queries ``[1|P, N, d]`` are embedded by each member's own snapshot, vmapped);
    :meth:`refresh` copies the agent's current trunk parameters into the snapshot and tells
    the similarity (its cached entry embeddings are then stale).
    """

    def __init__(self, agent: NeuralWatkinsQLambda, trunk: torch.nn.Module, bandwidth: float | None = None,
                 bandwidth_scale: float = 1.0):
        self.agent = agent
        meta = copy.deepcopy(trunk).to("meta")
        self.params = {k: v.clone() for k, v in agent.member_module("trunk.").items()}
        embed = vmap(lambda p, x: functional_call(meta, p, (x,)))
        P = agent.population
        self.similarity = EmbeddingSimilarity(lambda x: embed(self.params, x.expand(P, *x.shape[1:])),
                                              bandwidth=bandwidth, bandwidth_scale=bandwidth_scale)

    def refresh(self) -> None:
        self.params.update({k: v.clone() for k, v in self.agent.member_module("trunk.").items()})
        self.similarity.refresh()

    def state_dict(self) -> dict:
        return self.params

    def load_state_dict(self, state: dict) -> None:
        self.params.update(state)
