"""The analysis side's errors and warnings: bad input is an :class:`AnalysisError` (the CLI
prints it as one line and exits 2), a fact worth knowing an :class:`AnalysisWarning`."""

from __future__ import annotations

import warnings


class AnalysisError(Exception):
    """Bad input; the CLI prints the message as one line and exits with code 2."""


class AnalysisWarning(UserWarning):
    """Something in the data worth knowing (truncation, duplicates, dropped rows)."""


def warn(msg: str) -> None:
    warnings.warn(msg, AnalysisWarning, stacklevel=3)


def one_line(msg: object) -> str:
    return " ".join(str(msg).split())
