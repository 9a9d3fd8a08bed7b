"""End to end: the CLI, its outputs, population equivalence, reproducibility, signals, config errors."""

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from introspective_dqn.runners.monitor import METRIC_COLUMNS
from introspective_dqn.runners.q_lambda import train_q_lambda

ROOT = Path(__file__).resolve().parents[1]
QUIET = ["logging.progress=false", "logging.tensorboard=false"]


def run_cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "introspective_dqn.train", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def read_rows(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def strip_wall(rows):
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]


def test_exact_cli_writes_metrics_and_tensorboard(tmp_path):
    out = tmp_path / "run"
    res = run_cli("env=cartpole", "agent=q_lambda", "qfunction=tile", "shaping=none", "seed=0",
                  "population=4", "train.episodes=30", f"hydra.run.dir={out}")
    assert res.returncode == 0, res.stderr
    assert "tensorboard --logdir" in res.stdout
    assert "over the last 100 episodes, mean episode length" in res.stdout
    rows = read_rows(out / "metrics.csv")
    assert len(rows) == 4 * 30
    assert set(METRIC_COLUMNS) <= set(rows[0])
    assert {(int(r["member"]), int(r["episode"])) for r in rows} == {(m, e) for m in range(4) for e in range(30)}
    assert {r["seed"] for r in rows} == {"0", "1", "2", "3"}
    events = list((out / "tb").glob("events.out.tfevents.*"))
    assert events and events[0].stat().st_size > 0


