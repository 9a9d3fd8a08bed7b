"""GaussianSimilarity (eq. 1) vs numpy brute force."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from introspective_dqn.similarity import GaussianSimilarity, Similarity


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
