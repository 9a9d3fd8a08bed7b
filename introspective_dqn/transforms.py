"""Introspective shaping as a TorchRL :class:`~torchrl.envs.transforms.Transform` (paper §3).

It implements, inside a TorchRL env, Alg. 1's shaping side: the potential Φ(s, a) of eq. 4 over
the priority queue (§3.2), F = γ Φ(s', a') − Φ(s, a) (Alg. 1 line 13), the episode list SC
(line 14) and, at each episode end, the Monte Carlo returns of eq. 3 offered to the queue
through Alg. 2's FILTER (lines 18-22).

:class:`IntrospectiveShaping` is the one a TorchRL user appends::

    env.append_transform(IntrospectiveShaping(capacity=1000, rho=0.2, gamma=0.99))

It learns the observation size, the number of actions, the batch shape and a default σ from
the parent env's specs when it is appended, owns the queue, recorder and similarity as
submodules (``state_dict``, TorchRL's ``Checkpoint`` and ``env.to(device)`` carry them,
``clone()`` shares them), and writes per step

* ``("next", "phi")`` = Φ(s_t, a_t) under the queue as it stands at step t (eq. 4);
* ``("next", "phi_next")`` = Φ(s_{t+1}, â), â the greedy action of ``q_fn`` (or the
  action maximising Φ(s_{t+1}, ·)); 0 where s_{t+1} is terminal;
* with ``next_action="greedy"`` (the default): ``("next", "shaping")`` = F with a' = â and
  ``("next", "shaped_reward")`` = r + F, registered in the env's *reward* spec, so
  ``RewardSum``, ``DQNLoss.set_keys`` and loggers see it;
* with ``next_action="taken"`` (exact look-ahead advice, a' = the next action taken): F is
  complete only once step t+1 is collected; :meth:`IntrospectiveShaping.stream` returns the
  :class:`TakenShapingStream` that completes it over collector batches.

Sub-env k of the env's batch is queue member k.  Φ of a finished step is computed before its
episode enters the queue, so Φ is fixed within an episode.  Episode ends raised by a later
transform (``StepCounter(max_steps=...)`` appended after the shaping, or the collector's
``max_frames_per_traj``) are seen too: a step is settled once the whole chain has run (the
post-step hook of collectors and ``env.rollout``, else the next step or reset).

:class:`BatchIntrospectiveShaping` is the same computation over whole collector batches (a
``Collector(postproc=...)``), used by the DQN runners; it and
:meth:`IntrospectiveShaping.from_parts` take the parts (queue, recorder, potential) built by hand.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from functools import partial

import torch
from tensordict import TensorDict, TensorDictBase, unravel_key
from torch import Tensor, nn
from torchrl.data import Categorical, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.transforms import Compose, Transform, TransformedEnv

from introspective_dqn.core.potential import QueuePotential
from introspective_dqn.core.queue import ExperienceQueue
from introspective_dqn.core.shaping import IntrospectionRecorder, shaping_reward
from introspective_dqn.core.similarity import EmbeddingSimilarity, GaussianSimilarity

__all__ = ["IntrospectiveShaping", "BatchIntrospectiveShaping", "taken_shaping", "TakenShapingStream"]

PHI = "phi"
PHI_NEXT = "phi_next"
SHAPING = "shaping"
SHAPED_REWARD = "shaped_reward"
#: the fewest steps a batched Φ query gets (shorter batches are zero-padded): MKL rounds the rows
#: of a 5-11 row GEMM differently for one batch than for several (docs/deviations.md)
MIN_QUERY_STEPS = 16
#: a spec bound at or beyond this magnitude counts as unbounded for the default σ
UNBOUNDED = 1e6
_MODES = ("max_product", "nearest")
_NEXT_ACTIONS = ("greedy", "taken")


class _ShapingBase(Transform):
    """The parts-based per-step shaping (Alg. 1 lines 13-14, 18-22), the base of both transforms.

    Args:
        potential: ``phi(obs [P, B, d], action [P, B]) -> [P, B]``, e.g. a
            :class:`~introspective_dqn.core.potential.QueuePotential` over ``recorder.queue``.
        recorder: the episode recorder feeding the queue (None: the potential is
            static, e.g. RLfD).
        gamma: discount of F.
        n_actions: number of discrete actions.
        next_action: ``"taken"`` or ``"greedy"`` (see the module docstring).
        q_fn: ``obs [..., d] -> Q [..., A]`` for the greedy â (None: argmax of Φ).
        obs_key, action_key: where the (flat) observation and the action live;
            the action may be an index or one-hot.
    """

    def __init__(
        self,
        potential,
        recorder: IntrospectionRecorder | None,
        gamma: float,
        n_actions: int,
        next_action: str = "taken",
        q_fn: Callable[[Tensor], Tensor] | None = None,
        obs_key: str = "observation",
        action_key: str = "action",
    ) -> None:
        if next_action not in _NEXT_ACTIONS:
            raise ValueError(f"{type(self).__name__}: next_action must be taken|greedy, got {next_action!r}")
        super().__init__(in_keys=[obs_key], out_keys=[PHI, PHI_NEXT])
        self.potential = potential
        self.recorder = recorder
        self.gamma = float(gamma)
        self.n_actions = int(n_actions)
        self.next_action = next_action
        self.q_fn = q_fn
        self.obs_key, self.action_key = obs_key, action_key

    # ---------------------------------------------------------------- helpers
    def _flat(self, x: Tensor, batch: torch.Size, trailing: int) -> Tensor:
        P = batch.numel()
        return x.reshape(P, *x.shape[len(batch):]) if trailing else x.reshape(P)

    def _action_index(self, a: Tensor, batch: torch.Size) -> Tensor:
        if a.dim() > len(batch):  # one-hot [..., A]
            a = a.reshape(batch.numel(), -1).argmax(-1)
        return a.reshape(batch.numel()).long()

    def _bootstrap_actions(self, obs: Tensor) -> Tensor:
        """â ``[P, T]`` in ``obs [P, T, d]``: greedy w.r.t. ``q_fn``, else argmax_a Φ(s', a)."""
        if self.q_fn is not None:
            with torch.no_grad():
                return self.q_fn(obs).argmax(-1)
        P, T, d = obs.shape
        A = self.n_actions
        acts = torch.arange(A, device=obs.device).repeat(P, T)
        phis = self.potential.phi(obs.repeat_interleave(A, dim=1), acts)
        return phis.view(P, T, A).argmax(-1)

    def _bootstrap_action(self, obs: Tensor) -> Tensor:
        """â ``[P]`` in ``obs [P, d]``."""
        return self._bootstrap_actions(obs[:, None, :])[:, 0]

    def _phi(self, obs: Tensor, action: Tensor) -> Tensor:
        return self.potential.phi(obs[:, None, :], action[:, None])[:, 0]

    # ------------------------------------------------------------------- step
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        batch = next_tensordict.batch_size
        obs = self._flat(tensordict.get(self.obs_key), batch, 1).float()
        act = self._action_index(tensordict.get(self.action_key), batch)
        nobs = self._flat(next_tensordict.get(self.obs_key), batch, 1).float()
        rew = next_tensordict.get("reward").reshape(batch.numel())
        term = next_tensordict.get("terminated").reshape(batch.numel())
        trunc = next_tensordict.get("truncated").reshape(batch.numel()) & ~term
        done = term | trunc

        phi = self._phi(obs, act)
        if self.next_action == "greedy" or bool(trunc.any()):
            phi_next = self._phi(nobs, self._bootstrap_action(nobs))
            phi_next = torch.where(term | (~trunc if self.next_action == "taken" else torch.zeros_like(term)),
                                   torch.zeros_like(phi_next), phi_next)
        else:
            phi_next = torch.zeros_like(phi)
        if self.recorder is not None:
            self.recorder.record(obs, act, rew.float())  # Alg. 1 line 14
            if bool(done.any()):
                self.recorder.end_episodes(done)  # Alg. 1 lines 18-22 (after Φ of this step)
        shape = (*batch, 1)
        next_tensordict.set(PHI, phi.reshape(shape))
        next_tensordict.set(PHI_NEXT, phi_next.reshape(shape))
        if self.next_action == "greedy":
            f = shaping_reward(phi, phi_next, self.gamma, term)
            next_tensordict.set(SHAPING, f.reshape(shape))
            next_tensordict.set(SHAPED_REWARD, (rew + f).reshape(shape).to(next_tensordict.get("reward").dtype))
        return next_tensordict

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        batch = tensordict_reset.batch_size
        if self.recorder is not None:  # a reset without a done drops the partial episode
            mask = None if tensordict is None else tensordict.get("_reset", None)
            if mask is None:
                self.recorder.reset()
            else:
                self.recorder.reset(mask.reshape(batch.numel()).to(self.recorder.length.device))
        zeros = torch.zeros((*batch, 1), dtype=torch.float32, device=tensordict_reset.device)
        for key in self._keys():
            tensordict_reset.set(key, zeros.clone())
        return tensordict_reset

    def _keys(self) -> list[str]:
        return [PHI, PHI_NEXT] + ([SHAPING, SHAPED_REWARD] if self.next_action == "greedy" else [])

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = (*observation_spec.shape, 1)
        for key in self._keys():
            observation_spec[key] = Unbounded(shape=shape, dtype=torch.float32, device=observation_spec.device)
        return observation_spec


def _sibling(key, name: str):
    """``name`` next to ``key`` (``"reward"`` -> ``"terminated"``; ``("agents", "reward")`` -> ``("agents", name)``)."""
    key = unravel_key(key)
    return (*key[:-1], name) if isinstance(key, tuple) else name


def _keys_of(spec: Composite) -> list:
    return [unravel_key(k) for k in spec.keys(True, True)]


def _default_sigma(spec, d: int) -> Tensor:
    """σ ``[d]`` from an observation spec: a tenth of each bounded dim's range, 1 where unbounded."""
    space = getattr(spec, "space", None)
    low, high = getattr(space, "low", None), getattr(space, "high", None)
    if low is None or high is None:
        return torch.ones(d)
    low = low.detach().cpu().double().reshape(-1, d)[0]
    high = high.detach().cpu().double().reshape(-1, d)[0]
    width = (high - low) / 10.0
    bounded = (torch.isfinite(low) & torch.isfinite(high) & (low.abs() < UNBOUNDED) & (high.abs() < UNBOUNDED)
               & (width > 0))
    return torch.where(bounded, width, torch.ones_like(width)).float()


def _module_q_fn(module, obs_key, n_actions_hint=None) -> Callable[[Tensor], Tensor]:
    """``obs -> Q`` of a TensorDict module writing ``"action_value"`` (e.g. a ``QValueActor``)."""
    out_keys = [unravel_key(k) for k in getattr(module, "out_keys", [])]
    key = "action_value" if "action_value" in out_keys else (out_keys[0] if out_keys else "action_value")

    def q_fn(obs: Tensor) -> Tensor:
        return module(TensorDict({obs_key: obs}, batch_size=obs.shape[:-1])).get(key)

    return q_fn


def _check_positive_int(name: str, value, allow_none: bool = False):
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"IntrospectiveShaping: {name} must be a positive int, got {value!r}")
    return value


