"""Tile-coded Watkins Q(λ) on CartPole with the whole step compiled (``agent.backend=numba``): Algorithm 1.

The algorithm is :mod:`introspective_dqn.runners.q_lambda`'s, line for line; here one
:func:`~introspective_dqn.kernels.fused.run` call advances the batch by many steps, with the env's
physics, Φ, FILTER and the episode ends inside it (:mod:`introspective_dqn.kernels`), and comes
back to this loop only when a log, a checkpoint, a stop check or the run's end is due.  The
parts are the torch path's modules (learner, weight table, queue, recorder, tally, env), built by
the same factories; the kernels work in place on their tensors' storage, so checkpoints,
the queue's statistics and the rows are laid out as on the torch path.

The rows are not bitwise the torch path's: Q's 16-term sum and Φ's distance are rounded in
another order, and a trajectory follows the torch one until the first such rounding changes an
action (docs/deviations.md, "The compiled step").  The fast path has its own exact contracts:
member k is bitwise a ``population=1`` run of seed s + k, and a resume continues bit for bit.

A retired member costs nothing (the kernel skips it), so ``train.compact`` has nothing to do here.
"""

from __future__ import annotations

from functools import partial

import numpy as np
import torch

from introspective_dqn.config import Config, ConfigError
from introspective_dqn.core.potential import DemonstrationPotential, QueuePotential
from introspective_dqn.envs.cartpole import PopulationCartPole
from introspective_dqn.factories import Members, RhoSchedule, make_env, make_qfunction, make_shaping
from introspective_dqn.learners.q_lambda import WatkinsQLambda
from introspective_dqn.runners.episodes import EpisodeTally
from introspective_dqn.runners.harness import Job, RunContext

__all__ = ["numba_unsupported", "uses_numba", "train_q_lambda_numba"]

#: prefetched start states per member (a member that uses them up returns the call to refill)
_STARTS = 64
#: member-steps one kernel call runs at most (about a second), so a signal is seen soon
_CALL_MEMBER_STEPS = 1 << 19


def numba_unsupported(cfg: Config) -> str | None:
    """Why ``agent.backend=numba`` cannot run ``cfg`` (one line naming the key), or None."""
    if cfg.agent.name != "q_lambda" or cfg.qfunction.name != "tile":
        return f"agent.backend=numba covers agent=q_lambda qfunction=tile, not qfunction={cfg.qfunction.name}"
    if getattr(cfg.agent, "sil_weight", 0.0) > 0:
        return "agent.backend=numba has no self-imitation step; agent.sil_weight > 0 needs agent.backend=torch"
    if cfg.device != "cpu":
        return f"agent.backend=numba runs on the CPU; device={cfg.device} needs agent.backend=torch"
    if cfg.env.name != "cartpole":
        return f"agent.backend=numba covers env=cartpole; env={cfg.env.name} needs agent.backend=torch"
    if cfg.env.reward_delay > 0:
        return f"agent.backend=numba has no reward delay; env.reward_delay={cfg.env.reward_delay} needs agent.backend=torch"
    sh = cfg.shaping
    if sh.name != "none" and cfg.similarity.name != "raw":
        return f"agent.backend=numba covers similarity=raw; similarity={cfg.similarity.name} needs agent.backend=torch"
    if sh.name != "none" and sh.normalize != "none":
        return f"agent.backend=numba covers shaping.normalize=none; {sh.normalize} needs agent.backend=torch"
    if sh.name == "introspective" and sh.q_floor != "none":
        from introspective_dqn.envs import worst_return

        # env_min on an env whose worst return is 0 (CartPole, +1 a step) is eq. 4 unchanged
        if sh.q_floor != "env_min" or worst_return(cfg.env.name, cfg.agent.gamma, cfg.env.max_steps) != 0.0:
            return f"agent.backend=numba covers shaping.q_floor=none; {sh.q_floor} needs agent.backend=torch"
    if sh.truncated != "offer":
        return f"agent.backend=numba covers shaping.truncated=offer; {sh.truncated} needs agent.backend=torch"
    from introspective_dqn.kernels import available

    return available()


