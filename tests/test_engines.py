"""``hydra.launcher.engine=local|ray|submitit``: the same rows everywhere, and the faults.

One small study (two introspective populations of two jobs, checkpointed every 300 steps) runs under each
engine and under ``hydra/launcher=basic``; every job's ``metrics.csv`` but its ``wall_time`` is
byte-identical.  The faults run on a real Ray cluster started here (a head with no CPUs and two
one-CPU worker nodes, separate processes on loopback): a worker node killed mid-study, a
SIGKILLed driver; SIGKILL of the local engine's launcher; and a SIGTERM'd submitit job
(submitit's local executor).  Each interrupted study is then compared with an uninterrupted one.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.xdist_group("engines")  # one worker: the cluster and the studies share 2 cores
EPISODES = 100
# two populations of like cost (the tile bins split them), so both are mid-run when a fault strikes
STUDY = ["seed=0,2", "shaping=introspective", "qfunction.bins=9,10", f"train.episodes={EPISODES}", "population=2",
         "agent.backend=torch", "train.checkpoint_every=300", "logging.progress=false", "logging.tensorboard=false"]
JOBS = ("0", "1", "2", "3")


def command(sweep: Path, *args: str, launcher: str = "population") -> list[str]:
    return [sys.executable, "-m", "introspective_dqn.train", "-m", f"hydra/launcher={launcher}", *STUDY, *args,
            f"hydra.sweep.dir={sweep}"]


def run(sweep: Path, *args: str, launcher: str = "population") -> subprocess.CompletedProcess:
    res = subprocess.run(command(sweep, *args, launcher=launcher), cwd=ROOT, capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    return res


def rows(job_dir: Path) -> bytes:
    """``metrics.csv`` without its ``wall_time`` column, as bytes."""
    lines = (job_dir / "metrics.csv").read_bytes().splitlines(keepends=True)
    col = lines[0].split(b",").index(b"wall_time")
    return b"".join(b",".join(c for k, c in enumerate(line.split(b",")) if k != col) for line in lines)


def same_rows(sweep: Path, reference: Path) -> None:
    for j in JOBS:
        assert rows(sweep / j) == rows(reference / j), f"job {j}"
        assert len(rows(sweep / j).splitlines()) == 1 + 2 * EPISODES  # no row lost or duplicated


def lock_holders(sweep: Path, n: int, timeout: float = 180) -> dict[str, int]:
    """Once ``n`` groups have written a checkpoint: {group: pid of the process training it}."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        groups = sorted(p.parent for p in sweep.glob(".population/*/checkpoint.pt"))
        if len(groups) >= n:
            return {g.name: int((g / ".train.lock").read_text().split()[1]) for g in groups}
        time.sleep(0.2)
    raise AssertionError(f"no {n} checkpoints in {sweep} within {timeout} s")


def wait_gone(pids, timeout: float = 60) -> list[int]:
    """The pids still alive after ``timeout`` seconds (zombies count as gone)."""
    deadline = time.time() + timeout
    while True:
        alive = [p for p in pids if psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]
        if not alive or time.time() > deadline:
            return alive
        time.sleep(0.5)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The study, uninterrupted, on the basic launcher (one process per job)."""
    sweep = tmp_path_factory.mktemp("basic")
    run(sweep, launcher="basic")
    return sweep


@pytest.fixture(scope="module")
def ray_cluster():
    """A head (no CPUs: every group runs on a worker node) and two one-CPU worker nodes."""
    from ray.cluster_utils import Cluster

    # the drivers too on loopback (Ray otherwise swaps 127.0.0.1 for the machine's address)
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    cluster = Cluster(initialize_head=True, connect=False,
                      head_node_args={"num_cpus": 0, "include_dashboard": False, "node_ip_address": "127.0.0.1"})
    for _ in range(2):
        cluster.add_node(num_cpus=1, node_ip_address="127.0.0.1")
    cluster.wait_for_nodes()
    yield cluster
    cluster.shutdown()
    del os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"]


def ray_args(cluster) -> list[str]:
    assert cluster.address.startswith("127.0.0.1:")
    return ["hydra.launcher.engine=ray", f"hydra.launcher.ray.init.address={cluster.address}"]


def test_every_engine_writes_the_basic_launchers_rows(reference, tmp_path):
    run(tmp_path / "local", "hydra.launcher.n_workers=2")
    run(tmp_path / "ray", "hydra.launcher.engine=ray")  # a Ray started (and stopped) by the launcher
    run(tmp_path / "submitit", "hydra.launcher.engine=submitit", "hydra.launcher.submitit.cluster=local")
    for engine in ("local", "ray", "submitit"):
        same_rows(tmp_path / engine, reference)
    assert sorted(p.name for p in (tmp_path / "ray" / ".population").iterdir()) == ["jobs_0-2_2", "jobs_1-3_2"]


def test_max_members_cuts_the_populations_and_keeps_the_rows(reference, tmp_path):
    from hydra_plugins.introspective_population_launcher.population_launcher import split_by_size

    assert split_by_size([0, 1, 2, 3], {0: 2, 1: 2, 2: 3, 3: 1}, 4) == [[0, 1], [2, 3]]
    assert split_by_size([0, 1], {0: 5, 1: 1}, 4) == [[0], [1]]  # a job larger than the cap: alone
    assert split_by_size([0, 1, 2], {}, None) == [[0, 1, 2]]
    res = run(tmp_path, "hydra.launcher.n_workers=2", "hydra.launcher.max_members=2")  # each job alone
    assert "Launching 4 jobs as 4 populations" in res.stdout + res.stderr
    assert not (tmp_path / ".population").exists()
    same_rows(tmp_path, reference)


def test_a_group_lost_with_its_ray_node_is_retried_and_resumes_exactly(ray_cluster, reference, tmp_path):
    proc = subprocess.Popen(command(tmp_path, *ray_args(ray_cluster)), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        group, pid = max(lock_holders(tmp_path, 2).items())
        node, = (n for n in ray_cluster.worker_nodes
                 if n.all_processes["raylet"][0].process.pid in {p.pid for p in psutil.Process(pid).parents()})
        rows_before = len((tmp_path / ("1" if group == "jobs_1-3_2" else "0") / "metrics.csv").read_text().splitlines())
        ray_cluster.remove_node(node, allow_graceful=False)  # SIGKILL: raylet, its workers, the group
        assert wait_gone([pid]) == []
        ray_cluster.add_node(num_cpus=1, node_ip_address="127.0.0.1")  # the cluster back to two workers
        out, err = proc.communicate(timeout=600)
    finally:
        proc.kill()
    assert proc.returncode == 0, err[-3000:]
    assert 1 < rows_before < 1 + 2 * EPISODES  # the node died mid-run
    assert "resuming" in out + err  # the retry resumed from the checkpoint
    same_rows(tmp_path, reference)


def test_a_sigkilled_ray_driver_leaves_no_worker_and_a_rerun_resumes(ray_cluster, reference, tmp_path):
    proc = subprocess.Popen(command(tmp_path, *ray_args(ray_cluster)), cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    pids = list(lock_holders(tmp_path, 2).values())
    proc.kill()
    proc.wait()
    assert wait_gone(pids) == []  # Ray ends a dead driver's tasks
    res = run(tmp_path, *ray_args(ray_cluster))
    assert res.stdout.count("resuming") + res.stderr.count("resuming") >= 1
    same_rows(tmp_path, reference)


def test_a_sigtermed_ray_driver_stops_its_groups_at_a_checkpoint_and_a_rerun_resumes(ray_cluster, reference,
                                                                                     tmp_path):
    proc = subprocess.Popen(command(tmp_path, *ray_args(ray_cluster)), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        lock_holders(tmp_path, 2)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert out.count("stopped early by a signal") == 4, err[-3000:]  # both groups' jobs, cancelled mid-run
    res = run(tmp_path, *ray_args(ray_cluster))
    assert res.stdout.count("resuming") + res.stderr.count("resuming") == 2
    same_rows(tmp_path, reference)


def test_a_sigkilled_local_launcher_leaves_no_worker_and_a_rerun_resumes(reference, tmp_path):
    proc = subprocess.Popen(command(tmp_path, "hydra.launcher.n_workers=2"), cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    pids = list(lock_holders(tmp_path, 2).values())
    children = [p.pid for p in psutil.Process(proc.pid).children(recursive=True)]
    assert set(pids) <= set(children)
    proc.kill()
    proc.wait()
    assert wait_gone(children, timeout=30) == []  # each worker checkpoints, stops and exits
    res = run(tmp_path, "hydra.launcher.n_workers=2")
    assert res.stdout.count("resuming") == 2  # both had checkpointed on their way out
    same_rows(tmp_path, reference)


def test_a_sigtermed_submitit_group_requeues_and_resumes(reference, tmp_path):
    args = ["hydra.launcher.engine=submitit", "hydra.launcher.submitit.cluster=local"]
    proc = subprocess.Popen(command(tmp_path, *args), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        group, pid = max(lock_holders(tmp_path, 2).items())
        os.kill(pid, signal.SIGTERM)
        out, err = proc.communicate(timeout=600)
    finally:
        proc.kill()
    assert proc.returncode == 0, err[-3000:]
    logs = "".join(p.read_text() for p in (tmp_path / ".submitit").rglob("*_log.*"))
    assert "Requeued job" in logs and "resuming" in logs  # the same job, restarted from the checkpoint
    same_rows(tmp_path, reference)


def test_an_unknown_engine_is_one_line(tmp_path):
    res = subprocess.run(command(tmp_path, "hydra.launcher.engine=spark"), cwd=ROOT, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode != 0
    assert "hydra.launcher.engine must be one of local, ray, submitit, got 'spark'" in res.stderr
    assert "Traceback" not in res.stderr


def test_a_group_being_trained_elsewhere_is_refused_in_one_line(tmp_path, cfg_factory):
    import fcntl

    from introspective_dqn.config import UserError
    from introspective_dqn.engines import LOCK_NAME, train_group

    cfg = cfg_factory("train.episodes=3", "population=1", "agent.backend=torch", "logging.progress=false",
                      "logging.tensorboard=false")
    with open(tmp_path / LOCK_NAME, "w") as fh:  # another process (another open file) holds the lock
        fh.write("otherhost 4242\n")
        fh.flush()
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(UserError, match="being trained by another process .host and pid: otherhost 4242"):
            train_group([(cfg, str(tmp_path))], None, lock_wait_s=0.3)
    assert not (tmp_path / "metrics.csv").exists()


def test_a_retry_before_the_first_checkpoint_does_not_duplicate_rows(tmp_path, cfg_factory):
    from introspective_dqn.engines import train_group

    cfg = cfg_factory("train.episodes=5", "population=2", "agent.backend=torch", "logging.progress=false",
                      "logging.tensorboard=false")
    fresh, retried = tmp_path / "fresh", tmp_path / "retried"
    train_group([(cfg, str(fresh))], None)
    retried.mkdir()
    (retried / "metrics.csv").write_bytes((fresh / "metrics.csv").read_bytes()[:120])  # a lost attempt's rows
    train_group([(cfg, str(retried))], None)
    assert rows(retried) == rows(fresh)


def test_submitit_and_engine_settings_are_checked_in_one_line():
    from introspective_dqn.config import ConfigError
    from introspective_dqn.engines import SubmititEngine, make_engine

    with pytest.raises(ConfigError, match="submitit.cluster must be slurm, local or null, got 'pbs'"):
        SubmititEngine({"cluster": "pbs", "folder": "/tmp/x"}).executor()
    with pytest.raises(ConfigError, match="engine must be one of local, ray, submitit, got 'dask'"):
        make_engine("dask", n_workers=None, ray=None, submitit=None)
