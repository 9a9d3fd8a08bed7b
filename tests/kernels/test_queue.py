"""``kernels.queue.filter_insert`` / ``filter_insert_heaped`` (Alg. 2 FILTER) against its torch twin
``queue.ExperienceQueue.insert_rows`` / ``insert``.

Two identical queues are seeded the same way (torch ``insert``, demonstrations with source 1
included); then the same episodes (sequences of (obs, action, q)) are offered to one through torch
and to the other through the kernel on its ``storage()`` views.  Storage slot order is unspecified
in both, so entries are compared sorted by their rank key (q, then the older stamp first).

Asserted, **identical** after every episode:

* one member per ``insert_rows`` call: the list of kept entries in rank order, each (q bit pattern
  — −0.0 kept as offered —, action, obs bytes, source, stamp), the size and next_stamp.  The
  stamps are compared exactly for one member; with several, torch's ``insert_rows`` also advances
  the counters of the members NOT in ``rows`` by N (its docstring: "every member's stamp advances
  by N"), the kernel only the offering member's, so the kernel's stamps are mapped to torch's by
  the tracked offset of each insertion (the documented stamp deviation; order within a member is
  unaffected);
* a padded multi-member ``insert`` (each member its own prefix length): the same list without the
  stamp values, i.e. the same kept multiset and the same relative stamp order (the kernel's stamp
  counter advances by the member's own length, torch's by the padded length: the deviation the
  kernel's docstring documents), then with the stamps mapped by the tracked offset;
* the kernel's ``rank`` buffer equals ``queue.rank_key(q, stamp, valid)`` recomputed, slot by slot;
* the slots the kernel reports as written are exactly the slots whose content changed;
* ``filter_insert_heaped`` (min-heaps of the stored keys kept across episodes, built once by
  ``build_heaps``, as ``fused.run`` uses it) leaves storage arrays identical to ``filter_insert``'s,
  slot for slot, writes the same slots in the same order, and its heaps stay exactly the member's
  valid (slot, rank) pairs in heap order.

Inputs: q from a small set (many exact ties, ties with the current minimum, ±0.0, negatives) or
random floats, capacity 1 … 8, episodes of 0 … 14 items (N > C, queue not full, exactly full,
overfull), 1 … 3 members.
"""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from introspective_dqn.core.queue import ExperienceQueue, rank_key
from introspective_dqn.kernels.queue import build_heaps, filter_insert, filter_insert_heaped

Q_TIES = [-2.0, -0.0, 0.0, 1.0, 1.0, 1.0, 3.5, 7.0]


def q_values(gen, kind, n):
    if kind == "ties":
        return np.array(Q_TIES, np.float32)[gen.integers(0, len(Q_TIES), n)]
    if kind == "few":
        return gen.integers(0, 3, n).astype(np.float32)
    return (gen.standard_normal(n) * 100).astype(np.float32)


def episode(gen, kind, n, d):
    obs = gen.standard_normal((n, d)).astype(np.float32)  # distinct: identifies each item
    return obs, gen.integers(0, 3, n).astype(np.int64), q_values(gen, kind, n)


def entries(queue: ExperienceQueue, p: int, with_stamp: bool = True):
    """Member p's valid entries in rank order (highest first)."""
    obs, action, q, valid, source, stamp, *_ = queue.storage()
    key = rank_key(queue.q, queue.stamp, queue.valid)[p].numpy()
    out = []
    for c in np.flatnonzero(valid[p]):
        item = (int(np.float32(q[p, c]).view(np.int32)), int(action[p, c]), obs[p, c].tobytes(), int(source[p, c]))
        out.append((int(key[c]), item + ((int(stamp[p, c]),) if with_stamp else ())))
    out.sort(key=lambda kv: -kv[0])
    return [item for _, item in out]


class Work:
    def __init__(self, C, n_max):
        self.sq = np.empty(max(n_max, 1), np.float32)
        self.sk = np.empty(max(n_max, 1), np.int64)
        self.hk = np.empty(C, np.int64)
        self.hs = np.empty(C, np.int64)
        self.written = np.full(C, -1, np.int64)


def kernel_insert(queue: ExperienceQueue, p, obs, action, q, work: Work):
    """Offer the episode through the kernel; check the written slots are exactly those changed."""
    st_ = queue.storage()
    before = [a.copy() for a in st_[:7]]
    n = len(q)
    count = filter_insert(*st_, np.int64(p), np.ascontiguousarray(obs), np.ascontiguousarray(action),
                          np.ascontiguousarray(q), np.int64(n), work.sq, work.sk, work.hk, work.hs, work.written)
    queue.changed_in_place()
    written = sorted(work.written[:count].tolist())
    assert len(set(written)) == count
    changed = np.zeros(queue.capacity, bool)
    for old, new in zip(before, st_[:7], strict=True):
        diff = old[p] != new[p]
        changed |= diff.reshape(queue.capacity, -1).any(1)
    assert np.flatnonzero(changed).tolist() == written
    for old, new in zip(before, st_[:7], strict=True):  # other members untouched
        rest = np.arange(queue.population) != p
        np.testing.assert_array_equal(old[rest], new[rest])
    return count


