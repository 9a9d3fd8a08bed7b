"""Parking the env of a population member that has finished its episodes (run bookkeeping, not a
paper concept).

A tile Q(λ) population runs until its slowest member has finished ``train.episodes``; the others
*retire* (runners/q_lambda.py): their later steps are ignored.  On Mario each member is an
emulator stepped one after another, so a retired member that kept playing would cost as much as a
live one.  :class:`Retirable` wraps one member's env: once its ``retired`` attribute is set (through
the vector env's public ``set_attr``), ``reset`` and ``step`` return its last observation, reward
0 and no end flags, without touching the emulator.  :func:`retire_members` parks members of any
population env: the vector envs of Retirable members by ``set_attr`` and a masked reset (which
clears gymnasium's "must reset" flag of a finished sub-env); :class:`PopulationCartPole` and the
classic-control envs of :mod:`introspective_dqn.envs.classic` need nothing, also behind the reward
delay (one numpy step moves every member at once; a retired cart just keeps integrating).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from introspective_dqn.envs.cartpole import PopulationCartPole
from introspective_dqn.envs.classic import PopulationClassicEnv

__all__ = ["Retirable", "retire_members"]


class Retirable(gym.Wrapper):
    """One member's env that stops stepping its inner env once ``retired`` is set."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.retired = False
        self._last_obs = None

    def reset(self, *, seed: int | None = None, options=None):
        if self.retired and self._last_obs is not None:
            return self._last_obs, {}
        obs, info = self.env.reset(seed=seed, options=options)
        self._last_obs = obs
        return obs, info

    def step(self, action):
        if self.retired and self._last_obs is not None:
            return self._last_obs, 0.0, False, False, {}
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._last_obs = obs
        return obs, reward, terminated, truncated, info


def retire_members(env, retired: np.ndarray, newly: np.ndarray) -> None:
    """Park the ``newly [P]`` retired members of ``env`` (``retired [P]``: every retired member).

    A vector env whose members are not :class:`Retirable` gets a plain attribute and a reset: its
    retired members go on being stepped (correct, only not cheaper)."""
    if isinstance(env.unwrapped, (PopulationCartPole, PopulationClassicEnv)) or not np.any(newly):
        return
    env.set_attr("retired", [bool(r) for r in retired])
    env.reset(options={"reset_mask": np.asarray(newly, dtype=bool)})
