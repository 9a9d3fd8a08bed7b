"""Shaping reward (Alg. 1 line 13), telescoping identities, and IntrospectionRecorder (Alg. 1 l. 14, 18-22)."""

from __future__ import annotations

import heapq

import numpy as np
import pytest
import torch

from introspective_dqn.core.potential import QueuePotential
from introspective_dqn.core.queue import ExperienceQueue
from introspective_dqn.core.shaping import IntrospectionRecorder, shaping_reward
from introspective_dqn.core.similarity import GaussianSimilarity


def test_shaping_reward_formula_and_terminal():
    phi = torch.tensor([1.0, 2.0, -0.5])
    nxt = torch.tensor([3.0, 4.0, 1.0])
    term = torch.tensor([False, True, False])
    np.testing.assert_allclose(
        shaping_reward(phi, nxt, 0.9, term).numpy(), [0.9 * 3 - 1, -2.0, 0.9 + 0.5], rtol=1e-6
    )
    with pytest.raises(ValueError, match="bool"):
        shaping_reward(phi, nxt, 0.9, term.float())
    with pytest.raises(ValueError, match="same shape"):
        shaping_reward(phi, nxt[:2], 0.9, term)


def random_potential(P=2, seed=0):
    gen = torch.Generator().manual_seed(seed)
    queue = ExperienceQueue(20, 3, population=P)
    queue.insert(
        torch.randn(P, 20, 3, generator=gen),
        torch.randint(0, 2, (P, 20), generator=gen),
        torch.rand(P, 20, generator=gen) * 10,
    )
    return QueuePotential(queue, GaussianSimilarity(sigma=torch.tensor([1.0, 0.7, 1.3])), rho=0.2)


@pytest.mark.parametrize("gamma", [0.9, 1.0])
@pytest.mark.parametrize("terminal", [True, False])
def test_telescoping(gamma, terminal):
    P, T = 2, 15
    pot = random_potential()
    gen = torch.Generator().manual_seed(5)
    states = torch.randn(P, T + 1, 3, generator=gen) * 0.5  # s_0 .. s_T
    actions = torch.randint(0, 2, (P, T + 1), generator=gen)  # a_0 .. a_T
    phi = pot.phi(states, actions)  # [P, T+1]
    assert (phi.abs() > 0).any()
    F = []
    for t in range(T):
        term = torch.full((P,), terminal and t == T - 1)
        F.append(shaping_reward(phi[:, t], phi[:, t + 1], gamma, term))
    F = torch.stack(F, dim=1).double()
    disc = torch.tensor([gamma**t for t in range(T)], dtype=torch.float64)
    total = (F * disc).sum(dim=1)
    want = -phi[:, 0].double()
    if not terminal:  # truncation is not terminal: the last potential survives
        want = want + gamma**T * phi[:, T].double()
    np.testing.assert_allclose(total.numpy(), want.numpy(), rtol=1e-5, atol=1e-6)


def mc_np(r: list[float], gamma: float) -> list[float]:
    out, acc = [0.0] * len(r), 0.0
    for t in reversed(range(len(r))):
        acc = r[t] + gamma * acc
        out[t] = acc
    return out


class RefFilter:
    """Alg. 2 on a heap keyed (q, -stamp): earlier entries win ties."""

    def __init__(self, C):
        self.C, self.heap, self.n = C, [], 0

    def filter(self, o, a, q):
        item = (q, -self.n, (tuple(o), a, q))
        self.n += 1
        if len(self.heap) < self.C:
            heapq.heappush(self.heap, item)
        elif q > self.heap[0][0]:
            heapq.heapreplace(self.heap, item)


def test_recorder_matches_numpy_reference():
    P, C, d, gamma = 3, 10, 2, 0.9
    queue = ExperienceQueue(C, d, population=P)
    rec = IntrospectionRecorder(queue, gamma, max_len=4, obs_dim=d)  # small: forces growth
    refs = [RefFilter(C) for _ in range(P)]
    episodes: list[list[tuple]] = [[] for _ in range(P)]
    rng = np.random.default_rng(0)
    # episode lengths per member; members end at different steps, member 2 also idles
    plans = [[3, 9, 2], [12, 1], [5, 6]]
    remaining = [list(p) for p in plans]
    left = [r.pop(0) for r in remaining]
    step = 0
    while any(x > 0 for x in left):
        active = np.array([x > 0 and not (p == 2 and step % 4 == 1) for p, x in enumerate(left)])
        obs = np.round(rng.normal(size=(P, d)), 3).astype(np.float32)
        act = rng.integers(0, 2, size=P)
        rew = np.round(rng.normal(size=P), 3).astype(np.float32)
        rec.record(
            torch.from_numpy(obs),
            torch.from_numpy(act),
            torch.from_numpy(rew),
            torch.from_numpy(active),
        )
        done = np.zeros(P, dtype=bool)
        for p in range(P):
            if active[p]:
                episodes[p].append((obs[p].tolist(), int(act[p]), float(rew[p])))
                left[p] -= 1
                if left[p] == 0:
                    done[p] = True
                    qs = mc_np([e[2] for e in episodes[p]], gamma)
                    for (o, a, _), q in zip(episodes[p], qs, strict=True):
                        refs[p].filter(o, a, float(np.float32(q)))
                    episodes[p] = []
                    left[p] = remaining[p].pop(0) if remaining[p] else 0
        rec.end_episodes(torch.from_numpy(done))
        step += 1
    assert rec.max_len >= 12
    assert rec.length.tolist() == [0, 0, 0]
    for p in range(P):
        obs, act, q, src = queue.entries(p)
        got = {
            (tuple(o), int(a), round(float(v), 4))
            for o, a, v in zip(obs.tolist(), act.tolist(), q.tolist(), strict=True)
        }
        want = {(o, a, round(v, 4)) for (_, _, (o, a, v)) in refs[p].heap}
        assert got == want
        assert (src == 0).all()


