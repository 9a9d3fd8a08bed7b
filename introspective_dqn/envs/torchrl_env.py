"""TorchRL view of CartPole for the neural learners (issue 4).

``GymWrapper`` over ``gymnasium.make_vec(..., vectorization_mode="sync")`` with
``AutoresetMode.DISABLED``: a finished sub-env stays put until TorchRL resets it
(collectors and ``env.rollout`` pass a partial ``"_reset"`` mask, which the
wrapper forwards as gymnasium's ``reset_mask``), so no bogus autoreset
transitions enter the data.  Never ``GymEnv(..., num_envs=N)`` (see
docs/deviations.md).  The time limit is a truncation (bootstrapped).
"""

from __future__ import annotations

import gymnasium as gym
from gymnasium.vector import AutoresetMode
from torchrl.envs import GymWrapper

ENV_IDS = {"cartpole": "CartPole-v1"}


def make_torchrl_env(name: str = "cartpole", num_envs: int = 1, max_steps: int = 500, seed: int | None = None,
                     device: str = "cpu") -> GymWrapper:
    """A batch-``[num_envs]`` TorchRL env with integer (categorical) actions; sub-env k is seeded ``seed + k``."""
    if name not in ENV_IDS:
        from introspective_dqn.config import ConfigError

        raise ConfigError(f"env={name} is not supported by the TorchRL learners (only cartpole)")
    vec = gym.make_vec(ENV_IDS[name], num_envs=num_envs, vectorization_mode="sync",
                       vector_kwargs={"autoreset_mode": AutoresetMode.DISABLED}, max_episode_steps=max_steps)
    env = GymWrapper(vec, categorical_action_encoding=True, device=device)
    if seed is not None:
        env.set_seed(seed)
    return env
