"""Population-vectorised CartPole (paper §4.1) on gymnasium's own dynamics.

The paper's first domain is the classic cart-pole of Barto, Sutton & Anderson,
which gymnasium implements as ``CartPole-v1``.  Gymnasium also ships a numpy
vectorised copy of the same physics, :class:`CartPoleVectorEnv`; this module
subclasses it to add the two things a *population* of independent learners needs
and that the stock class lacks:

* **No auto-reset.**  The stock class resets finished sub-envs on the *next*
  ``step`` (``AutoresetMode.NEXT_STEP``), which yields a bogus transition per
  episode.  Here ``step`` never resets; the caller resets finished members
  explicitly with ``reset(options={"reset_mask": mask})``, the gymnasium 1.x
  ``AutoresetMode.DISABLED`` protocol.
* **One seed per member.**  The stock class draws every sub-env's start state
  from one shared generator, so member k's episodes would depend on how many
  members run beside it.  Here member k owns the generator
  ``gymnasium.utils.seeding.np_random(seeds[k])`` and draws its start states from
  it exactly as ``gymnasium.make("CartPole-v1").reset(seed=seeds[k])`` does, so a
  member's trajectory does not depend on the population size.

The dynamics, thresholds and reward are gymnasium's, untouched (``step`` calls
the parent's).  The time limit ``max_episode_steps`` ends an episode by
*truncation*, never termination, so learners bootstrap there.  It may be one
limit per member (members of different configs in one population): the parent's
``steps >= max_episode_steps`` then compares each member with its own limit.

Observation bounds used by the tile coder (``introspective_dqn.qfunctions.tile``)
are documented in :data:`CARTPOLE_TILE_BOUNDS`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv
from gymnasium.vector import AutoresetMode

from introspective_dqn.envs.members import (
    episode_limits,
    generator_states,
    generators_from,
    member_generators,
)

#: Bounds the tile coder maps onto its grid (values outside are clipped).
#: x and theta are the termination thresholds (2.4 m, 12 degrees); the
#: velocities are not bounded by the env, these ranges cover > 99.9 % of the
#: states seen by learning agents (the convention of Brys et al. and of most
#: CartPole tile-coding code).
CARTPOLE_TILE_BOUNDS: tuple[tuple[float, ...], tuple[float, ...]] = (
    (-2.4, -3.0, -0.2095, -3.5),
    (2.4, 3.0, 0.2095, 3.5),
)


class PopulationCartPole(CartPoleVectorEnv):
    """``num_envs`` independent CartPoles, one per population member.

    Args:
        num_envs: population size P.
        max_episode_steps: time limit; reaching it sets ``truncated``.  An int, or one
            int per member (a ``[P]`` sequence or array); the attribute is an int when
            the members share it, else the ``[P]`` int64 array.
    """

    metadata = {**CartPoleVectorEnv.metadata, "autoreset_mode": AutoresetMode.DISABLED}

    def __init__(self, num_envs: int = 1, max_episode_steps: int | Any = 500, **kwargs: Any):
        max_episode_steps = episode_limits(num_envs, max_episode_steps)  # the parent's steps >= limit
        super().__init__(num_envs=num_envs, max_episode_steps=max_episode_steps, **kwargs)
        self.autoreset_mode = AutoresetMode.DISABLED  # what TorchRL's GymWrapper reads of a vector env
        self._member_rngs: list[np.random.Generator] | None = None
        self._prefetched: list[dict] = []

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        """Reset all members (or those in ``options["reset_mask"]``).

        ``seed`` may be one int (member k then uses ``seed + k``) or a list of
        P ints.  Seeds are only taken on a full reset.
        """
        options = options or {}
        mask = options.get("reset_mask")
        if seed is not None:
            self._member_rngs = member_generators(seed, self.num_envs)
            mask = None
        if self._member_rngs is None:
            self._member_rngs = member_generators(None, self.num_envs)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
            self.state = np.zeros((4, self.num_envs))
            self.steps = np.zeros(self.num_envs, dtype=np.int32)
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"reset_mask must have shape ({self.num_envs},), got {mask.shape}")
        # Start states are drawn per member from its own generator; this loop
        # runs over the members being reset (about P / episode length of them
        # per step), never over every member every step.
        for k in np.flatnonzero(mask):
            self.state[:, k] = self._member_rngs[k].uniform(low=-0.05, high=0.05, size=(4,))
        self.steps[mask] = 0
        self.prev_done[:] = False
        return self.state.T.astype(np.float32), {}

    # ------------------------------------------------------------------- step
    def step(self, action):
        # prev_done is kept all-False, so the parent's NEXT_STEP auto-reset
        # branch never fires: finished members stay put until reset.
        obs, reward, terminated, truncated, info = super().step(action)
        self.prev_done[:] = False
        return obs, reward, terminated, truncated, info

    # ------------------------------------------------------- prefetched starts
    def prefetch_starts(self, n: int) -> np.ndarray:
        """The next ``n`` start states of every member, ``[P, n, 4]`` float64, drawn from each member's
        own generator exactly as ``n`` masked :meth:`reset` calls would draw them (for the compiled
        step, :mod:`introspective_dqn.kernels.cartpole`).  :meth:`consume_starts` then puts each
        generator where the starts a member actually used leave it."""
        if self._member_rngs is None:
            raise ValueError("PopulationCartPole.prefetch_starts: reset(seed=...) first")
        self._prefetched = [g.bit_generator.state for g in self._member_rngs]
        return np.stack([g.uniform(low=-0.05, high=0.05, size=(n, 4)) for g in self._member_rngs])

    def consume_starts(self, used: np.ndarray) -> None:
        """Member k used the first ``used[k]`` prefetched starts: rewind its generator to just after them."""
        for g, saved, n in zip(self._member_rngs, self._prefetched, np.asarray(used).tolist(), strict=True):
            g.bit_generator.state = saved
            if n:
                g.uniform(low=-0.05, high=0.05, size=(n, 4))
        self._prefetched = [g.bit_generator.state for g in self._member_rngs]

    # --------------------------------------------------------------- snapshot
    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue bit-for-bit (physics and RNGs)."""
        return {
            "state": self.state.copy(),
            "steps": self.steps.copy(),
            "rngs": generator_states(self._member_rngs),
        }

    def set_state(self, snapshot: dict[str, Any]) -> None:
        self.state = np.array(snapshot["state"], dtype=np.float64)
        self.steps = np.array(snapshot["steps"], dtype=np.int32)
        self._member_rngs = generators_from(snapshot["rngs"])
        self.prev_done[:] = False
