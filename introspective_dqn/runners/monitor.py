"""Run outputs: ``metrics.csv`` (one row per finished episode per member) and TensorBoard.

Not a paper concept; this is the monitoring contract every later tool
(``introspective_dqn.analyze``, the notebook) reads:

* ``metrics.csv`` — columns :data:`METRIC_COLUMNS`, one row per finished
  episode per member, written and flushed as episodes finish, so killing the
  run loses no finished episode.  ``return`` is the environment's own,
  unshaped return; ``shaped_return`` adds the shaping terms F.
* TensorBoard, through ``torch.utils.tensorboard.SummaryWriter``, with
  CleanRL's keys (``charts/episodic_return``, ``charts/SPS``, ``losses/...``)
  and the config as a markdown table under ``hyperparameters``.
"""

from __future__ import annotations

import csv
import os
import time
from collections.abc import Sequence

import numpy as np

METRIC_COLUMNS = (
    "member",
    "seed",
    "episode",
    "env_steps",
    "return",
    "shaped_return",
    "length",
    "wall_time",
    "interrupted",
)


class RunMonitor:
    """Writes the run's ``metrics.csv`` and TensorBoard events under ``out_dir``."""

    def __init__(
        self,
        out_dir: str,
        tensorboard: bool = True,
        hparams: dict | None = None,
        resume: dict | None = None,
    ):
        """``resume`` (from :meth:`position`) continues a checkpointed run: ``metrics.csv`` is cut
        back to the checkpoint's byte offset and TensorBoard events from its step on are purged."""
        os.makedirs(out_dir, exist_ok=True)
        self.out_dir = out_dir
        self.csv_path = os.path.join(out_dir, "metrics.csv")
        self.tb_dir = os.path.join(out_dir, "tb")
        if resume is not None and os.path.exists(self.csv_path):
            with open(self.csv_path, "r+b") as fh:
                fh.truncate(resume["csv_bytes"])
        new = not os.path.exists(self.csv_path) or os.path.getsize(self.csv_path) == 0
        self._fh = open(self.csv_path, "a", newline="")
        self._csv = csv.writer(self._fh)
        if new:
            self._csv.writerow(METRIC_COLUMNS)
            self._fh.flush()
        self._t0 = time.perf_counter() - (resume["elapsed"] if resume else 0.0)
        self.rows_written = resume["rows"] if resume else 0
        self.writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(self.tb_dir, purge_step=resume["step"] if resume else None)
            if hparams and not resume:
                table = "\n".join(f"|{k}|{v}|" for k, v in sorted(hparams.items()))
                self.writer.add_text("hyperparameters", "|param|value|\n|-|-|\n" + table)

    # -------------------------------------------------------------- episodes
    def episodes(
        self,
        member: Sequence[int],
        seed: Sequence[int],
        episode: Sequence[int],
        env_steps: Sequence[int],
        ret: Sequence[float],
        shaped_return: Sequence[float],
        length: Sequence[int],
        step: int,
        interrupted: Sequence[int] | None = None,
    ) -> None:
        """Append finished episodes (one row each) and flush.

        ``interrupted`` marks episodes cut short by an emulator restart (1) — not finished by
        the environment, so analyses can drop them.
        """
        flags = [int(f) for f in interrupted] if interrupted is not None else [0] * len(member)
        self._write_rows(member, seed, episode, env_steps, ret, shaped_return, length, flags)
        if self.writer is not None and len(member):
            self.writer.add_scalar("charts/episodic_return", sum(ret) / len(ret), step)
            self.writer.add_scalar("charts/episodic_length", sum(length) / len(length), step)
            self.writer.add_scalar("charts/episodic_shaped_return", sum(shaped_return) / len(shaped_return), step)

    def _write_rows(self, member, seed, episode, env_steps, ret, shaped_return, length, flags) -> None:
        """One ``metrics.csv`` row per episode (the returns as :func:`_cells` gives them), one flush."""
        wall = round(time.perf_counter() - self._t0, 3)
        self._csv.writerows((m, s, e, k, r, sr, ln, wall, f) for m, s, e, k, r, sr, ln, f in
                            zip(member, seed, episode, env_steps, _cells(ret), _cells(shaped_return), length,
                                flags, strict=True))
        self._fh.flush()
        self.rows_written += len(member)

    def episodes_at(
        self,
        steps: Sequence[int],
        member: Sequence[int],
        seed: Sequence[int],
        episode: Sequence[int],
        env_steps: Sequence[int],
        ret: Sequence[float],
        shaped_return: Sequence[float],
        length: Sequence[int],
        extra: dict | None = None,
    ) -> None:
        """:meth:`episodes` for the episodes of several steps at once (rows in step order; ``steps``
        each row's TensorBoard step): the same rows and the same per-step TensorBoard means, written
        with one flush and one event per step (a loop that advances many steps per call,
        runners/q_lambda_numba.py).  ``extra``: tag → one value per row, logged as the mean of a
        step's rows (``float(np.mean(...))``, as :meth:`scalar` of such a mean logs it)."""
        n = len(member)
        if not n:
            return
        self._write_rows(member, seed, episode, env_steps, ret, shaped_return, length, [0] * n)
        if self.writer is None:
            return
        from tensorboard.compat.proto.summary_pb2 import Summary

        file_writer = self.writer._get_file_writer()
        i = 0
        while i < n:  # one set of means per step, as episodes() writes them
            j = i + 1
            while j < n and steps[j] == steps[i]:
                j += 1
            r, sr, ln = ret[i:j], shaped_return[i:j], length[i:j]
            values = [Summary.Value(tag="charts/episodic_return", simple_value=sum(r) / len(r)),
                      Summary.Value(tag="charts/episodic_length", simple_value=sum(ln) / len(ln)),
                      Summary.Value(tag="charts/episodic_shaped_return", simple_value=sum(sr) / len(sr))]
            for tag, v in (extra or {}).items():
                values.append(Summary.Value(tag=tag, simple_value=float(np.mean(v[i:j]))))
            file_writer.add_summary(Summary(value=values), steps[i])
            i = j

    def position(self, step: int) -> dict:
        """Where the outputs stand, for a checkpoint (see ``resume``)."""
        self._fh.flush()
        if self.writer is not None:
            self.writer.flush()
        return {"csv_bytes": self._fh.tell(), "rows": self.rows_written, "step": step,
                "elapsed": time.perf_counter() - self._t0}

    # --------------------------------------------------------------- scalars
    def scalar(self, key: str, value: float, step: int) -> None:
        if self.writer is not None:
            self.writer.add_scalar(key, value, step)

    def histogram(self, key: str, values, step: int) -> None:
        if self.writer is not None and len(values):
            self.writer.add_histogram(key, values, step)

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` ran (the run's outputs are flushed and released)."""
        return self._fh.closed

    def close(self) -> None:
        if self._fh.closed:
            return
        self._fh.flush()
        self._fh.close()
        if self.writer is not None:
            self.writer.flush()
            self.writer.close()


def _cells(values: Sequence[float]) -> list:
    """The values as the csv writer should write them, without a string per value: a whole number
    (finite, below 1e15) as an ``int`` (``200``, not ``200.0``), any other as a ``float`` (whose
    ``str``, which the writer takes, is its ``repr``).  One numpy pass decides which."""
    a = np.asarray(values, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        whole = np.isfinite(a) & (a == np.trunc(a)) & (np.abs(a) < 1e15)
    if whole.all():
        return a.astype(np.int64).tolist()
    out = a.tolist()
    if whole.any():
        idx = np.flatnonzero(whole)
        for i, v in zip(idx.tolist(), a[idx].astype(np.int64).tolist(), strict=True):
            out[i] = v
    return out
