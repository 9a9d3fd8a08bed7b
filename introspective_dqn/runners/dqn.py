"""DQN, optionally introspective, on TorchRL: a ``Collector`` feeding the DQN learner, CleanRL style.

Read top to bottom:

* env — ``GymWrapper`` over ``gymnasium.make_vec`` (sync, autoreset DISABLED,
  :mod:`introspective_dqn.envs.torchrl_env`), one sub-env.  Episode lengths and returns are
  summed per collector batch (:class:`~introspective_dqn.runners.episodes.EpisodeTally`), not by
  TorchRL's ``StepCounter`` / ``RewardSum``: those cost 1.06× the run time here (docs/deviations.md);
* policy — the Q-network (``qfunction=mlp``: ``observation -> embed -> action_value``;
  ``qfunction=tile``: a linear head over tiles), ``QValueModule`` and ε-greedy
  (:class:`~introspective_dqn.learners.dqn.DQNLearner`);
* shaping — the collector's ``postproc`` is
  :class:`~introspective_dqn.transforms.BatchIntrospectiveShaping`, the per-batch form of the
  :class:`~introspective_dqn.transforms.IntrospectiveShaping` transform (queue, recorder and
  Φ of eq. 4; Alg. 1 lines 14, 18–22).  F = γΦ(s′, a′) − Φ(s, a) is completed one step late
  (``shaping.next_action=taken``) by :class:`~introspective_dqn.transforms.TakenShapingStream`,
  or at collection time (``greedy``), and enters the loss as ``("next", "reward") = r + F``;
  the unshaped reward stays under ``("next", "env_reward")``;
* ``gradient_steps`` gradient steps (default one) per ``train_frequency`` frames once ``learning_starts`` frames are in.

With ``similarity=embedding`` the potential compares penultimate activations of a
*snapshot* of the Q-network's trunk, copied from the online network at each target sync
(or every ``similarity.refresh_every`` gradient steps); the queue's entry embeddings are
cached in between.  One member per process (``population=1``); P members in one process:
:mod:`introspective_dqn.runners.dqn_population` (``agent.learner=stacked``).

Checkpoints hold the learner (networks, Adam, the replay buffer, ε, the update count),
the queue, the embedding snapshot, the RNGs and the counters.  The collector's in-flight
episode is not snapshotted: a resumed run starts a new episode (its partial steps stay in
the buffer as real transitions, but no ``metrics.csv`` row is written for it), so the
resume is complete but not bit-exact (docs/deviations.md).
"""

from __future__ import annotations

import copy
import time

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv
from torchrl.modules import QValueModule

from introspective_dqn.config import Config
from introspective_dqn.core.similarity import EmbeddingSimilarity
from introspective_dqn.envs.delay import with_reward_delay
from introspective_dqn.envs.torchrl_env import make_gym_vec, wrap_vec
from introspective_dqn.factories import RhoSchedule, make_q_network, make_shaping
from introspective_dqn.learners.dqn import DQNLearner
from introspective_dqn.runners.checkpoint import (
    restore_rng,
    restore_shaping,
    rng_state,
    shaping_state,
)
from introspective_dqn.runners.episodes import EpisodeTally
from introspective_dqn.runners.harness import RunContext
from introspective_dqn.transforms import (
    SHAPED_REWARD,
    SHAPING,
    BatchIntrospectiveShaping,
    TakenShapingStream,
)

__all__ = ["train_dqn"]

