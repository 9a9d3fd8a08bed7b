"""Eq. 4 under the embedding similarity: the queue's states compared in the penultimate layer of
the Q-network (:class:`~introspective_dqn.core.similarity.EmbeddingSimilarity`), with the entries'
embeddings cached between refreshes of the trunk snapshot.
"""

from __future__ import annotations

import torch
from torch import Tensor

from introspective_dqn.core.potential.kernel import action_penalty_table, place_in_member
from introspective_dqn.core.potential.queue_potential import QueuePotential
from introspective_dqn.core.queue import ExperienceQueue, rank_key
from introspective_dqn.core.similarity import MEDIAN_POINTS, EmbeddingSimilarity


class EmbeddingQueuePotential(QueuePotential):
    """Eq. 4 with an :class:`~introspective_dqn.core.similarity.EmbeddingSimilarity` and cached entry embeddings.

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
        pos, n = place_in_member(member)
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
