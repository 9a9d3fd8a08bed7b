"""``agent=dqn agent.learner=stacked``: P DQN members in one process.

Member k of a ``seed=s`` population writes the ``metrics.csv`` rows of a ``population=1`` run with
``seed=s+k`` (all columns but ``wall_time``; the rows carry the shaped return, so they see every
Φ), unshaped and introspective with raw similarity bit for bit, with embedding similarity to
float32 rounding of the shaped return; jobs batched by seed and ρ
write their own runs' rows; a stopped run resumes every member; bad combinations fail in one line.
"""

import csv
from pathlib import Path

import pytest
import torch

from introspective_dqn.config import ConfigError
from introspective_dqn.runners import is_batchable, run_training, stacked_dqn
from introspective_dqn.runners.harness import Job, population_config

# short runs with learning, target syncs (and embedding refreshes) inside them
FAST = ["agent=dqn", "qfunction=mlp", "agent.learner=stacked", "train.frames=1200", "agent.learning_starts=300",
        "agent.batch_size=32", "agent.buffer_size=600", "agent.target_update=100", "agent.lr=1e-3",
        "logging.progress=false", "logging.tensorboard=false"]


def rows(path, member=None):
    with open(Path(path) / "metrics.csv") as fh:
        out = [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(fh)]
    if member is None:
        return out
    return [dict(r, member="0") for r in out if r["member"] == str(member)]


@pytest.mark.parametrize("shaping", [["shaping=none"], ["shaping=introspective", "similarity=raw"],
                                     ["shaping=introspective", "similarity=raw", "shaping.shape_at=sample"],
                                     ["shaping=introspective", "similarity=embedding"]],
                         ids=["none", "raw", "raw_sample_time_F", "embedding"])
def test_member_k_equals_the_one_member_run_of_seed_s_plus_k(tmp_path, cfg_factory, shaping):
    pop = cfg_factory(*FAST, *shaping, "seed=7", "population=3")
    summary = run_training(pop, str(tmp_path / "pop"))
    assert summary["n_updates"] == (1200 - 300) // 10 + 1
    got = rows(tmp_path / "pop")
    assert {r["member"] for r in got} == {"0", "1", "2"}
    for k in (0, 2):
        one = cfg_factory(*FAST, *shaping, f"seed={7 + k}", "population=1")
        run_training(one, str(tmp_path / f"one{k}"))
        ref = rows(tmp_path / f"one{k}")
        assert len(ref) > 20
        got_k = rows(tmp_path / "pop", member=k)
        if "similarity=embedding" not in shaping:
            assert got_k == ref, f"member {k}"
            continue
        # embedding: the same episodes; the shaped returns agree to float32 rounding (a member's
        # queue slot order depends on the padded merges, and reaches Φ's GEMM rounding)
        assert [{**r, "shaped_return": None} for r in got_k] == [{**r, "shaped_return": None} for r in ref]
        assert got_k[0] == ref[0]
        for g, r in zip(got_k, ref, strict=True):
            assert float(g["shaped_return"]) == pytest.approx(float(r["shaped_return"]), rel=1e-5, abs=1e-5)
    if "similarity=embedding" in shaping:
        assert summary["embedding_refreshes"] > 0


def test_jobs_differing_in_seed_and_rho_write_their_own_runs_rows(tmp_path, cfg_factory):
    base = [*FAST, "shaping=introspective", "similarity=raw", "population=2"]
    cfgs = [cfg_factory(*base, "seed=0", "shaping.rho=0.2"), cfg_factory(*base, "seed=10", "shaping.rho=1.0")]
    assert all(is_batchable(c) for c in cfgs)
    jobs = [Job(c, str(tmp_path / f"job{i}")) for i, c in enumerate(cfgs)]
    summaries = run_training(population_config(jobs), str(tmp_path / "group"), jobs=jobs)
    assert len(summaries) == 2
    for i, c in enumerate(cfgs):
        run_training(c, str(tmp_path / f"alone{i}"))
        assert rows(tmp_path / f"job{i}") == rows(tmp_path / f"alone{i}"), f"job {i}"


def test_a_stopped_population_resumes_every_member(tmp_path, cfg_factory):
    cfg = cfg_factory(*FAST, "shaping=introspective", "similarity=embedding", "seed=3", "population=2",
                      "train.checkpoint_every=400")
    out = str(tmp_path / "run")
    first = run_training(cfg, out, stop_after=70)  # stops after 70 collector batches (700 frames)
    assert first["stopped_early"]
    n_first = len(rows(out))
    again = run_training(cfg, out)
    assert not again["stopped_early"] and again["n_updates"] == (1200 - 300) // 10 + 1
    got = rows(out)
    assert len(got) > n_first and {r["member"] for r in got} == {"0", "1"}
    for m in ("0", "1"):  # each member's episodes continue: counted on, frames increasing
        eps = [r for r in got if r["member"] == m]
        assert [int(r["episode"]) for r in eps] == list(range(len(eps)))
        steps = [int(r["env_steps"]) for r in eps]
        assert steps == sorted(steps) and steps[-1] <= 1200


def test_learner_choice_and_errors(cfg_factory, tmp_path):
    assert not stacked_dqn(cfg_factory("agent=dqn", "qfunction=mlp"))
    assert stacked_dqn(cfg_factory("agent=dqn", "qfunction=mlp", "population=4"))
    assert not is_batchable(cfg_factory("agent=dqn", "qfunction=mlp"))  # auto at P=1: the TorchRL learner
    with pytest.raises(ConfigError, match="agent.learner=stacked"):
        run_training(cfg_factory("agent=dqn", "qfunction=mlp", "agent.learner=torchrl", "population=2"),
                     str(tmp_path / "a"))
    with pytest.raises(ConfigError, match="qfunction=mlp"):
        run_training(cfg_factory("agent=dqn", "qfunction=tile", "agent.learner=stacked"), str(tmp_path / "b"))


