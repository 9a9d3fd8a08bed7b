"""The run harness the training loops share (plumbing, not a paper concept).

A Dopamine-style *Runner* apart from the learner: each loop in :mod:`introspective_dqn.runners`
keeps only its algorithm (Alg. 1 for the Q(λ) loops, DQN for the TorchRL ones) and talks to a
:class:`RunContext`, which is built of one part per responsibility:

* **the checkpoint registry** — ``ctx.checkpoints`` (:class:`~introspective_dqn.runners.registry.CheckpointRegistry`):
  the loop registers its stateful parts (agent, env, queue, loop state) by name; periodic
  checkpoints (``train.checkpoint_every``) and the last one collect them beside the harness's own
  state (episode statistics, elapsed time, log position, the outputs' position).  The resume
  policy is applied at construction: a checkpoint of another run is refused, a finished run is not
  run again (:attr:`RunContext.finished_summary`); :meth:`RunContext.restore` puts everything back;
* **the log and monitor cadence** — ``ctx.logs`` (:class:`~introspective_dqn.runners.cadence.LogCadence`):
  ``metrics.csv`` and TensorBoard (:class:`~introspective_dqn.runners.monitor.RunMonitor`), the
  scalars every ``logging.log_every`` steps, the |δ| sums and the non-finite guard;
* **stop control** — ``ctx.stop`` (:class:`~introspective_dqn.runners.stopping.StopControl`):
  SIGINT, SIGTERM, SIGUSR1 and SIGUSR2 finish the step, checkpoint and stop; tests stop a run
  deterministically with ``stop_after=N``;
* **the episodes** — ``ctx.episodes`` (:class:`~introspective_dqn.runners.episodes.EpisodeLog`): one
  ``metrics.csv`` row per finished episode; each loop sums its episodes in flight with an
  :class:`~introspective_dqn.runners.episodes.EpisodeTally`.

The loop's own calls to the context itself are few: :meth:`~RunContext.seed_everything`, :meth:`~RunContext.restore`
when :attr:`~RunContext.resuming`, :meth:`~RunContext.running` around the loop,
:meth:`~RunContext.should_stop` at each step, and :meth:`~RunContext.finish` at the end.
"""

from __future__ import annotations

import dataclasses
import os
import random
import sys
import time
from contextlib import contextmanager
from dataclasses import asdict

import numpy as np
import torch

from introspective_dqn.config import Config
from introspective_dqn.runners.cadence import LogCadence, flat_hparams
from introspective_dqn.runners.episodes import EpisodeLog, summarize_run
from introspective_dqn.runners.monitor import RunMonitor
from introspective_dqn.runners.registry import (
    CHECKPOINT_VERSION,
    CheckpointRegistry,
    checkpoint_to_resume,
    file_digest,
)
from introspective_dqn.runners.stopping import StopControl

__all__ = ["RunContext", "Job", "population_config"]


@dataclasses.dataclass
class Job:
    """One Hydra job: its config (``population`` members, member k seeded ``seed + k``) and its run
    directory (``metrics.csv``, ``tb/``, ``.hydra/``)."""

    cfg: Config
    out_dir: str