def test_tensorboard_scalars_are_the_runs_numbers_at_its_steps(tmp_path, cfg_factory):
    """CleanRL's keys hold the run's numbers, at the agent step: the episodic return, length and
    shaped return are, at each step where episodes ended, the mean of those episodes' metrics.csv
    rows; ε, the mean |TD error| (finite, > 0) and SPS are logged every ``log_every`` steps, SPS
    once more at the last step with the summary's value."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    every = 50
    cfg = cfg_factory("population=2", "train.episodes=10", "shaping=introspective", "logging.progress=false",
                      f"logging.log_every={every}")
    res = train_q_lambda(cfg, str(tmp_path))
    acc = EventAccumulator(str(tmp_path / "tb"))
    acc.Reload()
    scalars = {tag: ([e.step for e in acc.Scalars(tag)], np.array([e.value for e in acc.Scalars(tag)]))
               for tag in acc.Tags()["scalars"]}
    rows = read_rows(tmp_path / "metrics.csv")
    ends = sorted({int(r["env_steps"]) for r in rows})  # the lockstep agent step each episode ended at
    for tag, col in (("charts/episodic_return", "return"), ("charts/episodic_length", "length"),
                     ("charts/episodic_shaped_return", "shaped_return")):
        want = [np.mean([float(r[col]) for r in rows if int(r["env_steps"]) == t]) for t in ends]
        assert scalars[tag][0] == ends, tag
        np.testing.assert_allclose(scalars[tag][1], want, rtol=1e-6, err_msg=tag)
    assert any(r["shaped_return"] != r["return"] for r in rows)  # so the shaped tag is not the return's copy
    last = res["agent_steps"] // cfg.population
    logged = list(range(every, last + 1, every))
    assert len(logged) >= 3 and logged[-1] < last
    steps, eps = scalars["charts/epsilon"]
    assert steps == logged and np.allclose(eps, cfg.agent.epsilon)
    steps, td = scalars["losses/td_error"]
    assert steps == logged and np.isfinite(td).all() and (td > 0).all()
    steps, sps = scalars["charts/SPS"]
    assert steps == [*logged, last] and (sps > 0).all() and sps[-1] == pytest.approx(res["sps"], rel=1e-6)


def test_population_member_equals_single_run(tmp_path, cfg_factory):
    """Member k of (seed=s, population=P) is bitwise member 0 of (seed=s+k, population=1)."""
    for shaping in ("none",):
        big = tmp_path / f"big_{shaping}"
        train_q_lambda(cfg_factory("seed=5", "population=4", "train.episodes=25", *QUIET), str(big))
        rows = strip_wall(read_rows(big / "metrics.csv"))
        for k in (0, 3):
            one = tmp_path / f"one_{shaping}_{k}"
            train_q_lambda(cfg_factory(f"seed={5 + k}", "population=1", "train.episodes=25", *QUIET), str(one))
            single = strip_wall(read_rows(one / "metrics.csv"))
            mine = [dict(r, member="0") for r in rows if r["member"] == str(k)]
            assert mine == single


def test_same_command_twice_gives_identical_metrics(tmp_path, cfg_factory):
    cfg = cfg_factory("seed=1", "population=3", "train.episodes=20", *QUIET)
    train_q_lambda(cfg, str(tmp_path / "a"))
    train_q_lambda(cfg, str(tmp_path / "b"))
    a, b = read_rows(tmp_path / "a" / "metrics.csv"), read_rows(tmp_path / "b" / "metrics.csv")
    assert strip_wall(a) == strip_wall(b)
    assert len(a) == 60


@pytest.mark.parametrize(
    "override,needle",
    [
        ("agent.lam=1.5", "agent.lam"),
        ("agent.alpha=-0.1", "agent.alpha"),
        ("population=0", "population"),
        ("agent.lamda=0.3", "lamda"),
        ("agent=nonexistent", "agent"),
        ("shaping.capacity=0", "shaping.capacity"),
        ("agent.backend=gpu", "agent.backend"),
        ("agent.backend=numba device=cuda", "agent.backend=torch"),
    ],
)
def test_bad_config_is_one_line_and_nonzero(tmp_path, override, needle):
    res = run_cli(*override.split(), f"hydra.run.dir={tmp_path}", *QUIET, timeout=60)
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert needle in lines[0] and "Traceback" not in res.stderr


def test_sigterm_flushes_and_exits_cleanly(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "introspective_dqn.train", "population=2",
                             "train.episodes=100000", f"hydra.run.dir={out}", *QUIET],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    metrics = out / "metrics.csv"
    while time.time() < deadline and (not metrics.exists() or len(read_rows(metrics)) < 20):
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    assert "stopped early" in stdout
    rows = read_rows(metrics)
    assert len(rows) >= 20 and all(r["wall_time"] for r in rows)  # no half-written row
    assert os.path.getsize(metrics) > 0


DEMOS = str(ROOT / "data" / "demos" / "cartpole_10.npz")


@pytest.mark.parametrize("extra", [["shaping=introspective"], ["shaping=introspective", f"demos={DEMOS}"],
                                   ["shaping=rlfd", f"demos={DEMOS}"]])
def test_population_equivalence_with_shaping(tmp_path, cfg_factory, extra):
    big = tmp_path / "big"
    train_q_lambda(cfg_factory("seed=2", "population=3", "train.episodes=15", *extra, *QUIET), str(big))
    rows = strip_wall(read_rows(big / "metrics.csv"))
    one = tmp_path / "one"
    train_q_lambda(cfg_factory("seed=4", "population=1", "train.episodes=15", *extra, *QUIET), str(one))
    mine = [dict(r, member="0") for r in rows if r["member"] == "2"]
    assert mine == strip_wall(read_rows(one / "metrics.csv"))
    # shaping is really on: the shaped return differs from the env return somewhere
    assert any(r["return"] != r["shaped_return"] for r in rows)


def test_introspective_reproducible_and_queue_fills(tmp_path, cfg_factory):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = cfg_factory("seed=0", "population=2", "train.episodes=20", "shaping=introspective",
                      "shaping.capacity=50", "logging.progress=false", "logging.log_every=100")
    train_q_lambda(cfg, str(tmp_path / "a"))
    cfg_b = cfg_factory("seed=0", "population=2", "train.episodes=20", "shaping=introspective",
                        "shaping.capacity=50", *QUIET)
    train_q_lambda(cfg_b, str(tmp_path / "b"))
    assert strip_wall(read_rows(tmp_path / "a" / "metrics.csv")) == strip_wall(read_rows(tmp_path / "b" / "metrics.csv"))
    acc = EventAccumulator(str(tmp_path / "a" / "tb"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"queue/size", "queue/q_min", "queue/q_mean", "queue/q_max", "queue/frac_demo",
            "shaping/mean_abs_F", "charts/episodic_shaped_return"} <= tags
    assert "queue/q" in acc.Tags()["histograms"]
    assert acc.Scalars("queue/size")[-1].value == 50  # full after 20 episodes of >= 8 steps


def test_rho_schedule_decays(cfg_factory, tmp_path, monkeypatch):
    import introspective_dqn.factories as tr

    seen = []
    orig = tr.RhoSchedule.at

    def spy(self, ep, rows=None):
        out = orig(self, ep, rows)
        seen.append(out.clone())
        return out

    monkeypatch.setattr(tr.RhoSchedule, "at", spy)
    cfg = cfg_factory("population=2", "train.episodes=10", "shaping=introspective", "shaping.rho=0.4",
                      "shaping.rho_schedule=linear", "shaping.rho_end=0.0", "shaping.rho_decay_episodes=8", *QUIET)
    train_q_lambda(cfg, str(tmp_path))
    assert seen[0].tolist() == pytest.approx([0.4, 0.4])
    # the last ρ set is the members' still training (a shrunk batch: runners/compaction.py)
    assert seen[-1].numel() in (1, 2) and seen[-1].tolist() == pytest.approx([0.0] * seen[-1].numel())
    cfg.shaping.rho_schedule = "exponential"
    schedule = tr.RhoSchedule.of(cfg)  # [P]: one ρ per member, each after its own episode count
    assert orig(schedule, [0, 8]).tolist() == pytest.approx([0.4, 0.4 * 2.718281828 ** -1], rel=1e-5)
    assert orig(schedule, [8], rows=[1]).tolist() == pytest.approx([0.4 * 2.718281828 ** -1], rel=1e-5)


@pytest.mark.parametrize(
    "args,needle",
    [
        (["shaping=rlfd"], "needs demos"),
        (["shaping=introspective", "demos=/nonexistent/demos.npz"], "/nonexistent/demos.npz"),
        (["shaping=introspective", f"demos={ROOT / 'data' / 'demos' / 'mario_1-1_20.npz'}"], "env_id"),
        (["shaping=introspective", "similarity.sigma=[0.1,0.2]"], "similarity.sigma"),
        (["shaping.rho=-1"], "shaping.rho"),
    ],
)
def test_bad_shaping_input_is_one_line(tmp_path, args, needle):
    res = run_cli(*args, f"hydra.run.dir={tmp_path}", *QUIET, timeout=60)
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], res.stderr


def test_non_finite_guard_names_member_step_and_checkpoint(tmp_path):
    res = run_cli("agent.alpha=1e38", "population=3", "train.episodes=50", f"hydra.run.dir={tmp_path}", *QUIET)
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert "non-finite" in lines[0] and "member 0" in lines[0] and "env step" in lines[0]
    assert "last good checkpoint" in lines[0]
    for r in read_rows(tmp_path / "metrics.csv"):  # no NaN written silently
        assert r["return"] not in ("nan", "inf") and r["shaped_return"] not in ("nan", "inf")


def test_unwritable_output_dir_is_one_line(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    res = run_cli(f"hydra.run.dir={blocker / 'run'}", *QUIET, timeout=60)
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Not a directory" in lines[0], res.stderr


def _bad_demo(tmp_path, name, **change):
    import numpy as np

    with np.load(DEMOS) as d:
        arrays = {k: d[k] for k in d.files}
    for key, fn in change.items():
        arrays[key] = fn(arrays[key])
    path = tmp_path / name
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(
    "name,change,needle",
    [
        ("nan_obs.npz", {"obs": lambda o: np.where(np.arange(o.size).reshape(o.shape) == 7, np.nan, o)}, "'obs'"),
        ("bad_action.npz", {"action": lambda a: np.where(np.arange(a.size) == 3, 5, a)}, "'action'"),
    ],
)
def test_bad_demo_content_is_one_line(tmp_path, name, change, needle):
    path = _bad_demo(tmp_path, name, **change)
    res = run_cli("shaping=introspective", f"demos={path}", f"hydra.run.dir={tmp_path / 'run'}", *QUIET, timeout=60)
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0] and name in lines[0], res.stderr