def test_the_replay_gets_each_members_own_trajectory_in_time_order(cfg_factory, tmp_path):
    """What the learner stores as row k is member k's env, step after step: a non-final step's s'
    is the next stored step's s (a transposed or mixed ``[P, T]`` batch would break this; the
    learner's tests check that a member samples only its own row)."""
    from introspective_dqn.learners.dqn_population import PopulationDQNLearner

    cfg = cfg_factory(*FAST, "shaping=none", "seed=0", "population=3", "train.frames=400")
    captured = {}
    orig = PopulationDQNLearner.extend

    def spy(self, batch):
        captured.setdefault("obs", []).append(batch["observation"].clone())
        captured.setdefault("next", []).append(batch["next", "observation"].clone())
        captured.setdefault("done", []).append(batch["next", "done"].clone())
        return orig(self, batch)

    PopulationDQNLearner.extend = spy
    try:
        run_training(cfg, str(tmp_path / "r"))
    finally:
        PopulationDQNLearner.extend = orig
    obs, nxt, done = (torch.cat(captured[k], 1) for k in ("obs", "next", "done"))
    # within a member, s_{t+1} of a non-final step is the next step's s
    cont = ~done[:, :-1, 0]
    assert torch.equal(nxt[:, :-1][cont], obs[:, 1:][cont])


def test_sample_time_shaping_replays_the_env_reward(tmp_path, cfg_factory):
    """shape_at=sample stores r (F is added at each sample), collection stores r + F."""
    from introspective_dqn.learners.dqn_population import PopulationDQNLearner

    stored = {}
    orig = PopulationDQNLearner.extend

    def spy(self, batch):
        stored.setdefault(self.shaping_fn is None, []).append(batch["next", "reward"].clone())
        return orig(self, batch)

    PopulationDQNLearner.extend = spy
    try:
        for at in ("collection", "sample"):
            run_training(cfg_factory(*FAST, "shaping=introspective", "similarity=raw", f"shaping.shape_at={at}",
                                     "seed=0", "population=2", "train.frames=600"), str(tmp_path / at))
    finally:
        PopulationDQNLearner.extend = orig
    collection, sample = torch.cat(stored[True], 1), torch.cat(stored[False], 1)
    assert torch.equal(sample, torch.ones_like(sample))  # CartPole's reward
    assert not torch.equal(collection, torch.ones_like(collection))
    with pytest.raises(ConfigError, match="agent.learner=stacked"):
        run_training(cfg_factory("agent=dqn", "qfunction=mlp", "shaping=introspective", "shaping.shape_at=sample"),
                     str(tmp_path / "torchrl"))
    with pytest.raises(ConfigError, match="agent.learner=stacked"):  # Q(λ) has no replay: refused, not ignored
        run_training(cfg_factory("shaping=introspective", "shaping.shape_at=sample"), str(tmp_path / "q_lambda"))


@pytest.mark.parametrize("shaping", [["shaping=none"], ["shaping=introspective", "similarity=raw"]], ids=["none", "raw"])
def test_neural_q_lambda_member_k_equals_the_one_member_run(tmp_path, cfg_factory, shaping):
    """The other neural path (agent=q_lambda qfunction=mlp, vmapped over members) keeps the same
    property: member k of a seed=s population is the population=1 run of seed s+k."""
    common = ["agent=q_lambda", "qfunction=mlp", "train.episodes=12", "logging.progress=false",
              "logging.tensorboard=false", *shaping]
    run_training(cfg_factory(*common, "seed=4", "population=3"), str(tmp_path / "pop"))
    for k in (0, 2):
        run_training(cfg_factory(*common, f"seed={4 + k}", "population=1"), str(tmp_path / f"one{k}"))
        assert rows(tmp_path / "pop", member=k) == rows(tmp_path / f"one{k}"), f"member {k}"


def test_gradient_steps_run_that_many_updates_a_batch_and_sync_the_target_by_frames(tmp_path, cfg_factory):
    # the RL Zoo's schedule: train_frequency frames, then gradient_steps updates; the target sync
    # stays every target_update frames (here 100 frames = 4 batches of 25 frames = 8 updates)
    from introspective_dqn.learners.dqn_population import PopulationDQNLearner
    from introspective_dqn.qfunctions.mlp import MLPQ

    cfg = cfg_factory(*FAST, "shaping=none", "seed=3", "population=2", "agent.train_frequency=25",
                      "agent.gradient_steps=2")
    summary = run_training(cfg, str(tmp_path / "g2"))
    assert summary["n_updates"] == 2 * ((1200 - 300) // 25 + 1)
    learner = PopulationDQNLearner(cfg.agent, [MLPQ(4, 2, [8]) for _ in range(2)], 2, frames=1200, seeds=[3, 4])
    assert learner.sync_every == 8
    one = cfg_factory(*FAST, "shaping=none", "seed=3", "population=2", "agent.train_frequency=25")
    assert run_training(one, str(tmp_path / "g1"))["n_updates"] == (1200 - 300) // 25 + 1
    assert rows(tmp_path / "g2") != rows(tmp_path / "g1")  # the extra updates change what is learned

