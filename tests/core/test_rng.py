"""Counter-based per-member random streams."""

import torch

from introspective_dqn.core import rng


def test_uniform_range_and_moments():
    keys = rng.member_keys(torch.arange(8))
    u = torch.cat([rng.uniform(keys, c, 16) for c in range(200)], 1)
    assert float(u.min()) >= 0.0 and float(u.max()) < 1.0
    assert abs(float(u.mean()) - 0.5) < 0.01
    assert abs(float(u.var()) - 1 / 12) < 0.005
    # members get different streams
    assert not torch.equal(u[0], u[1])


def test_grid_equals_single_draws_and_population_independence():
    keys = rng.member_keys(torch.tensor([3, 7, 11]))
    grid = rng.uniform_grid(keys, torch.arange(5, 15), 4)
    for i, c in enumerate(range(5, 15)):
        assert torch.equal(grid[:, i], rng.uniform(keys, c, 4))
    alone = rng.uniform(rng.member_keys(torch.tensor([7])), 9, 4)
    assert torch.equal(alone[0], rng.uniform(keys, 9, 4)[1])
