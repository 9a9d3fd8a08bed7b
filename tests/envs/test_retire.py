"""envs/retire.py: a retired member's env is not stepped again, and gymnasium's autoreset-disabled
vector env accepts the parked member (it would assert on stepping a finished sub-env)."""

import gymnasium as gym
import numpy as np
import pytest

from introspective_dqn.envs.cartpole import PopulationCartPole
from introspective_dqn.envs.retire import Retirable, retire_members


class Counting(gym.Env):
    """Ends every episode after 3 steps; counts its steps and resets."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self):
        self.steps = self.resets = self.t = 0

    def reset(self, *, seed=None, options=None):
        self.resets += 1
        self.t = 0
        return np.array([self.resets], np.float32), {}

    def step(self, action):
        self.steps += 1
        self.t += 1
        return np.array([100 + self.steps], np.float32), 1.0, self.t >= 3, False, {}


def vector(n, wrap=True):
    return gym.vector.SyncVectorEnv([(lambda: Retirable(Counting())) if wrap else Counting for _ in range(n)],
                                    autoreset_mode=gym.vector.AutoresetMode.DISABLED)


def play_episode(env):
    """Three steps (one episode of a live member); the last step's (obs, reward, term, trunc)."""
    for _ in range(3):
        obs, rew, term, trunc, _ = env.step(np.zeros(env.num_envs, dtype=np.int64))
    return obs, rew, term, trunc


def test_a_retired_member_is_never_stepped_or_reset_again():
    env = vector(2)
    env.reset(seed=0)
    obs, _, term, _ = play_episode(env)
    assert term.all()
    retired = np.array([True, False])
    retire_members(env, retired, retired)  # member 0 finished its last episode
    env.reset(options={"reset_mask": ~retired})
    inner = [e.env for e in env.envs]
    steps0, resets0 = inner[0].steps, inner[0].resets
    for _ in range(4):
        obs2, rew, term, trunc = play_episode(env)
        assert not term[0] and not trunc[0] and rew[0] == 0.0 and obs2[0, 0] == obs[0, 0]  # parked: last obs
        assert term[1]
        env.reset(options={"reset_mask": ~retired})
    assert (inner[0].steps, inner[0].resets) == (steps0, resets0)
    assert inner[1].steps == 3 + 12


def test_unwrapped_members_are_still_stepped_correctly():
    env = vector(2, wrap=False)
    env.reset(seed=0)
    play_episode(env)
    retired = np.array([True, False])
    retire_members(env, retired, retired)
    env.reset(options={"reset_mask": ~retired})
    play_episode(env)  # no assertion from gymnasium: the retired member was reset
    assert env.envs[0].steps == 6  # not cheaper, only correct


def test_population_cartpole_needs_nothing():
    env = PopulationCartPole(2)
    env.reset(seed=0)
    before = env.get_state()["state"].copy()
    retire_members(env, np.array([True, False]), np.array([True, False]))
    assert (env.get_state()["state"] == before).all()  # no reset happened


def test_mario_emulator_work_is_the_sum_of_the_members_episodes(tmp_path, cfg_factory, monkeypatch):
    """A 2-member Mario run: the emulator is stepped once per recorded agent-step, never for a
    member that has finished its episodes while the other plays on."""
    pytest.importorskip("nes_py")
    import csv

    from introspective_dqn.envs.mario import MarioFeaturesEnv
    from introspective_dqn.runners import run_training

    calls = []
    step = MarioFeaturesEnv.step
    monkeypatch.setattr(MarioFeaturesEnv, "step", lambda self, a: (calls.append(self._done), step(self, a))[1])
    cfg = cfg_factory("env=mario", "agent=q_lambda_mario", "shaping=none", "population=2", "seed=0",
                      "train.episodes=2", "env.max_steps=40", "logging.progress=false", "logging.tensorboard=false",
                      "train.checkpoint_every=null")
    run_training(cfg, str(tmp_path))
    with open(tmp_path / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    lengths = [int(r["length"]) for r in rows]
    totals = {m: sum(int(r["length"]) for r in rows if r["member"] == m) for m in ("0", "1")}
    assert len(lengths) == 4 and totals["0"] != totals["1"], totals  # one member retired before the other
    assert calls.count(False) == sum(lengths)  # emulated steps: exactly the members' own episodes
    assert calls.count(True) == 0  # no finished member was even asked to step
