"""``env.reward_delay=K`` (envs/delay.py): lumps every K steps of a member's episode and at its end,
per member; episode sums unchanged; K = 0 is the env itself; snapshots; the factories and a short run."""

import csv
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from introspective_dqn.envs.cartpole import PopulationCartPole
from introspective_dqn.envs.classic import PopulationAcrobot, PopulationMountainCar
from introspective_dqn.envs.delay import RewardDelay, can_snapshot, with_reward_delay

ROOT = Path(__file__).resolve().parents[2]


def _roll(env, n, seed=0, actions_seed=1):
    """``n`` steps of random actions with masked resets: per step (obs, reward, term, trunc)."""
    rng = np.random.default_rng(actions_seed)
    env.reset(seed=seed)
    out = []
    for _ in range(n):
        o, r, te, tr, _ = env.step(rng.integers(0, env.single_action_space.n, env.num_envs))
        out.append((o, r, te, tr))
        d = te | tr
        if d.any():
            env.reset(options={"reset_mask": d})
    return out


@pytest.mark.parametrize("make", [lambda: PopulationCartPole(3, max_episode_steps=[30, 45, 60]),
                                  lambda: PopulationAcrobot(3, max_episode_steps=[30, 45, 60]),
                                  lambda: PopulationMountainCar(3, max_episode_steps=[30, 45, 60])],
                         ids=["cartpole", "acrobot", "mountaincar"])
@pytest.mark.parametrize("K", [1, 4, 7, 1000])
def test_pays_every_k_steps_and_at_the_end_with_unchanged_sums(make, K):
    plain = _roll(make(), 400)
    delayed = _roll(RewardDelay(make(), K), 400)
    P = 3
    t = np.zeros(P, dtype=int)  # steps into each member's episode
    owed = np.zeros(P)
    ep_plain, ep_delayed = np.zeros(P), np.zeros(P)
    n_episodes = 0
    for (o, r, te, tr), (o2, r2, te2, tr2) in zip(plain, delayed, strict=True):
        np.testing.assert_array_equal(o, o2)  # the delay touches rewards only
        np.testing.assert_array_equal(te, te2)
        np.testing.assert_array_equal(tr, tr2)
        t += 1
        owed += r
        end = te | tr
        pay = (t % K == 0) | end
        np.testing.assert_array_equal(r2, np.where(pay, owed, 0.0))
        owed[pay] = 0.0
        ep_plain += r
        ep_delayed += r2
        if end.any():
            np.testing.assert_array_equal(ep_plain[end], ep_delayed[end])  # the episode's return is unchanged
            n_episodes += int(end.sum())
            ep_plain[end] = ep_delayed[end] = 0.0
            t[end] = 0
    assert n_episodes >= 6


def test_k_zero_is_the_env_itself_and_per_member_k():
    env = PopulationCartPole(3, max_episode_steps=40)
    assert with_reward_delay(env, 0) is env
    assert with_reward_delay(env, [0, 0, 0]) is env
    mixed = _roll(RewardDelay(PopulationCartPole(3, max_episode_steps=40), [0, 5, 1]), 300)
    plain = _roll(PopulationCartPole(3, max_episode_steps=40), 300)
    five = _roll(RewardDelay(PopulationCartPole(3, max_episode_steps=40), 5), 300)
    for m, p, f in zip(mixed, plain, five, strict=True):
        assert m[1][0] == p[1][0] and m[1][2] == p[1][2]  # K = 0 and K = 1: every step
        assert m[1][1] == f[1][1]
    with pytest.raises(ValueError, match="K >= 0"):
        RewardDelay(env, -1)
    with pytest.raises(ValueError, match="one per member"):
        RewardDelay(env, [1, 2])


def test_snapshot_carries_the_pending_sums():
    env = RewardDelay(PopulationAcrobot(3, max_episode_steps=[20, 30, 40]), 6)
    assert can_snapshot(env) and can_snapshot(PopulationMountainCar(1)) and not can_snapshot(object())
    rng = np.random.default_rng(0)
    env.reset(seed=3)
    for _ in range(13):
        env.step(rng.integers(0, 3, 3))
    snap, state = env.get_state(), rng.bit_generator.state

    def go(e):
        out = []
        for _ in range(60):
            o, r, te, tr, _ = e.step(rng.integers(0, 3, 3))
            if (te | tr).any():
                e.reset(options={"reset_mask": te | tr})
            out.append((o, r))
        return out

    first = go(env)
    twin = RewardDelay(PopulationAcrobot(3, max_episode_steps=[20, 30, 40]), 6)
    twin.set_state(snap)
    rng.bit_generator.state = state
    for (o, r), (o2, r2) in zip(first, go(twin), strict=True):
        np.testing.assert_array_equal(o, o2)
        np.testing.assert_array_equal(r, r2)


def test_factories_put_the_delay_under_every_path(cfg_factory):
    from introspective_dqn.factories import Members, make_env

    assert isinstance(make_env(cfg_factory("env=cartpole")), PopulationCartPole)
    env = make_env(cfg_factory("env=acrobot", "env.reward_delay=5", "population=2"))
    assert isinstance(env, RewardDelay) and isinstance(env.unwrapped, PopulationAcrobot)
    assert int(env.every) == 5
    a, b = cfg_factory("env=mountaincar", "env.reward_delay=3"), cfg_factory("env=mountaincar", "env.max_steps=50")
    env = make_env(replace(a, population=2), members=Members([(a, 1), (b, 1)]))
    assert env.every.tolist() == [3, 1] and env.unwrapped.max_episode_steps.tolist() == [200, 50]


def test_cli_cartpole_with_delay_keeps_episode_returns(tmp_path):
    out = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "introspective_dqn.train", "env=cartpole", "env.reward_delay=5",
                          "train.episodes=4", "population=2", "shaping=introspective", "logging.tensorboard=false",
                          "logging.progress=false", f"hydra.run.dir={out}"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    with open(out / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * 4
    assert all(float(r["return"]) == int(r["length"]) for r in rows)  # +1 a step, paid late but in full