def population_config(jobs: list[Job]) -> Config:
    """The config of ``jobs`` trained as one population: the first job's, with every job's members."""
    return dataclasses.replace(jobs[0].cfg, population=sum(j.cfg.population for j in jobs))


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
        self.episodes = EpisodeLog(self.P, self.seeds, self.n_episodes, sizes)
        self.bar = None
        self._elapsed_before = 0.0
        self._t_start = time.perf_counter()
        self._demos_digests = [file_digest(j.cfg.demos) for j in self.jobs]  # the demos this run loads
        self.ckpt, self.finished_summary = checkpoint_to_resume(cfg.resume, out_dir, self.jobs)
        self.checkpoints = CheckpointRegistry(out_dir, cfg.train.checkpoint_every, self.ckpt, self._header)
        self.logs = LogCadence(self.jobs, self.members, self.episodes.job_of, cfg.logging.log_every,
                               torch.device(cfg.device), self.seeds, out_dir)
        self.stop = StopControl(stop_after)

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

    # ------------------------------------------------------------- checkpoints
    def _header(self, step: int, finished: bool, summary: dict | None) -> dict:
        """The harness's own part of a checkpoint (the registry adds the loop's parts)."""
        return {
            "version": CHECKPOINT_VERSION, "finished": finished, "summary": summary, "config": asdict(self.cfg),
            "jobs": [{"config": asdict(j.cfg), "out_dir": j.out_dir, "demos_sha256": d}
                     for j, d in zip(self.jobs, self._demos_digests, strict=True)],
            "episodes": self.episodes.state_dict(),
            "harness": {**self.logs.state_dict(), "elapsed": self.elapsed()},
            "monitors": [m.position(step) for m in self.logs.monitors],
        }

    def restore(self, *names: str) -> None:
        """Load the named parts (every registered part, and the harness's own state, if none are
        named) from the checkpoint."""
        self.checkpoints.restore(*names)
        if not names:
            self.episodes.load_state_dict(self.ckpt["episodes"])
            h = self.ckpt["harness"]
            self.logs.load_state_dict(h)
            self._elapsed_before = h["elapsed"]

    # ------------------------------------------------------------------- run
    @contextmanager
    def running(self, total: int, initial: int, unit: str, desc: str):
        """Open the outputs, the progress bar and the signal handlers around the loop; on an
        exception the rows of finished episodes stay flushed and the outputs are closed."""
        from tqdm.auto import tqdm

        lg = self.cfg.logging
        os.makedirs(self.out_dir, exist_ok=True)  # a group's checkpoint directory
        monitors = self.logs.monitors
        for i, job in enumerate(self.jobs):
            monitors.append(RunMonitor(job.out_dir, lg.tensorboard, flat_hparams(job.cfg),
                                       resume=self.ckpt["monitors"][i] if self.ckpt else None))
        tb = monitors[0].tb_dir if len(self.jobs) == 1 else os.path.commonpath([m.tb_dir for m in monitors])
        print(f"TensorBoard logs: {tb}\n  view with: tensorboard --logdir {tb}")
        show = lg.progress and (lg.progress_non_tty or sys.stderr.isatty())
        self.bar = tqdm(total=total, initial=initial, unit=unit, disable=not show, dynamic_ncols=True,
                        desc=desc, mininterval=0.5, maxinterval=5.0)
        self.episodes.monitors, self.episodes.bar = monitors, self.bar
        self._t_start = time.perf_counter()
        self.logs.start()
        try:
            with self.stop.signals():
                yield self
        except BaseException:
            self.close()
            raise
        self.bar.close()

    def elapsed(self) -> float:
        """Wall time of the run, including the processes before a resume."""
        return self._elapsed_before + time.perf_counter() - self._t_start

    def done(self, step: int) -> bool:
        """Every member has its episodes, or the frames (env steps per member) are spent."""
        return self.episodes.complete() or (self.max_frames is not None and step >= self.max_frames)

    def should_stop(self, step: int) -> bool:
        """The run is over at ``step`` (:meth:`done`), or a signal arrived (checked last, so a run
        that ends on its own is never 'stopped early')."""
        return self.done(step) or self.stop.requested()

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
        stopped = self.stop.stopped_early
        try:
            self.logs.check_finite(self.logs.abs_td, step)  # never checkpoint or summarise a diverged run
            self.checkpoints.sync()  # the parts the final statistics read, up to date
            elapsed = self.elapsed()
            summaries = []
            for job, monitor, sl in zip(self.jobs, self.logs.monitors, self.members, strict=True):
                s = summarize_run(self.episodes.lengths[sl], self.episodes.returns[sl], step, job.cfg.population,
                                  elapsed, stopped)
                s.update(extra or {})
                monitor.scalar("charts/SPS", s["sps"], step)
                self.logs.watched(monitor, step, sl)
                summaries.append(s)
            summary = summaries[0] if len(self.jobs) == 1 else summaries
            path = self.checkpoints.save(step, finished=not stopped, summary=summary, synced=True)
            if stopped:
                print(f"checkpoint written to {path}; run the same command to resume")
        finally:
            self.close()
        return summary

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        self.logs.close()
