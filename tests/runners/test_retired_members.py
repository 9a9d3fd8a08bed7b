"""A member past ``train.episodes`` leaves the batch (runners/q_lambda.py): its env is never reset
again, nothing of its later steps is recorded, and its weights stop moving; the others' rows are
unchanged (the row digests of test_runner_rows.py, and the population == single-run tests)."""

import csv

import numpy as np
import torch

from introspective_dqn.core.shaping import IntrospectionRecorder
from introspective_dqn.envs.cartpole import PopulationCartPole
from introspective_dqn.learners.q_lambda import WatkinsQLambda
from introspective_dqn.runners import run_training

EPISODES = 4
BASE = ["seed=5", "population=3", f"train.episodes={EPISODES}", "logging.progress=false",
        "logging.tensorboard=false", "train.checkpoint_every=null", "agent.backend=torch"]  # the torch loop's parking


def last_episode_end(out) -> dict[int, int]:
    """member -> the env step at which its last (EPISODES-th) episode ended."""
    with open(out / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    return {int(r["member"]): int(r["env_steps"]) for r in rows if int(r["episode"]) == EPISODES - 1}


def test_a_member_past_its_episodes_is_never_reset_again(tmp_path, cfg_factory, monkeypatch):
    steps, resets = [0], []  # env steps so far; (step, reset mask) of every partial reset
    step, reset = PopulationCartPole.step, PopulationCartPole.reset

    def counting_step(self, action):
        steps[0] += 1
        return step(self, action)

    def spying_reset(self, *, seed=None, options=None):
        if options and options.get("reset_mask") is not None:
            resets.append((steps[0], np.array(options["reset_mask"], dtype=bool)))
        return reset(self, seed=seed, options=options)

    monkeypatch.setattr(PopulationCartPole, "step", counting_step)
    monkeypatch.setattr(PopulationCartPole, "reset", spying_reset)
    run_training(cfg_factory(*BASE, "shaping=introspective"), str(tmp_path))
    ends = last_episode_end(tmp_path)
    assert sorted(ends) == [0, 1, 2]
    assert max(ends.values()) > min(ends.values())  # someone retired while another still ran
    for k, end in ends.items():
        late = [s for s, mask in resets if s >= end and mask[k]]
        assert not late, f"member {k} finished at step {end} but was reset at steps {late}"
    assert steps[0] == max(ends.values())  # the run stops with its slowest member


def test_a_retired_member_records_nothing_and_its_weights_stay(tmp_path, cfg_factory, monkeypatch):
    lengths, sums = [], []  # per env step: recorder lengths [P]; each member's weight sum [P]
    record, update = IntrospectionRecorder.record, WatkinsQLambda.update

    def spying_record(self, obs, action, reward, active=None):
        record(self, obs, action, reward, active)
        lengths.append(self.length.clone())

    def spying_update(self, *args, **kwargs):
        delta = update(self, *args, **kwargs)
        sums.append(self.qfn.weight.double().sum((1, 2)))
        return delta

    monkeypatch.setattr(IntrospectionRecorder, "record", spying_record)
    monkeypatch.setattr(WatkinsQLambda, "update", spying_update)
    # the rows that stay in the batch (train.compact=false): a shrunk batch has no such rows at all
    run_training(cfg_factory(*BASE, "shaping=introspective", "train.compact=false"), str(tmp_path))
    ends = last_episode_end(tmp_path)
    first = min(ends, key=ends.get)
    assert ends[first] < max(ends.values())
    # step n (1-based) is list index n - 1; the member's last episode ended at step ends[first]
    rec_after = torch.stack(lengths[ends[first]:])[:, first]
    assert rec_after.numel() > 0 and int(rec_after.abs().sum()) == 0
    w = torch.stack(sums[ends[first] - 1:])[:, first]
    assert bool((w == w[0]).all()), "a retired member's weights moved"
    moving = torch.stack(sums[ends[first] - 1:])[:, max(ends, key=ends.get)]
    assert not bool((moving == moving[0]).all())  # the member still running does learn


def test_a_resumed_runs_retired_members_are_parked_at_once():
    """A Mario resume builds fresh emulators and resets them all; the members that had already
    finished must not play again (Retirement parks them when it is built)."""
    import gymnasium as gym

    from introspective_dqn.envs.retire import Retirable
    from introspective_dqn.runners.episodes import EpisodeLog
    from introspective_dqn.runners.q_lambda import Retirement

    class Counting(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
        action_space = gym.spaces.Discrete(2)
        steps = 0

        def reset(self, *, seed=None, options=None):
            return np.zeros(1, np.float32), {}

        def step(self, action):
            self.steps += 1
            return np.zeros(1, np.float32), 1.0, False, False, {}

    env = gym.vector.SyncVectorEnv([lambda: Retirable(Counting()) for _ in range(3)],
                                   autoreset_mode=gym.vector.AutoresetMode.DISABLED)
    env.reset(seed=0)
    log = EpisodeLog(3, [0, 1, 2], n_episodes=4)
    log.count[:] = [4, 2, 4]  # members 0 and 2 had finished before the checkpoint
    retired = Retirement(env, log, torch.device("cpu"))
    assert retired.mask.tolist() == [True, False, True]
    assert retired.active.tolist() == [False, True, False]
    for _ in range(5):
        env.step(np.zeros(3, dtype=np.int64))
    assert [e.env.steps for e in env.envs] == [0, 5, 0]
    assert not retired.update(np.array([1]))  # member 1's 3rd episode is not its last
    log.count[1] = 4
    assert retired.update(np.array([1])) and retired.mask.all()


def test_the_summary_counts_the_members_own_steps_not_the_skipped_ones(tmp_path, cfg_factory):
    """``episode_steps`` is the sum of the rows' lengths (the work done); ``agent_steps`` = P × the
    loop's steps, which also counts the steps a retired member skips."""
    res = run_training(cfg_factory(*BASE, "shaping=none"), str(tmp_path))
    with open(tmp_path / "metrics.csv") as fh:
        lengths = [int(r["length"]) for r in csv.DictReader(fh)]
    ends = last_episode_end(tmp_path)
    assert res["episode_steps"] == sum(lengths)
    assert res["agent_steps"] == 3 * max(ends.values()) > res["episode_steps"]
