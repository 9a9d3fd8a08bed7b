""":class:`DemonstrationPotential` is the static RLfD potential of Brys et al.
(2015, their eq. 2; this paper's eq. 2):
``Phi(s, a) = rho * max_{(s^d, a^d = a)} g(s, s^d, Sigma)`` -- no q factor.

It runs the shared kernel (:mod:`introspective_dqn.core.potential.kernel`) over the fixed
demonstrations; ρ is each member's, a ``[P]`` tensor.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from introspective_dqn.core.potential.kernel import (
    DEFAULT_MAX_ELEMENTS,
    action_penalty_table,
    check_query,
    check_rho,
    check_similarity_population,
    masked_max_potential,
    scaled,
)
from introspective_dqn.core.similarity import Similarity


class DemonstrationPotential(nn.Module):
    """RLfD's static potential (Brys et al. 2015, eq. 2): ``rho * max_{(s^d, a)} g(s, s^d)``.

    Args:
        obs: demonstration states ``[N, d]`` (shared by every member, broadcast,
            never copied) or ``[P, N, d]`` (one demo set per member).
        action: ``[N]`` or ``[P, N]`` integer demonstrated actions.
        similarity: ``g``.
        rho: scaling (float or ``[P]`` tensor; Brys et al. use none, i.e. 1).
        max_elements: chunking budget, see the module docstring.

    ``phi(obs [P,B,d], action [P,B]) -> [P,B]``, 0 where no demo has that action.
    """

    def __init__(
        self,
        obs: Tensor,
        action: Tensor,
        similarity: Similarity,
        rho: float | Tensor = 1.0,
        max_elements: int = DEFAULT_MAX_ELEMENTS,
    ) -> None:
        super().__init__()
        obs = torch.as_tensor(obs)
        action = torch.as_tensor(action)
        if obs.dim() not in (2, 3) or obs.shape[-2] == 0:
            raise ValueError(
                f"DemonstrationPotential: obs must be [N, d] or [P, N, d] with N >= 1, got {tuple(obs.shape)}"
            )
        if tuple(action.shape) != tuple(obs.shape[:-1]):
            raise ValueError(
                f"DemonstrationPotential: action must have shape {tuple(obs.shape[:-1])}, got {tuple(action.shape)}"
            )
        if action.dtype == torch.bool or action.is_floating_point():
            raise ValueError(f"DemonstrationPotential: action must be integer, got {action.dtype}")
        if not bool(torch.isfinite(obs).all()):
            raise ValueError("DemonstrationPotential: obs must be finite")
        if obs.dim() == 2:
            obs, action = obs[None], action[None]
        self.population: int | None = None if obs.shape[0] == 1 else int(obs.shape[0])
        check_similarity_population("DemonstrationPotential", similarity, self.population)
        self.obs_dim = int(obs.shape[-1])
        self.similarity = similarity
        self.max_elements = int(max_elements)
        self.register_buffer("obs", obs.to(torch.float32).contiguous())
        self.register_buffer("action", action.to(torch.long).contiguous())
        self.rho = rho
        self._cache_key: tuple | None = None
        self._keys: tuple[Tensor, ...] = ()
        self._penalty: Tensor | None = None

    @classmethod
    def from_demos(
        cls, demos, similarity: Similarity, rho: float | Tensor = 1.0, **kw
    ) -> DemonstrationPotential:
        """Build from a :class:`~introspective_dqn.core.demos.Demonstrations`."""
        return cls(demos.obs, demos.action, similarity, rho=rho, **kw)

    @property
    def rho(self) -> Tensor:
        """Each member's ρ, ``[P]`` float32 (``[1]`` for demonstrations shared by any population)."""
        return self._rho

    @rho.setter
    def rho(self, value: float | Tensor) -> None:
        self._rho = check_rho("DemonstrationPotential", value, self.population).to(self.obs.device)
        self._rho_col = self._rho[:, None]

    def _prepared(self) -> tuple[tuple[Tensor, ...], Tensor]:
        key = (self.obs.data_ptr(), self.obs.device, id(self.similarity))
        if key != self._cache_key or self._penalty is None:
            with torch.no_grad():
                self._keys = self.similarity.prepare_keys(self.obs)
                self._penalty = action_penalty_table(self.action, None)
            self._cache_key = key
        return self._keys, self._penalty

    @torch.no_grad()
    def phi(self, obs: Tensor, action: Tensor) -> Tensor:
        """``Phi(obs [P,B,d], action [P,B]) -> [P,B]`` (float32)."""
        check_query("DemonstrationPotential.phi", obs, action, self.population, self.obs_dim)
        keys, penalty = self._prepared()
        out = masked_max_potential(
            self.similarity, obs, keys, penalty, None, action, "max_product", self.max_elements
        )
        return scaled(out, self._rho_col)

    @torch.no_grad()
    def phi_rows(self, rows: Tensor, obs: Tensor, action: Tensor) -> Tensor:
        """Φ of the members ``rows [R]`` only: ``obs [R, B, d]``, ``action [R, B]`` -> ``[R, B]``
        (equal to ``phi(...)[rows]``)."""
        check_query("DemonstrationPotential.phi_rows", obs, action, None, self.obs_dim)
        keys, penalty = self._prepared()
        if keys[0].shape[0] > 1:  # keys per member (own demo sets, or a per-member similarity): those members'
            keys = tuple(k.index_select(0, rows) for k in keys)
        penalty = penalty.index_select(0, rows) if penalty.shape[0] > 1 else penalty
        out = masked_max_potential(
            self.similarity, obs, keys, penalty, None, action, "max_product", self.max_elements,
            rows if getattr(self.similarity, "per_member", False) else None,
        )
        return scaled(out, self._rho_col, rows)

    def forward(self, obs: Tensor, action: Tensor) -> Tensor:
        return self.phi(obs, action)
