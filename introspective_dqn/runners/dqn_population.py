"""P DQN members in one process (``agent=dqn agent.learner=stacked``), optionally introspective.

The same algorithm as :mod:`introspective_dqn.runners.dqn` (DQN of Mnih et al. 2015 with
CleanRL's CartPole settings; introspective shaping of the paper's eq. 4 and Alg. 1 lines 14,
18–22 on the collected transitions), for P independent members at once. Read top to bottom:

* env — the numpy population env of ``env=`` (:class:`~introspective_dqn.envs.cartpole.PopulationCartPole`,
  or MountainCar / Acrobot from :mod:`introspective_dqn.envs.classic`; member k seeded with its
  own seed, gymnasium's dynamics; behind ``env.reward_delay``) as one batch-``[P]`` TorchRL env (``GymWrapper``, autoreset
  disabled: the collector resets a finished member through ``"_reset"``, so no bogus autoreset
  transition is collected);
* policy — ε-greedy over the members' stacked Q-networks
  (:class:`~introspective_dqn.learners.dqn_population.PopulationDQNLearner`), one action per member
  per env step; member k's draws come from its own random stream;
* collector — one TorchRL ``Collector`` step advances all P envs; a batch is ``[P, train_frequency]``;
* shaping — the collector's ``postproc`` is
  :class:`~introspective_dqn.transforms.BatchIntrospectiveShaping` over the members' queues (row k
  of the batch is member k's queue), F completed one step late by
  :class:`~introspective_dqn.transforms.TakenShapingStream` (``shaping.next_action=taken``);
* learner — one gradient step per member per batch once ``learning_starts`` frames (per member)
  are in: each member samples only its own transitions.  ``shaping.shape_at=sample`` replays the
  env reward and adds F under the current queue at sample time (a loss-side shaping: the replayed
  transitions then all share one potential, so F telescopes as in Ng et al. 1999), with â the
  online network's greedy action in s′; the rows' shaped return stays the collection-time one.
  With ``agent.sil_weight > 0`` each step adds the self-imitation loss on entries of the member's
  queue (learners/dqn_population.py); with ``shaping=none`` the queue is then fed without a
  potential (F = 0).

Member k of a ``seed=s`` population trains as a ``population=1 agent.learner=stacked`` run with
``seed=s+k`` (tests/runners/test_dqn_population_runner.py): its network is built under its own
seed, and its env, ε-greedy and replay streams are keyed by its seed alone.

``metrics.csv`` rows are written per episode end, member by member, with each member's own
frame count in ``env_steps``.  Checkpoints hold the learner (networks, Adam, replay, counters),
the queues, the embedding snapshot and the envs' random streams; as in the one-member loop the
collector's in-flight episodes restart on resume (docs/deviations.md).
"""

from __future__ import annotations

import time

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector

from introspective_dqn.config import Config, ConfigError
from introspective_dqn.core.shaping import shaping_reward
from introspective_dqn.core.similarity import EmbeddingSimilarity
from introspective_dqn.envs.classic import POPULATION_ENVS
from introspective_dqn.envs.torchrl_env import wrap_vec
from introspective_dqn.factories import Members, RhoSchedule, make_env, make_shaping
from introspective_dqn.learners.dqn_population import PopulationDQNLearner
from introspective_dqn.qfunctions.mlp import MLPQ
from introspective_dqn.runners.checkpoint import restore_shaping, shaping_state
from introspective_dqn.runners.episodes import EpisodeTally
from introspective_dqn.runners.harness import Job, RunContext
from introspective_dqn.transforms import (
    SHAPED_REWARD,
    SHAPING,
    BatchIntrospectiveShaping,
    TakenShapingStream,
)

__all__ = ["train_dqn_population"]


def member_networks(cfg: Config, seeds: list[int], obs_dim: int, n_actions: int) -> list[MLPQ]:
    """Member k's initial Q-network, built under ``torch.manual_seed(seeds[k])`` (as a one-member run)."""
    nets = []
    for s in seeds:
        torch.manual_seed(int(s))
        nets.append(MLPQ(obs_dim, n_actions, cfg.qfunction.hidden).to(cfg.device))
    torch.manual_seed(cfg.seed)
    return nets