class IntrospectiveShaping(_ShapingBase):
    """Introspective reward shaping for a TorchRL env with a flat observation and a discrete action.

    Eq. 4's potential Φ(s, a) = ρ max g(s, s_i) q_i over a priority queue of the agent's own best
    steps (§3.2), F = γ Φ(s', a') − Φ(s, a) (Alg. 1 line 13) written as ``("next", "shaped_reward")``
    = r + F, and the queue fed, at each episode end, with the episode's Monte Carlo returns (eq. 3)
    through FILTER (Alg. 1 lines 14 and 18-22, Alg. 2).  ``("next", "reward")`` stays the env's.

    Append it to the env: it reads the observation size, the number of actions, the batch shape
    (one queue row per sub-env) and a default σ from the specs of the env it is appended to, and
    builds its queue (:class:`~introspective_dqn.core.queue.ExperienceQueue`), recorder
    (:class:`~introspective_dqn.core.shaping.IntrospectionRecorder`), similarity (eq. 1) and potential
    (:class:`~introspective_dqn.core.potential.QueuePotential`) there.  They are submodules, so
    ``state_dict()`` / ``load_state_dict()`` (of the transform, the env or a ``Collector``),
    TorchRL's ``Checkpoint`` and ``env.to(device)`` carry the queue and the episode in flight;
    ``clone()`` shares them (as TorchRL's clones share buffers), ``copy.deepcopy`` copies them.

    Args:
        capacity: queue size qs per sub-env (the paper gives none; 1000 holds more than one
            full CartPole episode).
        rho: ρ of eq. 4 (the paper's 0.2); settable later (``shaping.rho = 0.1``).
        gamma: γ of F and of the Monte Carlo returns (eq. 3).  Give the agent's γ:
            :meth:`attach_loss` checks it against the loss's value estimator.
        mode: ``"max_product"`` (eq. 4 as printed: the max over the products g·q) or
            ``"nearest"`` (§3.2's text: g·q of the most similar entry).  They differ when q < 0.
        q_floor: where q is zero in Φ (both modes then use q − floor for q): ``"none"`` (eq. 4 as
            printed), ``"queue_min"`` (each sub-env's lowest queued q) or a float, e.g. the task's
            worst return (MountainCar-v0 under a 200-step limit, γ = 1: −200); see below.
        next_action: ``"greedy"`` (default): a' = â and the env writes F and r + F at every step;
            ``"taken"``: a' = the next action taken (exact look-ahead advice), F completed over
            collector batches by the stream of :meth:`stream`.
        sigma: σ of eq. 1, a scalar or one value per observation dim.  Default: from the
            observation spec, a tenth of each bounded dim's range (one tile width of a 10-bin box),
            1.0 where a dim is unbounded (a bound beyond ±1e6 or infinite).  CartPole-v1:
            (0.96, 1, 0.0838, 1).
        q_fn: the greedy â in s': a callable ``obs [..., d] -> Q [..., A]``, or a TensorDict module
            writing ``"action_value"`` (the DQN's ``QValueActor``); None: argmax_a Φ(s', a), so
            that F = γ max_a Φ(s', a) − Φ(s, a).
        obs_dim, n_actions: optional; checked against the env's specs when appended.
        obs_key, action_key: the flat float observation and the action (one-hot or index).
        reward_key: the env's reward (default: the env's only reward key).
        out_key: where r + F goes (``"shaped_reward"``, a reward key).
        max_len: initial length of the episode buffer (it doubles when an episode is longer).

    Negative returns (q < 0, e.g. MountainCar's −1 per step).  ``mode="max_product"`` takes the max
    of the products literally: every product is ≤ 0, so the one closest to 0 wins, usually a *far*
    entry's (g ≈ 0).  Φ is then ≈ 0 almost everywhere, is not the nearest experience's value, and is
    highest away from the stored states: the shaping repels the agent from its own experience.
    ``mode="nearest"`` uses the most similar entry: Φ = ρ g q of it, negative near the stored
    states and more so near worse ones, 0 far from all of them.  The first time the queue holds a
    q < 0 under ``"max_product"`` (a q below the floor, with a float ``q_floor``) a ``UserWarning``
    says so and names ``mode="nearest"`` and ``q_floor``.  ``q_floor="queue_min"`` or the task's worst
    return as a float keeps the best states attractive in either mode: Φ = ρ max g·(q − floor) is
    ≥ 0, highest near the best entries and 0 far from all (docs/deviations.md, "Negative returns:
    where Φ's zero is").  With q ≥ 0 (CartPole's +1 rewards) ``"max_product"`` favours entries both
    similar and good, the default of every runner here (docs/deviations.md, "The TorchRL transform").

    Order and batching.  It may sit anywhere after the transforms whose outputs it reads; an
    episode end raised by a later transform (``StepCounter(max_steps=...)`` appended after it, or
    a collector's ``max_frames_per_traj``) is picked up once the whole chain has run: in the
    post-step hook of ``Collector``, ``env.rollout`` and ``env.step_and_maybe_reset``, else (a
    hand-written ``env.step`` loop, a non-stop rollout's last step) at the next step, reset or
    ``state_dict()``.  Under ``ParallelEnv`` / ``SerialEnv`` put it on
    the outer env, ``TransformedEnv(ParallelEnv(n, make_env), IntrospectiveShaping(...))``: it
    then holds one queue row per worker in the main process (inside a worker it raises).

    Examples:
        >>> import torch
        >>> from torchrl.collectors import Collector
        >>> from torchrl.envs import GymEnv, RewardSum, StepCounter, TransformedEnv
        >>> from torchrl.modules import MLP, QValueActor
        >>> from torchrl.objectives import DQNLoss
        >>> from introspective_dqn.transforms import IntrospectiveShaping
        >>> _ = torch.manual_seed(0)
        >>> env = TransformedEnv(GymEnv("CartPole-v1"), StepCounter(max_steps=200))
        >>> _ = env.set_seed(0)
        >>> shaping = IntrospectiveShaping(capacity=1000, rho=0.2, gamma=0.99)
        >>> _ = env.append_transform(shaping)  # obs_dim, n_actions, batch and σ from the specs
        >>> shaping  # doctest: +NORMALIZE_WHITESPACE
        IntrospectiveShaping(capacity=1000, rho=0.2, gamma=0.99, mode='max_product',
            next_action='greedy', obs_dim=4, n_actions=2, batch_size=[],
            sigma=[0.96, 1, 0.08378, 1], queue=[0/1000], out_key='shaped_reward')
        >>> _ = env.append_transform(RewardSum(in_keys=["reward", "shaped_reward"]))
        >>> env.reward_keys
        ['reward', 'shaped_reward']
        >>> actor = QValueActor(MLP(in_features=4, out_features=2, num_cells=[64]),
        ...                     in_keys=["observation"], spec=env.action_spec)
        >>> loss = DQNLoss(actor, delay_value=True)
        >>> loss.make_value_estimator(gamma=0.99)
        >>> shaping.attach_loss(loss)  # the loss reads ("next", "shaped_reward"); γ checked
        >>> collector = Collector(env, actor, frames_per_batch=200, total_frames=600)
        >>> for batch in collector:
        ...     loss(batch)["loss"].backward()
        >>> collector.shutdown()
        >>> done = batch["next", "done"].squeeze(-1)
        >>> # the logged return is the env's (CartPole: +1 a step), the shaped one differs
        >>> bool((batch["next", "episode_reward"][done] == batch["next", "step_count"][done]).all())
        True
        >>> bool((batch["next", "episode_shaped_reward"] != batch["next", "episode_reward"]).any())
        True
        >>> int(shaping.queue.size.sum()) > 0  # the finished episodes' returns are in the queue
        True
    """

    #: with ``next_action="taken"``: frames collected with no :meth:`stream` push before a warning
    unpushed_warning_frames: int = 10_000

    def __init__(
        self,
        *,
        capacity: int = 1000,
        rho: float = 0.2,
        gamma: float = 0.99,
        mode: str = "max_product",
        next_action: str = "greedy",
        sigma: float | Tensor | list | None = None,
        q_floor: str | float = "none",
        q_fn=None,
        obs_dim: int | None = None,
        n_actions: int | None = None,
        obs_key="observation",
        action_key="action",
        reward_key=None,
        out_key="shaped_reward",
        max_len: int = 200,
    ) -> None:
        _check_positive_int("capacity", capacity)
        _check_positive_int("max_len", max_len)
        _check_positive_int("obs_dim", obs_dim, allow_none=True)
        _check_positive_int("n_actions", n_actions, allow_none=True)
        if isinstance(rho, bool) or not isinstance(rho, int | float) or not rho >= 0:
            raise ValueError(f"IntrospectiveShaping: rho must be a float >= 0, got {rho!r}")
        if isinstance(gamma, bool) or not isinstance(gamma, int | float) or not 0.0 <= gamma <= 1.0:
            raise ValueError(f"IntrospectiveShaping: gamma must be a float in [0, 1], got {gamma!r}")
        if mode not in _MODES:
            raise ValueError(f"IntrospectiveShaping: mode must be max_product|nearest, got {mode!r}")
        if next_action not in _NEXT_ACTIONS:
            raise ValueError(f"IntrospectiveShaping: next_action must be greedy|taken, got {next_action!r}")
        if isinstance(q_floor, str) and q_floor in ("none", "queue_min"):
            pass
        elif isinstance(q_floor, bool) or not isinstance(q_floor, int | float) or not math.isfinite(q_floor):
            raise ValueError(f"IntrospectiveShaping: q_floor must be 'none', 'queue_min' or a finite float, got {q_floor!r}")
        else:
            q_floor = float(q_floor)
        if sigma is not None:
            s = torch.as_tensor(sigma, dtype=torch.float64)
            if s.dim() > 1 or s.numel() == 0 or not bool(torch.isfinite(s).all()) or not bool((s > 0).all()):
                raise ValueError(f"IntrospectiveShaping: sigma must be a positive scalar or [d] vector, got {sigma!r}")
            sigma = s.float()
        if q_fn is not None and not callable(q_fn):
            raise ValueError(f"IntrospectiveShaping: q_fn must be callable or a TensorDict module, got {q_fn!r}")
        obs_key, action_key, out_key = unravel_key(obs_key), unravel_key(action_key), unravel_key(out_key)
        if hasattr(q_fn, "out_keys") and hasattr(q_fn, "in_keys"):
            q_fn = _module_q_fn(q_fn, obs_key)
        super().__init__(None, None, float(gamma), n_actions or 1, next_action, q_fn, obs_key, action_key)
        self.capacity, self.mode, self.max_len, self.q_floor = int(capacity), mode, int(max_len), q_floor
        self._settings = {"rho": float(rho), "sigma": sigma, "obs_dim": obs_dim, "n_actions": n_actions}
        self.reward_key = None if reward_key is None else unravel_key(reward_key)
        self.out_key = out_key
        self.out_keys = self._keys() + ([out_key] if next_action == "greedy" else [])
        self._init_runtime()

    def _init_runtime(self) -> None:
        """Plain (non-state) attributes: the env's dims once built, the post-step hook's memo, warnings."""
        self.__dict__.update(_dims=None, _memo=None, _warned=set(), _pushed=False, _unpushed=0)

    @classmethod
    def from_parts(cls, potential, recorder: IntrospectionRecorder | None, gamma: float, n_actions: int,
                   next_action: str = "greedy", q_fn=None, obs_key="observation", action_key="action",
                   reward_key=None, out_key="shaped_reward") -> IntrospectiveShaping:
        """The transform over a potential and recorder built by hand (any potential, e.g. RLfD's).

        The queue (``recorder.queue`` or ``potential.queue``) and the similarity become submodules as in
        the inferred form; its population must equal the env's batch size, its ``obs_dim`` the
        observation's, ``n_actions`` the action spec's (checked when appended), and ``gamma`` the
        recorder's (checked here)."""
        rec_gamma = getattr(recorder, "gamma", None)
        if isinstance(rec_gamma, float) and abs(rec_gamma - float(gamma)) > 1e-12:
            raise ValueError(f"IntrospectiveShaping.from_parts: gamma={gamma} but the recorder's gamma is {rec_gamma}")
        _check_positive_int("n_actions", n_actions)
        queue = getattr(recorder, "queue", None) or getattr(potential, "queue", None)
        self = cls(capacity=queue.capacity if queue is not None else 1, rho=1.0, gamma=float(gamma),
                   mode=getattr(potential, "mode", "max_product"), next_action=next_action, q_fn=q_fn,
                   obs_dim=queue.obs_dim if queue is not None else getattr(potential, "obs_dim", None),
                   n_actions=n_actions, obs_key=obs_key, action_key=action_key, reward_key=reward_key,
                   out_key=out_key)
        if queue is not None:
            self.queue = queue
        self.q_floor = getattr(potential, "q_floor", "none")  # the potential's (a float, [P] tensor, ...)
        similarity = getattr(potential, "similarity", None)
        if isinstance(similarity, nn.Module):
            self.similarity = similarity
        self.recorder = recorder
        self.potential = potential
        self._settings["rho"] = None  # the potential's own
        P = queue.population if queue is not None else getattr(potential, "population", None)
        self.__dict__["_dims"] = {"population": P, "obs_dim": self._settings["obs_dim"], "n_actions": int(n_actions),
                                  "batch_size": None}
        return self

    # ------------------------------------------------------------ settings
    @property
    def rho(self) -> float | Tensor:
        """ρ as set: a float, or the potential's ``[P]`` tensor where one was set (or came with it)."""
        r = self._settings["rho"]
        return self.potential.rho if r is None else r

    @rho.setter
    def rho(self, value: float | Tensor) -> None:
        if self.potential is not None:
            self.potential.rho = value
        self._settings["rho"] = value if isinstance(value, Tensor) else float(value)

    @property
    def sigma(self) -> Tensor | None:
        sim = self._modules.get("similarity")
        inv = getattr(sim, "inv_sigma", None)
        return None if inv is None else (1.0 / inv.double()).float()

    def __repr__(self) -> str:
        d = self._dims
        parts = [f"capacity={self.capacity}", f"rho={self._fmt(self.rho)}", f"gamma={self.gamma:g}",
                 f"mode={self.mode!r}", f"next_action={self.next_action!r}"]
        if not (isinstance(self.q_floor, str) and self.q_floor == "none"):
            parts.append(f"q_floor={self.q_floor!r}")
        if d is not None:
            parts += [f"obs_dim={d['obs_dim']}", f"n_actions={d['n_actions']}"]
            if d["batch_size"] is not None:
                parts.append(f"batch_size={list(d['batch_size'])}")
        sigma = self.sigma if self.sigma is not None else self._settings["sigma"]
        if sigma is not None:
            parts.append(f"sigma={self._fmt(sigma)}")
        elif d is None:
            parts.append("sigma='from the specs'")
        queue = self._modules.get("queue")
        if queue is not None:
            parts.append(f"queue=[{', '.join(f'{int(n)}/{queue.capacity}' for n in queue.size.tolist())}]")
        parts.append(f"out_key={self.out_key!r}")
        return f"{type(self).__name__}({', '.join(parts)})"

    @staticmethod
    def _fmt(x) -> str:
        if isinstance(x, Tensor):
            vals = x.reshape(-1).tolist()
            return f"{vals[0]:.4g}" if x.dim() == 0 else "[" + ", ".join(f"{v:.4g}" for v in vals) + "]"
        return f"{x:g}"

    # ---------------------------------------------------- building from the env's specs
    def set_container(self, container) -> None:
        super().set_container(container)
        parent = self.parent
        if parent is not None:
            self._attach(parent)

    def transform_output_spec(self, output_spec: Composite) -> Composite:
        parent = self.parent
        if parent is not None:
            self._attach(parent)
        return super().transform_output_spec(output_spec)

    def _attach(self, parent) -> None:
        """Build from ``parent``'s specs (the first time), else check that ``parent`` still fits."""
        if self.potential is None:
            self._build(parent)
        else:
            self._check_fits(parent)

    def _env_dims(self, parent) -> dict:
        """The observation size, the number of actions and the reward / done keys of ``parent``."""
        name = "IntrospectiveShaping"
        batch = parent.batch_size
        obs_keys = _keys_of(parent.observation_spec)
        if self.obs_key not in obs_keys:
            raise ValueError(f"{name}: obs_key={self.obs_key!r} is not in the env's observation spec {obs_keys}")
        spec = parent.observation_spec[self.obs_key]
        shape = tuple(spec.shape[len(batch):])
        if len(shape) != 1 or not spec.dtype.is_floating_point:
            raise ValueError(f"{name}: obs_key={self.obs_key!r} is {spec.dtype} of shape {shape} per sub-env; "
                             "a flat float [d] vector is needed (add FlattenObservation / DTypeCastTransform first)")
        act_keys = _keys_of(parent.full_action_spec)
        if self.action_key not in act_keys:
            raise ValueError(f"{name}: action_key={self.action_key!r} is not in the env's action spec {act_keys}")
        aspec = parent.full_action_spec[self.action_key]
        if not isinstance(aspec, Categorical | OneHot):
            raise ValueError(f"{name}: action_key={self.action_key!r} is a {type(aspec).__name__}; "
                             "a discrete action (Categorical or OneHot spec) is needed")
        reward_key = self.reward_key
        rewards = [unravel_key(k) for k in parent.reward_keys]
        if reward_key is None:
            if len(rewards) != 1:
                raise ValueError(f"{name}: the env has the rewards {rewards}: pass reward_key=")
            reward_key = rewards[0]
        elif reward_key not in rewards:
            raise ValueError(f"{name}: reward_key={reward_key!r} is not among the env's rewards {rewards}")
        dones = _keys_of(parent.full_done_spec)
        term = _sibling(reward_key, "terminated")
        if term not in dones:
            raise ValueError(f"{name}: the env has no {term!r} done key next to reward_key={reward_key!r} ({dones})")
        # "truncated" may come from a later transform (a StepCounter) even where the env has none
        return {"batch_size": batch, "population": batch.numel(), "obs_dim": shape[0],
                "n_actions": int(aspec.space.n), "reward": reward_key, "terminated": term,
                "truncated": _sibling(reward_key, "truncated"), "done": _sibling(reward_key, "done"),
                "reset": _sibling(reward_key, "_reset"), "obs_spec": spec}

    def _build(self, parent) -> None:
        env = self._env_dims(parent)
        s, name = self._settings, "IntrospectiveShaping"
        for arg in ("obs_dim", "n_actions"):
            if s[arg] is not None and s[arg] != env[arg]:
                what = "observation dims" if arg == "obs_dim" else "actions"
                raise ValueError(f"{name}: {arg}={s[arg]} but the env's {what} number {env[arg]}")
        d = env["obs_dim"]
        sigma = s["sigma"] if s["sigma"] is not None else _default_sigma(env.pop("obs_spec"), d)
        env.pop("obs_spec", None)
        if sigma.dim() == 1 and sigma.numel() != d:
            raise ValueError(f"{name}: sigma has {sigma.numel()} values but the observation has {d} dims")
        device = parent.device if parent.device is not None else torch.device("cpu")
        queue = ExperienceQueue(self.capacity, d, env["population"], device=device)
        self.queue = queue
        self.recorder = IntrospectionRecorder(queue, self.gamma, self.max_len)
        self.similarity = GaussianSimilarity(sigma=sigma).to(device)
        self.potential = QueuePotential(queue, self.similarity, rho=s["rho"], mode=self.mode,
                                        n_actions=env["n_actions"], q_floor=self.q_floor)
        self.n_actions = env["n_actions"]
        self.__dict__["_dims"] = env

    def _check_fits(self, parent) -> None:
        """``parent`` (the env the built transform is appended to now) has the dims it was built for."""
        env = self._env_dims(parent)
        env.pop("obs_spec")
        have, name = self._dims, "IntrospectiveShaping"
        if have.get("population") is not None and env["population"] != have["population"]:
            raise ValueError(f"{name}: the queue has {have['population']} rows (one per sub-env) but the env's "
                             f"batch_size {list(env['batch_size'])} has {env['population']} sub-envs")
        for arg, what in (("obs_dim", "observation dims"), ("n_actions", "actions")):
            if have.get(arg) is not None and env[arg] != have[arg]:
                raise ValueError(f"{name}: {arg}={have[arg]} but the env's {what} number {env[arg]}")
        if have.get("batch_size") is None or "reward" not in have:  # from_parts: the env's keys now
            self.__dict__["_dims"] = {**env, "population": have.get("population") or env["population"]}

    def _require_built(self) -> dict:
        if self._dims is None or "reward" not in self._dims:
            parent = self.parent
            if parent is None:
                raise RuntimeError("IntrospectiveShaping: append it to an env first (its queue is sized from the "
                                   "env's specs): env.append_transform(IntrospectiveShaping(...))")
            self._attach(parent)
        return self._dims

    def _check_batched_worker_compat(self) -> None:
        raise RuntimeError(
            "IntrospectiveShaping cannot live inside a SerialEnv/ParallelEnv worker: each worker would keep "
            "its own queue, out of the main process's reach. Put it on the outer env instead: "
            "TransformedEnv(ParallelEnv(n, make_env), IntrospectiveShaping(...)) (one queue row per worker)."
        )

    # ------------------------------------------------------------------ specs
    def _keys(self) -> list[str]:  # the observation-spec entries (F, r + F: see transform_reward_spec)
        return [PHI, PHI_NEXT] + ([SHAPING] if self.next_action == "greedy" else [])

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        if self.next_action == "greedy":
            key = self._dims["reward"] if self._dims is not None and "reward" in self._dims else (
                self.reward_key or "reward")
            ref = reward_spec[key] if key in _keys_of(reward_spec) else None
            reward_spec[self.out_key] = Unbounded(
                shape=ref.shape if ref is not None else (*reward_spec.shape, 1),
                dtype=ref.dtype if ref is not None else torch.float32, device=reward_spec.device)
        return reward_spec

    # ------------------------------------------------------------------- step
    @torch.no_grad()
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        dims = self._require_built()
        self._settle()  # the previous step, if no hook or inverse pass settled it
        batch = next_tensordict.batch_size
        P = batch.numel()
        obs = self._flat(tensordict.get(self.obs_key), batch, 1).float()
        act = self._action_index(tensordict.get(self.action_key), batch)
        nobs = self._flat(next_tensordict.get(self.obs_key), batch, 1).float()
        reward = next_tensordict.get(dims["reward"])
        rew = reward.reshape(P)
        term, trunc = self._done_flags(next_tensordict, P)
        done = term | trunc
        greedy = self.next_action == "greedy"

        phi = self._phi(obs, act)  # eq. 4 under the queue as it stands (fixed within the episode)
        if greedy or bool(trunc.any()):
            phi_next = self._phi_greedy(nobs)
            keep = ~term if greedy else trunc
            phi_next = torch.where(keep, phi_next, torch.zeros_like(phi_next))
        else:
            phi_next = torch.zeros_like(phi)
        if self.recorder is not None:  # None: a static potential (from_parts, e.g. RLfD's)
            self.recorder.record(obs, act, rew.float())  # Alg. 1 line 14
            if bool(done.any()):
                self._end_episodes(done)  # Alg. 1 lines 18-22, after Φ of this step
        shape = (*batch, 1)
        next_tensordict.set(PHI, phi.reshape(shape))
        next_tensordict.set(PHI_NEXT, phi_next.reshape(shape))
        if greedy:  # Alg. 1 line 13 with a' = â
            f = shaping_reward(phi, phi_next, self.gamma, term)
            next_tensordict.set(SHAPING, f.reshape(shape))
            next_tensordict.set(self.out_key, (rew + f).reshape(shape).to(reward.dtype))
        else:
            self._count_unpushed(P)
        # later transforms (a StepCounter after this one) may still end the episode: this step is
        # settled once the whole chain has run (post-step hook, next inverse pass or reset)
        self.__dict__["_memo"] = (next_tensordict, nobs, term, done)
        return next_tensordict

    def _phi_greedy(self, nobs: Tensor) -> Tensor:
        """Φ(s', â) ``[P]``: â greedy under ``q_fn``, else max_a Φ(s', a) (one query of the A actions)."""
        if self.q_fn is not None:
            return self._phi(nobs, self._bootstrap_action(nobs))
        P, A = nobs.shape[0], self.n_actions
        acts = torch.arange(A, device=nobs.device).expand(P, A)
        return self.potential.phi(nobs[:, None, :].expand(P, A, nobs.shape[-1]), acts).amax(-1)

    def _done_flags(self, td: TensorDictBase, P: int) -> tuple[Tensor, Tensor]:
        """``terminated [P]`` and ``truncated & ~terminated [P]`` of ``td`` (a step's ``"next"``)."""
        dims = self._dims
        term = td.get(dims["terminated"]).reshape(P)
        trunc = td.get(dims["truncated"], None)
        trunc = torch.zeros_like(term) if trunc is None else trunc.reshape(P) & ~term
        return term, trunc

    def _post_step_mdp_hooks(self, tensordict: TensorDictBase, tensordict_: TensorDictBase):
        """After the whole chain (collectors, ``rollout``, ``step_and_maybe_reset``): settle the step."""
        if self._memo is not None:
            self._settle(tensordict.get("next"))
        return tensordict, tensordict_

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Before the next step reaches the base env (a hand-written ``env.step`` loop): settle the last one."""
        self._settle()
        return super()._inv_call(tensordict)

    def _settle(self, nxt: TensorDictBase | None = None) -> None:
        """The last step's episode ends as the whole chain left them: an episode end that a later
        transform raised (e.g. ``StepCounter(max_steps=...)`` after this one) ends the episode here,
        before the next step's Φ; ``nxt``: the step's ``"next"`` (default: the one this transform wrote,
        which later transforms update in place)."""
        memo = self._memo
        if memo is None:
            return
        self.__dict__["_memo"] = None
        td, nobs, term_seen, done_seen = memo
        nxt = td if nxt is None else nxt
        P = nxt.batch_size.numel()
        term, trunc = self._done_flags(nxt, P)
        late = (term | trunc) & ~done_seen
        if not bool(late.any()):
            return
        with torch.no_grad():
            late_term = late & term & ~term_seen
            if self.next_action == "taken":  # a late truncation bootstraps Φ(s', â), before the episode enters
                boot = late & ~term
                if bool(boot.any()):
                    self._patch(nxt, PHI_NEXT, boot, self._phi_greedy(nobs))
            elif bool(late_term.any()):  # a late termination: Φ(terminal) = 0, so F = −Φ(s, a)
                phi = nxt.get(PHI).reshape(P)
                self._patch(nxt, PHI_NEXT, late_term, torch.zeros_like(phi))
                self._patch(nxt, SHAPING, late_term, -phi)
                rew = nxt.get(self._dims["reward"]).reshape(P)
                self._patch(nxt, self.out_key, late_term, rew - phi.to(rew.dtype))
            if self.recorder is not None:
                self._end_episodes(late)

    @staticmethod
    def _patch(td: TensorDictBase, key, rows: Tensor, values: Tensor) -> None:
        old = td.get(key)
        flat = old.reshape(-1).clone()
        flat[rows] = values.to(flat.dtype)[rows]
        td.set(key, flat.reshape(old.shape))

    def _end_episodes(self, done: Tensor) -> None:
        self.recorder.end_episodes(done)  # eq. 3 and FILTER (Alg. 2) for the finished sub-envs
        q = self._modules.get("queue")
        if self.mode == "max_product" and "negative" not in self._warned and q is not None:
            floor = self.potential.floor() if hasattr(self.potential, "floor") else None
            w = q.q if floor is None else q.q - floor[:, None]
            if bool((q.valid & (w < 0)).any()):
                self._warned.add("negative")
                warnings.warn(
                    "IntrospectiveShaping: the queue holds negative returns (q < 0, or below q_floor) and "
                    "mode='max_product' takes eq. 4's max over g*q literally, so the far entries (g*q close to 0) "
                    "win and the potential is highest away from the stored states; for negative-return tasks pass "
                    "q_floor='queue_min' or the task's worst return (Phi = rho max g*(q - floor), the best states "
                    "attract), or mode='nearest' (the most similar entry's g*q, §3.2's text)",
                    UserWarning, stacklevel=3)

    def _count_unpushed(self, frames: int) -> None:
        if self._pushed:
            return
        self.__dict__["_unpushed"] = self._unpushed + frames
        if self._unpushed >= self.unpushed_warning_frames and "unpushed" not in self._warned:
            self._warned.add("unpushed")
            warnings.warn(
                f"IntrospectiveShaping(next_action='taken'): {self._unpushed} frames collected and no stream "
                "pushed, so no batch has ('next', 'shaped_reward'): create stream = shaping.stream() and "
                "replace each collector batch by stream.push(batch), or use next_action='greedy'",
                UserWarning, stacklevel=4)

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        dims = self._require_built()
        self._settle()  # a done the chain raised after this transform ends its episode before the reset
        batch = tensordict_reset.batch_size
        # a reset without a done drops the partial episode (it was never finished)
        mask = None if tensordict is None else tensordict.get(dims["reset"], None)
        if self.recorder is None:
            pass
        elif mask is None:
            self.recorder.reset()
        else:
            self.recorder.reset(mask.reshape(batch.numel()).to(self.recorder.length.device))
        zeros = torch.zeros((*batch, 1), dtype=torch.float32, device=tensordict_reset.device)
        for key in self._keys():
            tensordict_reset.set(key, zeros.clone())
        return tensordict_reset

    # ------------------------------------------------------- checkpoints
    def _save_to_state_dict(self, destination, prefix, keep_vars) -> None:
        self._settle()  # a checkpoint right after a non-stop rollout holds its last episode end too
        super()._save_to_state_dict(destination, prefix, keep_vars)

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys,
                              unexpected_keys, error_msgs) -> None:
        """Before the submodules load (the recorder sizes its episode buffer as saved): build from the
        env's specs if that has not happened yet."""
        ours = any(k.startswith(prefix) and k[len(prefix):].split(".")[0] in ("queue", "recorder", "similarity")
                   for k in state_dict)
        if ours and self.potential is None:
            self._require_built()
        self.__dict__["_memo"] = None  # the step in flight belongs to the run that was saved
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys,
                                      unexpected_keys, error_msgs)

    # --------------------------------------------------------- losses and streams
    def attach_loss(self, loss, check_gamma: bool = True) -> None:
        """Point a TorchRL loss (e.g. ``DQNLoss``) at the shaped reward and check it at every call.

        Sets ``loss.set_keys(reward=out_key)``, checks that the loss's value estimator discounts
        with this ``gamma`` (F is policy-invariant only under the agent's γ; ``check_gamma=False``
        skips it), and registers a forward pre-hook that raises if the loss's reward key was set
        back to another key, or if a batch lacks ``("next", out_key)`` (with
        ``next_action="taken"``: a batch that did not go through :meth:`stream`)."""
        keys = getattr(loss, "tensor_keys", None)
        if keys is None or not hasattr(keys, "reward") or not hasattr(loss, "set_keys"):
            raise ValueError(f"IntrospectiveShaping.attach_loss: loss must be a TorchRL loss with a reward key "
                             f"(e.g. DQNLoss), got {type(loss).__name__}")
        loss.set_keys(reward=self.out_key)
        if check_gamma:
            self._check_loss_gamma(loss)
        old = loss.__dict__.pop("_introspective_shaping_hook", None)
        if old is not None:
            old.remove()
        loss.__dict__["_introspective_shaping_hook"] = loss.register_forward_pre_hook(
            partial(_loss_pre_hook, self.out_key, self.next_action, check_gamma and self.gamma), with_kwargs=True)

    def _check_loss_gamma(self, loss) -> None:
        est = loss.__dict__.get("_value_estimator") or getattr(loss, "_value_estimator", None)
        _check_gamma(est, self.gamma)

    def stream(self) -> TakenShapingStream:
        """The :class:`TakenShapingStream` that completes F (``next_action="taken"``) over collector batches."""
        if self.next_action != "taken":
            raise ValueError("IntrospectiveShaping.stream: next_action='greedy' writes F in the env, no stream is "
                             "needed (the stream is for next_action='taken')")
        return TakenShapingStream(self.gamma, shaping=self)

    @staticmethod
    def find(obj) -> IntrospectiveShaping:
        """The one :class:`IntrospectiveShaping` in an env, a ``TransformedEnv`` chain or a collector's env."""
        env = obj if isinstance(obj, EnvBase | Transform) else getattr(obj, "env", None)
        if env is None:
            raise ValueError(f"IntrospectiveShaping.find: {type(obj).__name__} has no env (a collector after "
                             "shutdown()?)")
        found, stack = [], [env]
        while stack:
            x = stack.pop()
            if isinstance(x, IntrospectiveShaping):
                found.append(x)
            elif isinstance(x, Compose):
                stack.extend(x.transforms)
            elif isinstance(x, TransformedEnv):
                stack += [x.transform, x.base_env]
        if len(found) != 1:
            raise ValueError(f"IntrospectiveShaping.find: {len(found)} IntrospectiveShaping transforms in "
                             f"{type(obj).__name__}, expected one (it looks in TransformedEnv chains, not in workers)")
        return found[0]


