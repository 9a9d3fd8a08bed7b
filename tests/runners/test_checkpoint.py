"""Checkpoint and exact resume on the tile-coded Q(λ) path (atomic writes, signals, refusals), and
ρ remade from the saved episode counts on every runner's resume."""

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from introspective_dqn.runners.checkpoint import load_checkpoint, save_checkpoint

ROOT = Path(__file__).resolve().parents[2]
# the torch loop: the compiled one (tests/runners/test_numba_runner.py has its own signal test)
# finishes these 90 episodes before a signal sent at the 30th row can reach the running loop
BASE = ["population=3", "seed=7", "train.episodes=30", "shaping=introspective", "shaping.capacity=200",
        "logging.progress=false", "logging.log_every=500", "agent.backend=torch"]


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


# one worker runs the tests that share the module's reference run (pytest-xdist --dist loadgroup),
# so the reference is computed once
@pytest.mark.xdist_group("tile_reference")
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


@pytest.mark.xdist_group("tile_reference")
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


# ------------------------------------------------------------------ safe loading (weights_only=True)
def identical(a, b, where="state"):
    """``b`` equals ``a`` and has the same types all the way down (numpy dtypes and shapes, tuples
    as tuples, OrderedDict and its ``_metadata``, dict key order, NaN equal to NaN)."""
    import numpy as np
    import torch

    assert type(a) is type(b), (where, type(a), type(b))
    if isinstance(a, dict):
        assert list(a) == list(b), (where, list(a), list(b))
        for k in a:
            identical(a[k], b[k], f"{where}[{k!r}]")
        if type(a) is not dict:  # an OrderedDict's attributes (a module state_dict's _metadata)
            identical(vars(a), vars(b), f"{where}.__dict__")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            identical(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert a.shape == b.shape and a.dtype == b.dtype, where
        assert torch.equal(a.nan_to_num(), b.nan_to_num()) if a.is_floating_point() else torch.equal(a, b), where
    elif isinstance(a, np.ndarray | np.generic):
        assert a.dtype == b.dtype and a.dtype.str == b.dtype.str and np.shape(a) == np.shape(b), where
        np.testing.assert_array_equal(a, b, err_msg=where)
    elif isinstance(a, float) and a != a:
        assert b != b, where
    else:
        assert a == b, where


def every_kind_of_leaf(make_cfg):
    """A state holding every kind of leaf the learners put in a checkpoint, built by the real objects."""
    import random
    from collections import OrderedDict
    from dataclasses import asdict

    import gymnasium as gym
    import numpy as np
    import torch
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.data.replay_buffers.samplers import SliceSampler

    from introspective_dqn.core.queue import ExperienceQueue
    from introspective_dqn.envs.cartpole import PopulationCartPole

    net = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2))
    optim = torch.optim.Adam(net.parameters(), lr=1e-3)
    net(torch.randn(5, 4)).sum().backward()
    optim.step()
    rb = ReplayBuffer(storage=LazyTensorStorage(64), batch_size=8,
                      sampler=SliceSampler(slice_len=4, traj_key=("collector", "traj_ids"), strict_length=False))
    rb.extend(TensorDict({"observation": torch.randn(40, 4), "action": torch.randint(2, (40,)),
                          "next": {"done": torch.zeros(40, 1, dtype=torch.bool)},
                          "collector": {"traj_ids": torch.arange(40) // 10}}, batch_size=[40]))
    rb.sample()
    env = gym.make("CartPole-v1")
    env.reset(seed=3)
    pop = PopulationCartPole(num_envs=3)
    pop.reset(seed=[1, 2, 3])
    pop.step(np.array([0, 1, 0]))
    shared = np.arange(5, dtype=np.int64)
    return {
        "version": 1, "finished": False, "summary": None, "config": asdict(make_cfg("shaping=introspective")),
        "module": net.state_dict(), "optim": optim.state_dict(), "replay_buffer": rb.state_dict(),
        "queue": ExperienceQueue(10, 4, population=2).state_dict(), "env": pop.get_state(),
        "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "random": random.getstate(),
                "env": [env.unwrapped.np_random.bit_generator.state,
                        np.random.Generator(np.random.MT19937(5)).bit_generator.state]},
        "loop": {"ep_count": np.array([3, 4, 5], dtype=np.int64), "ep_start": np.zeros(3, dtype=np.int64),
                 "lengths": [[10, 12], [], [7]], "returns": [[1.5, float("nan")], [float("inf")], [-0.0]],
                 "obs": torch.randn(3, 4), "phi": None, "abs_td": torch.zeros(3, dtype=torch.float64)},
        "numpy": {"0d": np.array(2.5), "scalar_f": np.float64(0.25), "scalar_i": np.int32(-7),
                  "scalar_b": np.bool_(True), "big_endian": np.arange(4, dtype=">f8"),
                  "bool": np.array([True, False]), "empty": np.zeros((0, 3), dtype=np.float32),
                  "strided": np.arange(12, dtype=np.uint16).reshape(3, 4)[:, ::2], "f16": np.ones(2, np.float16),
                  "complex": np.array([1 + 2j]), "text": np.array(["ab", "c"]), "uint32": np.arange(3, dtype=np.uint32)},
        "aliased": (shared, shared), "nested": ((1, (2, [3, (4,)])), OrderedDict(b=1, a=2)),
        "atoms": [True, 2 ** 100, "s", b"\x00\xff", 1 + 2j, torch.Size([2, 3]), torch.float16, torch.device("cpu")],
    }


def test_round_trip_gives_back_every_leaf_with_its_type(tmp_path, cfg_factory):
    state = every_kind_of_leaf(cfg_factory)
    save_checkpoint(str(tmp_path), state)
    back = load_checkpoint(str(tmp_path))
    identical(state, back)
    assert back["module"]._metadata == state["module"]._metadata  # nn.Module versions travel
    assert back["aliased"][0] is back["aliased"][1]  # one array referenced twice stays one array
    back["loop"]["ep_count"][0] += 1  # arrays come back writable (the loops update them in place)
    # the learners' restore calls accept what comes back
    import random

    import numpy as np

    np.random.set_state(back["rng"]["numpy"])
    random.setstate(back["rng"]["random"])
    drawn = np.random.random(), random.random()
    np.random.set_state(state["rng"]["numpy"])
    random.setstate(state["rng"]["random"])
    assert drawn == (np.random.random(), random.random())


def test_save_refuses_what_could_not_be_loaded_back(tmp_path):
    import numpy as np

    save_checkpoint(str(tmp_path), {"a": 1})
    for bad, error in (({"x": object()}, TypeError), ({"x": np.array([None])}, TypeError),
                       ({"x": {"__introspective_dqn.ndarray__": 1}}, ValueError), ({(1, 2): 1}, TypeError)):
        with pytest.raises(error):
            save_checkpoint(str(tmp_path), bad)
    assert load_checkpoint(str(tmp_path)) == {"a": 1}  # the previous checkpoint is untouched
    assert os.listdir(tmp_path) == ["checkpoint.pt"]


@pytest.mark.parametrize("schedule", [[], ["shaping.rho_schedule=linear", "shaping.rho_decay_episodes=9"]],
                         ids=["constant_rho", "linear_rho"])
def test_tile_run_checkpoint_loads_back_exactly_and_resumes(tmp_path, cfg_factory, monkeypatch, schedule):
    """With a ρ schedule too: ρ is not saved but remade from the saved episode counts, so the
    in-flight episodes' shaped returns go on with the ρ they had."""
    import copy

    import numpy as np

    from introspective_dqn.runners import registry
    from introspective_dqn.runners.q_lambda import train_q_lambda

    args = ["population=3", "seed=7", "train.episodes=12", "shaping=introspective", "shaping.capacity=200",
            "logging.progress=false", "logging.tensorboard=false", "logging.log_every=50", "agent.backend=torch",
            *schedule]
    ref, run = tmp_path / "ref", tmp_path / "run"
    train_q_lambda(cfg_factory(*args), str(ref))
    saved = []
    real_save = registry.save_checkpoint

    def recording_save(run_dir, state):
        saved.append(copy.deepcopy(state))
        return real_save(run_dir, state)

    with monkeypatch.context() as m:
        m.setattr(registry, "save_checkpoint", recording_save)
        assert train_q_lambda(cfg_factory(*args), str(run), stop_after=150)["stopped_early"]
    ckpt = load_checkpoint(str(run))
    identical(saved[-1], ckpt)  # the learner gets back exactly what it saved
    assert type(ckpt["episodes"]["count"]) is np.ndarray and type(ckpt["parts"]["env"]["state"]) is np.ndarray
    assert "rho" not in ckpt["parts"]  # ρ's one owner is the schedule
    train_q_lambda(cfg_factory(*args), str(run))
    assert rows(run / "metrics.csv") == rows(ref / "metrics.csv")


class _Pwn:
    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        return (os.system, (f"echo pwned > {self.target}",))


def test_checkpoint_naming_a_foreign_global_is_refused_without_running_it(tmp_path):
    import torch

    from introspective_dqn.config import UserError

    target = tmp_path / "PWNED"
    run = tmp_path / "run"
    run.mkdir()
    torch.save({"format": "introspective_dqn checkpoint", "format_version": 2, "state": {"x": _Pwn(target)}},
               run / "checkpoint.pt")
    with pytest.raises(UserError) as e:
        load_checkpoint(str(run))
    msg = str(e.value)
    assert msg.startswith(f"{run / 'checkpoint.pt'}: refusing to load checkpoint: ") and "\n" not in msg
    assert "system" in msg  # names what was refused
    assert not target.exists()
    # through the CLI: one line on stderr, exit status 2, nothing run
    res = cli("population=2", "train.episodes=5", "logging.progress=false", "logging.tensorboard=false",
              f"hydra.run.dir={run}")
    assert res.returncode == 2 and "refusing to load checkpoint" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert not target.exists()


def test_truncated_or_malformed_checkpoint_is_refused_in_one_line(tmp_path, cfg_factory):
    import torch

    from introspective_dqn.config import UserError

    save_checkpoint(str(tmp_path), every_kind_of_leaf(cfg_factory))
    path = tmp_path / "checkpoint.pt"
    data = path.read_bytes()
    bad_array = {"__introspective_dqn.ndarray__": ("|O", (1,), torch.zeros(8, dtype=torch.uint8))}
    short_array = {"__introspective_dqn.ndarray__": ("<f8", (2,), torch.zeros(8, dtype=torch.uint8))}
    for payload in (data[:0], data[:10], data[: len(data) // 2], data[:-1], b"not a checkpoint at all",
                    torch.ones(2), {"a": 1}, {"format": "introspective_dqn checkpoint", "format_version": 99,
                                              "state": {}},
                    {"format": "introspective_dqn checkpoint", "format_version": 2, "state": {"a": bad_array}},
                    {"format": "introspective_dqn checkpoint", "format_version": 2, "state": {"a": short_array}}):
        if isinstance(payload, bytes):
            path.write_bytes(payload)
        else:
            torch.save(payload, path)
        with pytest.raises(UserError) as e:
            load_checkpoint(str(tmp_path))
        msg = str(e.value)
        assert msg.startswith(f"{path}: refusing to load checkpoint: ") and "\n" not in msg, msg


# short DQN runs with learning (tests/runners/test_dqn_population_runner.py's)
DQN_FAST = ["agent=dqn", "qfunction=mlp", "agent.learner=stacked", "train.frames=1200", "agent.learning_starts=300",
            "agent.batch_size=32", "agent.buffer_size=600", "agent.target_update=100", "agent.lr=1e-3",
            "logging.progress=false", "logging.tensorboard=false"]

NEURAL_Q_LAMBDA = ["agent=q_lambda", "qfunction=mlp", "population=2", "train.episodes=null", "train.frames=600",
                   "logging.progress=false", "logging.tensorboard=false"]


@pytest.mark.parametrize("learner", ["stacked", "torchrl", "neural_q_lambda"])
def test_a_resumed_run_remakes_rho_from_the_saved_episode_counts(tmp_path, cfg_factory, monkeypatch, learner):
    """ρ is not checkpointed: a resume sets it from the saved episode counts before the first new
    step (without that, the resumed run would shape with the schedule's first ρ until an episode
    ends).  The runners whose resumes restart the episodes in flight (both DQN runners, neural
    Q(λ)); the tile Q(λ) runners' remake is pinned by their resume tests' rows."""
    import torch

    from introspective_dqn.factories import RhoSchedule
    from introspective_dqn.runners import run_training

    schedule = ["shaping=introspective", "similarity=raw", "seed=3", "shaping.rho_schedule=linear",
                "shaping.rho_decay_episodes=50"]
    if learner == "neural_q_lambda":
        cfg, stop = cfg_factory(*NEURAL_Q_LAMBDA, *schedule, "train.checkpoint_every=100"), 250
    else:
        cfg = cfg_factory(*DQN_FAST, f"agent.learner={learner}", f"population={2 if learner == 'stacked' else 1}",
                          *schedule, "train.checkpoint_every=400")
        stop = 60
    out = str(tmp_path / "run")
    assert run_training(cfg, out, stop_after=stop)["stopped_early"]
    saved = load_checkpoint(out)["episodes"]["count"].copy()
    assert saved.min() > 0  # some episodes ended: ρ moved off its start
    calls, real = [], RhoSchedule.step

    def spy(self, potential, episodes, device, rows=None):
        calls.append((potential.rho.clone(), None if episodes is None else episodes.copy()))
        real(self, potential, episodes, device, rows)
        calls[-1] = (*calls[-1], potential.rho.clone())

    monkeypatch.setattr(RhoSchedule, "step", spy)
    run_training(cfg, out)
    before, counts, after = calls[0]
    assert (counts == saved).all()  # the first step of ρ is the resume's, at the saved counts
    want = RhoSchedule.of(cfg).at(saved).to(after.device)
    assert torch.equal(after, want) and not torch.equal(before, after)
