"""The run harness the three training loops share (plumbing, not a paper concept).

A Dopamine-style *Runner* separated from the learner: each loop in
:mod:`introspective_dqn.runners` keeps only its algorithm (Alg. 1 for the Q(λ)
loops, DQN for the TorchRL one) and hands the rest to a :class:`RunContext`:

* **seeding** — :meth:`RunContext.seed_everything` (``random``, numpy, torch, and
  the torch thread count), CleanRL's "TRY NOT TO MODIFY" block;
* **resume policy** — the checkpoint of the run directory is loaded at
  construction; a checkpoint of another run is refused, a finished run is not run
  again (:attr:`RunContext.finished_summary`);
* **one checkpoint registry** — loops :meth:`~RunContext.track` their stateful
  parts (agent, env, queue, loop state) by name; :meth:`~RunContext.snapshot`
  collects them and :meth:`~RunContext.restore` puts them back; the harness adds
  its own (episode statistics, elapsed time, log position, the outputs' position);
* **per-member episode statistics** — :class:`EpisodeLog` writes one
  ``metrics.csv`` row per finished episode and keeps each member's lengths and
  returns for the summary; :class:`EpisodeTally` keeps the sums of the episodes in
  flight for every loop (a lockstep step at a time, or a DQN collector batch at a time);
* **the monitor** — ``metrics.csv`` and TensorBoard (:class:`~introspective_dqn.runners.monitor.RunMonitor`),
  the log cadence (``logging.log_every``) with the scalars every loop writes
  (``charts/SPS``, ``charts/epsilon``, the queue, the embedding cache), and a final
  set at the end of every run, however short;
* **signals and the stop / checkpoint cadence** — SIGINT, SIGTERM, SIGUSR1 and SIGUSR2 finish
  the step, checkpoint and stop; ``train.episodes`` / ``train.frames`` end the run;
  ``train.checkpoint_every`` writes periodic checkpoints.  Tests stop a run
  deterministically with ``stop_after=N`` (the N-th stop check acts as a signal).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import random
import signal
import sys
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import asdict
from typing import Any

import numpy as np
import torch

from introspective_dqn.config import Config, NonFiniteError, UserError
from introspective_dqn.core.potential import EmbeddingQueuePotential
from introspective_dqn.runners.checkpoint import checkpoint_path, load_checkpoint, save_checkpoint
from introspective_dqn.runners.monitor import RunMonitor

__all__ = ["RunContext", "Job", "population_config", "EpisodeLog", "EpisodeTally", "GracefulExit", "summarize_run",
           "flat_hparams", "log_watched", "CHECKPOINT_VERSION"]

#: layout version of the checkpoints the harness writes (1: the per-loop layout before the harness)
CHECKPOINT_VERSION = 2
#: config sections a resumed run may change (run length, logging, threads, the resume policy)
_NOT_COMPARED = ("resume", "overwrite", "logging", "train", "threads")


def file_digest(path: Any) -> str | None:
    """The SHA-256 of a file's bytes, or None where ``path`` names no file."""
    if not isinstance(path, str) or not os.path.isfile(path):
        return None
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()


def _same_setting(key: str, saved, now, saved_digest: str | None = None) -> bool:
    """A saved config value matches today's.  ``demos`` is a file path, made absolute from the
    config directory, so a clone elsewhere (a later session, another machine) names the same
    shipped file by another path: it matches when the file names agree and the bytes do, those
    of the saved path where it still exists, else the digest the checkpoint saved of them
    (``saved_digest``; a checkpoint without one, written before digests were kept, matches on the
    name alone)."""
    if saved == now:
        return True
    if key != "demos" or not (isinstance(saved, str) and isinstance(now, str)):
        return False
    if os.path.basename(saved) != os.path.basename(now) or not os.path.isfile(now):
        return False
    if not os.path.isfile(saved):
        return saved_digest is None or saved_digest == file_digest(now)
    with open(saved, "rb") as a, open(now, "rb") as b:
        return a.read() == b.read()


