"""Algorithm 2 FILTER into one member's fixed-capacity priority queue, compiled: the twin of
:meth:`~introspective_dqn.core.queue.ExperienceQueue.insert_rows`.

The queue keeps the top ``C`` of everything ever offered under FILTER's total order, "higher q
first, and among equal q the earlier-offered item first", encoded in the same exact int64 rank
key as :func:`~introspective_dqn.core.queue.rank_key`.  The top-``C`` set of a total order does not
depend on the order in which items are merged, so the kernel merges an episode in descending key
order against a binary min-heap of the stored keys: ``O(C + N log N)`` per episode instead of a
scan of the queue per item.  A kept item is written into the slot it evicts, or into the lowest
free slot while the queue is not full.  Storage order is unspecified in both implementations;
the kept entries (q, state, action, stamp, source) are the same (tested, ties included).

Stamps: the torch merge advances the stamp counter of every member of the queue by the padded
length of the episodes offered in that call (the longest); here only the offering member's counter
advances, by its own episode's length.  Stamps only order entries within a member, so the order, and with it
every tie, is the same (docs/deviations.md, "The compiled step").
"""

from __future__ import annotations

import numpy as np

from ._ops import njit

INVALID_RANK = np.int64(-(2**63))
_LOW32 = np.int64(2**32 - 1)


@njit(inline="always")
def rank_key(q_bits, stamp):
    """Twin of :func:`~introspective_dqn.core.queue.rank_key` for a valid entry; ``q_bits``: the int32
    bit pattern of ``q + 0.0``."""
    ordered = q_bits ^ ((q_bits >> 31) & 0x7FFFFFFF)
    low = _LOW32 - stamp
    if low < 0:
        low = 0
    return (np.int64(ordered) << 32) | low


@njit(inline="always")
def _sift_down(hk, hs, n, i):
    k, s = hk[i], hs[i]
    while True:
        c = 2 * i + 1
        if c >= n:
            break
        if c + 1 < n and hk[c + 1] < hk[c]:
            c += 1
        if hk[c] >= k:
            break
        hk[i], hs[i] = hk[c], hs[c]
        i = c
    hk[i], hs[i] = k, s


@njit(inline="always")
def _sift_up(hk, hs, i):
    k, s = hk[i], hs[i]
    while i > 0:
        parent = (i - 1) // 2
        if hk[parent] <= k:
            break
        hk[i], hs[i] = hk[parent], hs[parent]
        i = parent
    hk[i], hs[i] = k, s


@njit
def build_heap(qvalid, qrank, p, heap_key, heap_slot):
    """A binary min-heap of member ``p``'s stored rank keys into ``heap_key``/``heap_slot``
    ``[≥ C]``; returns its size (the member's valid entries)."""
    m = 0
    for c in range(qvalid.shape[1]):
        if qvalid[p, c]:
            heap_key[m] = qrank[p, c]
            heap_slot[m] = c
            m += 1
    for i in range(m // 2 - 1, -1, -1):
        _sift_down(heap_key, heap_slot, m, i)
    return m


@njit(inline="always")
def _merge(qobs, qaction, qq, qvalid, qsource, qstamp, qrank, size, next_stamp, p, obs, action, q, n,
           scratch_q, scratch_key, heap_key, heap_slot, m, written):
    """FILTER ``n`` items into member ``p``'s queue against the min-heap (size ``m``) of its stored
    keys, which it keeps up to date; returns ``(slots written, new heap size)``."""
    C = qq.shape[1]
    d = qobs.shape[2]
    stamp0 = next_stamp[p]
    for i in range(n):
        scratch_q[i] = q[i] + np.float32(0.0)  # -0.0 ranks as +0.0
    bits = scratch_q[:n].view(np.int32)
    for i in range(n):
        scratch_key[i] = rank_key(bits[i], stamp0 + i)
    order = np.argsort(scratch_key[:n])  # ascending; merged from the end (highest key first)
    count = 0
    next_free = 0
    for j in range(n - 1, -1, -1):
        i = order[j]
        key = scratch_key[i]
        if m < C:  # not full: the lowest free slot (Alg. 2 lines 2-3)
            while qvalid[p, next_free]:
                next_free += 1
            slot = next_free
            heap_key[m] = key
            heap_slot[m] = slot
            _sift_up(heap_key, heap_slot, m)
            m += 1
        elif key > heap_key[0]:  # replaces the minimum (Alg. 2 lines 5-8)
            slot = heap_slot[0]
            heap_key[0] = key
            _sift_down(heap_key, heap_slot, m, 0)
        else:  # every later item ranks lower still: all rejected
            break
        for k in range(d):
            qobs[p, slot, k] = obs[i, k]
        qaction[p, slot] = action[i]
        qq[p, slot] = q[i]
        qvalid[p, slot] = True
        qsource[p, slot] = 0
        qstamp[p, slot] = stamp0 + i
        qrank[p, slot] = key
        written[count] = slot
        count += 1
    size[p] = m
    next_stamp[p] = stamp0 + n
    return count, m


@njit
def filter_insert(qobs, qaction, qq, qvalid, qsource, qstamp, qrank, size, next_stamp, p,
                  obs, action, q, n, scratch_q, scratch_key, heap_key, heap_slot, written):
    """Offer the ``n`` items ``(obs [≥n, d], action [≥n], q [≥n])`` of member ``p``'s episode, in
    order, to its queue (Alg. 2 lines 2–8); the queue buffers are the ``[P, C, …]`` arrays of an
    :class:`~introspective_dqn.core.queue.ExperienceQueue`.  Returns how many slots were written; their
    indices are ``written[:count]``.  ``scratch_q [≥n]`` float32, ``scratch_key [≥n]`` int64,
    ``heap_key``, ``heap_slot``, ``written`` ``[≥C]`` int64 are work space."""
    if n == 0:
        return 0
    m = build_heap(qvalid, qrank, p, heap_key, heap_slot)
    count, _ = _merge(qobs, qaction, qq, qvalid, qsource, qstamp, qrank, size, next_stamp, p, obs, action, q, n,
                      scratch_q, scratch_key, heap_key, heap_slot, m, written)
    return count


@njit
def filter_insert_heaped(qobs, qaction, qq, qvalid, qsource, qstamp, qrank, size, next_stamp, p,
                         obs, action, q, n, scratch_q, scratch_key, heap_key, heap_slot, heap_n, written):
    """:func:`filter_insert` against a min-heap of the stored keys kept across episodes: ``heap_key``,
    ``heap_slot`` ``[P, C]`` and ``heap_n [P]`` (:func:`build_heap` for every member once, after the
    queue was filled or loaded elsewhere), so an episode end costs O(N log N + kept · log C), not a
    pass over the queue.  The heap's layout does not matter: rank keys are unique, so the minimum is."""
    if n == 0:
        return 0
    count, m = _merge(qobs, qaction, qq, qvalid, qsource, qstamp, qrank, size, next_stamp, p, obs, action, q, n,
                      scratch_q, scratch_key, heap_key[p], heap_slot[p], heap_n[p], written)
    heap_n[p] = m
    return count


@njit
def build_heaps(qvalid, qrank, heap_key, heap_slot, heap_n):
    """:func:`build_heap` for every member (``heap_key``, ``heap_slot`` ``[P, C]``, ``heap_n [P]``)."""
    for p in range(qvalid.shape[0]):
        heap_n[p] = build_heap(qvalid, qrank, p, heap_key[p], heap_slot[p])
