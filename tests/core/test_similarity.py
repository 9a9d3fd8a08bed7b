"""GaussianSimilarity (eq. 1) vs numpy brute force."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from introspective_dqn.core.similarity import GaussianSimilarity, Similarity


def brute(x: np.ndarray, y: np.ndarray, prec: np.ndarray) -> np.ndarray:
    P, B, _ = x.shape
    C = y.shape[1]
    out = np.zeros((P, B, C))
    for p in range(P):
        for b in range(B):
            for c in range(C):
                v = x[p, b].astype(np.float64) - y[p, c]
                out[p, b, c] = np.exp(-0.5 * v @ prec @ v)
    return out


def random_spd(rng: np.random.Generator, d: int) -> np.ndarray:
    a = rng.normal(size=(d, d))
    return a @ a.T + 0.1 * np.eye(d)


def test_diagonal_sigma_matches_bruteforce():
    rng = np.random.default_rng(0)
    d = 4
    sigma = rng.uniform(0.3, 2.0, size=d)
    x = rng.normal(size=(3, 5, d)).astype(np.float32)
    y = rng.normal(size=(3, 7, d)).astype(np.float32)
    sim = GaussianSimilarity(sigma=torch.tensor(sigma))
    got = sim(torch.from_numpy(x), torch.from_numpy(y))
    assert got.shape == (3, 5, 7)
    np.testing.assert_allclose(
        got.numpy(), brute(x, y, np.diag(1 / sigma**2)), rtol=1e-4, atol=1e-6
    )
    np.testing.assert_allclose(sim.g(torch.from_numpy(x), torch.from_numpy(y)).numpy(), got.numpy())


def test_scalar_sigma_any_dim():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(2, 3, 6)).astype(np.float32)
    y = rng.normal(size=(2, 4, 6)).astype(np.float32)
    got = GaussianSimilarity(sigma=0.7)(torch.from_numpy(x), torch.from_numpy(y))
    np.testing.assert_allclose(got.numpy(), brute(x, y, np.eye(6) / 0.49), rtol=1e-4, atol=1e-6)


def test_full_cov_uses_inverse():
    rng = np.random.default_rng(2)
    d = 3
    cov = random_spd(rng, d)
    x = rng.normal(size=(2, 4, d)).astype(np.float32)
    y = rng.normal(size=(2, 6, d)).astype(np.float32)
    got = GaussianSimilarity(cov=torch.tensor(cov))(
        torch.from_numpy(x), torch.from_numpy(y)
    ).numpy()
    np.testing.assert_allclose(got, brute(x, y, np.linalg.inv(cov)), rtol=1e-4, atol=1e-6)
    # a kernel that multiplied by Sigma instead of Sigma^-1 would give this:
    wrong = brute(x, y, cov)
    assert np.abs(got - wrong).max() > 1e-2


def test_inverse_on_a_hand_example():
    # Sigma = diag(4, 1/4): a unit step along dim 0 has Mahalanobis^2 = 1/4, along dim 1 it is 4
    sim = GaussianSimilarity(cov=torch.diag(torch.tensor([4.0, 0.25])))
    x = torch.zeros(1, 1, 2)
    y = torch.tensor([[[1.0, 0.0], [0.0, 1.0]]])
    np.testing.assert_allclose(sim(x, y)[0, 0].numpy(), [np.exp(-0.125), np.exp(-2.0)], rtol=1e-6)
    sim_d = GaussianSimilarity(sigma=torch.tensor([2.0, 0.5]))
    np.testing.assert_allclose(sim_d(x, y).numpy(), sim(x, y).numpy(), rtol=1e-6)


def test_shared_keys_broadcast_and_self_similarity():
    rng = np.random.default_rng(3)
    sim = GaussianSimilarity(sigma=torch.tensor([0.5, 1.0, 2.0]))
    x = torch.from_numpy(rng.normal(size=(4, 2, 3)).astype(np.float32))
    y = torch.from_numpy(rng.normal(size=(5, 3)).astype(np.float32))
    shared = sim(x, y)
    expanded = sim(x, y[None].expand(4, 5, 3))
    np.testing.assert_allclose(shared.numpy(), expanded.numpy(), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(sim(x, y[None]).numpy(), shared.numpy(), rtol=1e-6, atol=1e-7)
    self_sim = sim(x, x)
    np.testing.assert_allclose(torch.diagonal(self_sim, dim1=1, dim2=2).numpy(), 1.0, rtol=1e-5)
    assert float(self_sim.max()) <= 1.0 and float(self_sim.min()) >= 0.0


def test_prepare_keys_protocol_slices_on_last_dim():
    sim = GaussianSimilarity(sigma=1.0)
    assert isinstance(sim, Similarity)
    y = torch.randn(2, 10, 3)
    x = torch.randn(2, 4, 3)
    keys = sim.prepare_keys(y)
    assert all(k.shape[-1] == 10 for k in keys)
    part = sim.from_keys(x, tuple(k[..., 3:7] for k in keys))
    np.testing.assert_allclose(part.numpy(), sim(x, y)[:, :, 3:7].numpy(), rtol=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({}, "exactly one"),
        ({"sigma": 1.0, "cov": torch.eye(2)}, "exactly one"),
        ({"sigma": 0.0}, "> 0"),
        ({"sigma": torch.tensor([1.0, -1.0])}, "> 0"),
        ({"sigma": float("nan")}, "finite"),
        ({"cov": torch.tensor([[1.0, 0.5], [0.0, 1.0]])}, "symmetric"),
        ({"cov": torch.tensor([[1.0, 2.0], [2.0, 1.0]])}, "positive definite"),
        ({"cov": torch.ones(2, 3)}, "square"),
    ],
)
def test_constructor_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GaussianSimilarity(**kwargs)


def test_call_errors():
    sim = GaussianSimilarity(sigma=torch.ones(3))
    with pytest.raises(ValueError, match="dim 3"):
        sim(torch.zeros(1, 2, 4), torch.zeros(1, 2, 4))
    with pytest.raises(ValueError, match="d="):
        sim(torch.zeros(1, 2, 3), torch.zeros(1, 2, 4))
    with pytest.raises(ValueError, match="population"):
        sim(torch.zeros(2, 2, 3), torch.zeros(3, 2, 3))


def test_far_keys_underflow_to_exact_zero():
    sim = GaussianSimilarity(sigma=0.01)
    x = torch.zeros(1, 1, 2)
    y = torch.tensor([[[0.0, 0.0], [0.05, 0.0], [0.13, 0.0], [1.0, 1.0]]])
    g = sim(x, y)[0, 0]
    np.testing.assert_allclose(g[:2].numpy(), [1.0, np.exp(-12.5)], rtol=1e-5)
    assert g[2] == 0.0 and g[3] == 0.0  # exponents -84.5 and -10000: flushed, never denormal
    assert not torch.any((g > 0) & (g < torch.finfo(torch.float32).tiny))


# ------------------------------------------------------------------ per-member sigma
SIGMAS = torch.tensor([[0.5, 1.0, 2.0], [1.5, 0.3, 0.7], [0.9, 0.9, 0.9], [0.2, 3.0, 1.1]])


def test_per_member_sigma_is_each_members_own_similarity():
    """Member k of a [P, d]-sigma similarity is bitwise a similarity with sigma[k]: forward (own and
    shared keys), prepare_keys/from_keys on a member subset, and the log-domain rows and queries."""
    gen = torch.Generator().manual_seed(0)
    P, B, C, d = 4, 5, 9, 3
    sim = GaussianSimilarity(sigma=SIGMAS)
    assert sim.per_member and sim.population == P and sim.obs_dim == d
    ones = [GaussianSimilarity(sigma=SIGMAS[k]) for k in range(P)]
    x, y, shared = torch.randn(P, B, d, generator=gen), torch.randn(P, C, d, generator=gen), torch.randn(C, d)
    g, g_shared = sim(x, y), sim(x, shared)
    for k in range(P):
        assert torch.equal(g[k:k + 1], ones[k](x[k:k + 1], y[k:k + 1]))
        assert torch.equal(g_shared[k:k + 1], ones[k](x[k:k + 1], shared))
    rows = torch.tensor([3, 1])
    sub = sim.from_keys(x[rows], sim.prepare_keys(y[rows], member=rows), member=rows)
    assert torch.equal(sub, g[rows])
    log_w, action = torch.rand(P, C, generator=gen).log(), torch.randint(0, 2, (P, C), generator=gen)
    key_rows = sim.log_key_rows(y, log_w, action, 2)
    q_rows, sq = sim.log_query(x, action[:, :B], 2)
    member = torch.tensor([2, 0, 2])  # entries [S, d], one member each
    entries = sim.log_key_rows(y[member, 0], log_w[member, 0], action[member, 0], 2, member=member)
    sub_q, sub_sq = sim.log_query(x[rows], action[rows, :B], 2, member=rows)
    for k in range(P):
        assert torch.equal(key_rows[k:k + 1], ones[k].log_key_rows(y[k:k + 1], log_w[k:k + 1], action[k:k + 1], 2))
        one_q, one_sq = ones[k].log_query(x[k:k + 1], action[k:k + 1, :B], 2)
        assert torch.equal(q_rows[k:k + 1], one_q) and torch.equal(sq[k:k + 1], one_sq)
    for s, k in enumerate(member.tolist()):
        assert torch.equal(entries[s], ones[k].log_key_rows(y[k, 0], log_w[k, 0], action[k, 0], 2))
    assert torch.equal(sub_q, q_rows[rows]) and torch.equal(sub_sq, sq[rows])
    # isotropic per member: [P, 1]
    iso = GaussianSimilarity(sigma=SIGMAS[:, :1])
    assert iso.obs_dim is None and torch.equal(iso(x, y)[1:2], GaussianSimilarity(sigma=SIGMAS[1, 0])(x[1:2], y[1:2]))


def test_per_member_sigma_errors():
    sim = GaussianSimilarity(sigma=SIGMAS)
    with pytest.raises(ValueError, match="member="):
        sim.whiten_(torch.zeros(5, 3))  # [S, d] entries need their members
    with pytest.raises(ValueError, match="3 members for a sigma of 4"):
        sim(torch.zeros(3, 2, 3), torch.zeros(3, 4, 3))
    with pytest.raises(ValueError, match="sigma must be"):
        GaussianSimilarity(sigma=torch.ones(2, 3, 4))
