"""QueuePotential (eq. 4) and DemonstrationPotential (Brys et al. eq. 2) vs numpy brute force."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from introspective_dqn.core.potential import DemonstrationPotential, QueuePotential
from introspective_dqn.core.queue import ExperienceQueue
from introspective_dqn.core.similarity import GaussianSimilarity

SIGMA = np.array([0.8, 1.5, 0.6])


def g_np(s, t):
    v = (np.asarray(s, dtype=np.float64) - np.asarray(t, dtype=np.float64)) / SIGMA
    return float(np.exp(-0.5 * v @ v))


def brute_queue(queue: ExperienceQueue, obs, action, rho, mode):
    P, B = action.shape
    out = np.zeros((P, B))
    for p in range(P):
        eo, ea, eq, _ = (t.numpy() for t in queue.entries(p))
        r = rho[p] if np.ndim(rho) else rho
        for b in range(B):
            cands = [
                (g_np(obs[p, b], eo[i]), float(eq[i]))
                for i in range(len(ea))
                if ea[i] == action[p, b]
            ]
            if not cands:
                continue
            if mode == "max_product":
                out[p, b] = r * max(g * q for g, q in cands)
            else:
                g, q = max(cands, key=lambda c: c[0])  # first max, like storage-order argmax
                out[p, b] = r * g * q
    return out


def brute_demo(dobs, dact, obs, action, rho):
    P, B = action.shape
    out = np.zeros((P, B))
    for p in range(P):
        do = dobs if dobs.ndim == 2 else dobs[p]
        da = dact if dact.ndim == 1 else dact[p]
        for b in range(B):
            gs = [g_np(obs[p, b], do[i]) for i in range(len(da)) if da[i] == action[p, b]]
            out[p, b] = rho * max(gs) if gs else 0.0
    return out


def filled_queue(P=3, C=12, n=(12, 5, 0), seed=0):
    gen = torch.Generator().manual_seed(seed)
    queue = ExperienceQueue(C, 3, population=P)
    N = max(n)
    obs = torch.randn(P, N, 3, generator=gen)
    action = torch.randint(0, 3, (P, N), generator=gen)
    q = torch.randn(P, N, generator=gen) * 5  # mixed signs
    mask = torch.arange(N)[None] < torch.tensor(n)[:, None]
    queue.insert(obs, action, q, mask=mask)
    return queue


@pytest.mark.parametrize("mode", ["max_product", "nearest"])
@pytest.mark.parametrize("max_elements", [1 << 20, 7])
def test_queue_potential_matches_bruteforce(mode, max_elements):
    queue = filled_queue()
    assert queue.size.tolist() == [12, 5, 0]
    pot = QueuePotential(
        queue,
        GaussianSimilarity(sigma=torch.tensor(SIGMA)),
        rho=0.2,
        mode=mode,
        max_elements=max_elements,
    )
    gen = torch.Generator().manual_seed(1)
    obs = torch.randn(3, 6, 3, generator=gen)
    action = torch.randint(0, 4, (3, 6), generator=gen)  # action 3 never stored
    got = pot.phi(obs, action)
    want = brute_queue(queue, obs.numpy(), action.numpy(), 0.2, mode)
    assert got.shape == (3, 6)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-4, atol=1e-6)
    assert (got[2] == 0).all()  # empty member
    assert (got[action == 3] == 0).all()  # no matching action
    np.testing.assert_allclose(pot(obs, action).numpy(), got.numpy())


def test_negative_q_is_literal_max_of_products():
    # near entry q=-10 (g~1), far entry q=-1 (g~0): the literal max picks the far one (~0)
    queue = ExperienceQueue(4, 3)
    obs = torch.tensor([[[0.0, 0.0, 0.0], [5.0, 5.0, 5.0]]])
    queue.insert(obs, torch.zeros(1, 2, dtype=torch.long), torch.tensor([[-10.0, -1.0]]))
    sim = GaussianSimilarity(sigma=torch.tensor(SIGMA))
    x, a = torch.zeros(1, 1, 3), torch.zeros(1, 1, dtype=torch.long)
    far = g_np([0, 0, 0], [5, 5, 5]) * -1.0
    np.testing.assert_allclose(
        QueuePotential(queue, sim, 1.0).phi(x, a).item(), far, rtol=1e-4, atol=1e-12
    )
    np.testing.assert_allclose(
        QueuePotential(queue, sim, 1.0, mode="nearest").phi(x, a).item(), -10.0, rtol=1e-5
    )


def test_rho_runtime_float_and_tensor():
    queue = filled_queue()
    pot = QueuePotential(queue, GaussianSimilarity(sigma=torch.tensor(SIGMA)), rho=1.0)
    obs, action = torch.randn(3, 4, 3), torch.randint(0, 3, (3, 4))
    base = pot.phi(obs, action)
    pot.rho = 0.5
    assert pot.rho.shape == (3,) and pot.rho.dtype == torch.float32  # always each member's, [P]
    np.testing.assert_allclose(pot.phi(obs, action).numpy(), 0.5 * base.numpy(), rtol=1e-6)
    pot.rho = torch.tensor([1.0, 2.0, 3.0])
    np.testing.assert_allclose(
        pot.phi(obs, action).numpy(), base.numpy() * np.array([[1.0], [2.0], [3.0]]), rtol=1e-6
    )
    with pytest.raises(ValueError, match="rho"):
        pot.rho = torch.ones(2)


def test_cache_follows_queue_changes():
    queue = ExperienceQueue(5, 3)
    pot = QueuePotential(queue, GaussianSimilarity(sigma=1.0), rho=1.0)
    x, a = torch.zeros(1, 1, 3), torch.zeros(1, 1, dtype=torch.long)
    assert pot.phi(x, a).item() == 0.0
    queue.insert(torch.zeros(1, 1, 3), torch.zeros(1, 1, dtype=torch.long), torch.tensor([[2.0]]))
    assert pot.phi(x, a).item() == pytest.approx(2.0)
    queue.clear()
    assert pot.phi(x, a).item() == 0.0


def test_query_errors():
    pot = QueuePotential(filled_queue(), GaussianSimilarity(sigma=1.0))
    with pytest.raises(ValueError, match="obs must have shape"):
        pot.phi(torch.zeros(2, 1, 3), torch.zeros(2, 1, dtype=torch.long))
    with pytest.raises(ValueError, match="action must have shape"):
        pot.phi(torch.zeros(3, 1, 3), torch.zeros(3, 2, dtype=torch.long))
    with pytest.raises(ValueError, match="integer"):
        pot.phi(torch.zeros(3, 1, 3), torch.zeros(3, 1))
    with pytest.raises(ValueError, match="mode"):
        QueuePotential(filled_queue(), GaussianSimilarity(sigma=1.0), mode="min")


@pytest.mark.parametrize("max_elements", [1 << 20, 5])
def test_demonstration_potential_shared_and_per_member(max_elements):
    rng = np.random.default_rng(4)
    sim = GaussianSimilarity(sigma=torch.tensor(SIGMA))
    dobs = rng.normal(size=(9, 3)).astype(np.float32)
    dact = rng.integers(0, 2, size=9)
    obs = rng.normal(size=(4, 5, 3)).astype(np.float32)
    action = rng.integers(0, 3, size=(4, 5))  # action 2 never demonstrated
    pot = DemonstrationPotential(
        torch.from_numpy(dobs), torch.from_numpy(dact), sim, rho=0.7, max_elements=max_elements
    )
    assert pot.obs.shape == (1, 9, 3)  # broadcast, not copied P times
    got = pot.phi(torch.from_numpy(obs), torch.from_numpy(action))
    np.testing.assert_allclose(
        got.numpy(), brute_demo(dobs, dact, obs, action, 0.7), rtol=1e-4, atol=1e-6
    )
    assert (got.numpy()[action == 2] == 0).all()
    pobs = rng.normal(size=(4, 9, 3)).astype(np.float32)
    pact = rng.integers(0, 2, size=(4, 9))
    pot_p = DemonstrationPotential(
        torch.from_numpy(pobs), torch.from_numpy(pact), sim, max_elements=max_elements
    )
    got_p = pot_p(torch.from_numpy(obs), torch.from_numpy(action))
    np.testing.assert_allclose(
        got_p.numpy(), brute_demo(pobs, pact, obs, action, 1.0), rtol=1e-4, atol=1e-6
    )
    with pytest.raises(ValueError, match="P=4"):
        pot_p(torch.zeros(2, 1, 3), torch.zeros(2, 1, dtype=torch.long))


def test_incremental_key_preparation_matches_a_fresh_potential():
    """After an insert that changes a few members, only their cached keys are re-prepared."""
    g = torch.Generator().manual_seed(3)
    P, C, d = 4, 16, 3
    queue = ExperienceQueue(C, d, population=P)
    sim = GaussianSimilarity(sigma=torch.tensor([0.5, 1.0, 2.0]))
    pot = QueuePotential(queue, sim, rho=0.5)
    obs = torch.randn(P, 5, d, generator=g)
    act = torch.randint(0, 2, (P, 5), generator=g)
    queue.insert(torch.randn(P, C, d, generator=g), torch.randint(0, 2, (P, C), generator=g),
                 torch.rand(P, C, generator=g))
    pot.phi(obs, act)  # fills the cache
    for new_actions in (2, 3):  # 2: same action set (incremental), 3: a new action (full)
        mask = torch.zeros(P, 6, dtype=torch.bool)
        mask[1] = True
        mask[3, :2] = True
        queue.insert(torch.randn(P, 6, d, generator=g), torch.randint(0, new_actions, (P, 6), generator=g),
                     torch.rand(P, 6, generator=g) + 0.5, mask=mask)
        assert queue.last_change[1].tolist() == [1, 3]
        act = torch.randint(0, new_actions, (P, 5), generator=g)
        fresh = QueuePotential(queue, sim, rho=0.5)
        torch.testing.assert_close(pot.phi(obs, act), fresh.phi(obs, act), rtol=0, atol=0)


# ------------------------------------------------ the log-domain fast path (max_product, q >= 0)
def nonnegative_queue(P=3, C=12, n=(12, 5, 0), seed=0, zero_q=True):
    gen = torch.Generator().manual_seed(seed)
    queue = ExperienceQueue(C, 3, population=P)
    N = max(n)
    q = torch.rand(P, N, generator=gen) * 50
    if zero_q:
        q[0, :3] = 0.0  # q = 0 entries: log 0 = -inf, their product g * q = 0
    mask = torch.arange(N)[None] < torch.tensor(n)[:, None]
    queue.insert(torch.randn(P, N, 3, generator=gen), torch.randint(0, 3, (P, N), generator=gen), q, mask=mask)
    return queue


@pytest.mark.parametrize("cov", [False, True])
def test_fast_path_matches_bruteforce(cov):
    queue = nonnegative_queue()
    if cov:
        a = np.random.default_rng(1).normal(size=(3, 3)) * 0.3
        full = np.diag(SIGMA**2) + a @ a.T
        sim = GaussianSimilarity(cov=torch.tensor(full))
        inv = np.linalg.inv(full)

        def g(s, t):
            v = np.asarray(s, np.float64) - np.asarray(t, np.float64)
            return float(np.exp(-0.5 * v @ inv @ v))
    else:
        sim, g = GaussianSimilarity(sigma=torch.tensor(SIGMA)), g_np
    pot = QueuePotential(queue, sim, rho=torch.tensor([0.2, 1.0, 3.0]))
    gen = torch.Generator().manual_seed(2)
    obs = torch.randn(3, 6, 3, generator=gen)
    action = torch.randint(-1, 5, (3, 6), generator=gen)  # -1, 3, 4: no entry has them
    got = pot.phi(obs, action)
    assert pot._fast is not None, "q >= 0 with max_product must take the fast path"
    want = np.zeros((3, 6))
    rho = [0.2, 1.0, 3.0]
    for p in range(3):
        eo, ea, eq, _ = (t.numpy() for t in queue.entries(p))
        for b in range(6):
            prods = [g(obs[p, b].numpy(), eo[i]) * eq[i] for i in range(len(ea)) if ea[i] == action[p, b]]
            want[p, b] = rho[p] * max(prods) if prods else 0.0
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-4, atol=1e-6)
    assert (got[2] == 0).all() and (got[(action < 0) | (action >= 3)] == 0).all()
    # the masked kernel (log_domain=False) agrees
    slow = QueuePotential(queue, sim, rho=torch.tensor(rho), log_domain=False)
    np.testing.assert_allclose(slow.phi(obs, action).numpy(), got.numpy(), rtol=1e-5, atol=1e-6)
    assert slow._fast is None


def test_fast_path_falls_back_when_a_negative_q_arrives():
    queue = nonnegative_queue(zero_q=False)
    sim = GaussianSimilarity(sigma=torch.tensor(SIGMA))
    pot = QueuePotential(queue, sim, rho=0.5)
    obs, act = torch.randn(3, 4, 3), torch.randint(0, 3, (3, 4))
    pot.phi(obs, act)
    assert pot._fast is not None
    mask = torch.zeros(3, 2, dtype=torch.bool)
    mask[1] = True
    queue.insert(torch.randn(3, 2, 3), torch.zeros(3, 2, dtype=torch.long), torch.tensor([[0.0, 0], [-5, 9], [0, 0]]),
                 mask=mask)
    got = pot.phi(obs, act)
    assert pot._fast is None  # mixed signs: the general kernel, where eq. 4 is the literal max of products
    np.testing.assert_allclose(got.numpy(), brute_queue(queue, obs.numpy(), act.numpy(), 0.5, "max_product"),
                               rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("mode", ["max_product", "nearest"])
def test_phi_rows_equals_phi_of_those_members(mode):
    queue = nonnegative_queue(P=5, n=(12, 5, 0, 7, 12))
    pot = QueuePotential(queue, GaussianSimilarity(sigma=torch.tensor(SIGMA)), rho=torch.rand(5) + 0.1, mode=mode)
    obs, act = torch.randn(5, 2, 3), torch.randint(0, 3, (5, 2))
    rows = torch.tensor([3, 0, 2])
    torch.testing.assert_close(pot.phi_rows(rows, obs[rows], act[rows]), pot.phi(obs, act)[rows])


def test_cached_keys_follow_many_merges_exactly():
    """The log-domain keys are rewritten at the slots each FILTER merge writes (only offered items are computed):
    after inserts that evict, mask, tie and cover all or some members, Φ equals a fresh potential's."""
    g = torch.Generator().manual_seed(9)
    P, C, d = 3, 10, 3
    queue = ExperienceQueue(C, d, population=P)
    sim = GaussianSimilarity(sigma=torch.tensor(SIGMA))
    pot = QueuePotential(queue, sim, rho=0.3)
    obs, act = torch.randn(P, 4, d, generator=g), torch.randint(0, 2, (P, 4), generator=g)
    queue.insert(torch.randn(P, 6, d, generator=g), torch.randint(0, 2, (P, 6), generator=g), torch.rand(P, 6, generator=g))
    for step in range(12):
        pot.phi(obs, act)  # the cache is current before each insert
        N = int(torch.randint(1, 8, (1,), generator=g))
        mask = torch.rand(P, N, generator=g) < (1.0 if step % 3 == 0 else 0.6)  # all members, or some
        qv = torch.randint(0, 4, (P, N), generator=g).float()  # ties, and zeros (log 0 = -inf)
        queue.insert(torch.randn(P, N, d, generator=g), torch.randint(0, 2, (P, N), generator=g), qv, mask=mask)
        assert queue.last_merge is not None and queue.last_merge[0] == queue.version
        fresh = QueuePotential(queue, sim, rho=0.3)
        torch.testing.assert_close(pot.phi(obs, act), fresh.phi(obs, act), rtol=0, atol=0)
    assert (queue.size == C).all()  # evictions happened


