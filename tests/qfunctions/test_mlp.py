"""TensorDict Q-networks: the MLP exposes its penultimate layer under "embed"; the tile head sums tiles."""

import torch
from tensordict import TensorDict

from introspective_dqn.qfunctions.mlp import make_mlp_qnet, make_tile_qnet
from introspective_dqn.qfunctions.tile import TileCoder


def test_mlp_embed_is_penultimate_and_head_reads_it():
    torch.manual_seed(0)
    net = make_mlp_qnet(4, 2, [16, 8])
    td = net(TensorDict({"observation": torch.randn(5, 4)}, batch_size=[5]))
    assert td["embed"].shape == (5, 8) and td["action_value"].shape == (5, 2)
    assert (td["embed"] >= 0).all()  # ReLU activations
    head = net[1].module
    torch.testing.assert_close(td["action_value"], head(td["embed"]))
    # the head reads "embed": changing it changes the output
    td2 = net[1](TensorDict({"embed": torch.zeros(5, 8)}, batch_size=[5]))
    torch.testing.assert_close(td2["action_value"], head.bias.expand(5, 2))


def test_tile_qnet_is_sum_of_active_tile_weights():
    coder = TileCoder([-1.0] * 4, [1.0] * 4, n_tilings=4, bins=3)
    net = make_tile_qnet(coder, 2)
    obs = torch.rand(3, 4) * 2 - 1
    assert torch.all(net(TensorDict({"observation": obs}, [3]))["action_value"] == 0)  # zero init
    w = net[1].module.bag.weight
    with torch.no_grad():
        w.copy_(torch.randn_like(w))
    td = net(TensorDict({"observation": obs}, [3]))
    idx = coder(obs)
    torch.testing.assert_close(td["action_value"], w[idx].sum(-2))
    assert td["tile_idx"].shape == (3, 4)