def _check_gamma(estimator, gamma: float) -> None:
    g = getattr(estimator, "gamma", None)
    if g is not None and abs(float(g) - gamma) > 1e-6:
        raise ValueError(f"IntrospectiveShaping.attach_loss: gamma={gamma:g} but the loss discounts with "
                         f"{float(g):g}: give IntrospectiveShaping the loss's gamma (or check_gamma=False)")


def _loss_pre_hook(out_key, next_action, gamma, loss, args, kwargs):
    """A loss attached by :meth:`IntrospectiveShaping.attach_loss` reads the shaped reward, or fails."""
    if unravel_key(loss.tensor_keys.reward) != out_key:
        raise ValueError(f"IntrospectiveShaping: the loss reads the reward {loss.tensor_keys.reward!r}, not the "
                         f"shaped {out_key!r}: call shaping.attach_loss(loss) after loss.set_keys(...)")
    if gamma is not False:
        _check_gamma(getattr(loss, "_value_estimator", None), gamma)
    td = next((a for a in (*args, *kwargs.values()) if isinstance(a, TensorDictBase)), None)
    if td is not None and ("next", *((out_key,) if isinstance(out_key, str) else out_key)) not in td.keys(True, True):
        hint = ("with next_action='taken' each collector batch must go through stream = shaping.stream(): "
                "batch = stream.push(batch), before the replay buffer" if next_action == "taken" else
                "is the IntrospectiveShaping transform on the env that collected it?")
        raise ValueError(f"IntrospectiveShaping: the loss's batch has no ('next', {out_key!r}): {hint}")
    return None


