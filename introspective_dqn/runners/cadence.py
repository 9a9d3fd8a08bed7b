"""The log and monitor cadence (plumbing): every ``logging.log_every`` env steps each job's
TensorBoard run gets ``charts/SPS``, the mean |δ| (``losses/td_error``), the watched parts'
statistics (the queue, the embedding cache) and the loop's own scalars; the |δ| sums also feed
the non-finite guard, which stops a diverged run naming the member, the step and the last good
checkpoint."""

from __future__ import annotations

import os
import time
from dataclasses import asdict
from typing import Any

import numpy as np
import torch

from introspective_dqn.config import Config, NonFiniteError
from introspective_dqn.core.potential import EmbeddingQueuePotential
from introspective_dqn.runners.checkpoint import checkpoint_path
from introspective_dqn.runners.monitor import RunMonitor

__all__ = ["LogCadence", "flat_hparams", "log_watched"]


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


class LogCadence:
    """The outputs' cadence for one run of ``jobs`` (``members``: each job's slice of the population).

    Holds each job's :class:`RunMonitor` (opened by the harness when the loop starts), the |δ| sums
    ``abs_td [P]`` since the last log, and the step of the last log."""

    def __init__(self, jobs: list, members: list[slice], job_of: np.ndarray, log_every: int,
                 device: torch.device, seeds: list[int], out_dir: str):
        self.jobs, self.members, self.job_of, self.log_every = jobs, members, job_of, log_every
        self.seeds, self.out_dir = seeds, out_dir
        self.abs_td = torch.zeros(len(seeds), dtype=torch.float64, device=device)
        self.monitors: list[RunMonitor] = []
        self.last_log = 0
        self._watch: dict[str, Any] = {}
        self._last_log_t = time.perf_counter()

    @property
    def monitor(self) -> RunMonitor:
        """The (first) job's monitor."""
        return self.monitors[0]

    def start(self) -> None:
        """The loop starts now (``charts/SPS`` counts from here)."""
        self._last_log_t = time.perf_counter()

    def scalar(self, key: str, value: float, step: int) -> None:
        """A population-wide scalar, in every job's TensorBoard run."""
        for m in self.monitors:
            m.scalar(key, value, step)

    def scalar_mean(self, key: str, members: np.ndarray, values: np.ndarray, step: int) -> None:
        """The mean of ``values`` (one per member of ``members``) over each job's members, in its run."""
        jobs = self.job_of[members]
        for j, monitor in enumerate(self.monitors):
            sel = jobs == j
            if sel.any():
                monitor.scalar(key, float(values[sel].mean()), step)

    def watch(self, **parts) -> None:
        """Parts whose statistics every log reports: ``queue=``, ``potential=``, ``similarity=``."""
        self._watch.update({k: v for k, v in parts.items() if v is not None})

    def watched(self, monitor: RunMonitor, step: int, members: slice) -> None:
        """The watched parts' statistics over ``members``, in ``monitor`` at ``step``."""
        log_watched(monitor, step, members=members, **self._watch)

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

    def due(self, step: int) -> bool:
        """A log is due at ``step`` (``logging.log_every`` env steps since the last)."""
        return step - self.last_log >= self.log_every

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
            self.watched(monitor, step, sl)
        if td:
            self.abs_td.zero_()
        self._last_log_t, self.last_log = now, step

    def state_dict(self) -> dict:
        return {"last_log": self.last_log, "abs_td": self.abs_td.clone()}

    def load_state_dict(self, state: dict) -> None:
        self.last_log = state["last_log"]
        self.abs_td.copy_(state["abs_td"])

    def close(self) -> None:
        for m in self.monitors:
            m.close()
