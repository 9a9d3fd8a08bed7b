"""Hydra entry point: ``python -m introspective_dqn.train [overrides]``.

The Q(λ) loop below is Algorithm 1 of the paper, batched over a population of
P members (one vectorised step advances them all):

* lines 7/12 — choose a_t / a_{t+1} ε-greedily from Q;
* line 13   — the Watkins Q(λ) update with the shaping term F;
* line 14   — record (s_t, a_t, r_t) of the episode (introspective shaping);
* lines 18–22 — at episode end, Monte Carlo returns and FILTER into the queue.

Errors in the configuration or the inputs print one line and exit with
status 2; nothing already written is lost.
"""

from __future__ import annotations

import os
import random
import signal
import sys
import time
from dataclasses import asdict

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from introspective_dqn.config import Config, ConfigError, register_configs, to_object
from introspective_dqn.envs.cartpole import PopulationCartPole
from introspective_dqn.learners.q_lambda import WatkinsQLambda
from introspective_dqn.monitor import RunMonitor
from introspective_dqn.qfunctions.tile import LinearQ, TileCoder

register_configs()


class UserError(RuntimeError):
    """Bad input found at run time (a file, a directory); reported in one line."""


class GracefulExit:
    """SIGINT/SIGTERM set a flag; the loop finishes its step, flushes and stops."""

    def __init__(self):
        self.requested = False
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handler)
        return self

    def _handler(self, signum, frame):
        self.requested = True

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


# ============================================================== env utils
def make_env(cfg: Config):
    if cfg.env.name == "cartpole":
        return PopulationCartPole(num_envs=cfg.population, max_episode_steps=cfg.env.max_steps)
    raise ConfigError(f"env={cfg.env.name} is not supported by agent={cfg.agent.name} yet")


def make_qfunction(cfg: Config, n_actions: int, device: torch.device) -> LinearQ:
    q = cfg.qfunction
    if cfg.env.name == "cartpole":
        coder = TileCoder(cfg.env.tile_low, cfg.env.tile_high, q.n_tilings, q.bins, q.hash_size, device=device)
    else:
        raise ConfigError(f"qfunction={q.name} does not support env={cfg.env.name}")
    return LinearQ(coder, n_actions, cfg.population, device=device)


# ============================================================== Q(λ) loop
def train_q_lambda(cfg: Config, out_dir: str) -> dict:
    P, dev = cfg.population, torch.device(cfg.device)
    seeds = [cfg.seed + k for k in range(P)]

    # TRY NOT TO MODIFY: seeding (every random number a member sees is keyed by its own seed)
    random.seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    env = make_env(cfg)
    obs_np, _ = env.reset(seed=seeds)
    n_actions = int(env.single_action_space.n)

    qfn = make_qfunction(cfg, n_actions, dev)
    a = cfg.agent
    agent = WatkinsQLambda(qfn, a.gamma, a.lam, a.alpha, a.epsilon, torch.tensor(seeds),
                           a.trace_threshold, a.max_trace_len)
    monitor = RunMonitor(out_dir, cfg.logging.tensorboard, _flat_hparams(cfg))
    print(f"TensorBoard logs: {monitor.tb_dir}\n  view with: tensorboard --logdir {monitor.tb_dir}")

    n_episodes = cfg.train.episodes
    max_frames = cfg.train.frames
    ep_count = np.zeros(P, dtype=np.int64)
    ep_return = torch.zeros(P, dtype=torch.float64, device=dev)
    ep_shaped = torch.zeros(P, dtype=torch.float64, device=dev)
    ep_start = np.zeros(P, dtype=np.int64)  # all members step in lockstep: env steps = agent.t
    lengths: list[list[int]] = [[] for _ in range(P)]
    abs_td = torch.zeros((), dtype=torch.float64, device=dev)

    # ALGO LOGIC: Alg. 1 lines 6-7, the first state and action
    obs = torch.from_numpy(obs_np).to(dev)
    idx = qfn.features(obs)
    action, _ = agent.act(qfn.values(idx))

    from tqdm.auto import tqdm

    total = P * n_episodes if n_episodes is not None else P * max_frames
    bar = tqdm(total=total, unit="ep" if n_episodes is not None else "step",
               disable=not cfg.logging.progress, dynamic_ncols=True, desc=f"Q(λ) P={P}")
    t_start = last_log_t = time.perf_counter()
    last_log_step = 0
    stopped_early = False
    with GracefulExit() as stop:
        while True:
            # ENV STEP: Alg. 1 lines 10-11
            next_np, rew_np, term_np, trunc_np, _ = env.step(action.cpu().numpy())
            done_np = term_np | trunc_np
            next_obs = torch.from_numpy(next_np).to(dev)
            reward = torch.from_numpy(rew_np).to(dev)
            term = torch.from_numpy(term_np).to(dev)

            # ALGO LOGIC: Alg. 1 line 12, choose a' in s'
            idx_next = qfn.features(next_obs)
            q_next = qfn.values(idx_next)
            action_next, exploratory = agent.act(q_next)

            # ALGO LOGIC: Alg. 1 line 13, Watkins Q(λ) update (the trace is cut after an
            # exploratory a' and at episode end)
            any_done = bool(done_np.any())
            cut = exploratory | torch.from_numpy(done_np).to(dev) if any_done else exploratory
            delta = agent.update(idx, action, reward, q_next, term, cut=cut)

            ep_return += reward
            ep_shaped += reward
            abs_td += torch.linalg.vector_norm(delta, 1)
            t = agent.t

            if any_done:
                done = torch.from_numpy(done_np).to(dev)
                # episode bookkeeping: one metrics.csv row per finished episode
                finished = np.flatnonzero(done_np)
                rec = finished if n_episodes is None else finished[ep_count[finished] < n_episodes]
                if rec.size:
                    lens = t - ep_start[rec]
                    monitor.episodes(rec.tolist(), (cfg.seed + rec).tolist(), ep_count[rec].tolist(),
                                     [t] * rec.size, ep_return.cpu().numpy()[rec].tolist(),
                                     ep_shaped.cpu().numpy()[rec].tolist(), lens.tolist(), step=t)
                    for m, ln in zip(rec.tolist(), lens.tolist(), strict=True):
                        lengths[m].append(ln)
                    if n_episodes is not None:
                        bar.update(rec.size)
                ep_count[finished] += 1
                ep_start[finished] = t
                ep_return.masked_fill_(done, 0.0)
                ep_shaped.masked_fill_(done, 0.0)
                # reset the finished members and choose their first action (Alg. 1 lines 6-7)
                reset_np, _ = env.reset(options={"reset_mask": done_np})
                next_obs = torch.where(done[:, None], torch.from_numpy(reset_np).to(dev), next_obs)
                idx_next = torch.where(done[:, None], qfn.features(next_obs), idx_next)
                a0, _ = agent.act(qfn.values(idx_next), purpose=WatkinsQLambda._RESET_ACTION)
                action_next = torch.where(done, a0, action_next)

            obs, idx, action = next_obs, idx_next, action_next

            if n_episodes is None:
                bar.update(P)
            if t - last_log_step >= cfg.logging.log_every:
                now = time.perf_counter()
                monitor.scalar("charts/SPS", P * (t - last_log_step) / (now - last_log_t), t)
                monitor.scalar("losses/td_error", float(abs_td) / (P * (t - last_log_step)), t)
                monitor.scalar("charts/epsilon", agent.epsilon, t)
                abs_td.zero_()
                last_log_t, last_log_step = now, t

            if n_episodes is not None and any_done and ep_count.min() >= n_episodes:
                break
            if max_frames is not None and t >= max_frames:
                break
            if stop.requested:
                stopped_early = True
                break
    bar.close()
    elapsed = time.perf_counter() - t_start
    monitor.close()
    return _summary(lengths, agent.t, P, elapsed, stopped_early)