def with_new_defaults(saved: Any, now: Any) -> Any:
    """A checkpoint's saved config (a dict) with the fields that a later version of the config
    added, and that it therefore lacks, set to their defaults: a run resumes across such an
    upgrade unless the new key was set to something else."""
    if not (dataclasses.is_dataclass(now) and isinstance(saved, dict)):
        return saved
    out = dict(saved)
    for f in dataclasses.fields(now):
        if f.name in saved:
            out[f.name] = with_new_defaults(saved[f.name], getattr(now, f.name))
        elif f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            out[f.name] = asdict(default) if dataclasses.is_dataclass(default) else default
    return out


@dataclasses.dataclass
class Job:
    """One Hydra job: its config (``population`` members, member k seeded ``seed + k``) and its run
    directory (``metrics.csv``, ``tb/``, ``.hydra/``)."""

    cfg: Config
    out_dir: str


def population_config(jobs: list[Job]) -> Config:
    """The config of ``jobs`` trained as one population: the first job's, with every job's members."""
    return dataclasses.replace(jobs[0].cfg, population=sum(j.cfg.population for j in jobs))


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2)
#: a stop signal that arrived before a run's loop started (see :func:`defer_stop_signals`)
_EARLY = {"requested": False}


def defer_stop_signals() -> Callable[[], None]:
    """From now until a run's loop starts, a stop signal is remembered instead of killing the
    process; the loop then checkpoints and stops at its first check (worker processes call this
    first, so a signal during their start-up is not lost).  Returns ``undo``, which puts back the
    handlers as they were (for a process that trains one group after another)."""
    def remember(signum, frame):
        _EARLY["requested"] = True

    old = {sig: signal.signal(sig, remember) for sig in _STOP_SIGNALS}

    def undo() -> None:
        for sig, handler in old.items():
            signal.signal(sig, handler)

    return undo


class GracefulExit:
    """SIGINT, SIGTERM, SIGUSR1 and SIGUSR2 (the preemption warnings of SLURM's ``--signal``;
    submitit sends USR2) set a flag; the loop finishes its step, writes a checkpoint, flushes and
    stops."""

    def __init__(self):
        self.requested = False
        self._old = {}

    def __enter__(self):
        for sig in _STOP_SIGNALS:
            self._old[sig] = signal.signal(sig, self._handler)
        self.requested, _EARLY["requested"] = _EARLY["requested"], False
        return self

    def _handler(self, signum, frame):
        self.requested = True

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


def flat_hparams(cfg: Config) -> dict:
    """The config as ``{"agent.lam": 0.25, ...}`` (TensorBoard's hyperparameter table)."""
    out = {}

    def walk(prefix, d):
        for k, v in d.items():
            if isinstance(v, dict):
                walk(f"{prefix}{k}.", v)
            else:
                out[f"{prefix}{k}"] = v

    walk("", asdict(cfg))
    return out


def summarize_run(lengths, returns, t, P, elapsed, stopped_early) -> dict:
    """Mean ± std across members of each member's mean over its last 100 episodes."""
    last = [np.mean(x[-100:]) for x in lengths if x]
    last_r = [np.mean(x[-100:]) for x in returns if x]
    n_ep = min((len(x) for x in lengths), default=0)
    nan = float("nan")
    return {
        "episodes_per_member": n_ep,
        "mean_last100_length": float(np.mean(last)) if last else nan,
        "std_last100_length": float(np.std(last)) if last else nan,
        "mean_last100_return": float(np.mean(last_r)) if last_r else nan,
        "std_last100_return": float(np.std(last_r)) if last_r else nan,
        "agent_steps": int(t) * P,  # P steps per loop step, a retired member's skipped ones included
        "sps": int(t) * P / max(elapsed, 1e-9),
        # the members' steps in finished episodes: an episode-budget run's real work (retired members skip)
        "episode_steps": int(sum(sum(x) for x in lengths)),
        "stopped_early": stopped_early,
    }


def log_watched(monitor: RunMonitor, step: int, queue=None, potential=None, similarity=None,
                members: slice = slice(None)) -> None:
    """The queue (size, q min/mean/max and demo fraction as means over ``members``, a histogram of
    their q) and the embedding cache (refreshes, full and incremental embeds) at ``step``."""
    if queue is not None:
        st = queue.stats()
        for key in ("size", "q_min", "q_mean", "q_max"):
            monitor.scalar(f"queue/{key}", float(st[key][members].float().mean()), step)
        monitor.scalar("queue/frac_demo", float(st["frac_demo"][members].float().mean()), step)
        monitor.histogram("queue/q", queue.q[members][queue.valid[members]].cpu(), step)
    if similarity is not None:
        monitor.scalar("embedding/refreshes", similarity.n_refreshes, step)
    if isinstance(potential, EmbeddingQueuePotential):
        monitor.scalar("embedding/full_embeds", potential.n_full_embeds, step)
        monitor.scalar("embedding/new_embeds", potential.n_new_embeds, step)


