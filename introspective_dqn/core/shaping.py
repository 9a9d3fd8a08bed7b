"""Potential-based shaping reward and the per-episode experience recorder.

Shaping (paper §2.2, Alg. 1 line 13):

    F(s, a, s', a') = gamma * Phi(s', a') - Phi(s, a)

the state-action form of potential-based shaping (Ng, Harada & Russell 1999 for
state potentials; Wiewiora, Cottrell & Elkan 2003 for state-action potentials,
"look-ahead advice"), which stays policy-invariant when the potential changes
between episodes (dynamic PBRS, Devlin & Kudenko 2012; Harutyunyan et al. 2015).
The potential of a terminal state is 0, so on termination ``F = -Phi(s, a)``;
a time-limit *truncation* is not terminal and keeps ``gamma * Phi(s', a')``.

:class:`IntrospectionRecorder` implements Alg. 1's experience list ``SC``
(line 14) and the end-of-episode Monte Carlo estimation and FILTER (lines
18-22) for a whole population at once.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .queue import ExperienceQueue
from .returns import reward_to_go

__all__ = ["shaping_reward", "shape_step", "IntrospectionRecorder"]


def shaping_reward(
    phi: Tensor, phi_next: Tensor, gamma: float | Tensor, terminated: Tensor
) -> Tensor:
    """``F = gamma * Phi(s', a') * (1 - terminated) - Phi(s, a)`` (Alg. 1 line 13).

    Args:
        phi: ``Phi(s_t, a_t)``, any shape (e.g. ``[P]``).
        phi_next: ``Phi(s_{t+1}, a_{t+1})``, same shape.
        gamma: discount: a float, or a tensor broadcastable to ``phi`` (e.g. ``[P]``, one γ
            per member), cast to ``phi``'s dtype first, so that member k's F is bitwise
            the F of the float ``gamma[k]`` (a Python float is cast to float32 the same way).
        terminated: bool, same shape; True where ``s_{t+1}`` is terminal
            (potential 0).  Do **not** pass truncation here: a time-limit end is
            not terminal and keeps ``gamma * Phi(s_{t+1}, a_{t+1})``.
    """
    if phi.shape != phi_next.shape or phi.shape != terminated.shape:
        raise ValueError(
            f"shaping_reward: phi {tuple(phi.shape)}, phi_next {tuple(phi_next.shape)} and "
            f"terminated {tuple(terminated.shape)} must have the same shape"
        )
    if terminated.dtype != torch.bool:
        raise ValueError(
            f"shaping_reward: terminated must be a bool tensor, got {terminated.dtype}"
        )
    nxt = torch.where(terminated, torch.zeros_like(phi_next), phi_next)
    if isinstance(gamma, Tensor):
        gamma = gamma.to(device=phi.device, dtype=phi.dtype)
    return gamma * nxt - phi


def shape_step(potential, recorder, phi: Tensor | None, obs: Tensor, action: Tensor, reward: Tensor,
               next_obs: Tensor, next_action: Tensor, gamma: float | Tensor, terminated: Tensor,
               active: Tensor | None = None):
    """The shaping side of one online step of P members (Alg. 1 lines 13–14).

    ``F = γ Φ(s', a') (1 − terminal) − Φ(s, a)``, where ``phi`` is Φ(s, a), the previous step's
    Φ(s', a') (Φ is fixed within an episode: the queue changes only between episodes); then
    ``(s_t, a_t, r_t)`` is recorded for the episode's Monte Carlo estimate (of the ``active [P]``
    members only, when given).  ``gamma``: a float
    or ``[P]`` (one γ per member, see :func:`shaping_reward`).  Returns
    ``(Φ(s', a') [P], F [P])``, both None without a potential.
    """
    phi_next = shaping = None
    if potential is not None:
        phi_next = potential.phi(next_obs[:, None, :], next_action[:, None])[:, 0]
        shaping = shaping_reward(phi, phi_next, gamma, terminated)
    if recorder is not None:
        recorder.record(obs, action, reward, active)  # Alg. 1 line 14: SC ← (s_t, a_t, r_t)
    return phi_next, shaping


def _member_gamma(gamma: float | Tensor, P: int) -> float | Tensor:
    """γ as a float (shared by every member) or ``[P]`` float64 values, checked to lie in [0, 1]."""
    if isinstance(gamma, Tensor) and gamma.is_floating_point() and gamma.dtype != torch.float64:
        raise ValueError(f"IntrospectionRecorder: gamma must be float64 values (or floats), got {gamma.dtype}")
    g = torch.as_tensor(gamma, dtype=torch.float64).detach().cpu()
    if g.dim() > 1 or (g.dim() == 1 and g.shape[0] != P):
        raise ValueError(f"IntrospectionRecorder: gamma must be a float or [P={P}] values, got shape {tuple(g.shape)}")
    if not bool(((g >= 0) & (g <= 1)).all()):
        raise ValueError(f"IntrospectionRecorder: gamma must lie in [0, 1], got {gamma!r}")
    if g.dim() == 0 or bool((g == g.view(-1)[0]).all()):
        return float(g.view(-1)[0])
    return g


class IntrospectionRecorder(nn.Module):
    """Per-member episode memory ``SC`` feeding an :class:`ExperienceQueue` (Alg. 1 l. 14, 18-22).

    Args:
        queue: the population queue episodes are offered to (not a submodule:
            this module's ``state_dict`` holds only the current partial episodes).
        gamma: discount of the Monte Carlo estimate (eq. 3): a float, or one γ per member
            (a ``[P]`` float64 tensor or a sequence).  Shared values keep the float path;
            mixed ones give member k bitwise the returns of a recorder with the float γ_k
            (:func:`~introspective_dqn.core.returns.reward_to_go` per row: a float64 cumulative
            sum where γ_k = 1, the doubling scan elsewhere).
        max_len: initial buffer length ``T_max`` (the env's step cap); buffers
            double automatically if an episode gets longer.
        obs_dim: state dimension (defaults to ``queue.obs_dim``).

    Use: every environment step call :meth:`record` with the step's
    ``(s_t, a_t, r_t)`` of the members that acted, then :meth:`end_episodes`
    with the members whose episode just ended; their episodes are Monte-Carlo
    estimated (no bootstrap, eq. 3) and offered to the queue in one batched
    ``queue.insert`` (source 0), then those members are cleared.
    """

    obs: Tensor
    action: Tensor
    reward: Tensor
    length: Tensor

    def __init__(
        self, queue: ExperienceQueue, gamma: float | Tensor, max_len: int, obs_dim: int | None = None
    ) -> None:
        super().__init__()
        if obs_dim is None:
            obs_dim = queue.obs_dim
        if obs_dim != queue.obs_dim:
            raise ValueError(
                f"IntrospectionRecorder: obs_dim {obs_dim} != queue.obs_dim {queue.obs_dim}"
            )
        if isinstance(max_len, bool) or not isinstance(max_len, int) or max_len < 1:
            raise ValueError(
                f"IntrospectionRecorder: max_len must be a positive int, got {max_len!r}"
            )
        P, dev = queue.population, queue.device
        object.__setattr__(self, "queue", queue)  # plain reference, not a submodule
        #: γ of eq. 3: a float, or the ``[P]`` float64 values when the members' γ differ
        self.gamma: float | Tensor = _member_gamma(gamma, P)
        self._gamma_rows = None if isinstance(self.gamma, float) else self.gamma.to(dev)
        self.obs_dim = obs_dim
        self.population = P
        self.register_buffer(
            "obs", torch.zeros(P, max_len, obs_dim, dtype=torch.float32, device=dev)
        )
        self.register_buffer("action", torch.zeros(P, max_len, dtype=torch.long, device=dev))
        self.register_buffer("reward", torch.zeros(P, max_len, dtype=torch.float32, device=dev))
        self.register_buffer("length", torch.zeros(P, dtype=torch.long, device=dev))
        self._rows = torch.arange(P, device=dev)
        self._row_stride = torch.tensor(max_len, device=dev)
        # Python-side upper bound on max(length): lets record() skip a device sync.
        self._len_bound = 0

    @property
    def max_len(self) -> int:
        return self.obs.shape[1]

    def _grow(self, new_len: int) -> None:
        P, T = self.population, self.max_len
        for name in ("obs", "action", "reward"):
            old = getattr(self, name)
            new = old.new_zeros((P, new_len, *old.shape[2:]))
            new[:, :T] = old
            setattr(self, name, new)
        self._row_stride = torch.tensor(new_len, device=self.length.device)

    @torch.no_grad()
    def record(
        self, obs: Tensor, action: Tensor, reward: Tensor, active: Tensor | None = None
    ) -> None:
        """Append ``(s_t [P,d], a_t [P], r_t [P])`` to the episodes of the ``active [P]`` members."""
        P, d = self.population, self.obs_dim
        if tuple(obs.shape) != (P, d):
            raise ValueError(
                f"IntrospectionRecorder.record: obs must have shape [P={P}, d={d}], got {tuple(obs.shape)}"
            )
        if tuple(action.shape) != (P,) or tuple(reward.shape) != (P,):
            raise ValueError(
                f"IntrospectionRecorder.record: action and reward must have shape [P={P}], "
                f"got {tuple(action.shape)} and {tuple(reward.shape)}"
            )
        if active is not None and (tuple(active.shape) != (P,) or active.dtype != torch.bool):
            raise ValueError(f"IntrospectionRecorder.record: active must be a bool tensor [P={P}]")
        bound = self.__dict__["_len_bound"] + 1  # plain int, set without nn.Module.__setattr__
        self.__dict__["_len_bound"] = bound
        if bound > self.max_len:
            self._len_bound = int(self.length.max()) + 1
            if self._len_bound > self.max_len:
                self._grow(2 * self.max_len)
        dev = self.length.device
        pos = self.length  # next free slot; < max_len for every member (checked above)
        # Inactive members also get written at their next free slot: that slot
        # lies beyond their episode, so it is ignored and overwritten later.
        # one flat index into the [P * T_max] rows of the three buffers (index_copy_ is ~2x
        # cheaper than a two-index scatter on CPU)
        flat = torch.addcmul(pos, self._rows, self._row_stride)
        T = self.max_len
        self.obs.view(P * T, d).index_copy_(0, flat, obs.to(device=dev, dtype=torch.float32))
        self.action.view(P * T).index_copy_(0, flat, action.to(device=dev, dtype=torch.long))
        self.reward.view(P * T).index_copy_(0, flat, reward.to(device=dev, dtype=torch.float32))
        if active is None:
            self.length.add_(1)
        else:
            self.length.add_(active.to(dev))

    @torch.no_grad()
    def record_steps(self, obs: Tensor, action: Tensor, reward: Tensor, mask: Tensor) -> None:
        """Append several steps per member at once: the ``mask [P, T]`` steps of ``obs [P, T, d]``,
        ``action [P, T]``, ``reward [P, T]``, in time order (a member's masked steps are
        consecutive steps of one episode).  Equal to calling :meth:`record` step by step."""
        P, T = mask.shape
        dev = self.length.device
        mask = mask.to(dev)
        count = mask.sum(1)
        before = torch.cumsum(mask, 1) - mask.long()  # masked steps earlier in the row
        bound = self.__dict__["_len_bound"] + T  # plain int, set without nn.Module.__setattr__
        self.__dict__["_len_bound"] = bound
        if bound > self.max_len:
            self._len_bound = int((self.length + count).max())
            if self._len_bound > self.max_len:
                self._grow(max(2 * self.max_len, self._len_bound))
        Tm = self.max_len
        sel = mask.view(-1).nonzero().squeeze(1)  # the masked steps, row-major: time order per row
        slot = (self.length[:, None] + before) + self._rows[:, None] * Tm  # [P, T]
        flat = slot.view(-1).index_select(0, sel)
        self.obs.view(P * Tm, -1).index_copy_(0, flat, obs.to(device=dev, dtype=torch.float32).reshape(P * T, -1)
                                              .index_select(0, sel))
        self.action.view(P * Tm).index_copy_(0, flat, action.to(device=dev, dtype=torch.long).reshape(-1)
                                             .index_select(0, sel))
        self.reward.view(P * Tm).index_copy_(0, flat, reward.to(device=dev, dtype=torch.float32).reshape(-1)
                                             .index_select(0, sel))
        self.length.add_(count)

    @torch.no_grad()
    def record_batch(self, obs: Tensor, action: Tensor, reward: Tensor, done: Tensor,
                     cut: Tensor | None = None) -> None:
        """Record a ``[P, T]`` batch of steps (``obs [P, T, d]``, ``action``, ``reward``, ``done [P, T]``
        bool, time last) whose episodes may end inside it: each member's steps up to its k-th end
        are recorded and its episode offered to the queue before its later steps (the recording of
        :class:`~introspective_dqn.transforms.BatchIntrospectiveShaping`, without Φ).  ``cut [P, T]``:
        the ends that are time limits, whose episodes are cleared instead of offered
        (``shaping.truncated=drop``).  The Python loop runs over the batch's episode ends (rounds),
        never over steps or members."""
        done = done.to(self.length.device)
        seg = torch.cumsum(done, 1) - done.long()  # episode ends before step t, per member
        n_rounds = int(seg[:, -1].max()) + 1
        for k in range(n_rounds):
            in_k = seg == k
            self.record_steps(obs, action, reward, in_k)  # Alg. 1 line 14
            ends = (in_k & done).any(1)
            if cut is not None:
                dropped = (in_k & cut.to(in_k.device)).any(1)
                if bool(dropped.any()):
                    self.reset(members=dropped)
            if bool(ends.any()):
                self.end_episodes(ends)  # Alg. 1 lines 18-22

    @torch.no_grad()
    def end_episodes(self, done: Tensor) -> None:
        """Estimate (eq. 3) and FILTER (Alg. 2) the episodes of the ``done [P]`` members, then clear them.

        One queue merge for all finished members (see :meth:`end_rows`).
        """
        P = self.population
        if tuple(done.shape) != (P,) or done.dtype != torch.bool:
            raise ValueError(
                f"IntrospectionRecorder.end_episodes: done must be a bool tensor [P={P}]"
            )
        self.end_rows(torch.nonzero(done.to(self.length.device)).squeeze(1))

    @torch.no_grad()
    def end_rows(self, rows: Tensor) -> None:
        """:meth:`end_episodes` for the members ``rows [R]`` (distinct, ascending, long).

        Eq. 3 on those members' episodes only, then FILTER into just their queues (one
        merge); padding past each episode's end is masked out.
        """
        if rows.numel() == 0:
            return
        lengths = self.length.index_select(0, rows)
        T = int(lengths.max())  # the one host sync of an episode end
        if T > 0:
            mask = self._steps(T) < lengths[:, None]
            r = torch.where(mask, self.reward.index_select(0, rows)[:, :T], 0.0)
            if self._gamma_rows is not None:  # one γ per member: each row as its float γ gives it
                g = self._gamma_rows.index_select(0, rows)[:, None]
                q = reward_to_go(r.to(torch.float64), g).to(torch.float32)
            elif self.gamma == 1.0:  # the paper's CartPole: a reversed cumulative sum, in float64
                q = r.flip(-1).cumsum(-1, dtype=torch.float64).flip(-1).to(torch.float32)
            else:
                q = reward_to_go(r.to(torch.float64), self.gamma).to(torch.float32)
            self.queue.insert_rows(rows, self.obs.index_select(0, rows)[:, :T],
                                   self.action.index_select(0, rows)[:, :T], q, mask, n_valid=lengths)
        self.length.index_fill_(0, rows, 0)

    def _steps(self, T: int) -> Tensor:
        steps = self.__dict__.get("_steps_cache")
        if steps is None or steps.numel() < T or steps.device != self.length.device:
            steps = self.__dict__["_steps_cache"] = torch.arange(max(T, self.max_len), device=self.length.device)
        return steps[:T]

    @torch.no_grad()
    def reset(self, members: Tensor | None = None) -> None:
        """Drop the partial episodes (all members, or where the ``[P]`` bool mask is True) without offering them."""
        if members is None:
            self.length.zero_()
            self._len_bound = 0
        else:
            self.length.masked_fill_(members.to(self.length.device), 0)

    def _apply(self, fn, recurse=True):  # keep the cached row index on the buffers' device
        out = super()._apply(fn, recurse)
        self._rows = torch.arange(self.population, device=self.length.device)
        if self._gamma_rows is not None:
            self._gamma_rows = self._gamma_rows.to(self.length.device)
        self._row_stride = torch.tensor(self.max_len, device=self.length.device)
        return out

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):  # type: ignore[override]
        key = prefix + "obs"
        if key in state_dict and state_dict[key].shape[1] != self.max_len:
            self._grow_to_exact(state_dict[key].shape[1])
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        self._len_bound = self.max_len  # unknown after a load: force one real check

    def _grow_to_exact(self, new_len: int) -> None:
        P = self.population
        for name in ("obs", "action", "reward"):
            old = getattr(self, name)
            setattr(self, name, old.new_zeros((P, new_len, *old.shape[2:])))
        self._row_stride = torch.tensor(new_len, device=self.length.device)