class BatchIntrospectiveShaping(_ShapingBase):
    """Per-batch introspective shaping (eq. 4; Alg. 1 lines 13-14, 18-22): a ``Collector(postproc=...)``.

    It takes the parts, ``(potential, recorder, gamma, n_actions, next_action="taken", q_fn=None,
    obs_key, action_key)``, as :meth:`IntrospectiveShaping.from_parts` does, and gives the same outputs (``("next", "phi")``, ``("next", "phi_next")``
    and, with ``"greedy"``, ``("next", "shaping")`` / ``("next", "shaped_reward")``), with
    the same semantics: Φ(s_t, a_t) under the queue as it stands at step t, the episode
    offered to the queue when it ends, Φ of its last step computed before that.  Instead of
    one Φ query per env step it processes a ``[..., T]`` batch (time last, the env batch
    flattened into members) in *rounds*: round k covers, for every sub-env, the steps
    between its k-th and (k+1)-th episode end in the batch; round 0 is one Φ query of all
    members' T steps, round k > 0 one query of the members with steps in it (whose queues just
    changed; ``phi_rows``), each with one
    :meth:`~introspective_dqn.core.shaping.IntrospectionRecorder.record_steps` and one
    ``end_episodes``.  A batch with no episode end is one round, so the Python loop runs
    over episode ends (usually 0-2 per batch), never over steps, and the queue's keys are
    read once per round instead of once per step (measured in ``benchmarks/bench_dqn.py``).

    Appended to an env it behaves as the parts-based per-step transform (``("next", "shaped_reward")``
    an observation entry, keys ``"reward"`` / ``"terminated"`` / ``"truncated"``), and as a collector
    postproc it shapes whole batches (the DQN runners' path).  As a postproc it
    never sees the env's resets: the recorder must start empty (a fresh instance, or
    ``recorder.reset()``) when a new collector starts, and the collector must not reset
    mid-episode (``reset_at_each_iter=False``, the default).

    :attr:`drop_truncated` (``shaping.truncated=drop``): a time-limited (truncated, not terminated)
    episode is not offered to the queue, only cleared; on a −1-a-step task its last steps would
    get q ≈ −1 (docs/deviations.md, "Truncated episodes in the queue").
    """

    #: offer the queue only episodes that terminate (``shaping.truncated=drop``)
    drop_truncated: bool = False

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        shape = td.batch_size
        T = shape[-1]
        P = shape[:-1].numel()
        obs = td.get(self.obs_key).reshape(P, T, -1).float()
        act = td.get(self.action_key)
        act = (act.reshape(P, T, -1).argmax(-1) if act.dim() > len(shape) else act.reshape(P, T)).long()
        nobs = td.get(("next", self.obs_key)).reshape(P, T, -1).float()
        rew = td.get(("next", "reward")).reshape(P, T).float()
        term = td.get(("next", "terminated")).reshape(P, T)
        trunc = td.get(("next", "truncated")).reshape(P, T) & ~term
        done = term | trunc
        seg = torch.cumsum(done, 1) - done.long()  # episode ends before step t, per sub-env
        n_rounds = int(seg[:, -1].max()) + 1
        # an embedding similarity whose embedding function embeds all members at once takes them all
        sim = getattr(self.potential, "similarity", None)
        embedded = isinstance(sim, EmbeddingSimilarity)
        by_rows = self.__dict__.get("_by_rows")
        if by_rows is None:
            by_rows = self.__dict__["_by_rows"] = not embedded or _embeds_rows(sim)
        # queries padded to MIN_QUERY_STEPS steps: the GEMMs behind Φ (and an MLP's â) then round
        # a member's rows the same whatever the number of members queried with it.  Not with an
        # embedding similarity: its Φ GEMM is 12x raw's (H + 3 = 87 columns, not d + 3 = 7), the
        # padding would add 60 % to it, and its queue's slot order already rounds P-dependently
        pad = 0 if embedded else max(0, MIN_QUERY_STEPS - T)
        obs_q, act_q, nobs_q = (torch.cat([x, x.new_zeros(P, pad, *x.shape[2:])], 1) if pad else x
                                for x in (obs, act, nobs))

        def phi_of(rows, o, a):  # Φ [R, T] of the members ``rows`` (None: all) under their queues now
            if rows is None:
                return self.potential.phi(o, a)[:, :T]
            return self.potential.phi_rows(rows, o.index_select(0, rows), a.index_select(0, rows))[:, :T]

        # with an embedding similarity, Φ(s, a) of round k > 0 updates round k - 1's query of the
        # same rows over the new queue entries only (QueuePotential.phi_rows_update): its
        # [R, T, 87] x [R, 87, C] GEMM is the shaping's costliest op. Raw similarity's GEMM is 12x
        # smaller, and the update's ~30 small ops would cost about what they save
        traced = embedded and hasattr(self.potential, "phi_rows_update")
        trace = None

        def phi_sa(rows):
            nonlocal trace
            if not traced:
                return phi_of(rows, obs_q, act_q)
            if rows is None:
                out, trace = self.potential.phi_traced(obs_q, act_q)
                return out[:, :T]
            o, a = obs_q.index_select(0, rows), act_q.index_select(0, rows)
            out, part = self.potential.phi_rows_update(rows, o, a, None if trace is None else trace.rows(rows))
            trace = None if part is None or trace is None else trace.put(rows, part)
            return out[:, :T]

        greedy = self.next_action == "greedy"
        boot = None
        phi = torch.zeros(P, T, device=obs.device)
        phi_next = torch.zeros(P, T, device=obs.device)
        for k in range(n_rounds):  # over episode boundaries, never over steps
            in_k = seg == k
            # round 0 queries every member; round k > 0 only those with steps in it, which are
            # exactly the members whose queue changed at the end of round k - 1
            rows = None if k == 0 or not by_rows else torch.nonzero(in_k.any(1)).squeeze(1)
            if rows is not None and rows.numel() == 0:
                continue
            sub = (lambda x: x) if rows is None else partial(torch.index_select, dim=0, index=rows)
            new = torch.where(sub(in_k), phi_sa(rows), sub(phi))
            phi = new if rows is None else phi.index_copy(0, rows, new)
            need = in_k & ~term & (torch.ones_like(trunc) if greedy else trunc)
            if greedy or bool(need.any()):  # Φ(s', â), before this round's episodes enter the queue
                if boot is None or self.q_fn is None:  # â of q_fn does not depend on the queue
                    boot = self._bootstrap_actions(nobs_q)
                new = torch.where(sub(need), phi_of(rows, nobs_q, boot), sub(phi_next))
                phi_next = new if rows is None else phi_next.index_copy(0, rows, new)
            if self.recorder is not None:
                self.recorder.record_steps(obs, act, rew, in_k)  # Alg. 1 line 14
                ends = (in_k & done).any(1)
                if self.drop_truncated:  # a cut episode is cleared, never offered
                    cut = (in_k & trunc).any(1)
                    if bool(cut.any()):
                        self.recorder.reset(members=cut)
                if k < n_rounds - 1 or bool(ends.any()):
                    self.recorder.end_episodes(ends)  # Alg. 1 lines 18-22
        out = (*shape, 1)
        td.set(("next", PHI), phi.reshape(out))
        td.set(("next", PHI_NEXT), phi_next.reshape(out))
        if greedy:
            f = shaping_reward(phi, phi_next, self.gamma, term)
            td.set(("next", SHAPING), f.reshape(out))
            td.set(("next", SHAPED_REWARD), (rew + f).reshape(out).to(td.get(("next", "reward")).dtype))
        return td