class EpisodeTally:
    """Running sums of every member's episode in flight: start step, return, shaped return, Σ|F|.

    The one owner of the episode sums for every loop: the lockstep loops call :meth:`add` and
    :meth:`clear` at each env step (the step counter is the env step of every member); the DQN
    loops hand over a collector batch at a time (:meth:`add_frames`).  Returns are summed in
    float64, in step order, on the loop's device.
    """

    def __init__(self, P: int, device: torch.device | str = "cpu"):
        self.start = np.zeros(P, dtype=np.int64)
        self.ret = torch.zeros(P, dtype=torch.float64, device=device)
        self.shaped = torch.zeros(P, dtype=torch.float64, device=device)
        self.abs_f = torch.zeros(P, dtype=torch.float64, device=device)

    def add(self, reward: torch.Tensor, shaping: torch.Tensor | None) -> None:
        self.ret += reward
        if shaping is None:
            self.shaped += reward
        else:
            self.shaped += reward + shaping
            self.abs_f += shaping.abs()

    def clear(self, done: torch.Tensor, finished: np.ndarray, t: int) -> None:
        """Start new episodes at step ``t`` for the ``done [P]`` members (``finished``: their indices)."""
        self.start[finished] = t
        for x in (self.ret, self.shaped, self.abs_f):
            x.masked_fill_(done, 0.0)

    def add_frames(self, reward: np.ndarray, shaping: np.ndarray | None, done: np.ndarray, step0: int,
                   on_end: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int], None]) -> None:
        """A collector batch of every member, ``[P, T]`` env steps ``step0 + 1 … step0 + T``, summed
        frame by frame as :meth:`add` sums a lockstep step.  At each step where episodes end,
        ``on_end(members, lengths, returns, shaped_returns, step)``, then their sums restart."""
        r = torch.as_tensor(np.asarray(reward, dtype=np.float64), device=self.ret.device)
        f = None if shaping is None else torch.as_tensor(np.asarray(shaping, dtype=np.float64), device=self.ret.device)
        done_t = torch.as_tensor(np.asarray(done, dtype=bool), device=self.ret.device)
        for t in range(r.shape[1]):  # a loop over the T frames of a batch, vectorised over members
            self.add(r[:, t], None if f is None else f[:, t])
            ends = np.flatnonzero(done[:, t])
            if ends.size:
                step = step0 + t + 1
                idx = torch.as_tensor(ends, device=self.ret.device)
                on_end(ends, step - self.start[ends], self.ret[idx].cpu().numpy(), self.shaped[idx].cpu().numpy(), step)
                self.clear(done_t[:, t], ends, step)

    def restart(self, t: int) -> None:
        """Every member starts a new episode at step ``t`` (a resume that restarts the env)."""
        self.start[:] = t
        for x in (self.ret, self.shaped, self.abs_f):
            x.zero_()

    def state_dict(self) -> dict:
        return {"start": self.start.copy(), "ret": self.ret, "shaped": self.shaped, "abs_f": self.abs_f}

    def load_state_dict(self, state: dict) -> None:
        self.start = np.array(state["start"], dtype=np.int64)
        for name in ("ret", "shaped", "abs_f"):
            getattr(self, name).copy_(state[name])


