"""Embedding similarity (cached queue embeddings, refresh on target sync) and tile similarity."""

import copy

import pytest
import torch

from introspective_dqn.core.potential import EmbeddingQueuePotential, QueuePotential
from introspective_dqn.core.queue import ExperienceQueue
from introspective_dqn.core.similarity import (
    MEDIAN_POINTS,
    EmbeddingSimilarity,
    GaussianSimilarity,
    TileSimilarity,
    median_bandwidth,
)
from introspective_dqn.qfunctions.mlp import make_mlp_qnet
from introspective_dqn.qfunctions.tile import TileCoder


def setup(bandwidth=None):
    torch.manual_seed(0)
    trunk = make_mlp_qnet(4, 2, [16, 8])[0].module
    snap = copy.deepcopy(trunk).requires_grad_(False)
    sim = EmbeddingSimilarity(snap, bandwidth=bandwidth)
    q = ExperienceQueue(64, 4, 1)
    q.insert(torch.randn(1, 40, 4), torch.randint(0, 2, (1, 40)), torch.rand(1, 40))
    return trunk, snap, sim, q, EmbeddingQueuePotential(q, sim, rho=1.0)


def test_cache_only_refreshes_on_refresh_and_matches_fresh_forward():
    trunk, snap, sim, q, pot = setup()
    pot.phi(torch.randn(1, 3, 4), torch.zeros(1, 3, dtype=torch.long))
    torch.testing.assert_close(pot.embeddings(), trunk(q.obs))
    assert pot.n_full_embeds == 1
    with torch.no_grad():  # the online net moves (gradient steps between syncs)
        for p in trunk.parameters():
            p.add_(0.5)
    h_before = pot.embeddings().clone()
    pot.phi(torch.randn(1, 3, 4), torch.zeros(1, 3, dtype=torch.long))
    torch.testing.assert_close(pot.embeddings(), h_before)  # not refreshed between syncs
    assert not torch.allclose(trunk(q.obs), h_before)
    snap.load_state_dict(trunk.state_dict())  # the sync
    sim.refresh()
    torch.testing.assert_close(pot.embeddings(), trunk(q.obs))  # fresh forward right after a refresh
    assert pot.n_full_embeds == 2 and sim.n_refreshes == 1


def test_new_entries_embedded_incrementally_with_the_snapshot():
    trunk, snap, sim, q, pot = setup()
    pot.embeddings()
    q.insert(torch.randn(1, 30, 4), torch.randint(0, 2, (1, 30)), torch.rand(1, 30) + 0.5)  # evicts 6, adds 30
    h = pot.embeddings()
    assert pot.n_full_embeds == 1 and pot.n_new_embeds == 30
    torch.testing.assert_close(h[q.valid], snap(q.obs)[q.valid])


def test_phi_equals_plain_queue_potential_with_the_same_similarity():
    trunk, snap, sim, q, pot = setup(bandwidth=0.7)
    x, a = torch.randn(1, 5, 4), torch.randint(0, 2, (1, 5))
    ref = QueuePotential(q, EmbeddingSimilarity(snap, bandwidth=0.7), rho=1.0)
    torch.testing.assert_close(pot.phi(x, a), ref.phi(x, a))
    h, hq = snap(x), snap(q.obs)
    g = torch.exp(-torch.cdist(h, hq) ** 2 / (2 * 0.7 ** 2))
    w = torch.where(q.action[:, None, :] == a[..., None], g * q.q[:, None, :], -torch.inf).amax(-1)
    torch.testing.assert_close(pot.phi(x, a), w, atol=1e-5, rtol=1e-4)


def test_median_heuristic():
    h = torch.tensor([[[0.0, 0.0], [3.0, 4.0], [6.0, 8.0], [9.0, 9.0]]])
    valid = torch.tensor([[True, True, True, False]])
    torch.testing.assert_close(median_bandwidth(h, valid), torch.tensor([5.0]))  # distances 5, 10, 5
    trunk, snap, sim, q, pot = setup()
    pot.embeddings()
    torch.testing.assert_close(sim.bw, median_bandwidth(snap(q.obs), q.valid))


