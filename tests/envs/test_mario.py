"""Tests of the Super Mario Bros 27-feature env on level 1-1, frame skip 4.

Each scenario is a fixed action script on the (deterministic) NES; every claim is checked
both on the features and on the raw RAM (see /work/shared/notes/mario-ram.md).
"""

from __future__ import annotations

import os

import numpy as np
import pytest

pytest.importorskip(
    "gym_super_mario_bros",
    reason="gym-super-mario-bros / nes-py not installed: run scripts/install_mario.sh <python>",
)
pytest.importorskip("nes_py._native", reason="nes-py's native emulator extension cannot be imported")

import gymnasium  # noqa: E402

import introspective_dqn  # noqa: E402,F401  (registers the Gymnasium id)
from introspective_dqn.envs import mario_features as mf  # noqa: E402
from introspective_dqn.envs.mario import (  # noqa: E402
    ACTION_BYTES,
    ACTION_NAMES,
    ENV_ID,
    MarioFeaturesEnv,
    make_mario_vector_env,
)

NOOP, B, A, AB, RIGHT, RIGHT_B, RIGHT_A, RIGHT_AB = range(8)
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DEMO_PATH = os.path.join(REPO, "data", "demos", "mario_1-1_20.npz")


@pytest.fixture(scope="module")
def env():
    e = MarioFeaturesEnv(world=1, stage=1, frame_skip=4)
    yield e
    e.close()


def f(obs, name):
    return obs[mf.FEATURE_NAMES.index(name)]


def ram_enemies(ram):
    """Raw RAM: (type, x, y) of active slots (notes' addresses)."""
    return [
        (int(ram[0x16 + i]), int(ram[0x6E + i]) * 256 + int(ram[0x87 + i]), int(ram[0xCF + i]))
        for i in range(5)
        if ram[0x0F + i]
    ]


def ram_score(ram):
    return int("".join(str(int(d)) for d in ram[0x7DD:0x7E3])) * 10


def ram_x(ram):
    return int(ram[0x6D]) * 256 + int(ram[0x86])


def run(env, actions):
    """Step the script; return lists of (obs, reward, terminated, info) after each step."""
    out = []
    for a in actions:
        o, r, te, tr, info = env.step(a)
        out.append((o, r, te, info))
        if te or tr:
            break
    return out


# ---------------------------------------------------------------- static facts
def test_spaces_and_names(env):
    assert env.action_space.n == 12
    assert ACTION_NAMES[4] == "right" and ACTION_NAMES[2] == "A" and ACTION_NAMES[0] == "NOOP"
    assert ACTION_BYTES[4] == 0x80 and ACTION_BYTES[2] == 0x01 and ACTION_BYTES[1] == 0x02
    assert ACTION_BYTES[11] == 0x40 | 0x01 | 0x02
    assert env.action_names == ACTION_NAMES
    assert len(env.feature_names) == 27
    assert env.observation_space.dtype == np.float32 and env.observation_space.shape == (27,)
    assert np.array_equal(env.observation_space.low, env.feature_low.astype(np.float32))
    assert np.array_equal(env.observation_space.high, env.feature_high.astype(np.float32))
    assert env.feature_low[mf.I_DX] == -10 and env.feature_high[mf.I_DX] == 11


def test_start_state_and_info(env):
    obs, info = env.reset(seed=0)
    ram = env.ram
    assert env.observation_space.contains(obs)
    assert np.array_equal(obs, np.round(obs))
    # notes: standing on 1-1's ground at y=176, x=40, ground rows 11-12
    assert ram[0xCE] == 176 and ram[0x1D] == 0 and info["x_pos"] == 40 == ram_x(ram)
    assert mf.mario_cell(ram) == (3, 10)
    assert mf.SOLID_TILE[mf.tile_at(ram, 3, 11)] and mf.SOLID_TILE[mf.tile_at(ram, 3, 12)]
    assert f(obs, "on_ground") == 1 and f(obs, "can_jump") == 1 and f(obs, "can_shoot") == 0
    # flat ground in front: only the "ground in front" cell is solid; no enemy: 11, 11
    assert obs[mf.I_OBSTACLE : mf.I_OBSTACLE + 4].tolist() == [0, 0, 0, 1]
    assert f(obs, "closest_enemy_dx") == 11 and f(obs, "closest_enemy_dy") == 11
    for k in ("x_pos", "score", "coins", "flag_get", "world", "stage"):
        assert k in info
    assert (info["world"], info["stage"], info["score"], info["coins"], info["flag_get"]) == (1, 1, 0, 0, False)
    assert info["score"] == env._nes._score  # package's reading of the BCD score agrees