@pytest.mark.parametrize("max_elements", [7, 1 << 20])
def test_fast_path_chunked_over_capacity_agrees(max_elements):
    queue = nonnegative_queue(P=3, C=40, n=(40, 17, 0))
    sim = GaussianSimilarity(sigma=torch.tensor(SIGMA))
    obs, act = torch.randn(3, 5, 3), torch.randint(0, 3, (3, 5))
    got = QueuePotential(queue, sim, rho=0.7, max_elements=max_elements).phi(obs, act)  # 7: chunks of 1 entry
    want = QueuePotential(queue, sim, rho=0.7, log_domain=False).phi(obs, act)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)


def test_fast_path_ignores_entries_with_negative_actions_like_the_kernel():
    """An entry whose action is negative matches no query, on the fast path as in the masked kernel,
    whether it arrives in the first fill or in a later merge."""
    queue = ExperienceQueue(8, 3, population=2)
    sim = GaussianSimilarity(sigma=torch.tensor(SIGMA))
    pot = QueuePotential(queue, sim, rho=0.5)
    slow = QueuePotential(queue, sim, rho=0.5, log_domain=False)
    obs, act = torch.randn(2, 4, 3), torch.tensor([[0, 1, 0, 1], [1, 1, 0, 0]])
    queue.insert(torch.randn(2, 3, 3), torch.tensor([[-1, 0, 1], [1, -2, 0]]), torch.rand(2, 3) + 1)
    torch.testing.assert_close(pot.phi(obs, act), slow.phi(obs, act), rtol=1e-5, atol=1e-7)
    queue.insert(torch.randn(2, 2, 3), torch.tensor([[-1, -1], [0, -3]]), torch.rand(2, 2) + 5)
    torch.testing.assert_close(pot.phi(obs, act), slow.phi(obs, act), rtol=1e-5, atol=1e-7)


