"""Tile-coded Watkins Q(λ), optionally introspective: Algorithm 1 of the paper, batched over P members.

One vectorised step advances every member (CleanRL style, top to bottom):

* lines 6–7  — the first state and ε-greedy action;
* lines 10–11 — the env step;
* line 12    — a′ in s′, ε-greedy from Q;
* line 13    — F = γΦ(s′, a′)(1 − terminal) − Φ(s, a) and the Watkins Q(λ) update (then, with
  ``agent.sil_weight > 0``, one self-imitation step per member from its queue: learners/q_lambda.py);
* line 14    — record (s_t, a_t, r_t) of the episode;
* lines 18–22 — at an episode's end, Monte Carlo returns (eq. 3) and FILTER (Alg. 2) into
  the member's queue; then the member's new episode starts (lines 6–7).

Φ is fixed within an episode: the queue changes only between a member's episodes, and the
new episode's first Φ is taken under the updated queue.

A member that has finished its ``train.episodes`` *retires*: its env is parked, never reset
again (envs/retire.py: a Mario emulator stops emulating, so a study's emulator work is the sum
of its members' episodes, not P × the slowest), its later steps are skipped (δ = 0, nothing
recorded, no rows), and the run stops with its slowest member.  When at most half of the batch's
rows are still training, the batch is rebuilt for those members alone (runners/compaction.py,
``train.compact``), so the tensor ops follow the members still training; the rows are the same
as with every row kept.  A Mario resume restarts every emulator and parks the retired ones again
at once (:class:`~introspective_dqn.runners.compaction.Retirement`).

The whole run is under ``torch.inference_mode()`` (the tile path has no autograd): its eager ops
skip autograd's version-counter bookkeeping, which made the loop 1.09–1.17× faster at P = 32
(interleaved A/B, docs/experiments.md, "Speed").

Seeding, outputs, signals and checkpoints are the harness's
(:class:`~introspective_dqn.runners.harness.RunContext`); on CartPole, MountainCar and Acrobot a resume continues bit for
bit (the env is snapshotted), on Mario in-flight episodes restart.
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial

import numpy as np
import torch

from introspective_dqn.config import Config
from introspective_dqn.core.potential import phi_at
from introspective_dqn.core.rng import Purpose
from introspective_dqn.core.shaping import shape_step
from introspective_dqn.envs.delay import can_snapshot
from introspective_dqn.factories import Members, RhoSchedule, make_env, make_qfunction, make_shaping
from introspective_dqn.learners.q_lambda import WatkinsQLambda
from introspective_dqn.runners.compaction import LiveBatch, Retirement, shrink
from introspective_dqn.runners.episodes import EpisodeTally
from introspective_dqn.runners.harness import Job, RunContext

__all__ = ["batch_parts", "resume", "train_q_lambda"]


def batch_parts(cfg: Config, env, n_actions: int, obs_dim: int, dev: torch.device, seeds: list[int],
                members: Members | None, hyper: tuple, rows: np.ndarray) -> tuple:
    """Fresh parts for the members ``rows`` of the population (runners/compaction.py), with those
    members' γ, λ, α, ε and self-imitation weight (``hyper``: each a float or ``[P]`` values) and configs: ``(parts, potential,
    members, f_gamma)``, ``parts`` the per-member state (learner and weight table, tally, queue,
    recorder) by name, then the potential, the members' view and the γ of F."""
    sub_cfg = replace(cfg, population=len(rows))
    sub = None if members is None else Members([(members.cfgs[i], 1) for i in rows])
    pick = torch.as_tensor(rows)
    gamma, lam, alpha, epsilon, sil_weight = (v if isinstance(v, float) else v.index_select(0, pick) for v in hyper)
    a = cfg.agent
    agent = WatkinsQLambda(make_qfunction(sub_cfg, env, n_actions, dev), gamma, lam, alpha, epsilon,
                           torch.tensor([seeds[i] for i in rows]), a.trace_threshold, a.max_trace_len, a.normalize_alpha,
                           sil_weight=sil_weight)
    potential, queue, recorder = make_shaping(sub_cfg, obs_dim, n_actions, gamma, dev, members=sub)
    agent.set_sil_queue(queue)  # self-imitation from the queue (agent.sil_weight > 0; else a no-op)
    parts = {"agent": agent, "tally": EpisodeTally(len(rows), dev), "queue": queue, "recorder": recorder}
    return {k: v for k, v in parts.items() if v is not None}, potential, sub, cfg.shaping.f_gamma(gamma)


