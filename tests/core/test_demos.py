"""Demonstration file format (docs/demo-format.md): save/load, validation messages, queue seeding."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from introspective_dqn.core.demos import DemoFormatError, Demonstrations, load_demos, save_demos
from introspective_dqn.core.queue import ExperienceQueue

SHIPPED = Path(__file__).resolve().parents[2] / "data" / "demos" / "cartpole_10.npz"


def good_arrays() -> dict:
    return {
        "obs": np.arange(12, dtype=np.float32).reshape(6, 2),
        "action": np.array([0, 1, 1, 0, 2, 1], dtype=np.int64),
        "reward": np.array([1, 0, 2, 1, 1, 3], dtype=np.float32),
        "episode": np.array([0, 0, 0, 1, 2, 2], dtype=np.int64),
        "env_id": np.array("CartPole-v1"),
        "n_actions": np.array(3, dtype=np.int64),
    }


def write(tmp_path: Path, arrays: dict, name: str = "d.npz") -> Path:
    p = tmp_path / name
    with open(p, "wb") as f:
        np.savez(f, **arrays)
    return p


def test_round_trip_and_helpers(tmp_path):
    a = good_arrays()
    p = tmp_path / "demo_file"  # no suffix: written to exactly this path
    save_demos(p, a["obs"], a["action"], a["episode"], "CartPole-v1", 3, reward=a["reward"])
    assert p.exists()
    d = load_demos(p, obs_dim=2, n_actions=3, env_id="CartPole-v1")
    assert isinstance(d, Demonstrations) and d.reward_given
    assert (
        d.obs.dtype == torch.float32
        and d.action.dtype == torch.long
        and d.episode.dtype == torch.long
    )
    assert d.n_episodes == 3
    assert d.episode_lengths().tolist() == [3, 1, 2]
    np.testing.assert_allclose(d.episode_returns().numpy(), [3, 1, 4])
    g = 0.5
    np.testing.assert_allclose(
        d.mc_values(g).numpy(), [1 + g * (0 + g * 2), 0 + g * 2, 2, 1, 1 + g * 3, 3], rtol=1e-6
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.env_id = "x"  # type: ignore[misc]


def test_missing_reward_means_ones(tmp_path):
    a = good_arrays()
    del a["reward"]
    d = load_demos(write(tmp_path, a))
    assert not d.reward_given
    assert d.reward.tolist() == [1.0] * 6
    np.testing.assert_allclose(d.mc_values(1.0).numpy(), [3, 2, 1, 1, 2, 1])


def test_seed_queue_tags_demos():
    a = good_arrays()
    d = Demonstrations(
        obs=torch.from_numpy(a["obs"]),
        action=torch.from_numpy(a["action"]),
        reward=torch.from_numpy(a["reward"]),
        episode=torch.from_numpy(a["episode"]),
        env_id="CartPole-v1",
        n_actions=3,
    )
    queue = ExperienceQueue(4, 2, population=3)
    d.seed_queue(queue, gamma=1.0)
    assert queue.size.tolist() == [4, 4, 4]
    assert queue.fraction_from_demos().tolist() == [1.0, 1.0, 1.0]
    for p in range(3):
        assert sorted(queue.entries(p)[2].tolist()) == [
            2.0,
            3.0,
            3.0,
            4.0,
        ]  # top-4 of MC values [3,2,2,1,4,3]
    with pytest.raises(ValueError, match="obs_dim"):
        d.seed_queue(ExperienceQueue(4, 3), gamma=1.0)


def _mutate(key, value):
    def f(a):
        if value is None:
            del a[key]
        else:
            a[key] = value
        return a

    return f


BAD = [
    ("missing obs", _mutate("obs", None), {}, "field 'obs': missing"),
    ("missing episode", _mutate("episode", None), {}, "field 'episode': missing"),
    ("missing env_id", _mutate("env_id", None), {}, "field 'env_id': missing"),
    ("missing n_actions", _mutate("n_actions", None), {}, "field 'n_actions': missing"),
    (
        "obs int dtype",
        _mutate("obs", np.zeros((6, 2), dtype=np.int64)),
        {},
        "field 'obs': must be a float array",
    ),
    ("obs 1-D", _mutate("obs", np.zeros(6, dtype=np.float32)), {}, "field 'obs': must be 2-D"),
    (
        "obs NaN",
        lambda a: (a["obs"].__setitem__((2, 1), np.nan), a)[1],
        {},
        "field 'obs': contains NaN or inf values (first at step 2)",
    ),
    (
        "obs inf",
        lambda a: (a["obs"].__setitem__((0, 0), np.inf), a)[1],
        {},
        "field 'obs': contains NaN",
    ),
    ("obs_dim", lambda a: a, {"obs_dim": 4}, "field 'obs': has obs_dim 2, expected 4"),
    (
        "action float",
        _mutate("action", np.zeros(6, dtype=np.float32)),
        {},
        "field 'action': must be an integer array",
    ),
    (
        "action length",
        _mutate("action", np.zeros(5, dtype=np.int64)),
        {},
        "field 'action': must have shape (6,)",
    ),
    (
        "action 2-D",
        _mutate("action", np.zeros((6, 1), dtype=np.int64)),
        {},
        "field 'action': must have shape (6,)",
    ),
    (
        "action range",
        _mutate("action", np.array([0, 1, 3, 0, 0, 0])),
        {},
        "field 'action': value 3 at step 2 is outside [0, n_actions=3)",
    ),
    (
        "action negative",
        _mutate("action", np.array([0, -1, 0, 0, 0, 0])),
        {},
        "field 'action': value -1 at step 1",
    ),
    (
        "reward length",
        _mutate("reward", np.ones(4, dtype=np.float32)),
        {},
        "field 'reward': must have shape (6,)",
    ),
    (
        "reward NaN",
        _mutate("reward", np.array([1, np.nan, 1, 1, 1, 1], dtype=np.float32)),
        {},
        "field 'reward': contains NaN",
    ),
    (
        "episode start",
        _mutate("episode", np.array([1, 1, 1, 2, 3, 3])),
        {},
        "field 'episode': must start at 0, starts at 1",
    ),
    (
        "episode decreasing",
        _mutate("episode", np.array([0, 1, 0, 1, 2, 2])),
        {},
        "field 'episode': must be non-decreasing in steps of 0 or 1, goes 1 -> 0 at step 2",
    ),
    ("episode jump", _mutate("episode", np.array([0, 0, 2, 2, 3, 3])), {}, "goes 0 -> 2 at step 2"),
    (
        "episode float",
        _mutate("episode", np.zeros(6, dtype=np.float32)),
        {},
        "field 'episode': must be an integer array",
    ),
    ("env_id not str", _mutate("env_id", np.array(3)), {}, "field 'env_id': must be a 0-d string"),
    (
        "env_id wrong",
        lambda a: a,
        {"env_id": "MountainCar-v0"},
        "field 'env_id': is 'CartPole-v1', expected 'MountainCar-v0'",
    ),
    ("n_actions wrong", lambda a: a, {"n_actions": 2}, "field 'n_actions': is 3, expected 2"),
    (
        "n_actions array",
        _mutate("n_actions", np.array([3])),
        {},
        "field 'n_actions': must be a 0-d integer",
    ),
]


@pytest.mark.parametrize(("label", "mutate", "kwargs", "message"), BAD, ids=[b[0] for b in BAD])
def test_loader_rejects(tmp_path, label, mutate, kwargs, message):
    p = write(tmp_path, mutate(good_arrays()))
    with pytest.raises(DemoFormatError) as info:
        load_demos(p, **kwargs)
    text = str(info.value)
    assert text.startswith(f"{p}: field '")
    assert message in text
    assert "\n" not in text


def test_loader_rejects_non_npz_and_missing(tmp_path):
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"this is not a zip archive \x00\x01\x02" * 10)
    with pytest.raises(DemoFormatError, match=r"garbage.npz: field 'file': is not an .npz archive"):
        load_demos(garbage)
    npy = tmp_path / "single.npy"
    np.save(npy, np.zeros(3))
    with pytest.raises(DemoFormatError, match="field 'file': is not an .npz archive"):
        load_demos(npy)
    with pytest.raises(DemoFormatError, match="field 'file': does not exist"):
        load_demos(tmp_path / "nope.npz")
    good = write(tmp_path, good_arrays(), "good.npz")
    corrupt = tmp_path / "corrupt.npz"
    raw = bytearray(good.read_bytes())
    mid = len(raw) // 3
    raw[mid : mid + 64] = b"\xff" * 64
    corrupt.write_bytes(bytes(raw))
    with pytest.raises(DemoFormatError) as info:
        load_demos(corrupt)
    assert str(info.value).startswith(f"{corrupt}: field '") and "\n" not in str(info.value)
    assert len(str(info.value)) < len(str(corrupt)) + 200
    obj = tmp_path / "obj.npz"
    a = good_arrays()
    a["obs"] = np.array([None] * 6, dtype=object)
    with open(obj, "wb") as f:
        np.savez(f, **a)
    with pytest.raises(DemoFormatError, match="field 'obs': cannot be read"):
        load_demos(obj)


def test_save_validates_before_writing(tmp_path):
    a = good_arrays()
    p = tmp_path / "bad.npz"
    with pytest.raises(DemoFormatError, match="field 'action'"):
        save_demos(p, a["obs"], np.array([0, 1, 5, 0, 0, 0]), a["episode"], "CartPole-v1", 3)
    assert not p.exists()


def test_shipped_cartpole_demos():
    d = load_demos(SHIPPED, obs_dim=4, n_actions=2, env_id="CartPole-v1")
    assert d.n_episodes == 10
    lengths = d.episode_lengths()
    assert ((lengths >= 450) & (lengths <= 700)).all(), lengths.tolist()
    assert d.obs.dtype == torch.float32
    assert (d.reward == 1).all()
    # every demo ends by failing, so q at its first step is the episode length (gamma = 1)
    starts = torch.cumsum(lengths, 0) - lengths
    assert torch.equal(d.mc_values(1.0)[starts], lengths.float())
    # ...and really fails: from each episode's last stored state, its last action terminates
    env = gym.make("CartPole-v1").unwrapped
    ends = (torch.cumsum(lengths, 0) - 1).tolist()
    for e in ends:
        env.reset(seed=0)
        env.state = d.obs[e].double().numpy()
        assert env.step(int(d.action[e]))[2], f"episode ending at step {e} does not terminate"
        env.reset(seed=0)
        env.state = d.obs[e - 1].double().numpy()
        assert not env.step(int(d.action[e - 1]))[2]
    env.close()
    with np.load(SHIPPED) as raw:
        assert raw["obs"].dtype == np.float32 and raw["action"].dtype == np.int64
        assert raw["episode"].dtype == np.int64 and raw["n_actions"].dtype == np.int64
        assert raw["env_id"].shape == () and str(raw["env_id"]) == "CartPole-v1"


def spiky_demos(n_episodes=6, seed=0):
    """Synthetic demos with long episodes and ±2^60 reward spikes (float64 sums round, so γ = 1's
    cumulative sum and the doubling scan differ), two actions."""
    rng = np.random.default_rng(seed)
    lengths = rng.integers(20, 200, n_episodes)
    N = int(lengths.sum())
    spike = np.where(rng.random(N) < 0.5, 2.0**60, -(2.0**60))
    return Demonstrations(
        obs=torch.from_numpy(rng.normal(size=(N, 2)).astype(np.float32)),
        action=torch.from_numpy(rng.integers(0, 2, N)),
        reward=torch.from_numpy(np.where(rng.random(N) < 0.1, spike, rng.random(N)).astype(np.float32)),
        episode=torch.from_numpy(np.repeat(np.arange(n_episodes), lengths)),
        env_id="CartPole-v1",
        n_actions=2,
    )


def test_seed_queue_subset_of_members_with_their_own_gamma():
    """Demos offered to some members only, each with its own γ: every member's queue is slot by slot
    the queue of a one-member run with its float γ, with demos (members 0, 2, 3) or without (1);
    and stays so after the members' own episodes are FILTERed in (IntrospectionRecorder, per-member γ)."""
    from introspective_dqn.core.shaping import IntrospectionRecorder

    d = spiky_demos()
    gammas = [1.0, 0.9, 1.0, 0.5]
    with_demos = [True, False, True, True]
    P, C = len(gammas), 300  # fewer slots than demo steps: FILTER rejects some
    big = ExperienceQueue(C, 2, population=P)
    d.seed_queue(big, torch.tensor(gammas, dtype=torch.float64), members=torch.tensor(with_demos))
    ones = [ExperienceQueue(C, 2, population=1) for _ in range(P)]
    for k in range(P):
        if with_demos[k]:
            d.seed_queue(ones[k], gammas[k])
    assert big.size.tolist() == [C, 0, C, C] and big.fraction_from_demos().tolist() == [1.0, 0.0, 1.0, 1.0]

    def same(k):
        for name in ("obs", "action", "q", "valid", "source"):
            assert torch.equal(getattr(big, name)[k], getattr(ones[k], name)[0]), (k, name)

    for k in range(P):
        same(k)
    rec = IntrospectionRecorder(big, torch.tensor(gammas, dtype=torch.float64), max_len=8)
    recs = [IntrospectionRecorder(ones[k], gammas[k], max_len=8) for k in range(P)]
    rng = np.random.default_rng(3)
    for _ in range(400):
        obs = torch.from_numpy(rng.normal(size=(P, 2)).astype(np.float32))
        act = torch.from_numpy(rng.integers(0, 2, P))
        rew = torch.from_numpy((rng.random(P) * 3e18).astype(np.float32))
        done = torch.from_numpy(rng.random(P) < 0.05)
        rec.record(obs, act, rew)
        rec.end_episodes(done)
        for k in range(P):
            recs[k].record(obs[k:k + 1], act[k:k + 1], rew[k:k + 1])
            recs[k].end_episodes(done[k:k + 1])
    for k in range(P):
        same(k)
    assert 0 < big.size[1] and (big.fraction_from_demos()[[0, 2, 3]] < 1).all()


def test_member_mc_values_are_each_gammas_mc_values():
    d = spiky_demos(seed=1)
    gammas = [0.99, 1.0, 0.5, 0.99, 1.0]
    q = d.member_mc_values(torch.tensor(gammas, dtype=torch.float64))
    for k, g in enumerate(gammas):
        assert torch.equal(q[k], d.mc_values(g)), k


def test_seed_queue_argument_errors():
    d = spiky_demos()
    queue = ExperienceQueue(10, 2, population=3)
    with pytest.raises(ValueError, match=r"\[P=3\]"):
        d.seed_queue(queue, [0.9, 1.0])
    with pytest.raises(ValueError, match="float64"):
        d.seed_queue(queue, torch.tensor([0.9, 1.0, 0.5]))
    with pytest.raises(ValueError, match="members must be a bool mask"):
        d.seed_queue(queue, 1.0, members=torch.tensor([0, 2]))