def _summary(lengths, t, P, elapsed, stopped_early) -> dict:
    last = [np.mean(x[-100:]) for x in lengths if x]
    n_ep = min((len(x) for x in lengths), default=0)
    return {
        "episodes_per_member": n_ep,
        "mean_last100_length": float(np.mean(last)) if last else float("nan"),
        "std_last100_length": float(np.std(last)) if last else float("nan"),
        "agent_steps": int(t) * P,
        "sps": int(t) * P / max(elapsed, 1e-9),
        "stopped_early": stopped_early,
    }


def _flat_hparams(cfg: Config) -> dict:
    out = {}

    def walk(prefix, d):
        for k, v in d.items():
            if isinstance(v, dict):
                walk(f"{prefix}{k}.", v)
            else:
                out[f"{prefix}{k}"] = v

    walk("", asdict(cfg))
    return out


# ============================================================== entry point
def _check_out_dir(out_dir: str) -> None:
    try:
        os.makedirs(out_dir, exist_ok=True)
        probe = os.path.join(out_dir, ".write_probe")
        with open(probe, "w") as fh:
            fh.write("ok")
        os.remove(probe)
    except OSError as e:
        raise UserError(f"output directory {out_dir} is not writable: {e.strerror}") from None


@hydra.main(version_base=None, config_path="../conf", config_name="config")
def _hydra_main(dcfg: DictConfig) -> dict:
    try:
        return _run(dcfg)
    except (ConfigError, UserError) as e:
        # raised inside the job: exit here (SystemExit passes through Hydra untouched)
        print(f"error: {_one_line(e)}", file=sys.stderr)
        raise SystemExit(2) from None


def _run(dcfg: DictConfig) -> dict:
    cfg = to_object(dcfg)
    out_dir = HydraConfig.get().runtime.output_dir
    _check_out_dir(out_dir)
    if cfg.agent.name == "q_lambda":
        result = train_q_lambda(cfg, out_dir)
    else:
        raise ConfigError(f"agent={cfg.agent.name} is not implemented")
    print(
        f"[{cfg.agent.name} shaping={cfg.shaping.name} P={cfg.population}] "
        f"{result['episodes_per_member']} episodes/member: mean episode length over the last 100 "
        f"episodes = {result['mean_last100_length']:.1f} ± {result['std_last100_length']:.1f} "
        f"(across {cfg.population} members), {result['sps']:.0f} agent-steps/s"
        + (" (stopped early by a signal)" if result["stopped_early"] else "")
    )
    print(f"metrics: {os.path.join(out_dir, 'metrics.csv')}")
    return result


def _one_line(e: BaseException) -> str:
    from omegaconf.errors import OmegaConfBaseException

    msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    cause = e.__cause__
    if isinstance(cause, OmegaConfBaseException):
        cmsg = str(cause).strip().splitlines()[0]
        key = getattr(cause, "full_key", None)
        msg = f"{msg}: {cmsg}" + (f" (key: {key})" if key and key not in cmsg else "")
    elif isinstance(e, OmegaConfBaseException) and getattr(e, "full_key", None):
        msg = f"{msg} (key: {e.full_key})"
    return msg


def main() -> None:
    """Run Hydra, turning configuration and input errors into one line + exit status 2."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    os.environ.setdefault("HYDRA_FULL_ERROR", "1")  # let errors reach us; we format them
    try:
        _hydra_main()
    except (ConfigError, UserError, HydraException, OmegaConfBaseException) as e:
        print(f"error: {_one_line(e)}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()


__all__ = ["main", "train_q_lambda", "OmegaConf"]