# ------------------------------------------------------------------ per-member sigma
SIGMAS = torch.tensor([[0.8, 1.5, 0.6], [0.3, 0.4, 2.0], [1.0, 1.0, 1.0], [2.5, 0.7, 0.9]])


@pytest.mark.parametrize("mode,log_domain,max_elements", [("max_product", True, 1 << 20), ("max_product", True, 7),
                                                          ("max_product", False, 1 << 20), ("nearest", True, 1 << 20)])
def test_per_member_sigma_potential_is_each_members_own_potential(mode, log_domain, max_elements):
    """Eq. 4 with one σ (and ρ) per member: member k's Φ and phi_rows are bitwise those of a one-member
    potential with σ_k and ρ_k, through merges into all or some members (the incrementally updated
    keys: the fast path's written slots, the kernel's re-prepared members) — fast path, kernel, nearest."""
    g = torch.Generator().manual_seed(11)
    P, C, d = 4, 10, 3
    rho = torch.tensor([0.2, 0.5, 1.0, 0.05])
    big_q = ExperienceQueue(C, d, population=P)
    big = QueuePotential(big_q, GaussianSimilarity(sigma=SIGMAS), rho=rho, mode=mode, log_domain=log_domain,
                         max_elements=max_elements, n_actions=2)
    small_q = [ExperienceQueue(C, d, population=1) for _ in range(P)]
    smalls = [QueuePotential(small_q[k], GaussianSimilarity(sigma=SIGMAS[k]), rho=float(rho[k]), mode=mode,
                             log_domain=log_domain, max_elements=max_elements, n_actions=2) for k in range(P)]
    rows = torch.tensor([3, 0])
    for step in range(10):
        N = int(torch.randint(1, 8, (1,), generator=g))
        mask = torch.rand(P, N, generator=g) < (1.0 if step % 3 == 0 else 0.5)
        items = (torch.randn(P, N, d, generator=g), torch.randint(0, 2, (P, N), generator=g),
                 torch.rand(P, N, generator=g) * 10)
        big_q.insert(*items, mask=mask)
        for k in range(P):
            small_q[k].insert(*(t[k:k + 1] for t in items), mask=mask[k:k + 1])
        obs, act = torch.randn(P, 3, d, generator=g), torch.randint(0, 2, (P, 3), generator=g)
        phi, phi_rows = big.phi(obs, act), big.phi_rows(rows, obs[rows], act[rows])
        assert (big._fast is not None) == (log_domain and mode == "max_product")
        for k in range(P):
            assert torch.equal(phi[k:k + 1], smalls[k].phi(obs[k:k + 1], act[k:k + 1])), (step, k)
        assert torch.equal(phi_rows, phi[rows])
    assert (phi != 0).all() and (big_q.size == C).all()


