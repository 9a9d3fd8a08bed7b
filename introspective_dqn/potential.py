"""State-action potentials built from stored states (paper §3.2 eq. 4; §2.3 eq. 2).

:class:`QueuePotential` is the introspective potential over the agent's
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

:class:`DemonstrationPotential` is the static RLfD potential of Brys et al.
(2015, their eq. 2; this paper's eq. 2):
``Phi(s, a) = rho * max_{(s^d, a^d = a)} g(s, s^d, Sigma)`` -- no q factor.

Both are evaluated only at the queried action, as one tensor computation over
``[P, B, C]``: entries with another action, invalid entries, and (for the demo
potential) nothing else are masked with ``-inf`` before the max; a query with no
matching entry (empty queue, or no entry with that action) gets ``Phi = 0``.
They share one kernel, :func:`masked_max_potential`.

Memory: the ``[P, B, C]`` intermediates are chunked over ``C`` when
``P * B * C`` exceeds ``max_elements`` (default 2**20, i.e. 4 MiB per float32
temporary -- measured 2-5x faster than 32 MiB chunks on CPU, because large
temporaries are fresh page-faulted allocations and fall out of cache); the
Python loop runs over those chunks of C only and keeps a running max
(``"nearest"``: running argmax, earlier chunk wins ties).  Chunked and unchunked
results agree up to float32 rounding of the GEMM (~1e-6 relative).

The queue only changes between episodes, so :class:`QueuePotential` caches the
pre-processed (whitened, transposed) keys and the per-action penalty table
(:func:`action_penalty_table`) keyed on ``queue.version``; a per-step query is
then ~15 small tensor ops (one GEMM, clamp, exp, threshold, one gather, one
addcmul, one amax, plus O(P*B) bookkeeping).

Log-domain fast path (``QueuePotential``, ``mode="max_product"``, a
:class:`~introspective_dqn.similarity.GaussianSimilarity`, every valid weight w = q − f >= 0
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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor, nn

from .queue import ExperienceQueue, rank_key
from .similarity import MEDIAN_POINTS, EmbeddingSimilarity, Similarity

__all__ = [
    "Potential",
    "phi_at",
    "QueuePotential",
    "DemonstrationPotential",
    "masked_max_potential",
    "action_penalty_table",
    "DEFAULT_MAX_ELEMENTS",
    "EmbeddingQueuePotential",
    "PhiTrace",
]

#: Default budget for the ``[P, B, C]`` intermediates (elements per chunk).
DEFAULT_MAX_ELEMENTS = 1 << 20

Mode = Literal["max_product", "nearest"]
_MODES = ("max_product", "nearest")


@dataclass
class PhiTrace:
    """What a fast-path Φ query leaves for :meth:`QueuePotential.phi_rows_update`: the log-domain
    max ``best [R, B]`` before ρ and ``exp``, the queue version each row holds for
    (``version [R]``) and the rest of the potential's cache key."""

    best: Tensor
    version: Tensor
    key: tuple

    def rows(self, rows: Tensor) -> PhiTrace:
        return PhiTrace(self.best.index_select(0, rows), self.version.index_select(0, rows), self.key)

    def put(self, rows: Tensor, part: PhiTrace) -> PhiTrace:
        """This trace with ``rows`` replaced by ``part`` (the other rows keep theirs)."""
        return PhiTrace(self.best.index_copy(0, rows, part.best), self.version.index_copy(0, rows, part.version),
                        part.key)


@runtime_checkable
class Potential(Protocol):
    """What the learners and the TorchRL transforms need of a potential (eq. 4 or eq. 2).

    * ``phi(obs [P, B, d], action [P, B]) -> [P, B]``: Φ of B state-action pairs per member;
    * ``phi_rows(rows [R], obs [R, B, d], action [R, B]) -> [R, B]``: the same for the members
      ``rows`` only (equal to ``phi(...)[rows]``; the Q(λ) loop's first Φ of new episodes);
    * ``rho``: the scale ρ, each member's (``[P]`` float32); set a float or a ``[P]`` tensor
      (schedules do).
    """

    rho: Tensor

    def phi(self, obs: Tensor, action: Tensor) -> Tensor: ...

    def phi_rows(self, rows: Tensor, obs: Tensor, action: Tensor) -> Tensor: ...


