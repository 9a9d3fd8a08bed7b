"""Atomic checkpoints of a training run (not a paper concept: reliability plumbing).

A checkpoint is one ``torch.save`` file written to a temporary name in the same
directory, flushed to disk and renamed over ``checkpoint.pt`` (``os.replace``
is atomic on POSIX), so a crash mid-write leaves the previous checkpoint intact.
"""

from __future__ import annotations

import os
import random
import tempfile
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

CHECKPOINT_NAME = "checkpoint.pt"


def checkpoint_path(run_dir: str) -> str:
    return os.path.join(run_dir, CHECKPOINT_NAME)


def save_checkpoint(run_dir: str, state: dict[str, Any]) -> str:
    """Write ``state`` to ``run_dir/checkpoint.pt`` atomically; returns the path."""
    path = checkpoint_path(run_dir)
    fd, tmp = tempfile.mkstemp(prefix=".checkpoint-", suffix=".tmp", dir=run_dir)
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(state, fh)
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; a checkpoint is an ordinary file
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


def load_checkpoint(run_dir: str) -> dict[str, Any] | None:
    """The checkpoint in ``run_dir``, or None if there is none."""
    path = checkpoint_path(run_dir)
    if not os.path.exists(path):
        return None
    return torch.load(path, map_location="cpu", weights_only=False)


def rng_state(gym_envs: Sequence = ()) -> dict[str, Any]:
    """The process's torch / numpy / random generators and the ``np_random`` of ``gym_envs``."""
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "random": random.getstate(),
            "env": [e.unwrapped.np_random.bit_generator.state for e in gym_envs]}


def restore_rng(state: dict[str, Any], gym_envs: Sequence = (), process: bool = True, envs: bool = True) -> None:
    """Undo :func:`rng_state`; ``process`` / ``envs`` restore only one part (a learner may need
    the envs' generators before building its collector, and the process's after)."""
    if envs:
        for e, st in zip(gym_envs, state["env"], strict=True):
            e.unwrapped.np_random.bit_generator.state = st
    if process:
        torch.set_rng_state(state["torch"])
        np.random.set_state(state["numpy"])
        random.setstate(state["random"])


def shaping_state(queue, potential, similarity=None, snapshot=None) -> dict[str, Any]:
    """The shaping side of a checkpoint: the queue, ρ (schedules change it), and for embedding
    similarity the trunk snapshot and its refresh count (``snapshot`` is its saved form)."""
    return {"queue": queue.state_dict() if queue is not None else None,
            "rho": potential.rho if potential is not None else None,
            "embedding_snapshot": snapshot,
            "embedding_refreshes": similarity.n_refreshes if similarity is not None else 0}


def restore_shaping(state: dict[str, Any], queue, potential, similarity=None, load_snapshot=None) -> None:
    """Undo :func:`shaping_state`; ``load_snapshot(saved)`` puts the trunk snapshot back, after
    which the similarity is refreshed (its cached entry embeddings are recomputed)."""
    if queue is not None:
        queue.load_state_dict(state["queue"])
    if potential is not None:
        potential.rho = state["rho"]
    if load_snapshot is not None and state["embedding_snapshot"] is not None:
        load_snapshot(state["embedding_snapshot"])
        similarity.refresh()
        similarity.n_refreshes = state["embedding_refreshes"]
