"""Q-networks as TensorDict modules for the TorchRL learners (not in the paper).

Both builders return a :class:`tensordict.nn.TensorDictSequential` that reads
``"observation"`` and writes ``"action_value"`` ``[..., A]``:

* :func:`make_mlp_qnet` — the CleanRL CartPole Q-network (obs → 120 → 84 → A,
  ReLU).  The **penultimate activations** ``h(s)`` (the 84 ReLU units) are
  written under ``"embed"`` and the linear head reads from ``"embed"``, so the
  embedding similarity (:class:`introspective_dqn.core.similarity.EmbeddingSimilarity`)
  can use exactly what the head sees.
* :func:`make_tile_qnet` — the linear Q over tile features of
  :class:`introspective_dqn.qfunctions.tile.TileCoder`: ``"tile_idx"`` holds the
  active tiles and an ``EmbeddingBag(mode="sum")`` head sums their weights
  (zero-initialised, as Alg. 1 line 2).  ``α/n_tilings`` normalisation is left to
  the optimiser's learning rate.

:func:`mlp_trunk_and_head` gives the bare ``nn.Module`` parts (used by the
functional, population-batched neural Q(λ)).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn

from introspective_dqn.qfunctions.tile import TileCoder

OBS_KEY = "observation"
EMBED_KEY = "embed"
TILE_KEY = "tile_idx"
VALUE_KEY = "action_value"


def mlp_trunk_and_head(obs_dim: int, n_actions: int, hidden: Sequence[int] = (120, 84)) -> tuple[nn.Module, nn.Module]:
    """``trunk: obs [..., d] -> h [..., hidden[-1]]`` (ReLU after every layer) and ``head: h -> Q [..., A]``."""
    if len(hidden) < 1:
        raise ValueError("hidden needs at least one layer (the embedding)")
    layers: list[nn.Module] = []
    width = obs_dim
    for h in hidden:
        layers += [nn.Linear(width, int(h)), nn.ReLU()]
        width = int(h)
    return nn.Sequential(*layers), nn.Linear(width, n_actions)


class MLPQ(nn.Module):
    """``trunk`` then ``head`` as one module: ``forward(obs) -> Q``; ``embed(obs) -> h``."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: Sequence[int] = (120, 84)):
        super().__init__()
        self.trunk, self.head = mlp_trunk_and_head(obs_dim, n_actions, hidden)

    def embed(self, obs: torch.Tensor) -> torch.Tensor:
        return self.trunk(obs)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(obs))


def make_mlp_qnet(obs_dim: int, n_actions: int, hidden: Sequence[int] = (120, 84)) -> TensorDictSequential:
    """``observation -> embed -> action_value``; ``qnet[0]`` is the trunk module (the embedding)."""
    trunk, head = mlp_trunk_and_head(obs_dim, n_actions, hidden)
    return TensorDictSequential(
        TensorDictModule(trunk, in_keys=[OBS_KEY], out_keys=[EMBED_KEY]),
        TensorDictModule(head, in_keys=[EMBED_KEY], out_keys=[VALUE_KEY]),
    )


class TileFeatures(nn.Module):
    """``obs [..., d] -> active tile indices [..., n_tilings]`` (a :class:`TileCoder`, no grad)."""

    def __init__(self, coder: TileCoder):
        super().__init__()
        self.coder = coder

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.coder(obs)


class TileHead(nn.Module):
    """Linear Q over active tiles: ``Q(s, ·) = Σ_{i active} W[i, ·]`` via ``EmbeddingBag(mode="sum")``."""

    def __init__(self, n_features: int, n_actions: int):
        super().__init__()
        self.bag = nn.EmbeddingBag(n_features, n_actions, mode="sum")
        nn.init.zeros_(self.bag.weight)

    def forward(self, idx: torch.Tensor) -> torch.Tensor:
        lead = idx.shape[:-1]
        out = self.bag(idx.reshape(-1, idx.shape[-1]))
        return out.view(*lead, out.shape[-1])


def make_tile_qnet(coder: TileCoder, n_actions: int) -> TensorDictSequential:
    """``observation -> tile_idx -> action_value`` (linear Q over tile features)."""
    return TensorDictSequential(
        TensorDictModule(TileFeatures(coder), in_keys=[OBS_KEY], out_keys=[TILE_KEY]),
        TensorDictModule(TileHead(coder.n_features, n_actions), in_keys=[TILE_KEY], out_keys=[VALUE_KEY]),
    )
