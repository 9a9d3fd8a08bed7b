"""Delayed rewards (``env.reward_delay=K``): a population vector-env wrapper that pays each member's
rewards in lumps, every K steps of its episode and at the episode's end.

Member k's rewards are summed as they come; the sum is paid (and the sum restarted) on the
member's K-th, 2K-th, ... step of the episode and on the step that ends it (terminated or
truncated); every other step pays 0.  An episode's return, the sum of what it paid, is therefore
unchanged (to float rounding; exact for integer rewards such as CartPole's, MountainCar's and
Acrobot's), so metrics stay comparable across K, while the reward turns sparser as K grows
(K ≥ the time limit: one payment per episode).  K = 0 is no delay; :func:`with_reward_delay`
then returns the env itself.

The wrapper keeps the inner env's protocol: ``AutoresetMode.DISABLED``, masked resets
(``reset(options={"reset_mask": mask})`` restarts the reset members' sums and step counts) and,
when the inner env has them, ``get_state``/``set_state`` (the sums and counts ride along).  Per
step it costs a few ``[P]`` numpy ops.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import VectorEnv, VectorWrapper

__all__ = ["RewardDelay", "with_reward_delay", "can_snapshot"]


class RewardDelay(VectorWrapper):
    """Pay each member's summed reward every ``every`` steps of its episode and at the episode's end
    (``every``: one K or one per member, ``[P]``; a member's K = 0 pays every step)."""

    def __init__(self, env: VectorEnv, every):
        super().__init__(env)
        k = np.asarray(every, dtype=np.int64)
        if k.ndim > 1 or (k.ndim == 1 and k.shape != (self.num_envs,)) or (k < 0).any():
            raise ValueError(f"RewardDelay needs one K >= 0 or {self.num_envs} (one per member), got {every!r}")
        self.every = np.maximum(k, 1)  # K = 0 (off) pays every step, as K = 1 does
        self.autoreset_mode = getattr(env, "autoreset_mode", env.metadata.get("autoreset_mode"))
        self.pending = np.zeros(self.num_envs, dtype=np.float64)  # rewards earned, not yet paid
        self.count = np.zeros(self.num_envs, dtype=np.int64)  # steps into the member's episode

    def reset(self, *, seed=None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        mask = (options or {}).get("reset_mask")
        mask = slice(None) if mask is None or seed is not None else np.asarray(mask, dtype=bool)
        self.pending[mask] = 0.0
        self.count[mask] = 0
        return obs, info

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(actions)
        reward = np.asarray(reward)
        self.pending += reward
        self.count += 1
        pay = (self.count % self.every == 0) | np.asarray(terminated) | np.asarray(truncated)
        paid = np.where(pay, self.pending, 0.0).astype(reward.dtype)
        self.pending[pay] = 0.0
        return obs, paid, terminated, truncated, info

    # the sub-env attribute protocol of gymnasium's vector envs, forwarded (retire.py sets Mario's)
    def set_attr(self, name: str, values) -> None:
        self.env.set_attr(name, values)

    def get_attr(self, name: str):
        return self.env.get_attr(name)

    def call(self, name: str, *args, **kwargs):
        return self.env.call(name, *args, **kwargs)

    def get_state(self) -> dict[str, Any]:
        """The inner env's snapshot with the members' pending sums and step counts."""
        return {"env": self.env.get_state(), "pending": self.pending.copy(), "count": self.count.copy()}

    def set_state(self, snapshot: dict[str, Any]) -> None:
        self.env.set_state(snapshot["env"])
        self.pending = np.array(snapshot["pending"], dtype=np.float64)
        self.count = np.array(snapshot["count"], dtype=np.int64)


def with_reward_delay(env: VectorEnv, every) -> VectorEnv:
    """``env`` behind :class:`RewardDelay` (``every``: ``env.reward_delay``, one K or one per member;
    all 0: ``env`` itself)."""
    return env if not np.any(np.asarray(every)) else RewardDelay(env, every)


def can_snapshot(env) -> bool:
    """Whether ``env`` (through any :class:`RewardDelay`) has ``get_state``/``set_state`` to continue bit for bit."""
    while isinstance(env, RewardDelay):
        env = env.env
    return callable(getattr(env, "get_state", None)) and callable(getattr(env, "set_state", None))
