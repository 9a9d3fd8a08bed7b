"""The environments: population CartPole (paper §4.1), the 27-feature Super Mario env (§4.2),
the sparse-reward MountainCar and Acrobot (``classic``), the reward delay (``delay``) and their
TorchRL views.

:data:`ENV_IDS` maps each ``env=`` config name to the Gymnasium id its demonstrations are
recorded on (``demos.env_id``); it is the one list of supported envs.

:data:`REWARD_MIN` holds each env's lowest per-step reward and :func:`worst_return` the worst
discounted return an episode can have, ``min(0, r_min) * sum_{t<T} gamma^t`` (the floor of the
introspective potential's q under ``shaping.q_floor=env_min``, docs/deviations.md "Negative
returns: where Phi's zero is"; eq. 4's q is such a return, eq. 3).
"""

ENV_IDS = {"cartpole": "CartPole-v1", "mario": "introspective_dqn/MarioFeatures-v0",
           "mountaincar": "MountainCar-v0", "acrobot": "Acrobot-v1"}

#: each env's lowest reward of one step (None: no finite bound is stated).  CartPole +1 a step;
#: MountainCar -1 a step; Acrobot -1 a step (0 on the terminal step); Mario: its weighted
#: feature rewards (docs/mario.md) give no stated bound
REWARD_MIN = {"cartpole": 1.0, "mountaincar": -1.0, "acrobot": -1.0, "mario": None}


def worst_return(env: str, gamma, max_steps, reward_delay=0):
    """The lowest discounted return (to go, from any step: eq. 4's q, eq. 3) of an episode of
    ``env`` under the time limit ``max_steps`` (T): ``min(0, r_min) * sum_{t<T} gamma^t``
    (gamma = 1: ``min(0, r_min) * T``).

    ``gamma``: a float (gives a float) or a ``[P]`` tensor of the members' gammas (gives a
    float64 ``[P]`` tensor); ``max_steps`` and ``reward_delay`` an int or one int per member.
    A reward delay K >= 2 (``env.reward_delay``, rewards paid in lumps every K steps and at the
    end, envs/delay.py) keeps an episode's return from its first step within the bound, but a
    return to go from a payment step starts with a lump of up to K rewards undiscounted, so with
    gamma < 1 the bound is the lowest return to go of a r_min-a-step episode of any length <= T
    under that delay (:func:`_worst_lumped`; gamma = 1: ``min(0, r_min) * T`` either way).  An
    env with no stated bound (Mario) is a one-line :class:`~introspective_dqn.config.ConfigError`."""
    from introspective_dqn.config import ConfigError

    if env not in REWARD_MIN:
        raise ConfigError(f"shaping.q_floor=env_min: env={env} has no stated lowest reward")
    r_min = REWARD_MIN[env]
    if r_min is None:
        raise ConfigError(f"shaping.q_floor=env_min: env={env} states no lowest per-step reward; "
                          "use shaping.q_floor=queue_min or none")
    import torch

    g = torch.as_tensor(gamma, dtype=torch.float64)
    T = torch.as_tensor(max_steps, dtype=torch.int64)
    K = torch.as_tensor(reward_delay, dtype=torch.int64)
    if g.dim() == 0 and T.dim() == 0 and K.dim() == 0:
        if int(K) >= 2 and float(gamma) < 1.0:
            return min(0.0, r_min) * _worst_lumped(float(gamma), int(max_steps), int(K))
        return min(0.0, r_min) * float(sum(float(gamma) ** t for t in range(int(max_steps))))
    g, T, K = torch.broadcast_tensors(g.reshape(-1), T.reshape(-1), K.reshape(-1))
    t = torch.arange(int(T.max()), dtype=torch.float64)
    disc = torch.where(t[None, :] < T[:, None], g[:, None] ** t[None, :], 0.0).sum(1)  # sum_{t<T_k} gamma_k^t
    lumped = ((K >= 2) & (g < 1.0)).nonzero().flatten().tolist()
    for k in lumped:  # once at setup, members with a delay
        disc[k] = _worst_lumped(float(g[k]), int(T[k]), int(K[k]))
    return min(0.0, r_min) * disc


def _worst_lumped(gamma: float, T: int, K: int) -> float:
    """The largest ``sum_{s>=t} gamma^(s-t) n_s`` over episodes of length L <= T and steps t, where
    step s pays n_s units: K at every K-th step of the episode, the remainder at its last, else 0
    (the return to go of a -1-a-step episode under ``env.reward_delay=K``, negated)."""
    import numpy as np

    L = np.arange(1, T + 1)[:, None]  # [T, 1] episode lengths
    s = np.arange(T)[None, :]  # [1, T] steps
    n = np.where(s == L - 1, (L - 1) % K + 1, np.where((s < L - 1) & ((s + 1) % K == 0), K, 0)).astype(np.float64)
    q, worst = np.zeros(T), 0.0
    for t in range(T - 1, -1, -1):  # returns to go of every length at once, backwards over steps
        q = n[:, t] + gamma * q
        worst = max(worst, float(q.max()))
    return worst


__all__ = ["ENV_IDS", "REWARD_MIN", "worst_return"]
