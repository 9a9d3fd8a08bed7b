"""ExperienceQueue vs a plain heapq implementation of Algorithm 2 (FILTER)."""

from __future__ import annotations

import heapq

import numpy as np
import pytest
import torch

from introspective_dqn.core.queue import ExperienceQueue


class RefFilter:
    """Algorithm 2 literally, one item at a time, on a binary heap.

    The heap's first element is "the last element of PQ": the lowest q, and among
    equal lowest q the most recently inserted one (key ``(q, -stamp)``), so that
    already-kept / earlier entries win ties, as the strict ``q_t > q_e`` implies.
    """

    def __init__(self, capacity: int):
        self.capacity = capacity
        self.heap: list[tuple[float, int, tuple]] = []
        self.stamp = 0

    def filter(self, obs, action, q) -> None:
        item = (float(q), -self.stamp, (tuple(float(v) for v in obs), int(action), float(q)))
        self.stamp += 1
        if len(self.heap) < self.capacity:  # Alg. 2 lines 2-3
            heapq.heappush(self.heap, item)
        elif item[0] > self.heap[0][0]:  # lines 5-8 (strictly greater)
            heapq.heapreplace(self.heap, item)

    def triples(self) -> set:
        return {t for _, _, t in self.heap}

    def qs(self) -> list[float]:
        return sorted(q for q, _, _ in self.heap)


def queue_triples(queue: ExperienceQueue, p: int) -> set:
    obs, act, q, _ = queue.entries(p)
    return {
        (tuple(float(v) for v in o), int(a), float(v))
        for o, a, v in zip(obs.tolist(), act.tolist(), q.tolist(), strict=True)
    }


def make_batch(gen: torch.Generator, P: int, N: int, d: int, ties: bool, offset: int):
    # obs carries a unique id so triples are distinguishable even when q ties
    ids = torch.arange(offset, offset + P * N, dtype=torch.float32).reshape(P, N, 1)
    obs = torch.cat([ids, torch.randn(P, N, d - 1, generator=gen)], dim=2)
    action = torch.randint(0, 3, (P, N), generator=gen)
    if ties:
        q = torch.randint(0, 4, (P, N), generator=gen).float()
    else:
        q = torch.randn(P, N, generator=gen) * 10 + ids[..., 0] * 1e-3  # distinct
    mask = torch.rand(P, N, generator=gen) < 0.7
    return obs, action, q.float(), mask


