"""Population-batched experience priority queue (paper §3.1, Algorithm 2 FILTER).

Each of the P population members owns one fixed-capacity priority queue of
``(s, a, q)`` triples whose sort key is the Monte Carlo estimate ``q`` of
eq. (3).  Algorithm 2 offers the triples of a finished episode one by one:

* while the queue holds fewer than ``qs`` (= ``capacity``) entries the triple is
  inserted (Alg. 2 lines 2-3);
* once it is full, the triple replaces the current minimum only when its q is
  *strictly greater* than that minimum (Alg. 2 lines 5-8).

Sequential FILTER therefore keeps, at any time, the top-``C`` of everything
ever offered under the total order "higher q first, and among equal q the
earlier-offered item first" (an item equal to the minimum is rejected, so an
already-kept entry beats a later equal one; when a minimum has to go and several
entries share it, the most recently offered of them is the one that goes).
:meth:`ExperienceQueue.insert` computes exactly that top-``C`` set in one
vectorised merge: the existing entries and the N new items are concatenated,
ordered by insertion stamp, and then stably sorted by q (descending); the first
``C`` rows are kept.  There is no Python loop over items, entries or members.

Every entry carries an insertion stamp (a per-member counter of offered items,
stored in the state dict so a re-loaded queue keeps the same tie-break order)
and a ``source`` tag (0 = the agent's own experience, 1 = a demonstration,
paper §3.3).  The storage order of entries is an implementation detail (it is
currently "best first"); callers must not rely on it.

``version`` is a Python counter bumped by every mutation (insert, clear, load);
potentials use it to cache pre-processed (e.g. whitened) queue entries.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

__all__ = ["ExperienceQueue", "SOURCE_AGENT", "SOURCE_DEMO"]

#: ``source`` tag of the agent's own experience.
SOURCE_AGENT = 0
#: ``source`` tag of an external demonstration (paper §3.3).
SOURCE_DEMO = 1


class ExperienceQueue(nn.Module):
    """P independent fixed-capacity priority queues of ``(s, a, q)`` triples.

    Args:
        capacity: queue size ``qs`` of the paper (``C``), the same for every member.
        obs_dim: dimension ``d`` of a stored state.
        population: number of independent members ``P``.
        device: where the buffers live (``.to(device)`` also works later).

    Buffers (all in ``state_dict``):
        ``obs [P,C,d]`` float32, ``action [P,C]`` long, ``q [P,C]`` float32,
        ``valid [P,C]`` bool, ``source [P,C]`` int8, ``stamp [P,C]`` long
        (insertion order), ``size [P]`` long, ``next_stamp [P]`` long (the
        insertion-stamp counter: every offered slot, masked or not, advances it).
    """

    obs: Tensor
    action: Tensor
    q: Tensor
    valid: Tensor
    source: Tensor
    stamp: Tensor
    size: Tensor
    next_stamp: Tensor

    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        population: int = 1,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        for name, value in (
            ("capacity", capacity),
            ("obs_dim", obs_dim),
            ("population", population),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"ExperienceQueue: {name} must be a positive int, got {value!r}")
        self.capacity = capacity
        self.obs_dim = obs_dim
        self.population = population
        self.version = 0
        #: (version, members changed by that version: an index tensor, or None for "any")
        self.last_change: tuple[int, Tensor | None] = (0, None)
        #: ``(version, rows, keep, obs, action, q, mask)`` of the last merge: ``keep [R, C]`` indexes
        #: ``cat([old entries of rows, offered items])``, so that caches of per-entry values can
        #: be permuted instead of recomputed (None after anything else changed the queue)
        self.last_merge: tuple | None = None
        P, C, d = population, capacity, obs_dim
        kw: dict[str, Any] = {"device": device}
        self.register_buffer("obs", torch.zeros(P, C, d, dtype=torch.float32, **kw))
        self.register_buffer("action", torch.zeros(P, C, dtype=torch.long, **kw))
        self.register_buffer("q", torch.zeros(P, C, dtype=torch.float32, **kw))
        self.register_buffer("valid", torch.zeros(P, C, dtype=torch.bool, **kw))
        self.register_buffer("source", torch.zeros(P, C, dtype=torch.int8, **kw))
        self.register_buffer("stamp", torch.zeros(P, C, dtype=torch.long, **kw))
        self.register_buffer("size", torch.zeros(P, dtype=torch.long, **kw))
        self.register_buffer("next_stamp", torch.zeros(P, dtype=torch.long, **kw))

    # ------------------------------------------------------------------ helpers
    @property
    def device(self) -> torch.device:
        return self.q.device

    def extra_repr(self) -> str:
        return f"capacity={self.capacity}, obs_dim={self.obs_dim}, population={self.population}"

    def _check_inputs(
        self, obs: Tensor, action: Tensor, q: Tensor, mask: Tensor | None
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        P, d = self.population, self.obs_dim
        if not isinstance(obs, Tensor) or obs.dim() != 3 or obs.shape[0] != P or obs.shape[2] != d:
            shape = tuple(obs.shape) if isinstance(obs, Tensor) else type(obs).__name__
            raise ValueError(
                f"ExperienceQueue.insert: obs must have shape [P={P}, N, d={d}], got {shape}"
            )
        N = obs.shape[1]
        if not isinstance(action, Tensor) or tuple(action.shape) != (P, N):
            shape = tuple(action.shape) if isinstance(action, Tensor) else type(action).__name__
            raise ValueError(
                f"ExperienceQueue.insert: action must have shape [P={P}, N={N}], got {shape}"
            )
        if action.dtype == torch.bool or action.is_floating_point() or action.is_complex():
            raise ValueError(
                f"ExperienceQueue.insert: action must be an integer tensor, got {action.dtype}"
            )
        if not isinstance(q, Tensor) or tuple(q.shape) != (P, N):
            shape = tuple(q.shape) if isinstance(q, Tensor) else type(q).__name__
            raise ValueError(
                f"ExperienceQueue.insert: q must have shape [P={P}, N={N}], got {shape}"
            )
        if q.dtype == torch.bool or q.is_complex():
            raise ValueError(f"ExperienceQueue.insert: q must be a real tensor, got {q.dtype}")
        if mask is None:
            mask = torch.ones(P, N, dtype=torch.bool, device=self.device)
        else:
            if (
                not isinstance(mask, Tensor)
                or tuple(mask.shape) != (P, N)
                or mask.dtype != torch.bool
            ):
                desc = (
                    f"{tuple(mask.shape)} {mask.dtype}"
                    if isinstance(mask, Tensor)
                    else type(mask).__name__
                )
                raise ValueError(
                    f"ExperienceQueue.insert: mask must be a bool tensor [P={P}, N={N}], got {desc}"
                )
            mask = mask.to(self.device)
        obs = obs.to(device=self.device, dtype=torch.float32)
        action = action.to(device=self.device, dtype=torch.long)
        q = q.to(device=self.device, dtype=torch.float32)
        return obs, action, q, mask

    # ------------------------------------------------------------------ FILTER
    @torch.no_grad()
    def insert(
        self,
        obs: Tensor,
        action: Tensor,
        q: Tensor,
        mask: Tensor | None = None,
        source: int | Tensor = SOURCE_AGENT,
    ) -> None:
        """Offer N items per member, in order, with Algorithm 2 FILTER semantics.

        Args:
            obs: ``[P, N, d]`` states.
            action: ``[P, N]`` integer actions.
            q: ``[P, N]`` Monte Carlo q estimates (eq. 3), the sort key; must be
                finite where ``mask`` is True (NaN/inf raise ``ValueError``).
            mask: optional ``[P, N]`` bool; False items are ignored (padding, or
                members that have nothing to offer).
            source: 0 (agent) / 1 (demonstration) tag, an int or an int ``[P, N]`` tensor.

        The result equals offering the unmasked items of member p one at a time
        in index order to Alg. 2 (ties: already-kept / earlier-offered entries
        win over later equal ones).
        """
        obs, action, q, mask = self._check_inputs(obs, action, q, mask)
        P, N = action.shape
        if N == 0:
            return
        bad = mask & ~torch.isfinite(q)
        if bool(bad.any()):
            kind = "NaN" if bool((mask & torch.isnan(q)).any()) else "infinite"
            raise ValueError(
                f"ExperienceQueue.insert: q contains {kind} values at unmasked positions"
            )
        if isinstance(source, Tensor):
            if tuple(source.shape) not in ((P, N), ()):
                raise ValueError(
                    f"ExperienceQueue.insert: source must be an int or a [P={P}, N={N}] tensor, got {tuple(source.shape)}"
                )
            src = source.to(device=self.device, dtype=torch.int8).expand(P, N)
        else:
            if source not in (SOURCE_AGENT, SOURCE_DEMO):
                raise ValueError(
                    f"ExperienceQueue.insert: source must be 0 (agent) or 1 (demo), got {source!r}"
                )
            src = torch.full((P, N), int(source), dtype=torch.int8, device=self.device)

        # Only members with something to offer change; at an episode end that is usually a
        # few of the P members, so merge just their rows (one host sync to find them).
        active = mask.any(dim=1)
        n_active = int(active.sum())
        if n_active == P:
            rows = None
        else:
            rows = torch.nonzero(active).squeeze(1)
            obs, action, q, mask, src = (t.index_select(0, rows) for t in (obs, action, q, mask, src))
        self._insert_rows(rows, obs, action, q, mask, src, N)

    @torch.no_grad()
    def insert_rows(self, rows: Tensor, obs: Tensor, action: Tensor, q: Tensor, mask: Tensor) -> None:
        """:meth:`insert` for the members ``rows [R]`` only (distinct, long), agent-sourced:
        ``obs [R, N, d]``, ``action [R, N]``, ``q [R, N]``, ``mask [R, N]``.

        The same FILTER, without the ``[P, N]`` padding of the members that offer nothing
        (the episode-end path of :class:`~introspective_dqn.shaping.IntrospectionRecorder`).
        Every member's stamp advances by N, exactly as the padded :meth:`insert` call would.
        """
        R, N = q.shape
        if R == 0 or N == 0:
            return
        bad = mask & ~torch.isfinite(q)
        if bool(bad.any()):
            kind = "NaN" if bool((mask & torch.isnan(q)).any()) else "infinite"
            raise ValueError(f"ExperienceQueue.insert: q contains {kind} values at unmasked positions")
        src = torch.full((R, N), SOURCE_AGENT, dtype=torch.int8, device=self.device)
        self._insert_rows(rows, obs, action, q, mask, src, N)

    def _insert_rows(self, rows, obs, action, q, mask, src, N) -> None:
        """Merge into the members ``rows`` (None: all), advance their stamps, record the change."""
        keep = None
        if rows is None or rows.numel():
            stamp0 = self.next_stamp if rows is None else self.next_stamp.index_select(0, rows)
            new_stamp = stamp0[:, None] + torch.arange(N, device=self.device)
            keep = self._merge(rows, obs, action, q, mask, src, new_stamp)
        self.next_stamp.add_(N)  # every offered slot advances the stamp, masked or not
        self.version += 1
        self.last_merge = None if keep is None else (self.version, rows, keep, obs, action, q, mask)
        # which members this version changed (None: possibly all), so that potentials can
        # re-prepare only those rows of their cached keys
        self.last_change = (self.version, rows)

    def _merge(self, rows, obs, action, q, mask, src, new_stamp) -> Tensor:
        """Keep the top C of (stored ∪ offered) for the members ``rows`` (None: all); returns
        ``keep [R, C]``, the kept entries' indices into ``cat([stored, offered])``."""
        C = self.capacity
        pick = (lambda t: t) if rows is None else (lambda t: t.index_select(0, rows))
        cur_obs, cur_action, cur_q, cur_valid, cur_source, cur_stamp = (
            pick(t) for t in (self.obs, self.action, self.q, self.valid, self.source, self.stamp)
        )
        R, N = q.shape
        all_obs = torch.cat([cur_obs, obs], dim=1)  # [R, C+N, d]
        all_action = torch.cat([cur_action, action], dim=1)
        all_q = torch.cat([cur_q, q], dim=1)
        all_valid = torch.cat([cur_valid, mask], dim=1)
        all_source = torch.cat([cur_source, src], dim=1)
        all_stamp = torch.cat([cur_stamp, new_stamp], dim=1)

        # The stored entries are kept ranked by (q desc, stamp asc), invalid last, so the new
        # ranking is a *merge* of that list with the new items sorted stably by q desc (one
        # small sort of N, two batched binary searches) instead of a sort of C + N. Ties:
        # an existing entry (older stamp) ranks above a new one with equal q, and new items
        # keep their offer order, which is Alg. 2's "replace only if strictly greater".
        ex_key = torch.where(cur_valid, cur_q, torch.full_like(cur_q, -torch.inf))  # non-increasing
        new_key = torch.where(mask, q, torch.full_like(q, -torch.inf))
        new_order = torch.sort(new_key, dim=1, descending=True, stable=True)
        neg_ex, neg_new = -ex_key, -new_order.values  # both non-decreasing
        ranks = torch.arange(max(C, N), device=self.device)
        pos_ex = ranks[:C] + torch.searchsorted(neg_new, neg_ex, right=False)  # new items strictly above
        pos_new = ranks[:N] + torch.searchsorted(neg_ex, neg_new, right=True)  # existing at or above
        dest = torch.cat([pos_ex, pos_new], dim=1)  # where each entry of [existing, new-sorted] lands
        src_idx = torch.cat([ranks[:C].expand(R, C), C + new_order.indices], dim=1)
        ranked = torch.empty_like(dest).scatter_(1, dest, src_idx)  # ranked[r] = entry of rank r
        keep = ranked[:, :C]  # [R, C] indices into the concatenation

        out = {
            "obs": all_obs.gather(1, keep[:, :, None].expand(R, C, self.obs_dim)),
            "action": all_action.gather(1, keep),
            "q": all_q.gather(1, keep),
            "valid": all_valid.gather(1, keep),
            "source": all_source.gather(1, keep),
            "stamp": all_stamp.gather(1, keep),
        }
        for name, value in out.items():
            buf = getattr(self, name)
            if rows is None:
                buf.copy_(value)
            else:
                buf.index_copy_(0, rows, value)
        if rows is None:
            self.size.copy_(self.valid.sum(dim=1))
        else:
            self.size.index_copy_(0, rows, out["valid"].sum(dim=1))
        return keep

    # ------------------------------------------------------------------ misc
    @torch.no_grad()
    def clear(self, members: Tensor | None = None) -> None:
        """Empty every queue, or only the members where the ``[P]`` bool mask is True."""
        if members is None:
            members = torch.ones(self.population, dtype=torch.bool, device=self.device)
        elif tuple(members.shape) != (self.population,) or members.dtype != torch.bool:
            raise ValueError(
                f"ExperienceQueue.clear: members must be a bool tensor [P={self.population}]"
            )
        m = members.to(self.device)
        self.valid.masked_fill_(m[:, None], False)
        self.q.masked_fill_(m[:, None], 0.0)
        self.obs.masked_fill_(m[:, None, None], 0.0)
        self.action.masked_fill_(m[:, None], 0)
        self.source.masked_fill_(m[:, None], 0)
        self.size.masked_fill_(m, 0)
        self.version += 1
        self.last_change = (self.version, None)
        self.last_merge = None

    def is_empty(self) -> Tensor:
        """``[P]`` bool: which members hold no entry."""
        return self.size == 0

    def fraction_from_demos(self) -> Tensor:
        """``[P]`` float32: share of the valid entries tagged as demonstrations (0 if empty)."""
        n_demo = ((self.source == SOURCE_DEMO) & self.valid).sum(dim=1)
        return n_demo.float() / self.size.clamp(min=1).float()

    def stats(self) -> dict[str, Tensor]:
        """Per-member summary over valid entries, each ``[P]``.

        Keys: ``size``, ``q_min``, ``q_mean``, ``q_max``, ``frac_demo``.  For an
        empty member the q statistics are 0 (never NaN), so they can be logged as-is.
        """
        v = self.valid
        empty = self.size == 0
        q_max = torch.where(v, self.q, torch.full_like(self.q, -torch.inf)).amax(dim=1)
        q_min = torch.where(v, self.q, torch.full_like(self.q, torch.inf)).amin(dim=1)
        q_mean = torch.where(v, self.q, torch.zeros_like(self.q)).sum(dim=1) / self.size.clamp(
            min=1
        )
        zero = torch.zeros_like(q_max)
        return {
            "size": self.size.clone(),
            "q_min": torch.where(empty, zero, q_min),
            "q_mean": torch.where(empty, zero, q_mean),
            "q_max": torch.where(empty, zero, q_max),
            "frac_demo": self.fraction_from_demos(),
        }

    def entries(self, member: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The valid ``(obs [n,d], action [n], q [n], source [n])`` of one member (for inspection/tests)."""
        v = self.valid[member]
        return (
            self.obs[member][v],
            self.action[member][v],
            self.q[member][v],
            self.source[member][v],
        )

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):  # type: ignore[override]
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        self.version += 1
        self.last_change = (self.version, None)
        self.last_merge = None
