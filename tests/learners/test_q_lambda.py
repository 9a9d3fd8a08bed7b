"""Watkins Q(λ) (Alg. 1 line 13): hand-computed updates and a dense-trace reference."""

import numpy as np
import pytest
import torch

from introspective_dqn.learners.q_lambda import WatkinsQLambda, epsilon_greedy, trace_length
from introspective_dqn.qfunctions.tile import LinearQ, OneHotCoder, TileCoder


def chain_learner(w0, gamma=0.9, lam=0.5, alpha=0.5):
    coder = OneHotCoder([0], [2])  # three states, one active feature each
    q = LinearQ(coder, n_actions=2, population=1)
    q.weight.data[0] = torch.tensor(w0)
    return WatkinsQLambda(q, gamma, lam, alpha, epsilon=0.0, seeds=torch.tensor([0]),
                          trace_threshold=0.0, max_trace_len=16)


def step(agent, s, a, r, s_next, term=False, cut=False):
    q = agent.qfn
    rows = q.features(torch.tensor([[float(s)]]))
    q_next = q.values(q.features(torch.tensor([[float(s_next)]])))
    if term:
        q_next = torch.full_like(q_next, 100.0)  # must be ignored at a terminal step
    return agent.update(rows, torch.tensor([a]), torch.tensor([float(r)]), q_next,
                        torch.tensor([term]), torch.tensor([cut])).item()


def test_hand_computed_three_state_chain():
    # weights w[s, a]; γ=0.9, λ=0.5 (γλ=0.45), α=0.5, one active feature per state
    agent = chain_learner([[0.0, 0.5], [0.2, 0.0], [1.0, 0.0]])
    w = agent.qfn.weight[0]
    # step 0: (s0,a1) r=0 → s1, Q(s1)=[.2,0]; δ = .9*.2 - .5 = -.32; w[0,1] = .5 - .16
    assert step(agent, 0, 1, 0, 1) == pytest.approx(-0.32)
    assert w[0, 1].item() == pytest.approx(0.34)
    # step 1: (s1,a0) r=1 → s2, Q(s2)=[1,0]; δ = 1 + .9 - .2 = 1.7; traces (s0,a1)=.45, (s1,a0)=1;
    # the next action is exploratory, so the trace is cut after this update
    assert step(agent, 1, 0, 1, 2, cut=True) == pytest.approx(1.7)
    assert w[1, 0].item() == pytest.approx(0.2 + 0.85)
    assert w[0, 1].item() == pytest.approx(0.34 + 0.5 * 1.7 * 0.45)  # 0.7225
    # step 2: (s2,a1) r=0 → s0, Q(s0)=[0,.7225]; δ = .9*.7225 = .65025; after the cut only (s2,a1) learns
    assert step(agent, 2, 1, 0, 0) == pytest.approx(0.65025)
    assert w[2, 1].item() == pytest.approx(0.325125)
    assert w[0, 1].item() == pytest.approx(0.7225)
    # step 3: (s0,a1) r=0 → s1, Q(s1)=[1.05,0]; δ = .945 - .7225 = .2225; traces (s2,a1)=.45, (s0,a1)=1
    assert step(agent, 0, 1, 0, 1) == pytest.approx(0.2225)
    assert w[0, 1].item() == pytest.approx(0.83375)
    assert w[2, 1].item() == pytest.approx(0.325125 + 0.5 * 0.2225 * 0.45)  # 0.3751875
    # step 4: (s1,a0) r=-1, terminal: no bootstrap; δ = -1 - 1.05 = -2.05;
    # traces (s2,a1)=.2025, (s0,a1)=.45, (s1,a0)=1; the episode end cuts them
    assert step(agent, 1, 0, -1, 2, term=True, cut=True) == pytest.approx(-2.05)
    assert w[1, 0].item() == pytest.approx(0.025)
    assert w[0, 1].item() == pytest.approx(0.3725)
    assert w[2, 1].item() == pytest.approx(0.167625)
    # step 5 (new episode): (s0,a1) r=0 → s0; δ = .9*.3725 - .3725 = -.03725
    assert step(agent, 0, 1, 0, 0) == pytest.approx(-0.03725)
    assert w[0, 1].item() == pytest.approx(0.353875)
    # step 6: (s0,a1) again, r=1 → s1, truncated (not terminal: bootstraps on Q(s1)=[.025,0]);
    # δ = 1 + .0225 - .353875; the replacing trace of (s0,a1) is 1, not 1 + .45
    assert step(agent, 0, 1, 1, 1, cut=True) == pytest.approx(0.668625)
    assert w[0, 1].item() == pytest.approx(0.353875 + 0.5 * 0.668625)
    # step 7: (s2,a1) r=0 → s2, Q(s2)=[1,.167625]; δ = .9 - .167625
    assert step(agent, 2, 1, 0, 2) == pytest.approx(0.732375)
    assert w[2, 1].item() == pytest.approx(0.5338125)
    # step 8: (s2,a0) r=0 → s1; δ = .9*.025 - 1 = -.9775; (s2,a1)'s trace is cleared
    # (Singh & Sutton's replacing traces), so w[2,1] must not move
    assert step(agent, 2, 0, 0, 1) == pytest.approx(-0.9775)
    assert w[2, 0].item() == pytest.approx(0.51125)
    assert w[2, 1].item() == pytest.approx(0.5338125)


