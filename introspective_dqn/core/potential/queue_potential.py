""":class:`QueuePotential` is the introspective potential over the agent's
experience queue (eq. 4):

    Phi(s, a) = rho * max_{(s_i, a_i = a) in PQ} g(s, s_i, Sigma) * q_i          (eq. 4)

``mode="max_product"`` is eq. 4 exactly as printed: the max runs over the
*product* ``g * q``.  With negative q values this is still taken literally (the
max of the products, so a far-away negative entry, whose product is close to 0,
beats a nearby one); this is documented, and ``q_floor`` (below) moves q's zero instead.
``mode="nearest"`` is the reading of the §3.2 text ("look in the priority queue
for the recorded state-action pair that is most similar to the current, using
Equation 1. Then ..."): take the matching entry with the largest ``g`` and use
``rho * g * q`` of that entry (ties in ``g`` go to the first entry in storage
order).

Where q is zero (``q_floor``).  Eq. 4 as printed (``q_floor="none"``) measures q from 0; with
every return negative (−1 a step) the max then goes to far entries, where g·q ≈ 0, and the best
states *repel* (docs/deviations.md, "Negative returns: where Φ's zero is").  With a floor f
(a ``[P]`` value per member) both modes use ``q_i − f`` in place of ``q_i``:

    Phi(s, a) = rho * max_{(s_i, a_i = a)} g(s, s_i) (q_i − f)                    (eq. 4, floored)
    Phi(s, a) = rho * g(s, s_j) (q_j − f),  j = argmax_{(s_i, a_i = a)} g(s, s_i)  ("nearest")

``q_floor="queue_min"``: f = the member's lowest q over its valid entries (recomputed at every
queue change; its lowest entry then weighs 0); a number or a ``[P]`` tensor: that constant f
(the runners' ``shaping.q_floor=env_min``, the worst return the env allows,
:func:`introspective_dqn.envs.worst_return`).  ``q_i − f >= 0`` for every entry under
queue_min, and for every return the env can produce under env_min, so Φ >= 0, is 0 far from
all entries and highest near the best ones, as on CartPole.  Nearest still picks its entry by
g alone; the floor changes only its weight.

The queue only changes between episodes, so :class:`QueuePotential` caches the
pre-processed (whitened, transposed) keys and the per-action penalty table
(:func:`action_penalty_table`) keyed on ``queue.version``; a per-step query is
then ~15 small tensor ops (one GEMM, clamp, exp, threshold, one gather, one
addcmul, one amax, plus O(P*B) bookkeeping).

Log-domain fast path (``QueuePotential``, ``mode="max_product"``, a
:class:`~introspective_dqn.core.similarity.GaussianSimilarity`, every valid weight w = q − f >= 0
-- always so on CartPole, whose rewards are +1, and under any floor that holds; an entry with
w = 0 has log w = −inf and scores like an entry of another action, so it adds 0 as in the kernel).  For w >= 0 and g = exp(e),
``max_i g_i q_i = exp(max_i (e_i + log q_i))``, and ``e_i + log q_i`` is bilinear in
augmented vectors; the action match is K more rows (0 where entry i has action k,
-1e30 elsewhere) picked by a one-hot of the queried action.  So the keys are
``[P, d+1+K, C]`` and a query is one GEMM, one max over C and one exp of ``[P, B]``:
no ``[P, B, C]`` gather, mask, exp or product, and fewer bytes read per query than the
kernel's keys and penalty table.  It is mathematically identical to the kernel above
(float32 rounding apart, ~1e-6 relative; the kernel's flush of ``g < 2e-35`` to 0 is
not applied, a difference below ``2e-35 * q``); it is chunked over C like the kernel.
Under ``q_floor="queue_min"`` a merge that moves a member's floor changes all of its weights:
the keys are then rebuilt (and a traced query is redone) instead of updated at the written slots.
Mixed-sign weights (e.g. Mario's death penalty with no floor), ``"nearest"``, other similarities, or
``log_domain=False`` (for ablations and tests) use the kernel.

Traced queries (``phi_traced`` / ``phi_rows_update``, the DQN batch shaping's later rounds):
after a FILTER merge, eq. 4's max over the new queue is the max of the old max over the retained
entries and the max over the written ones, so a repeated query of the same states needs only the
written slots, unless an overwritten entry could have been the old maximiser (then a fresh query).

A similarity with per-member parameters (``similarity.per_member``, e.g. one σ per member)
is told which members a call's rows belong to wherever the potential works on a subset of
members (``phi_rows``, the re-preparation of changed members, the fast path's written slots),
so member k's Φ is bitwise that of a one-member potential with member k's parameters.


The max itself is the kernel that eq. 2 shares (:mod:`introspective_dqn.core.potential.kernel`).
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from introspective_dqn.core.potential.kernel import (
    DEFAULT_MAX_ELEMENTS,
    MODES,
    Mode,
    PhiTrace,
    action_penalty_table,
    check_floor,
    check_query,
    check_rho,
    check_similarity_population,
    masked_max_potential,
    members_of,
    place_in_member,
    scaled,
    transposed,
)
from introspective_dqn.core.queue import ExperienceQueue
from introspective_dqn.core.similarity import Similarity


class QueuePotential:
    """Eq. (4): ``Phi(s, a) = rho * max_{(s_i, a)} g(s, s_i) q_i`` over an :class:`ExperienceQueue`.

    Args:
        queue: the population's experience queue (read, never modified).
        similarity: ``g`` (e.g. :class:`~introspective_dqn.core.similarity.GaussianSimilarity`).
        rho: scaling ``rho`` (paper: 0.2 on CartPole); a float or a ``[P]`` tensor.
            It is a plain attribute and may be changed at any time (schedules).
        mode: ``"max_product"`` (eq. 4 as printed) or ``"nearest"`` (§3.2 text).
        max_elements: chunking budget, see the module docstring.
        log_domain: allow the log-domain fast path (module docstring); False forces the kernel.
        normalize: ``"none"`` (eq. 4) or ``"q_range"``: Φ divided by each member's queue q
            range (max q − min q over its valid entries; one distinct q: its magnitude), so
            that Φ stays within about ρ whatever the returns' scale (an ablation; eq. 4 does not normalise).
        n_actions: the env's number of actions, if known.  The fast path then sizes its
            action rows once and trusts every query action to lie in ``[0, n_actions)``
            (the learners' actions always do), which saves two ops per query; without it,
            any integer action is accepted (one no entry has gives 0).
        q_floor: where q is zero (module docstring): ``"none"`` (eq. 4 as printed), ``"queue_min"``
            (each member's lowest queued q), or a constant floor, a number or a ``[P]`` tensor
            (e.g. the env's worst return).  Φ uses ``q − floor`` for q in both modes.  Fixed at
            construction.

    This is a plain object, not an ``nn.Module``: it owns no state (the queue
    holds it), so it never duplicates the queue in a checkpoint.
    """

    def __init__(
        self,
        queue: ExperienceQueue,
        similarity: Similarity,
        rho: float | Tensor = 1.0,
        mode: Mode = "max_product",
        max_elements: int = DEFAULT_MAX_ELEMENTS,
        log_domain: bool = True,
        n_actions: int | None = None,
        normalize: Literal["none", "q_range"] = "none",
        q_floor: str | float | Tensor = "none",
    ) -> None:
        if not isinstance(queue, ExperienceQueue):
            raise ValueError(
                f"QueuePotential: queue must be an ExperienceQueue, got {type(queue).__name__}"
            )
        if mode not in MODES:
            raise ValueError(f"QueuePotential: mode must be one of {MODES}, got {mode!r}")
        if max_elements < 1:
            raise ValueError(f"QueuePotential: max_elements must be >= 1, got {max_elements}")
        check_similarity_population("QueuePotential", similarity, queue.population)
        self.queue = queue
        self.similarity = similarity
        self.mode: Mode = mode
        self.max_elements = int(max_elements)
        self.log_domain = bool(log_domain)
        if n_actions is not None and (isinstance(n_actions, bool) or not isinstance(n_actions, int) or n_actions < 1):
            raise ValueError(f"QueuePotential: n_actions must be a positive int or None, got {n_actions!r}")
        self.n_actions = n_actions
        if normalize not in ("none", "q_range"):
            raise ValueError(f"QueuePotential: normalize must be none|q_range, got {normalize!r}")
        self.normalize = normalize
        self._q_floor = q_floor
        self._floor_const = check_floor("QueuePotential", q_floor, queue.population)
        self._floor_key: tuple | None = None
        self._floor_val: Tensor | None = None
        self._weight_key: tuple | None = None
        self._weight_val: Tensor | None = None
        self._fast_floor: Tensor | None = None  # the floor the fast keys were built with (queue_min)
        self._scale_key: tuple | None = None
        self._scale: Tensor | None = None
        self.rho = rho
        self._cache_key: tuple | None = None
        self._keys: tuple[Tensor, ...] = ()
        self._penalty: Tensor | None = None
        # log-domain fast path (module docstring): keys [P, d+1+K, C], or None where it does not apply
        self._fast_key: tuple | None = None
        self._fast: Tensor | None = None
        self._fast_K = 0
        # the key columns the last fast-key update overwrote: (version, member, slot, old columns)
        self._overwritten: tuple | None = None

    @property
    def rho(self) -> Tensor:
        """Each member's ρ, ``[P]`` float32 (set a float or a ``[P]`` tensor)."""
        return self._rho

    @rho.setter
    def rho(self, value: float | Tensor) -> None:
        self._rho = check_rho("QueuePotential", value, self.queue.population).to(self.queue.q.device)
        self._rho_col = self._rho[:, None]

    @property
    def q_floor(self) -> str | float | Tensor:
        """Where q is zero: ``"none"``, ``"queue_min"`` or the constant floor given."""
        return self._q_floor

    def floor(self) -> Tensor | None:
        """Each member's floor f ``[P]`` (float32) under the current queue, or None (``q_floor="none"``)."""
        q = self.queue
        if isinstance(self._q_floor, str) and self._q_floor == "none":
            return None
        key = (q.version, q.q.data_ptr(), q.q.device)
        if key != self._floor_key or self._floor_val is None:
            if self._floor_const is not None:
                f = self._floor_const.to(q.q.device).expand(q.population)
            else:  # queue_min: the lowest valid q of each member (an empty member: 0, it has no entry)
                lo = q.q.masked_fill(~q.valid, float("inf")).amin(-1)
                f = torch.where(torch.isinf(lo), 0.0, lo)
            self._floor_val, self._floor_key = f.to(torch.float32).contiguous(), key
        return self._floor_val

    def _weight(self) -> Tensor:
        """The ``[P, C]`` weights of the entries: ``q`` (no floor) or ``q − floor``."""
        q = self.queue
        f = self.floor()
        if f is None:
            return q.q
        key = (q.version, q.q.data_ptr(), q.q.device)
        if key != self._weight_key or self._weight_val is None:
            self._weight_val, self._weight_key = q.q - f[:, None], key
        return self._weight_val

    def _normalized(self, phi: Tensor, rows: Tensor | None = None) -> Tensor:
        """``phi`` divided by the members' queue q range (``normalize="q_range"``), else ``phi``."""
        if self.normalize == "none":
            return phi
        q = self.queue
        key = (q.version, q.q.data_ptr(), q.q.device)
        if key != self._scale_key or self._scale is None:
            hi = q.q.masked_fill(~q.valid, float("-inf")).amax(-1)
            lo = q.q.masked_fill(~q.valid, float("inf")).amin(-1)
            span = hi - lo  # the same with a floor (both ends move by it)
            f = self.floor()
            top = hi if f is None else hi - f  # the largest weight (q − floor)
            span = torch.where(span > 0, span, top.abs())  # one distinct q: its weight's magnitude; empty: inf
            self._scale = torch.where(span > 0, 1.0 / span, 1.0).to(torch.float32)[:, None]
            self._scale_key = key
        scale = self._scale if rows is None else self._scale.index_select(0, rows)
        return phi * scale.to(phi.device)

    def _prepared(self) -> tuple[tuple[Tensor, ...], Tensor]:
        q = self.queue
        key = (q.version, q.obs.data_ptr(), q.obs.device, q.action.data_ptr(), id(self.similarity),
               getattr(self.similarity, "version", 0))
        if key == self._cache_key and self._penalty is not None:
            return self._keys, self._penalty
        with torch.no_grad():
            if not self._update_rows(key):
                self._keys = self.similarity.prepare_keys(q.obs)
                self._penalty = action_penalty_table(q.action, q.valid)
        self._cache_key = key
        return self._keys, self._penalty

    def _update_rows(self, key: tuple) -> bool:
        """Re-prepare only the members the queue's last insert changed (one episode end usually
        changes a few of the P queues); False when a full re-preparation is needed."""
        q, old = self.queue, self._cache_key
        version, rows = getattr(q, "last_change", (None, None))
        if (old is None or self._penalty is None or rows is None or version != key[0]
                or old[0] != key[0] - 1 or old[1:] != key[1:]):
            return False
        if rows.numel() == 0:
            return True
        K = self._penalty.shape[-2] - 1
        action, valid = q.action.index_select(0, rows), q.valid.index_select(0, rows)
        if bool((valid & (action >= K)).any()):  # a new action: the table must grow
            return False
        fresh_keys = self.similarity.prepare_keys(q.obs.index_select(0, rows), **members_of(self.similarity, rows))
        for cached, fresh in zip(self._keys, fresh_keys, strict=True):
            cached.index_copy_(0, rows, fresh)
        self._penalty.index_copy_(0, rows, action_penalty_table(action, valid, n_rows=K))
        return True

    # ------------------------------------------------------- log-domain fast path
    def _key_rows(self, obs: Tensor, log_w: Tensor, action: Tensor, K: int, at: tuple | None) -> Tensor:
        """Fast-path key rows ``[..., D]`` of entries: the whole ``[P, C, d]`` queue (``at``
        None), or the ``[S, d]`` entries stored at ``at = (member [S], slot [S])``."""
        kw = {} if at is None else members_of(self.similarity, at[0])
        return self.similarity.log_key_rows(obs, log_w, action, K, **kw)

    def _fast_applies(self) -> bool:
        return self.log_domain and self.mode == "max_product" and self.similarity.supports_log_domain

    def _fast_cache_key(self) -> tuple:
        q = self.queue
        return (q.version, q.obs.data_ptr(), q.obs.device, q.action.data_ptr(), id(self.similarity))

    def _rebuild_fast(self) -> None:
        """All the fast keys ``[P, D, C]`` (None where the fast path does not apply: a weight
        q − floor < 0)."""
        q = self.queue
        w = self._weight()
        self._fast_floor = self.floor() if self._is_queue_min() else None
        if bool((q.valid & (w < 0)).any()):
            self._fast = None
            return
        K = max(self.n_actions or 1, int(torch.where(q.valid, q.action, -1).max()) + 1)
        # an entry with a negative action matches no query action (as in the masked kernel);
        # one with weight 0 (q at the floor) gets log 0 = -inf: it adds nothing, as g * 0 in the kernel
        log_w = torch.log(w.clamp(min=0.0)).masked_fill_(~q.valid | (q.action < 0), float("-inf"))
        rows = self._key_rows(q.obs, log_w, q.action.clamp(0, K - 1), K, None)
        self._fast, self._fast_K = transposed(rows), K
        self._overwritten = None

    def _fast_write(self, merge: tuple) -> bool:
        """Update the cached keys at the slots the queue's last merge wrote (every other slot
        is unchanged); False where the new entries break the fast path (a weight < 0, a new action)."""
        version, member, slot, obs, act, w = merge
        f = self.floor()
        if f is not None:
            w = w - f[member]
        if member.numel() == 0:
            self._overwritten = (version, member, slot, self._fast.new_zeros(0, self._fast.shape[1]))
            return True
        if bool(((w < 0) | (act < 0) | (act >= self._fast_K)).any()):
            return False
        self._overwritten = (version, member, slot, self._fast[member, :, slot])  # kept for phi_rows_update
        self._fast[member, :, slot] = self._key_rows(obs, torch.log(w), act, self._fast_K, (member, slot))
        return True

    def _prepared_fast(self) -> Tensor | None:
        """The fast path's keys for the current queue, or None where it does not apply."""
        if not self._fast_applies():
            return None
        key = self._fast_cache_key()
        if key == self._fast_key:
            return self._fast
        q = self.queue
        old, self._fast_key = self._fast_key, key
        with torch.no_grad():
            if (self._fast is not None and old is not None and old[0] == key[0] - 1 and old[1:] == key[1:]
                    and self._floor_kept()):
                merge = q.last_merge  # one queue change since the cache: a merge, or nothing
                if merge is not None and merge[0] == key[0] and self._fast_write(merge):
                    return self._fast
                version, rows = q.last_change
                if merge is None and version == key[0] and rows is not None and rows.numel() == 0:
                    return self._fast
            self._rebuild_fast()
        return self._fast

    def _is_queue_min(self) -> bool:
        return isinstance(self._q_floor, str) and self._q_floor == "queue_min"

    def _floor_kept(self) -> bool:
        """Whether the floor the fast keys hold is still the members' floor (only queue_min's moves)."""
        if not self._is_queue_min():
            return True
        return self._fast_floor is not None and bool(torch.equal(self.floor(), self._fast_floor))

    def _fast_query(self, obs: Tensor, action: Tensor, rows: Tensor | None) -> tuple[Tensor, Tensor, Tensor | None]:
        """The fast path's query rows ``x1 [R, B, D]``, ``|x_w|^2 [R, B]`` and, where query actions
        are not trusted to lie in ``[0, K)``, the mask of those that do (the others get Φ = 0)."""
        K = self._fast_K
        trusted = self.n_actions == K  # every query action lies in [0, K) (the n_actions contract)
        a = action if trusted else action.clamp(min=0, max=K - 1)
        kw = {} if rows is None else members_of(self.similarity, rows)
        x1, sq = self.similarity.log_query(obs, a, K, **kw)
        return x1, sq, None if trusted else a == action

    def _fast_max(self, keys: Tensor, x1: Tensor) -> Tensor:
        """``max_i x1 · keys_i`` over the C slots: log max g q + |x_w|^2/2."""
        P, B = x1.shape[:2]
        C = keys.shape[-1]
        chunk = C if P * B * C <= self.max_elements else max(1, self.max_elements // max(1, P * B))
        best = None
        for start in range(0, C, chunk):  # one pass unless the [P, B, C] product exceeds max_elements
            m = torch.bmm(x1, keys[..., start:start + chunk]).amax(dim=-1)
            best = m if best is None else torch.maximum(best, m)
        return best

    def _fast_finish(self, best: Tensor, sq: Tensor, ok: Tensor | None, rows: Tensor | None) -> Tensor:
        """Φ from the log-domain max: ``ρ exp(best − |x_w|^2/2)`` (normalised if asked)."""
        out = best.sub(sq, alpha=0.5).exp_()
        if ok is not None:
            out = torch.where(ok, out, 0.0)  # outside [0, K) (no entry has it): 0
        return self._normalized(scaled(out, self._rho_col, rows), rows)

    def _phi_fast(self, keys: Tensor, obs: Tensor, action: Tensor, rows: Tensor | None = None) -> Tensor:
        x1, sq, ok = self._fast_query(obs, action, rows)
        return self._fast_finish(self._fast_max(keys, x1), sq, ok, rows)

    # ------------------------------------------------ traced queries (batch shaping rounds)
    @torch.no_grad()
    def phi_traced(self, obs: Tensor, action: Tensor, rows: Tensor | None = None) -> tuple[Tensor, PhiTrace | None]:
        """``phi`` (``rows`` None) or ``phi_rows``, and the :class:`PhiTrace` that lets
        :meth:`phi_rows_update` bring the same queries up to date after the queue's next merge
        (None off the log-domain fast path, where the update is a plain query)."""
        fast = self._prepared_fast()
        if fast is None:
            return (self.phi(obs, action) if rows is None else self.phi_rows(rows, obs, action)), None
        x1, sq, ok = self._fast_query(obs, action, rows)
        best = self._fast_max(fast if rows is None else fast.index_select(0, rows), x1)
        key = self._fast_cache_key()
        return self._fast_finish(best, sq, ok, rows), PhiTrace(best, torch.full_like(best[:, 0], key[0],
                                                                                    dtype=torch.long), key[1:])

    @torch.no_grad()
    def phi_rows_update(self, rows: Tensor, obs: Tensor, action: Tensor,
                        trace: PhiTrace | None) -> tuple[Tensor, PhiTrace | None]:
        """``phi_rows(rows, obs, action)`` for queries whose :class:`PhiTrace` (of these rows, under
        an earlier queue) is ``trace``, equal to a fresh query up to float32 rounding.

        Where the queue changed by one merge since the trace (a batch's episode ends), Φ's max runs
        over the merge's new entries only (``[R, B, n]`` for the n written slots instead of
        ``[R, B, C]``) and is combined with the trace's max; a row where an entry the merge
        overwrote scores within rounding of the trace's max (it may have been the maximiser) is
        queried afresh.  Anything else (no trace, another change) is a fresh query."""
        q = self.queue
        fast = self._prepared_fast()
        if fast is None or trace is None:
            return self.phi_traced(obs, action, rows)
        key = self._fast_cache_key()
        if trace.key != key[1:] or trace.version.numel() != rows.numel():
            return self.phi_traced(obs, action, rows)
        behind = key[0] - int(trace.version[0])
        if behind not in (0, 1) or not bool((trace.version == trace.version[0]).all()):
            return self.phi_traced(obs, action, rows)  # rows of other versions, or several changes since
        best = trace.best
        x1, sq, ok = self._fast_query(obs, action, rows)
        if behind:
            merge, over = q.last_merge, self._overwritten
            if merge is None or merge[0] != key[0]:
                version, changed = q.last_change
                if not (merge is None and version == key[0] and changed is not None and changed.numel() == 0):
                    return self.phi_traced(obs, action, rows)
            elif over is None or over[0] != key[0]:
                return self.phi_traced(obs, action, rows)  # the keys were rebuilt, not updated
            else:
                best = self._merge_max(fast, rows, x1, best, merge, over[3])
        return self._fast_finish(best, sq, ok, rows), PhiTrace(best, torch.full_like(trace.version, key[0]), key[1:])

    def _merge_max(self, fast: Tensor, rows: Tensor, x1: Tensor, best: Tensor, merge: tuple,
                   old_cols: Tensor) -> Tensor:
        """The trace's max after ``merge``: the max with the merge's new entries of each row; a row
        where an overwritten entry (``old_cols``, its key columns before the merge) scores within
        rounding of the trace's max is recomputed over all C slots."""
        _, member, wslot, *_ = merge
        P = self.queue.population
        R, D = rows.numel(), fast.shape[1]
        row_of = torch.full((P,), -1, dtype=torch.long, device=rows.device)
        row_of[rows] = torch.arange(R, device=rows.device)
        r = row_of[member]
        keep = r >= 0
        if not bool(keep.any()):
            return best
        member, wslot, r, old_cols = member[keep], wslot[keep], r[keep], old_cols[keep]
        # columns [0, n) hold the new entries, [n, 2n) the entries they overwrote
        pos, n = place_in_member(member)
        keys = fast.new_zeros(R, D, 2 * n)
        keys[r, :, pos] = fast[member, :, wslot]
        keys[r, :, pos + n] = old_cols
        used = torch.zeros(R, 2 * n, dtype=torch.bool, device=rows.device)
        used[r, pos] = True
        used[r, pos + n] = True
        prod = torch.bmm(x1, keys).masked_fill_(~used[:, None, :], float("-inf"))
        new, old = prod[..., :n].amax(-1), prod[..., n:].amax(-1)
        # an overwritten entry that ties the max (up to the rounding of two GEMMs) may have been it
        tol = 1e-4 * best.abs().clamp(min=1.0)
        stale = ((old > float("-inf")) & (old >= best - tol)).any(1)
        best = torch.maximum(best, new)
        if bool(stale.any()):
            sr = torch.nonzero(stale).squeeze(1)
            best = best.index_copy(0, sr, self._fast_max(fast.index_select(0, rows.index_select(0, sr)),
                                                         x1.index_select(0, sr)))
        return best

    @torch.no_grad()
    def phi(self, obs: Tensor, action: Tensor) -> Tensor:
        """``Phi(obs [P,B,d], action [P,B]) -> [P,B]`` (float32)."""
        check_query("QueuePotential.phi", obs, action, self.queue.population, self.queue.obs_dim)
        fast = self._prepared_fast()
        if fast is not None:
            return self._phi_fast(fast, obs, action)
        keys, penalty = self._prepared()
        out = masked_max_potential(
            self.similarity, obs, keys, penalty, self._weight(), action, self.mode, self.max_elements
        )
        return self._normalized(scaled(out, self._rho_col))

    @torch.no_grad()
    def phi_rows(self, rows: Tensor, obs: Tensor, action: Tensor) -> Tensor:
        """Φ of the members ``rows [R]`` only: ``obs [R, B, d]``, ``action [R, B]`` -> ``[R, B]``.

        Equal to ``phi(...)[rows]`` for those members' queries, at the cost of R members
        instead of P (the Q(λ) loop's first Φ of the episodes that just started)."""
        check_query("QueuePotential.phi_rows", obs, action, None, self.queue.obs_dim)
        fast = self._prepared_fast()
        if fast is not None:
            return self._phi_fast(fast.index_select(0, rows), obs, action, rows)
        keys, penalty = self._prepared()
        keys = tuple(k.index_select(0, rows) for k in keys)
        penalty = penalty.index_select(0, rows) if penalty.shape[0] > 1 else penalty
        out = masked_max_potential(self.similarity, obs, keys, penalty, self._weight().index_select(0, rows),
                                   action, self.mode, self.max_elements, rows if getattr(self.similarity, "per_member", False) else None)
        return self._normalized(scaled(out, self._rho_col, rows), rows)

    __call__ = phi
    forward = phi
