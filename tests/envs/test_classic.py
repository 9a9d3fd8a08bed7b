"""MountainCar-v0 and Acrobot-v1 population envs: gymnasium's own steps bit for bit, per-member seeds
and time limits, masked resets, exact snapshots, the TorchRL view, tile coding, configs, short runs."""

import csv
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from introspective_dqn.config import ConfigError
from introspective_dqn.envs.classic import PopulationAcrobot, PopulationMountainCar

ROOT = Path(__file__).resolve().parents[2]
QUIET = ["logging.progress=false", "logging.tensorboard=false"]
ENVS = [PopulationMountainCar, PopulationAcrobot]


def policy(cls, env, rng):
    """Random actions, mixed with energy pumping so that episodes also terminate (not only truncate)."""
    P = env.num_envs
    pump = np.where(env.state[:, 1 if cls is PopulationMountainCar else 3] >= 0, 2, 0)  # push along the velocity
    return np.where(rng.random(P) < 0.7, pump, rng.integers(0, 3, P)).astype(np.int64)


@pytest.mark.parametrize("cls", ENVS, ids=["mountaincar", "acrobot"])
def test_matches_gymnasium_member_by_member(cls):
    """P = 4 members with seeds s + k and their own time limits against gymnasium.make(ID) each:
    identical observations, rewards, terminations and truncations over several episodes (both
    ends), with masked resets of the finished members."""
    limits = [60, 90, 150, 200] if cls is PopulationMountainCar else [80, 120, 200, 500]
    P, seed = len(limits), 11
    env = cls(P, max_episode_steps=limits)
    refs = [gym.make(cls.env_id, max_episode_steps=m) for m in limits]
    obs, _ = env.reset(seed=seed)
    np.testing.assert_array_equal(obs, np.stack([r.reset(seed=seed + k)[0] for k, r in enumerate(refs)]))
    rng = np.random.default_rng(0)
    ends = {"terminated": 0, "truncated": 0}
    for _ in range(1500):
        a = policy(cls, env, rng)
        obs, rew, term, trunc, _ = env.step(a)
        for k in range(P):
            o, r, te, tr, _ = refs[k].step(int(a[k]))
            np.testing.assert_array_equal(obs[k], o)
            assert (bool(term[k]), bool(trunc[k]), float(rew[k])) == (te, tr, r)
        ends["terminated"] += int(term.sum())
        ends["truncated"] += int((trunc & ~term).sum())
        done = term | trunc
        if done.any():
            obs, _ = env.reset(options={"reset_mask": done})
            for k in np.flatnonzero(done):
                np.testing.assert_array_equal(obs[k], refs[k].reset()[0])
    assert ends["terminated"] >= 3 and ends["truncated"] >= 3, ends


@pytest.mark.parametrize("cls", ENVS, ids=["mountaincar", "acrobot"])
def test_member_does_not_depend_on_the_population(cls):
    big, one = cls(3, max_episode_steps=50), cls(1, max_episode_steps=50)
    ob, _ = big.reset(seed=4)
    oo, _ = one.reset(seed=6)
    np.testing.assert_array_equal(ob[2], oo[0])
    rng = np.random.default_rng(1)
    for _ in range(120):
        a = rng.integers(0, 3, 3)
        ob, rb, tb, trb, _ = big.step(a)
        oo, ro, to, tro, _ = one.step(a[2:])
        np.testing.assert_array_equal(ob[2], oo[0])
        assert (rb[2], tb[2], trb[2]) == (ro[0], to[0], tro[0])
        d = tb | trb
        if d.any():
            ob, _ = big.reset(options={"reset_mask": d})
            if d[2]:
                oo, _ = one.reset(options={"reset_mask": d[2:]})


@pytest.mark.parametrize("cls", ENVS, ids=["mountaincar", "acrobot"])
def test_snapshot_round_trip_continues_bitwise(cls):
    env = cls(3, max_episode_steps=[40, 60, 80])
    env.reset(seed=2)
    rng = np.random.default_rng(3)

    def run(e, n, rng):
        out = []
        for _ in range(n):
            o, r, te, tr, _ = e.step(rng.integers(0, 3, 3))
            d = te | tr
            if d.any():
                o, _ = e.reset(options={"reset_mask": d})
            out.append((o.copy(), r.copy(), te.copy(), tr.copy()))
        return out

    run(env, 57, rng)
    snap = env.get_state()
    rng_state = rng.bit_generator.state
    first = run(env, 150, rng)
    twin = cls(3, max_episode_steps=[40, 60, 80])
    twin.set_state(snap)
    rng.bit_generator.state = rng_state
    second = run(twin, 150, rng)
    for x, y in zip(first, second, strict=True):
        for u, v in zip(x, y, strict=True):
            np.testing.assert_array_equal(u, v)


