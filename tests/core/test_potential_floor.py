"""Where q is zero in the introspective potential (eq. 4 with ``q_floor``): the repulsion of eq. 4
read literally when every return is negative, the floored Φ = ρ max g (q − f) against a hand
computation, queue_min following FILTER merges, env_min's worst returns, and the transform."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from introspective_dqn.config import ConfigError
from introspective_dqn.core.potential import QueuePotential
from introspective_dqn.core.queue import ExperienceQueue
from introspective_dqn.core.similarity import GaussianSimilarity
from introspective_dqn.envs import worst_return

SIGMA = np.array([0.8, 1.5, 0.6])


def g_np(s, t):
    v = (np.asarray(s, dtype=np.float64) - np.asarray(t, dtype=np.float64)) / SIGMA
    return float(np.exp(-0.5 * v @ v))


def brute(queue: ExperienceQueue, obs, action, rho, mode, floor):
    """ρ max g (q − f) (max_product) or ρ g_j (q_j − f), j = argmax g (nearest), member by member."""
    P, B = action.shape
    out = np.zeros((P, B))
    for p in range(P):
        eo, ea, eq, _ = (t.numpy() for t in queue.entries(p))
        f = float(floor[p])
        for b in range(B):
            cands = [(g_np(obs[p, b], eo[i]), float(eq[i]) - f) for i in range(len(ea)) if ea[i] == action[p, b]]
            if not cands:
                continue
            if mode == "max_product":
                out[p, b] = rho[p] * max(g * w for g, w in cands)
            else:
                g, w = max(cands, key=lambda c: c[0])
                out[p, b] = rho[p] * g * w
    return out


def negative_queue():
    """One member, action 0: a good state s_g (q = −1) and a far bad state (q = −100)."""
    queue = ExperienceQueue(8, 3, population=1)
    obs = torch.tensor([[[0.0, 0.0, 0.0], [4.0, 6.0, 3.0]]])
    queue.insert(obs, torch.zeros(1, 2, dtype=torch.long), torch.tensor([[-1.0, -100.0]]))
    s_g, far = torch.zeros(3), torch.tensor([40.0, -40.0, 40.0])
    return queue, torch.stack([s_g, far])[None], torch.zeros(1, 2, dtype=torch.long)


@pytest.mark.parametrize("log_domain", [True, False])
def test_eq4_as_printed_repels_from_the_best_state_when_every_q_is_negative(log_domain):
    queue, x, a = negative_queue()
    pot = QueuePotential(queue, GaussianSimilarity(sigma=torch.tensor(SIGMA)), rho=0.2, log_domain=log_domain)
    at_good, far_away = pot.phi(x, a)[0].tolist()
    # eq. 4's max goes to the far entry at s_g (g·q ≈ −1e-33·100, not −1): Φ(s_g) < Φ(far) = 0
    assert at_good < far_away == 0.0
    assert at_good > -1e-6  # the good entry's own −ρ·1 lost the max


@pytest.mark.parametrize("mode", ["max_product", "nearest"])
@pytest.mark.parametrize("q_floor", ["queue_min", -200.0])
@pytest.mark.parametrize("log_domain", [True, False])
def test_a_floor_makes_the_best_state_the_most_attractive(mode, q_floor, log_domain):
    queue, x, a = negative_queue()
    sim = GaussianSimilarity(sigma=torch.tensor(SIGMA))
    pot = QueuePotential(queue, sim, rho=0.2, mode=mode, q_floor=q_floor, log_domain=log_domain)
    bad = torch.tensor([[[4.0, 6.0, 3.0]]])
    at_good, far_away = pot.phi(x, a)[0].tolist()
    at_bad = float(pot.phi(bad, a[:, :1]))
    f = -100.0 if q_floor == "queue_min" else q_floor
    torch.testing.assert_close(at_good, 0.2 * (-1.0 - f))  # g = 1 at the entry itself
    assert at_good > at_bad >= 0.0 and abs(far_away) < 1e-12
    if q_floor == "queue_min":
        assert at_bad < 1e-6  # the lowest entry weighs 0 (the fast path's log 0 = −inf)


@pytest.mark.parametrize("mode", ["max_product", "nearest"])
@pytest.mark.parametrize("q_floor", ["queue_min", "const", "per_member"])
@pytest.mark.parametrize("log_domain", [True, False])
@pytest.mark.parametrize("max_elements", [1 << 20, 7])
def test_the_floored_potential_matches_a_hand_computation(mode, q_floor, log_domain, max_elements):
    gen = torch.Generator().manual_seed(0)
    P, C, N = 3, 12, 12
    queue = ExperienceQueue(C, 3, population=P)
    n = torch.tensor([12, 5, 0])
    queue.insert(torch.randn(P, N, 3, generator=gen), torch.randint(0, 3, (P, N), generator=gen),
                 -torch.rand(P, N, generator=gen) * 50 - 10, mask=torch.arange(N)[None] < n[:, None])
    floors = {"queue_min": "queue_min", "const": -70.0, "per_member": torch.tensor([-60.0, -5.0, -80.0])}
    rho = torch.tensor([0.2, 0.5, 1.0])
    pot = QueuePotential(queue, GaussianSimilarity(sigma=torch.tensor(SIGMA)), rho=rho, mode=mode,
                         q_floor=floors[q_floor], log_domain=log_domain, max_elements=max_elements)
    f = pot.floor()
    if q_floor == "queue_min":
        lo = [float(queue.entries(p)[2].min()) if int(queue.size[p]) else 0.0 for p in range(P)]
        assert f.tolist() == pytest.approx(lo)
    obs = torch.randn(P, 6, 3, generator=gen) * 0.7
    act = torch.randint(0, 3, (P, 6), generator=gen)
    want = brute(queue, obs.numpy(), act.numpy(), rho.numpy(), mode, f.numpy())
    got = pot.phi(obs, act)
    np.testing.assert_allclose(got.numpy(), want, rtol=2e-5, atol=1e-6)
    rows = torch.tensor([2, 0])
    np.testing.assert_allclose(pot.phi_rows(rows, obs[rows], act[rows]).numpy(), want[[2, 0]], rtol=2e-5, atol=1e-6)
    assert (pot._prepared_fast() is not None) == (log_domain and mode == "max_product"
                                                  and q_floor != "per_member")  # member 1: q < −5, its floor (mixed signs)
    # q_range normalisation: the range of q − f is q's range
    norm = QueuePotential(queue, pot.similarity, rho=rho, mode=mode, q_floor=floors[q_floor],
                          log_domain=log_domain, normalize="q_range")
    span = torch.tensor([float(queue.entries(p)[2].max() - queue.entries(p)[2].min()) if int(queue.size[p]) else 1.0
                         for p in range(P)])
    torch.testing.assert_close(norm.phi(obs, act), got / span[:, None], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("log_domain", [True, False])
def test_queue_min_follows_the_queue_through_filter_merges(log_domain):
    gen = torch.Generator().manual_seed(5)
    P, C, d = 3, 6, 3
    queue = ExperienceQueue(C, d, population=P)
    sim = GaussianSimilarity(sigma=torch.tensor(SIGMA))
    pot = QueuePotential(queue, sim, rho=0.5, q_floor="queue_min", n_actions=2, log_domain=log_domain)
    obs, act = torch.randn(P, 5, d, generator=gen), torch.randint(0, 2, (P, 5), generator=gen)
    phi, trace = pot.phi_traced(obs, act)
    assert not bool(phi.any())  # empty queues
    for step in range(12):
        N = int(torch.randint(1, 5, (1,), generator=gen))
        mask = torch.rand(P, N, generator=gen) < 0.7
        qv = -torch.randint(1, 200, (P, N), generator=gen).float()
        queue.insert(torch.randn(P, N, d, generator=gen), torch.randint(0, 2, (P, N), generator=gen), qv, mask=mask)
        lo = [float(queue.entries(p)[2].min()) if int(queue.size[p]) else 0.0 for p in range(P)]
        assert pot.floor().tolist() == lo  # recomputed at each change (FILTER evicts the lowest)
        want = brute(queue, obs.numpy(), act.numpy(), [0.5] * P, "max_product", lo)
        np.testing.assert_allclose(pot.phi(obs, act).numpy(), want, rtol=2e-5, atol=1e-6)
        rows = torch.tensor([2, 0]) if step % 2 else torch.arange(P)
        got, part = pot.phi_rows_update(rows, obs[rows], act[rows], None if trace is None else trace.rows(rows))
        np.testing.assert_allclose(got.numpy(), want[rows.numpy()], rtol=2e-5, atol=1e-6)
        trace = None if part is None or trace is None else trace.put(rows, part)
        if trace is None and part is not None and rows.numel() == P:
            trace = part


@pytest.mark.parametrize("mode", ["max_product", "nearest"])
@pytest.mark.parametrize("log_domain", [True, False])
def test_no_floor_is_bitwise_eq4(mode, log_domain):
    gen = torch.Generator().manual_seed(2)
    P, N = 2, 9
    queue = ExperienceQueue(16, 3, population=P)
    sim = GaussianSimilarity(sigma=torch.tensor(SIGMA))
    obs, act = torch.randn(P, 7, 3, generator=gen), torch.randint(0, 2, (P, 7), generator=gen)
    for sign in (1.0, -1.0):  # q >= 0 (the fast path where it applies), then mixed signs (the kernel)
        queue.insert(torch.randn(P, N, 3, generator=gen), torch.randint(0, 2, (P, N), generator=gen),
                     sign * torch.rand(P, N, generator=gen) * 20)
        base = QueuePotential(queue, sim, rho=0.2, mode=mode, log_domain=log_domain, n_actions=2)
        none = QueuePotential(queue, sim, rho=0.2, mode=mode, log_domain=log_domain, n_actions=2, q_floor="none")
        assert none.floor() is None
        assert torch.equal(base.phi(obs, act), none.phi(obs, act))
        # a constant floor of 0 is eq. 4 too (env_min on CartPole)
        zero = QueuePotential(queue, sim, rho=0.2, mode=mode, log_domain=log_domain, n_actions=2, q_floor=0.0)
        assert torch.equal(base.phi(obs, act), zero.phi(obs, act))


def test_bad_floors_fail_naming_q_floor():
    queue = ExperienceQueue(4, 3, population=2)
    sim = GaussianSimilarity(sigma=1.0)
    for bad in ("env_min", "lowest", True, float("nan"), torch.zeros(3), [1.0, 2.0]):
        with pytest.raises(ValueError, match="q_floor"):
            QueuePotential(queue, sim, q_floor=bad)


def test_env_min_is_the_worst_discounted_return():
    assert worst_return("cartpole", 1.0, 500) == 0.0
    assert worst_return("cartpole", 0.99, 500) == 0.0
    assert worst_return("mountaincar", 1.0, 200) == -200.0
    assert worst_return("acrobot", 1.0, 500) == -500.0
    assert worst_return("mountaincar", 0.99, 200) == pytest.approx(-(1 - 0.99 ** 200) / 0.01, rel=1e-12)
    assert worst_return("acrobot", 0.99, 500) == pytest.approx(-(1 - 0.99 ** 500) / 0.01, rel=1e-12)
    # per-member γ and time limits: a [P] floor
    got = worst_return("mountaincar", torch.tensor([1.0, 0.99, 0.9], dtype=torch.float64), torch.tensor([200, 200, 50]))
    want = [-200.0, -(1 - 0.99 ** 200) / 0.01, -(1 - 0.9 ** 50) / 0.1]
    assert got.shape == (3,) and got.tolist() == pytest.approx(want, rel=1e-12)
    assert worst_return("cartpole", torch.tensor([1.0, 0.9]), 500).tolist() == [0.0, 0.0]
    with pytest.raises(ConfigError, match="shaping.q_floor=env_min.*mario"):
        worst_return("mario", 0.99, 1000)


def test_make_shaping_passes_the_floor(cfg_factory):
    from introspective_dqn.factories import Members, make_shaping, q_floor_of

    for kind in ("none", "queue_min"):
        cfg = cfg_factory("agent=q_lambda", "shaping=introspective", f"shaping.q_floor={kind}")
        assert q_floor_of(cfg, 0.99) == kind
        assert make_shaping(cfg, 4, 2, 0.99, torch.device("cpu"))[0].q_floor == kind
    cp = cfg_factory("agent=q_lambda", "shaping=introspective", "shaping.q_floor=env_min")
    assert q_floor_of(cp, 0.99) == 0.0  # CartPole, +1 a step
    assert make_shaping(cp, 4, 2, 0.99, torch.device("cpu"))[0].q_floor == 0.0
    assert q_floor_of(cp, torch.tensor([0.99, 0.9]), Members([(cp, 1), (cp, 1)])).tolist() == [0.0, 0.0]
    mario = cfg_factory("env=mario", "agent=q_lambda_mario", "shaping=introspective", "shaping.q_floor=env_min")
    with pytest.raises(ConfigError, match="shaping.q_floor=env_min"):
        q_floor_of(mario, 0.99)


def test_numba_backend_names_q_floor(cfg_factory):
    from introspective_dqn.runners.q_lambda_numba import numba_unsupported

    base = ("agent=q_lambda", "qfunction=tile", "shaping=introspective")
    why = numba_unsupported(cfg_factory(*base, "shaping.q_floor=queue_min"))
    assert why is not None and "shaping.q_floor" in why
    # env_min on CartPole is floor 0, eq. 4 unchanged: whatever the kernels say of q_floor=none
    assert numba_unsupported(cfg_factory(*base, "shaping.q_floor=env_min")) == numba_unsupported(cfg_factory(*base))


def test_the_transform_takes_q_floor_and_its_warning_names_it():
    from torchrl.envs import GymEnv, StepCounter, TransformedEnv

    from introspective_dqn.transforms import IntrospectiveShaping

    with pytest.raises(ValueError, match="q_floor"):
        IntrospectiveShaping(q_floor="env_min")
    for q_floor in ("none", "queue_min", -50.0):
        torch.manual_seed(0)
        sh = IntrospectiveShaping(capacity=1000, rho=0.2, gamma=1.0, q_floor=q_floor)
        env = TransformedEnv(GymEnv("MountainCar-v0"), StepCounter(max_steps=50))
        env.append_transform(sh)
        env.set_seed(0)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            env.rollout(150, break_when_any_done=False)  # 3 episodes of −1 a step
        ours = [w for w in caught if "IntrospectiveShaping" in str(w.message)]
        assert sh.potential.q_floor == q_floor
        obs, act, q, _ = sh.queue.entries(0)
        assert bool((q < 0).all())
        best, worst = int(q.argmax()), int(q.argmin())
        def phi_of(o, a, pot=sh.potential):
            return float(pot.phi(o[None, None], a[None, None]))

        if q_floor == "none":
            assert len(ours) == 1 and "q_floor" in str(ours[0].message) and "mode='nearest'" in str(ours[0].message)
            assert phi_of(obs[worst], act[worst]) > 0.2 * float(q[worst]) + 1.0  # a far entry's product near 0 wins
        else:
            assert ours == [] and f"q_floor={q_floor!r}" in repr(sh)
            f = float(q.min()) if q_floor == "queue_min" else q_floor
            # at least the best entry's own ρ g (q − f), g = 1; 0 far from every entry
            assert phi_of(obs[best], act[best]) >= 0.2 * (float(q[best]) - f) - 1e-5 > 0
            assert phi_of(obs[best] + 1e3, act[best]) == 0.0


@pytest.mark.parametrize("q_floor", ["queue_min", -300.0])
def test_the_embedding_potential_floors_its_cached_keys_too(q_floor):
    import copy

    from introspective_dqn.core.potential import EmbeddingQueuePotential
    from introspective_dqn.core.similarity import EmbeddingSimilarity
    from introspective_dqn.qfunctions.mlp import make_mlp_qnet

    torch.manual_seed(0)
    snap = copy.deepcopy(make_mlp_qnet(4, 2, [16, 8])[0].module).requires_grad_(False)
    q = ExperienceQueue(24, 4, 2)
    pot = EmbeddingQueuePotential(q, EmbeddingSimilarity(snap, bandwidth=0.7), rho=0.5, q_floor=q_floor, n_actions=2)
    x, a = torch.randn(2, 5, 4), torch.randint(0, 2, (2, 5))
    for _ in range(4):  # FILTER merges of −1-a-step-like returns (the cache is updated at the written slots)
        q.insert(torch.randn(2, 10, 4), torch.randint(0, 2, (2, 10)), -torch.randint(1, 200, (2, 10)).float())
        h, hq = snap(x), pot.embeddings()
        g = torch.exp(-torch.cdist(h, hq) ** 2 / (2 * 0.7 ** 2))
        f = q.q.masked_fill(~q.valid, float("inf")).amin(-1) if q_floor == "queue_min" else torch.full((2,), q_floor)
        w = g * (q.q - f[:, None])[:, None, :]
        want = 0.5 * torch.where((q.action[:, None, :] == a[..., None]) & q.valid[:, None, :], w, -torch.inf).amax(-1)
        assert pot._prepared_fast() is not None
        torch.testing.assert_close(pot.phi(x, a), want.clamp(min=0), atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("K", [0, 1, 3, 5, 20])
@pytest.mark.parametrize("gamma", [0.9, 1.0])
def test_env_min_under_a_reward_delay_bounds_every_return_to_go(K, gamma):
    """The lumps of ``env.reward_delay`` (envs/delay.py: the sum paid every K-th step and at the end)
    of −1-a-step episodes of every length L <= T: the lowest return to go from any step is the floor."""
    from introspective_dqn.core.returns import monte_carlo_returns

    T, lowest = 17, 0.0
    for L in range(1, T + 1):
        count = np.arange(1, L + 1)
        pay = (count % max(K, 1) == 0) | (count == L)
        paid, pending = [], 0.0
        for p in pay:
            pending -= 1.0
            paid.append(pending if p else 0.0)
            pending = 0.0 if p else pending
        lowest = min(lowest, float(monte_carlo_returns(torch.tensor(paid, dtype=torch.float64), gamma).min()))
    assert worst_return("mountaincar", gamma, T, K) == pytest.approx(lowest, rel=1e-12)
    per_member = worst_return("acrobot", torch.tensor([gamma, 1.0], dtype=torch.float64), T, torch.tensor([K, 0]))
    assert per_member.tolist() == pytest.approx([lowest, -float(T)], rel=1e-12)
