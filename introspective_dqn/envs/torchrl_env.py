"""TorchRL views of CartPole, MountainCar and Acrobot: for the neural learners, and for a user's own pipeline.

``GymWrapper`` over ``gymnasium.make_vec(..., vectorization_mode="sync")`` with
``AutoresetMode.DISABLED``: a finished sub-env stays put until TorchRL resets it
(collectors and ``env.rollout`` pass a partial ``"_reset"`` mask, which the
wrapper forwards as gymnasium's ``reset_mask``), so no bogus autoreset
transitions enter the data.  Never ``GymEnv(..., num_envs=N)`` (see
docs/deviations.md).  The time limit is a truncation (bootstrapped).

:func:`make_population_torchrl_env` is the same view of
:class:`~introspective_dqn.envs.cartpole.PopulationCartPole` (the tile Q(λ) loop's env,
one independently seeded CartPole per member), or of the MountainCar / Acrobot population envs
(:mod:`introspective_dqn.envs.classic`), as a batched TorchRL env; ``reward_delay`` puts
:class:`~introspective_dqn.envs.delay.RewardDelay` under the wrapper (a vector env like any other).
"""

from __future__ import annotations

import gymnasium as gym
from gymnasium.vector import AutoresetMode
from torchrl.envs import GymWrapper

from introspective_dqn.config import ConfigError
from introspective_dqn.envs import ENV_IDS
from introspective_dqn.envs.classic import make_population_env

#: the envs the TorchRL learners run on
TORCHRL_ENVS = ("cartpole", "mountaincar", "acrobot")

__all__ = ["make_gym_vec", "wrap_vec", "make_torchrl_env", "make_population_torchrl_env", "TORCHRL_ENVS"]


def make_gym_vec(name: str = "cartpole", num_envs: int = 1, max_steps: int = 500) -> gym.vector.SyncVectorEnv:
    """``gymnasium.make_vec`` of ``env=name`` with autoreset disabled (its ``.envs`` are the sub-envs)."""
    if name not in TORCHRL_ENVS:
        raise ConfigError(f"env={name} is not supported by the TorchRL learners (only {', '.join(TORCHRL_ENVS)})")
    return gym.make_vec(ENV_IDS[name], num_envs=num_envs, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": AutoresetMode.DISABLED}, max_episode_steps=max_steps)


def wrap_vec(vec: gym.vector.VectorEnv, seed: int | None = None, device: str = "cpu") -> GymWrapper:
    """A batch-``[num_envs]`` TorchRL env with integer (categorical) actions; sub-env k is seeded ``seed + k``."""
    env = GymWrapper(vec, categorical_action_encoding=True, device=device)
    if seed is not None:
        env.set_seed(seed)
    return env


def make_torchrl_env(name: str = "cartpole", num_envs: int = 1, max_steps: int = 500, seed: int | None = None,
                     device: str = "cpu") -> GymWrapper:
    """:func:`wrap_vec` of :func:`make_gym_vec`."""
    return wrap_vec(make_gym_vec(name, num_envs, max_steps), seed=seed, device=device)


def make_population_torchrl_env(num_envs: int, max_steps: int = 1000, seed: int | None = None,
                                device: str = "cpu", name: str = "cartpole", reward_delay: int = 0) -> GymWrapper:
    """The population env of ``env=name`` (:class:`~introspective_dqn.envs.cartpole.PopulationCartPole` by
    default; member k seeded ``seed + k``), behind ``reward_delay``, as a batch-``[num_envs]`` TorchRL env."""
    return wrap_vec(make_population_env(name, num_envs, max_steps, reward_delay), seed=seed, device=device)
