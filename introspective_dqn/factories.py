"""Build a run's parts from its config: the env, the Q-function, the shaping (queue, recorder, Φ).

The runners (:mod:`introspective_dqn.runners`) call these; nothing here trains.  The
shaping follows the paper: ``shaping=introspective`` is the queue potential of eq. 4
over a FILTER queue (Alg. 2) fed by the episode recorder (Alg. 1 lines 14, 18–22),
seeded with demonstrations if given (§3.3); ``shaping=rlfd`` is Brys et al.'s static
demonstration potential (eq. 2).  ρ may follow a schedule over a member's episodes
(§5's future work, :class:`RhoSchedule`).
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
import torch

from introspective_dqn.config import Config, ConfigError, UserError
from introspective_dqn.core.demos import DemoFormatError, Demonstrations, load_demos
from introspective_dqn.core.potential import (
    DemonstrationPotential,
    EmbeddingQueuePotential,
    Potential,
    QueuePotential,
)
from introspective_dqn.core.queue import ExperienceQueue
from introspective_dqn.core.shaping import IntrospectionRecorder
from introspective_dqn.core.similarity import (
    EmbeddingSimilarity,
    GaussianSimilarity,
    Similarity,
    TileSimilarity,
)
from introspective_dqn.envs import ENV_IDS, worst_return
from introspective_dqn.envs.classic import POPULATION_ENVS, make_population_env
from introspective_dqn.envs.delay import with_reward_delay
from introspective_dqn.qfunctions.tile import LinearQ, OneHotCoder, TileCoder

__all__ = ["make_env", "make_tile_coder", "make_qfunction", "make_q_network", "make_similarity", "make_shaping",
           "load_demos_for", "RhoSchedule", "Members", "q_floor_of"]


class Members:
    """The per-member view of several jobs trained as one population (``hydra/launcher=population``).

    ``jobs``: ``(config, population)`` of each job in member order.  :meth:`value` gives a key's
    value for every member: the float itself when every member has the same (so a one-job
    population takes exactly today's scalar path), else a ``[P]`` tensor (float64 unless
    ``dtype`` says otherwise; the learner and the shaping core turn it into their own dtypes
    exactly as they turn the float).
    """

    def __init__(self, jobs: list[tuple[Config, int]]):
        self.cfgs = [cfg for cfg, n in jobs for _ in range(n)]

    def values(self, get) -> list:
        return [get(c) for c in self.cfgs]

    def value(self, get, dtype=torch.float64):
        vals = self.values(get)
        if all(v == vals[0] for v in vals):
            return vals[0]
        return torch.tensor(vals, dtype=dtype)


# ------------------------------------------------------------------- envs
def make_env(cfg: Config, seeds: list[int] | None = None, members: Members | None = None):
    """The population's vector env: P copies, autoreset disabled (finished members are reset by us);
    member k's emulator is seeded ``seeds[k]`` (default ``cfg.seed + k``; CartPole is seeded at reset).
    ``members``: CartPole, MountainCar or Acrobot members with their own time limits (``env.max_steps``);
    every env's members with their own ``env.reward_delay`` (introspective_dqn/envs/delay.py)."""
    e = cfg.env
    delay = e.reward_delay if members is None else members.values(lambda c: c.env.reward_delay)
    if e.name in POPULATION_ENVS:  # CartPole, MountainCar, Acrobot: seeded at reset
        limit = e.max_steps if members is None else members.values(lambda c: c.env.max_steps)
        return make_population_env(e.name, cfg.population, limit, delay)
    if e.name == "mario":
        from introspective_dqn.envs.mario import make_mario_vector_env

        return with_reward_delay(make_mario_vector_env(
            cfg.population, seeds=seeds or [cfg.seed + k for k in range(cfg.population)], mode=e.vector_mode,
            world=e.world, stage=e.stage, frame_skip=e.frame_skip, max_steps=e.max_steps,
            reward_weights=asdict(e.reward),
        ), delay)
    raise ConfigError(f"env={e.name} is not supported")


# ------------------------------------------------------------- Q-functions
def has_tile_box(cfg: Config) -> bool:
    """Whether ``env`` gives a box for the tile coder (``env.tile_low``/``tile_high``: CartPole,
    MountainCar, Acrobot; Mario's integer features are one-hot coded instead)."""
    return hasattr(cfg.env, "tile_low") and hasattr(cfg.env, "tile_high")


def make_tile_coder(cfg: Config, device: torch.device | str | None = None) -> TileCoder:
    """The tile coder of ``qfunction=tile`` over the box ``env.tile_low`` … ``env.tile_high``."""
    return TileCoder.from_config(cfg.env, cfg.qfunction, device=device)