def resume(ctx: RunContext, env, agent, tally, recorder, potential, snapshot_env: bool, dev, rho_of) -> tuple:
    """Restore every part from the checkpoint; returns the loop's ``(obs, idx, action, phi)``.  On
    CartPole the run continues bit for bit; on Mario every in-flight episode restarts.  ``rho_of(potential)``
    sets ρ after the saved episode counts (ρ is not saved)."""
    ctx.restore()
    rho_of(potential)  # ρ after the saved episode counts
    if snapshot_env:
        env.set_state(ctx.checkpoints.saved("env"))
        obs, action, phi = (ctx.checkpoints.saved("loop")[k] for k in ("obs", "action", "phi"))
        idx = agent.observe(obs)[0]
        note = ""
    else:  # restart every in-flight episode
        obs = torch.from_numpy(env.reset(seed=ctx.seeds)[0]).to(dev, torch.float32)
        idx, _, action, _ = agent.observe(obs, purpose=Purpose.RESET_ACTION)
        phi = phi_at(potential, obs, action) if potential is not None else None
        tally.restart(agent.t)
        if recorder is not None:
            recorder.reset()
        note = " (the env cannot be snapshotted: in-flight episodes restart from their start)"
    print(f"resuming {ctx.out_dir} from its checkpoint at frame {agent.t} (env steps per member), "
          f"episode {int(ctx.episodes.count.min())} of every member{note}")
    return obs, idx, action, phi


