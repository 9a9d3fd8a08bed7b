"""Where a study's populations train: ``hydra.launcher.engine=local|ray|submitit``.

Not a paper concept.  The population launcher (``hydra/launcher=population``) groups a
multirun's jobs into populations; an engine trains the groups and reports each one's summaries
(or its error).  Every engine runs the same :func:`train_group`, so a job's rows do not depend
on the engine (``tests/test_engines.py``).

* ``local`` — ``hydra.launcher.n_workers`` processes of a :mod:`concurrent.futures` pool on this
  machine (in this process when one worker or one group).  SIGTERM / SIGUSR1 to the launcher
  reach the workers, which checkpoint and stop; a worker whose launcher died (even SIGKILLed)
  checkpoints, stops and exits, so no process is left behind.
* ``ray`` — each group is a Ray task of ``hydra.launcher.ray.remote.num_cpus`` CPUs on a cluster
  (``hydra.launcher.ray.init.address``: ``auto`` or ``host:port`` joins a running one, none
  starts one on this machine).  A group lost with its worker or node is retried
  (``remote.max_retries``) and resumes from its checkpoint.  A dead driver's tasks are ended by
  Ray itself.
* ``submitit`` — one SLURM job per group, submitted as one array (``submitit.cluster=local``: the
  same jobs as processes on this machine).  SIGTERM, SIGUSR1 or submitit's preemption signal
  (SIGUSR2, ``--signal``) makes a group checkpoint, stop and requeue itself; the requeued job
  resumes from the checkpoint.  Like every SLURM job, the groups outlive the launcher.

Whatever the engine, a group keeps its checkpoint in the sweep directory (shared storage on a
cluster) and a rerun of the same command resumes every group from it.  A lock in the group's
checkpoint directory keeps two processes from training one group at once.
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing
import os
import shutil
import signal
import socket
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import filelock

from introspective_dqn.config import ConfigError, UserError

__all__ = ["ENGINES", "Group", "LocalEngine", "RayEngine", "SubmititEngine", "make_engine", "train_group"]

ENGINES = ("local", "ray", "submitit")
NOT_STARTED = "not started: the launcher was stopped by a signal; run the same command to continue"
LOCK_NAME = ".train.lock"


@dataclasses.dataclass
class Group:
    """One population: the launcher's indices of its jobs, each job's (config, run directory),
    and the group's checkpoint directory (None: a group of one keeps it in its run directory)."""

    indices: list[int]
    jobs: list[tuple[Any, str]]
    group_dir: str | None


#: called once per group with its jobs' summaries (in job order) or the error that ended it
Done = Callable[[Group, "list[dict] | BaseException"], None]


# ---------------------------------------------------------------------------- the group's task
def train_group(jobs: list[tuple[Any, str]], group_dir: str | None, cwd: str | None = None,
                lock_wait_s: float = 120.0) -> list[dict]:
    """Train one group and return its jobs' summaries, in order (what every engine runs); ``cwd``:
    the launcher's working directory, where relative paths of the configs point (if it exists here).

    A group with no checkpoint yet starts afresh: rows and TensorBoard events that an earlier,
    lost attempt of it left behind are removed first, so a retried group never duplicates rows
    (the launcher has already refused a run directory holding rows of some other run)."""
    from introspective_dqn.runners.checkpoint import checkpoint_path
    from introspective_dqn.runners.stopping import defer_stop_signals

    undo = defer_stop_signals()  # a signal during the start-up stops the run at its first step
    try:
        if cwd is not None and os.path.isdir(cwd):
            os.chdir(cwd)
        from introspective_dqn.runners import run_training
        from introspective_dqn.runners.harness import Job, population_config

        ckpt_dir = group_dir if group_dir is not None else jobs[0][1]
        os.makedirs(ckpt_dir, exist_ok=True)
        with _exclusive(os.path.join(ckpt_dir, LOCK_NAME), lock_wait_s):
            if not os.path.exists(checkpoint_path(ckpt_dir)):
                for _, out_dir in jobs:
                    _remove_unsaved(out_dir)
            if group_dir is None:
                (cfg, out_dir), = jobs
                return [run_training(cfg, out_dir)]
            specs = [Job(cfg, out_dir) for cfg, out_dir in jobs]
            return run_training(population_config(specs), group_dir, jobs=specs)
    finally:
        undo()  # a Ray worker, which trains one group after another, gets its own handlers back


