"""Watkins Q(λ) with replacing traces over sparse binary features, batched over a population.

Implements the online update of Algorithm 1, line 13, with eligibility traces:

    δ_t = r_t + F(s_t, a_t, s_{t+1}, a_{t+1}) + γ (1 − term_t) max_b Q(s_{t+1}, b) − Q(s_t, a_t)
    w  ← w + α δ_t e_t

* **Replacing traces** (Singh & Sutton 1996): the features active in s_t get
  trace 1 for a_t and 0 for every other action; older traces decay by γλ.
* **Watkins' cut**: when the next action a_{t+1} is exploratory (its Q is below
  the max), all traces are zeroed after the update; so they are at episode end.
* **Terminal** steps do not bootstrap; a time-limit truncation does.
* **F** is the shaping term (``introspective_dqn.core.shaping.shaping_reward``); zero
  for plain Q(λ).

Truncated trace (deviation, see ``docs/deviations.md``).  A dense trace over
16 tilings × 14 641 cells × 2 actions per member would cost a full sweep of the
weights per step.  Instead the last K steps are kept in a ring buffer — each
entry holds the step's active features, their flat weight indices for the
action taken, and their trace value e — with K the smallest integer such that
(γλ)^K < ``trace_threshold`` (capped at ``max_trace_len``).  Every step all
trace values are multiplied by γλ (or zeroed after a cut), the new entry gets
e = 1, and the older entries of the features it activates get e = 0: that is
"replace" for the same action and "clear" for the others.  The only
approximation is dropping traces older than K steps, whose value is below
``trace_threshold``; with the threshold at 0 and episodes shorter than
``max_trace_len`` the update equals the dense one (tested).  A feature is
compared with the ring entries of its own tiling only (tilings own disjoint
index ranges; with ``hash_size`` two tilings may collide, and such collisions
are kept as separate traces).

``alpha`` is the step size of Q(s, a): each active weight moves by
α/n_active · δ · e (the usual tile-coding normalisation), unless
``normalize_alpha=False`` (then every active weight moves by α · δ · e).

Self-imitation (Oh et al. 2018, ``agent.sil_weight``; docs/deviations.md, "Self-imitation (SIL)
from the introspective queue").  With a queue attached (:meth:`set_sil_queue`) and a weight w > 0,
after the TD update of step t every member whose queue holds entries draws one of them, (s_d, a_d,
R) with R its Monte Carlo return (eq. 3), uniformly (its own stream, ``Purpose.SELF_IMITATION``
at counter t), and takes a semi-gradient step on ½ · max(R − Q(s_d, a_d), 0)²:

    w[i, a_d] ← w[i, a_d] + α w / n_active · max(R − Q(s_d, a_d), 0)   for each active i of s_d

(α w without the 1/n_active when ``normalize_alpha=False``), the step size taken in float64 and
cast to float32 as the TD step's.  Nothing moves where R ≤ Q(s_d, a_d), for a member with an
empty queue, w = 0 or a skipped step; with w = 0 for every member nothing is drawn at all.

Random numbers (ε-greedy, tie-breaking) come from :mod:`introspective_dqn.core.rng`
keyed by the member's seed and its own step count, so a member's run does not
depend on the population around it.

Per-member hyperparameters (``docs/deviations.md``, "Per-member hyperparameters").
γ, λ, α and ε may each be a float or one value per member (a ``[P]`` tensor or
sequence), so that one population can hold the members of several configs.  A
value shared by every member takes the scalar path (the same ops as a float);
otherwise member k computes with exactly the numbers a population of one with
its values computes with:

* γ: ``addcmul(r − Q(s, a), γ_k, max Q(s′, ·))`` — a fused multiply-add, as is the
  scalar path's ``add(…, alpha=γ)`` (both cast γ to float32);
* γλ: the product is taken in float64 as the float path does, then cast to float32;
* α: the step size ``α_k / n_active`` (float64, then float32, like the float path's
  scalar multiply);
* ε: compared per member row with the same float32 uniforms (``u < float32(ε_k)``);
* the trace length K_k = ``trace_length(γ_k λ_k, …)``: the ring holds K = max_k K_k
  slots and member k writes at slot ``t mod K_k``, so its slots ``0 .. K_k − 1`` hold
  exactly the single run's ring, in the same order, and its other slots stay
  empty (trace 0, adding only exact zeros to the weights).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from introspective_dqn.core import rng
from introspective_dqn.qfunctions.tile import LinearQ


def trace_length(gamma_lambda: float, threshold: float, max_len: int) -> int:
    """Steps a truncated trace keeps: the smallest K with (γλ)^K < threshold, capped at max_len."""
    if gamma_lambda <= 0.0:
        return 1
    if gamma_lambda >= 1.0 or threshold <= 0.0:
        return max_len
    k = max(1, math.ceil(math.log(threshold) / math.log(gamma_lambda)))
    while gamma_lambda**k >= threshold:  # the log ratio can land on an integer (or round below it)
        k += 1
    while k > 1 and gamma_lambda ** (k - 1) < threshold:
        k -= 1
    return min(max_len, k)


def epsilon_greedy(q: torch.Tensor, explore: torch.Tensor, random_action: torch.Tensor, tie_u: torch.Tensor):
    """ε-greedy with uniform tie-breaking among maximal actions.

    Args:
        q: ``[P, A]`` action values.
        explore: ``[P]`` bool, take a uniformly random action (probability ε).
        random_action: ``[P]`` long, that random action.
        tie_u: ``[P, A]`` uniforms in ``[1, 2)`` that break ties among greedy actions.

    Returns ``(action [P] long, exploratory [P] bool)`` where *exploratory*
    means Q(s, action) < max_b Q(s, b) — the condition that cuts Watkins' trace.
    """
    ties = q == q.amax(-1, keepdim=True)
    greedy = (ties * tie_u).argmax(-1)
    action = torch.where(explore, random_action, greedy)
    exploratory = ~ties.gather(1, action[:, None]).squeeze(1)
    return action, exploratory


def draw_exploration(u: torch.Tensor, epsilon: float | torch.Tensor, n_actions: int):
    """Split uniforms ``[..., A + 2]`` into (explore, random action, tie-break) for :func:`epsilon_greedy`.

    ``epsilon``: a float, or a float32 tensor of the leading dims of ``u`` (``[P]`` for
    ``u [P, S, A + 2]``: one ε per member row, broadcast over the S steps).
    """
    if isinstance(epsilon, torch.Tensor):
        epsilon = epsilon.reshape(epsilon.shape + (1,) * (u.dim() - 1 - epsilon.dim()))
    explore = u[..., 0] < epsilon
    random_action = (u[..., 1] * n_actions).long().clamp_(max=n_actions - 1)
    return explore, random_action, u[..., 2 : 2 + n_actions] + 1.0


def _per_member(name: str, value, P: int) -> float | torch.Tensor:
    """A float when every member shares ``value``, else its ``[P]`` float64 values (exact as given:
    a sequence of floats, or a float64 tensor)."""
    if isinstance(value, bool):
        raise ValueError(f"WatkinsQLambda: {name} must be a float or [P={P}] values, got {value!r}")
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, torch.Tensor) and value.is_floating_point() and value.dtype != torch.float64:
        # a float32 tensor has already rounded 0.1 to 0.10000000149: not the config's value
        raise ValueError(f"WatkinsQLambda: {name} must be float64 values (or a sequence of floats), got {value.dtype}")
    v = torch.as_tensor(value, dtype=torch.float64).detach().cpu()
    if v.dim() == 0:
        return float(v)
    if tuple(v.shape) != (P,):
        raise ValueError(f"WatkinsQLambda: {name} must be a float or [P={P}] values, got shape {tuple(v.shape)}")
    if not bool(torch.isfinite(v).all()):
        raise ValueError(f"WatkinsQLambda: {name} must be finite, got {v.tolist()}")
    return float(v[0]) if bool((v == v[0]).all()) else v


class WatkinsQLambda(nn.Module):
    """Online Watkins Q(λ) for P members over a :class:`LinearQ`.

    Args:
        qfn: the linear Q (its coder gives the active features).
        gamma, lam, alpha, epsilon: the paper's γ, λ, α, ε; each a float, or one value
            per member (``[P]`` tensor or sequence, see the module docstring).  The
            attributes of the same names hold a float when the members share the
            value (today's scalar path) and the ``[P]`` float64 values otherwise;
            :meth:`per_member` gives ``[P]`` values either way (e.g. for logging).
        seeds: ``[P]`` member seeds (int64) for the random streams.
        trace_threshold, max_trace_len: the truncated-trace bound.
        normalize_alpha: split α over the n active features (α is then the step
            size of Q(s, a)); otherwise every active weight moves by α·δ·e.
        sil_weight: self-imitation's weight (module docstring), a float or ``[P]`` values; it acts
            once a queue is attached with :meth:`set_sil_queue`.
    """

    #: steps of random numbers generated per call
    _CHUNK = 256

    def __init__(
        self,
        qfn: LinearQ,
        gamma: float | torch.Tensor,
        lam: float | torch.Tensor,
        alpha: float | torch.Tensor,
        epsilon: float | torch.Tensor,
        seeds: torch.Tensor,
        trace_threshold: float = 1e-4,
        max_trace_len: int = 64,
        normalize_alpha: bool = True,
        sil_weight: float | torch.Tensor = 0.0,
    ):
        super().__init__()
        self.qfn = qfn
        P, F, A = qfn.weight.shape
        T = qfn.n_active
        dev = qfn.weight.device
        self.gamma, self.lam, self.alpha, self.epsilon = (
            _per_member(n, v, P) for n, v in (("gamma", gamma), ("lam", lam), ("alpha", alpha), ("epsilon", epsilon)))
        if all(isinstance(v, float) for v in (self.gamma, self.lam)):
            gamma_lambda: float | torch.Tensor = self.gamma * self.lam
            self.K = K = trace_length(gamma_lambda, trace_threshold, max_trace_len)
            self._K_member = None  # one ring length: slot t mod K for every member
        else:  # γλ per member, in float64 as the float path multiplies
            gamma_lambda = self.per_member("gamma") * self.per_member("lam")
            ks = [trace_length(float(g), trace_threshold, max_trace_len) for g in gamma_lambda]
            self.K = K = max(ks)
            # member k writes at slot t mod K_k of a ring of K = max K_k slots (module docstring)
            self._K_member = None if min(ks) == K else torch.tensor(ks, dtype=torch.int64, device=dev)
        self.register_buffer("keys", rng.member_keys(torch.as_tensor(seeds, dtype=torch.int64, device=dev)))
        # Ring buffer of the last K steps: member-global feature rows, flat weight
        # indices (row * A + action) and each entry's replacing trace e: (γλ)^age,
        # 0 once cut, 0 once a newer step activated the same feature.
        self.register_buffer("tr_row", torch.full((P, K, T), -1, dtype=torch.int64, device=dev))
        self.register_buffer("tr_flat", torch.zeros(P, K, T, dtype=torch.int64, device=dev))
        self.register_buffer("trace", torch.zeros(P, K, T, device=dev))
        self.t = 0  # global step counter (python int; saved via get_extra_state)
        self._chunks: dict[int, tuple[int, torch.Tensor]] = {}
        self._A, self._T = A, T
        self._zero = torch.zeros((), device=dev)
        self._one = torch.ones((), device=dev)
        self._members = torch.arange(P, device=dev)
        if isinstance(gamma_lambda, float):
            self._gamma_lambda = torch.full((), gamma_lambda, device=dev)
            # factor applied to every trace at the next step: γλ, or 0 after a cut
            self.register_buffer("next_decay", torch.full((P, 1, 1), gamma_lambda, device=dev))
        else:
            self._gamma_lambda = gamma_lambda.to(device=dev, dtype=torch.float32).view(P, 1, 1)
            self.register_buffer("next_decay", self._gamma_lambda.clone())
        # γ of the bootstrap: a float (add(..., alpha=γ)) or a [P] float32 column (addcmul)
        self._gamma_col = None if isinstance(self.gamma, float) else self.gamma.to(dev, torch.float32)
        step_size = self.alpha / T if normalize_alpha else self.alpha  # float64, like the float path
        self._step_size = step_size if isinstance(step_size, float) else step_size.to(dev, torch.float32)
        self._epsilon = self.epsilon if isinstance(self.epsilon, float) else self.epsilon.to(dev, torch.float32)
        # self-imitation: the step size α·w (/ n_active), float64 then float32 as the TD step's; the
        # members it moves (None: all, when they share it); its own random stream
        self.sil_weight = _per_member("sil_weight", sil_weight, P)
        if isinstance(self.sil_weight, float) and self.sil_weight < 0.0 or (
                not isinstance(self.sil_weight, float) and bool((self.sil_weight < 0).any())):
            raise ValueError(f"WatkinsQLambda: sil_weight must be >= 0, got {sil_weight!r}")
        sil_step = step_size * self.sil_weight
        if isinstance(sil_step, float):
            self._sil_step, self._sil_on = (sil_step if sil_step > 0.0 else None), None
        else:
            self._sil_step, self._sil_on = sil_step.to(dev, torch.float32), (sil_step > 0).to(dev)
        self.register_buffer("sil_keys", rng.purpose_keys(self.keys, rng.Purpose.SELF_IMITATION), persistent=False)
        self.__dict__["sil_queue"] = None  # a plain reference, not a submodule (the runner checkpoints it)

    def per_member(self, name: str) -> torch.Tensor:
        """``[P]`` float64 values of the hyperparameter ``name`` (``"gamma"``, ``"lam"``,
        ``"alpha"``, ``"epsilon"`` or ``"sil_weight"``), whether the members share it or not."""
        if name not in ("gamma", "lam", "alpha", "epsilon", "sil_weight"):
            raise ValueError(f"WatkinsQLambda.per_member: unknown hyperparameter {name!r}")
        v = getattr(self, name)
        P = self.qfn.weight.shape[0]
        return torch.full((P,), v, dtype=torch.float64) if isinstance(v, float) else v.clone()

    def kernel_params(self) -> dict:
        """The per-member constants of :meth:`update` and :meth:`act` as ``[P]`` numpy arrays, in the
        dtypes the torch ops compute with, for the compiled twin (:mod:`introspective_dqn.kernels`):
        ``gamma`` (float32, δ's bootstrap), ``gamma_lambda`` (float32, the trace decay), ``step_size``
        (float32, α/n or α), ``epsilon`` (float32) and ``ring`` (int64, each member's K_k)."""
        P = self.qfn.weight.shape[0]

        def col(v, dtype):
            return np.full(P, v, dtype=dtype) if isinstance(v, float) else v.detach().cpu().numpy().reshape(P).astype(dtype)

        gl = self._gamma_lambda
        ring = (np.full(P, self.K, dtype=np.int64) if self._K_member is None
                else self._K_member.cpu().numpy().astype(np.int64))
        return {"gamma": col(self.gamma if isinstance(self.gamma, float) else self.gamma.to(torch.float32), np.float32),
                "gamma_lambda": np.broadcast_to(gl.detach().cpu().numpy().reshape(-1), (P,)).astype(np.float32),
                "step_size": col(self._step_size, np.float32), "epsilon": col(self._epsilon, np.float32),
                "ring": ring}

    # ------------------------------------------------------------- acting
    def act(self, q: torch.Tensor, purpose: rng.Purpose = rng.Purpose.NEXT_ACTION):
        """ε-greedy action for every member at the current step (Alg. 1 lines 7, 12).

        The random numbers are a pure function of (member seed, step, purpose);
        they are drawn ``_CHUNK`` steps at a time.
        """
        return epsilon_greedy(q, *self._draws(purpose))

    def observe(self, obs: torch.Tensor, purpose: rng.Purpose = rng.Purpose.NEXT_ACTION):
        """Alg. 1 lines 7 and 12 for every member: ``obs [P, d]`` → ``(rows [P, T], Q(obs, ·) [P, A],
        action [P], exploratory [P])`` (:meth:`LinearQ.features`, :meth:`LinearQ.values`, :meth:`act`)."""
        rows = self.qfn.features(obs)
        q = self.qfn.values(rows)
        action, exploratory = self.act(q, purpose)
        return rows, q, action, exploratory

    def _draws(self, purpose: rng.Purpose):
        """This step's (explore, random action, tie-break) uniforms of ``purpose`` (see :meth:`act`)."""
        purpose = int(purpose)
        start, chunk = self._chunks.get(purpose, (None, None))
        if chunk is None or not (start <= self.t < start + self._CHUNK):
            start = self.t
            steps = torch.arange(start, start + self._CHUNK, device=self.keys.device)
            u = rng.uniform_grid(self.keys, steps * rng.LANES_PER_STEP + int(purpose), self._A + 2)
            chunk = [x.transpose(0, 1).contiguous() for x in draw_exploration(u, self._epsilon, self._A)]
            self._chunks[purpose] = (start, chunk)
        i = self.t - start
        return chunk[0][i], chunk[1][i], chunk[2][i]

    # ------------------------------------------------------------- update
    def update(
        self,
        rows: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        q_next: torch.Tensor,
        terminated: torch.Tensor,
        cut: torch.Tensor,
        shaping: torch.Tensor | None = None,
        skip: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """One online step for every member (Alg. 1 line 13); returns δ ``[P]``.

        Args:
            rows: ``[P, T]`` member-global active features of s_t (``LinearQ.features``).
            action: ``[P]`` a_t.
            reward: ``[P]`` r_t (environment reward).
            q_next: ``[P, A]`` Q(s_{t+1}, ·) before this update.
            terminated: ``[P]`` bool, s_{t+1} is terminal (no bootstrap).
            cut: ``[P]`` bool, zero all traces after this update (a_{t+1}
                exploratory, or the episode ended).
            shaping: ``[P]`` the shaping term F, or None.
            skip: ``[P]`` bool, members whose transition is not real (their emulator was
                restarted): δ is set to 0 for them, so their weights do not move.
        """
        w = self.qfn.weight.view(-1)
        t, K = self.t, self.K
        flat = torch.add(action[:, None], rows, alpha=self._A)  # [P, T] indices of (s_t, a_t)
        q_next_max = q_next.amax(-1).masked_fill_(terminated, 0.0)
        if self._gamma_col is None:
            delta = torch.add(reward - w.take(flat).sum(-1), q_next_max, alpha=self.gamma)
        else:  # per-member γ: the same fused multiply-add as add(..., alpha=γ)
            delta = torch.addcmul(reward - w.take(flat).sum(-1), q_next_max, self._gamma_col)
        if shaping is not None:
            delta = delta + shaping
        if skip is not None:
            delta = delta.masked_fill(skip, 0.0)

        # decay every trace by γλ (or kill all after a cut), then push (s_t, a_t)
        # with trace 1: the older entries of its features are replaced (same
        # action) or cleared (other actions)
        self.trace.mul_(self.next_decay)
        self.trace.masked_fill_(self.tr_row == rows[:, None, :], 0.0)
        if self._K_member is None:
            slot = t % K
            self.tr_row[:, slot] = rows
            self.tr_flat[:, slot] = flat
            self.trace[:, slot] = 1.0
        else:  # member k's ring is its slots 0 .. K_k - 1
            at = (self._members, t % self._K_member)
            self.tr_row.index_put_(at, rows)
            self.tr_flat.index_put_(at, flat)
            self.trace.index_put_(at, self._one)
        w.index_add_(0, self.tr_flat.view(-1), (self.trace * (delta * self._step_size)[:, None, None]).view(-1))
        queue = self.__dict__["sil_queue"]
        if queue is not None and self._sil_step is not None:
            self.self_imitate(queue, t, skip)

        # Watkins' cut / episode end: every trace written so far dies
        self.next_decay = torch.where(cut[:, None, None], self._zero, self._gamma_lambda)
        self.t = t + 1
        return delta

    def _sil_uniform(self, t: int) -> torch.Tensor:
        """``[P, 1]``: each member's self-imitation uniform at step ``t`` (its own stream at counter t),
        drawn ``_CHUNK`` steps at a time (``uniform_grid``: the same numbers as one by one)."""
        start, chunk = self._chunks.get(int(rng.Purpose.SELF_IMITATION), (None, None))
        if chunk is None or not (start <= t < start + self._CHUNK):
            start = t
            steps = torch.arange(start, start + self._CHUNK, device=self.keys.device)
            chunk = rng.uniform_grid(self.sil_keys, steps, 1)[:, :, 0]  # [P, CHUNK]
            self._chunks[int(rng.Purpose.SELF_IMITATION)] = (start, chunk)
        i = t - start
        return chunk[:, i:i + 1]

    def set_sil_queue(self, queue) -> None:
        """Self-imitate from ``queue`` (an :class:`~introspective_dqn.core.queue.ExperienceQueue` of these P
        members, or None: off) after every :meth:`update`; a no-op while ``sil_weight`` is 0."""
        if queue is not None and queue.population != self.qfn.weight.shape[0]:
            raise ValueError(f"WatkinsQLambda.set_sil_queue: a queue of {queue.population} members for "
                             f"{self.qfn.weight.shape[0]}")
        self.__dict__["sil_queue"] = queue

    def self_imitate(self, queue, t: int, skip: torch.Tensor | None = None) -> torch.Tensor:
        """Self-imitation at step ``t`` (module docstring): one uniformly drawn entry (s_d, a_d, R) of
        each member's ``queue``, and ``w ← w + α·w_sil/n · max(R − Q(s_d, a_d), 0)`` on a_d's active
        weights of s_d.  ``skip [P]``: members that do not move.  Returns ``max(R − Q, 0) [P]``
        (0 for the members that did not move)."""
        if self._sil_step is None:
            return torch.zeros(self.qfn.weight.shape[0], device=self.keys.device)
        obs, action, ret = queue.entries_at(queue.draw(self._sil_uniform(t)))  # [P, 1, d], [P, 1], [P, 1]
        rows = self.qfn.features(obs[:, 0])  # [P, T] member-global features of s_d
        flat = torch.add(action, rows, alpha=self._A)
        w = self.qfn.weight.view(-1)
        on = queue.size > 0
        if self._sil_on is not None:
            on = on & self._sil_on
        if skip is not None:
            on = on & ~skip
        gap = torch.where(on, (ret[:, 0] - w.take(flat).sum(-1)).clamp_(min=0.0), self._zero)
        w.index_add_(0, flat.view(-1), (gap * self._sil_step)[:, None].expand_as(flat).reshape(-1))
        return gap

    def moved_members(self, state: dict, old: torch.Tensor, new: torch.Tensor, K: int) -> dict:
        """``state`` (this class's ``state_dict``, its member rows those of the members at positions
        ``old [R]`` of their population) for the same members at positions ``new [R]`` of a
        population with a ring of ``K`` steps (runners/compaction.py).  The traces hold member-global
        indices (``member · F + feature``, and that times A plus the action), which move by the
        positions' difference; a smaller ring drops slots that none of these members uses (member
        k's ring is its slots 0 … K_k − 1), a larger one adds empty slots."""
        F, A = self.qfn.n_features, self._A
        shift = (new - old).to(torch.int64)[:, None, None]
        row, flat, trace = state["tr_row"], state["tr_flat"], state["trace"]
        used = row >= 0
        row = torch.where(used, row + shift * F, row)
        flat = torch.where(used, flat + shift * (F * A), torch.zeros_like(flat))
        k_in = row.shape[1]
        if K < k_in:
            if bool(used[:, K:].any()):
                raise ValueError(f"WatkinsQLambda.moved_members: a ring of {K} steps drops used trace slots")
            row, flat, trace = row[:, :K], flat[:, :K], trace[:, :K]
        elif K > k_in:
            pad = (0, 0, 0, K - k_in)
            row = torch.nn.functional.pad(row, pad, value=-1)
            flat, trace = torch.nn.functional.pad(flat, pad), torch.nn.functional.pad(trace, pad)
        return {**state, "tr_row": row.contiguous(), "tr_flat": flat.contiguous(), "trace": trace.contiguous()}

    def reset_traces(self, mask: torch.Tensor) -> None:
        """Kill the traces of members in ``mask`` now."""
        self.trace.masked_fill_(mask[:, None, None], 0.0)

    def get_extra_state(self):
        return {"t": self.t}

    def set_extra_state(self, state):
        self.t = int(state["t"])
        self._chunks = {}