class Heaps:
    """The persistent per-member min-heaps of ``filter_insert_heaped`` (as ``fused.run`` keeps them)."""

    def __init__(self, queue: ExperienceQueue):
        P, C = queue.population, queue.capacity
        self.key, self.slot, self.n = np.empty((P, C), np.int64), np.empty((P, C), np.int64), np.zeros(P, np.int64)
        st_ = queue.storage()
        build_heaps(st_[3], st_[6], self.key, self.slot, self.n)

    def check(self, queue: ExperienceQueue):
        """Each heap holds exactly its member's valid (slot, rank) pairs, in heap order."""
        st_ = queue.storage()
        for p in range(queue.population):
            m = int(self.n[p])
            assert m == int(st_[7][p])
            slots = self.slot[p, :m]
            assert sorted(slots.tolist()) == np.flatnonzero(st_[3][p]).tolist()
            np.testing.assert_array_equal(self.key[p, :m], st_[6][p, slots])
            child = np.arange(1, m)
            assert (self.key[p, (child - 1) // 2] <= self.key[p, child]).all()


def heaped_insert(queue: ExperienceQueue, heaps: Heaps, p, obs, action, q, work):
    st_ = queue.storage()
    count = filter_insert_heaped(*st_, np.int64(p), np.ascontiguousarray(obs), np.ascontiguousarray(action),
                                 np.ascontiguousarray(q), np.int64(len(q)), work.sq, work.sk, heaps.key, heaps.slot,
                                 heaps.n, work.written)
    queue.changed_in_place()
    return count


def seed_both(a: ExperienceQueue, b: ExperienceQueue, gen, kind, P, d):
    """The same torch inserts into both: agent items, then demonstrations (source 1)."""
    for source in (0, 1):
        N = int(gen.integers(0, a.capacity + 2))
        obs = gen.standard_normal((P, N, d)).astype(np.float32)
        action = gen.integers(0, 3, (P, N))
        q = q_values(gen, kind, P * N).reshape(P, N)
        mask = gen.random((P, N)) < 0.8
        for queue in (a, b):
            queue.insert(torch.from_numpy(obs), torch.from_numpy(action), torch.from_numpy(q),
                         mask=torch.from_numpy(mask), source=source)


def check_rank_buffer(queue: ExperienceQueue):
    rank = queue.storage()[6]
    np.testing.assert_array_equal(rank, rank_key(queue.q, queue.stamp, queue.valid).numpy())


@st.composite
def cases(draw):
    P = draw(st.integers(1, 3))
    C = draw(st.sampled_from([1, 1, 2, 3, 4, 5, 8]))
    d = draw(st.integers(1, 3))
    kind = draw(st.sampled_from(["ties", "ties", "few", "random"]))
    n_episodes = draw(st.integers(1, 6))
    seed = draw(st.integers(0, 2**32 - 1))
    return P, C, d, kind, n_episodes, seed


class StampMap:
    """Torch's stamp of each kernel stamp: ``insert_rows`` advances EVERY member's counter by N
    (the members not in ``rows`` too), the kernel only member p's, by n; per member, the ranges of
    kernel stamps written while the offset had each value."""

    def __init__(self, P):
        self.offset = np.zeros(P, np.int64)
        self.ranges = [[] for _ in range(P)]  # (first kernel stamp, offset from it on)

    def record(self, p, stamp0):
        """Member p's kernel stamps from ``stamp0`` on are torch's minus the current offset."""
        self.ranges[p].append((stamp0, int(self.offset[p])))

    def offer(self, p, stamp0, n):  # one member's insert_rows of n items
        self.record(p, stamp0)
        self.offset += n
        self.offset[p] -= n

    def torch_entries(self, queue, m):
        out = []
        for q, a, o, src, stamp in entries(queue, m):
            off = 0
            for first, value in self.ranges[m]:
                if stamp >= first:
                    off = value
            out.append((q, a, o, src, stamp + off))
        return out


@settings(max_examples=200, deadline=None)
@given(case=cases())
def test_filter_insert_identical_to_insert_rows(case):
    P, C, d, kind, n_episodes, seed = case
    gen = np.random.default_rng(seed)
    a, b = ExperienceQueue(C, d, population=P), ExperienceQueue(C, d, population=P)
    seed_both(a, b, gen, kind, P, d)
    c = ExperienceQueue(C, d, population=P)  # the heaped variant, on a copy of b
    c.load_state_dict(b.state_dict())
    heaps = Heaps(c)
    stamps = StampMap(P)
    work = Work(C, 14)
    for _ in range(n_episodes):
        p = int(gen.integers(0, P))
        n = int(gen.integers(0, 15))
        obs, action, q = episode(gen, kind, n, d)
        a.insert_rows(torch.tensor([p]), torch.from_numpy(obs)[None], torch.from_numpy(action)[None],
                      torch.from_numpy(q)[None], torch.ones(1, n, dtype=torch.bool))
        stamps.offer(p, int(b.next_stamp[p]), n)
        count = kernel_insert(b, p, obs, action, q, work)
        written = work.written[:count].copy()
        assert heaped_insert(c, heaps, p, obs, action, q, work) == count
        np.testing.assert_array_equal(work.written[:count], written)
        for x, y in zip(c.storage(), b.storage(), strict=True):  # the same slots too: the minimum is unique
            np.testing.assert_array_equal(x, y)
        heaps.check(c)
        for m in range(P):
            assert stamps.torch_entries(b, m) == entries(a, m), f"member {m}"
        np.testing.assert_array_equal(b.size.numpy(), a.size.numpy())
        np.testing.assert_array_equal(b.next_stamp.numpy() + stamps.offset, a.next_stamp.numpy())
        if P == 1:  # nothing to map: the stamps are torch's
            assert stamps.offset[0] == 0
        check_rank_buffer(b)


@settings(max_examples=100, deadline=None)
@given(case=cases())
def test_filter_insert_same_entries_as_padded_insert(case):
    """One torch ``insert`` of all members (padded to the longest episode) against the kernel,
    member by member with its own length: the same kept entries in the same rank order; the
    stamps differ by the documented offset (torch advances every member by the padded N)."""
    P, C, d, kind, n_episodes, seed = case
    gen = np.random.default_rng(seed)
    a, b = ExperienceQueue(C, d, population=P), ExperienceQueue(C, d, population=P)
    seed_both(a, b, gen, kind, P, d)
    stamps = StampMap(P)
    work = Work(C, 14)
    for _ in range(n_episodes):
        lengths = gen.integers(0, 15, P)
        N = int(lengths.max())
        eps = [episode(gen, kind, N, d) for _ in range(P)]
        obs = np.stack([e[0] for e in eps])
        action = np.stack([e[1] for e in eps])
        q = np.stack([e[2] for e in eps])
        mask = np.arange(N)[None, :] < lengths[:, None]
        a.insert(torch.from_numpy(obs), torch.from_numpy(action), torch.from_numpy(q), mask=torch.from_numpy(mask))
        for p in range(P):
            n = int(lengths[p])
            stamps.record(p, int(b.next_stamp[p]))
            kernel_insert(b, p, obs[p, :n], action[p, :n], q[p, :n], work)
        if N:  # torch: every member's counter moves by N, masked or not, when any member offers
            stamps.offset += N - lengths
        for m in range(P):  # the same entries in the same rank order (so the same stamp order) ...
            assert entries(b, m, with_stamp=False) == entries(a, m, with_stamp=False), f"member {m}"
            assert stamps.torch_entries(b, m) == entries(a, m), f"member {m}"  # ... and stamps, mapped
        np.testing.assert_array_equal(b.size.numpy(), a.size.numpy())
        np.testing.assert_array_equal(b.next_stamp.numpy() + stamps.offset, a.next_stamp.numpy())
        check_rank_buffer(b)


def test_ties_keep_the_older_entry():
    """Control on a hand-made case: equal q never displaces a kept entry, a strictly larger one
    evicts the most recently offered of the equal minima."""
    a, b = ExperienceQueue(2, 1), ExperienceQueue(2, 1)
    work = Work(2, 4)
    first = (np.array([[1.0], [2.0]], np.float32), np.array([0, 1]), np.array([1.0, 1.0], np.float32))
    kernel_insert(b, 0, *first, work)
    a.insert_rows(torch.tensor([0]), *(torch.from_numpy(x)[None] for x in first), torch.ones(1, 2, dtype=torch.bool))
    tie = (np.array([[3.0]], np.float32), np.array([2]), np.array([1.0], np.float32))
    assert kernel_insert(b, 0, *tie, work) == 0  # rejected: equal to the minimum
    better = (np.array([[4.0]], np.float32), np.array([2]), np.array([1.5], np.float32))
    assert kernel_insert(b, 0, *better, work) == 1
    kept = sorted(float(o[0]) for o, v in zip(b.obs[0], b.valid[0], strict=True) if v)
    assert kept == [1.0, 4.0]  # the older of the two q = 1 entries stays
    for x in (tie, better):
        a.insert_rows(torch.tensor([0]), *(torch.from_numpy(v)[None] for v in x), torch.ones(1, 1, dtype=torch.bool))
    assert entries(b, 0) == entries(a, 0)
