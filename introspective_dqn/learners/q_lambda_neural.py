"""Online Watkins Q(λ) with a neural Q, batched over a population with ``torch.func`` (issue 4).

Semi-gradient Watkins Q(λ) (Sutton & Barto 2018, §12.10) with accumulating
traces over the network parameters θ of each member:

    δ_t = r_t + F_t + γ (1 − term_t) max_b Q(s_{t+1}, b; θ) − Q(s_t, a_t; θ)
    e   ← γλ e + ∇_θ Q(s_t, a_t; θ)
    θ   ← θ + α δ_t e
    e   ← 0  if a_{t+1} is exploratory or the episode ended

No bootstrap at a terminal state; a time-limit truncation bootstraps.  The P
members' parameters are stacked (``torch.func.stack_module_state``) and every
quantity above is one ``vmap`` over members of ``functional_call`` /
``grad_and_value``; members never mix (tested).  The environment is the same
TorchRL env as DQN (GymWrapper over ``gym.make_vec``, sub-env k = member k),
stepped directly with ``step_and_maybe_reset`` — one step per member per update
(a ``Collector`` with ``frames_per_batch=P`` is slower per step; see
``benchmarks/bench_dqn.py``).  Shaping is Alg. 1's F with a′ the action chosen
in s′, exactly as the tile Q(λ) loop in ``introspective_dqn.train``.

Checkpoints (issue 7, ``train.checkpoint_every`` env steps per member, signals, the
end) hold every member's θ and traces, the step counter that keys the ε streams,
the queue, the embedding snapshot, the gymnasium envs' RNG and the counters.  The
TorchRL env's in-flight episodes are not snapshotted: a resumed run restarts them
(no ``metrics.csv`` row is written for a half episode), so this resume is
complete but not bit-exact (docs/deviations.md).
"""

from __future__ import annotations

import copy
import math
import random
import time
from dataclasses import asdict

import numpy as np
import torch
from torch.func import functional_call, grad_and_value, stack_module_state, vmap

from introspective_dqn import rng
from introspective_dqn.config import Config, ConfigError
from introspective_dqn.learners.q_lambda import draw_exploration, epsilon_greedy
from introspective_dqn.qfunctions.mlp import MLPQ

__all__ = ["NeuralWatkinsQLambda", "train_q_lambda_neural"]