def dense_reference(features, actions, rewards, terms, cuts, n_features, n_actions, gamma, lam, alpha):
    """Textbook Watkins Q(λ), dense replacing traces with clearing (Sutton & Barto 1998, Fig. 8.8 style)."""
    w = np.zeros((n_features, n_actions))
    e = np.zeros_like(w)
    T = features.shape[1]
    deltas = []
    for t in range(len(actions) - 1):
        f, a, f2 = features[t], actions[t], features[t + 1]
        q_next = w[f2].sum(0)
        delta = rewards[t] + (0.0 if terms[t] else gamma * q_next.max()) - w[f, a].sum()
        e[f, :] = 0.0
        e[f, a] = 1.0
        w += alpha / T * delta * e
        e = np.zeros_like(e) if cuts[t] else gamma * lam * e
        deltas.append(delta)
    return w, np.array(deltas)


@pytest.mark.parametrize("threshold,tol", [(0.0, 1e-5), (1e-3, 2e-2)])
def test_truncated_trace_matches_dense_reference(threshold, tol):
    rng = np.random.default_rng(0)
    P, n_steps, gamma, lam, alpha = 3, 60, 0.95, 0.9, 0.3
    coder = TileCoder([0.0, 0.0], [1.0, 1.0], n_tilings=4, bins=3)
    q = LinearQ(coder, n_actions=3, population=P)
    agent = WatkinsQLambda(q, gamma, lam, alpha, 0.1, torch.arange(P), trace_threshold=threshold,
                           max_trace_len=64)
    # a random walk that revisits tiles, with random terminals and Watkins cuts
    obs = np.clip(np.cumsum(rng.normal(0, 0.15, size=(P, n_steps + 1, 2)), 1) % 1.0, 0, 1).astype(np.float32)
    actions = rng.integers(0, 3, size=(P, n_steps + 1))
    rewards = rng.normal(size=(P, n_steps)).astype(np.float32)
    terms = rng.random((P, n_steps)) < 0.05
    cuts = terms | (rng.random((P, n_steps)) < 0.1)
    feats = coder(torch.from_numpy(obs)).numpy()  # per-member local indices
    for t in range(n_steps):
        rows = q.features(torch.from_numpy(obs[:, t]))
        q_next = q.values(q.features(torch.from_numpy(obs[:, t + 1])))
        agent.update(rows, torch.from_numpy(actions[:, t]), torch.from_numpy(rewards[:, t]), q_next,
                     torch.from_numpy(terms[:, t]), torch.from_numpy(cuts[:, t]))
    for p in range(P):
        w_ref, _ = dense_reference(feats[p], actions[p], rewards[p], terms[p], cuts[p],
                                   coder.n_features, 3, gamma, lam, alpha)
        np.testing.assert_allclose(q.weight[p].numpy(), w_ref, atol=tol, rtol=0)


def test_trace_length_bound():
    """K is the smallest integer with (γλ)^K < threshold, capped at max_len: checked on a grid of
    γλ and thresholds against the definition (an off-by-one in the code fails here)."""
    import numpy as np

    for gl in np.linspace(0.05, 0.95, 19):
        for th in (1e-1, 1e-2, 1e-4, 1e-6):
            k = trace_length(float(gl), th, 10_000)
            assert gl**k < th <= gl ** (k - 1) or (k == 1 and gl < th), (gl, th, k)
            assert trace_length(float(gl), th, 3) == min(k, 3)
    assert trace_length(1.0, 1e-4, 64) == 64  # no decay: the cap
    assert trace_length(0.5, 0.0, 64) == 64  # no threshold: the cap
    assert trace_length(0.0, 1e-4, 64) == 1


