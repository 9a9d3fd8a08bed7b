"""The checkpoint registry and the resume policy (plumbing, not a paper concept).

A loop registers each stateful part by name (:meth:`CheckpointRegistry.track`: how to save it and
how to load it back); a snapshot collects them beside the harness's own state, and a resume puts
them back.  :func:`checkpoint_to_resume` decides whether the run directory's checkpoint is this
run's (a checkpoint of another run is refused in one line, a finished run is not run again).
The file format (atomic writes, the ``weights_only`` loader) is :mod:`introspective_dqn.runners.checkpoint`'s.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

from introspective_dqn.config import UserError
from introspective_dqn.runners.checkpoint import load_checkpoint, save_checkpoint

__all__ = ["CHECKPOINT_VERSION", "CheckpointRegistry", "checkpoint_to_resume", "file_digest", "same_setting",
           "with_new_defaults"]

#: layout version of the checkpoints the harness writes (1: the per-loop layout before the harness)
CHECKPOINT_VERSION = 2
#: config sections a resumed run may change (run length, logging, threads, the resume policy)
_NOT_COMPARED = ("resume", "overwrite", "logging", "train", "threads")
#: names the harness's own state takes in a checkpoint, beside the parts
_RESERVED = ("harness", "episodes")


def file_digest(path: Any) -> str | None:
    """The SHA-256 of a file's bytes, or None where ``path`` names no file."""
    if not isinstance(path, str) or not os.path.isfile(path):
        return None
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()


def same_setting(key: str, saved, now, saved_digest: str | None = None) -> bool:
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


def checkpoint_to_resume(resume: bool, out_dir: str, jobs: list) -> tuple[dict | None, dict | None]:
    """``(checkpoint, finished_summary)``: ``resume=true`` picks up ``out_dir/checkpoint.pt`` if it
    belongs to the same run (``jobs``: its jobs, in order); the summary is set for a finished run."""
    ckpt = load_checkpoint(out_dir) if resume else None
    if ckpt is None:
        return None, None
    if ckpt.get("version") != CHECKPOINT_VERSION:
        raise UserError(f"{out_dir} holds a checkpoint of layout {ckpt.get('version')}, this version "
                        f"writes {CHECKPOINT_VERSION}; use another hydra.run.dir, or resume=false overwrite=true")
    saved_jobs = ckpt.get("jobs") or [{"config": ckpt["config"]}]
    if len(saved_jobs) != len(jobs):
        raise UserError(f"{out_dir} holds a checkpoint of {len(saved_jobs)} jobs, not {len(jobs)}; "
                        "use another sweep directory")
    for job, saved_job in zip(jobs, saved_jobs, strict=True):
        now, saved = asdict(job.cfg), with_new_defaults(saved_job["config"], job.cfg)
        for key in sorted(set(saved) | set(now)):
            if key not in _NOT_COMPARED and not same_setting(key, saved.get(key), now.get(key),
                                                             saved_job.get("demos_sha256")):
                raise UserError(f"{out_dir} holds a checkpoint of a different run ({key} differs: "
                                f"{saved.get(key)} vs {now.get(key)}); use another hydra.run.dir")
    if ckpt["finished"]:
        print(f"{out_dir} holds a finished run; nothing to do (resume=false overwrite=true starts afresh)")
        return ckpt, ckpt["summary"]
    return ckpt, None


class CheckpointRegistry:
    """The run's stateful parts by name, and the checkpoints made of them.

    Args:
        out_dir: where ``checkpoint.pt`` goes.
        every: ``train.checkpoint_every`` (env steps per member), or None for none but the last.
        ckpt: the checkpoint being resumed, or None.
        header: ``header(step, finished, summary)``, the harness's own part of a snapshot.
    """

    def __init__(self, out_dir: str, every: int | None, ckpt: dict | None,
                 header: Callable[[int, bool, dict | None], dict]):
        self.out_dir, self.every, self.ckpt, self.header = out_dir, every, ckpt, header
        self._parts: dict[str, tuple[Callable[[], Any], Callable[[Any], None]]] = {}
        self._before_snapshot: list[Callable[[], None]] = []

    def track(self, name: str, save: Callable[[], Any], load: Callable[[Any], None]) -> None:
        """Register a stateful part: ``save()`` gives its checkpointed state, ``load(state)`` puts it back."""
        if name in self._parts or name in _RESERVED:
            raise ValueError(f"CheckpointRegistry.track: {name!r} is already registered")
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

    def before_snapshot(self, fn: Callable[[], None]) -> None:
        """Run ``fn()`` before every snapshot (a loop whose parts live elsewhere brings them up to date)."""
        self._before_snapshot.append(fn)

    def sync(self) -> None:
        """Run the :meth:`before_snapshot` hooks (the parts up to date, for a snapshot or the final statistics)."""
        for fn in self._before_snapshot:
            fn()

    def snapshot(self, step: int, finished: bool = False, summary: dict | None = None, synced: bool = False) -> dict:
        """Every registered part plus the harness's own state, for :func:`save_checkpoint`
        (``synced``: the :meth:`before_snapshot` hooks have just run)."""
        if not synced:
            self.sync()
        return {**self.header(step, finished, summary),
                "parts": {name: save() for name, (save, _) in self._parts.items()}}

    def save(self, step: int, finished: bool = False, summary: dict | None = None, synced: bool = False) -> str:
        """Write a checkpoint now; returns its path."""
        return save_checkpoint(self.out_dir, self.snapshot(step, finished, summary, synced))

    def maybe(self, step: int, prev_step: int | None = None) -> None:
        """Write a periodic checkpoint when ``step`` reaches a multiple of ``train.checkpoint_every``
        (``prev_step``: the step before this batch, for loops that advance several steps at once)."""
        if self.every is None:
            return
        prev = step - 1 if prev_step is None else prev_step
        if step // self.every > prev // self.every:
            self.save(step)