def make_qfunction(cfg: Config, env, n_actions: int, device: torch.device) -> LinearQ:
    """Tile coding over the env's box (CartPole, MountainCar, Acrobot); on Mario's integer features
    one tiling per feature with one tile per value (a one-hot code, see docs/mario.md)."""
    if has_tile_box(cfg):
        coder = make_tile_coder(cfg, device)
    else:
        space = env.single_observation_space
        coder = OneHotCoder(space.low.astype(np.int64), space.high.astype(np.int64), device=device)
    return LinearQ(coder, n_actions, cfg.population, device=device, init=cfg.qfunction.init)


def make_q_network(cfg: Config, obs_dim: int, n_actions: int):
    """``observation -> action_value`` for DQN: ``qfunction=mlp`` (with ``embed``) or ``qfunction=tile``."""
    from introspective_dqn.qfunctions.mlp import make_mlp_qnet, make_tile_qnet

    q = cfg.qfunction
    if q.name == "mlp":
        return make_mlp_qnet(obs_dim, n_actions, q.hidden)
    if q.name == "tile" and has_tile_box(cfg):
        return make_tile_qnet(make_tile_coder(cfg), n_actions)
    raise ConfigError(f"qfunction={q.name} is not supported by agent={cfg.agent.name} on env={cfg.env.name}")


# ----------------------------------------------------------------- shaping
class RhoSchedule:
    """ρ of eq. 4 for every member as its episodes go by (``shaping.rho_schedule``: constant,
    linear or exponential from ``rho`` to ``rho_end`` over ``rho_decay_episodes``; §5's future
    work).  The one owner of ρ's schedule: each run builds one (:meth:`of`), always ``[P]`` (each
    member its job's values), and steps it at episode ends (:meth:`step`); the schedule has no
    state of its own, ρ being a function of the episode counts that the run checkpoints."""

    def __init__(self, kind: str, rho: torch.Tensor, rho_end: torch.Tensor, decay: torch.Tensor):
        self.kind, self.rho, self.rho_end, self.decay = kind, rho, rho_end, decay

    @classmethod
    def of(cls, cfg: Config, members: Members | None = None) -> RhoSchedule:
        """The schedule of ``cfg``'s ``population`` members (``members``: each its own job's keys)."""
        def per_member(get) -> torch.Tensor:
            vals = [float(get(cfg))] * cfg.population if members is None else [float(v) for v in members.values(get)]
            return torch.tensor(vals, dtype=torch.float64)

        return cls(cfg.shaping.rho_schedule, per_member(lambda c: c.shaping.rho),
                   per_member(lambda c: c.shaping.rho_end), per_member(lambda c: c.shaping.rho_decay_episodes))

    def at(self, episodes, rows=None) -> torch.Tensor:
        """ρ (float32) of the members ``rows`` (default: all) after ``episodes`` finished episodes each."""
        e = torch.as_tensor(np.asarray(episodes)).double()
        rho, rho_end, decay = self.rho, self.rho_end, self.decay
        if rows is not None:
            idx = torch.as_tensor(np.asarray(rows))
            rho, rho_end, decay = rho[idx], rho_end[idx], decay[idx]
        if self.kind == "linear":
            out = rho + (rho_end - rho) * (e / decay).clamp(max=1.0)
        elif self.kind == "exponential":
            out = rho_end + (rho - rho_end) * torch.exp(-e / decay)
        else:
            out = rho.expand_as(e).clone()
        return out.float()

    def step(self, potential: Potential | None, episodes, device, rows=None) -> None:
        """Set ``potential``'s ρ for the members ``rows`` (its rows) after ``episodes`` episodes;
        a constant ρ is left as it was built."""
        if potential is not None and self.kind != "constant":
            potential.rho = self.at(episodes, rows).to(device)


def load_demos_for(cfg: Config, obs_dim: int, n_actions: int) -> Demonstrations | None:
    """``demos=PATH`` checked against the env (one-line error on a bad file), or None."""
    if cfg.demos is None:
        return None
    try:
        return load_demos(cfg.demos, obs_dim=obs_dim, n_actions=n_actions, env_id=ENV_IDS[cfg.env.name])
    except DemoFormatError as e:
        raise UserError(str(e)) from None