def test_epsilon_greedy_ties_and_exploration_flag():
    q = torch.tensor([[1.0, 1.0, 0.0], [0.0, 2.0, 1.0], [3.0, 3.0, 3.0]])
    tie_u = torch.tensor([[1.2, 1.9, 1.99], [1.9, 1.1, 1.5], [1.1, 1.2, 1.3]])
    a, expl = epsilon_greedy(q, torch.tensor([False, True, False]), torch.tensor([0, 2, 0]), tie_u)
    assert a.tolist() == [1, 2, 2]  # ties broken by tie_u; member 1 explores to action 2
    assert expl.tolist() == [False, True, False]
    # a random action that happens to be greedy is not exploratory (no cut)
    a, expl = epsilon_greedy(q, torch.tensor([True, True, True]), torch.tensor([0, 1, 1]), tie_u)
    assert expl.tolist() == [False, False, False]


def test_act_is_independent_of_population():
    """Every member of a population of 5 acts exactly as a population of 1 with its seed, for both
    random-number purposes, over 600 steps of random Q values with frequent ties (so exploration,
    greedy choice and tie-breaking all matter), across the 256-step chunk boundaries."""
    from introspective_dqn.core.rng import Purpose

    coder = OneHotCoder([0], [4])
    big = WatkinsQLambda(LinearQ(coder, 3, 5), 1.0, 0.5, 0.1, 0.3, torch.arange(10, 15))
    smalls = [WatkinsQLambda(LinearQ(coder, 3, 1), 1.0, 0.5, 0.1, 0.3, torch.tensor([10 + k])) for k in range(5)]
    gen = torch.Generator().manual_seed(0)
    seen, explored = set(), 0
    for _ in range(600):
        for purpose in (Purpose.NEXT_ACTION, Purpose.RESET_ACTION):
            q = torch.randint(0, 2, (5, 3), generator=gen).float()  # many ties
            a_big, x_big = big.act(q, purpose=purpose)
            for k, small in enumerate(smalls):
                a_small, x_small = small.act(q[k:k + 1], purpose=purpose)
                assert (a_big[k], x_big[k]) == (a_small[0], x_small[0])
            seen.update(a_big.tolist())
            explored += int(x_big.sum())
        big.t += 1
        for small in smalls:
            small.t += 1
    assert seen == {0, 1, 2} and 0 < explored < 600 * 2 * 5


# ------------------------------------------------------------------ per-member hyperparameters
MIXED = {  # five members, each its own γ, λ, α, ε; the trace lengths K_k differ (λ = 0 gives K = 1)
    "gamma": [1.0, 0.95, 0.9, 0.99, 1.0],
    "lam": [0.9, 0.5, 0.0, 0.8, 0.3],
    "alpha": [0.1, 0.5, 0.2, 0.3, 0.05],
    "epsilon": [0.05, 0.3, 0.0, 0.1, 0.6],
}


def drive(agents, obs, rewards, terms, n_steps):
    """Run learners over the same per-member observation stream with their own ε-greedy actions;
    returns per-step (action, exploratory, δ) of each learner, one [P_i] row per step."""
    hist = [[] for _ in agents]
    acts = []
    for i, ag in enumerate(agents):
        rows = ag.qfn.features(obs[i][:, 0])
        acts.append(ag.act(ag.qfn.values(rows))[0])
    for t in range(n_steps):
        for i, ag in enumerate(agents):
            q = ag.qfn
            rows = q.features(obs[i][:, t])
            q_next = q.values(q.features(obs[i][:, t + 1]))
            a_next, explo = ag.act(q_next)
            cut = explo | terms[i][:, t]
            delta = ag.update(rows, acts[i], rewards[i][:, t], q_next, terms[i][:, t], cut)
            hist[i].append((acts[i].clone(), explo.clone(), delta.clone()))
            acts[i] = a_next
    return hist