def train_dqn(cfg: Config, out_dir: str, stop_after: int | None = None) -> dict:
    a, sh, dev = cfg.agent, cfg.shaping, torch.device(cfg.device)
    frames = cfg.train.frames if cfg.train.frames is not None else a.total_frames
    ctx = RunContext(cfg, out_dir, n_episodes=None, max_frames=frames, stop_after=stop_after)
    if ctx.finished_summary is not None:
        return ctx.finished_summary

    ctx.seed_everything()
    vec = make_gym_vec(cfg.env.name, num_envs=1, max_steps=cfg.env.max_steps)
    base_env = wrap_vec(with_reward_delay(vec, cfg.env.reward_delay), seed=cfg.seed, device=cfg.device)
    obs_dim = int(base_env.observation_spec["observation"].shape[-1])
    n_actions = int(base_env.action_spec.space.n)

    # ALGO LOGIC: Q-network and greedy actor; shaping (queue, recorder, potential)
    qnet = make_q_network(cfg, obs_dim, n_actions).to(dev)
    actor = TensorDictSequential(qnet, QValueModule(spec=base_env.action_spec_unbatched, action_value_key="action_value"))
    similarity = snapshot_net = None
    if sh.name == "introspective" and cfg.similarity.name == "embedding":
        snapshot_net = copy.deepcopy(qnet[0].module).requires_grad_(False)  # h(s) under the last synced parameters
        similarity = EmbeddingSimilarity(snapshot_net, bandwidth=cfg.similarity.bandwidth,
                                         bandwidth_scale=cfg.similarity.bandwidth_scale)
    potential, queue, recorder = make_shaping(cfg, obs_dim, n_actions, a.gamma, dev, similarity=similarity)
    env = TransformedEnv(base_env)
    stream = shaper = None
    if potential is not None:
        def greedy_q(obs: torch.Tensor) -> torch.Tensor:
            return qnet(TensorDict({"observation": obs}, batch_size=obs.shape[:-1]))["action_value"]

        # one Φ query per collector batch (and episode end) instead of one per env step
        f_gamma = sh.f_gamma(a.gamma)  # the γ of F (the agent's unless shaping.gamma is set)
        shaper = BatchIntrospectiveShaping(potential, recorder, f_gamma, n_actions, sh.next_action, q_fn=greedy_q)
        if sh.next_action == "taken":
            stream = TakenShapingStream(f_gamma)
    learner = DQNLearner(a, actor, base_env.action_spec, frames, dev)
    refresh_every = cfg.similarity.refresh_every or (None if learner.hard else learner.sync_every)

    # trajectory ids of this process start at traj_base (unique across resumes, SliceSampler reads them)
    loop = {"steps_seen": 0, "collected": 0, "t_sampling": 0.0, "t_training": 0.0, "traj_next": 0}
    ctx.checkpoints.track_module("learner", learner)
    ctx.checkpoints.track("shaping", lambda: shaping_state(queue, similarity,
                                               snapshot_net.state_dict() if snapshot_net is not None else None),
              lambda st: restore_shaping(st, queue, similarity,
                                         snapshot_net.load_state_dict if snapshot_net is not None else None))
    ctx.checkpoints.track("rng", lambda: rng_state(vec.envs), lambda st: None)
    ctx.checkpoints.track("loop", lambda: dict(loop), loop.update)
    ctx.logs.watch(queue=queue, potential=potential, similarity=similarity)
    rho_schedule = RhoSchedule.of(cfg)
    if ctx.resuming:
        ctx.restore()
        rho_schedule.step(potential, ctx.episodes.count, dev)  # ρ after the saved episode counts
        restore_rng(ctx.checkpoints.saved("rng"), vec.envs, process=False)
        print(f"resuming {out_dir} from its checkpoint at frame {loop['collected']}, episode "
              f"{int(ctx.episodes.count[0])} (the in-flight episode restarts from a fresh start state)")
    traj_base = loop["traj_next"]
    tally = EpisodeTally(1)  # the episode in flight restarts on a resume (the collector's env is new)
    tally.restart(loop["steps_seen"])


    def episode_end(members, lengths, returns, shaped, step):
        ctx.episodes.end(members, lengths, returns, shaped, step, step=step)
        rho_schedule.step(potential, ctx.episodes.count, dev)
    last_loss = last_q = float("nan")
    # ENV: the collector gets the frames still to go
    collector = Collector(env, learner.policy, frames_per_batch=a.train_frequency,
                          total_frames=max(frames - loop["collected"], 1), device=dev,
                          auto_register_policy_transforms=False, postproc=shaper)
    it = iter(collector)
    if ctx.resuming:  # after the collector's set-up draws: the run continues the saved streams
        restore_rng(ctx.checkpoints.saved("rng"), envs=False)
    with ctx.running(*ctx.progress(loop["collected"]), "DQN"):
        while not ctx.done(loop["collected"]):
            t0 = time.perf_counter()
            batch = next(it)  # ENV STEP: train_frequency frames through the shaping postproc
            loop["t_sampling"] += time.perf_counter() - t0
            before = loop["collected"]
            loop["collected"] = collected = before + batch.numel()
            learner.exploration.step(batch.numel())
            ctx.advance(batch.numel())

            # ALGO LOGIC: F per transition (taken: completed one step late; greedy: by the postproc)
            if stream is not None:
                batch = stream.push(batch)
            env_reward = batch.get(("next", "reward"))
            if potential is not None:
                batch.set(("next", "env_reward"), env_reward.clone())
                batch.set(("next", "reward"), batch.get(("next", SHAPED_REWARD)))
            loop["steps_seen"] += record_episodes(tally, batch, env_reward, potential is not None, loop["steps_seen"],
                                                  episode_end)
            if traj_base:  # trajectory ids stay unique across a resume
                batch.set(("collector", "traj_ids"), batch.get(("collector", "traj_ids")) + traj_base)
            loop["traj_next"] = max(loop["traj_next"], int(batch.get(("collector", "traj_ids")).max()) + 1)
            learner.rb.extend(batch.reshape(-1))

            # ALGO LOGIC: gradient_steps gradient steps per batch once learning_starts frames are in
            if learner.ready(collected):
                t0 = time.perf_counter()
                for _ in range(a.gradient_steps):
                    last_loss, sample, synced = learner.update()
                    ctx.logs.check_finite(torch.tensor([last_loss]), collected)  # never train on a diverged net
                    # the embedding snapshot follows the target network (or every refresh_every updates)
                    if similarity is not None and (learner.n_updates % refresh_every == 0 if refresh_every else synced):
                        snapshot_net.load_state_dict(qnet[0].module.state_dict())
                        similarity.refresh()
                loop["t_training"] += time.perf_counter() - t0
                if ctx.logs.due(collected):
                    last_q = learner.mean_q(sample)
            if ctx.logs.due(collected):
                ctx.logs.log(collected, {"charts/epsilon": learner.epsilon, "losses/td_loss": last_loss,
                                    "losses/q_values": last_q, "time/sampling": loop["t_sampling"],
                                    "time/training": loop["t_training"]}, td=False)
            if ctx.stop.requested():
                break
            ctx.checkpoints.maybe(collected, before)
    collector.shutdown()
    return ctx.finish(loop["collected"], {
        "time_sampling": loop["t_sampling"], "time_training": loop["t_training"], "n_updates": learner.n_updates,
        "embedding_refreshes": similarity.n_refreshes if similarity is not None else 0})


def record_episodes(tally: EpisodeTally, batch, env_reward, shaped: bool, step0: int, on_end) -> int:
    """The one member's frames of ``batch`` through the episode sums (``on_end`` writes a row per
    episode that ends in it); returns the number of frames."""
    n = batch.numel()
    tally.add_frames(env_reward.reshape(1, n).numpy(),
                     batch.get(("next", SHAPING)).reshape(1, n).numpy() if shaped else None,
                     batch.get(("next", "done")).reshape(1, n).numpy(), step0, on_end)
    return n