def _remove_unsaved(out_dir: str) -> None:
    path = os.path.join(out_dir, "metrics.csv")
    if os.path.exists(path):
        os.remove(path)
    shutil.rmtree(os.path.join(out_dir, "tb"), ignore_errors=True)


@contextlib.contextmanager
def _exclusive(path: str, wait_s: float):
    """The group's lock (``filelock``), waited for up to ``wait_s`` seconds (a lost attempt's
    process may take a moment to die), then a one-line :class:`UserError` naming its holder."""
    lock = filelock.FileLock(path, timeout=wait_s)
    try:
        lock.acquire()
    except filelock.Timeout:
        with open(path) as fh:
            holder = fh.read().strip() or "unknown"
        raise UserError(f"{os.path.dirname(path)} is being trained by another process "
                        f"(host and pid: {holder}); wait for it to end, or stop it") from None
    try:
        with open(path, "w") as fh:
            fh.write(f"{socket.gethostname()} {os.getpid()}\n")  # who trains the group
        yield
    finally:
        lock.release()


def _summaries_stopped(result: list[dict]) -> bool:
    return any(r["stopped_early"] for r in result)


# --------------------------------------------------------------------------------- local
class LocalEngine:
    """The groups on this machine, ``n_workers`` at a time."""

    def __init__(self, n_workers: int | None = None):
        self.n_workers = n_workers or os.cpu_count() or 1

    def run(self, groups: list[Group], done: Done) -> None:
        if self.n_workers == 1 or len(groups) <= 1:  # in this process, one group after another
            from introspective_dqn.runners.stopping import defer_stop_signals

            defer_stop_signals()  # a signal between two groups stops the next one at its first step
            stopped = False
            for g in groups:
                if stopped:  # a signal stopped the last group: start no other
                    done(g, UserError(NOT_STARTED))
                    continue
                try:
                    result = train_group(g.jobs, g.group_dir)
                    stopped = _summaries_stopped(result)
                    done(g, result)
                except Exception as e:  # noqa: BLE001 - reported job by job, as Hydra does
                    done(g, e)
            return
        signals = _ForwardSignals()
        queue = list(groups)
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(self.n_workers, len(groups)), mp_context=ctx) as pool:
            running: dict = {}
            while queue or running:
                # start groups only while a worker is free: the pool would queue them ahead, and
                # a queued group could not be held back after a signal
                while queue and len(running) < self.n_workers and not signals.stopped:
                    g = queue.pop(0)
                    running[pool.submit(_worker, g.jobs, g.group_dir, os.getpid())] = g
                if signals.stopped:
                    for g in queue:
                        done(g, UserError(NOT_STARTED))
                    queue = []
                if not running:
                    break
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in finished:
                    g = running.pop(fut)
                    try:
                        done(g, fut.result())
                    except BrokenProcessPool:
                        done(g, UserError("a worker process died (killed?); run the same command to resume"))
                    except Exception as e:  # noqa: BLE001 - reported job by job, as Hydra does
                        done(g, e)


_WATCHING: list[int] = []  # the launcher this pool worker watches (one thread per process)


def _worker(jobs, group_dir, launcher_pid: int) -> list[dict]:
    """A pool worker's task: :func:`train_group`, ended with its launcher."""
    if not _WATCHING:
        _WATCHING.append(launcher_pid)
        threading.Thread(target=_watch_parent, args=(launcher_pid,), daemon=True).start()
    result = train_group(jobs, group_dir)
    if os.getppid() != launcher_pid:  # the launcher died while we trained: nobody reads the result
        os._exit(0)
    return result