def uses_numba(cfg: Config) -> bool:
    """Whether ``cfg`` trains on the compiled step: ``agent.backend=numba``, or ``auto`` where the
    kernels cover the config (the tile loop on CartPole on the CPU).  ``numba`` with a config they
    do not cover is a :class:`~introspective_dqn.config.ConfigError` naming the key."""
    backend = getattr(cfg.agent, "backend", "torch")
    if backend == "torch":
        return False
    why = numba_unsupported(cfg)
    if why is not None and backend == "numba":
        raise ConfigError(why)
    return why is None


def _col(v, P: int, dtype) -> np.ndarray:
    """A float or a ``[P]`` tensor as ``[P]`` numpy values of ``dtype``."""
    if isinstance(v, torch.Tensor):
        return np.ascontiguousarray(np.broadcast_to(v.detach().cpu().numpy().reshape(-1), (P,)).astype(dtype))
    return np.full(P, v, dtype=dtype)


def _inv_sigma(similarity, P: int, d: int) -> np.ndarray:
    """``[P|1, d]`` float32 ``1/σ`` of a diagonal :class:`~introspective_dqn.core.similarity.GaussianSimilarity`."""
    inv = getattr(similarity, "inv_sigma", None)
    if inv is None:
        raise ConfigError("agent.backend=numba needs a diagonal Gaussian similarity (similarity.sigma)")
    inv = inv.detach().cpu().numpy().astype(np.float32)
    if inv.ndim == 2:
        return np.ascontiguousarray(np.broadcast_to(inv, (P, d)))
    return np.ascontiguousarray(np.broadcast_to(inv.reshape(-1), (d,)).reshape(1, d))


