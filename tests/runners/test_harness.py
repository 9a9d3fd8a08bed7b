"""The run harness: the stop hook, the final scalars of short runs, quiet progress bars, carried time."""

import hashlib
import subprocess
import sys
from pathlib import Path

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from introspective_dqn.runners import run_training
from introspective_dqn.runners.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[2]
QUIET = ["logging.progress=false"]


def scalars(run_dir):
    acc = EventAccumulator(str(Path(run_dir) / "tb"))
    acc.Reload()
    return acc


@pytest.mark.parametrize("args", [
    ["shaping=introspective"],
    ["agent=q_lambda", "qfunction=mlp", "shaping=introspective"],
])
def test_stop_after_stops_at_that_check_and_leaves_a_checkpoint(tmp_path, cfg_factory, args):
    cfg = cfg_factory(*args, "population=2", "train.episodes=500", *QUIET, "logging.tensorboard=false")
    res = run_training(cfg, str(tmp_path), stop_after=37)
    ckpt = load_checkpoint(tmp_path)
    assert res["stopped_early"] and not ckpt["finished"]
    assert ckpt["parts"]["agent"]["t" if "qfunction=mlp" in args else "_extra_state"] in (37, {"t": 37})


@pytest.mark.parametrize("args", [
    ["shaping=introspective"],
    ["agent=q_lambda", "qfunction=mlp", "shaping=introspective", "similarity=embedding"],
    ["agent=dqn", "qfunction=mlp", "shaping=introspective", "train.frames=300", "agent.learning_starts=100"],
])
def test_short_runs_log_queue_statistics_and_final_sps(tmp_path, cfg_factory, args):
    """logging.log_every is 1000 steps; a run shorter than that still ends with the queue's statistics
    and charts/SPS (the summary's agent-steps/s) in TensorBoard."""
    cfg = cfg_factory(*args, "train.episodes=3", "population=1", *QUIET)
    res = run_training(cfg, str(tmp_path))
    acc = scalars(tmp_path)
    tags = set(acc.Tags()["scalars"])
    assert {"queue/size", "queue/q_max", "queue/frac_demo", "charts/SPS"} <= tags
    assert acc.Scalars("charts/SPS")[-1].value == pytest.approx(res["sps"], rel=1e-5)
    assert acc.Scalars("queue/size")[-1].value > 0
    if "similarity=embedding" in args:
        assert "embedding/refreshes" in tags