def test_median_heuristic_over_the_best_ranked_entries_of_a_large_queue():
    """A queue holding more than MEDIAN_POINTS entries: the bandwidth is the median over its
    MEDIAN_POINTS highest-q entries (FILTER's order), not over the first slots."""
    torch.manual_seed(1)
    trunk = make_mlp_qnet(4, 2, [16, 8])[0].module.requires_grad_(False)
    sim = EmbeddingSimilarity(trunk)
    n = 3 * MEDIAN_POINTS
    q = ExperienceQueue(n, 4, 2)
    # member 1's best entries lie far from the rest: their median distance differs from slot order's
    obs = torch.randn(2, n, 4)
    qv = torch.rand(2, n)
    obs[1] = torch.where(qv[1, :, None] > 2 / 3, obs[1] * 5.0, obs[1])
    q.insert(obs, torch.randint(0, 2, (2, n)), qv)
    EmbeddingQueuePotential(q, sim).embeddings()
    best = q.q.argsort(dim=1, descending=True)[:, :MEDIAN_POINTS]
    h = trunk(q.obs)
    want = median_bandwidth(h.gather(1, best[..., None].expand(2, MEDIAN_POINTS, h.shape[-1])))
    torch.testing.assert_close(sim.bw, want)
    assert not torch.allclose(want, median_bandwidth(h))  # the slots' first rows give another one


def test_tile_similarity_is_fraction_of_shared_tiles():
    coder = TileCoder([-1.0, -1.0], [1.0, 1.0], n_tilings=8, bins=4)
    sim = TileSimilarity(coder)
    x, y = torch.rand(2, 3, 2) * 2 - 1, torch.rand(2, 5, 2) * 2 - 1
    g = sim(x, y)
    ix, iy = coder(x), coder(y)
    for p in range(2):
        for b in range(3):
            for c in range(5):
                want = len(set(ix[p, b].tolist()) & set(iy[p, c].tolist())) / 8
                assert abs(float(g[p, b, c]) - want) < 1e-6
    assert torch.all(sim(y, y).diagonal(dim1=1, dim2=2) == 1)


def test_gaussian_similarity_unchanged_by_version_key():
    q = ExperienceQueue(8, 2, 1)
    q.insert(torch.zeros(1, 2, 2), torch.zeros(1, 2, dtype=torch.long), torch.ones(1, 2))
    pot = QueuePotential(q, GaussianSimilarity(sigma=1.0))
    assert float(pot.phi(torch.zeros(1, 1, 2), torch.zeros(1, 1, dtype=torch.long))) == 1.0


def test_embedding_log_domain_path_matches_the_masked_kernel():
    trunk, snap, sim, q, pot = setup()
    slow = EmbeddingQueuePotential(q, sim, rho=1.0, log_domain=False)  # the masked kernel
    obs, act = torch.randn(1, 5, 4), torch.randint(0, 3, (1, 5))  # action 2: no entry has it
    got = pot.phi(obs, act)
    assert pot._fast is not None and slow._prepared_fast() is None
    torch.testing.assert_close(got, slow.phi(obs, act), rtol=1e-5, atol=1e-7)
    assert (got[act == 2] == 0).all() and (got[act < 2] > 0).all()
    q.insert(torch.randn(1, 5, 4), torch.zeros(1, 5, dtype=torch.long), torch.rand(1, 5) + 2)  # the queue moves on
    torch.testing.assert_close(pot.phi(obs, act), slow.phi(obs, act), rtol=1e-5, atol=1e-7)


def test_incremental_embeddings_and_keys_follow_merges_per_member():
    """P members with their own embedding nets: after merges touching some members, the cached
    embeddings equal a fresh forward pass and Φ equals a fresh potential's, embedding only the
    written entries."""
    torch.manual_seed(1)
    P, C, d = 3, 10, 4
    weight = torch.randn(P, d, 6)

    def embed(x):  # [P, N, d] -> [P, N, 6], one net per member
        return torch.tanh(torch.bmm(x, weight))

    sim = EmbeddingSimilarity(embed, bandwidth=0.8)
    q = ExperienceQueue(C, d, P)
    pot = EmbeddingQueuePotential(q, sim, rho=torch.tensor([0.5, 1.0, 2.0]), n_actions=2)
    q.insert(torch.randn(P, 8, d), torch.randint(0, 2, (P, 8)), torch.rand(P, 8))
    obs, act = torch.randn(P, 4, d), torch.randint(0, 2, (P, 4))
    pot.phi(obs, act)
    new = 0
    for step in range(6):
        mask = torch.rand(P, 5) < (0.3 if step % 2 else 0.9)
        q.insert(torch.randn(P, 5, d), torch.randint(0, 2, (P, 5)), torch.rand(P, 5) * 2, mask=mask)
        new += q.last_merge[1].numel()
        got = pot.phi(obs, act)
        torch.testing.assert_close(pot.embeddings()[q.valid], embed(q.obs)[q.valid])
        fresh = EmbeddingQueuePotential(q, sim, rho=torch.tensor([0.5, 1.0, 2.0]))
        torch.testing.assert_close(got, fresh.phi(obs, act), rtol=1e-5, atol=1e-7)
    assert pot.n_full_embeds == 1 and pot.n_new_embeds == new