def phi_at(potential: Potential, obs: Tensor, action: Tensor) -> Tensor:
    """Φ(s, a) ``[P]`` of one state-action pair per member: ``obs [P, d]``, ``action [P]``."""
    return potential.phi(obs[:, None, :], action[:, None])[:, 0]


def action_penalty_table(key_action: Tensor, key_valid: Tensor | None, n_rows: int | None = None) -> Tensor:
    """``[P|1, K+1, C]`` float32: 0 where entry c is valid and has action k, ``-inf`` elsewhere.

    ``K`` = 1 + the largest stored action; row ``K`` is all ``-inf`` and serves
    every query action outside ``[0, K)`` (see :func:`masked_max_potential`).
    Built once per queue change (one host sync for ``K``).
    """
    valid = torch.ones_like(key_action, dtype=torch.bool) if key_valid is None else key_valid
    if n_rows is not None:  # a table of a given height (the caller checked the actions fit)
        K = n_rows
    else:
        K = int(torch.where(valid, key_action, -1).max()) + 1 if key_action.numel() else 0
    ks = torch.arange(K + 1, device=key_action.device)[None, :, None]
    match = (key_action[:, None, :] == ks) & valid[:, None, :] & (ks < K)
    return torch.zeros(match.shape, dtype=torch.float32, device=key_action.device).masked_fill_(
        ~match, float("-inf")
    )