def test_no_auto_reset_and_truncation_is_not_termination():
    env = PopulationAcrobot(2, max_episode_steps=5)
    env.reset(seed=0)
    for _ in range(5):
        _, rew, term, trunc, _ = env.step(np.array([1, 1]))
    assert trunc.all() and not term.any() and (rew == -1).all()
    _, _, _, trunc, _ = env.step(np.array([1, 1]))  # not reset: the step counter goes on
    assert trunc.all()
    with pytest.raises(ValueError, match="actions"):
        env.step(np.array([0, 3]))


@pytest.mark.parametrize("name", ["mountaincar", "acrobot"])
def test_torchrl_view_rolls_out_and_resets_members(name):
    from introspective_dqn.envs.torchrl_env import make_population_torchrl_env, make_torchrl_env

    env = make_population_torchrl_env(3, max_steps=20, seed=5, name=name, reward_delay=4)
    td = env.rollout(45, break_when_any_done=False)
    assert td.batch_size == torch.Size([3, 45])
    assert td["next", "truncated"].sum() >= 3  # every member truncated at 20 and went on
    # the delay pays every 4 steps and at the end: an episode's -20 arrives as 5 payments of -4
    assert set(td["next", "reward"].unique().tolist()) <= {0.0, -4.0, -3.0, -2.0, -1.0}
    assert td["next", "reward"][:, :20].sum(1).flatten().tolist() == [-20.0] * 3
    one = make_torchrl_env(name, num_envs=2, max_steps=10, seed=1)
    assert one.rollout(25, break_when_any_done=False).batch_size == torch.Size([2, 25])