class NeuralWatkinsQLambda:
    """P independent neural Q-functions with eligibility traces over their parameters.

    Args:
        models: P modules of identical structure (each member's initial network).
        gamma, lam, alpha, epsilon: γ, λ, the SGD step size α, ε.
        seeds: member seeds ``[P]`` for the ε-greedy streams (:mod:`introspective_dqn.rng`).
    """

    _NEXT_ACTION, _RESET_ACTION = 0, 1

    def __init__(self, models: list[torch.nn.Module], gamma: float, lam: float, alpha: float, epsilon: float,
                 seeds):
        params, buffers = stack_module_state(models)
        self.params = {k: v.detach().clone() for k, v in params.items()}
        self.buffers = buffers
        self.base = copy.deepcopy(models[0]).to("meta")
        self.traces = {k: torch.zeros_like(v) for k, v in self.params.items()}
        self.gamma, self.lam, self.alpha, self.epsilon = float(gamma), float(lam), float(alpha), float(epsilon)
        self.keys = rng.member_keys(torch.as_tensor(seeds, dtype=torch.int64))
        self.population = len(models)
        self.t = 0

        def q_one(p, b, obs):
            return functional_call(self.base, (p, b), (obs,))

        def q_sa(p, b, obs, a):
            return functional_call(self.base, (p, b), (obs,)).gather(-1, a[None]).squeeze(-1)

        self._q = vmap(q_one)
        self._grad_q = vmap(grad_and_value(q_sa))

    # --------------------------------------------------------------- values
    @torch.no_grad()
    def q_values(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs [P, d]`` (or ``[P, N, d]``) → ``[P, A]`` (``[P, N, A]``) under each member's θ."""
        return self._q(self.params, self.buffers, obs)

    def act(self, q: torch.Tensor, purpose: int = _NEXT_ACTION):
        """ε-greedy ``(action [P], exploratory [P])``; random numbers keyed by (member seed, step, purpose)."""
        u = rng.uniform(self.keys, self.t * 2 + purpose, q.shape[-1] + 2)
        return epsilon_greedy(q, *draw_exploration(u, self.epsilon, q.shape[-1]))

    # --------------------------------------------------------------- update
    @torch.no_grad()
    def update(self, obs, action, reward, max_q_next, term, cut, shaping=None) -> torch.Tensor:
        """One Watkins Q(λ) step for every member; returns δ ``[P]``.  ``cut [P]``: zero the traces after."""
        with torch.enable_grad():
            grads, q_sa = self._grad_q(self.params, self.buffers, obs, action)
        target = reward + self.gamma * max_q_next * (~term)
        if shaping is not None:
            target = target + shaping
        delta = (target - q_sa).detach()
        keep = (~cut).to(delta.dtype)
        for k, p in self.params.items():
            e = self.traces[k]
            shape = (-1,) + (1,) * (p.dim() - 1)
            e.mul_(self.gamma * self.lam).add_(grads[k])
            p.add_(self.alpha * delta.view(shape) * e)
            e.mul_(keep.view(shape))
        self.t += 1
        return delta

    def state_dict(self) -> dict:
        return {"params": self.params, "traces": self.traces, "t": self.t}

    def load_state_dict(self, state: dict) -> None:
        for k in self.params:
            self.params[k].copy_(state["params"][k])
            self.traces[k].copy_(state["traces"][k])
        self.t = int(state["t"])

    def member_module(self, prefix: str = "") -> dict[str, torch.Tensor]:
        """The stacked parameters whose names start with ``prefix`` (prefix stripped)."""
        return {k[len(prefix):]: v for k, v in self.params.items() if k.startswith(prefix)}


def train_q_lambda_neural(cfg: Config, out_dir: str) -> dict:
    from introspective_dqn.checkpoint import (
        restore_rng,
        restore_shaping,
        rng_state,
        save_checkpoint,
        shaping_state,
    )
    from introspective_dqn.envs.torchrl_env import make_torchrl_env
    from introspective_dqn.monitor import RunMonitor
    from introspective_dqn.shaping import shaping_reward
    from introspective_dqn.similarity import EmbeddingSimilarity
    from introspective_dqn.train import (
        GracefulExit,
        _flat_hparams,
        check_finite,
        checkpoint_to_resume,
        log_queue,
        make_shaping,
        phi_of,
        rho_at,
        summarize_run,
    )

    P, a, qc = cfg.population, cfg.agent, cfg.qfunction
    seeds = [cfg.seed + k for k in range(P)]
    if cfg.device != "cpu":
        raise ConfigError("agent=q_lambda qfunction=mlp runs on device=cpu")
    ckpt, finished = checkpoint_to_resume(cfg, out_dir)
    if finished is not None:
        return finished

    # TRY NOT TO MODIFY: seeding (member k's network is initialised from seed + k)
    random.seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    env = make_torchrl_env(cfg.env.name, num_envs=P, max_steps=cfg.env.max_steps, seed=cfg.seed)
    obs_dim = int(env.observation_spec["observation"].shape[-1])
    n_actions = int(env.action_spec_unbatched.space.n)
    models = []
    for s in seeds:
        torch.manual_seed(s)
        models.append(MLPQ(obs_dim, n_actions, qc.hidden))
    agent = NeuralWatkinsQLambda(models, a.gamma, a.lam, qc.alpha, a.epsilon, seeds)

    # ALGO LOGIC: shaping (queue, recorder, potential); embedding = the trunk under a parameter snapshot
    similarity, snapshot = None, None
    if cfg.shaping.name == "introspective" and cfg.similarity.name == "embedding":
        trunk = copy.deepcopy(models[0].trunk).to("meta")
        snapshot = {k: v.clone() for k, v in agent.member_module("trunk.").items()}
        embed = vmap(lambda p, x: functional_call(trunk, p, (x,)))
        similarity = EmbeddingSimilarity(lambda x: embed(snapshot, x.expand(P, *x.shape[1:])),
                                         bandwidth=cfg.similarity.bandwidth)
    potential, queue, recorder = make_shaping(cfg, obs_dim, n_actions, a.gamma, torch.device("cpu"),
                                              similarity=similarity)
    refresh_every = cfg.similarity.refresh_every or 500
    monitor = RunMonitor(out_dir, cfg.logging.tensorboard, _flat_hparams(cfg),
                         resume=ckpt["monitor"] if ckpt else None)
    print(f"TensorBoard logs: {monitor.tb_dir}\n  view with: tensorboard --logdir {monitor.tb_dir}")

    n_episodes, max_frames = cfg.train.episodes, cfg.train.frames
    ep_count = np.zeros(P, dtype=np.int64)
    ep_return = torch.zeros(P, dtype=torch.float64)
    ep_shaped = torch.zeros(P, dtype=torch.float64)
    ep_start = np.zeros(P, dtype=np.int64)
    lengths: list[list[int]] = [[] for _ in range(P)]
    returns: list[list[float]] = [[] for _ in range(P)]
    abs_td = 0.0
    last_log = 0
    elapsed_before = 0.0
    sub_envs = env._env.envs  # the gymnasium sub-envs, whose RNG a checkpoint keeps

    def state(finished: bool = False, summary: dict | None = None) -> dict:
        """Every piece of state but the in-flight episodes (see the module docstring)."""
        return {
            "version": 1, "finished": finished, "summary": summary, "config": asdict(cfg),
            "agent": agent.state_dict(),
            **shaping_state(queue, potential, similarity, snapshot),
            "rng": rng_state(sub_envs),
            "loop": {"ep_count": ep_count.copy(), "lengths": lengths, "returns": returns, "last_log": last_log,
                     "elapsed": elapsed_before + time.perf_counter() - t_start},
            "monitor": monitor.position(agent.t),
        }

    if ckpt is not None:
        agent.load_state_dict(ckpt["agent"])
        restore_shaping(ckpt, queue, potential, similarity, snapshot.update if snapshot is not None else None)
        lp = ckpt["loop"]
        ep_count, lengths, returns, last_log = lp["ep_count"], lp["lengths"], lp["returns"], lp["last_log"]
        elapsed_before = lp["elapsed"]
        ep_start[:] = agent.t  # the in-flight episodes restart below
        restore_rng(ckpt["rng"], sub_envs)
        print(f"resuming {out_dir} from its checkpoint at frame {agent.t} (env steps per member), episode "
              f"{int(ep_count.min())} of every member (in-flight episodes restart from a fresh start state)")

    # ALGO LOGIC: Alg. 1 lines 6-7, the first state and action
    td = env.reset()
    obs = td["observation"]
    action, _ = agent.act(agent.q_values(obs))
    phi = phi_of(potential, obs, action) if potential is not None else None
    t_start = last_log_t = time.perf_counter()
    t_env = 0.0
    stopped_early = False
    every = cfg.train.checkpoint_every
    # a checkpoint taken at the very end (a signal on the last step) has nothing left to run
    done_already = (max_frames is not None and agent.t >= max_frames) or (
        n_episodes is not None and ep_count.min() >= n_episodes)
    with GracefulExit() as stop:
        while not done_already:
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
            shaping = None
            if potential is not None:
                phi_next = phi_of(potential, next_obs, action_next)
                shaping = shaping_reward(phi, phi_next, a.gamma, term)
            if recorder is not None:
                recorder.record(obs, action, reward)
            delta = agent.update(obs, action, reward, q_next.amax(-1), term, exploratory | done, shaping)
            step_td = float(delta.abs().sum())
            if not math.isfinite(step_td):  # Q, θ, Φ or r diverged: stop, naming the member
                check_finite(delta.abs(), seeds, agent.t, out_dir)
            abs_td += step_td
            ep_return += reward
            ep_shaped += reward + (shaping if shaping is not None else 0.0)
            t = agent.t
            if similarity is not None and t % refresh_every == 0:
                snapshot.update({k: v.clone() for k, v in agent.member_module("trunk.").items()})
                similarity.refresh()

            if bool(done.any()):
                done_np = done.numpy()
                finished = np.flatnonzero(done_np)
                rec = finished if n_episodes is None else finished[ep_count[finished] < n_episodes]
                if rec.size:
                    lens = t - ep_start[rec]
                    monitor.episodes(rec.tolist(), (cfg.seed + rec).tolist(), ep_count[rec].tolist(), [t] * rec.size,
                                     ep_return.numpy()[rec].tolist(), ep_shaped.numpy()[rec].tolist(), lens.tolist(),
                                     step=t)
                    for m, ln, r in zip(rec.tolist(), lens.tolist(), ep_return.numpy()[rec].tolist(), strict=True):
                        lengths[m].append(ln)
                        returns[m].append(r)
                if recorder is not None:  # Alg. 1 lines 18-22
                    recorder.end_episodes(done)
                ep_count[finished] += 1
                ep_start[finished] = t
                ep_return.masked_fill_(done, 0.0)
                ep_shaped.masked_fill_(done, 0.0)
                if potential is not None and cfg.shaping.rho_schedule != "constant":
                    potential.rho = rho_at(cfg.shaping, torch.from_numpy(ep_count))
                # the reset members' first state and action (Alg. 1 lines 6-7)
                reset_obs = td_root["observation"]
                a0, _ = agent.act(agent.q_values(reset_obs), purpose=NeuralWatkinsQLambda._RESET_ACTION)
                action_next = torch.where(done, a0, action_next)
                if potential is not None:
                    phi_next = torch.where(done, phi_of(potential, reset_obs, action_next), phi_next)
            obs, action, td = td_root["observation"], action_next, td_root
            if potential is not None:
                phi = phi_next

            if t - last_log >= cfg.logging.log_every:
                now = time.perf_counter()
                monitor.scalar("charts/SPS", P * (t - last_log) / (now - last_log_t), t)
                monitor.scalar("losses/td_error", abs_td / (P * (t - last_log)), t)
                monitor.scalar("charts/epsilon", agent.epsilon, t)
                monitor.scalar("time/env", t_env, t)
                if queue is not None:
                    log_queue(monitor, queue, t)
                if similarity is not None:
                    monitor.scalar("embedding/refreshes", similarity.n_refreshes, t)
                abs_td, last_log_t, last_log = 0.0, now, t
            if n_episodes is not None and ep_count.min() >= n_episodes:
                break
            if max_frames is not None and t >= max_frames:
                break
            if stop.requested:
                stopped_early = True
                break
            if every is not None and t % every == 0:
                save_checkpoint(out_dir, state())
    elapsed = elapsed_before + time.perf_counter() - t_start
    summary = summarize_run(lengths, returns, agent.t, P, elapsed, stopped_early)
    path = save_checkpoint(out_dir, state(finished=not stopped_early, summary=summary))
    if stopped_early:
        print(f"checkpoint written to {path}; run the same command to resume")
    monitor.close()
    return summary