class _Kernels:
    """The kernel's view of the parts: tuples of numpy arrays over the tensors' storage."""

    def __init__(self, cfg, env, agent, potential, queue, recorder, tally, ctx, loop, members):
        from introspective_dqn.kernels import fused
        from introspective_dqn.kernels.potential import (
            MAX_PRODUCT,
            NEAREST,
            build_compact,
            build_demo_keys,
            build_keys,
            demo_key_arrays,
        )
        from introspective_dqn.kernels.queue import build_heaps
        from introspective_dqn.kernels.tile import coder_arrays

        self.fused = fused
        P = cfg.population
        w = agent.qfn.weight.detach()
        _, F, A = w.shape
        d = agent.qfn.coder.obs_dim
        kp = agent.kernel_params()
        self.agent = (w.numpy().reshape(-1), _flat_rings(agent.tr_row), _flat_rings(agent.tr_flat), _flat_rings(agent.trace),
                      agent.next_decay.numpy().reshape(-1), agent.keys.numpy(), kp["ring"], kp["gamma"],
                      kp["gamma_lambda"], kp["step_size"], kp["epsilon"], np.int64(F), np.int64(A))
        self.coder = coder_arrays(agent.qfn.coder)
        limit = np.broadcast_to(np.asarray(env.max_episode_steps, dtype=np.int64), (P,)).copy()
        self.env_obj = env
        self.starts = env.prefetch_starts(_STARTS)
        self.used = np.zeros(P, dtype=np.int64)
        self.stale = False
        self.env = (env.state, env.steps, limit, self.starts, self.used)
        for a in (env.state, env.steps):
            assert a.flags.c_contiguous
        self.loop = loop
        self.tally = (tally.start, tally.ret.numpy(), tally.shaped.numpy(), tally.abs_f.numpy())
        n_ep = ctx.episodes.n_episodes
        self.count = ctx.episodes.count.copy()
        self.retired = np.zeros(P, dtype=bool) if n_ep is None else self.count >= n_ep
        self.episodes = (self.count, self.retired, np.int64(-1 if n_ep is None else n_ep))
        # shaping
        sh = cfg.shaping
        f32, f64, i64 = np.float32, np.float64, np.int64
        empty = np.zeros((1, 0), dtype=f32)
        if potential is None:
            kind, inv = fused.SHAPING_NONE, np.ones((1, d), dtype=f32)
            self.rho = np.zeros(P, dtype=f32)
        else:
            kind = fused.SHAPING_QUEUE if isinstance(potential, QueuePotential) else fused.SHAPING_DEMOS
            inv = _inv_sigma(potential.similarity, P, d)
            self.rho = _col(potential.rho, P, f32)
        schedule = {"constant": fused.SCHEDULE_CONSTANT, "linear": fused.SCHEDULE_LINEAR,
                    "exponential": fused.SCHEDULE_EXPONENTIAL}[sh.rho_schedule]

        def member_values(get):
            return np.array(members.values(get) if members is not None else [get(cfg)] * P, dtype=f64)

        gamma64 = agent.per_member("gamma").numpy().astype(f64)
        f_gamma = cfg.shaping.f_gamma(agent.gamma if isinstance(agent.gamma, float) else agent.gamma)
        self.shaping = (i64(kind), inv, i64(NEAREST if sh.mode == "nearest" else MAX_PRODUCT), self.rho,
                        _col(f_gamma if isinstance(f_gamma, float) else f_gamma.to(torch.float32), P, f32),
                        gamma64, i64(schedule), member_values(lambda c: c.shaping.rho),
                        member_values(lambda c: c.shaping.rho_end),
                        member_values(lambda c: float(c.shaping.rho_decay_episodes)))
        if queue is not None:
            self.queue = queue.storage()
            C = queue.capacity
            self.keys = (np.zeros((P, d, C), f32), np.zeros((P, C), f32), np.full((P, C), -1, i64),
                         np.full((P, A, C), -1e30, f32), np.zeros(P, i64))
            qo, qa, qq, qv = self.queue[:4]
            build_keys(qo, qa, qq, qv, inv, *self.keys)
            compact = (np.zeros((P, A, d, C), f32), np.zeros((P, A, C), f32), np.zeros((P, A), i64),
                       np.full((P, C), -1, i64), np.zeros((P, A, C), i64))
            build_compact(self.keys[0], self.keys[2], self.keys[1], *compact)
            self.keys = (*self.keys, *compact)
            heaps = (np.zeros((P, C), i64), np.zeros((P, C), i64), np.zeros(P, i64))
            build_heaps(qv, self.queue[6], *heaps)
            self.queue = (*self.queue, *heaps)
            self.recorder = (recorder.obs.numpy(), recorder.action.numpy(), recorder.reward.numpy(),
                             recorder.length.numpy())
            # the kernel writes an episode's steps without bounds checks: the buffer must hold the
            # longest episode a time limit allows (the torch recorder grows instead)
            if recorder.max_len < int(limit.max()):
                raise ValueError(f"the episode recorder holds {recorder.max_len} steps, env.max_steps is {limit.max()}")
        else:
            self.queue = (np.zeros((1, 0, d), f32), np.zeros((1, 0), i64), empty, np.zeros((1, 0), bool),
                          np.zeros((1, 0), np.int8), np.zeros((1, 0), i64), np.zeros((1, 0), i64),
                          np.zeros(1, i64), np.zeros(1, i64), np.zeros((1, 0), i64), np.zeros((1, 0), i64),
                          np.zeros(1, i64))
            self.keys = (np.zeros((1, d, 0), f32), empty, np.zeros((1, 0), i64), np.zeros((1, A, 0), f32),
                         np.zeros(1, i64), np.zeros((1, A, d, 0), f32), np.zeros((1, A, 0), f32),
                         np.zeros((1, A), i64), np.zeros((1, 0), i64), np.zeros((1, A, 0), i64))
            self.recorder = (np.zeros((1, 0, d), f32), np.zeros((1, 0), i64), empty, np.zeros(1, i64))
        if isinstance(potential, DemonstrationPotential):
            demo_obs = potential.obs.detach().cpu().numpy()
            if demo_obs.shape[0] != 1:
                raise ConfigError("agent.backend=numba covers one demonstration set shared by every member")
            self.demo_keys = demo_key_arrays(inv.shape[0], A, d, demo_obs.shape[1])
            build_demo_keys(np.ascontiguousarray(demo_obs[0]), potential.action.cpu().numpy()[0].astype(i64), A, inv,
                            *self.demo_keys)
        else:
            self.demo_keys = demo_key_arrays(1, A, d, 0)
        self.abs_td = ctx.logs.abs_td.numpy()
        R = max(64 * P, 4096)
        self.events = (np.zeros(R, i64), np.zeros(R, i64), np.zeros(R, i64), np.zeros(R, f64), np.zeros(R, f64),
                       np.zeros(R, f64))

    def run(self, n_steps: int, t: int) -> tuple[int, int, int]:
        if self.stale:  # starts from where the used ones left each generator
            self.starts[:] = self.env_obj.prefetch_starts(_STARTS)
            self.used[:] = 0
            self.stale = False
        return self.fused.run(np.int64(n_steps), np.int64(t), self.env, self.agent, self.coder, self.loop, self.tally,
                              self.episodes, self.shaping, self.queue, self.recorder, self.keys, self.demo_keys,
                              self.abs_td, self.events)

    def rewind(self) -> None:
        """Every member's generator where the starts it used leave it (what a snapshot saves); the
        next :meth:`run` prefetches fresh starts from there."""
        self.env_obj.consume_starts(self.used)
        self.used[:] = 0
        self.stale = True

    def live(self) -> int:
        return int((~self.retired).sum())