def test_per_member_sigma_demonstration_potential():
    """Brys et al.'s eq. 2 over shared demonstrations with one σ per member: member k is bitwise a
    one-member potential with σ_k (phi and phi_rows); the keys are whitened per member."""
    g = torch.Generator().manual_seed(12)
    dobs, dact = torch.randn(9, 3, generator=g), torch.randint(0, 2, (9,), generator=g)
    pot = DemonstrationPotential(dobs, dact, GaussianSimilarity(sigma=SIGMAS), rho=0.7)
    obs, act = torch.randn(4, 5, 3, generator=g), torch.randint(0, 2, (4, 5), generator=g)
    phi = pot.phi(obs, act)
    for k in range(4):
        one = DemonstrationPotential(dobs, dact, GaussianSimilarity(sigma=SIGMAS[k]), rho=0.7)
        assert torch.equal(phi[k:k + 1], one.phi(obs[k:k + 1], act[k:k + 1]))
    rows = torch.tensor([2, 1])
    assert torch.equal(pot.phi_rows(rows, obs[rows], act[rows]), phi[rows])


def test_per_member_sigma_must_match_the_population():
    with pytest.raises(ValueError, match="4 members, the population is 3"):
        QueuePotential(ExperienceQueue(5, 3, population=3), GaussianSimilarity(sigma=SIGMAS))
    with pytest.raises(ValueError, match="4 members, the population is 2"):
        DemonstrationPotential(torch.zeros(2, 5, 3), torch.zeros(2, 5, dtype=torch.long), GaussianSimilarity(sigma=SIGMAS))