def _watch_parent(launcher_pid: int, period_s: float = 0.5, grace_s: float = 120.0) -> None:
    """Once the launcher is gone (this process re-parented), stop the run as SIGTERM would (it
    checkpoints at its next step), and exit at the latest ``grace_s`` later."""
    while os.getppid() == launcher_pid:
        time.sleep(period_s)
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(grace_s)
    os._exit(1)


class _ForwardSignals:
    """SIGTERM / SIGUSR1 to the launcher reach the workers, which checkpoint and stop; no group is
    started after one (a rerun of the same command runs them)."""

    def __init__(self) -> None:
        self.stopped = False
        for sig in (signal.SIGTERM, signal.SIGUSR1):
            signal.signal(sig, self._forward)

    def _forward(self, signum, frame) -> None:
        self.stopped = True
        for child in multiprocessing.active_children():
            os.kill(child.pid, signum)


# ----------------------------------------------------------------------------------- ray
class RayEngine:
    """Each group a Ray task; ``init``: keyword arguments of :func:`ray.init` (``address``, ...),
    ``remote``: of :func:`ray.remote` (``num_cpus``, ``max_retries``, ...)."""

    def __init__(self, init: dict | None = None, remote: dict | None = None):
        self.init = {"include_dashboard": False, **(init or {})}
        if self.init.get("address") in (None, ""):
            self.init["address"] = "local"  # a fresh Ray here, even where one is running
        self.remote = {"num_cpus": 1, "max_retries": 3, **(remote or {})}

    def run(self, groups: list[Group], done: Done) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError("hydra.launcher.engine=ray needs Ray: pip install -e '.[sweep]'") from None
        from ray import exceptions as rex

        started_here = not ray.is_initialized()
        if started_here:
            try:
                ray.init(**self.init)
            except ConnectionError as e:
                raise UserError(f"hydra.launcher.ray.init.address={self.init.get('address')}: {e}") from None
        stop = None
        try:
            task = ray.remote(**{**self.remote, "retry_exceptions": False})(train_group)
            refs = {task.remote(g.jobs, g.group_dir, cwd=os.getcwd()): g for g in groups}
            stop = _CancelOnSignal(ray, refs)
            while refs:
                ready, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)  # a signal is handled within 1 s
                for ref in ready:
                    g = refs.pop(ref)
                    try:
                        done(g, ray.get(ref))
                    except rex.TaskCancelledError:
                        done(g, UserError(NOT_STARTED))
                    except rex.RayTaskError as e:  # the group's own error, as the local engine reports it
                        done(g, e.cause if isinstance(e.cause, Exception) else e)
                    except rex.RayError as e:  # its worker or node lost more often than it may be retried
                        done(g, UserError(f"the group's worker or node was lost {self.remote['max_retries'] + 1} "
                                          f"times ({type(e).__name__}); run the same command to resume"))
        finally:
            if stop is not None:
                stop.restore()
            if started_here:
                ray.shutdown()


class _CancelOnSignal:
    """SIGTERM / SIGUSR1 / SIGINT to the driver cancel the groups: a running one is interrupted
    (SIGINT in its worker), checkpoints and stops; a waiting one never starts."""

    def __init__(self, ray, refs: dict):
        self.ray, self.refs, self.stopped, self.old = ray, refs, False, {}
        for sig in (signal.SIGTERM, signal.SIGUSR1, signal.SIGINT):
            self.old[sig] = signal.signal(sig, self._cancel)

    def _cancel(self, signum, frame) -> None:
        self.stopped = True
        for ref in list(self.refs):
            self.ray.cancel(ref, force=False)

    def restore(self) -> None:
        for sig, old in self.old.items():
            signal.signal(sig, old)


