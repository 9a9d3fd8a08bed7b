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
vectorised step, with no Python loop over items, entries or members:

* every entry has an exact int64 *rank key* encoding that total order: the
  order-preserving integer image of its float32 q in the high 32 bits and
  ``2^32 - 1 - stamp`` in the low 32 (invalid slots: the int64 minimum);
* the N lowest keys of ``stored ∪ offered`` (one ``topk``) are the items that
  do not survive: the stored ones among them are *evicted*, the offered ones
  *rejected*;
* each kept offered item is written into one evicted slot; every other slot is
  left untouched.

So a merge reads the C stored keys once and writes only the new entries
(O(N) writes, no re-sort of the queue); caches of per-entry values (the
potentials' keys, the embedding cache) are updated at the written slots only,
from :attr:`ExperienceQueue.last_merge`.  The tie order among stored entries is
exact for stamps below 2^32 (4·10^9 offered items per member); beyond that, only
*which* of several equal-q minima goes becomes arbitrary, never the kept q values.

Every entry carries an insertion stamp (a per-member counter of offered items,
stored in the state dict so a re-loaded queue keeps the same tie-break order)
and a ``source`` tag (0 = the agent's own experience, 1 = a demonstration,
paper §3.3).  The storage order of entries is unspecified (a slot keeps its
entry until that entry is evicted); callers must not rely on it.  The buffers
are for reading: change a queue only through :meth:`insert`, :meth:`clear` and
:meth:`load_state_dict`, which keep the rank keys in step.

``version`` is a Python counter bumped by every mutation (insert, clear, load);
potentials use it to cache pre-processed (e.g. whitened) queue entries.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

__all__ = ["ExperienceQueue", "SOURCE_AGENT", "SOURCE_DEMO", "rank_key"]

#: ``source`` tag of the agent's own experience.
SOURCE_AGENT = 0
#: ``source`` tag of an external demonstration (paper §3.3).
SOURCE_DEMO = 1

_INVALID_RANK = -(2**63)
_LOW32 = 2**32 - 1


def rank_key(q: Tensor, stamp: Tensor, valid: Tensor) -> Tensor:
    """Exact int64 key of FILTER's total order: higher q first, then the older stamp.

    ``q`` float32, ``stamp`` int64 (>= 0), ``valid`` bool, all the same shape.  The high
    32 bits hold the order-preserving integer image of q (IEEE-754 bits, with the
    magnitude bits of negative numbers flipped; ``q + 0.0`` makes -0.0 equal to +0.0),
    the low 32 bits ``2^32 - 1 - stamp`` (0 from stamp 2^32 on), so a larger key means
    "kept first".  Invalid slots get the int64 minimum.
    """
    bits = (q + 0.0).view(torch.int32)
    ordered = bits ^ ((bits >> 31) & 0x7FFFFFFF)
    key = (ordered.long() << 32) | (_LOW32 - stamp).clamp_(min=0)
    return key.masked_fill_(~valid, _INVALID_RANK)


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
        #: ``(version, member [S], slot [S], obs [S, d], action [S], q [S])`` of the last merge:
        #: the S slots it wrote and their new entries (every other slot is unchanged), so that
        #: caches of per-entry values are updated at those slots only (None after anything
        #: else changed the queue)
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
        # derived from (q, stamp, valid), so not saved; rebuilt by load_state_dict
        self.register_buffer("_rank", torch.full((P, C), _INVALID_RANK, dtype=torch.long, **kw),
                             persistent=False)
        self.register_buffer("_true", torch.ones((), dtype=torch.bool, **kw), persistent=False)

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
            src = int(source)

        # Only members with something to offer change; at an episode end that is usually a
        # few of the P members, so merge just their rows (one host sync to find them).
        active = mask.any(dim=1)
        n_active = int(active.sum())
        if n_active == P:
            rows = None
        else:
            rows = torch.nonzero(active).squeeze(1)
            obs, action, q, mask = (t.index_select(0, rows) for t in (obs, action, q, mask))
            if isinstance(src, Tensor):
                src = src.index_select(0, rows)
        self._insert_rows(rows, obs, action, q, mask, src, N)

    @torch.no_grad()
    def insert_rows(self, rows: Tensor, obs: Tensor, action: Tensor, q: Tensor, mask: Tensor,
                    n_valid: Tensor | None = None) -> None:
        """:meth:`insert` for the members ``rows [R]`` only (distinct, long), agent-sourced:
        ``obs [R, N, d]``, ``action [R, N]``, ``q [R, N]``, ``mask [R, N]``.

        The same FILTER, without the ``[P, N]`` padding of the members that offer nothing
        (the episode-end path of :class:`~introspective_dqn.core.shaping.IntrospectionRecorder`).
        Every member's stamp advances by N, exactly as the padded :meth:`insert` call would.
        ``n_valid [R]``: ``mask.sum(1)``, when the caller knows it (saves a reduction).
        """
        R, N = q.shape
        if R == 0 or N == 0:
            return
        bad = mask & ~torch.isfinite(q)
        if bool(bad.any()):
            kind = "NaN" if bool((mask & torch.isnan(q)).any()) else "infinite"
            raise ValueError(f"ExperienceQueue.insert: q contains {kind} values at unmasked positions")
        self._insert_rows(rows, obs, action, q, mask, SOURCE_AGENT, N, n_valid)

    def _insert_rows(self, rows, obs, action, q, mask, src, N, n_valid=None) -> None:
        """Merge into the members ``rows`` (None: all), advance their stamps, record the change.

        ``n_valid [R]``: ``mask.sum(1)`` when the caller knows it.  Unchecked (the callers check)."""
        written = None
        if rows is None or rows.numel():
            stamp0 = self.next_stamp if rows is None else self.next_stamp.index_select(0, rows)
            written = self._merge(rows, obs, action, q, mask, src, stamp0[:, None] + self._arange(N), n_valid)
        self.next_stamp.add_(N)  # every offered slot advances the stamp, masked or not
        # plain attributes, set without nn.Module.__setattr__ (this runs at every episode end)
        version = self.__dict__["version"] + 1
        self.__dict__.update(
            version=version,
            last_merge=None if written is None else (version, *written),
            # which members this version changed (None: possibly all), so that potentials can
            # re-prepare only those rows of their cached keys
            last_change=(version, rows),
        )

    def _arange(self, n: int) -> Tensor:
        cached = getattr(self, "_arange_cache", None)
        if cached is None or cached.numel() < n or cached.device != self.device:
            cached = self.__dict__["_arange_cache"] = torch.arange(max(n, 1024), device=self.device)
        return cached[:n]

    def _merge(self, rows, obs, action, q, mask, src, new_stamp, n_valid=None) -> tuple:
        """FILTER the offered items into the members ``rows`` (None: all), in place.

        The N lowest rank keys of ``stored ∪ offered`` leave (module docstring): the kept
        offered items, in offer order, are written into the evicted slots, in slot order.
        Returns ``(member [S], slot [S], obs [S, d], action [S], q [S])``, the S writes.
        """
        C = self.capacity
        R, N = q.shape
        new_rank = rank_key(q, new_stamp, mask)
        old_rank = self._rank if rows is None else self._rank.index_select(0, rows)
        leave = torch.cat([old_rank, new_rank], dim=1).topk(N, dim=1, largest=False, sorted=False).indices
        kept = torch.ones(R, C + N, dtype=torch.bool, device=q.device).scatter_(1, leave, False)[:, C:]
        # the leaving stored slots come first in ascending order (their indices are < C); the
        # k-th kept offered item (cumsum k) takes the k-th of them (there are exactly as many)
        first = torch.nn.functional.pad(leave.sort(dim=1).values, (1, 0))
        dest = first.gather(1, kept.cumsum(1))
        # masked items that were "kept" only fill empty slots (ties among -inf): skip them
        r, j = (kept & mask).nonzero(as_tuple=True)  # the S writes, grouped by row
        member = r if rows is None else rows.index_select(0, r)
        at = (member, dest[r, j])
        obs_s, action_s, q_s = obs[r, j], action[r, j], q[r, j]
        self.obs.index_put_(at, obs_s)
        self.action.index_put_(at, action_s)
        self.q.index_put_(at, q_s)
        self.stamp.index_put_(at, new_stamp[r, j])
        self._rank.index_put_(at, new_rank[r, j])
        self.valid.index_put_(at, self._true)
        self.source.index_put_(at, src[r, j] if isinstance(src, Tensor) else self._source_value(src))
        # the union held size + n valid entries, and valid ones always outrank invalid slots
        grown = mask.sum(dim=1) if n_valid is None else n_valid
        if rows is None:
            self.size.add_(grown)
        else:
            self.size.index_add_(0, rows, grown)
        self.size.clamp_(max=C)
        return member, at[1], obs_s, action_s, q_s

    def _source_value(self, src: int) -> Tensor:
        cache = self.__dict__.setdefault("_source_values", {})
        value = cache.get((src, self.device))
        if value is None:
            value = cache[(src, self.device)] = torch.tensor(src, dtype=torch.int8, device=self.device)
        return value

    # ------------------------------------------------------- compiled twin's access
    def storage(self) -> tuple:
        """The buffers as numpy arrays sharing their memory, for the compiled FILTER
        (:mod:`introspective_dqn.kernels.queue`): ``(obs, action, q, valid, source, stamp, rank,
        size, next_stamp)``, rank being the derived rank keys.  CPU only.  Whoever writes through
        them calls :meth:`changed_in_place` afterwards."""
        if self.device.type != "cpu":
            raise ValueError("ExperienceQueue.storage: the compiled FILTER needs a CPU queue")
        return tuple(t.numpy() for t in (self.obs, self.action, self.q, self.valid, self.source, self.stamp,
                                         self._rank, self.size, self.next_stamp))

    def changed_in_place(self) -> None:
        """The buffers were written through :meth:`storage`: caches keyed on :attr:`version` refresh."""
        self.version += 1
        self.last_change = (self.version, None)
        self.last_merge = None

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
        self._rank.masked_fill_(m[:, None], _INVALID_RANK)
        self.version += 1
        self.last_change = (self.version, None)
        self.last_merge = None

    def draw(self, u: Tensor) -> Tensor:
        """Slots ``[P, B]`` of entries drawn uniformly from each member's valid ones, one per uniform
        ``u [P, B]`` in ``[0, 1)``: the ``floor(u · size)``-th valid slot in slot order (an empty
        member gets a slot it does not hold, which the caller masks out: :meth:`is_empty`).
        Self-imitation's sample of stored ``(s, a, q)`` (learners/q_lambda.py,
        learners/dqn_population.py); read them with :meth:`entries_at`."""
        order, last = self._valid_order()
        j = torch.minimum((u.to(self.device) * self.size[:, None]).long(), last)
        return order.gather(1, j)

    def entries_at(self, slot: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``(obs [P, B, d], action [P, B], q [P, B])`` of each member's slots ``slot [P, B]``."""
        P, B = slot.shape
        flat = (slot + self._arange(P)[:, None] * self.capacity).view(-1)
        return (self.obs.view(-1, self.obs_dim).index_select(0, flat).view(P, B, self.obs_dim),
                self.action.view(-1).index_select(0, flat).view(P, B), self.q.view(-1).index_select(0, flat).view(P, B))

    def _valid_order(self) -> tuple[Tensor, Tensor]:
        """``[P, C]`` each member's slots, its valid ones first in slot order, and ``[P, 1]`` its
        ``size − 1`` (0 when empty), cached: after a merge into some members (:attr:`last_change`)
        only their rows are redone, so a draw per step does not re-sort the whole queue."""
        cache = self.__dict__.get("_order_cache")
        version, rows = self.last_change
        if cache is not None and cache[0] == self.version and cache[1].device == self.device:
            return cache[1], cache[2]
        if (cache is not None and cache[0] == self.version - 1 and version == self.version and rows is not None
                and cache[1].device == self.device):
            order, last = cache[1], cache[2]
            if rows.numel():
                order.index_copy_(0, rows, self._valid_first(self.valid.index_select(0, rows)))
                last.index_copy_(0, rows, (self.size.index_select(0, rows) - 1).clamp_(min=0)[:, None])
        else:
            order, last = self._valid_first(self.valid), (self.size - 1).clamp_(min=0)[:, None]
        self.__dict__["_order_cache"] = (self.version, order, last)
        return order, last

    @staticmethod
    def _valid_first(valid: Tensor) -> Tensor:
        return torch.sort((~valid).to(torch.uint8), dim=1, stable=True).indices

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
        with torch.no_grad():
            self._rank.copy_(rank_key(self.q, self.stamp, self.valid))
        self.version += 1
        self.last_change = (self.version, None)
        self.last_merge = None