@pytest.mark.parametrize("log_domain", [True, False])
def test_q_range_normalisation_divides_each_members_phi_by_its_queue_q_range(log_domain):
    """shaping.normalize=q_range: Φ / (max q − min q) of the member's own valid entries; a member
    with one entry divides by |q|; an empty queue stays 0 (the scale ablation)."""
    queue = nonnegative_queue(P=4, n=(12, 5, 0, 1), zero_q=False)
    sim = GaussianSimilarity(sigma=torch.tensor(SIGMA))
    plain = QueuePotential(queue, sim, rho=0.3, log_domain=log_domain)
    norm = QueuePotential(queue, sim, rho=0.3, log_domain=log_domain, normalize="q_range")
    obs, act = torch.randn(4, 6, 3), torch.randint(0, 3, (4, 6))
    expect = []
    for p in range(4):
        q = queue.entries(p)[2]
        span = float(q.max() - q.min()) if len(q) > 1 else (float(q.abs().max()) if len(q) else 1.0)
        expect.append(plain.phi(obs, act)[p] / span)
    torch.testing.assert_close(norm.phi(obs, act), torch.stack(expect))
    rows = torch.tensor([3, 0])
    torch.testing.assert_close(norm.phi_rows(rows, obs[rows], act[rows]), norm.phi(obs, act)[rows])
    queue.insert(torch.randn(4, 2, 3), torch.randint(0, 3, (4, 2)), torch.full((4, 2), 500.0))  # the range follows the queue
    q1 = queue.entries(1)[2]
    torch.testing.assert_close(norm.phi(obs, act)[1], plain.phi(obs, act)[1] / float(q1.max() - q1.min()))
    with pytest.raises(ValueError, match="normalize"):
        QueuePotential(queue, sim, normalize="max")