def test_recorder_state_dict_and_reset():
    queue = ExperienceQueue(50, 2, population=2)
    rec = IntrospectionRecorder(queue, 1.0, max_len=2)
    for _ in range(5):
        rec.record(torch.randn(2, 2), torch.zeros(2, dtype=torch.long), torch.ones(2))
    other = IntrospectionRecorder(ExperienceQueue(50, 2, population=2), 1.0, max_len=2)
    other.load_state_dict(rec.state_dict())
    assert other.max_len == rec.max_len and other.length.tolist() == [5, 5]
    other.record(torch.randn(2, 2), torch.zeros(2, dtype=torch.long), torch.ones(2))
    other.end_episodes(torch.tensor([True, False]))
    assert other.queue.size.tolist() == [6, 0]
    assert sorted(other.queue.entries(0)[2].tolist()) == [1, 2, 3, 4, 5, 6]
    assert "queue.obs" not in rec.state_dict()
    rec.reset(torch.tensor([False, True]))
    assert rec.length.tolist() == [5, 0]
    rec.reset()
    assert rec.length.tolist() == [0, 0]
    with pytest.raises(ValueError, match="obs must have shape"):
        rec.record(torch.randn(3, 2), torch.zeros(2, dtype=torch.long), torch.ones(2))


# ------------------------------------------------------------------ per-member γ
def test_shaping_reward_per_member_gamma_is_each_members_float_gamma():
    """F with γ [P] (float64 or float32) is bitwise, member by member, F with that member's float γ."""
    gen = torch.Generator().manual_seed(3)
    phi, nxt = torch.randn(4, generator=gen), torch.randn(4, generator=gen)
    term = torch.tensor([False, True, False, False])
    gammas = [1.0, 0.9, 0.99, 0.123456789]
    for g in (torch.tensor(gammas, dtype=torch.float64), torch.tensor(gammas)):
        f = shaping_reward(phi, nxt, g, term)
        assert f.dtype == torch.float32
        for k, gk in enumerate(gammas):
            assert torch.equal(f[k:k + 1], shaping_reward(phi[k:k + 1], nxt[k:k + 1], gk, term[k:k + 1]))


def sorted_entries(queue, m):
    """Member m's valid entries as a sorted list of exact tuples (the storage order is unspecified)."""
    obs, act, q, src = queue.entries(m)
    return sorted(zip(q.tolist(), act.tolist(), map(tuple, obs.tolist()), src.tolist(), strict=True))


def test_recorder_per_member_gamma_equals_single_recorders():
    """Members with γ = 1 (float64 cumulative sum), 0.9, 0.5 and 0.999 (doubling scan) in one recorder
    give each queue bitwise the q values of a recorder with that member's float γ; the episodes are
    long (up to 300 steps) and the rewards have ±2^60 spikes, so that float64 sums round and the
    sum and the scan give different q."""
    gammas = [1.0, 0.9, 1.0, 0.5, 0.999]
    P, C, d = len(gammas), 4000, 2
    big_q = ExperienceQueue(C, d, population=P)
    big = IntrospectionRecorder(big_q, torch.tensor(gammas, dtype=torch.float64), max_len=16, obs_dim=d)
    small_q = [ExperienceQueue(C, d, population=1) for _ in gammas]
    smalls = [IntrospectionRecorder(q, g, max_len=16, obs_dim=d) for q, g in zip(small_q, gammas, strict=True)]
    assert isinstance(big.gamma, torch.Tensor) and smalls[0].gamma == 1.0
    rng = np.random.default_rng(4)
    left = rng.integers(1, 300, P)
    for _ in range(1500):
        obs = torch.from_numpy(rng.normal(size=(P, d)).astype(np.float32))
        act = torch.from_numpy(rng.integers(0, 3, P))
        spike = np.where(rng.random(P) < 0.5, 2.0**60, -(2.0**60))  # float64 sums lose small rewards
        rew = torch.from_numpy(np.where(rng.random(P) < 0.2, spike, rng.random(P)).astype(np.float32))
        big.record(obs, act, rew)
        left -= 1
        done = left == 0
        big.end_episodes(torch.from_numpy(done))
        for m, s in enumerate(smalls):
            s.record(obs[m:m + 1], act[m:m + 1], rew[m:m + 1])
            s.end_episodes(torch.from_numpy(done[m:m + 1]))
        left[done] = rng.integers(1, 300, int(done.sum()))
    for m in range(P):
        assert big_q.size[m] > 500
        assert sorted_entries(big_q, m) == sorted_entries(small_q[m], 0), m


def test_recorder_gamma_errors_and_shared_values():
    queue = ExperienceQueue(5, 2, population=3)
    assert IntrospectionRecorder(queue, [0.9, 0.9, 0.9], max_len=4).gamma == 0.9  # shared: the float path
    with pytest.raises(ValueError, match=r"\[P=3\]"):
        IntrospectionRecorder(queue, [0.9, 1.0], max_len=4)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        IntrospectionRecorder(queue, [0.9, 1.5, 1.0], max_len=4)
    with pytest.raises(ValueError, match="float64"):
        IntrospectionRecorder(queue, torch.tensor([0.9, 0.5, 1.0]), max_len=4)
