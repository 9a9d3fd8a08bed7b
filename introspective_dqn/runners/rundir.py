"""The run-directory policy and the one-line run report, shared by the CLI and the population launcher.

Not a paper concept.  ``resume=true`` (the default) continues the run whose checkpoint the
directory holds; ``resume=false`` never silently reuses a directory holding a run, unless
``overwrite=true``.  A job trained in a population (``hydra/launcher=population``) keeps its rows
in its own directory and its checkpoint in the group's (``checkpoint_dir``).
"""

from __future__ import annotations

import os
import shutil

from introspective_dqn.config import Config, UserError
from introspective_dqn.runners.checkpoint import CHECKPOINT_NAME

__all__ = ["check_out_dir", "prepare_run_dir", "report"]


def check_out_dir(out_dir: str) -> None:
    """``out_dir`` exists and is writable, or a one-line :class:`UserError`."""
    try:
        os.makedirs(out_dir, exist_ok=True)
        probe = os.path.join(out_dir, ".write_probe")
        with open(probe, "w") as fh:
            fh.write("ok")
        os.remove(probe)
    except OSError as e:
        raise UserError(f"output directory {out_dir} is not writable: {e.strerror}") from None


def prepare_run_dir(cfg: Config, out_dir: str, checkpoint_dir: str | None = None) -> None:
    """Apply ``resume`` / ``overwrite`` to ``out_dir`` (rows, TensorBoard) and ``checkpoint_dir``
    (where the run's checkpoint lives; default ``out_dir``)."""
    ckpt = os.path.join(checkpoint_dir or out_dir, CHECKPOINT_NAME)
    metrics = os.path.join(out_dir, "metrics.csv")
    if cfg.resume:
        if os.path.exists(metrics) and not os.path.exists(ckpt):
            raise UserError(f"{out_dir} holds metrics.csv but no checkpoint to resume from; "
                            "use another hydra.run.dir, or resume=false overwrite=true")
        return
    holds = [p for p in (ckpt, metrics) if os.path.exists(p)]
    if holds and not cfg.overwrite:
        raise UserError(f"{out_dir} already holds a run; resume=true continues it, overwrite=true replaces it")
    for p in holds:
        os.remove(p)
    if holds:
        shutil.rmtree(os.path.join(out_dir, "tb"), ignore_errors=True)


def report(cfg: Config, out_dir: str, result: dict) -> str:
    """The run's one-line summary and where its rows are."""
    return (
        f"[{cfg.agent.name} shaping={cfg.shaping.name} P={cfg.population}] "
        f"{result['episodes_per_member']} episodes/member: over the last 100 episodes, mean episode "
        f"length {result['mean_last100_length']:.1f} ± {result['std_last100_length']:.1f}, mean return "
        f"{result['mean_last100_return']:.1f} ± {result['std_last100_return']:.1f} "
        f"(± std across {cfg.population} members), {result['sps']:.0f} agent-steps/s"
        + (" (stopped early by a signal)" if result["stopped_early"] else "")
        + f"\nmetrics: {os.path.join(out_dir, 'metrics.csv')}"
    )