@pytest.mark.parametrize("max_elements", [1 << 20, 11])
def test_traced_queries_follow_merges_like_fresh_queries(max_elements):
    """phi_rows_update (the batch shaping's later rounds): after each merge -- evicting, masked,
    tied, of some members or none -- the traced Φ of the same queries equals a fresh phi_rows;
    rows whose maximiser may have been overwritten, and a queue changed twice, are queried afresh,
    the others over the merge's entries only."""
    g = torch.Generator().manual_seed(3)
    P, C, d = 4, 10, 3
    queue = ExperienceQueue(C, d, population=P)
    sim = GaussianSimilarity(sigma=torch.tensor(SIGMA))
    pot = QueuePotential(queue, sim, rho=torch.tensor([0.3, 0.5, 1.0, 2.0]), n_actions=2, max_elements=max_elements)
    full_passes = []
    fast_max = pot._fast_max
    step = -1
    pot._fast_max = lambda keys, x1: full_passes.append((step, keys.shape[0])) or fast_max(keys, x1)
    queue.insert(torch.randn(P, 6, d, generator=g), torch.randint(0, 2, (P, 6), generator=g), torch.rand(P, 6, generator=g))
    obs, act = torch.randn(P, 5, d, generator=g), torch.randint(0, 2, (P, 5), generator=g)
    phi, trace = pot.phi_traced(obs, act)
    torch.testing.assert_close(phi, QueuePotential(queue, sim, rho=pot.rho, n_actions=2).phi(obs, act))
    full_passes.clear()
    for step in range(16):
        N = int(torch.randint(1, 8, (1,), generator=g))
        mask = torch.rand(P, N, generator=g) < (1.0 if step % 3 == 0 else 0.5)
        qv = torch.randint(0, 4, (P, N), generator=g).float() * (3.0 if step > 8 else 1.0)  # later: evict maximisers
        queue.insert(torch.randn(P, N, d, generator=g), torch.randint(0, 2, (P, N), generator=g), qv, mask=mask)
        if step == 5:  # two changes since the trace: a fresh query
            queue.insert(torch.randn(P, 1, d, generator=g), torch.zeros(P, 1, dtype=torch.long), torch.ones(P, 1))
        rows = torch.tensor([2, 0, 3]) if step % 2 else torch.arange(P)
        got, part = pot.phi_rows_update(rows, obs[rows], act[rows], trace.rows(rows))
        fresh = QueuePotential(queue, sim, rho=pot.rho, n_actions=2)
        torch.testing.assert_close(got, fresh.phi_rows(rows, obs[rows], act[rows]), rtol=1e-6, atol=1e-7)
        trace = trace.put(rows, part)
    stale = [n for at, n in full_passes if at != 5]  # step 5's queue changed twice: all rows afresh
    assert [n for at, n in full_passes if at == 5] == [3]  # its 3 rows, in one fresh pass
    assert 0 < sum(stale) < 15 * 3  # some rows whose maximiser was overwritten went afresh, most did not
