"""State similarities used by the potentials (paper §2.3 eq. 1, §3.2).

The paper (after Brys et al. 2015) compares a state ``s`` with a stored state
``s^d`` by the unnormalised Gaussian

    g(s, s^d, Sigma) = exp(-1/2 (s - s^d)^T Sigma^-1 (s - s^d))         (eq. 1)

:class:`GaussianSimilarity` implements it batched over the population:
``g(x [P,B,d], y [P,C,d]) -> [P,B,C]``.  Note the *inverse* covariance
``Sigma^-1`` (a public RLfD implementation multiplies by ``Sigma``, which makes
wide kernels narrow and vice versa).

Base protocol (:class:`Similarity`): a similarity maps ``x [P,B,d]`` and keys
``y [P,C,d]`` (or ``[1,C,d]`` / ``[C,d]``, shared by every member) to
``[P,B,C]`` values in ``[0, 1]``.  It is split in two steps so that potentials
can pre-process their (rarely changing) keys once:

* ``prepare_keys(y)`` -> a tuple of tensors whose *last* dim indexes the ``C``
  keys (e.g. whitened keys transposed to ``[P,d,C]`` and their norms ``[P,C]``),
  so that callers can slice it into chunks of keys with
  ``tuple(k[..., a:b] for k in keys)``;
* ``from_keys(x, keys)`` -> ``[P,B,C]``.

``forward(x, y) == from_keys(x, prepare_keys(y))``.  An embedding-space or
tile-overlap similarity only has to implement these two methods.

Per-member parameters.  A similarity whose ``per_member`` is True holds one set of
parameters per population member (:class:`GaussianSimilarity` with a ``[P, d]``
sigma, one σ per member, so that members of different configs share a batch).  Its
methods then take ``member=``: the members that the leading rows of a call belong
to (``[R]`` long), when those are not all P members in order (e.g. a potential's
``phi_rows`` of the members whose episode just started).  Member k's values are
bitwise those of a similarity built with member k's σ alone (the whitening
multiplies by the same float32 ``1/σ``).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

__all__ = ["Similarity", "GaussianSimilarity", "EmbeddingSimilarity", "TileSimilarity", "median_bandwidth",
           "MEDIAN_POINTS"]

#: Exponents below this give g = 0 exactly (avoids float32 denormals, see GaussianSimilarity).
_UNDERFLOW = -80.0
#: Threshold just above exp(_UNDERFLOW) in float32: g <= this becomes 0.
_G_MIN = 1.9e-35


def _check_pair(name: str, x: Tensor, y: Tensor) -> None:
    if not isinstance(x, Tensor) or x.dim() != 3:
        raise ValueError(
            f"{name}: x must have shape [P, B, d], got {getattr(x, 'shape', type(x).__name__)}"
        )
    if not isinstance(y, Tensor) or y.dim() not in (2, 3):
        raise ValueError(
            f"{name}: y must have shape [P, C, d] or [C, d], got {getattr(y, 'shape', type(y).__name__)}"
        )
    if y.shape[-1] != x.shape[-1]:
        raise ValueError(f"{name}: x has d={x.shape[-1]} but y has d={y.shape[-1]}")
    if y.dim() == 3 and y.shape[0] not in (1, x.shape[0]):
        raise ValueError(
            f"{name}: y has population {y.shape[0]}, x has {x.shape[0]} (need equal or 1)"
        )


class Similarity(nn.Module):
    """Base class: ``similarity(x [P,B,d], y [P,C,d] | [1,C,d] | [C,d]) -> [P,B,C]``.

    Subclasses implement :meth:`prepare_keys` and :meth:`from_keys`.  Keys with a
    leading population size of 1 (or none) are shared by all members and must be
    broadcast, never copied P times.

    ``supports_log_domain`` declares the log-domain max-product kernel
    (``log_key_rows`` / ``log_query``, used by
    :class:`~introspective_dqn.core.potential.QueuePotential`'s fast path); False here.
    """

    supports_log_domain: bool = False
    #: one parameter set per member: the methods then take ``member=`` (module docstring)
    per_member: bool = False

    def prepare_keys(self, y: Tensor) -> tuple[Tensor, ...]:  # pragma: no cover - interface
        """Pre-process keys ``[P|1, C, d]``; every returned tensor has ``C`` on its last dim."""
        raise NotImplementedError

    def from_keys(
        self, x: Tensor, keys: tuple[Tensor, ...]
    ) -> Tensor:  # pragma: no cover - interface
        """Similarities ``[P, B, C]`` of queries ``x [P, B, d]`` to prepared keys."""
        raise NotImplementedError

    def forward(self, x: Tensor, y: Tensor) -> Tensor:
        _check_pair(type(self).__name__, x, y)
        return self.from_keys(x, self.prepare_keys(y))

    def g(self, x: Tensor, y: Tensor) -> Tensor:
        """Alias of ``forward`` (the paper's ``g``)."""
        return self(x, y)


class GaussianSimilarity(Similarity):
    """Eq. (1): ``exp(-1/2 (x-y)^T Sigma^-1 (x-y))`` for all pairs of a batch.

    Give exactly one of:

    Args:
        sigma: per-dimension standard deviation (a positive scalar or a ``[d]``
            vector), i.e. ``Sigma = diag(sigma^2)``; or one per member, ``[P, d]``
            (or ``[P, 1]``, isotropic per member): then ``per_member`` is True and
            member k's rows are whitened by its own ``1/sigma[k]`` (module docstring).
        cov: a full symmetric positive-definite ``[d, d]`` covariance ``Sigma``.

    Both sides are whitened (``x / sigma``, or ``x @ L^-T`` with ``Sigma = L L^T``,
    so that ``|W x - W y|^2 = (x-y)^T Sigma^-1 (x-y)``); the exponent
    ``-1/2 |x_w - y_w|^2 = x_w.y_w - |x_w|^2/2 - |y_w|^2/2`` is then ONE batched
    GEMM of augmented vectors ``[x_w, -|x_w|^2/2, 1] . [y_w, 1, -|y_w|^2/2]``
    against keys pre-stored transposed (``[P, d+2, C]``, several times faster
    than ``[P, C, d]`` for B = 1), clamped at ``<= 0`` (distance ``>= 0``).

    Underflow: ``g`` below ``e^-80 ~ 1.8e-35`` is set to exactly 0 (the exponent
    is clamped at -80 before the exp and the result thresholded).  Without this,
    far-away keys produce float32 *denormals*, which make exp and every later op
    10-100x slower on x86 CPUs; the change to any potential is below
    ``2e-35 * |q|``.

    The whitening is fixed at construction (buffers); build a new instance to
    change the bandwidth.
    """

    supports_log_domain = True

    def __init__(self, sigma: float | Tensor | None = None, cov: Tensor | None = None) -> None:
        super().__init__()
        if (sigma is None) == (cov is None):
            raise ValueError(
                "GaussianSimilarity: give exactly one of sigma (std per dimension) or cov (full covariance)"
            )
        self.full = cov is not None
        if sigma is not None:
            s = torch.as_tensor(sigma, dtype=torch.float64)
            if s.dim() > 2 or s.numel() == 0:
                raise ValueError(
                    "GaussianSimilarity: sigma must be a scalar, a [d] vector or [P, d] (one per member), "
                    f"got shape {tuple(s.shape)}"
                )
            if not bool(torch.isfinite(s).all()):
                raise ValueError(f"GaussianSimilarity: sigma must be finite, got {s.tolist()}")
            if not bool((s > 0).all()):
                raise ValueError(f"GaussianSimilarity: sigma must be > 0, got {s.tolist()}")
            self.per_member = s.dim() == 2
            #: members of a per-member sigma (None: one sigma for all)
            self.population: int | None = int(s.shape[0]) if self.per_member else None
            self.obs_dim: int | None = None if s.dim() == 0 or (self.per_member and s.shape[-1] == 1) else int(s.shape[-1])
            self.register_buffer("inv_sigma", (1.0 / s).to(torch.float32))
            self.register_buffer("whiten", None)
            if self.obs_dim is None:
                precision = None
            elif self.per_member:
                precision = torch.diag_embed(1.0 / s**2).to(torch.float32)  # [P, d, d]
            else:
                precision = torch.diag(1.0 / s**2).to(torch.float32)
        else:
            c = torch.as_tensor(cov, dtype=torch.float64)
            if c.dim() != 2 or c.shape[0] != c.shape[1] or c.shape[0] == 0:
                raise ValueError(
                    f"GaussianSimilarity: cov must be a square [d, d] matrix, got shape {tuple(c.shape)}"
                )
            if not bool(torch.isfinite(c).all()):
                raise ValueError("GaussianSimilarity: cov must be finite")
            if not torch.allclose(c, c.T, rtol=1e-6, atol=1e-10):
                raise ValueError("GaussianSimilarity: cov must be symmetric")
            L, info = torch.linalg.cholesky_ex(c)
            if int(info) != 0:
                raise ValueError("GaussianSimilarity: cov must be positive definite")
            eye = torch.eye(c.shape[0], dtype=torch.float64)
            # W = L^-1 so that |W v|^2 = v^T Sigma^-1 v; row vectors: x @ W^T.
            w = torch.linalg.solve_triangular(L, eye, upper=False)
            self.obs_dim = int(c.shape[0])
            self.population = None
            self.register_buffer("inv_sigma", None)
            self.register_buffer("whiten", w.T.contiguous().to(torch.float32))
            precision = torch.cholesky_inverse(L).to(torch.float32)
        #: ``Sigma^-1`` (for inspection; None for a scalar sigma, where it is I / sigma^2;
        #: ``[P, d, d]`` for a per-member sigma).
        self.register_buffer("precision", precision)

    def extra_repr(self) -> str:
        per = f", population={self.population}" if self.per_member else ""
        return f"full={self.full}, obs_dim={self.obs_dim}{per}"

    def whiten_(self, v: Tensor, member: Tensor | None = None) -> Tensor:
        """Map states to the space where eq. (1) is ``exp(-|a-b|^2 / 2)``.

        With a per-member sigma, ``v`` is ``[P|1, ..., d]`` (row k: member k; a leading 1 is
        whitened by every member's sigma, giving ``[P, ..., d]``), or its rows belong to the
        members ``member [R]``: ``v [R, ..., d]``, also ``[S, d]`` (one entry per row)."""
        if self.obs_dim is not None and v.shape[-1] != self.obs_dim:
            raise ValueError(
                f"GaussianSimilarity: expected states of dim {self.obs_dim}, got {v.shape[-1]}"
            )
        v = v.to(torch.float32)
        # .to() is a no-op when the buffers already live on v's device
        if self.whiten is not None:
            return v @ self.whiten.to(v.device)
        inv = self.inv_sigma.to(v.device)
        if self.per_member:
            inv = self._member_inv(inv, v, member)
        return v * inv

    def _member_inv(self, inv: Tensor, v: Tensor, member: Tensor | None) -> Tensor:
        """The ``1/sigma`` rows of ``v``'s members, shaped to broadcast against ``v``."""
        if member is not None:
            inv = inv.index_select(0, member.to(inv.device))
        elif v.dim() < 3:
            raise ValueError("GaussianSimilarity: a per-member sigma needs states [P, ..., d] or member=")
        if v.shape[0] not in (inv.shape[0], 1) or (member is not None and v.shape[0] != inv.shape[0]):
            raise ValueError(
                f"GaussianSimilarity: states of {v.shape[0]} members for a sigma of {inv.shape[0]} members"
            )
        return inv.view(inv.shape[0], *(1,) * (v.dim() - 2), inv.shape[-1])

    def prepare_keys(self, y: Tensor, member: Tensor | None = None) -> tuple[Tensor]:
        """Augmented whitened keys, transposed: ``([P|1, d+2, C],)`` rows ``[y_w; 1; -|y_w|^2/2]``
        (``member``: see :meth:`whiten_`)."""
        if y.dim() == 2:
            y = y[None]
        yw = self.whiten_(y, member)
        aug = torch.cat(
            [yw, torch.ones_like(yw[..., :1]), -0.5 * (yw * yw).sum(-1, keepdim=True)], dim=-1
        )
        return (aug.transpose(1, 2).contiguous(),)

    # ---------------------------------------------- log-domain max-product kernel
    #: finite "minus infinity" of the action-indicator rows (finite, so that 0 * it is 0)
    _NO_MATCH = -1e30

    def _tables(self, K: int, device: torch.device) -> tuple[Tensor, Tensor]:
        """``(key_tail [K, K], query_tail [K, 1+K])``: row k of the first is 0 at k and -1e30
        elsewhere (an entry's action indicator), row k of the second ``[1, onehot(k)]``."""
        cache = self.__dict__.setdefault("_log_tables", {})
        hit = cache.get((K, device))
        if hit is None:
            eye = torch.eye(K, device=device)
            hit = cache[(K, device)] = ((1.0 - eye) * self._NO_MATCH,
                                        torch.cat([torch.ones(K, 1, device=device), eye], dim=1))
        return hit

    def log_key_rows(self, y: Tensor, log_w: Tensor, action: Tensor, K: int,
                     member: Tensor | None = None) -> Tensor:
        """Per-entry keys of ``max_i g(x, y_i) w_i`` restricted to the queried action: ``[..., d+1+K]``.

        ``log g(x, y) + log w = x_w . y_w - |y_w|^2/2 + log w - |x_w|^2/2``.  Entry i's row is
        ``[y_w,i ; log w_i - |y_w,i|^2/2 ; m_i]`` with ``m_i[k]`` 0 if its action is k and -1e30
        otherwise (``action`` must lie in ``[0, K)``; ``log_w = -inf`` marks an invalid entry).
        Against the query ``[x_w, 1, onehot(a)]`` (:meth:`log_query`) one GEMM gives
        ``log(g_i w_i) + |x_w|^2/2`` for the entries with action a and about -1e30 for the
        others, so a max over i and one exp give eq. 4's max.  Needs w >= 0.  ``member``: the
        members of ``y``'s rows (e.g. ``[S]`` for entries ``y [S, d]``), see :meth:`whiten_`.
        """
        yw = self.whiten_(y, member)
        bias = torch.sub(log_w.to(torch.float32), torch.linalg.vecdot(yw, yw), alpha=0.5)
        return torch.cat([yw, bias[..., None], self._tables(K, yw.device)[0][action]], dim=-1)

    def log_query(self, x: Tensor, action: Tensor, K: int, member: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``([x_w, 1, onehot(action)] [P, B, d+1+K], |x_w|^2 [P, B])``, the query side of
        :meth:`log_key_rows`; ``action`` must lie in ``[0, K)``; ``member``: see :meth:`whiten_`."""
        xw = self.whiten_(x, member)
        return torch.cat([xw, self._tables(K, xw.device)[1][action]], dim=-1), torch.linalg.vecdot(xw, xw)

    def from_keys(self, x: Tensor, keys: tuple[Tensor, ...], member: Tensor | None = None) -> Tensor:
        keysT = keys[0]
        xw = self.whiten_(x, member)
        P, B, d = xw.shape
        x_aug = torch.cat(
            [xw, -0.5 * (xw * xw).sum(-1, keepdim=True), torch.ones_like(xw[..., :1])], dim=-1
        )
        if keysT.shape[0] == 1 and P != 1:
            # shared keys: one [P*B, d+2] x [d+2, C] GEMM, no P-fold copy of the keys
            expo = (x_aug.reshape(P * B, d + 2) @ keysT[0]).view(P, B, -1)
        else:
            expo = torch.bmm(x_aug, keysT)
        if expo.requires_grad:  # out-of-place path for autograd (e.g. learned embeddings)
            g = torch.exp(torch.clamp(expo, min=_UNDERFLOW, max=0.0))
            return torch.where(expo > _UNDERFLOW, g, 0.0)
        g = expo.clamp_(min=_UNDERFLOW, max=0.0).exp_()
        return torch.nn.functional.threshold_(g, _G_MIN, 0.0)


# ------------------------------------------------------------------ neural / tile similarities
#: the rows :func:`median_bandwidth` uses per member (its pairwise distances: ~131k per member)
MEDIAN_POINTS = 512


def median_bandwidth(h: Tensor, valid: Tensor | None = None, max_points: int = MEDIAN_POINTS) -> Tensor:
    """Median heuristic, per member: the median pairwise Euclidean distance of ``h [P, N, H]``.

    Uses the first ``max_points`` valid rows of each member, in slot order (no
    particular order: a queue writes new entries into the slots it evicts).  Returns ``[P]`` float32; NaN where a member has fewer
    than 2 valid rows; distances of 0 are clamped to 1e-6 (identical embeddings).
    """
    P, N, _ = h.shape
    if valid is None:
        valid = torch.ones(P, N, dtype=torch.bool, device=h.device)
    m = min(N, max_points)
    # valid rows first (stable: keeps storage order), then the first m
    order = torch.argsort((~valid).to(torch.int8), dim=1, stable=True)[:, :m]
    hv = h.gather(1, order[..., None].expand(P, m, h.shape[-1])).float()
    vv = valid.gather(1, order)
    dist = torch.cdist(hv, hv)  # [P, m, m]
    pair = vv[:, :, None] & vv[:, None, :] & torch.ones(m, m, dtype=torch.bool, device=h.device).triu(1)
    med = torch.nanmedian(torch.where(pair, dist, torch.nan).view(P, -1), dim=1).values
    return torch.where(torch.isnan(med), med, med.clamp(min=1e-6))


class EmbeddingSimilarity(Similarity):
    """Gaussian over learned embeddings: ``exp(-|h(x) - h(y)|^2 / (2 bw^2))`` (paper §5 future work: similarity in a learned space).

    Args:
        embed: ``[P|1, N, d] -> [P|1, N, H]``, the Q-network's penultimate
            activations under a *snapshot* of its parameters.  The owner updates
            the snapshot and then calls :meth:`refresh` (e.g. when the target
            network syncs); between refreshes ``embed`` must not change.
        bandwidth: isotropic ``bw`` (> 0), or None for the median heuristic
            (per member: the median pairwise distance of the keys' embeddings,
            :func:`median_bandwidth`), re-estimated at every refresh.
        bandwidth_scale: a factor on the median heuristic's bandwidth (1: the heuristic
            itself; an ablation knob for Φ's locality in embedding space). Not used with a
            fixed ``bandwidth``.

    ``prepare_keys`` / ``from_keys`` follow the :class:`Similarity` protocol on
    raw observations (keys and queries are embedded with the same snapshot), so it
    also works inside a plain :class:`~introspective_dqn.core.potential.QueuePotential`
    (which re-embeds all keys whenever the queue changes);
    :class:`~introspective_dqn.core.potential.EmbeddingQueuePotential` caches the
    entries' embeddings instead and only embeds new entries between refreshes.
    ``version`` (bumped by :meth:`refresh`) lets potentials notice a new snapshot.
    """

    #: each member embeds with its own snapshot and bandwidth: queries of some members only take
    #: ``member=`` (then ``embed`` must accept ``member=``, the rows' members)
    per_member = True

    def __init__(self, embed: Callable[..., Tensor], bandwidth: float | None = None,
                 bandwidth_scale: float = 1.0) -> None:
        super().__init__()
        if bandwidth is not None and not bandwidth > 0:
            raise ValueError(f"EmbeddingSimilarity: bandwidth must be > 0 or None, got {bandwidth}")
        if not bandwidth_scale > 0:
            raise ValueError(f"EmbeddingSimilarity: bandwidth_scale must be > 0, got {bandwidth_scale}")
        self.bandwidth_scale = float(bandwidth_scale)
        object.__setattr__(self, "embed_fn", embed)  # not a submodule: the owner holds the network
        self.fixed_bandwidth = bandwidth
        self.bw: Tensor | None = None if bandwidth is None else torch.tensor([float(bandwidth)])
        self.version = 0
        self.n_refreshes = 0
        self._gauss = GaussianSimilarity(sigma=1.0)

    def refresh(self) -> None:
        """Declare a new embedding snapshot: cached key embeddings (and the median bandwidth) are stale."""
        self.version += 1
        self.n_refreshes += 1
        if self.fixed_bandwidth is None:
            self.bw = None

    @torch.no_grad()
    def embed(self, x: Tensor, member: Tensor | None = None) -> Tensor:
        """``h(x)``: row r of ``x`` embedded by member r's snapshot, or by member ``member[r]``'s."""
        if member is None:
            return self.embed_fn(x).to(torch.float32)
        try:
            return self.embed_fn(x, member=member).to(torch.float32)
        except TypeError as e:
            raise ValueError("EmbeddingSimilarity: this embedding function embeds all members at once; "
                             "queries of some members need embed(x, member=)") from e

    def update_bandwidth(self, h: Tensor, valid: Tensor | None = None) -> None:
        """Set the median-heuristic bandwidth from key embeddings, if not fixed and not yet set."""
        if self.fixed_bandwidth is not None:
            return
        if self.bw is not None and not bool(torch.isnan(self.bw).any()):
            return
        self.bw = median_bandwidth(h, valid)
        if self.bandwidth_scale != 1.0:
            self.bw = self.bw * self.bandwidth_scale

    def _inv_bw(self, h: Tensor, member: Tensor | None = None) -> Tensor:
        bw = self.bw if self.bw is not None else torch.ones(1)
        bw = torch.nan_to_num(bw.to(h.device), nan=1.0)  # < 2 keys: any bandwidth (Φ uses <= 1 entry)
        if member is not None and bw.numel() > 1:
            bw = bw.index_select(0, member.to(bw.device))
        return (1.0 / bw)[:, None, None]

    def prepare_embedded(self, h: Tensor) -> tuple[Tensor, ...]:
        """Keys from already-embedded states ``h [P|1, C, H]``."""
        return self._gauss.prepare_keys(h * self._inv_bw(h))

    def prepare_keys(self, y: Tensor) -> tuple[Tensor, ...]:
        if y.dim() == 2:
            y = y[None]
        h = self.embed(y)
        self.update_bandwidth(h)
        return self.prepare_embedded(h)

    def log_key_rows_embedded(self, h: Tensor, log_w: Tensor, action: Tensor, K: int,
                              member: Tensor | None = None) -> Tensor:
        """:meth:`GaussianSimilarity.log_key_rows` over already-embedded states: ``h [P, C, H]``,
        or ``h [S, H]`` of the members ``member [S]``."""
        inv = self._inv_bw(h)
        if member is not None:  # one bandwidth per member (or one for all): pick each row's
            inv = inv.view(-1)
            inv = (inv if inv.numel() == 1 else inv.index_select(0, member))[:, None]
        return self._gauss.log_key_rows(h * inv, log_w, action, K)

    def log_query(self, x: Tensor, action: Tensor, K: int, member: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """:meth:`GaussianSimilarity.log_query` of the embedded queries ``h(x)`` (``member``: the
        rows' members, when they are not all members in order)."""
        h = self.embed(x, member)
        return self._gauss.log_query(h * self._inv_bw(h, member), action, K)

    def from_keys(self, x: Tensor, keys: tuple[Tensor, ...], member: Tensor | None = None) -> Tensor:
        h = self.embed(x, member)
        return self._gauss.from_keys(h * self._inv_bw(h, member), keys)


class TileSimilarity(Similarity):
    """Linear-Q analogue of eq. 1 for tile-coded Q: the fraction of tilings in which two states share a tile.

    ``g(x, y) = (1/T) Σ_j [tile_j(x) = tile_j(y)]`` in ``[0, 1]`` (1 for states in
    the same cell of every tiling): the normalised inner product of the binary
    feature vectors, i.e. how much an update at y moves Q at x.  One broadcast
    comparison ``[P, B, T, C]``; no loop over tiles.
    """

    def __init__(self, coder: nn.Module) -> None:
        super().__init__()
        self.coder = coder

    def prepare_keys(self, y: Tensor) -> tuple[Tensor]:
        if y.dim() == 2:
            y = y[None]
        return (self.coder(y).transpose(1, 2).contiguous(),)  # [P|1, T, C]

    def from_keys(self, x: Tensor, keys: tuple[Tensor, ...]) -> Tensor:
        kt = keys[0]
        xi = self.coder(x)  # [P, B, T]
        same = xi[..., None] == kt[:, None]  # [P, B, T, C]
        return same.sum(-2, dtype=torch.int32).to(torch.float32) * (1.0 / kt.shape[-2])
