"""Tile coding and the linear Q over active tiles (paper §4.1: "tile coding ... with 16 10×10 tilings").

A *coder* maps observations ``[..., d]`` to the indices of their active binary
features ``[..., n_active]``; :class:`LinearQ` holds one weight per (feature,
action) per population member, so Q(s, a) = Σ_{i active} w[a, i].

* :class:`TileCoder` — uniform grids of ``bins`` cells per dimension, each
  displaced by the *asymmetric* offsets of Miller & Glanz (Sutton & Barto 2018,
  §9.5.4): tiling j is shifted by j·(2i+1)/n_tilings of a cell in its i-th
  dimension.  Two layouts (``qfunction.layout``, docs/deviations.md):

  - ``grid`` — ``n_tilings`` d-dimensional grids (the paper's "16 10×10
    tilings" read as 16 grids of 10 per dimension over all 4 variables);
  - ``pairs`` — for each of the d(d−1)/2 variable pairs (i < k, in
    lexicographic order), ``n_tilings`` 2-D grids of ``bins × bins`` over that
    pair ("16 10×10 tilings" read literally as 2-D tilings, 16 per pair):
    n_active = n_tilings · d(d−1)/2.

  Observations are clipped to ``[low, high]`` first, so an out-of-range state
  activates the edge tiles.  Each tiling owns ``(bins+1)**k`` cells (k = d or
  2; the extra one holds the displaced edge), and an optional ``hash_size``
  folds every (tiling, cell) into a fixed table, bounding memory whatever d is.
* :class:`OneHotCoder` — one active feature per observation dimension for
  integer-valued observations (the Mario features): the linear Q is then a
  table per feature value.

Everything is one batch of tensor ops over the leading dims; nothing loops over
tilings, pairs or members (the pairs layout gathers each tiling's two
dimensions with one precomputed index tensor).

:class:`LinearQ` starts every Q(s, a) at ``init`` (Alg. 1 line 2 prints 0, the
default; ``qfunction.init`` gives an optimistic start): every weight is
``init / n_active``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import torch
from torch import nn

_HASH_PRIMES = (1, 2654435761, 805459861, 3674653429, 2097192037, 1434869437, 2165219737)


class TileCoder(nn.Module):
    """Asymmetrically offset uniform tilings over a box.

    Args:
        low, high: the box (length-d sequences) mapped onto each grid.
        n_tilings: number of tilings per grid group (``grid``: in all, = active
            features per state; ``pairs``: per variable pair).
        bins: cells per dimension in each tiling.
        hash_size: if given, fold indices into ``[0, hash_size)``.
        layout: ``grid`` (d-dimensional tilings) or ``pairs`` (2-D tilings over
            every pair of dimensions).
    """

    LAYOUTS = ("grid", "pairs")

    def __init__(
        self,
        low: Sequence[float],
        high: Sequence[float],
        n_tilings: int = 16,
        bins: int = 10,
        hash_size: int | None = None,
        device: torch.device | str | None = None,
        layout: str = "grid",
    ):
        super().__init__()
        low_t = torch.as_tensor(low, dtype=torch.float32, device=device)
        high_t = torch.as_tensor(high, dtype=torch.float32, device=device)
        if low_t.ndim != 1 or low_t.shape != high_t.shape:
            raise ValueError("low and high must be 1-D sequences of the same length")
        if not bool((high_t > low_t).all()):
            raise ValueError("every high must exceed its low")
        if n_tilings < 1 or bins < 1:
            raise ValueError(f"n_tilings and bins must be >= 1, got {n_tilings}, {bins}")
        if hash_size is not None and hash_size < 1:
            raise ValueError(f"hash_size must be >= 1 or None, got {hash_size}")
        if layout not in self.LAYOUTS:
            raise ValueError(f"layout must be one of {self.LAYOUTS}, got {layout!r}")
        d = low_t.numel()
        if layout == "pairs" and d < 2:
            raise ValueError("layout='pairs' needs at least 2 dimensions")
        self.obs_dim, self.n_tilings, self.bins, self.hash_size = d, n_tilings, bins, hash_size
        self.layout = layout
        self.register_buffer("low", low_t)
        self.register_buffer("scale", bins / (high_t - low_t))
        # k: dimensions per tiling; T: tilings in all. Tiling t = group·n_tilings + j is the
        # j-th offset copy of its group's grid (grid: one group over all d dims; pairs: one
        # group per variable pair, over that pair's two dims).
        if layout == "grid":
            k = d
            self.register_buffer("dims", None)
            j = torch.arange(n_tilings, dtype=torch.float64)[:, None]
        else:
            k = 2
            pairs = torch.tensor(list(itertools.combinations(range(d), 2)), dtype=torch.int64)
            self.register_buffer("dims", pairs.repeat_interleave(n_tilings, 0).to(device))  # [T, 2]
            j = torch.arange(n_tilings, dtype=torch.float64).repeat(len(pairs))[:, None]
        disp = torch.arange(1, 2 * k, 2, dtype=torch.float64)[None, :]  # 1, 3, 5, ...
        self.register_buffer("offsets", torch.remainder(j * disp / n_tilings, 1.0).float())
        T = self.offsets.shape[0]
        side = bins + 1
        self.cells_per_tiling = side**k
        if hash_size is None:
            strides = torch.tensor([side**i for i in range(k)], dtype=torch.int64)
            base = torch.arange(T, dtype=torch.int64) * self.cells_per_tiling
        else:
            primes = [_HASH_PRIMES[i % len(_HASH_PRIMES)] * (i // len(_HASH_PRIMES) + 1) for i in range(k)]
            strides = torch.tensor(primes, dtype=torch.int64)
            base = torch.arange(T, dtype=torch.int64) * 2246822519
        self.register_buffer("strides", strides.to(device))
        self.register_buffer("base", base.to(device))
        self.register_buffer("strides_f", strides.float().to(device))
        self.register_buffer("base_f", base.double().to(device))
        self.register_buffer("neg_low_scaled", -low_t * self.scale)

    @classmethod
    def from_config(cls, env_cfg, q_cfg, device: torch.device | str | None = None) -> TileCoder:
        """The coder of ``qfunction=tile`` (``q_cfg``: TileConfig) over ``env.tile_low/tile_high``."""
        return cls(env_cfg.tile_low, env_cfg.tile_high, q_cfg.n_tilings, q_cfg.bins, q_cfg.hash_size,
                   device=device, layout=q_cfg.layout)

    @property
    def n_active(self) -> int:
        return self.offsets.shape[0]

    @property
    def n_features(self) -> int:
        return self.hash_size if self.hash_size is not None else self.n_active * self.cells_per_tiling

    def forward(self, obs: torch.Tensor, base: torch.Tensor | None = None) -> torch.Tensor:
        """Active tile indices ``[..., n_active]`` (int64) of ``obs [..., d]``.

        ``base`` (broadcastable to the output) is added to every index, e.g. a
        per-member offset into a stacked weight table.
        """
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(f"obs has {obs.shape[-1]} dims, the coder expects {self.obs_dim}")
        scaled = torch.addcmul(self.neg_low_scaled, obs, self.scale).clamp_(0.0, float(self.bins))
        if self.dims is None:
            coords = (scaled.unsqueeze(-2) + self.offsets).floor_()  # [..., T, d]
        else:
            coords = (scaled[..., self.dims] + self.offsets).floor_()  # [..., T, 2]
        if self.hash_size is None:
            # one matmul instead of mul + sum; exact while indices stay below 2**24 (float32)
            if base is not None and base.is_floating_point():
                return (coords @ self.strides_f).add_(base).long()
            idx = (coords.double() @ self.strides_f.double()).add_(self.base_f).long()
        else:
            idx = torch.remainder((coords.long() * self.strides).sum(-1) + self.base, self.hash_size)
        return idx if base is None else idx + base


class OneHotCoder(nn.Module):
    """One active feature per dimension of an integer-valued observation.

    Dimension i with integer range ``[low_i, high_i]`` owns ``high_i − low_i + 1``
    consecutive features; values are rounded and clipped into the range.
    """

    def __init__(self, low: Sequence[int], high: Sequence[int], device: torch.device | str | None = None):
        super().__init__()
        low_t = torch.as_tensor(low, dtype=torch.int64, device=device)
        high_t = torch.as_tensor(high, dtype=torch.int64, device=device)
        if low_t.ndim != 1 or low_t.shape != high_t.shape or not bool((high_t >= low_t).all()):
            raise ValueError("low/high must be 1-D, equal length, with high >= low")
        sizes = high_t - low_t + 1
        self.obs_dim = low_t.numel()
        self._n_features = int(sizes.sum())
        self.register_buffer("low_i", low_t)
        self.register_buffer("high_i", high_t)
        self.register_buffer("base", torch.cumsum(sizes, 0) - sizes)

    @property
    def n_active(self) -> int:
        return self.obs_dim

    @property
    def n_features(self) -> int:
        return self._n_features

    def forward(self, obs: torch.Tensor, base: torch.Tensor | None = None) -> torch.Tensor:
        v = torch.round(obs).to(torch.int64)
        v = torch.minimum(torch.maximum(v, self.low_i), self.high_i)
        idx = v - self.low_i + self.base
        return idx if base is None else idx + base


class LinearQ(nn.Module):
    """Q(s, ·) = Σ over active features of w[member, feature, ·] (one weight table per member).

    ``weight`` is ``[P, F, A]`` — feature-major, so the active rows of a state
    give every action's value in one gather — zero-initialised as in Alg. 1
    line 2, or with every weight at ``init / n_active`` so that Q₀(s, a) = init
    for every state and action (exact when init / n_active and its multiples
    are exact in float32, e.g. n_active a power of 2).  :meth:`features` returns *member-global* feature indices
    (``member · F + feature``) so that learners index ``weight.view(P·F, A)``
    directly, with no per-member offset arithmetic on the hot path.
    """

    def __init__(self, coder: nn.Module, n_actions: int, population: int = 1, device=None, init: float = 0.0):
        super().__init__()
        if population < 1:
            raise ValueError(f"population must be >= 1, got {population}")
        if not math.isfinite(init):
            raise ValueError(f"init must be finite, got {init}")
        self.coder = coder
        self.n_actions, self.population, self.n_features = n_actions, population, coder.n_features
        shape = (population, coder.n_features, n_actions)
        w0 = torch.zeros(shape, device=device) if init == 0.0 else torch.full(shape, init / coder.n_active, device=device)
        self.weight = nn.Parameter(w0, requires_grad=False)
        # derived from the population size alone: never saved nor loaded (a checkpoint of another
        # population size, or a population rebuilt for fewer members, keeps its own)
        self.register_buffer("member_base", torch.arange(population, device=device)[:, None] * coder.n_features,
                             persistent=False)
        # Tile coders can add a float base inside their matmul (one op less per step) when every
        # member-global index is exact in float32 (< 2**24): member offset + tiling offset.
        if isinstance(coder, TileCoder) and coder.hash_size is None and population * coder.n_features < 2**24:
            self.register_buffer("_fast_base", (self.member_base + coder.base[None, :]).float(), persistent=False)
        else:
            self._fast_base = None

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):  # type: ignore[override]
        for name in ("member_base", "_fast_base"):  # saved by checkpoints written before they were derived
            state_dict.pop(prefix + name, None)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @property
    def n_active(self) -> int:
        return self.coder.n_active

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs [P, d]`` → member-global active feature indices ``[P, T]``
        (``[P, B, d]`` → ``[P, B, T]``)."""
        if obs.ndim == 2 and self._fast_base is not None:
            return self.coder(obs, self._fast_base)
        base = self.member_base if obs.ndim == 2 else self.member_base[:, :, None]
        return self.coder(obs, base)

    def values(self, gidx: torch.Tensor) -> torch.Tensor:
        """Member-global indices ``[P, T]`` → ``[P, A]`` (or ``[P, B, T]`` → ``[P, B, A]``)."""
        rows = self.weight.view(-1, self.n_actions).index_select(0, gidx.reshape(-1))
        return rows.view(*gidx.shape, self.n_actions).sum(-2)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.values(self.features(obs))