# ---------------------------------------------------------------- scenarios
def test_goomba_approach(env):
    env.reset(seed=0)
    seen_at, dxs, mid_e, near_e = None, [], False, False
    for t, (o, _r, te, info) in enumerate(run(env, [RIGHT] * 45)):
        dx, dy = f(o, "closest_enemy_dx"), f(o, "closest_enemy_dy")
        if dx != 11:
            if seen_at is None:
                seen_at = t
                # raw RAM: a Goomba (type 6) is on the ground ahead of Mario
                types = [e for e in ram_enemies(env.ram) if e[0] == 6]
                assert types and types[0][2] == 184 and types[0][1] > info["x_pos"]
                assert 0 < dx <= 10 and dy == 0
            dxs.append(dx)
            mid_e |= bool(f(o, "enemy_mid_E"))
            if f(o, "enemy_near_E"):
                assert mid_e, "near-E fired before mid-E"
                near_e = True
        if te:
            break
    assert seen_at is not None and seen_at <= 30, seen_at
    assert dxs[0] >= 8
    assert all(b <= a for a, b in zip(dxs, dxs[1:], strict=False)), dxs  # it closes in
    assert mid_e and near_e


def test_jump_clears_and_restores_ground_flags(env):
    env.reset(seed=0)
    run(env, [RIGHT] * 3)
    o, *_ = env.step(RIGHT_A)
    assert f(o, "on_ground") == 0 and f(o, "can_jump") == 0
    assert env.ram[0x1D] != 0 and f(o, "dir_y") == 1  # airborne, moving up
    landed = None
    for t in range(40):
        o, *_ = env.step(RIGHT)  # A released
        if f(o, "on_ground") == 1:
            landed = t
            break
        assert f(o, "can_jump") == 0
    assert landed is not None and landed > 2
    assert f(o, "can_jump") == 1 and env.ram[0x1D] == 0
    # holding A on landing keeps can_jump at 0 (a new press is needed)
    env.reset(seed=0)
    out = run(env, [RIGHT_A] * 30)
    grounded = [o for o, *_ in out[3:] if f(o, "on_ground") == 1]
    assert grounded and all(f(o, "can_jump") == 0 for o in grounded)


# Hop over the first Goomba without touching it (found by a search over jump times).
SKIP_GOOMBA = [RIGHT] * 33 + [RIGHT_A] * 4


def test_first_pipe_is_an_obstacle(env):
    env.reset(seed=0)
    out = run(env, SKIP_GOOMBA + [RIGHT] * 40)
    assert not out[-1][2], "died before the pipe"
    o, r, te, info = out[-1]
    xs = [i["x_pos"] for *_, i in out[-6:]]
    assert len(set(xs)) == 1, xs  # walking right stalls at the pipe
    assert o[mf.I_OBSTACLE : mf.I_OBSTACLE + 4].tolist() == [0, 1, 1, 1]
    # raw RAM: the column right of Mario's holds solid tiles at his row and the one above
    col, row = mf.mario_cell(env.ram)
    assert mf.SOLID_TILE[mf.tile_at(env.ram, col + 1, row)] and mf.SOLID_TILE[mf.tile_at(env.ram, col + 1, row - 1)]
    assert not mf.SOLID_TILE[mf.tile_at(env.ram, col + 1, row - 2)]
    assert col + 1 == 28  # 1-1's first pipe


def test_first_question_block_gives_points():
    env = MarioFeaturesEnv(reward_weights={"score": 1.0})
    try:
        env.reset(seed=0)
        out = run(env, [RIGHT] * 31 + [RIGHT_A] * 6 + [RIGHT] * 4)
        coin_steps = [(r, i) for o, r, te, i in out if i["events"]["coin"] == 1]
        assert len(coin_steps) == 1
        r, info = coin_steps[0]
        assert info["events"]["score"] == 200 and info["coins"] == 1
        assert info["score"] == 200 == ram_score(env.ram)
        w = env.reward_weights
        assert r == pytest.approx(w.coin + 200 + w.distance * info["events"]["distance"])
    finally:
        env.close()


def _check_episode_sum(env, actions, expect_kill):
    obs, info0 = env.reset(seed=0)
    total, kills = 0.0, 0
    out = run(env, actions)
    for _o, r, _te, info in out:
        total += r
        kills += info["events"]["kill"]
    info = out[-1][3]
    w = env.reward_weights
    dx = ram_x(env.ram) - info0["x_pos"]
    dscore = ram_score(env.ram) - info0["score"]
    dcoins = int(env.ram[0x7ED]) * 10 + int(env.ram[0x7EE]) - info0["coins"]
    died = info["end_reason"] in ("death", "time")
    expected = (w.distance * dx + w.score * dscore + w.coin * dcoins + w.death * died
                + (w.kill + w.kill_by_stomp) * kills)
    assert total == pytest.approx(expected)
    assert total == pytest.approx(info["episode_return"])
    assert kills == expect_kill
    return dx, dscore, died