def test_progress_bar_is_quiet_in_a_non_tty_log_unless_asked(tmp_path):
    def run(*extra):
        out = tmp_path / f"run{len(extra)}"
        res = subprocess.run([sys.executable, "-m", "introspective_dqn.train", "population=2", "train.episodes=30",
                              "logging.tensorboard=false", *extra, f"hydra.run.dir={out}"], cwd=ROOT,
                             capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr[-2000:]
        return res.stderr

    assert "Q(λ) P=2" not in run()  # stderr is a pipe here: no bar
    shown = run("logging.progress_non_tty=true")
    assert "Q(λ) P=2" in shown and shown.count("\r") < 30  # asked for: a few refreshes, not one per episode


def test_resumed_run_counts_the_time_before_the_resume(tmp_path, cfg_factory):
    cfg = cfg_factory("population=2", "train.episodes=60", *QUIET, "logging.tensorboard=false")
    run_training(cfg, str(tmp_path), stop_after=400)
    before = load_checkpoint(tmp_path)["harness"]["elapsed"]
    res = run_training(cfg, str(tmp_path))
    after = load_checkpoint(tmp_path)["harness"]["elapsed"]
    assert after > before > 0
    assert res["sps"] == pytest.approx(res["agent_steps"] / after, rel=0.05)


def test_an_exception_in_the_loop_closes_the_outputs_and_keeps_the_rows(tmp_path, cfg_factory):
    import numpy as np

    from introspective_dqn.runners.harness import RunContext

    ctx = RunContext(cfg_factory("population=2", *QUIET, "logging.tensorboard=false"), str(tmp_path))
    with pytest.raises(RuntimeError, match="boom"), ctx.running(*ctx.progress(0), "test"):
        ctx.episodes.end(np.array([0, 1]), np.array([5, 7]), np.array([5.0, 7.0]), np.array([5.0, 7.0]), 7, step=7)
        raise RuntimeError("boom")
    assert ctx.logs.monitor.closed
    lines = (tmp_path / "metrics.csv").read_text().splitlines()
    assert len(lines) == 3 and lines[1].startswith("0,0,0,7,5,5,5,")


def test_a_checkpoint_of_another_layout_is_refused_in_one_line(tmp_path, cfg_factory):
    from introspective_dqn.config import UserError
    from introspective_dqn.runners.checkpoint import save_checkpoint

    save_checkpoint(str(tmp_path), {"version": 1, "finished": False, "config": {}})
    with pytest.raises(UserError, match="layout 1") as e:
        run_training(cfg_factory("population=2", *QUIET), str(tmp_path))
    assert "\n" not in str(e.value)


def test_a_checkpoint_from_before_a_new_config_key_resumes_unless_the_key_is_set(tmp_path, cfg_factory):
    """A run checkpointed by a version without ``shaping.gamma`` / ``shaping.normalize`` resumes
    under this one at their defaults (the paper-scale studies outlive commits), and is refused
    in one line when the new key is set to something else."""
    from introspective_dqn.config import UserError
    from introspective_dqn.runners.checkpoint import save_checkpoint

    args = ["shaping=introspective", "population=2", "train.episodes=60", *QUIET, "logging.tensorboard=false"]
    run_training(cfg_factory(*args), str(tmp_path), stop_after=20)
    ckpt = load_checkpoint(tmp_path)
    for job in ckpt.get("jobs") or [{"config": ckpt["config"]}]:
        for key in ("gamma", "normalize"):
            del job["config"]["shaping"][key]
    if "config" in ckpt:
        for key in ("gamma", "normalize"):
            ckpt["config"]["shaping"].pop(key, None)
    save_checkpoint(str(tmp_path), ckpt)
    with pytest.raises(UserError, match="shaping differs") as e:
        run_training(cfg_factory(*args, "shaping.normalize=q_range"), str(tmp_path))
    assert "\n" not in str(e.value)
    res = run_training(cfg_factory(*args), str(tmp_path))
    assert not res["stopped_early"] and load_checkpoint(tmp_path)["finished"]


def test_a_moved_clone_names_the_same_demos_file_by_another_path(tmp_path):
    """A checkpoint saved in one clone resumes in a clone elsewhere: ``demos`` is an absolute path,
    compared by file name and content, not by its directory."""
    from introspective_dqn.runners.registry import same_setting

    a, b = tmp_path / "a" / "demos.npz", tmp_path / "b" / "demos.npz"
    for p in (a, b):
        p.parent.mkdir()
        p.write_bytes(b"same demos")
    assert same_setting("demos", str(a), str(b))
    assert same_setting("demos", str(tmp_path / "gone" / "demos.npz"), str(b))  # saved clone not here
    b.write_bytes(b"other demos")
    assert not same_setting("demos", str(a), str(b))  # same name, other content
    assert not same_setting("demos", str(a), str(tmp_path / "b" / "other.npz"))
    assert not same_setting("demos", str(a), None) and not same_setting("seed", 1, 2)
    assert same_setting("seed", 3, 3)


def test_a_checkpoint_whose_demos_file_is_gone_resumes_only_with_the_same_bytes(tmp_path, cfg_factory):
    """The checkpoint keeps the SHA-256 of the demos it loaded: a clone whose saved demos path no
    longer exists resumes with a file of that name only if its bytes are the ones the run used."""
    import shutil

    from introspective_dqn.config import UserError

    a, b = tmp_path / "a" / "cartpole_10.npz", tmp_path / "b" / "cartpole_10.npz"
    for p in (a, b):
        p.parent.mkdir()
        shutil.copy(ROOT / "data" / "demos" / "cartpole_10.npz", p)
    run = tmp_path / "run"
    args = ("shaping=introspective", "population=2", "train.episodes=100", *QUIET, "logging.tensorboard=false")
    run_training(cfg_factory(*args, f"demos={a}"), str(run), stop_after=20)
    saved = load_checkpoint(run)["jobs"][0]["demos_sha256"]
    assert saved == hashlib.sha256(a.read_bytes()).hexdigest()
    a.unlink()  # the first clone is gone
    data = bytearray(b.read_bytes())
    data[-1] ^= 0xFF  # same name, other bytes
    b.write_bytes(bytes(data))
    with pytest.raises(UserError, match="demos differs"):
        run_training(cfg_factory(*args, f"demos={b}"), str(run))
    shutil.copy(ROOT / "data" / "demos" / "cartpole_10.npz", b)
    res = run_training(cfg_factory(*args, f"demos={b}"), str(run), stop_after=20)
    assert res["stopped_early"]  # resumed (and stopped again), not refused


def test_the_episode_sums_take_a_collector_batch_as_a_lockstep_loop_takes_its_steps():
    """``EpisodeTally.add_frames`` (the DQN loops) gives each episode the length and the float64
    sums, bit for bit, of adding its steps one by one in order; a batch split anywhere gives the
    same rows."""
    import numpy as np

    from introspective_dqn.runners.episodes import EpisodeTally

    rng = np.random.default_rng(0)
    P, T = 3, 40
    r = rng.normal(size=(P, T)).astype(np.float32) * 1e3
    f = rng.normal(size=(P, T)).astype(np.float32)
    done = rng.random((P, T)) < 0.15

    def rows(splits):
        tally, out, t0 = EpisodeTally(P), [], 0
        for t1 in [*splits, T]:
            tally.add_frames(r[:, t0:t1], f[:, t0:t1], done[:, t0:t1], t0,
                             lambda m, n, ret, sh, step: out.extend(zip(m.tolist(), n.tolist(), ret.tolist(),
                                                                        sh.tolist(), [step] * len(m), strict=True)))
            t0 = t1
        return out

    want = []
    for k in range(P):  # one member at a time, a Python float64 sum step by step
        start, ret, shaped = 0, 0.0, 0.0
        for t in range(T):
            ret += float(r[k, t])
            shaped += float(r[k, t]) + float(f[k, t])
            if done[k, t]:
                want.append((k, t + 1 - start, ret, shaped, t + 1))
                start, ret, shaped = t + 1, 0.0, 0.0
    key = lambda row: (row[4], row[0])  # noqa: E731 - by step, then member
    assert sorted(rows([]), key=key) == sorted(want, key=key) and len(want) > 10
    assert rows([7, 8, 31]) == rows([])
