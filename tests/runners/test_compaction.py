"""Finished members leave the batch (runners/compaction.py): when at most half of the rows still
train, the tile Q(λ) runner rebuilds its parts for those members, and every job writes the rows
of a run that keeps every row (``train.compact=false``), resumes included."""

import csv

import numpy as np
import pytest
import torch

from introspective_dqn.runners import q_lambda as runner
from introspective_dqn.runners import run_training
from introspective_dqn.runners.checkpoint import load_checkpoint
from introspective_dqn.runners.compaction import put_rows, take_rows
from introspective_dqn.runners.harness import Job, population_config

DEMOS = "data/demos/cartpole_10.npz"
#: compaction is the torch loop's (the compiled loop skips a retired member at no cost)
BASE = ["seed=3", "population=6", "train.episodes=8", "logging.progress=false", "logging.tensorboard=false",
        "agent.backend=torch"]
SHAPINGS = {"none": ["shaping=none"], "introspective": ["shaping=introspective", "shaping.capacity=64"],
            "introspective+demos": ["shaping=introspective", f"demos={DEMOS}"],
            "rlfd": ["shaping=rlfd", f"demos={DEMOS}"]}


def rows(path):
    with open(path / "metrics.csv") as fh:
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(fh)]


@pytest.fixture
def shrinks(monkeypatch):
    """The batch widths each shrink left (and the env step it happened at)."""
    seen = []
    real = runner.shrink

    def spying(batch, *args, **kwargs):
        out = real(batch, *args, **kwargs)
        seen.append((len(batch.live), out.agent.t))
        return out

    monkeypatch.setattr(runner, "shrink", spying)
    return seen


@pytest.mark.parametrize("shaping", list(SHAPINGS))
def test_a_shrunk_batch_writes_the_rows_of_one_that_keeps_every_row(tmp_path, cfg_factory, shrinks, shaping):
    run_training(cfg_factory(*BASE, *SHAPINGS[shaping], "train.compact=false"), str(tmp_path / "ref"))
    assert not shrinks
    run_training(cfg_factory(*BASE, *SHAPINGS[shaping]), str(tmp_path / "run"))
    assert shrinks and all(w <= 3 for w, _ in shrinks), shrinks  # it did shrink, to at most half
    ref, run = load_checkpoint(str(tmp_path / "ref"))["parts"], load_checkpoint(str(tmp_path / "run"))["parts"]
    if shaping == "rlfd":  # Φ is one GEMM over the shared demos, rounded by its row count (docs/deviations.md)
        drop = ("shaped_return",)
        strip = [[{k: v for k, v in r.items() if k not in drop} for r in rows(tmp_path / d)] for d in ("run", "ref")]
        assert strip[0] == strip[1]
        assert np.allclose([float(r["shaped_return"]) for r in rows(tmp_path / "run")],
                           [float(r["shaped_return"]) for r in rows(tmp_path / "ref")], rtol=1e-6)
        assert torch.allclose(ref["agent"]["qfn.weight"], run["agent"]["qfn.weight"], atol=1e-5)
        return
    assert rows(tmp_path / "run") == rows(tmp_path / "ref")
    # the members' final state is the same: what left the batch went back into the full-P parts
    assert torch.equal(ref["agent"]["qfn.weight"], run["agent"]["qfn.weight"])
    if "queue" in ref:
        for k in ("obs", "action", "q", "valid", "size"):
            assert torch.equal(ref["queue"][k], run["queue"][k]), k


def test_jobs_of_different_hyperparameters_shrink_with_their_own_rows(tmp_path, cfg_factory, shrinks):
    """Per-member γ, λ (so trace rings of different lengths), α, ε, ρ, σ, time limits and demos."""
    overrides = [["agent.gamma=1.0", "agent.lam=0.8", "similarity.sigma=[0.3,0.4,0.05,0.4]", f"demos={DEMOS}"],
                 ["agent.gamma=0.95", "agent.lam=0.0", "agent.alpha=0.125", "agent.epsilon=0.1", "shaping.rho=0.5",
                  "env.max_steps=120"],
                 ["agent.gamma=0.99", "agent.lam=0.5", "agent.epsilon=0.02", "env.max_steps=25", f"demos={DEMOS}"]]
    out = {}
    for mode in ("false", "true"):
        jobs = [Job(cfg_factory(f"seed={5 + 3 * i}", "population=2", "shaping=introspective", "train.episodes=10",
                                "logging.progress=false", "logging.tensorboard=false", f"train.compact={mode}",
                                "agent.backend=torch", *o),
                    str(tmp_path / mode / f"job{i}")) for i, o in enumerate(overrides)]
        run_training(population_config(jobs), str(tmp_path / mode / "group"), jobs=jobs)
        out[mode] = [rows(tmp_path / mode / f"job{i}") for i in range(3)]
    assert shrinks
    assert out["true"] == out["false"]


def test_a_run_resumed_while_shrunk_writes_the_rows_of_an_uninterrupted_one(tmp_path, cfg_factory, shrinks):
    args = [*BASE, "shaping=introspective", "shaping.capacity=64", "train.episodes=12"]
    run_training(cfg_factory(*args), str(tmp_path / "ref"))
    (width, at), = shrinks[:1]
    stop = at + 7  # a few steps after the first shrink
    assert run_training(cfg_factory(*args), str(tmp_path / "run"), stop_after=stop)["stopped_early"]
    ckpt = load_checkpoint(str(tmp_path / "run"))
    assert ckpt["parts"]["agent"]["qfn.weight"].shape[0] == 6  # checkpoints stay full-size
    run_training(cfg_factory(*args), str(tmp_path / "run"))
    assert rows(tmp_path / "run") == rows(tmp_path / "ref")


def test_take_rows_selects_the_per_member_entries_and_put_rows_puts_them_back():
    P = 4  # a shared entry whose leading size is P too is told apart by the rebuilt part's shape
    full = {"w": torch.arange(12.0).view(P, 3), "shared": torch.arange(4.0), "start": np.arange(P) * 10, "t": 7}
    like = {"w": torch.zeros(2, 3), "shared": torch.zeros(4), "start": np.zeros(2, dtype=np.int64), "t": 0}
    part = take_rows(full, like, np.array([1, 3]), P)
    assert torch.equal(part["w"], full["w"][[1, 3]]) and torch.equal(part["shared"], full["shared"])
    assert part["start"].tolist() == [10, 30] and part["t"] == 7
    part["w"] = part["w"] + 100
    back = put_rows(full, part, np.array([1, 3]), P)
    assert torch.equal(back["w"][[0, 2]], full["w"][[0, 2]]) and torch.equal(back["w"][[1, 3]], part["w"])
    assert back["start"].tolist() == [0, 10, 20, 30]


def test_a_mario_batch_shrinks_with_the_same_rows(tmp_path, cfg_factory, shrinks):
    """The emulators stay one per member (the retired ones parked); the batch sees its rows only."""
    args = ["env=mario", "agent=q_lambda_mario", "shaping=introspective", "population=4", "seed=0",
            "train.episodes=3", "env.max_steps=40", "logging.progress=false", "logging.tensorboard=false"]
    run_training(cfg_factory(*args, "train.compact=false"), str(tmp_path / "ref"))
    run_training(cfg_factory(*args), str(tmp_path / "run"))
    assert shrinks
    assert rows(tmp_path / "run") == rows(tmp_path / "ref")