class EpisodeLog:
    """Per-member finished-episode statistics: counts, each member's lengths and returns, the rows.

    ``n_episodes`` (``train.episodes``) caps the rows per member: a member that has finished
    its episodes writes no more rows (the tile Q(λ) runner retires it: never reset again, its steps
    ignored; the neural runners keep stepping it, its later episodes counted, not written).
    """

    def __init__(self, P: int, seeds: list[int], n_episodes: int | None, job_sizes: list[int] | None = None):
        self.P, self.n_episodes = P, n_episodes
        self.seeds = np.asarray(seeds, dtype=np.int64)
        sizes = job_sizes or [P]
        self.job_of = np.repeat(np.arange(len(sizes)), sizes)  # member -> its job
        self.local = np.arange(P) - np.repeat(np.cumsum([0, *sizes[:-1]]), sizes)  # member index within its job
        self.count = np.zeros(P, dtype=np.int64)
        self._complete = False
        self.lengths: list[list[int]] = [[] for _ in range(P)]
        self.returns: list[list[float]] = [[] for _ in range(P)]
        self.monitors: list[RunMonitor] = []
        self.bar = None

    def end(self, finished: np.ndarray, lengths: np.ndarray, returns: np.ndarray, shaped: np.ndarray,
            env_steps, step: int, interrupted: np.ndarray | None = None,
            before_write: Callable[[], None] | None = None) -> np.ndarray:
        """Record the episodes of the ``finished`` members (arrays aligned with it) and count them.

        Returns the members whose rows were written (``finished`` less those past
        ``n_episodes``).  ``before_write`` runs first when a shaped return is not finite
        (the run's non-finite guard: a NaN curve is never written).
        """
        keep = slice(None) if self.n_episodes is None else self.count[finished] < self.n_episodes
        rec = finished[keep]
        if rec.size:
            lens, rets, shaped_rets = lengths[keep], returns[keep], shaped[keep]
            if before_write is not None and not np.isfinite(shaped_rets).all():
                before_write()
            steps = np.full(rec.size, env_steps) if np.isscalar(env_steps) else np.asarray(env_steps)[keep]
            flags = None if interrupted is None else np.asarray(interrupted)[rec]
            jobs = self.job_of[rec]
            for j in (np.unique(jobs) if len(self.monitors) > 1 else (0,)):  # one job: all rows, as they are
                sel = slice(None) if len(self.monitors) == 1 else jobs == j
                r = rec[sel]
                self.monitors[j].episodes(self.local[r].tolist(), self.seeds[r].tolist(), self.count[r].tolist(),
                                          steps[sel].tolist(), rets[sel].tolist(), shaped_rets[sel].tolist(),
                                          lens[sel].tolist(), step=step,
                                          interrupted=None if flags is None else flags[sel].tolist())
            for m, ln, rt in zip(rec.tolist(), lens.tolist(), rets.tolist(), strict=True):
                self.lengths[m].append(ln)
                self.returns[m].append(rt)
            if self.n_episodes is not None and self.bar is not None:
                self.bar.update(rec.size)
        self.count[finished] += 1
        self._complete = self.n_episodes is not None and int(self.count.min()) >= self.n_episodes
        return rec

    def end_steps(self, steps: np.ndarray, finished: np.ndarray, lengths: np.ndarray, returns: np.ndarray,
                  shaped: np.ndarray, before_write: Callable[[], None] | None = None,
                  extra: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """:meth:`end` for the episodes of several steps at once: rows in step order, a step's members
        ascending (a member may finish several episodes).  The same rows, counts and summaries as one
        :meth:`end` call per step, written with one flush per job.  ``extra``: TensorBoard tag → one
        value per row, logged per step and job as the mean over the rows written (what
        :meth:`RunContext.scalar_mean` logs).  Returns the mask of the rows written (those within
        ``n_episodes``)."""
        n = finished.size
        if n == 0:
            return np.zeros(0, dtype=bool)
        order = np.argsort(finished, kind="stable")  # each member's rows in step order
        srt = finished[order]
        first = np.r_[0, np.flatnonzero(srt[1:] != srt[:-1]) + 1]
        occ = np.empty(n, dtype=np.int64)
        occ[order] = np.arange(n) - np.repeat(first, np.diff(np.r_[first, n]))
        episode = self.count[finished] + occ  # each row's episode index
        keep = np.ones(n, dtype=bool) if self.n_episodes is None else episode < self.n_episodes
        if keep.any():
            if before_write is not None and not np.isfinite(shaped[keep]).all():
                before_write()
            rec = finished[keep]
            jobs = self.job_of[rec]
            cols = (steps[keep], rec, episode[keep], lengths[keep], returns[keep], shaped[keep])
            more = {k: np.asarray(v)[keep] for k, v in (extra or {}).items()}
            for j in (np.unique(jobs) if len(self.monitors) > 1 else (0,)):
                sel = slice(None) if len(self.monitors) == 1 else jobs == j
                st, r, ep, ln, rt, sh = (c[sel] for c in cols)
                st = st.tolist()
                self.monitors[j].episodes_at(st, self.local[r].tolist(), self.seeds[r].tolist(), ep.tolist(), st,
                                             rt.tolist(), sh.tolist(), ln.tolist(),
                                             extra={k: v[sel] for k, v in more.items()})
            for m, ln, rt in zip(rec.tolist(), lengths[keep].tolist(), returns[keep].tolist(), strict=True):
                self.lengths[m].append(ln)
                self.returns[m].append(rt)
            if self.n_episodes is not None and self.bar is not None:
                self.bar.update(int(keep.sum()))
        np.add.at(self.count, finished, 1)
        self._complete = self.n_episodes is not None and int(self.count.min()) >= self.n_episodes
        return keep

    def complete(self) -> bool:
        """Every member has finished ``n_episodes`` episodes."""
        return self._complete

    def state_dict(self) -> dict:
        return {"count": self.count.copy(), "lengths": self.lengths, "returns": self.returns}

    def load_state_dict(self, state: dict) -> None:
        self.count = np.array(state["count"], dtype=np.int64)
        self.lengths, self.returns = state["lengths"], state["returns"]
        self._complete = self.n_episodes is not None and int(self.count.min()) >= self.n_episodes


class RunContext:
    """Everything a training loop needs besides its algorithm (module docstring).

    Args:
        cfg: the run's config; ``cfg.population`` members, member k seeded ``cfg.seed + k``.
        out_dir: the run directory (``metrics.csv``, ``tb/``, ``checkpoint.pt``).
        n_episodes, max_frames: the run length (episodes per member, env steps per member);
            default ``cfg.train.episodes`` / ``cfg.train.frames``.
        stop_after: act as if a signal arrived at the ``stop_after``-th stop check (tests).
        jobs: several Hydra jobs trained as one population (the population launcher): their
            members are concatenated in order (job j's member k is seeded ``seed_j + k``), each
            job gets its own ``metrics.csv`` (member indices and seeds its own), TensorBoard run
            and summary, and ``out_dir`` holds the group's checkpoint.  ``cfg`` is then
            :func:`population_config` of them.
    """

    def __init__(self, cfg: Config, out_dir: str, *, n_episodes: int | None | str = "config",
                 max_frames: int | None | str = "config", stop_after: int | None = None,
                 jobs: list[Job] | None = None):
        self.cfg, self.out_dir = cfg, out_dir
        self.jobs = jobs if jobs is not None else [Job(cfg, out_dir)]
        self.P = cfg.population
        if sum(j.cfg.population for j in self.jobs) != self.P:
            raise ValueError("RunContext: cfg.population must be the jobs' members in all")
        self.seeds = [j.cfg.seed + k for j in self.jobs for k in range(j.cfg.population)]
        sizes = [j.cfg.population for j in self.jobs]
        self.members = [slice(a, a + n) for a, n in zip(np.cumsum([0, *sizes[:-1]]).tolist(), sizes, strict=True)]
        self.n_episodes = cfg.train.episodes if n_episodes == "config" else n_episodes
        self.max_frames = cfg.train.frames if max_frames == "config" else max_frames
        self.stop_after = stop_after
        self.episodes = EpisodeLog(self.P, self.seeds, self.n_episodes, sizes)
        # Σ|δ| per member since the last log
        self.abs_td = torch.zeros(self.P, dtype=torch.float64, device=torch.device(cfg.device))
        self.monitors: list[RunMonitor] = []
        self.bar = None
        self.stopped_early = False
        self.last_log = 0
        self._parts: dict[str, tuple[Callable[[], Any], Callable[[Any], None]]] = {}
        self._before_snapshot: list[Callable[[], None]] = []
        self._watch: dict[str, Any] = {}
        self._signals: GracefulExit | None = None
        self._checks = 0
        self._elapsed_before = 0.0
        self._t_start = self._last_log_t = time.perf_counter()
        self._demos_digests = [file_digest(j.cfg.demos) for j in self.jobs]  # the demos this run loads
        self.ckpt, self.finished_summary = self._checkpoint_to_resume()

    # ------------------------------------------------------------------ setup
    def seed_everything(self) -> None:
        """TRY NOT TO MODIFY: every random number a member sees is keyed by its own seed."""
        random.seed(self.cfg.seed)
        np.random.seed(self.cfg.seed)
        torch.manual_seed(self.cfg.seed)
        torch.set_num_threads(self.cfg.threads)

    @property
    def resuming(self) -> bool:
        return self.ckpt is not None

    def _checkpoint_to_resume(self) -> tuple[dict | None, dict | None]:
        """``resume=true`` picks up ``out_dir/checkpoint.pt`` if it belongs to the same run."""
        ckpt = load_checkpoint(self.out_dir) if self.cfg.resume else None
        if ckpt is None:
            return None, None
        if ckpt.get("version") != CHECKPOINT_VERSION:
            raise UserError(f"{self.out_dir} holds a checkpoint of layout {ckpt.get('version')}, this version "
                            f"writes {CHECKPOINT_VERSION}; use another hydra.run.dir, or resume=false overwrite=true")
        saved_jobs = ckpt.get("jobs") or [{"config": ckpt["config"]}]
        if len(saved_jobs) != len(self.jobs):
            raise UserError(f"{self.out_dir} holds a checkpoint of {len(saved_jobs)} jobs, not {len(self.jobs)}; "
                            "use another sweep directory")
        for job, saved_job in zip(self.jobs, saved_jobs, strict=True):
            now, saved = asdict(job.cfg), with_new_defaults(saved_job["config"], job.cfg)
            for key in sorted(set(saved) | set(now)):
                if key not in _NOT_COMPARED and not _same_setting(key, saved.get(key), now.get(key),
                                                                  saved_job.get("demos_sha256")):
                    raise UserError(f"{self.out_dir} holds a checkpoint of a different run ({key} differs: "
                                    f"{saved.get(key)} vs {now.get(key)}); use another hydra.run.dir")
        if ckpt["finished"]:
            print(f"{self.out_dir} holds a finished run; nothing to do (resume=false overwrite=true starts afresh)")
            return ckpt, ckpt["summary"]
        return ckpt, None

    @property
    def monitor(self) -> RunMonitor:
        """The (first) job's monitor."""
        return self.monitors[0]

    def scalar(self, key: str, value: float, step: int) -> None:
        """A population-wide scalar, in every job's TensorBoard run."""
        for m in self.monitors:
            m.scalar(key, value, step)

    def scalar_mean(self, key: str, members: np.ndarray, values: np.ndarray, step: int) -> None:
        """The mean of ``values`` (one per member of ``members``) over each job's members, in its run."""
        jobs = self.episodes.job_of[members]
        for j, monitor in enumerate(self.monitors):
            sel = jobs == j
            if sel.any():
                monitor.scalar(key, float(values[sel].mean()), step)

    # ------------------------------------------------------ checkpoint registry
    def track(self, name: str, save: Callable[[], Any], load: Callable[[Any], None]) -> None:
        """Register a stateful part: ``save()`` gives its checkpointed state, ``load(state)`` puts it back."""
        if name in self._parts or name in ("harness", "episodes"):
            raise ValueError(f"RunContext.track: {name!r} is already registered")
        self._parts[name] = (save, load)

    def track_module(self, name: str, obj) -> None:
        """:meth:`track` for an object with ``state_dict()`` / ``load_state_dict()``."""
        self.track(name, obj.state_dict, obj.load_state_dict)

    def saved(self, name: str) -> Any:
        """The state of part ``name`` in the checkpoint being resumed."""
        return self.ckpt["parts"][name]

    def restore(self, *names: str) -> None:
        """Load the named parts (all registered parts if none are named) from the checkpoint."""
        for name in names or tuple(self._parts):
            self._parts[name][1](self.ckpt["parts"][name])
        if not names:
            self.episodes.load_state_dict(self.ckpt["episodes"])
            h = self.ckpt["harness"]
            self.last_log, self._elapsed_before = h["last_log"], h["elapsed"]
            self.abs_td.copy_(h["abs_td"])

    def before_snapshot(self, fn: Callable[[], None]) -> None:
        """Run ``fn()`` before every snapshot (a loop whose parts live elsewhere brings them up to date)."""
        self._before_snapshot.append(fn)

    def snapshot(self, step: int, finished: bool = False, summary: dict | None = None, synced: bool = False) -> dict:
        """Every registered part plus the harness's own state, for :func:`save_checkpoint`
        (``synced``: the :meth:`before_snapshot` hooks have just run)."""
        for fn in () if synced else self._before_snapshot:
            fn()
        return {
            "version": CHECKPOINT_VERSION, "finished": finished, "summary": summary, "config": asdict(self.cfg),
            "jobs": [{"config": asdict(j.cfg), "out_dir": j.out_dir, "demos_sha256": d}
                     for j, d in zip(self.jobs, self._demos_digests, strict=True)],
            "parts": {name: save() for name, (save, _) in self._parts.items()},
            "episodes": self.episodes.state_dict(),
            "harness": {"last_log": self.last_log, "elapsed": self.elapsed(), "abs_td": self.abs_td.clone()},
            "monitors": [m.position(step) for m in self.monitors],
        }

    def maybe_checkpoint(self, step: int, prev_step: int | None = None) -> None:
        """Write a periodic checkpoint when ``step`` reaches a multiple of ``train.checkpoint_every``
        (``prev_step``: the step before this batch, for loops that advance several steps at once)."""
        every = self.cfg.train.checkpoint_every
        if every is None:
            return
        prev = step - 1 if prev_step is None else prev_step
        if step // every > prev // every:
            save_checkpoint(self.out_dir, self.snapshot(step))

    # ------------------------------------------------------------------- run
    @contextmanager
    def running(self, total: int, initial: int, unit: str, desc: str):
        """Open the outputs, the progress bar and the signal handlers around the loop; on an
        exception the rows of finished episodes stay flushed and the outputs are closed."""
        from tqdm.auto import tqdm

        lg = self.cfg.logging
        os.makedirs(self.out_dir, exist_ok=True)  # a group's checkpoint directory
        for i, job in enumerate(self.jobs):
            self.monitors.append(RunMonitor(job.out_dir, lg.tensorboard, flat_hparams(job.cfg),
                                            resume=self.ckpt["monitors"][i] if self.ckpt else None))
        tb = self.monitor.tb_dir if len(self.jobs) == 1 else os.path.commonpath([m.tb_dir for m in self.monitors])
        print(f"TensorBoard logs: {tb}\n  view with: tensorboard --logdir {tb}")
        show = lg.progress and (lg.progress_non_tty or sys.stderr.isatty())
        self.bar = tqdm(total=total, initial=initial, unit=unit, disable=not show, dynamic_ncols=True,
                        desc=desc, mininterval=0.5, maxinterval=5.0)
        self.episodes.monitors, self.episodes.bar = self.monitors, self.bar
        self._t_start = self._last_log_t = time.perf_counter()
        try:
            with GracefulExit() as self._signals:
                yield self
        except BaseException:
            self.close()
            raise
        self.bar.close()

    def elapsed(self) -> float:
        """Wall time of the run, including the processes before a resume."""
        return self._elapsed_before + time.perf_counter() - self._t_start

    def watch(self, **parts) -> None:
        """Parts whose statistics every log reports: ``queue=``, ``potential=``, ``similarity=``."""
        self._watch.update({k: v for k, v in parts.items() if v is not None})

    def add_td(self, delta: torch.Tensor, rows: torch.Tensor | None = None) -> None:
        """Accumulate |δ| ``[P]`` for ``losses/td_error`` and the non-finite guard (``rows``: δ is
        only those members', ``[R]``)."""
        if rows is None:
            self.abs_td += delta.abs()
        else:
            self.abs_td.index_add_(0, rows.to(self.abs_td.device), delta.abs().to(self.abs_td.dtype))

    def check_finite(self, values: torch.Tensor, step: int) -> None:
        """Stop the run, naming the member, the step and the last good checkpoint, if any value is
        not finite (``values [P]``: |δ| sums, or a loss).  δ contains Q(s, a), max Q(s′), r and F,
        so a NaN or inf in any of them shows here."""
        bad = ~torch.isfinite(values)
        if bool(bad.any()):
            m = int(torch.nonzero(bad)[0, 0])
            ckpt = checkpoint_path(self.out_dir)
            last = ckpt if os.path.exists(ckpt) else "none (set train.checkpoint_every)"
            raise NonFiniteError(f"non-finite TD error (Q, weights, Φ or reward) in member {m} "
                                 f"(seed {self.seeds[m]}) by env step {step}; last good checkpoint: {last}")

    def log_due(self, step: int) -> bool:
        return step - self.last_log >= self.cfg.logging.log_every

    def log(self, step: int, scalars: dict[str, float | list[float]], td: bool = True) -> None:
        """``charts/SPS``, the mean |δ| (``td``), the watched parts' statistics and ``scalars`` (a
        value, or a list of one value per job)."""
        now = time.perf_counter()
        steps = step - self.last_log
        if td:
            self.check_finite(self.abs_td, step)
        for i, (job, monitor, sl) in enumerate(zip(self.jobs, self.monitors, self.members, strict=True)):
            P = job.cfg.population  # each job's own members: its agent-steps/s and mean |δ|
            monitor.scalar("charts/SPS", P * steps / max(now - self._last_log_t, 1e-9), step)
            if td:
                monitor.scalar("losses/td_error", float(self.abs_td[sl].sum()) / (P * max(steps, 1)), step)
            for key, value in scalars.items():
                monitor.scalar(key, value[i] if isinstance(value, list) else value, step)
            log_watched(monitor, step, members=sl, **self._watch)
        if td:
            self.abs_td.zero_()
        self._last_log_t, self.last_log = now, step

    def stop_requested(self) -> bool:
        """One stop check: True once a signal arrived (or at the ``stop_after``-th check)."""
        self._checks += 1
        if self._signals.requested or (self.stop_after is not None and self._checks >= self.stop_after):
            self.stopped_early = True
        return self.stopped_early

    def done(self, step: int) -> bool:
        """Every member has its episodes, or the frames (env steps per member) are spent."""
        return self.episodes.complete() or (self.max_frames is not None and step >= self.max_frames)

    def should_stop(self, step: int) -> bool:
        """The run is over at ``step`` (:meth:`done`), or a signal arrived (checked last, so a run
        that ends on its own is never 'stopped early')."""
        return self.done(step) or self.stop_requested()

    def progress(self, step: int) -> tuple[int, int, str]:
        """``(total, initial, unit)`` of the progress bar of a lockstep loop at ``step``: episodes of
        all members when ``train.episodes`` is set, else agent-steps (advanced by :meth:`advance`)."""
        if self.n_episodes is not None:
            return self.P * self.n_episodes, int(np.minimum(self.episodes.count, self.n_episodes).sum()), "ep"
        return self.P * self.max_frames, self.P * step, "step"

    def advance(self, steps: int = 1) -> None:
        """``steps`` env steps of every member done (the bar counts them when it counts steps)."""
        if self.n_episodes is None:
            self.bar.update(self.P * steps)

    def finish(self, step: int, extra: dict | None = None) -> dict:
        """The end of every run: the guard, the final scalars, the summary, the last checkpoint
        (marked finished unless a signal stopped the run) and the closed outputs."""
        try:
            self.check_finite(self.abs_td, step)  # never checkpoint or summarise a diverged run
            for fn in self._before_snapshot:  # the parts the final statistics read, up to date
                fn()
            elapsed = self.elapsed()
            summaries = []
            for job, monitor, sl in zip(self.jobs, self.monitors, self.members, strict=True):
                s = summarize_run(self.episodes.lengths[sl], self.episodes.returns[sl], step, job.cfg.population,
                                  elapsed, self.stopped_early)
                s.update(extra or {})
                monitor.scalar("charts/SPS", s["sps"], step)
                log_watched(monitor, step, members=sl, **self._watch)
                summaries.append(s)
            summary = summaries[0] if len(self.jobs) == 1 else summaries
            path = save_checkpoint(self.out_dir, self.snapshot(step, finished=not self.stopped_early,
                                                               summary=summary, synced=True))
            if self.stopped_early:
                print(f"checkpoint written to {path}; run the same command to resume")
        finally:
            self.close()
        return summary

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        for m in self.monitors:
            m.close()