@torch.inference_mode()  # no autograd on this path: ops skip the version counters (module docstring)
def train_q_lambda(cfg: Config, out_dir: str, stop_after: int | None = None, jobs: list[Job] | None = None):
    """Train ``cfg``'s population in ``out_dir``; returns its summary.  With ``jobs`` (the population
    launcher), ``cfg`` is :func:`~introspective_dqn.runners.harness.population_config` of them, each
    job gets its own outputs, and the summaries come back as a list, one per job."""
    ctx = RunContext(cfg, out_dir, stop_after=stop_after, jobs=jobs)
    if ctx.finished_summary is not None:
        return ctx.finished_summary
    P, dev, a = cfg.population, torch.device(cfg.device), cfg.agent
    # several jobs in one population: each member's own γ, λ, α, ε, ρ, σ, time limit and demos
    members = Members([(j.cfg, j.cfg.population) for j in ctx.jobs]) if len(ctx.jobs) > 1 else None
    hyper = gamma, lam, alpha, epsilon, sil_weight = tuple(
        getattr(a, k) if members is None else members.value(lambda c, k=k: getattr(c.agent, k))
        for k in ("gamma", "lam", "alpha", "epsilon", "sil_weight"))
    ctx.seed_everything()
    env = benv = make_env(cfg, ctx.seeds, members)  # benv: the batch's view of it (runners/compaction.py)
    obs_np, _ = env.reset(seed=ctx.seeds)
    n_actions = int(env.single_action_space.n)
    qfn = make_qfunction(cfg, env, n_actions, dev)
    agent = WatkinsQLambda(qfn, gamma, lam, alpha, epsilon, torch.tensor(ctx.seeds),
                           a.trace_threshold, a.max_trace_len, a.normalize_alpha, sil_weight=sil_weight)
    potential, queue, recorder = make_shaping(cfg, obs_np.shape[1], n_actions, gamma, dev, members=members)
    agent.set_sil_queue(queue)  # self-imitation from the queue (agent.sil_weight > 0; else a no-op)
    f_gamma = cfg.shaping.f_gamma(gamma)  # the γ of F (the agent's unless shaping.gamma is set)
    tally = EpisodeTally(P, dev)
    build = partial(batch_parts, cfg, env, n_actions, obs_np.shape[1], dev, ctx.seeds, members, hyper)
    batch = LiveBatch(P, {k: v for k, v in (("agent", agent), ("tally", tally), ("queue", queue),
                                            ("recorder", recorder)) if v is not None})
    ctx.checkpoints.before_snapshot(batch.sync)  # checkpoints stay full-size
    rho_schedule = RhoSchedule.of(cfg, members)  # the full population's; the batch's rows step theirs

    def rho_of(pot):
        rho_schedule.step(pot, ctx.episodes.count[batch.live], dev, rows=batch.live)

    # ALGO LOGIC: Alg. 1 lines 6-7, the first state and action
    obs = torch.from_numpy(obs_np).to(dev, torch.float32)
    idx, _, action, _ = agent.observe(obs)
    phi = phi_at(potential, obs, action) if potential is not None else None

    def loop_state():
        return {"obs": batch.full(obs), "action": batch.full(action), "phi": None if phi is None else batch.full(phi)}

    snapshot_env = can_snapshot(env)  # the numpy envs can (CartPole, MountainCar, Acrobot); the emulator cannot
    ctx.checkpoints.track_module("agent", agent)
    ctx.checkpoints.track("env", env.get_state if snapshot_env else lambda: None, lambda s: None)
    ctx.checkpoints.track_module("tally", tally)
    if queue is not None:
        ctx.checkpoints.track_module("queue", queue)
        ctx.checkpoints.track_module("recorder", recorder)
    ctx.checkpoints.track("loop", loop_state, lambda s: None)
    ctx.logs.watch(queue=queue)
    if ctx.resuming:
        obs, idx, action, phi = resume(ctx, env, agent, tally, recorder, potential, snapshot_env, dev, rho_of)

    retired = Retirement(env, ctx.episodes, dev)  # members past train.episodes (module docstring)
    due = cfg.train.compact and batch.should_shrink(retired.mask)  # the batch shrinks at this step's end

    n_restarts = 0
    with ctx.running(*ctx.progress(agent.t), f"Q(λ) P={P}"):
        while True:
            if due:  # at most half of the rows still train: rebuild the batch for them alone
                s = shrink(batch, retired, env, build, (obs, action, phi), rho_of)  # a Shrunk
                agent, potential, recorder, tally, members = s.agent, s.potential, s.recorder, s.tally, s.members
                f_gamma, benv, obs, idx, action, phi = s.f_gamma, s.env, s.obs, s.idx, s.action, s.phi
                due = False
            # ENV STEP: Alg. 1 lines 10-11
            next_np, rew_np, term_np, trunc_np, info = benv.step(action.cpu().numpy())
            done_np = term_np | trunc_np
            if retired.tensor is not None:
                done_np &= ~retired.rows
            restart_np = info.get("_emulator_restart") if info else None  # envs/faults.py
            next_obs = torch.from_numpy(next_np).to(dev, torch.float32)
            reward = torch.from_numpy(rew_np).to(dev, torch.float32)
            term = torch.from_numpy(term_np).to(dev)

            # ALGO LOGIC: Alg. 1 line 12, choose a' in s'
            idx_next, q_next, action_next, exploratory = agent.observe(next_obs)

            # ALGO LOGIC: F = γ Φ(s', a') (1 − terminal) − Φ(s, a) and the record (s_t, a_t, r_t)
            phi_next, shaping = shape_step(potential, recorder, phi, obs, action, reward, next_obs, action_next,
                                           f_gamma, term, active=retired.active)

            # ALGO LOGIC: Alg. 1 line 13, Watkins Q(λ) (the trace is cut after an exploratory a'
            # and at episode end); a rebuilt emulator's step is no real transition
            any_done = bool(done_np.any())
            cut = exploratory | torch.from_numpy(done_np).to(dev) if any_done else exploratory
            skip = restart = None
            if restart_np is not None and restart_np.any():
                skip = restart = torch.from_numpy(restart_np).to(dev)
                n_restarts += int(restart_np.sum())
                ctx.logs.scalar("env/emulator_restarts", n_restarts, agent.t)
            if retired.tensor is not None:
                skip = retired.tensor if skip is None else skip | retired.tensor
            delta = agent.update(idx, action, reward, q_next, term, cut=cut, shaping=shaping, skip=skip)
            tally.add(reward, shaping)
            ctx.logs.add_td(delta, batch.rows)
            t = agent.t

            if any_done:
                done = torch.from_numpy(done_np).to(dev)
                finished = np.flatnonzero(done_np)  # rows of the batch; batch.live[finished]: the members
                lens = t - tally.start[finished]
                rec = ctx.episodes.end(batch.live[finished], lens, tally.ret.cpu().numpy()[finished],
                                       tally.shaped.cpu().numpy()[finished], t, step=t,
                                       interrupted=None if restart is None else batch.full(restart_np),
                                       before_write=partial(ctx.logs.check_finite, ctx.logs.abs_td, t))
                if potential is not None and rec.size:
                    r = np.searchsorted(batch.live, rec)
                    ctx.logs.scalar_mean("shaping/mean_abs_F", rec, tally.abs_f.cpu().numpy()[r] / (t - tally.start[r]), t)
                rows = torch.from_numpy(finished).to(dev)
                if recorder is not None:
                    if restart is not None:  # a half episode never enters the queue
                        recorder.reset(members=restart)
                    if cfg.shaping.truncated == "drop":  # eq. 3 only on the episodes that terminate
                        recorder.reset(members=torch.from_numpy(trunc_np & ~term_np).to(dev))
                    recorder.end_rows(rows)  # ALGO LOGIC: Alg. 1 lines 18-22, eq. 3 and FILTER
                rho_of(potential)
                tally.clear(done, finished, t)
                if retired.update(batch.live[finished]):  # those who just ended their last episode start none
                    done_np = done_np & ~retired.rows
                    done = torch.from_numpy(done_np).to(dev)
                    rows = torch.from_numpy(np.flatnonzero(done_np)).to(dev)
                    due = cfg.train.compact and batch.should_shrink(retired.mask)
            if any_done and done_np.any():
                # reset the finished members and choose their first action (Alg. 1 lines 6-7)
                reset_np, _ = benv.reset(options={"reset_mask": done_np})
                next_obs = torch.where(done[:, None], torch.from_numpy(reset_np).to(dev, torch.float32), next_obs)
                idx0, _, a0, _ = agent.observe(next_obs, purpose=Purpose.RESET_ACTION)
                idx_next = torch.where(done[:, None], idx0, idx_next)
                action_next = torch.where(done, a0, action_next)
                if potential is not None:  # Φ(s_0, a_0) of the new episodes, under the updated queue
                    phi0 = potential.phi_rows(rows, next_obs.index_select(0, rows)[:, None, :],
                                              action_next.index_select(0, rows)[:, None])[:, 0]
                    phi_next = phi_next.index_copy(0, rows, phi0)

            obs, idx, action = next_obs, idx_next, action_next
            if potential is not None:
                phi = phi_next
            ctx.advance()
            if ctx.logs.due(t):
                if "queue" in batch.home:
                    batch.sync("queue")  # the full-P queue whose statistics the log reports
                ctx.logs.log(t, {"charts/epsilon": [j.cfg.agent.epsilon for j in ctx.jobs]})
            if ctx.should_stop(t):
                break
            ctx.checkpoints.maybe(t)
    return ctx.finish(agent.t)