def test_incremental_embeddings_with_rows_in_any_order():
    """``insert_rows`` with members in descending order: each write still gets its own member's net."""
    torch.manual_seed(2)
    P, C, d = 3, 12, 4
    weight = torch.randn(P, d, 5)

    def embed(x):
        return torch.tanh(torch.bmm(x, weight))

    sim = EmbeddingSimilarity(embed, bandwidth=1.0)
    q = ExperienceQueue(C, d, P)
    pot = EmbeddingQueuePotential(q, sim, rho=1.0)
    q.insert(torch.randn(P, 4, d), torch.randint(0, 2, (P, 4)), torch.rand(P, 4))
    pot.embeddings()
    rows = torch.tensor([2, 1, 0])
    q.insert_rows(rows, torch.randn(3, 3, d), torch.randint(0, 2, (3, 3)), torch.rand(3, 3) + 1,
                  torch.tensor([[True, True, True], [True, True, False], [True, True, True]]))
    torch.testing.assert_close(pot.embeddings()[q.valid], embed(q.obs)[q.valid])
    assert pot.n_full_embeds == 1


def test_phi_rows_embeds_each_rows_own_member():
    """phi_rows of some members equals phi's rows for them (each row embedded by its own
    member's net and scaled by its own bandwidth), with the fast and the masked kernels; an
    embedding function without ``member=`` is refused in one line."""
    torch.manual_seed(2)
    P, C, d = 4, 12, 4
    weight = torch.randn(P, d, 6)

    def embed(x, member=None):
        w = weight if member is None else weight[member]
        return torch.tanh(torch.bmm(x, w))

    q = ExperienceQueue(C, d, P)
    q.insert(torch.randn(P, 10, d), torch.randint(0, 2, (P, 10)), torch.rand(P, 10) + 0.5)
    obs, act = torch.randn(P, 5, d), torch.randint(0, 2, (P, 5))
    rows = torch.tensor([3, 1])
    for log_domain in (True, False):
        sim = EmbeddingSimilarity(embed)  # median bandwidth: one per member
        pot = EmbeddingQueuePotential(q, sim, rho=torch.tensor([0.5, 1.0, 2.0, 4.0]), n_actions=2,
                                      log_domain=log_domain)
        full = pot.phi(obs, act)
        got = pot.phi_rows(rows, obs[rows], act[rows])
        torch.testing.assert_close(got, full[rows], rtol=1e-5, atol=1e-6)
        assert (got > 0).any()
    plain = EmbeddingQueuePotential(q, EmbeddingSimilarity(lambda x: torch.tanh(torch.bmm(x, weight))), rho=1.0)
    plain.phi(obs, act)
    with pytest.raises(ValueError, match="member="):
        plain.phi_rows(rows, obs[rows], act[rows])


def test_bandwidth_scale_multiplies_the_median_heuristic_only():
    trunk, snap, sim, q, pot = setup()
    scaled = EmbeddingSimilarity(snap, bandwidth_scale=2.5)
    EmbeddingQueuePotential(q, scaled, rho=1.0).embeddings()
    torch.testing.assert_close(scaled.bw, 2.5 * median_bandwidth(snap(q.obs), q.valid))
    fixed = EmbeddingSimilarity(snap, bandwidth=0.7, bandwidth_scale=2.5)  # a fixed bandwidth is taken as given
    EmbeddingQueuePotential(q, fixed, rho=1.0).embeddings()
    torch.testing.assert_close(fixed.bw, torch.tensor([0.7]))
    with pytest.raises(ValueError, match="bandwidth_scale"):
        EmbeddingSimilarity(snap, bandwidth_scale=0.0)
