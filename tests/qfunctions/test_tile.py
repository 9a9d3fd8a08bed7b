"""Tile coding (paper §4.1): active-tile counts, generalisation, clipping, hashing, linear Q."""

import numpy as np
import pytest
import torch

from introspective_dqn.envs.cartpole import CARTPOLE_TILE_BOUNDS
from introspective_dqn.qfunctions.tile import LinearQ, OneHotCoder, TileCoder

LOW, HIGH = CARTPOLE_TILE_BOUNDS


def test_every_state_activates_one_tile_per_tiling():
    coder = TileCoder(LOW, HIGH, n_tilings=16, bins=10)
    obs = torch.rand(5, 100, 4) * 8 - 4  # in and out of range
    idx = coder(obs)
    assert idx.shape == (5, 100, 16)
    per_tiling = coder.cells_per_tiling
    tiling_of = idx // per_tiling
    assert torch.equal(tiling_of, torch.arange(16).expand_as(idx))  # one tile in each tiling
    assert int(idx.min()) >= 0 and int(idx.max()) < coder.n_features


def test_nearby_states_share_most_tiles_far_states_none():
    coder = TileCoder(LOW, HIGH, n_tilings=16, bins=10)
    s = torch.tensor([0.1, 0.2, 0.01, -0.3])
    width = (torch.tensor(HIGH) - torch.tensor(LOW)) / 10
    near = s + 0.05 * width
    far = s + 3.0 * width
    shared = lambda a, b: len(set(coder(a).tolist()) & set(coder(b).tolist()))  # noqa: E731
    assert shared(s, s) == 16
    assert shared(s, near) >= 12
    assert shared(s, far) == 0


def test_out_of_range_states_clip_to_the_edge():
    coder = TileCoder(LOW, HIGH, n_tilings=16, bins=10)
    edge = torch.tensor(HIGH)
    beyond = edge * 5
    assert torch.equal(coder(edge), coder(beyond))
    assert torch.equal(coder(torch.tensor(LOW)), coder(torch.tensor(LOW) * 3))


def test_asymmetric_offsets():
    coder = TileCoder(LOW, HIGH, n_tilings=16, bins=10)
    off = coder.offsets
    # tiling j, dim i is displaced by j * (2i + 1) / 16 cells (mod 1)
    assert off[1].tolist() == pytest.approx([1 / 16, 3 / 16, 5 / 16, 7 / 16])
    assert off[3, 3].item() == pytest.approx((3 * 7 / 16) % 1)


def test_hashing_bounds_memory():
    coder = TileCoder(LOW, HIGH, n_tilings=16, bins=10, hash_size=4096)
    idx = coder(torch.rand(1000, 4) * 4 - 2)
    assert coder.n_features == 4096
    assert int(idx.max()) < 4096 and int(idx.min()) >= 0
    assert idx.shape == (1000, 16)


def test_linear_q_is_sum_over_active_tiles():
    coder = TileCoder(LOW, HIGH, n_tilings=8, bins=4)
    q = LinearQ(coder, n_actions=2, population=3)
    q.weight.data.normal_()
    obs = torch.randn(3, 4) * 0.5
    got = q(obs)
    local = coder(obs)
    for p in range(3):
        ref = q.weight[p, local[p]].sum(0)
        torch.testing.assert_close(got[p], ref)
    batched = q(obs[:, None].expand(3, 5, 4).contiguous())
    torch.testing.assert_close(batched[:, 0], got)


def test_one_hot_coder():
    coder = OneHotCoder([0, -1, -10], [1, 1, 11])
    idx = coder(torch.tensor([[1.0, -1.0, 11.0], [0.0, 1.0, 50.0]]))
    assert coder.n_features == 2 + 3 + 22
    assert idx.tolist() == [[1, 2, 5 + 21], [0, 4, 5 + 21]]
    assert np.all(np.diff(idx.numpy(), axis=1) > 0)