def masked_max_potential(
    similarity: Similarity,
    x: Tensor,
    keys: tuple[Tensor, ...],
    penalty: Tensor,
    key_weight: Tensor | None,
    query_action: Tensor,
    mode: Mode = "max_product",
    max_elements: int = DEFAULT_MAX_ELEMENTS,
    member: Tensor | None = None,
) -> Tensor:
    """Shared kernel of eqs. 2 and 4, without the ``rho`` factor.

    Args:
        similarity: the ``g`` of eq. 1.
        x: ``[P, B, d]`` query states.
        keys: ``similarity.prepare_keys(stored_states)`` (last dim indexes the C keys).
        penalty: :func:`action_penalty_table` of the stored actions, ``[P|1, K+1, C]``.
        key_weight: ``[P|1, C]`` factor of each entry (``q`` for eq. 4) or None (eq. 2).
        query_action: ``[P, B]`` integer.
        mode: ``"max_product"``: ``max_i g_i w_i``; ``"nearest"``: ``g_j w_j`` with
            ``j = argmax_i g_i`` (the two coincide when ``key_weight`` is None).
        max_elements: chunk ``C`` so that each ``[P, B, chunk]`` temporary holds at most this many.
        member: ``[P]`` long, the members ``x``'s rows belong to (a per-member similarity's
            parameters; None: rows 0 .. P-1 are the members, or the similarity has one set).

    Returns:
        ``[P, B]``; 0 where no entry matches the queried action.

    Masking is additive: the query's penalty row (0 / ``-inf`` per entry) is
    gathered and ``g * w`` added to it (one fused ``addcmul``), then ``amax``.
    This avoids ``torch.where`` / ``masked_fill`` with a data-dependent mask on
    ``[P, B, C]``, which is ~10x slower than arithmetic on CPU.
    """
    P, B = query_action.shape
    C = penalty.shape[-1]
    K = penalty.shape[-2] - 1
    neg_inf = float("-inf")
    if C == 0 or B == 0:
        return torch.zeros(P, B, dtype=torch.float32, device=query_action.device)
    # rows of the penalty table: actions outside [0, K) -> row K (all -inf); -1 indexes row K too
    a_idx = query_action.clamp(min=-1, max=K)
    if penalty.shape[0] == 1:
        pen_rows = penalty[0][a_idx]  # [P, B, C]
        sel: tuple[Tensor, ...] | None = None
    else:
        rows = torch.arange(P, device=query_action.device)[:, None]
        sel = (rows, a_idx)
        pen_rows = None
    chunk = C if P * B * C <= max_elements else max(1, max_elements // max(1, P * B))
    nearest = mode == "nearest" and key_weight is not None
    kw = {} if member is None else {"member": member}
    best: Tensor | None = None
    best_g: Tensor | None = None
    for start in range(0, C, chunk):  # one iteration unless C is large (see module doc)
        stop = min(C, start + chunk)
        whole = chunk >= C
        ks = keys if whole else tuple(k[..., start:stop] for k in keys)
        g = similarity.from_keys(x, ks, **kw)  # [P, B, c]
        if pen_rows is not None:
            pen = pen_rows if whole else pen_rows[..., start:stop].clone()
        else:
            assert sel is not None
            pen = penalty[sel] if whole else penalty[..., start:stop][sel]  # fresh [P, B, c]
        if not nearest:
            if key_weight is None:
                vals = pen.add_(g)
            else:
                vals = torch.addcmul(pen, g, key_weight[:, None, start:stop])
            m = vals.amax(dim=-1)
            best = m if best is None else torch.maximum(best, m)
        else:
            assert key_weight is not None
            m_g, idx = pen.add_(g).max(dim=-1)
            w = key_weight[:, start:stop].expand(P, stop - start).gather(1, idx)
            val = m_g * w
            if best is None or best_g is None:
                best, best_g = val, m_g
            else:  # strict: ties keep the earlier chunk, like a global argmax
                better = m_g > best_g
                best = torch.where(better, val, best)
                best_g = torch.where(better, m_g, best_g)
    assert best is not None
    if nearest:
        assert best_g is not None
        return torch.where(best_g == neg_inf, 0.0, best)
    return torch.where(best == neg_inf, 0.0, best)


def _transposed(rows: Tensor) -> Tensor:
    """``rows [P, C, D]`` as a contiguous ``[P, D, C]``.  On CPU through numpy, whose strided copy
    took 18 ms against torch's ``.contiguous()`` 38 ms for ``[8, 10^4, 87]`` floats (one thread,
    2026-12-17): the embedding keys' rebuild at every refresh.  Elsewhere torch's."""
    if rows.device.type != "cpu" or rows.requires_grad:
        return rows.transpose(1, 2).contiguous()
    return torch.from_numpy(np.ascontiguousarray(rows.numpy().transpose(0, 2, 1)))


def _place_in_member(member: Tensor) -> tuple[Tensor, int]:
    """Each of a merge's S writes' place within its member (``[S]``), and the most writes of one
    member: a merge's writes come grouped by member, so a write's place is its index minus the
    index where its member's group starts."""
    S = member.numel()
    idx = torch.arange(S, device=member.device)
    starts = torch.ones(S, dtype=torch.bool, device=member.device)
    starts[1:] = member[1:] != member[:-1]
    pos = idx - torch.where(starts, idx, 0).cummax(0).values
    return pos, int(pos.max()) + 1


def _check_query(name: str, obs: Tensor, action: Tensor, P: int | None, d: int) -> None:
    if (
        not isinstance(obs, Tensor)
        or obs.dim() != 3
        or obs.shape[-1] != d
        or (P is not None and obs.shape[0] != P)
    ):
        want = f"[P={P}, B, d={d}]" if P is not None else f"[P, B, d={d}]"
        raise ValueError(
            f"{name}: obs must have shape {want}, got {getattr(obs, 'shape', type(obs).__name__)}"
        )
    if not isinstance(action, Tensor) or tuple(action.shape) != tuple(obs.shape[:2]):
        raise ValueError(
            f"{name}: action must have shape {tuple(obs.shape[:2])}, got {getattr(action, 'shape', type(action).__name__)}"
        )
    if action.dtype == torch.bool or action.is_floating_point() or action.is_complex():
        raise ValueError(f"{name}: action must be an integer tensor, got {action.dtype}")


def _scaled(phi: Tensor, rho_col: Tensor, rows: Tensor | None = None) -> Tensor:
    """``phi [P|R, B]`` times each member's ρ (``rho_col``: ``[P, 1]`` float32, or ``[1, 1]``
    shared by every member); ``rows``: the members of ``phi``'s rows."""
    if rows is not None and rho_col.shape[0] > 1:
        rho_col = rho_col.index_select(0, rows.to(rho_col.device))
    return phi * rho_col.to(phi.device)

def _members_of(similarity: Similarity, rows: Tensor) -> dict:
    """``{"member": rows}`` for a similarity with per-member parameters, else ``{}``."""
    return {"member": rows} if getattr(similarity, "per_member", False) else {}


def _check_similarity_population(name: str, similarity: Similarity, P: int | None) -> None:
    n = getattr(similarity, "population", None) if getattr(similarity, "per_member", False) else None
    if n is not None and P is not None and n != P:
        raise ValueError(f"{name}: the similarity has parameters for {n} members, the population is {P}")


def _check_rho(name: str, rho: float | Tensor, P: int | None) -> Tensor:
    """ρ as a float32 ``[P]`` tensor (a float: every member's; ``[1]`` where P is not fixed)."""
    if isinstance(rho, Tensor):
        if rho.dim() != 1 or (P is not None and rho.shape[0] != P) or not rho.is_floating_point():
            raise ValueError(
                f"{name}: rho must be a float or a float [P={P}] tensor, got {rho.dtype} {tuple(rho.shape)}"
            )
        return rho.to(torch.float32)
    if isinstance(rho, bool) or not isinstance(rho, int | float):
        raise ValueError(f"{name}: rho must be a float or a [P] tensor, got {type(rho).__name__}")
    return torch.full((1 if P is None else P,), float(rho), dtype=torch.float32)


def _check_floor(name: str, q_floor, P: int) -> Tensor | None:
    """A constant floor as a float32 tensor (``[]`` or ``[P]``), None for ``"none"`` / ``"queue_min"``."""
    if isinstance(q_floor, str):
        if q_floor not in ("none", "queue_min"):
            raise ValueError(f"{name}: q_floor must be 'none', 'queue_min', a number or a [P] tensor, got {q_floor!r}")
        return None
    if isinstance(q_floor, bool) or not isinstance(q_floor, int | float | Tensor):
        raise ValueError(f"{name}: q_floor must be 'none', 'queue_min', a number or a [P] tensor, "
                         f"got {type(q_floor).__name__}")
    f = torch.as_tensor(q_floor).detach()
    if f.dim() > 1 or (f.dim() == 1 and f.shape[0] != P) or f.dtype == torch.bool or f.is_complex():
        raise ValueError(f"{name}: q_floor must be a number or a [P={P}] tensor, got {f.dtype} {tuple(f.shape)}")
    if not bool(torch.isfinite(f).all()):
        raise ValueError(f"{name}: q_floor must be finite, got {f.tolist()}")
    return f.to(torch.float32)


class QueuePotential:
    """Eq. (4): ``Phi(s, a) = rho * max_{(s_i, a)} g(s, s_i) q_i`` over an :class:`ExperienceQueue`.

    Args:
        queue: the population's experience queue (read, never modified).
        similarity: ``g`` (e.g. :class:`~introspective_dqn.similarity.GaussianSimilarity`).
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
        if mode not in _MODES:
            raise ValueError(f"QueuePotential: mode must be one of {_MODES}, got {mode!r}")
        if max_elements < 1:
            raise ValueError(f"QueuePotential: max_elements must be >= 1, got {max_elements}")
        _check_similarity_population("QueuePotential", similarity, queue.population)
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
        self._floor_const = _check_floor("QueuePotential", q_floor, queue.population)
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
        self._rho = _check_rho("QueuePotential", value, self.queue.population)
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
        fresh_keys = self.similarity.prepare_keys(q.obs.index_select(0, rows), **_members_of(self.similarity, rows))
        for cached, fresh in zip(self._keys, fresh_keys, strict=True):
            cached.index_copy_(0, rows, fresh)
        self._penalty.index_copy_(0, rows, action_penalty_table(action, valid, n_rows=K))
        return True

    # ------------------------------------------------------- log-domain fast path
    def _key_rows(self, obs: Tensor, log_w: Tensor, action: Tensor, K: int, at: tuple | None) -> Tensor:
        """Fast-path key rows ``[..., D]`` of entries: the whole ``[P, C, d]`` queue (``at``
        None), or the ``[S, d]`` entries stored at ``at = (member [S], slot [S])``."""
        kw = {} if at is None else _members_of(self.similarity, at[0])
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
        self._fast, self._fast_K = _transposed(rows), K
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
        kw = {} if rows is None else _members_of(self.similarity, rows)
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
        return self._normalized(_scaled(out, self._rho_col, rows), rows)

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
        pos, n = _place_in_member(member)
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
        _check_query("QueuePotential.phi", obs, action, self.queue.population, self.queue.obs_dim)
        fast = self._prepared_fast()
        if fast is not None:
            return self._phi_fast(fast, obs, action)
        keys, penalty = self._prepared()
        out = masked_max_potential(
            self.similarity, obs, keys, penalty, self._weight(), action, self.mode, self.max_elements
        )
        return self._normalized(_scaled(out, self._rho_col))

    @torch.no_grad()
    def phi_rows(self, rows: Tensor, obs: Tensor, action: Tensor) -> Tensor:
        """Φ of the members ``rows [R]`` only: ``obs [R, B, d]``, ``action [R, B]`` -> ``[R, B]``.

        Equal to ``phi(...)[rows]`` for those members' queries, at the cost of R members
        instead of P (the Q(λ) loop's first Φ of the episodes that just started)."""
        _check_query("QueuePotential.phi_rows", obs, action, None, self.queue.obs_dim)
        fast = self._prepared_fast()
        if fast is not None:
            return self._phi_fast(fast.index_select(0, rows), obs, action, rows)
        keys, penalty = self._prepared()
        keys = tuple(k.index_select(0, rows) for k in keys)
        penalty = penalty.index_select(0, rows) if penalty.shape[0] > 1 else penalty
        out = masked_max_potential(self.similarity, obs, keys, penalty, self._weight().index_select(0, rows),
                                   action, self.mode, self.max_elements, rows if getattr(self.similarity, "per_member", False) else None)
        return self._normalized(_scaled(out, self._rho_col, rows), rows)

    __call__ = phi
    forward = phi


class DemonstrationPotential(nn.Module):
    """RLfD's static potential (Brys et al. 2015, eq. 2): ``rho * max_{(s^d, a)} g(s, s^d)``.

    Args:
        obs: demonstration states ``[N, d]`` (shared by every member, broadcast,
            never copied) or ``[P, N, d]`` (one demo set per member).
        action: ``[N]`` or ``[P, N]`` integer demonstrated actions.
        similarity: ``g``.
        rho: scaling (float or ``[P]`` tensor; Brys et al. use none, i.e. 1).
        max_elements: chunking budget, see the module docstring.

    ``phi(obs [P,B,d], action [P,B]) -> [P,B]``, 0 where no demo has that action.
    """

    def __init__(
        self,
        obs: Tensor,
        action: Tensor,
        similarity: Similarity,
        rho: float | Tensor = 1.0,
        max_elements: int = DEFAULT_MAX_ELEMENTS,
    ) -> None:
        super().__init__()
        obs = torch.as_tensor(obs)
        action = torch.as_tensor(action)
        if obs.dim() not in (2, 3) or obs.shape[-2] == 0:
            raise ValueError(
                f"DemonstrationPotential: obs must be [N, d] or [P, N, d] with N >= 1, got {tuple(obs.shape)}"
            )
        if tuple(action.shape) != tuple(obs.shape[:-1]):
            raise ValueError(
                f"DemonstrationPotential: action must have shape {tuple(obs.shape[:-1])}, got {tuple(action.shape)}"
            )
        if action.dtype == torch.bool or action.is_floating_point():
            raise ValueError(f"DemonstrationPotential: action must be integer, got {action.dtype}")
        if not bool(torch.isfinite(obs).all()):
            raise ValueError("DemonstrationPotential: obs must be finite")
        if obs.dim() == 2:
            obs, action = obs[None], action[None]
        self.population: int | None = None if obs.shape[0] == 1 else int(obs.shape[0])
        _check_similarity_population("DemonstrationPotential", similarity, self.population)
        self.obs_dim = int(obs.shape[-1])
        self.similarity = similarity
        self.max_elements = int(max_elements)
        self.register_buffer("obs", obs.to(torch.float32).contiguous())
        self.register_buffer("action", action.to(torch.long).contiguous())
        self.rho = rho
        self._cache_key: tuple | None = None
        self._keys: tuple[Tensor, ...] = ()
        self._penalty: Tensor | None = None

    @classmethod
    def from_demos(
        cls, demos, similarity: Similarity, rho: float | Tensor = 1.0, **kw
    ) -> DemonstrationPotential:
        """Build from a :class:`~introspective_dqn.demos.Demonstrations`."""
        return cls(demos.obs, demos.action, similarity, rho=rho, **kw)

    @property
    def rho(self) -> Tensor:
        """Each member's ρ, ``[P]`` float32 (``[1]`` for demonstrations shared by any population)."""
        return self._rho

    @rho.setter
    def rho(self, value: float | Tensor) -> None:
        self._rho = _check_rho("DemonstrationPotential", value, self.population)
        self._rho_col = self._rho[:, None]

    def _prepared(self) -> tuple[tuple[Tensor, ...], Tensor]:
        key = (self.obs.data_ptr(), self.obs.device, id(self.similarity))
        if key != self._cache_key or self._penalty is None:
            with torch.no_grad():
                self._keys = self.similarity.prepare_keys(self.obs)
                self._penalty = action_penalty_table(self.action, None)
            self._cache_key = key
        return self._keys, self._penalty

    @torch.no_grad()
    def phi(self, obs: Tensor, action: Tensor) -> Tensor:
        """``Phi(obs [P,B,d], action [P,B]) -> [P,B]`` (float32)."""
        _check_query("DemonstrationPotential.phi", obs, action, self.population, self.obs_dim)
        keys, penalty = self._prepared()
        out = masked_max_potential(
            self.similarity, obs, keys, penalty, None, action, "max_product", self.max_elements
        )
        return _scaled(out, self._rho_col)

    @torch.no_grad()
    def phi_rows(self, rows: Tensor, obs: Tensor, action: Tensor) -> Tensor:
        """Φ of the members ``rows [R]`` only: ``obs [R, B, d]``, ``action [R, B]`` -> ``[R, B]``
        (equal to ``phi(...)[rows]``)."""
        _check_query("DemonstrationPotential.phi_rows", obs, action, None, self.obs_dim)
        keys, penalty = self._prepared()
        if keys[0].shape[0] > 1:  # keys per member (own demo sets, or a per-member similarity): those members'
            keys = tuple(k.index_select(0, rows) for k in keys)
        penalty = penalty.index_select(0, rows) if penalty.shape[0] > 1 else penalty
        out = masked_max_potential(
            self.similarity, obs, keys, penalty, None, action, "max_product", self.max_elements,
            rows if getattr(self.similarity, "per_member", False) else None,
        )
        return _scaled(out, self._rho_col, rows)

    def forward(self, obs: Tensor, action: Tensor) -> Tensor:
        return self.phi(obs, action)


class EmbeddingQueuePotential(QueuePotential):
    """Eq. 4 with an :class:`~introspective_dqn.similarity.EmbeddingSimilarity` and cached entry embeddings.

    The queue keeps raw observations.  The embeddings ``h(s_i)`` of its entries
    are cached and recomputed in full only when the similarity is refreshed
    (``similarity.version`` changes, e.g. at a target-network sync); when the
    queue changes between refreshes, only the *new* entries are embedded, with the
    same snapshot: after one merge, the slots it wrote (``queue.last_merge``), in one
    padded ``[P, n, d]`` call; after several, the entries whose insertion stamps the
    cache does not hold.  The log-domain keys are likewise rewritten at the written
    slots only.  ``n_full_embeds`` and ``n_new_embeds`` count the work for monitoring.
    """

    def __init__(self, queue: ExperienceQueue, similarity: EmbeddingSimilarity, **kw) -> None:
        if not isinstance(similarity, EmbeddingSimilarity):
            raise TypeError("EmbeddingQueuePotential needs an EmbeddingSimilarity")
        super().__init__(queue, similarity, **kw)
        self._h: Tensor | None = None
        self._h_stamp: Tensor | None = None
        self._h_valid: Tensor | None = None
        self._h_version = -1
        self._h_key: tuple | None = None
        self.n_full_embeds = 0
        self.n_new_embeds = 0

    def embeddings(self) -> Tensor:
        """The cached ``[P, C, H]`` entry embeddings (after bringing the cache up to date)."""
        q, sim = self.queue, self.similarity
        key = (q.version, sim.version, q.obs.device)
        if key == self._h_key and self._h is not None:
            return self._h
        with torch.no_grad():
            merge, old = q.last_merge, self._h_key
            if (self._h is not None and old is not None and old[1:] == key[1:] and old[0] == key[0] - 1
                    and merge is not None and merge[0] == key[0]):
                self._embed_written(merge)  # one merge since the cache: embed its new entries only
            else:
                h = self._embed_entries()
                if sim.fixed_bandwidth is None:  # the median over the best-ranked entries, not over slot order,
                    # which depends on how the queue's merges were padded (on the other members)
                    # (only the rows it reads are gathered: not the whole [P, C, H] cache)
                    order = rank_key(q.q, q.stamp, q.valid).argsort(dim=1, descending=True)[:, :MEDIAN_POINTS]
                    sim.update_bandwidth(h.gather(1, order[..., None].expand(*order.shape, h.shape[-1])),
                                         q.valid.gather(1, order))
                self._h, self._h_stamp, self._h_valid = h, q.stamp.clone(), q.valid.clone()
                self._h_version = sim.version
        self._h_key = key
        return self._h

    def _embed_written(self, merge: tuple) -> None:
        """``h[member, slot] = h(obs)`` for the S entries a merge wrote, embedded by their own
        members' snapshots in one padded ``[P, n, d]`` call (n: the most writes of one member)."""
        _, member, slot, obs, _, _ = merge
        S = member.numel()
        if S == 0:
            return
        assert self._h is not None and self._h_stamp is not None and self._h_valid is not None
        P = self.queue.population
        pos, n = _place_in_member(member)
        padded = obs.new_zeros(P, n, obs.shape[-1])
        padded[member, pos] = obs
        self._h[member, slot] = self.similarity.embed(padded)[member, pos]
        self._h_stamp[member, slot] = self.queue.stamp[member, slot]
        self._h_valid[member, slot] = True
        self.n_new_embeds += S

    @torch.no_grad()
    def _embed_entries(self) -> Tensor:
        q, sim = self.queue, self.similarity
        if self._h is None or self._h_version != sim.version:
            self.n_full_embeds += 1
            return sim.embed(q.obs)
        assert self._h_stamp is not None and self._h_valid is not None
        P, C = q.stamp.shape
        old = torch.where(self._h_valid, self._h_stamp, -1)
        sorted_old, order = old.sort(dim=1)
        pos = torch.searchsorted(sorted_old, q.stamp.contiguous()).clamp_(max=C - 1)
        hit = (sorted_old.gather(1, pos) == q.stamp) & q.valid
        H = self._h.shape[-1]
        h = self._h.gather(1, order.gather(1, pos)[..., None].expand(P, C, H))
        miss = q.valid & ~hit
        n = int(miss.sum(1).max())
        if n:
            idx = torch.argsort((~miss).to(torch.int8), dim=1, stable=True)[:, :n]  # misses first
            hm = sim.embed(q.obs.gather(1, idx[..., None].expand(P, n, q.obs_dim)))
            keep = miss.gather(1, idx)[..., None]
            rows = torch.where(keep, hm, h.gather(1, idx[..., None].expand(P, n, H)))
            h.scatter_(1, idx[..., None].expand(P, n, H), rows)
            self.n_new_embeds += int(miss.sum())
        return h

    def _prepared(self) -> tuple[tuple[Tensor, ...], Tensor]:
        q, sim = self.queue, self.similarity
        key = (q.version, sim.version, q.obs.device)
        if key != self._cache_key or self._penalty is None:
            with torch.no_grad():
                self._keys = sim.prepare_embedded(self.embeddings())
                self._penalty = action_penalty_table(q.action, q.valid)
            self._cache_key = key
        return self._keys, self._penalty

    # the log-domain fast path of the base class, over the cached entry embeddings (the
    # similarity's embedded-key rows), whatever the similarity declares for raw states
    def _fast_applies(self) -> bool:
        return self.log_domain and self.mode == "max_product"

    def _fast_cache_key(self) -> tuple:
        q = self.queue
        return (q.version, self.similarity.version, q.obs.device)

    def _key_rows(self, obs: Tensor, log_w: Tensor, action: Tensor, K: int, at: tuple | None) -> Tensor:
        h = self.embeddings()
        if at is None:
            return self.similarity.log_key_rows_embedded(h, log_w, action, K)
        return self.similarity.log_key_rows_embedded(h[at], log_w, action, K, member=at[0])