def train_dqn_population(cfg: Config, out_dir: str, stop_after: int | None = None,
                         jobs: list[Job] | None = None):
    a, sh, dev = cfg.agent, cfg.shaping, torch.device(cfg.device)
    if cfg.env.name not in POPULATION_ENVS:
        raise ConfigError(f"agent.learner=stacked runs on env={'|'.join(POPULATION_ENVS)}, got env={cfg.env.name}")
    frames = cfg.train.frames if cfg.train.frames is not None else a.total_frames
    ctx = RunContext(cfg, out_dir, n_episodes=None, max_frames=frames, stop_after=stop_after, jobs=jobs)
    if ctx.finished_summary is not None:
        return ctx.finished_summary
    P = cfg.population
    members = Members([(j.cfg, j.cfg.population) for j in ctx.jobs]) if len(ctx.jobs) > 1 else None
    ctx.seed_everything()
    vec = make_env(cfg, ctx.seeds, members)  # the members' time limits and reward delays
    env = wrap_vec(vec, device=cfg.device)
    vec.reset(seed=ctx.seeds)  # member k's start states: its own generator (the collector's reset continues it)
    obs_dim, n_actions = int(vec.single_observation_space.shape[0]), int(vec.single_action_space.n)

    # ALGO LOGIC: the members' Q-networks, the learner and the shaping (queues, recorder, Φ)
    learner = PopulationDQNLearner(a, member_networks(cfg, ctx.seeds, obs_dim, n_actions), n_actions, frames,
                                   ctx.seeds, device=dev)
    similarity = snapshot = None
    if sh.name == "introspective" and cfg.similarity.name == "embedding":
        snapshot = learner.params.data.clone()  # h(s) of each member under its last synced parameters
        similarity = EmbeddingSimilarity(lambda x, member=None: learner.embed(
            snapshot if member is None else snapshot[member], x), bandwidth=cfg.similarity.bandwidth,
            bandwidth_scale=cfg.similarity.bandwidth_scale)
    potential, queue, recorder = make_shaping(cfg, obs_dim, n_actions, a.gamma, dev, similarity=similarity,
                                              members=members)
    shaper = stream = None
    f_gamma = sh.f_gamma(a.gamma)  # the γ of F (the agent's unless shaping.gamma is set)
    if potential is not None:
        shaper = BatchIntrospectiveShaping(potential, recorder, f_gamma, n_actions, sh.next_action,
                                           q_fn=lambda obs: learner.q_values(learner.params.data, obs))
        shaper.drop_truncated = sh.truncated == "drop"
        if sh.next_action == "taken":
            stream = TakenShapingStream(f_gamma)
    if sh.shape_at == "sample" and potential is not None:
        def sample_shaping(obs, action, next_obs, terminated):
            """F of replayed transitions under the queue of now (not of their collection)."""
            best = learner.q_values(learner.params.data, next_obs).argmax(-1)
            return shaping_reward(potential.phi(obs, action), potential.phi(next_obs, best), f_gamma, terminated)

        learner.shaping_fn = sample_shaping
    if a.sil_weight > 0:
        learner.sil_queue = queue  # self-imitation from the members' queues (made with or without Φ)
    refresh_every = cfg.similarity.refresh_every or (None if learner.hard else learner.sync_every)
    tally = EpisodeTally(P)  # every member's episode in flight, summed frame by frame

    rho_schedule = RhoSchedule.of(cfg, members)

    def episode_end(ends, lengths, returns, shaped, step):
        ctx.episodes.end(ends, lengths, returns, shaped, step, step=step)
        rho_schedule.step(potential, ctx.episodes.count, dev)

    loop = {"collected": 0, "t_sampling": 0.0, "t_training": 0.0}
    ctx.checkpoints.track_module("learner", learner)
    ctx.checkpoints.track("shaping", lambda: shaping_state(queue, similarity, None if snapshot is None else
                                               snapshot.flatten_keys(".").to_dict()),
              lambda st: restore_shaping(st, queue, similarity, None if snapshot is None else
                                         lambda d: snapshot.update_(TensorDict(d, [P]).unflatten_keys("."))))
    ctx.checkpoints.track("env", vec.get_state, lambda st: None)
    ctx.checkpoints.track("loop", lambda: dict(loop), loop.update)
    ctx.logs.watch(queue=queue, potential=potential, similarity=similarity)
    if ctx.resuming:
        ctx.restore()
        rho_schedule.step(potential, ctx.episodes.count, dev)  # ρ after the saved episode counts
        vec.set_state(ctx.checkpoints.saved("env"))  # the members' generators; in-flight episodes restart
        tally.restart(loop["collected"])
        print(f"resuming {out_dir} from its checkpoint at frame {loop['collected']} per member "
              f"(the in-flight episodes restart from fresh start states)")
    frames_seen = loop["collected"]  # env steps per member whose episodes are summed
    policy = TensorDictModule(learner.act, in_keys=["observation"], out_keys=["action"])
    # ENV: one collector batch is train_frequency frames of every member, [P, T]
    collector = Collector(env, policy, frames_per_batch=a.train_frequency * P,
                          total_frames=max(frames - loop["collected"], 1) * P, device=dev,
                          auto_register_policy_transforms=False, postproc=shaper)
    it = iter(collector)
    last_loss = last_q = torch.full((P,), float("nan"))
    with ctx.running(*ctx.progress(loop["collected"]), f"DQN P={P}"):
        while not ctx.done(loop["collected"]):
            t0 = time.perf_counter()
            batch = next(it)  # ENV STEP: train_frequency frames of every member, through the shaping
            if shaper is None and recorder is not None:  # a queue without Φ (self-imitation's): fed here
                record_batch(recorder, batch, drop_truncated=sh.truncated == "drop")
            loop["t_sampling"] += time.perf_counter() - t0
            before = loop["collected"]
            loop["collected"] = collected = before + batch.shape[-1]
            learner.step_exploration(batch.shape[-1])
            ctx.advance(batch.shape[-1])

            # ALGO LOGIC: F per transition (completed one step late with next_action=taken)
            if stream is not None:
                batch = stream.push(batch)
            env_reward = batch.get(("next", "reward"))
            if potential is not None and sh.shape_at == "collection":
                batch.set(("next", "reward"), batch.get(("next", SHAPED_REWARD)))
            T = batch.shape[-1]  # the episode sums: rows for the episodes that end in the batch
            tally.add_frames(env_reward.reshape(P, T).numpy(),
                             batch.get(("next", SHAPING)).reshape(P, T).numpy() if potential is not None else None,
                             batch.get(("next", "done")).reshape(P, T).numpy(), frames_seen, episode_end)
            frames_seen += T
            learner.extend(batch)

            # ALGO LOGIC: gradient_steps gradient steps per member per batch once learning_starts frames are in
            if learner.ready(collected):
                t0 = time.perf_counter()
                for _ in range(a.gradient_steps):
                    last_loss, sample, synced = learner.update()
                    ctx.logs.check_finite(last_loss, collected)  # never train on a diverged net
                    if similarity is not None and (learner.n_updates % refresh_every == 0 if refresh_every else synced):
                        snapshot.update_(learner.params.data)  # the embedding follows the target network
                        similarity.refresh()
                loop["t_training"] += time.perf_counter() - t0
                if ctx.logs.due(collected):
                    last_q = learner.mean_q(sample)
            if ctx.logs.due(collected):
                ctx.logs.log(collected, {"charts/epsilon": learner.epsilon,
                                    "losses/td_loss": [float(last_loss[sl].mean()) for sl in ctx.members],
                                    "losses/q_values": [float(last_q[sl].mean()) for sl in ctx.members],
                                    **({} if learner.last_sil_loss is None else {"losses/sil_loss": [
                                        float(learner.last_sil_loss[sl].mean()) for sl in ctx.members]}),
                                    "time/sampling": loop["t_sampling"], "time/training": loop["t_training"]},
                        td=False)
            if ctx.stop.requested():
                break
            ctx.checkpoints.maybe(collected, before)
    collector.shutdown()
    return ctx.finish(loop["collected"], {
        "time_sampling": loop["t_sampling"], "time_training": loop["t_training"], "n_updates": learner.n_updates,
        "embedding_refreshes": similarity.n_refreshes if similarity is not None else 0})


def record_batch(recorder, batch, drop_truncated: bool = False) -> None:
    """Alg. 1 lines 14, 18–22 on a collector batch ``[P, T]`` without a potential: its steps into
    the members' episodes, the finished episodes into their queues (``drop_truncated``: the
    time-limited ones cleared instead)."""
    P, T = batch.shape
    act = batch.get("action")
    act = act.reshape(P, T, -1).argmax(-1) if act.dim() > 2 else act.reshape(P, T)
    nxt = batch.get("next")
    term, trunc = nxt.get("terminated").reshape(P, T), nxt.get("truncated").reshape(P, T)
    recorder.record_batch(batch.get("observation").reshape(P, T, -1).float(), act.long(),
                          nxt.get("reward").reshape(P, T).float(), term | trunc,
                          cut=(trunc & ~term) if drop_truncated else None)