def make_similarity(cfg: Config, obs_dim: int, dev: torch.device, members: Members | None = None) -> Similarity:
    """g of eq. 1 on raw states (``similarity=raw``; ``members``: one σ per member) or the tile-overlap
    similarity (``similarity=tile``)."""
    if cfg.similarity.name == "tile":
        return TileSimilarity(make_tile_coder(cfg, dev))
    def sigma_of(c: Config) -> list[float]:
        sigma = c.similarity.sigma if c.similarity.sigma is not None else c.env.sigma
        if len(sigma) not in (1, obs_dim):
            raise ConfigError(f"similarity.sigma needs 1 or {obs_dim} values, got {len(sigma)}")
        return list(sigma) * (obs_dim if len(sigma) == 1 else 1)

    sigmas = [sigma_of(cfg)] if members is None else members.values(sigma_of)
    if all(s == sigmas[0] for s in sigmas):
        sigmas = sigmas[:1]
    sigma_t = torch.tensor(sigmas, dtype=torch.float32)  # float32, then GaussianSimilarity's 1/σ
    return GaussianSimilarity(sigma=sigma_t[0] if len(sigmas) == 1 else sigma_t).to(dev)


def make_shaping(cfg: Config, obs_dim: int, n_actions: int, gamma: float | torch.Tensor, dev: torch.device,
                 similarity: Similarity | None = None, members: Members | None = None):
    """The potential (and, for introspection, the queue and episode recorder) of ``cfg.shaping``.

    ``similarity`` overrides the one ``cfg.similarity`` names (the neural learners pass their
    :class:`~introspective_dqn.core.similarity.EmbeddingSimilarity`, which gets an
    :class:`~introspective_dqn.core.potential.EmbeddingQueuePotential`).  ``members``: the members'
    own ρ (and schedule keys), σ, time limits and whether demos seed their queues; ``gamma`` is
    then a float or the members' ``[P]`` γ.  Self-imitation (``agent.sil_weight > 0``) needs the
    queue and recorder without a potential too: with ``shaping=none`` they come without one.
    Returns ``(potential or None, queue or None, recorder or None)``.
    """
    sh = cfg.shaping
    seeded = None if members is None else members.values(lambda c: c.demos is not None)
    source = cfg if members is None else next((c for c in members.cfgs if c.demos is not None), cfg)
    demos = load_demos_for(source, obs_dim, n_actions)
    sil = any(getattr(c.agent, "sil_weight", 0.0) > 0 for c in ([cfg] if members is None else members.cfgs))
    if sh.name == "none" and not sil:
        return None, None, None
    if sh.name != "none" and similarity is None:  # shaping=none here: self-imitation's queue alone, F = 0
        similarity = make_similarity(cfg, obs_dim, dev, members)
    rho = None if sh.name == "none" else RhoSchedule.of(cfg, members).at(np.zeros(cfg.population, dtype=np.int64)).to(dev)
    if sh.name == "rlfd":  # every member has the demos (config.check_combination)
        return DemonstrationPotential.from_demos(demos.to(dev), similarity, rho=rho).to(dev), None, None
    queue = ExperienceQueue(sh.capacity, obs_dim, cfg.population, device=dev)
    if demos is not None:  # §3.3: demonstrations initialise the queue (of the members that have them)
        mask = None if seeded is None or all(seeded) else torch.tensor(seeded, device=dev)
        demos.seed_queue(queue, gamma, members=mask)
    max_len = cfg.env.max_steps if members is None else max(members.values(lambda c: c.env.max_steps))
    recorder = IntrospectionRecorder(queue, gamma, max_len=max_len, obs_dim=obs_dim)
    if sh.name == "none":
        return None, queue, recorder
    kind = EmbeddingQueuePotential if isinstance(similarity, EmbeddingSimilarity) else QueuePotential
    return kind(queue, similarity, rho=rho, mode=sh.mode, n_actions=n_actions, normalize=sh.normalize,
                q_floor=q_floor_of(cfg, gamma, members)), queue, recorder


def q_floor_of(cfg: Config, gamma: float | torch.Tensor, members: Members | None = None):
    """``shaping.q_floor`` as :class:`~introspective_dqn.core.potential.QueuePotential` takes it: ``"none"``,
    ``"queue_min"``, or for ``env_min`` the worst return the env allows
    (:func:`~introspective_dqn.envs.worst_return`; ``gamma`` a float or the members' ``[P]`` γ and
    ``members`` their own time limits and reward delays: a ``[P]`` float64 floor where they differ)."""
    kind = cfg.shaping.q_floor
    if kind != "env_min":
        return kind
    T, K = cfg.env.max_steps, cfg.env.reward_delay
    if members is not None:  # the members' own time limits and delays, where they differ
        T, K = (v[0] if all(x == v[0] for x in v) else torch.tensor(v)
                for v in (members.values(lambda c: c.env.max_steps), members.values(lambda c: c.env.reward_delay)))
    if isinstance(gamma, torch.Tensor) and gamma.dim() == 0:
        gamma = float(gamma)
    floor = worst_return(cfg.env.name, gamma, T, K)
    return float(floor) if isinstance(floor, torch.Tensor) and floor.numel() == 1 else floor
