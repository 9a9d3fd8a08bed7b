"""The population envs' per-member protocol, shared by :mod:`~introspective_dqn.envs.cartpole` and
:mod:`~introspective_dqn.envs.classic`: one time limit per member, one start-state generator per
member (member k draws from ``gymnasium.utils.seeding.np_random(seed + k)``, as
``gymnasium.make(ID).reset(seed=seed + k)`` does), and those generators' snapshot.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import seeding

__all__ = ["episode_limits", "member_generators", "generator_states", "generators_from"]


def episode_limits(num_envs: int, max_episode_steps: int | Any) -> int | np.ndarray:
    """``max_episode_steps`` checked: an int when the members share it, else their ``[P]`` int64 limits."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    limit = np.asarray(max_episode_steps)
    if limit.ndim > 1 or (limit.ndim == 1 and limit.shape != (num_envs,)) or limit.dtype.kind not in "iu":
        raise ValueError(
            f"max_episode_steps must be an int or {num_envs} ints (one per member), got {max_episode_steps!r}"
        )
    if (limit < 1).any():
        raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
    if limit.ndim == 0 or (limit == limit.flat[0]).all():
        return int(limit.flat[0])  # one limit: the scalar comparison
    return limit.astype(np.int64)  # steps >= limit, member by member


def member_generators(seed: int | list[int] | None, num_envs: int) -> list[np.random.Generator]:
    """Member k's generator: ``seed`` one int (member k uses ``seed + k``), P ints, or None (fresh entropy)."""
    if seed is None:
        return [seeding.np_random(None)[0] for _ in range(num_envs)]
    seeds = [seed + k for k in range(num_envs)] if np.isscalar(seed) else list(seed)
    if len(seeds) != num_envs:
        raise ValueError(f"got {len(seeds)} seeds for {num_envs} members")
    return [seeding.np_random(int(s))[0] for s in seeds]


def generator_states(rngs: list[np.random.Generator] | None) -> list[dict]:
    return [g.bit_generator.state for g in (rngs or [])]


def generators_from(states: list[dict]) -> list[np.random.Generator]:
    """The generators of :func:`generator_states`, continuing bit for bit."""
    rngs = []
    for st in states:
        g = seeding.np_random(0)[0]
        g.bit_generator.state = st
        rngs.append(g)
    return rngs
