"""The max-kernel that eqs. 2 and 4 share (paper §2.3, §3.2), and what every potential checks.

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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

from introspective_dqn.core.similarity import Similarity

#: Default budget for the ``[P, B, C]`` intermediates (elements per chunk).
DEFAULT_MAX_ELEMENTS = 1 << 20

Mode = Literal["max_product", "nearest"]
MODES = ("max_product", "nearest")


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


def transposed(rows: Tensor) -> Tensor:
    """``rows [P, C, D]`` as a contiguous ``[P, D, C]``.  On CPU through numpy, whose strided copy
    took 18 ms against torch's ``.contiguous()`` 38 ms for ``[8, 10^4, 87]`` floats (one thread,
    2026-12-17): the embedding keys' rebuild at every refresh.  Elsewhere torch's."""
    if rows.device.type != "cpu" or rows.requires_grad:
        return rows.transpose(1, 2).contiguous()
    return torch.from_numpy(np.ascontiguousarray(rows.numpy().transpose(0, 2, 1)))


def place_in_member(member: Tensor) -> tuple[Tensor, int]:
    """Each of a merge's S writes' place within its member (``[S]``), and the most writes of one
    member: a merge's writes come grouped by member, so a write's place is its index minus the
    index where its member's group starts."""
    S = member.numel()
    idx = torch.arange(S, device=member.device)
    starts = torch.ones(S, dtype=torch.bool, device=member.device)
    starts[1:] = member[1:] != member[:-1]
    pos = idx - torch.where(starts, idx, 0).cummax(0).values
    return pos, int(pos.max()) + 1


def check_query(name: str, obs: Tensor, action: Tensor, P: int | None, d: int) -> None:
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


def scaled(phi: Tensor, rho_col: Tensor, rows: Tensor | None = None) -> Tensor:
    """``phi [P|R, B]`` times each member's ρ (``rho_col``: ``[P, 1]`` float32, or ``[1, 1]``
    shared by every member); ``rows``: the members of ``phi``'s rows."""
    if rows is not None and rho_col.shape[0] > 1:
        rho_col = rho_col.index_select(0, rows.to(rho_col.device))
    return phi * rho_col.to(phi.device)

def members_of(similarity: Similarity, rows: Tensor) -> dict:
    """``{"member": rows}`` for a similarity with per-member parameters, else ``{}``."""
    return {"member": rows} if getattr(similarity, "per_member", False) else {}


def check_similarity_population(name: str, similarity: Similarity, P: int | None) -> None:
    n = getattr(similarity, "population", None) if getattr(similarity, "per_member", False) else None
    if n is not None and P is not None and n != P:
        raise ValueError(f"{name}: the similarity has parameters for {n} members, the population is {P}")


def check_rho(name: str, rho: float | Tensor, P: int | None) -> Tensor:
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


def check_floor(name: str, q_floor, P: int) -> Tensor | None:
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
