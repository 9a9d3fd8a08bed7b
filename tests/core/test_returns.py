"""monte_carlo_returns (eq. 3) vs a plain numpy loop."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from introspective_dqn.core.returns import monte_carlo_returns


def ref_returns(r: np.ndarray, gamma: float, length: int | None = None) -> np.ndarray:
    T = r.shape[-1] if length is None else length
    out = np.zeros(r.shape[-1], dtype=np.float64)
    acc = 0.0
    for t in reversed(range(T)):
        acc = float(r[t]) + gamma * acc
        out[t] = acc
    return out


@pytest.mark.parametrize("gamma", [0.0, 0.5, 0.9, 0.99, 1.0])
@pytest.mark.parametrize("T", [1, 2, 3, 7, 64, 129])
def test_matches_numpy_loop_batched(gamma, T):
    rng = np.random.default_rng(T)
    r = rng.normal(size=(3, 2, T)).astype(np.float32)
    got = monte_carlo_returns(torch.from_numpy(r), gamma)
    assert got.shape == (3, 2, T) and got.dtype == torch.float32
    want = np.stack([[ref_returns(r[i, j], gamma) for j in range(2)] for i in range(3)])
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("gamma", [0.9, 1.0])
def test_padded_lengths_and_mask(gamma):
    rng = np.random.default_rng(0)
    T = 50
    r = rng.normal(size=(4, T))
    lengths = np.array([50, 1, 0, 23])
    r_t = torch.from_numpy(r)
    got = monte_carlo_returns(r_t, gamma, lengths=torch.from_numpy(lengths))
    assert got.dtype == torch.float64
    want = np.stack([ref_returns(r[i], gamma, int(lengths[i])) for i in range(4)])
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-12, atol=1e-12)
    assert (got.numpy()[np.arange(T)[None] >= lengths[:, None]] == 0).all()
    mask = torch.arange(T)[None] < torch.from_numpy(lengths)[:, None]
    np.testing.assert_array_equal(monte_carlo_returns(r_t, gamma, mask=mask).numpy(), got.numpy())


def test_long_episode_precision():
    T = 1000
    r = torch.ones(T)
    got = monte_carlo_returns(r, 1.0)
    np.testing.assert_array_equal(got.numpy(), np.arange(T, 0, -1, dtype=np.float32))
    rng = np.random.default_rng(1)
    rr = rng.uniform(-1, 1, size=T).astype(np.float32)
    for gamma in (0.999, 1.0, 0.5):
        np.testing.assert_allclose(
            monte_carlo_returns(torch.from_numpy(rr), gamma).numpy(),
            ref_returns(rr, gamma),
            rtol=1e-6,
            atol=1e-5,
        )


def test_gamma_tensor_per_row_and_integer_rewards():
    r = torch.ones(2, 4, dtype=torch.long)
    got = monte_carlo_returns(r, torch.tensor([1.0, 0.5]))
    assert got.dtype == torch.float32
    np.testing.assert_allclose(got.numpy(), [[4, 3, 2, 1], [1.875, 1.75, 1.5, 1.0]])


def test_errors():
    with pytest.raises(ValueError, match="gamma"):
        monte_carlo_returns(torch.ones(3), 1.5)
    with pytest.raises(ValueError, match="prefix"):
        monte_carlo_returns(torch.ones(3), 0.9, mask=torch.tensor([True, False, True]))
    with pytest.raises(ValueError, match="at most one"):
        monte_carlo_returns(
            torch.ones(3), 0.9, mask=torch.ones(3, dtype=torch.bool), lengths=torch.tensor(3)
        )
    with pytest.raises(ValueError, match="lengths"):
        monte_carlo_returns(torch.ones(2, 3), 0.9, lengths=torch.tensor([1, 4]))
    with pytest.raises(ValueError, match="mask"):
        monte_carlo_returns(torch.ones(2, 3), 0.9, mask=torch.ones(2, 3))


def cancelling_rewards(shape, gen):
    """Rewards in [0, 1) with ±2^60 spikes: float64 sums lose the small rewards that the spikes
    absorb, so a sequential sum and a pairwise scan give different float32 returns."""
    small = torch.rand(shape, generator=gen)
    big = torch.where(torch.rand(shape, generator=gen) < 0.5, 2.0**60, -(2.0**60))
    return torch.where(torch.rand(shape, generator=gen) < 0.2, big, small)


def test_gamma_tensor_rows_are_bitwise_the_float_gamma():
    """One γ per row (γ = 1 included) gives every row bitwise what its float γ gives: the rows with
    γ = 1 take the cumulative sum, not the doubling scan (which rounds differently)."""
    gen = torch.Generator().manual_seed(2)
    r = cancelling_rewards((4, 700), gen)
    lengths = torch.tensor([700, 300, 1, 650])
    gammas = [1.0, 0.95, 1.0, 0.5]
    got = monte_carlo_returns(r, torch.tensor(gammas, dtype=torch.float64), lengths=lengths)
    for k, g in enumerate(gammas):
        assert torch.equal(got[k:k + 1], monte_carlo_returns(r[k:k + 1], g, lengths=lengths[k:k + 1])), k
    from introspective_dqn.core.returns import _doubling_scan

    scan = _doubling_scan(r[:1].double(), 1.0).float()  # what γ = 1 rows would get from the scan
    assert not torch.equal(scan, got[:1])  # so the test tells the two apart
