"""When a run stops (plumbing): SIGINT, SIGTERM, SIGUSR1 and SIGUSR2 finish the step, checkpoint and
stop (:class:`GracefulExit`); a signal that arrives before the loop starts is kept for it
(:func:`defer_stop_signals`); tests stop a run deterministically with ``stop_after=N``
(:class:`StopControl`: the N-th stop check acts as a signal)."""

from __future__ import annotations

import signal
from collections.abc import Callable

__all__ = ["GracefulExit", "StopControl", "defer_stop_signals"]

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


class StopControl:
    """The loop's stop checks: :meth:`requested` is True once a stop signal arrived while the loop
    runs (inside :meth:`signals`), or at the ``stop_after``-th check (tests)."""

    def __init__(self, stop_after: int | None = None):
        self.stop_after = stop_after
        self.stopped_early = False
        self._signals: GracefulExit | None = None
        self._checks = 0

    def signals(self) -> GracefulExit:
        """The signal handlers for the loop's lifetime (a context manager)."""
        self._signals = GracefulExit()
        return self._signals

    def requested(self) -> bool:
        """One stop check."""
        self._checks += 1
        if self._signals.requested or (self.stop_after is not None and self._checks >= self.stop_after):
            self.stopped_early = True
        return self.stopped_early
