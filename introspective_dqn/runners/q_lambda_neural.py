"""Watkins Q(λ) with a neural Q on TorchRL's CartPole, optionally introspective (paper Alg. 1).

The loop of :mod:`introspective_dqn.runners.q_lambda` with the tile Q replaced by P
stacked MLPs (:class:`~introspective_dqn.learners.q_lambda_neural.NeuralWatkinsQLambda`)
and the env by a TorchRL ``GymWrapper`` (sub-env k = member k) stepped with
``step_and_maybe_reset``: lines 6–7 (first action), 10–12 (step, a′), 13 (F and the
update), 14 (record) and 18–22 (MC returns and FILTER at an episode's end).  With
``similarity=embedding`` Φ compares h(s) under a trunk snapshot refreshed every
``similarity.refresh_every`` steps.

Checkpoints hold every member's θ and traces, the step counter that keys the ε streams,
the queue, the embedding snapshot and the RNGs (gymnasium's included).  The TorchRL env's
in-flight episodes are not snapshotted: a resumed run restarts them (no ``metrics.csv``
row is written for a half episode), so this resume is complete but not bit-exact
(docs/deviations.md).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from introspective_dqn.config import Config
from introspective_dqn.core.potential import phi_at
from introspective_dqn.core.rng import Purpose
from introspective_dqn.core.shaping import shape_step
from introspective_dqn.envs.delay import with_reward_delay
from introspective_dqn.envs.torchrl_env import make_gym_vec, wrap_vec
from introspective_dqn.factories import RhoSchedule, make_shaping
from introspective_dqn.learners.q_lambda_neural import NeuralWatkinsQLambda, TrunkSnapshot
from introspective_dqn.qfunctions.mlp import MLPQ
from introspective_dqn.runners.checkpoint import (
    restore_rng,
    restore_shaping,
    rng_state,
    shaping_state,
)
from introspective_dqn.runners.episodes import EpisodeTally
from introspective_dqn.runners.harness import RunContext

__all__ = ["train_q_lambda_neural"]


def train_q_lambda_neural(cfg: Config, out_dir: str, stop_after: int | None = None) -> dict:
    P, a, qc, cpu = cfg.population, cfg.agent, cfg.qfunction, torch.device("cpu")
    ctx = RunContext(cfg, out_dir, stop_after=stop_after)
    if ctx.finished_summary is not None:
        return ctx.finished_summary

    ctx.seed_everything()  # then member k's network is initialised from seed + k
    vec = make_gym_vec(cfg.env.name, num_envs=P, max_steps=cfg.env.max_steps)
    env = wrap_vec(with_reward_delay(vec, cfg.env.reward_delay), seed=cfg.seed)
    obs_dim = int(env.observation_spec["observation"].shape[-1])
    n_actions = int(env.action_spec_unbatched.space.n)
    models = []
    for s in ctx.seeds:
        torch.manual_seed(s)
        models.append(MLPQ(obs_dim, n_actions, qc.hidden))
    agent = NeuralWatkinsQLambda(models, a.gamma, a.lam, qc.alpha, a.epsilon, ctx.seeds, optimizer=qc.optimizer)

    # ALGO LOGIC: shaping (queue, recorder, potential); embedding = the trunk under a parameter snapshot
    snapshot = similarity = None
    if cfg.shaping.name == "introspective" and cfg.similarity.name == "embedding":
        snapshot = TrunkSnapshot(agent, models[0].trunk, bandwidth=cfg.similarity.bandwidth,
                                 bandwidth_scale=cfg.similarity.bandwidth_scale)
        similarity = snapshot.similarity
    potential, queue, recorder = make_shaping(cfg, obs_dim, n_actions, a.gamma, cpu, similarity=similarity)
    rho_schedule = RhoSchedule.of(cfg)
    f_gamma = cfg.shaping.f_gamma(a.gamma)  # the γ of F (the agent's unless shaping.gamma is set)
    refresh_every = cfg.similarity.refresh_every or 500
    tally = EpisodeTally(P)

    ctx.checkpoints.track_module("agent", agent)
    ctx.checkpoints.track("shaping", lambda: shaping_state(queue, similarity,
                                               snapshot.state_dict() if snapshot is not None else None),
              lambda st: restore_shaping(st, queue, similarity,
                                         snapshot.load_state_dict if snapshot is not None else None))
    ctx.checkpoints.track("rng", lambda: rng_state(vec.envs), lambda st: restore_rng(st, vec.envs))
    ctx.logs.watch(queue=queue, potential=potential, similarity=similarity)
    if ctx.resuming:
        ctx.restore()
        rho_schedule.step(potential, ctx.episodes.count, cpu)  # ρ after the saved episode counts
        tally.restart(agent.t)  # the in-flight episodes restart below
        print(f"resuming {out_dir} from its checkpoint at frame {agent.t} (env steps per member), episode "
              f"{int(ctx.episodes.count.min())} of every member (in-flight episodes restart from a fresh start state)")

    # ALGO LOGIC: Alg. 1 lines 6-7, the first state and action
    td = env.reset()
    obs = td["observation"]
    action, _ = agent.act(agent.q_values(obs))
    phi = phi_at(potential, obs, action) if potential is not None else None
    t_env = 0.0
    with ctx.running(*ctx.progress(agent.t), f"neural Q(λ) P={P}"):
        # a checkpoint taken at the very end (a signal on the last step) has nothing left to run
        while not ctx.done(agent.t):
            # ENV STEP: one step per member
            t0 = time.perf_counter()
            td["action"] = action
            td, td_root = env.step_and_maybe_reset(td)
            nxt = td["next"]
            t_env += time.perf_counter() - t0
            next_obs = nxt["observation"]
            reward = nxt["reward"].reshape(P)
            term = nxt["terminated"].reshape(P)
            done = nxt["done"].reshape(P)

            # ALGO LOGIC: a' in s' (Alg. 1 line 12), F, Watkins Q(λ) update (line 13)
            q_next = agent.q_values(next_obs)
            action_next, exploratory = agent.act(q_next)
            phi_next, shaping = shape_step(potential, recorder, phi, obs, action, reward, next_obs, action_next,
                                           f_gamma, term)
            delta = agent.update(obs, action, reward, q_next.amax(-1), term, exploratory | done, shaping)
            if not bool(torch.isfinite(delta).all()):  # Q, θ, Φ or r diverged: stop, naming the member
                ctx.logs.check_finite(delta.abs(), agent.t)
            ctx.logs.add_td(delta)
            tally.add(reward, shaping)
            t = agent.t
            if snapshot is not None and t % refresh_every == 0:
                snapshot.refresh()

            if bool(done.any()):
                finished = np.flatnonzero(done.numpy())
                ctx.episodes.end(finished, t - tally.start[finished], tally.ret.numpy()[finished],
                                 tally.shaped.numpy()[finished], t, step=t)
                if recorder is not None:  # Alg. 1 lines 18-22
                    recorder.end_episodes(done)
                tally.clear(done, finished, t)
                rho_schedule.step(potential, ctx.episodes.count, cpu)
                # the reset members' first state and action (Alg. 1 lines 6-7)
                reset_obs = td_root["observation"]
                a0, _ = agent.act(agent.q_values(reset_obs), purpose=Purpose.RESET_ACTION)
                action_next = torch.where(done, a0, action_next)
                if potential is not None:
                    phi_next = torch.where(done, phi_at(potential, reset_obs, action_next), phi_next)
            obs, action, td = td_root["observation"], action_next, td_root
            if potential is not None:
                phi = phi_next

            ctx.advance()
            if ctx.logs.due(t):
                ctx.logs.log(t, {"charts/epsilon": agent.epsilon, "time/env": t_env})
            if ctx.should_stop(t):
                break
            ctx.checkpoints.maybe(t)
    return ctx.finish(agent.t)