@pytest.mark.parametrize("hash_size", [None, 7])
def test_per_member_hyperparameters_equal_single_runs(hash_size):
    """Member k of a population with per-member γ, λ, α, ε (different trace lengths K_k) acts,
    learns and traces bitwise as a population of one with member k's floats, over 600 steps (three
    random-number chunks).  ``hash_size=7`` makes tilings collide in one weight (several nonzero
    trace terms per weight and step, whose summation order the per-member ring keeps)."""
    P, n_steps = 5, 600
    coder = TileCoder([0.0, 0.0], [1.0, 1.0], n_tilings=4, bins=3, hash_size=hash_size)
    big = WatkinsQLambda(LinearQ(coder, 3, P), *(MIXED[k] for k in ("gamma", "lam", "alpha", "epsilon")),
                         seeds=torch.arange(10, 10 + P), trace_threshold=1e-3, max_trace_len=64)
    smalls = [WatkinsQLambda(LinearQ(coder, 3, 1), *(MIXED[k][m] for k in ("gamma", "lam", "alpha", "epsilon")),
                             seeds=torch.tensor([10 + m]), trace_threshold=1e-3, max_trace_len=64)
              for m in range(P)]
    ks = [s.K for s in smalls]
    assert big.K == max(ks) and len(set(ks)) == P  # the ring's K and the members' own K_k
    rng = np.random.default_rng(1)
    obs = torch.from_numpy((np.cumsum(rng.normal(0, 0.15, (P, n_steps + 1, 2)), 1) % 1.0).astype(np.float32))
    rewards = torch.from_numpy(rng.normal(size=(P, n_steps)).astype(np.float32))
    terms = torch.from_numpy(rng.random((P, n_steps)) < 0.03)
    h_big = drive([big], [obs], [rewards], [terms], n_steps)[0]
    h_small = drive(smalls, [obs[m:m + 1] for m in range(P)], [rewards[m:m + 1] for m in range(P)],
                    [terms[m:m + 1] for m in range(P)], n_steps)
    explored = 0
    for m in range(P):
        for t in range(n_steps):
            for x_big, x_small in zip(h_big[t], h_small[m][t], strict=True):
                assert torch.equal(x_big[m:m + 1], x_small), (m, t)
            explored += int(h_big[t][1][m])
        assert torch.equal(big.qfn.weight[m], smalls[m].qfn.weight[0]), m
        K = ks[m]  # member m's ring is its first K_k slots, exactly the single run's
        assert torch.equal(big.trace[m, :K], smalls[m].trace[0])
        offset = m * coder.n_features * 3  # flat indices are member-global
        assert torch.equal(big.tr_flat[m, :K] - offset, smalls[m].tr_flat[0])
        assert not big.trace[m, K:].any()
    assert explored > 0 and not torch.equal(big.qfn.weight[0], big.qfn.weight[4])


def test_shared_values_take_the_scalar_path():
    """Per-member values that are all equal give the float attributes and the float path's numbers;
    mixed ones are kept as [P] float64 values, readable per member."""
    coder = OneHotCoder([0], [4])
    same = WatkinsQLambda(LinearQ(coder, 2, 3), torch.full((3,), 0.9, dtype=torch.float64), [0.5] * 3,
                          0.1, (0.05, 0.05, 0.05), torch.arange(3))
    assert (same.gamma, same.lam, same.alpha, same.epsilon) == (0.9, 0.5, 0.1, 0.05)
    assert same._K_member is None and same._gamma_col is None
    mixed = WatkinsQLambda(LinearQ(coder, 2, 3), 0.9, 0.5, [0.1, 0.2, 0.3], 0.05, torch.arange(3))
    assert isinstance(mixed.alpha, torch.Tensor) and mixed.alpha.tolist() == [0.1, 0.2, 0.3]
    assert mixed.per_member("gamma").tolist() == [0.9] * 3
    assert mixed.per_member("alpha").dtype == torch.float64


@pytest.mark.parametrize("value,match", [
    ([0.1, 0.2], r"\[P=3\]"),
    (torch.tensor([0.1, 0.2, 0.3]), "float64"),
    ([0.1, float("nan"), 0.3], "finite"),
    (True, "float"),
])
def test_per_member_value_errors(value, match):
    coder = OneHotCoder([0], [4])
    with pytest.raises(ValueError, match=match):
        WatkinsQLambda(LinearQ(coder, 2, 3), 0.9, 0.5, value, 0.05, torch.arange(3))
