"""Population-vectorised MountainCar-v0 and Acrobot-v1: two sparse-reward classic-control tasks.

Both pay −1 every step until the goal (Acrobot pays 0 on its terminal step), so an episode's
return is minus its length and the reward says nothing about progress: the setting where a
shaping potential from the agent's own best experiences should matter most.

The dynamics are gymnasium's (``gymnasium.envs.classic_control.mountain_car`` and ``acrobot``),
rewritten over a ``[P]`` batch of members in numpy: the same float64 expressions in the same
order (Acrobot's RK4 over ``[0, dt]`` included), so member k's observations, rewards and end
flags are bitwise those of ``gymnasium.make(ID)`` stepped alone (tests/envs/test_classic.py).
Two numerical details keep them bitwise: ``numpy.cos``/``sin`` on arrays equal the scalar
calls gymnasium makes (``math.cos``, numpy scalars; tested), and Acrobot's squares of numpy
scalars (``dtheta1**2``) are libm's ``pow``, which differs from ``x * x`` in the last bit for a
few values in 10^3, so they are computed with ``numpy.float_power`` (:func:`_pow2`).

The protocol is :class:`~introspective_dqn.envs.cartpole.PopulationCartPole`'s: gymnasium's
``AutoresetMode.DISABLED`` (``step`` never resets; the caller resets finished members with
``reset(options={"reset_mask": mask})``), member k owns the generator
``gymnasium.utils.seeding.np_random(seed + k)`` and draws its start states from it exactly as
``gymnasium.make(ID).reset(seed=seed + k)`` does, the time limit ``max_episode_steps`` (one int,
or one per member) ends an episode by truncation, and :meth:`get_state`/:meth:`set_state`
continue a run bit for bit.

Tile boxes (``env.tile_low``/``tile_high``): the observation spaces' own bounds, see
:data:`MOUNTAINCAR_TILE_BOUNDS` and :data:`ACROBOT_TILE_BOUNDS`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from introspective_dqn.envs.cartpole import PopulationCartPole
from introspective_dqn.envs.delay import with_reward_delay
from introspective_dqn.envs.members import (
    episode_limits,
    generator_states,
    generators_from,
    member_generators,
)

__all__ = ["PopulationMountainCar", "PopulationAcrobot", "PopulationClassicEnv", "POPULATION_ENVS",
           "make_population_env", "MOUNTAINCAR_TILE_BOUNDS",
           "ACROBOT_TILE_BOUNDS"]

#: MountainCar's observation space: position in [−1.2, 0.6], velocity in [−0.07, 0.07]
MOUNTAINCAR_TILE_BOUNDS: tuple[tuple[float, ...], tuple[float, ...]] = ((-1.2, -0.07), (0.6, 0.07))
#: Acrobot's observation space: cos/sin of both angles in [−1, 1], θ̇1 in ±4π, θ̇2 in ±9π
ACROBOT_TILE_BOUNDS: tuple[tuple[float, ...], tuple[float, ...]] = (
    (-1.0, -1.0, -1.0, -1.0, -4 * math.pi, -9 * math.pi),
    (1.0, 1.0, 1.0, 1.0, 4 * math.pi, 9 * math.pi),
)


def _pow2(x: np.ndarray) -> np.ndarray:
    """``x ** 2`` as gymnasium's scalar code computes it: numpy's scalar ``**`` calls libm ``pow``,
    which is not always ``x * x`` (what array ``** 2`` computes); ``float_power`` calls ``pow``
    element by element."""
    return np.float_power(x, 2.0)


class PopulationClassicEnv(VectorEnv):
    """The population protocol shared by the classic-control envs here; subclasses give the
    spaces, :meth:`_draw_start` (one member's start state, as gymnasium's ``reset`` draws it),
    :meth:`_observe` and :meth:`_dynamics` (one step of every member)."""

    metadata = {"autoreset_mode": AutoresetMode.DISABLED, "render_modes": []}
    #: gymnasium id whose ``make(...).reset(seed=)`` and ``step`` this env reproduces
    env_id: str = ""
    state_dim: int = 0

    def __init__(self, num_envs: int = 1, max_episode_steps: int | Any = 200):
        self.max_episode_steps = episode_limits(num_envs, max_episode_steps)
        self.num_envs = num_envs
        self.render_mode = None
        self.autoreset_mode = AutoresetMode.DISABLED  # what TorchRL's GymWrapper reads of a vector env
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.state = np.zeros((num_envs, self.state_dim))
        self.steps = np.zeros(num_envs, dtype=np.int32)
        self._obs = np.zeros((num_envs,) + self.single_observation_space.shape, dtype=np.float32)
        self._member_rngs: list[np.random.Generator] | None = None

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        """Reset all members (or those in ``options["reset_mask"]``).  ``seed``: one int (member k
        then uses ``seed + k``) or P ints; seeds are only taken on a full reset."""
        options = options or {}
        mask = options.get("reset_mask")
        if seed is not None:
            self._member_rngs = member_generators(seed, self.num_envs)
            mask = None
        if self._member_rngs is None:
            self._member_rngs = member_generators(None, self.num_envs)
        mask = np.ones(self.num_envs, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"reset_mask must have shape ({self.num_envs},), got {mask.shape}")
        # over the members being reset only (about P / episode length of them per step)
        for k in np.flatnonzero(mask):
            self.state[k], self._obs[k] = self._draw_start(self._member_rngs[k])
        self.steps[mask] = 0
        return self._obs.copy(), {}

    # ------------------------------------------------------------------- step
    def step(self, actions):
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,) or not self.action_space.contains(actions.astype(np.int64)):
            raise ValueError(f"actions must be {self.num_envs} ints in [0, {self.single_action_space.n}), got {actions!r}")
        terminated, reward = self._dynamics(actions.astype(np.int64))
        self._obs = self._observe(self.state)
        self.steps += 1
        truncated = self.steps >= self.max_episode_steps
        return self._obs.copy(), reward, terminated, truncated, {}

    # --------------------------------------------------------------- snapshot
    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue bit for bit (dynamics, observations, step counts, RNGs)."""
        return {"state": self.state.copy(), "obs": self._obs.copy(), "steps": self.steps.copy(),
                "rngs": generator_states(self._member_rngs)}

    def set_state(self, snapshot: dict[str, Any]) -> None:
        self.state = np.array(snapshot["state"], dtype=np.float64)
        self._obs = np.array(snapshot["obs"], dtype=np.float32)
        self.steps = np.array(snapshot["steps"], dtype=np.int32)
        self._member_rngs = generators_from(snapshot["rngs"]) or None

    # -------------------------------------------------------- per-env parts
    def _draw_start(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _observe(self, state: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _dynamics(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError


class PopulationMountainCar(PopulationClassicEnv):
    """``num_envs`` independent MountainCar-v0 cars (Moore 1990; Sutton & Barto 2018, §10.1):
    state (position, velocity), actions push left / none / right, −1 a step, the episode
    terminates at position ≥ 0.5; gymnasium's cap is 200 steps."""

    env_id = "MountainCar-v0"
    state_dim = 2
    min_position, max_position, max_speed = -1.2, 0.6, 0.07
    goal_position, goal_velocity, force, gravity = 0.5, 0.0, 0.001, 0.0025
    single_action_space = spaces.Discrete(3)
    single_observation_space = spaces.Box(np.array([-1.2, -0.07], dtype=np.float32),
                                          np.array([0.6, 0.07], dtype=np.float32), dtype=np.float32)

    def __init__(self, num_envs: int = 1, max_episode_steps: int | Any = 200):
        super().__init__(num_envs, max_episode_steps)

    def _draw_start(self, rng):
        state = np.array([rng.uniform(low=-0.6, high=-0.4), 0])
        return state, state.astype(np.float32)

    def _observe(self, state):
        return state.astype(np.float32)

    def _dynamics(self, actions):
        position, velocity = self.state[:, 0], self.state[:, 1]
        # gymnasium: velocity += (action - 1) * force + math.cos(3 * position) * (-gravity)
        velocity = velocity + ((actions - 1) * self.force + np.cos(3 * position) * (-self.gravity))
        velocity = np.clip(velocity, -self.max_speed, self.max_speed)
        position = np.clip(position + velocity, self.min_position, self.max_position)
        velocity = np.where((position == self.min_position) & (velocity < 0), 0.0, velocity)
        terminated = (position >= self.goal_position) & (velocity >= self.goal_velocity)
        self.state = np.stack((position, velocity), axis=1)
        return terminated, np.full(self.num_envs, -1.0, dtype=np.float32)


class PopulationAcrobot(PopulationClassicEnv):
    """``num_envs`` independent Acrobot-v1 two-link pendulums (Sutton 1996; gymnasium's "book"
    dynamics, no torque noise): state (θ1, θ2, θ̇1, θ̇2), observation (cos θ1, sin θ1, cos θ2,
    sin θ2, θ̇1, θ̇2), torque −1 / 0 / +1, −1 a step and 0 on the terminal step (the tip above
    the bar, −cos θ1 − cos(θ1 + θ2) > 1); gymnasium's cap is 500 steps."""

    env_id = "Acrobot-v1"
    state_dim = 4
    dt = 0.2
    LINK_LENGTH_1 = LINK_MASS_1 = LINK_MASS_2 = LINK_MOI = 1.0
    LINK_COM_POS_1 = LINK_COM_POS_2 = 0.5
    MAX_VEL_1, MAX_VEL_2 = 4 * math.pi, 9 * math.pi
    AVAIL_TORQUE = np.array([-1.0, 0.0, 1.0])
    single_action_space = spaces.Discrete(3)
    single_observation_space = spaces.Box(
        np.array([-1.0, -1.0, -1.0, -1.0, -4 * math.pi, -9 * math.pi], dtype=np.float32),
        np.array([1.0, 1.0, 1.0, 1.0, 4 * math.pi, 9 * math.pi], dtype=np.float32), dtype=np.float32)

    def __init__(self, num_envs: int = 1, max_episode_steps: int | Any = 500):
        super().__init__(num_envs, max_episode_steps)

    def _draw_start(self, rng):
        s = rng.uniform(low=-0.1, high=0.1, size=(4,)).astype(np.float32)
        # gymnasium's first observation is computed from the float32 state (float32 cos/sin)
        obs = np.array([np.cos(s[0]), np.sin(s[0]), np.cos(s[1]), np.sin(s[1]), s[2], s[3]], dtype=np.float32)
        return s.astype(np.float64), obs

    def _observe(self, state):
        s = state.T
        return np.stack([np.cos(s[0]), np.sin(s[0]), np.cos(s[1]), np.sin(s[1]), s[2], s[3]], axis=1).astype(np.float32)

    def _dsdt(self, y: np.ndarray) -> np.ndarray:
        """gymnasium's ``AcrobotEnv._dsdt`` ("book") over columns: ``y [5, P]`` (θ1, θ2, θ̇1, θ̇2, torque)."""
        m1, m2, l1 = self.LINK_MASS_1, self.LINK_MASS_2, self.LINK_LENGTH_1
        lc1, lc2, I1, I2, g = self.LINK_COM_POS_1, self.LINK_COM_POS_2, self.LINK_MOI, self.LINK_MOI, 9.8
        cos, sin, pi = np.cos, np.sin, np.pi
        sq = _pow2
        a = y[4]
        theta1, theta2, dtheta1, dtheta2 = y[0], y[1], y[2], y[3]
        d1 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * cos(theta2)) + I1 + I2
        d2 = m2 * (lc2**2 + l1 * lc2 * cos(theta2)) + I2
        phi2 = m2 * lc2 * g * cos(theta1 + theta2 - pi / 2.0)
        phi1 = (
            -m2 * l1 * lc2 * sq(dtheta2) * sin(theta2)
            - 2 * m2 * l1 * lc2 * dtheta2 * dtheta1 * sin(theta2)
            + (m1 * lc1 + m2 * l1) * g * cos(theta1 - pi / 2)
            + phi2
        )
        ddtheta2 = (
            a + d2 / d1 * phi1 - m2 * l1 * lc2 * sq(dtheta1) * sin(theta2) - phi2
        ) / (m2 * lc2**2 + I2 - sq(d2) / d1)
        ddtheta1 = -(d2 * ddtheta2 + phi1) / d1
        return np.stack((dtheta1, dtheta2, ddtheta1, ddtheta2, np.zeros_like(a)))

    def _dynamics(self, actions):
        y0 = np.concatenate((self.state.T, self.AVAIL_TORQUE[actions][None, :]))  # [5, P], gymnasium's s_augmented
        dt = self.dt  # gymnasium's rk4 over t = [0, dt]: one step of t[1] - t[0]
        dt2 = dt / 2.0
        k1 = self._dsdt(y0)
        k2 = self._dsdt(y0 + dt2 * k1)
        k3 = self._dsdt(y0 + dt2 * k2)
        k4 = self._dsdt(y0 + dt * k3)
        ns = (y0 + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4))[:4]
        for i in (0, 1):  # gymnasium's wrap(x, -pi, pi): whole turns, as many as it takes
            diff = math.pi - -math.pi
            while (over := ns[i] > math.pi).any():
                ns[i] = np.where(over, ns[i] - diff, ns[i])
            while (under := ns[i] < -math.pi).any():
                ns[i] = np.where(under, ns[i] + diff, ns[i])
        ns[2] = np.minimum(np.maximum(ns[2], -self.MAX_VEL_1), self.MAX_VEL_1)
        ns[3] = np.minimum(np.maximum(ns[3], -self.MAX_VEL_2), self.MAX_VEL_2)
        self.state = ns.T.copy()
        terminated = -np.cos(ns[0]) - np.cos(ns[1] + ns[0]) > 1.0
        return terminated, np.where(terminated, 0.0, -1.0).astype(np.float32)


#: ``env=`` names with a numpy population env (one generator per member, ``get_state``/``set_state``)
POPULATION_ENVS = {"cartpole": PopulationCartPole, "mountaincar": PopulationMountainCar, "acrobot": PopulationAcrobot}


def make_population_env(name: str, num_envs: int, max_steps: int | Any, reward_delay: int = 0) -> VectorEnv:
    """The numpy population env of ``env=name`` (``max_steps``: one limit or one per member) behind
    the reward delay of ``env.reward_delay`` (:mod:`introspective_dqn.envs.delay`; 0: none)."""
    env = POPULATION_ENVS[name](num_envs=num_envs, max_episode_steps=max_steps)
    return with_reward_delay(env, reward_delay)