def run_stream(C: int, Ns: list[int], ties: bool, P: int = 3, d: int = 3, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    queue = ExperienceQueue(C, d, population=P)
    refs = [RefFilter(C) for _ in range(P)]
    offset = 0
    for N in Ns:
        obs, action, q, mask = make_batch(gen, P, N, d, ties, offset)
        offset += P * N
        queue.insert(obs, action, q, mask=mask)
        for p in range(P):
            for i in range(N):
                if mask[p, i]:
                    refs[p].filter(obs[p, i].tolist(), action[p, i], q[p, i])
    return queue, refs


@pytest.mark.parametrize("ties", [False, True])
@pytest.mark.parametrize(
    ("C", "Ns"),
    [(1, [5, 1, 7]), (4, [2, 1]), (4, [3, 9, 4, 1]), (7, [20, 20, 3]), (16, [5, 40, 2, 40])],
)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_filter_matches_reference(C, Ns, ties, seed):
    queue, refs = run_stream(C, Ns, ties, seed=seed)
    for p, ref in enumerate(refs):
        assert int(queue.size[p]) == len(ref.heap)
        assert sorted(queue.entries(p)[2].tolist()) == ref.qs()
        assert queue_triples(queue, p) == ref.triples()


def test_members_are_independent_and_masks_differ():
    queue, refs = run_stream(5, [30, 30], ties=True, P=4, seed=7)
    sets = [queue_triples(queue, p) for p in range(4)]
    assert all(s == r.triples() for s, r in zip(sets, refs, strict=True))
    assert len({frozenset(s) for s in sets}) == 4


def test_ties_keep_earlier_entries():
    queue = ExperienceQueue(2, 1)
    obs = torch.tensor([[[0.0], [1.0], [2.0], [3.0]]])
    queue.insert(obs, torch.zeros(1, 4, dtype=torch.long), torch.tensor([[1.0, 1.0, 1.0, 1.0]]))
    assert sorted(queue.entries(0)[0][:, 0].tolist()) == [0.0, 1.0]
    # an equal q later does not replace; a larger one replaces the most recent of the tied minima
    queue.insert(
        torch.tensor([[[4.0]]]), torch.zeros(1, 1, dtype=torch.long), torch.tensor([[1.0]])
    )
    assert sorted(queue.entries(0)[0][:, 0].tolist()) == [0.0, 1.0]
    queue.insert(
        torch.tensor([[[5.0]]]), torch.zeros(1, 1, dtype=torch.long), torch.tensor([[2.0]])
    )
    assert sorted(queue.entries(0)[0][:, 0].tolist()) == [0.0, 5.0]


def test_not_full_keeps_everything_and_masked_ignored():
    queue = ExperienceQueue(10, 2, population=2)
    obs = torch.randn(2, 4, 2)
    mask = torch.tensor([[True, False, True, True], [False, False, False, False]])
    queue.insert(obs, torch.ones(2, 4, dtype=torch.long), torch.randn(2, 4), mask=mask)
    assert queue.size.tolist() == [3, 0]
    assert queue.is_empty().tolist() == [False, True]


def test_state_dict_round_trip_then_inserts_match():
    gen = torch.Generator().manual_seed(3)
    P, C, d = 2, 6, 3
    fresh = ExperienceQueue(C, d, population=P)
    saved = ExperienceQueue(C, d, population=P)
    batches = [make_batch(gen, P, 8, d, ties=True, offset=100 * k) for k in range(4)]
    for b in batches[:2]:
        fresh.insert(*b[:3], mask=b[3])
        saved.insert(*b[:3], mask=b[3])
    loaded = ExperienceQueue(C, d, population=P)
    v0 = loaded.version
    loaded.load_state_dict(saved.state_dict())
    assert loaded.version > v0
    del saved
    for b in batches[2:]:
        fresh.insert(*b[:3], mask=b[3], source=1)
        loaded.insert(*b[:3], mask=b[3], source=1)
    for name, buf in fresh.state_dict().items():
        assert torch.equal(buf, loaded.state_dict()[name]), name


def test_nan_and_inf_raise_but_masked_nan_is_ignored():
    queue = ExperienceQueue(3, 1)
    obs, act = torch.zeros(1, 2, 1), torch.zeros(1, 2, dtype=torch.long)
    with pytest.raises(ValueError, match="NaN"):
        queue.insert(obs, act, torch.tensor([[1.0, float("nan")]]))
    with pytest.raises(ValueError, match="infinite"):
        queue.insert(obs, act, torch.tensor([[1.0, float("inf")]]))
    assert int(queue.size[0]) == 0
    queue.insert(obs, act, torch.tensor([[1.0, float("nan")]]), mask=torch.tensor([[True, False]]))
    assert int(queue.size[0]) == 1


@pytest.mark.parametrize(
    ("obs", "action", "q", "match"),
    [
        (
            torch.zeros(2, 3, 2),
            torch.zeros(2, 3, dtype=torch.long),
            torch.zeros(2, 3),
            "obs must have shape",
        ),
        (
            torch.zeros(1, 3, 3),
            torch.zeros(1, 3, dtype=torch.long),
            torch.zeros(1, 3),
            "obs must have shape",
        ),
        (
            torch.zeros(1, 3, 2),
            torch.zeros(1, 4, dtype=torch.long),
            torch.zeros(1, 3),
            "action must have shape",
        ),
        (torch.zeros(1, 3, 2), torch.zeros(1, 3), torch.zeros(1, 3), "integer"),
        (
            torch.zeros(1, 3, 2),
            torch.zeros(1, 3, dtype=torch.long),
            torch.zeros(3),
            "q must have shape",
        ),
    ],
)
def test_shape_errors(obs, action, q, match):
    queue = ExperienceQueue(3, 2)
    with pytest.raises(ValueError, match=match):
        queue.insert(obs, action, q)


def test_bad_mask_and_source():
    queue = ExperienceQueue(3, 2)
    args = (torch.zeros(1, 2, 2), torch.zeros(1, 2, dtype=torch.long), torch.zeros(1, 2))
    with pytest.raises(ValueError, match="mask"):
        queue.insert(*args, mask=torch.ones(1, 2))
    with pytest.raises(ValueError, match="source"):
        queue.insert(*args, source=2)
    with pytest.raises(ValueError, match="capacity"):
        ExperienceQueue(0, 2)


def test_source_tags_stats_and_clear():
    queue = ExperienceQueue(4, 1, population=2)
    obs = torch.zeros(2, 2, 1)
    act = torch.zeros(2, 2, dtype=torch.long)
    queue.insert(obs, act, torch.tensor([[5.0, 6.0], [1.0, 2.0]]), source=1)
    queue.insert(
        obs,
        act,
        torch.tensor([[7.0, 8.0], [3.0, 4.0]]),
        mask=torch.tensor([[True, True], [True, False]]),
    )
    np.testing.assert_allclose(queue.fraction_from_demos().numpy(), [0.5, 2 / 3])
    st = queue.stats()
    np.testing.assert_allclose(st["q_min"].numpy(), [5.0, 1.0])
    np.testing.assert_allclose(st["q_max"].numpy(), [8.0, 3.0])
    np.testing.assert_allclose(st["q_mean"].numpy(), [6.5, 2.0])
    # full queue: a high agent item evicts the lowest demo entry
    queue.insert(obs[:, :1], act[:, :1], torch.tensor([[9.0], [0.0]]))
    assert sorted(queue.entries(0)[3].tolist()) == [0, 0, 0, 1]
    queue.clear(torch.tensor([True, False]))
    st = queue.stats()
    assert queue.size.tolist() == [0, 4]
    assert st["q_min"][0] == 0 and st["q_max"][0] == 0 and st["q_mean"][0] == 0
    assert not torch.isnan(st["q_mean"]).any()
    assert float(queue.fraction_from_demos()[0]) == 0.0


def test_version_counter_and_device_follow():
    queue = ExperienceQueue(2, 1)
    v = queue.version
    queue.insert(torch.zeros(1, 1, 1), torch.zeros(1, 1, dtype=torch.long), torch.zeros(1, 1))
    assert queue.version == v + 1
    queue.clear()
    assert queue.version == v + 2
    assert queue.to("cpu").device.type == "cpu"


def test_rank_key_orders_like_filter():
    """Sorting by the int64 rank key is sorting by (q descending, stamp ascending), for any finite
    float32 q (negative, -0.0 == +0.0, denormal, huge); invalid slots rank last."""
    from introspective_dqn.core.queue import rank_key

    gen = torch.Generator().manual_seed(5)
    special = torch.tensor([0.0, -0.0, 1e-45, -1e-45, 1e-38, -3.4e38, 3.4e38, 1.0, -1.0, 2.5, 2.5])
    q = torch.cat([special, torch.randn(200, generator=gen) * 10, torch.randint(-3, 3, (100,), generator=gen).float()])
    stamp = torch.randperm(q.numel(), generator=gen)
    valid = torch.rand(q.numel(), generator=gen) < 0.9
    key = rank_key(q, stamp, valid)
    got = torch.argsort(key, descending=True, stable=True).tolist()
    order = sorted(range(q.numel()), key=lambda i: (not bool(valid[i]), -float(q[i]), int(stamp[i])))
    n_valid = int(valid.sum())
    assert got[:n_valid] == order[:n_valid]
    assert set(got[n_valid:]) == set(order[n_valid:])


def test_merge_writes_only_the_replaced_slots():
    """A FILTER merge leaves every surviving entry in its slot and writes only the new ones."""
    gen = torch.Generator().manual_seed(11)
    P, C, d = 3, 12, 2
    queue = ExperienceQueue(C, d, population=P)
    queue.insert(torch.randn(P, C, d, generator=gen), torch.randint(0, 2, (P, C), generator=gen),
                 torch.rand(P, C, generator=gen))
    for _ in range(5):
        before = queue.obs.clone(), queue.stamp.clone()
        N = 7
        mask = torch.rand(P, N, generator=gen) < 0.6
        queue.insert(torch.randn(P, N, d, generator=gen), torch.randint(0, 2, (P, N), generator=gen),
                     torch.rand(P, N, generator=gen) * 1.5, mask=mask)
        _, member, slot, obs_s, _, _ = queue.last_merge
        changed = queue.stamp != before[1]
        written = torch.zeros(P, C, dtype=torch.bool)
        written[member, slot] = True
        assert torch.equal(changed, written)
        assert torch.equal(queue.obs[~written], before[0][~written])
        torch.testing.assert_close(queue.obs[member, slot], obs_s)