def test_reward_sum_matches_ram_deltas():
    # stomp the first Goomba (+100 game points), then run right into the next enemies
    script = [RIGHT] * 28 + [RIGHT_A] * 4 + [RIGHT] * 200
    e1 = MarioFeaturesEnv(reward_weights={"score": 1.0, "distance": 1.0})
    e2 = MarioFeaturesEnv()  # default (Mario AI) weights
    try:
        dx, dscore, died = _check_episode_sum(e1, script, expect_kill=1)
        assert dx > 300 and dscore >= 100
        _check_episode_sum(e2, script, expect_kill=1)
    finally:
        e1.close()
        e2.close()


def test_death_terminates_with_penalty(env):
    env.reset(seed=0)
    out = run(env, [RIGHT] * 60)
    o, r, te, info = out[-1]
    assert te and info["end_reason"] == "death" and info["events"]["death"] == 1
    assert env.ram[0x0E] == 0x0B  # dying (notes: 11)
    assert r == pytest.approx(env.reward_weights.death + info["events"]["distance"])
    # stepping again after the end: no emulation, same obs, zero reward
    o2, r2, te2, tr2, _ = env.step(RIGHT)
    assert te2 and r2 == 0.0 and np.array_equal(o, o2)


def test_max_steps_truncates():
    e = MarioFeaturesEnv(max_steps=5)
    try:
        e.reset(seed=0)
        for _t in range(5):
            o, r, te, tr, info = e.step(NOOP)
        assert tr and not te and info["end_reason"] == "max_steps"
    finally:
        e.close()


def test_check_env():
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make(ENV_ID, world=1, stage=1, frame_skip=4)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


def test_determinism_same_seed_same_actions():
    rng = np.random.default_rng(123)
    actions = rng.integers(0, 12, size=150).tolist()
    runs = []
    for _ in range(2):
        e = MarioFeaturesEnv(noop_max=5)
        o, _ = e.reset(seed=7)
        obs, rews = [o], []
        for a in actions:
            o, r, te, tr, _ = e.step(a)
            obs.append(o)
            rews.append(r)
            if te or tr:
                break
        e.close()
        runs.append((np.array(obs), np.array(rews)))
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])


def test_vector_env_autoreset_disabled():
    venv = make_mario_vector_env(2, seeds=[0, 1], mode="sync")
    try:
        obs, info = venv.reset()
        assert obs.shape == (2, 27) and obs.dtype == np.float32
        # member 0 walks into the Goomba, member 1 waits
        done_at = None
        for t in range(60):
            obs, r, te, tr, info = venv.step(np.array([RIGHT, NOOP]))
            if te[0]:
                done_at = t
                break
        assert done_at is not None and not te[1]
        with pytest.raises(AssertionError):  # gymnasium refuses to step an un-reset member
            venv.step(np.array([RIGHT, NOOP]))
        obs3, info3 = venv.reset(options={"reset_mask": np.array([True, False])})
        assert info3["x_pos"][0] == 40
        total = 0.0
        for _ in range(3):
            o4, r4, te4, *_ = venv.step(np.array([RIGHT, NOOP]))
            assert not te4.any()
            total += r4[0]
        assert total > 0
    finally:
        venv.close()


# ---------------------------------------------------------------- demonstrations
def test_demo_file():
    assert os.path.exists(DEMO_PATH), "run scripts/make_mario_demos.py"
    d = np.load(DEMO_PATH)
    assert d["obs"].dtype == np.float32 and d["obs"].shape[1] == 27
    assert d["action"].dtype == np.int64 and d["episode"].dtype == np.int64
    assert d["reward"].dtype == np.float32
    assert str(d["env_id"]) == ENV_ID and int(d["n_actions"]) == 12
    ep = d["episode"]
    assert ep[0] == 0 and set(np.diff(ep).tolist()) <= {0, 1} and ep[-1] == 19
    scores = np.bincount(ep, weights=d["reward"].astype(np.float64))
    assert len(scores) == 20 and scores.min() >= 400 and scores.max() <= 650, scores
    low = np.array(mf.feature_bounds()[0]) <= d["obs"]
    assert low.all() and (d["obs"] <= mf.feature_bounds()[1]).all()
    try:
        from introspective_dqn.core.demos import load_demos
    except ImportError:
        pass
    else:
        demos = load_demos(DEMO_PATH, obs_dim=27, n_actions=12, env_id=ENV_ID)
        assert demos.n_episodes == 20
        assert np.allclose(demos.episode_returns().numpy(), scores)
    # replaying episode 0's actions reproduces its observations and rewards exactly
    e = MarioFeaturesEnv()
    try:
        o, _ = e.reset(seed=0)
        sel = ep == 0
        obs_rec, act, rew = d["obs"][sel], d["action"][sel], d["reward"][sel]
        for t, a in enumerate(act):
            assert np.array_equal(o, obs_rec[t]), t
            o, r, te, tr, _ = e.step(int(a))
            assert r == pytest.approx(float(rew[t]))
        assert te  # ends in an end state
    finally:
        e.close()