def _embeds_rows(sim: EmbeddingSimilarity) -> bool:
    """Whether the embedding function takes ``member=`` (embeds some members' rows)."""
    import inspect

    try:
        return "member" in inspect.signature(sim.embed_fn).parameters
    except (TypeError, ValueError):
        return False


def taken_shaping(traj: TensorDictBase, gamma: float) -> Tensor:
    """F_t (``[..., T-1, 1]``) with a' = the next action taken, for steps 0..T-2 of ``traj [..., T]``.

    ``traj`` is consecutive steps of the same sub-envs (a collector batch).  For
    step t: a non-final step uses the next step's ``("next", "phi")`` = Φ(s_{t+1},
    a_{t+1}); a terminated step uses 0; a truncated step uses ``("next", "phi_next")``.
    """
    phi = traj.get(("next", PHI))
    nxt = torch.where(traj.get(("next", "done"))[..., :-1, :], traj.get(("next", PHI_NEXT))[..., :-1, :],
                      phi[..., 1:, :])
    term = traj.get(("next", "terminated"))[..., :-1, :]
    return shaping_reward(phi[..., :-1, :], nxt, gamma, term)


class TakenShapingStream:
    """Completes F (``next_action="taken"``, Alg. 1 line 13 with a' = the next action taken) over a
    stream of ``[N, T]`` collector batches.

    ``push(batch)`` returns the steps whose F is now known — the previous batch's
    held-back last step followed by all but the last step of ``batch`` — with
    ``("next", "shaping")`` and ``("next", "shaped_reward")`` = r + F set; the last
    step is held until the next call (it needs the next step's Φ).  :meth:`flush`
    returns that held-back step at the end of a run.

    Args:
        gamma: the γ of F.
        shaping: the :class:`IntrospectiveShaping` whose batches these are (what
            :meth:`IntrospectiveShaping.stream` passes): its keys are used, pushes are
            reported to it (it warns when none come), and :meth:`flush` can complete a step
            whose episode goes on with Φ(s', â).
    """

    def __init__(self, gamma: float, shaping: IntrospectiveShaping | None = None) -> None:
        self.gamma = float(gamma)
        self.pending: TensorDictBase | None = None
        self.shaping = shaping
        dims = getattr(shaping, "_dims", None) or {}
        self._reward = dims.get("reward", "reward")
        self._done = dims.get("done", "done")
        self._term = dims.get("terminated", "terminated")
        self._out = getattr(shaping, "out_key", SHAPED_REWARD)

    def _keys_from_shaping(self) -> None:
        dims = getattr(self.shaping, "_dims", None) or {}
        self._reward = dims.get("reward", self._reward)
        self._done = dims.get("done", self._done)
        self._term = dims.get("terminated", self._term)

    def push(self, batch: TensorDictBase) -> TensorDictBase:
        import tensordict

        if self.shaping is not None:
            self._keys_from_shaping()
            self.shaping.__dict__["_pushed"] = True
        # one concatenation of the held-back step with the new batch; the output and the next
        # held-back step are views of it (only the first batch, owned by the collector, is copied)
        first = self.pending is None
        seq = batch if first else tensordict.cat([self.pending, batch], dim=-1)
        out = seq[..., :-1]
        self.pending = seq[..., -1:].clone() if first else seq[..., -1:]
        phi, done = seq.get(("next", PHI)), seq.get(_next(self._done))
        nxt = torch.where(done[..., :-1, :], seq.get(("next", PHI_NEXT))[..., :-1, :], phi[..., 1:, :])
        f = shaping_reward(phi[..., :-1, :], nxt, self.gamma, seq.get(_next(self._term))[..., :-1, :])
        reward = out.get(_next(self._reward))
        out.set(("next", SHAPING), f)
        out.set(_next(self._out), reward + f.to(reward.dtype))
        return out

    def flush(self) -> TensorDictBase | None:
        """The held-back last step with its F (None if nothing is held), for the end of a run.

        A done step's F is exact (terminal: Φ' = 0; truncated: Φ(s', â)).  A step whose episode
        goes on has no next action yet: with ``shaping`` its F uses Φ(s', â), the greedy
        action's potential (the queue has not changed since that step), else it raises."""
        last, self.pending = self.pending, None
        if last is None:
            return None
        phi, done = last.get(("next", PHI)), last.get(_next(self._done))
        nxt = last.get(("next", PHI_NEXT))
        if not bool(done.all()):
            if self.shaping is None:
                raise ValueError("TakenShapingStream.flush: the last step's episode goes on and its next action is "
                                 "unknown; create the stream with shaping.stream() to complete it with the greedy a'")
            s = self.shaping
            P = last.numel()
            nobs = last.get(("next", s.obs_key)).reshape(P, -1).float()
            with torch.no_grad():
                boot = s._phi_greedy(nobs).reshape(nxt.shape).to(nxt.dtype)
            nxt = torch.where(done, nxt, boot)
        f = shaping_reward(phi, nxt, self.gamma, last.get(_next(self._term)))
        reward = last.get(_next(self._reward))
        last.set(("next", SHAPING), f)
        last.set(_next(self._out), reward + f.to(reward.dtype))
        return last


def _next(key) -> tuple:
    key = unravel_key(key)
    return ("next", *key) if isinstance(key, tuple) else ("next", key)
