"""Checkpoint and exact resume on the tile-coded Q(λ) path (atomic writes, signals, refusals)."""

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from introspective_dqn.checkpoint import load_checkpoint, save_checkpoint

ROOT = Path(__file__).resolve().parents[1]
BASE = ["population=3", "seed=7", "train.episodes=45", "shaping=introspective", "shaping.capacity=200",
        "logging.progress=false", "logging.log_every=500"]


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "introspective_dqn.train", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def rows(path):
    with open(path) as fh:
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(fh)]


def interrupt(run_dir, sig, n_rows, extra=(), need_checkpoint=False):
    proc = subprocess.Popen([sys.executable, "-m", "introspective_dqn.train", *BASE, *extra,
                             f"hydra.run.dir={run_dir}"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    metrics = Path(run_dir) / "metrics.csv"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        ready = not need_checkpoint or (Path(run_dir) / "checkpoint.pt").exists()
        if ready and metrics.exists() and len(rows(metrics)) >= n_rows:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run finished before it could be interrupted"
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    return proc.returncode, out, err


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    ref = tmp_path_factory.mktemp("ref")
    res = cli(*BASE, f"hydra.run.dir={ref}")
    assert res.returncode == 0, res.stderr
    return rows(ref / "metrics.csv")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGUSR1])
def test_signal_then_resume_equals_uninterrupted(tmp_path, reference, sig):
    rc, out, err = interrupt(tmp_path, sig, n_rows=30)
    assert rc == 0, err
    assert "checkpoint written" in out
    res = cli(*BASE, f"hydra.run.dir={tmp_path}")
    assert res.returncode == 0, res.stderr
    assert "resuming" in res.stdout and "from its checkpoint at frame" in res.stdout
    got = rows(tmp_path / "metrics.csv")
    assert len({(r["member"], r["episode"]) for r in got}) == len(got)  # no duplicated pair
    assert got == reference


def test_hard_kill_after_periodic_checkpoint_resumes_exactly(tmp_path, reference):
    # killed after a periodic checkpoint, with rows written after it (they must be cut back)
    rc, _, _ = interrupt(tmp_path, signal.SIGKILL, n_rows=50, extra=["train.checkpoint_every=150"],
                         need_checkpoint=True)
    assert rc == -signal.SIGKILL
    assert load_checkpoint(str(tmp_path)) is not None
    res = cli(*BASE, "train.checkpoint_every=150", f"hydra.run.dir={tmp_path}")
    assert res.returncode == 0, res.stderr
    assert rows(tmp_path / "metrics.csv") == reference


def test_finished_run_refuses_overwrite_unless_asked(tmp_path):
    args = ["population=2", "train.episodes=5", "logging.progress=false", "logging.tensorboard=false",
            f"hydra.run.dir={tmp_path}"]
    assert cli(*args).returncode == 0
    again = cli(*args)
    assert again.returncode == 0 and "finished run; nothing to do" in again.stdout
    refused = cli(*args, "resume=false")
    assert refused.returncode == 2
    assert "already holds a run" in refused.stderr and len(refused.stderr.strip().splitlines()) == 1
    assert len(rows(tmp_path / "metrics.csv")) == 10  # nothing written was lost
    fresh = cli(*args, "resume=false", "overwrite=true")
    assert fresh.returncode == 0 and len(rows(tmp_path / "metrics.csv")) == 10
    other = cli("population=3", "train.episodes=5", "logging.progress=false", f"hydra.run.dir={tmp_path}")
    assert other.returncode == 2 and "different run" in other.stderr


def test_atomic_write_keeps_previous_checkpoint(tmp_path, monkeypatch):
    save_checkpoint(str(tmp_path), {"a": 1})
    import torch

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(RuntimeError):
        save_checkpoint(str(tmp_path), {"a": 2})
    monkeypatch.undo()
    assert load_checkpoint(str(tmp_path)) == {"a": 1}
    assert [p for p in os.listdir(tmp_path) if p.endswith(".tmp")] == []