# ------------------------------------------------------------------------------ submitit
class SubmititEngine:
    """One SLURM job per group, submitted as one array (``cluster=local``: processes here).

    ``params``: ``cluster`` (slurm | local | none: slurm where ``sbatch`` exists), ``folder`` (the
    job files and logs), ``timeout_min``, ``cpus_per_task``, ``mem_gb``, ``partition``,
    ``array_parallelism``, ``max_num_timeout`` (requeues after a timeout; a preemption does not
    count), ``signal_delay_s``, ``additional_parameters`` and ``setup`` (SLURM only), ``poll_s``."""

    def __init__(self, params: dict):
        self.params = dict(params)

    def executor(self):
        try:
            import submitit
        except ImportError:
            raise ConfigError("hydra.launcher.engine=submitit needs submitit: pip install -e '.[sweep]'") from None
        p = self.params
        cluster = p.get("cluster") or None
        if cluster not in (None, "slurm", "local"):
            raise ConfigError(f"hydra.launcher.submitit.cluster must be slurm, local or null, got {cluster!r}")
        ex = submitit.AutoExecutor(folder=p["folder"], cluster=cluster,
                                   slurm_max_num_timeout=p.get("max_num_timeout", 3))
        params = {"timeout_min": p.get("timeout_min", 1440), "cpus_per_task": p.get("cpus_per_task", 1),
                  "name": p.get("name", "introspective_dqn")}
        if p.get("mem_gb") is not None:
            params["mem_gb"] = p["mem_gb"]
        if ex.cluster == "slurm":
            params.update(slurm_array_parallelism=p.get("array_parallelism", 256),
                          slurm_signal_delay_s=p.get("signal_delay_s", 120),
                          slurm_additional_parameters=dict(p.get("additional_parameters") or {}),
                          slurm_setup=list(p.get("setup") or []))
            if p.get("partition"):
                params["slurm_partition"] = p["partition"]
        ex.update_parameters(**params)
        return ex

    def run(self, groups: list[Group], done: Done) -> None:
        ex = self.executor()
        with ex.batch():
            submitted = [(ex.submit(GroupTask(), g.jobs, g.group_dir, os.getcwd()), g) for g in groups]
        poll = float(self.params.get("poll_s", 1.0))
        while submitted:
            still = []
            for job, g in submitted:
                if not job.done():
                    still.append((job, g))
                    continue
                try:
                    done(g, job.result())
                except Exception as e:  # noqa: BLE001 - submitit's FailedJobError carries the group's traceback
                    done(g, UserError(f"submitit job {job.job_id} failed: {str(e).strip().splitlines()[-1]}"
                                      f" (logs: {job.paths.stderr})"))
            submitted = still
            if submitted:
                time.sleep(poll)


def _preempt_signal() -> signal.Signals:
    """submitit's preemption signal (its ``SUBMITIT_PREEMPT_SIGNAL``, default USR2)."""
    name = os.environ.get("SUBMITIT_PREEMPT_SIGNAL", "USR2")
    return getattr(signal, name if name.startswith("SIG") else f"SIG{name}")


try:  # the group as a submitit Checkpointable (importable without submitit: then never used)
    from submitit.helpers import Checkpointable as _Checkpointable
except ImportError:  # pragma: no cover - submitit is in the sweep extra
    _Checkpointable = object


class GroupTask(_Checkpointable):
    """A group as a submitit job: :func:`train_group`; a stop signal (SIGTERM, SIGUSR1, the
    preemption signal) makes it checkpoint at its next step, and then submitit's own preemption
    handler requeues the same call, which resumes from the checkpoint."""

    def __call__(self, jobs, group_dir, cwd=None) -> list[dict]:
        sig = _preempt_signal()
        requeue = signal.getsignal(sig)  # submitit's: dump checkpoint()'s resubmission, requeue, exit
        result = train_group(jobs, group_dir, cwd)
        if _summaries_stopped(result) and callable(requeue):
            requeue(sig, None)
        return result


# -------------------------------------------------------------------------------- factory
def make_engine(engine: str, *, n_workers: int | None, ray: dict | None, submitit: dict | None):
    """The engine named by ``hydra.launcher.engine``, or a one-line :class:`ConfigError`."""
    if engine == "local":
        return LocalEngine(n_workers)
    if engine == "ray":
        ray = ray or {}
        return RayEngine(ray.get("init"), ray.get("remote"))
    if engine == "submitit":
        return SubmititEngine(submitit or {})
    raise ConfigError(f"hydra.launcher.engine must be one of {', '.join(ENGINES)}, got {engine!r}")