# --------------------------------------------------------------- tile coding and configs
@pytest.mark.parametrize(("overrides", "d", "n_active", "n_features"), [
    (["env=mountaincar"], 2, 8, 8 * 9 * 9),  # Sutton & Barto's 8 tilings of 8 x 8 (conf/env_qfunction/)
    (["env=acrobot"], 6, 8 * 15, 8 * 15 * 11 * 11),  # pairs: 8 per pair, 15 pairs
    (["env=acrobot", "qfunction.layout=grid", "qfunction.n_tilings=2", "qfunction.bins=4"], 6, 2, 2 * 5**6),
    (["env=acrobot", "qfunction.layout=grid", "qfunction.hash_size=4096"], 6, 8, 4096),
])
def test_tile_coder_for_the_new_envs(cfg_factory, overrides, d, n_active, n_features):
    from introspective_dqn.envs.classic import POPULATION_ENVS
    from introspective_dqn.factories import make_qfunction, make_tile_coder

    cfg = cfg_factory(*overrides, "population=3")
    coder = make_tile_coder(cfg)
    assert (coder.obs_dim, coder.n_active, coder.n_features) == (d, n_active, n_features)
    env = POPULATION_ENVS[cfg.env.name](3)
    obs, _ = env.reset(seed=0)
    qfn = make_qfunction(cfg, env, 3, torch.device("cpu"))
    idx = qfn.features(torch.from_numpy(obs))
    assert idx.shape == (3, n_active)
    assert ((idx // n_features) == torch.arange(3)[:, None]).all()  # member-global indices
    space = env.single_observation_space  # the box's corners land in the first and last cells
    lo, hi = coder(torch.from_numpy(space.low)), coder(torch.from_numpy(space.high))
    assert (lo >= 0).all() and (hi < n_features).all() and not torch.equal(lo, hi)


def test_configs_caps_and_checks(cfg_factory):
    assert cfg_factory("env=mountaincar").env.max_steps == 200
    assert cfg_factory("env=acrobot").env.max_steps == 500
    assert cfg_factory("env=mountaincar", "agent=dqn").env.max_steps == 200
    assert cfg_factory("env=acrobot", "agent=dqn").env.max_steps == 500
    assert cfg_factory("agent=dqn").env.max_steps == 500  # CartPole-v1's cap under DQN
    assert cfg_factory("env=cartpole").env.max_steps == 1000
    assert cfg_factory("agent=dqn", "env.max_steps=300").env.max_steps == 300
    acro = cfg_factory("env=acrobot").env
    assert acro.sigma == pytest.approx([(h - lo) / 10 for lo, h in zip(acro.tile_low, acro.tile_high, strict=True)])
    assert cfg_factory("env=cartpole").qfunction.n_tilings == 16  # CartPole keeps the paper's tiles
    with pytest.raises(ConfigError, match="env.reward_delay must be >= 0"):
        cfg_factory("env=mountaincar", "env.reward_delay=-1")
    with pytest.raises(ConfigError, match="env.sigma needs 6 values"):
        cfg_factory("env=acrobot", "env.sigma=[0.1]")


def test_numba_backend_falls_back_for_the_new_envs_and_the_delay(cfg_factory):
    from introspective_dqn.runners.q_lambda_numba import numba_unsupported, uses_numba

    assert "env=mountaincar" in numba_unsupported(cfg_factory("env=mountaincar"))
    why = numba_unsupported(cfg_factory("env=cartpole", "env.reward_delay=3"))
    assert "env.reward_delay=3" in why and "\n" not in why
    assert not uses_numba(cfg_factory("env=cartpole", "env.reward_delay=3", "agent.backend=auto"))
    with pytest.raises(ConfigError, match="env.reward_delay"):
        uses_numba(cfg_factory("env=cartpole", "env.reward_delay=3", "agent.backend=numba"))


# ------------------------------------------------------------------------ short runs
def _cli(tmp_path, *args):
    out = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "introspective_dqn.train", *args, *QUIET, f"hydra.run.dir={out}"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    with open(out / "metrics.csv") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize(("env", "cap"), [("mountaincar", 200), ("acrobot", 500)])
def test_cli_tile_q_lambda_runs(tmp_path, env, cap):
    rows = _cli(tmp_path, f"env={env}", "train.episodes=3", "population=2", "shaping=introspective")
    assert len(rows) == 2 * 3
    for r in rows:
        steps, ret = int(r["length"]), float(r["return"])
        assert 1 <= steps <= cap
        # -1 a step; Acrobot pays 0 on its terminal step
        assert ret == -steps or (env == "acrobot" and ret == -(steps - 1))


@pytest.mark.parametrize("env", ["mountaincar", "acrobot"])
def test_stacked_dqn_runs(tmp_path, cfg_factory, env):
    from introspective_dqn.runners import run_training

    cfg = cfg_factory(f"env={env}", "agent=dqn", "qfunction=mlp", "agent.learner=stacked", "population=2",
                      "train.frames=600", "agent.learning_starts=200", "agent.batch_size=32", "agent.buffer_size=400",
                      "agent.target_update=100", "shaping=introspective", "env.reward_delay=7", *QUIET)
    summary = run_training(cfg, str(tmp_path / "run"))
    assert summary["n_updates"] == (600 - 200) // 10 + 1
    with open(tmp_path / "run" / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["member"] for r in rows} == {"0", "1"}
    cap = 200 if env == "mountaincar" else 500
    for r in rows:
        assert 1 <= int(r["length"]) <= cap and float(r["return"]) <= 0  # the delay keeps the episode sums


def test_torchrl_dqn_runs_on_mountaincar(tmp_path, cfg_factory):
    from introspective_dqn.runners import run_training

    cfg = cfg_factory("env=mountaincar", "agent=dqn", "qfunction=mlp", "agent.learner=torchrl", "train.frames=450",
                      "agent.learning_starts=200", "agent.batch_size=32", "agent.buffer_size=400", *QUIET)
    run_training(cfg, str(tmp_path / "run"))
    with open(tmp_path / "run" / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert rows and all(float(r["return"]) == -int(r["length"]) for r in rows)
    assert int(rows[0]["length"]) == 200  # a random policy does not reach the goal in 200 steps


def test_tile_run_resumes_bit_for_bit_with_the_delay(tmp_path, cfg_factory):
    """A stopped Acrobot run (env snapshot with the delay's pending sums) resumes to the rows of an
    uninterrupted one."""
    from introspective_dqn.runners.q_lambda import train_q_lambda

    args = ["env=acrobot", "env.reward_delay=3", "env.max_steps=40", "train.episodes=6", "population=2",
            "shaping=introspective", "agent.backend=torch", "train.compact=false", *QUIET]
    ref, run = tmp_path / "ref", tmp_path / "run"
    train_q_lambda(cfg_factory(*args), str(ref))
    assert train_q_lambda(cfg_factory(*args), str(run), stop_after=70)["stopped_early"]
    train_q_lambda(cfg_factory(*args), str(run))

    def rows(p):
        with open(p / "metrics.csv") as fh:
            return [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(fh)]

    assert rows(run) == rows(ref) and len(rows(ref)) == 12