def _flat_rings(ring: torch.Tensor) -> np.ndarray:
    """A ``[P, K, T]`` ring tensor as the kernels' ``[P, K·T]`` array over the same memory (the
    kernel's writes are the learner's)."""
    view = ring.numpy().view()
    view.shape = (ring.shape[0], -1)  # raises instead of copying where the memory is not contiguous
    return view


def _as_loop(obs: torch.Tensor, action: torch.Tensor, phi: torch.Tensor, T: int) -> tuple:
    return (obs.numpy(), action.numpy(), phi.numpy(), np.zeros((obs.shape[0], T), dtype=np.int64))


def train_q_lambda_numba(cfg: Config, out_dir: str, stop_after: int | None = None, jobs: list[Job] | None = None):
    """:func:`~introspective_dqn.runners.q_lambda.train_q_lambda` on the compiled step (same arguments,
    same outputs)."""
    from introspective_dqn.kernels import fused

    ctx = RunContext(cfg, out_dir, stop_after=stop_after, jobs=jobs)
    if ctx.finished_summary is not None:
        return ctx.finished_summary
    P, dev, a = cfg.population, torch.device(cfg.device), cfg.agent
    members = Members([(j.cfg, j.cfg.population) for j in ctx.jobs]) if len(ctx.jobs) > 1 else None
    gamma, lam, alpha, epsilon = tuple(
        getattr(a, k) if members is None else members.value(lambda c, k=k: getattr(c.agent, k))
        for k in ("gamma", "lam", "alpha", "epsilon"))
    ctx.seed_everything()
    env = make_env(cfg, ctx.seeds, members)
    if not isinstance(env, PopulationCartPole):
        raise ConfigError("agent.backend=numba covers env=cartpole")
    obs_np, _ = env.reset(seed=ctx.seeds)
    n_actions = int(env.single_action_space.n)
    qfn = make_qfunction(cfg, env, n_actions, dev)
    agent = WatkinsQLambda(qfn, gamma, lam, alpha, epsilon, torch.tensor(ctx.seeds),
                           a.trace_threshold, a.max_trace_len, a.normalize_alpha)
    potential, queue, recorder = make_shaping(cfg, obs_np.shape[1], n_actions, gamma, dev, members=members)
    tally = EpisodeTally(P, dev)
    T = qfn.n_active
    obs = torch.from_numpy(np.ascontiguousarray(obs_np, dtype=np.float32))
    action = torch.zeros(P, dtype=torch.int64)
    phi = torch.zeros(P, dtype=torch.float32)
    k: _Kernels | None = None

    def loop_state():
        return {"obs": obs.clone(), "action": action.clone(), "phi": None if potential is None else phi.clone()}

    def sync():  # the torch side of every part up to date (checkpoints, statistics)
        agent.t = t
        if k is not None:
            k.rewind()
            if potential is not None:
                potential.rho = torch.from_numpy(k.rho.copy())
            if queue is not None:
                queue.changed_in_place()

    t = 0
    ctx.checkpoints.track_module("agent", agent)
    ctx.checkpoints.track("env", env.get_state, lambda s: None)
    ctx.checkpoints.track_module("tally", tally)
    if queue is not None:
        ctx.checkpoints.track_module("queue", queue)
        ctx.checkpoints.track_module("recorder", recorder)
    ctx.checkpoints.track("loop", loop_state, lambda s: None)
    ctx.checkpoints.before_snapshot(sync)
    ctx.logs.watch(queue=queue)
    if ctx.resuming:
        ctx.restore()
        RhoSchedule.of(cfg, members).step(potential, ctx.episodes.count, dev)  # ρ after the saved counts
        env.set_state(ctx.checkpoints.saved("env"))
        saved = ctx.checkpoints.saved("loop")
        obs.copy_(saved["obs"])
        action.copy_(saved["action"])
        if potential is not None:
            phi.copy_(saved["phi"])
        t = agent.t
        print(f"resuming {ctx.out_dir} from its checkpoint at frame {t} (env steps per member), "
              f"episode {int(ctx.episodes.count.min())} of every member")
    loop = _as_loop(obs, action, phi, T)
    k = _Kernels(cfg, env, agent, potential, queue, recorder, tally, ctx, loop, members)
    live = ~k.retired
    if ctx.resuming:  # the active tiles of the saved states (their actions and Φ are saved)
        fused.first_actions(k.agent, k.coder, (loop[0], loop[1].copy(), loop[2], loop[3]), 0, t, live)
    else:  # ALGO LOGIC: Alg. 1 lines 6-7, the first state and action, and its Φ
        fused.first_actions(k.agent, k.coder, loop, 0, 0, live)
        if potential is not None:
            fused.potentials(k.shaping, k.keys, k.demo_keys, loop, live)

    tensorboard = cfg.logging.tensorboard

    every = cfg.train.checkpoint_every
    max_frames = ctx.max_frames
    ev_t, ev_member, ev_len, ev_ret, ev_shaped, ev_abs_f = k.events
    with ctx.running(*ctx.progress(t), f"Q(λ) P={P} numba"):
        while True:
            n = max(1, cfg.logging.log_every - (t - ctx.logs.last_log))
            if every is not None:
                n = min(n, every - t % every)
            if max_frames is not None:
                n = min(n, max_frames - t)
            n = max(1, min(n, _CALL_MEMBER_STEPS // max(1, k.live())))
            if stop_after is not None:  # a test's stop_after=N stops at step N, as on the torch path
                n = 1
            prev = t
            steps, n_ev, why = k.run(n, t)  # ALGO LOGIC: Alg. 1, `steps` whole steps of every member
            t += steps
            agent.t = t
            if n_ev:  # the finished episodes' rows, in the order the torch loop writes them
                at = ev_t[:n_ev].copy()
                extra = {"shaping/mean_abs_F": ev_abs_f[:n_ev].copy()} if potential is not None and tensorboard else None
                ctx.episodes.end_steps(at, ev_member[:n_ev].copy(), ev_len[:n_ev].copy(), ev_ret[:n_ev].copy(),
                                       ev_shaped[:n_ev].copy(), before_write=partial(ctx.logs.check_finite, ctx.logs.abs_td, t),
                                       extra=extra)
            if why == fused.NEED_STARTS:
                k.rewind()
                if steps == 0:
                    continue
            ctx.advance(steps)
            if ctx.logs.due(t):
                ctx.logs.log(t, {"charts/epsilon": [j.cfg.agent.epsilon for j in ctx.jobs]})
            if ctx.should_stop(t):
                break
            ctx.checkpoints.maybe(t, prev)
    return ctx.finish(t)
