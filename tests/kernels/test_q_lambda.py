"""``kernels.q_lambda`` against its torch twin ``learners.q_lambda``.

* ``epsilon_greedy(q, key, t, purpose, ε)`` vs ``WatkinsQLambda.act`` (``epsilon_greedy`` on
  ``draw_exploration`` of ``rng.uniform(keys, t·2 + purpose, A + 2)``), ε given to the kernel as
  ``WatkinsQLambda.kernel_params()["epsilon"]``: **identical** actions and exploratory flags, with
  exact ties in q (all-zero q, repeated values, ±inf), ε = 0, 1, shared or per member, and ε placed
  exactly on (and one float32 / one float64 step beside) the member's explore draw, steps up to
  ~2**36, both purposes.
* ``watkins_update(...)`` vs ``WatkinsQLambda.update``, called as ``kernels.fused.run`` calls it
  (the member's flat rings ``tr_row[p]``, ``tr_flat[p]``, ``trace[p]`` with its length ``K_p``,
  ``decay = next_decay[p]``, slot ``t mod K_p``, then ``next_decay[p] = 0`` after a cut else the
  float32 γλ of ``kernel_params()``), over random step sequences: rows from a small feature space
  (traces replaced and cleared), also colliding across tilings (two increments of one weight in a
  step), cuts, terminals, shaping F, skipped members, shared and per-member γ, λ, α and ring lengths
  K_p.

  - With T ≤ 4 active features torch's ``take(...).sum(-1)`` adds Q(s, a)'s terms in the kernel's
    order (measured on torch 2.13: T = 1 … 4 and 8; T = 5 … 7 and ≥ 9 do not), so there the
    whole state is asserted **identical** after every step, the trajectories running freely:
    weights, δ, ring rows, flat indices, trace values and next_decay.
  - With T = 16 (the paper's tilings) the sums differ in order, so each step starts the kernel from
    torch's weights (traces and rings are never synced and stay **identical**) and asserts the
    rounding bound ``|Δδ| <= T · eps32 · (Σ_j |w[flat_j]| + |r| + |γ max Q'| + |F|)`` and, per
    weight i holding n_i live ring entries (one with replacing traces; several where features
    collide), ``|Δw_i| <= Σ |e| α/n (|Δδ| + 2 eps32 |δ|) (1 + 4 eps32) + eps32 · n_i ·
    (|w_i before| + Σ |e α/n δ|)`` (the increments' difference plus one rounding per partial sum;
    0 for a weight no live entry holds: bitwise untouched).  Worst measured (two runs of 400
    cases): |Δδ| at 0.21 of its bound, |Δw| at 0.98 of its bound (its leading term is the exact
    propagation e · α/n · Δδ, so it is nearly reached).
"""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from introspective_dqn.core import rng
from introspective_dqn.kernels.q_lambda import epsilon_greedy, watkins_update
from introspective_dqn.learners.q_lambda import WatkinsQLambda, draw_exploration
from introspective_dqn.learners.q_lambda import epsilon_greedy as learner_epsilon_greedy
from introspective_dqn.qfunctions.tile import LinearQ, OneHotCoder

EPS32 = float(np.finfo(np.float32).eps)


def make_agent(P, T, m, A, gamma, lam, alpha, epsilon, seeds, threshold=1e-3, max_len=8):
    """A Watkins Q(λ) over T one-hot 'tilings' of m values each (feature j·m + v)."""
    qfn = LinearQ(OneHotCoder([0] * T, [m - 1] * T), n_actions=A, population=P)
    return WatkinsQLambda(qfn, gamma, lam, alpha, epsilon, seeds=torch.tensor(seeds, dtype=torch.int64),
                          trace_threshold=threshold, max_trace_len=max_len)


# ----------------------------------------------------------------------------- ε-greedy

Q_VALUES = st.sampled_from([0.0, 0.0, 1.0, 1.0, -1.0, 0.5, 2.5, -0.0, float("inf"), float("-inf")])


@st.composite
def greedy_cases(draw):
    P = draw(st.integers(1, 4))
    A = draw(st.integers(1, 6))
    seeds = draw(st.lists(st.integers(-(2**40), 2**40), min_size=P, max_size=P))
    kind = draw(st.sampled_from(["zeros", "ties", "random"]))
    if kind == "zeros":
        q = np.zeros((P, A), np.float32)
    elif kind == "ties":
        q = np.array(draw(st.lists(Q_VALUES, min_size=P * A, max_size=P * A)), np.float32).reshape(P, A)
    else:
        q = np.array(draw(st.lists(st.floats(-10, 10, width=32), min_size=P * A, max_size=P * A)),
                     np.float32).reshape(P, A)
    t = draw(st.one_of(st.integers(0, 600), st.integers(0, 2**36)))
    purpose = draw(st.sampled_from([0, 1]))
    eps_kind = draw(st.sampled_from(["0", "1", "shared", "per_member", "at_draw"]))
    return P, A, seeds, q, t, purpose, eps_kind, draw(st.data())


@settings(max_examples=200, deadline=None)
@given(case=greedy_cases())
def test_epsilon_greedy_identical_to_act(case):
    P, A, seeds, q, t, purpose, eps_kind, data = case
    keys = rng.member_keys(torch.tensor(seeds, dtype=torch.int64))
    u0 = rng.uniform(keys, t * 2 + purpose, A + 2)[:, 0].numpy().astype(np.float64)  # the explore draws
    if eps_kind == "0":
        epsilon = 0.0
    elif eps_kind == "1":
        epsilon = 1.0
    elif eps_kind == "shared":
        epsilon = data.draw(st.sampled_from([0.1, 0.05, 0.5, 0.999]))
    elif eps_kind == "per_member":
        epsilon = data.draw(st.lists(st.floats(0, 1), min_size=P, max_size=P))
    else:  # exactly on the draw, one float32 step above, or a float64 hair above / below it
        shift = data.draw(st.lists(st.sampled_from(["on", "f32_up", "f64_up", "f64_down"]), min_size=P, max_size=P))
        epsilon = []
        for p in range(P):
            e = {"on": u0[p], "f32_up": float(np.nextafter(np.float32(u0[p]), np.float32(2))),
                 "f64_up": u0[p] + 2.0**-40, "f64_down": max(0.0, u0[p] - 2.0**-40)}[shift[p]]
            epsilon.append(min(1.0, e))
        if P == 1:
            epsilon = epsilon[0]
    agent = make_agent(P, 1, 1, A, 0.9, 0.9, 0.1, epsilon, seeds)
    agent.t = t
    action, exploratory = agent.act(torch.from_numpy(q), rng.Purpose(purpose))
    # the same from the functions act() composes: draw_exploration of this step's uniforms
    u = rng.uniform(agent.keys, t * rng.LANES_PER_STEP + purpose, A + 2)
    eps_arg = epsilon if isinstance(epsilon, float) else torch.tensor(epsilon, dtype=torch.float64).float()
    direct = learner_epsilon_greedy(torch.from_numpy(q), *draw_exploration(u, eps_arg, A))
    assert torch.equal(direct[0], action) and torch.equal(direct[1], exploratory)
    eps32 = agent.kernel_params()["epsilon"]
    k_keys = agent.keys.numpy()
    for p in range(P):
        a, x = epsilon_greedy(np.ascontiguousarray(q[p]), np.int64(k_keys[p]), np.int64(t), np.int64(purpose),
                              np.float32(eps32[p]))
        assert (int(a), bool(x)) == (int(action[p]), bool(exploratory[p])), f"member {p}, q {q[p].tolist()}"


def test_epsilon_greedy_tie_breaking_is_uniform_and_seeded():
    """Control: all-zero q spreads the greedy choice over the actions (a kernel that always took
    the first maximiser would fail the test above on these), and ε = 1 explores every step."""
    agent = make_agent(1, 1, 1, 4, 0.9, 0.9, 0.1, 0.0, [7])
    key = np.int64(agent.keys.numpy()[0])
    q = np.zeros(4, np.float32)
    picks = [int(epsilon_greedy(q, key, np.int64(t), np.int64(0), np.float32(0.0))[0]) for t in range(400)]
    assert set(picks) == {0, 1, 2, 3}
    q = np.array([0.0, 1.0, 0.0, 0.0], np.float32)
    got = [epsilon_greedy(q, key, np.int64(t), np.int64(1), np.float32(1.0)) for t in range(400)]
    assert {int(a) for a, _ in got} == {0, 1, 2, 3}
    assert all(bool(x) == (int(a) != 1) for a, x in got)


# ----------------------------------------------------------------------------- the update

GAMMAS = st.sampled_from([0.0, 0.5, 0.9, 0.99, 1.0])
LAMBDAS = st.sampled_from([0.0, 0.3, 0.5, 0.8, 0.9, 1.0])
ALPHAS = st.sampled_from([0.1, 0.5, 1.0, 0.3])


@st.composite
def update_cases(draw, T_choices):
    P = draw(st.integers(1, 3))
    T = draw(st.sampled_from(T_choices))
    m = draw(st.integers(1, 3))
    A = draw(st.integers(1, 3))

    def per_member(values):
        if draw(st.booleans()):
            return draw(values)
        v = draw(st.lists(values, min_size=P, max_size=P))
        return v[0] if P == 1 else v

    gamma, lam, alpha = per_member(GAMMAS), per_member(LAMBDAS), per_member(ALPHAS)
    threshold = draw(st.sampled_from([1e-1, 1e-2, 1e-3]))
    max_len = draw(st.integers(1, 8))
    collide = draw(st.booleans())
    n_steps = draw(st.integers(1, 40))
    shaping = draw(st.booleans())
    skip = draw(st.booleans())
    seed = draw(st.integers(0, 2**32 - 1))
    return P, T, m, A, gamma, lam, alpha, threshold, max_len, collide, n_steps, shaping, skip, seed


def steps_of(case):
    """The random transitions of a case: rows [P, T] (member-global), action, reward, q_next,
    terminated, cut, shaping, skip."""
    P, T, m, A, *_, collide, n_steps, shaping, skip, seed = case
    gen = np.random.default_rng(seed)
    F = T * m
    for _ in range(n_steps):
        if collide:  # features shared across "tilings", as a hash may make them
            local = gen.integers(0, min(F, 2 * m), (P, T))
        else:
            local = np.arange(T)[None, :] * m + gen.integers(0, m, (P, T))
        rows = local + np.arange(P)[:, None] * F
        action = gen.integers(0, A, P)
        reward = (gen.standard_normal(P) * 10.0 ** gen.uniform(-2, 2, P)).astype(np.float32)
        q_next = (gen.standard_normal((P, A)) * 3).astype(np.float32)
        term = gen.random(P) < 0.15
        cut = term | (gen.random(P) < 0.25)
        f = (gen.standard_normal(P) * 0.5).astype(np.float32) if shaping else None
        sk = (gen.random(P) < 0.15) if skip else None
        yield rows, action, reward, q_next, term, cut, f, sk


class KernelAgent:
    """The kernel's copy of a member-batched agent's state, stepped as ``kernels.fused.run`` steps it."""

    def __init__(self, agent: WatkinsQLambda):
        kp = agent.kernel_params()
        self.gamma, self.gamma_lambda, self.step_size, self.ring = kp["gamma"], kp["gamma_lambda"], kp["step_size"], kp["ring"]
        self.w = agent.qfn.weight.detach().numpy().reshape(-1).copy()
        self.tr_row, self.tr_flat = agent.tr_row.numpy().copy(), agent.tr_flat.numpy().copy()
        self.trace = agent.trace.numpy().copy()
        self.next_decay = agent.next_decay.numpy().reshape(-1).copy()
        self.A = agent.qfn.n_actions

    def step(self, t, rows, action, reward, q_next, term, cut, f, skip):
        P = rows.shape[0]
        delta = np.empty(P, np.float32)
        for p in range(P):
            K = int(self.ring[p])
            q_next_max = np.float32(0.0) if term[p] else np.float32(q_next[p].max())
            delta[p] = watkins_update(
                self.w, np.ascontiguousarray(rows[p], dtype=np.int64), np.int64(action[p]), np.int64(self.A),
                np.float32(reward[p]), q_next_max, np.float32(self.gamma[p]),
                np.float32(0.0 if f is None else f[p]), bool(False if skip is None else skip[p]),
                self.tr_row[p].reshape(-1), self.tr_flat[p].reshape(-1), self.trace[p].reshape(-1), np.int64(K),
                np.float32(self.next_decay[p]),
                np.int64(t % K), np.float32(self.step_size[p]))
            self.next_decay[p] = np.float32(0.0) if cut[p] else self.gamma_lambda[p]
        return delta


def torch_step(agent, rows, action, reward, q_next, term, cut, f, skip):
    return agent.update(torch.from_numpy(rows), torch.from_numpy(action), torch.from_numpy(reward),
                        torch.from_numpy(q_next), torch.from_numpy(term), torch.from_numpy(cut),
                        None if f is None else torch.from_numpy(f),
                        None if skip is None else torch.from_numpy(skip)).numpy()


def build(case):
    P, T, m, A, gamma, lam, alpha, threshold, max_len, *_ , seed = case
    agent = make_agent(P, T, m, A, gamma, lam, alpha, 0.1, list(range(P)), threshold, max_len)
    gen = np.random.default_rng(seed ^ 0x5EED)
    w0 = gen.standard_normal(agent.qfn.weight.shape) * 10.0 ** gen.uniform(-1, 1, agent.qfn.weight.shape)
    agent.qfn.weight.data.copy_(torch.from_numpy(w0.astype(np.float32)))
    return agent, KernelAgent(agent)


def assert_rings_identical(agent, kern):
    np.testing.assert_array_equal(kern.tr_row, agent.tr_row.numpy())
    np.testing.assert_array_equal(kern.tr_flat, agent.tr_flat.numpy())
    np.testing.assert_array_equal(kern.trace, agent.trace.numpy())
    np.testing.assert_array_equal(kern.next_decay, agent.next_decay.numpy().reshape(-1))


@settings(max_examples=150, deadline=None)
@given(case=update_cases(T_choices=[1, 2, 3, 4]))
def test_watkins_update_identical_trajectory(case):
    """Free-running trajectories, T ≤ 4: everything identical after every step."""
    agent, kern = build(case)
    for t, step in enumerate(steps_of(case)):
        assert agent.t == t
        want = torch_step(agent, *step)
        got = kern.step(t, *step)
        np.testing.assert_array_equal(got, want, err_msg=f"δ at step {t}")
        np.testing.assert_array_equal(kern.w, agent.qfn.weight.numpy().reshape(-1), err_msg=f"w at step {t}")
        assert_rings_identical(agent, kern)


WORST = {"delta": 0.0, "w": 0.0}


@settings(max_examples=80, deadline=None)
@given(case=update_cases(T_choices=[16]))
def test_watkins_update_paper_tilings_to_rounding(case):
    """T = 16: each step from torch's weights; rings and traces identical, δ and w to the bound."""
    agent, kern = build(case)
    A = agent.qfn.n_actions
    for t, step in enumerate(steps_of(case)):
        rows, action, reward, q_next, term, cut, f, skip = step
        w_before = agent.qfn.weight.numpy().reshape(-1).copy()
        kern.w[:] = w_before
        want = torch_step(agent, *step)
        got = kern.step(t, *step)
        assert_rings_identical(agent, kern)
        flat = rows * A + action[:, None]
        qmax = np.where(term, 0.0, np.abs(q_next).max(1))
        scale = (np.abs(w_before[flat]).astype(np.float64).sum(1) + np.abs(reward) + kern.gamma * qmax
                 + (0.0 if f is None else np.abs(f)))
        d_delta = np.abs(got.astype(np.float64) - want)
        bound_delta = 16 * EPS32 * scale
        assert (d_delta <= bound_delta).all(), f"step {t}: |Δδ| {d_delta} > {bound_delta}"
        WORST["delta"] = max(WORST["delta"], float((d_delta / bound_delta).max()))
        # weight i receives the n_i increments e · (δ · α/n) of the ring entries holding it (one with
        # replacing traces; several where features collide): the difference of the increments,
        # plus one rounding of each of the n_i partial sums (each below |w_before| + Σ|increments|)
        w_t, w_k = agent.qfn.weight.numpy().reshape(-1), kern.w
        d_inc = np.zeros_like(w_before, dtype=np.float64)
        s_inc = np.zeros_like(w_before, dtype=np.float64)
        n_inc = np.zeros_like(w_before, dtype=np.int64)
        for p in range(kern.trace.shape[0]):
            e = np.abs(kern.trace[p].reshape(-1)).astype(np.float64) * float(kern.step_size[p])
            live = e > 0
            at = kern.tr_flat[p].reshape(-1)[live]
            np.add.at(d_inc, at, e[live] * (d_delta[p] + 2 * EPS32 * abs(float(want[p]))))
            np.add.at(s_inc, at, e[live] * max(abs(float(want[p])), abs(float(got[p]))))
            np.add.at(n_inc, at, 1)
        bound_w = d_inc * (1 + 4 * EPS32) + EPS32 * n_inc * (np.abs(w_before) + 1.01 * s_inc)
        d_w = np.abs(w_k.astype(np.float64) - w_t)
        assert (d_w <= bound_w).all(), f"step {t}: weight {np.argmax(d_w - bound_w)} beyond the bound"
        moved = d_w > 0  # (a weight no trace holds has bound 0: bitwise untouched in both)
        if moved.any():
            WORST["w"] = max(WORST["w"], float((d_w[moved] / bound_w[moved]).max()))


def test_the_identical_test_sees_a_wrong_decay_or_slot():
    """Control: feeding the kernel γλ where a cut asked for 0 (or the wrong slot) breaks identity."""
    case = (1, 2, 2, 2, 0.9, 0.8, 0.5, 1e-3, 6, False, 12, False, False, 3)
    for mutation in ("decay", "slot"):
        agent, kern = build(case)
        diverged = False
        for t, step in enumerate(steps_of(case)):
            rows, action, reward, q_next, term, cut, f, skip = step
            torch_step(agent, *step)
            if mutation == "decay":
                kern.step(t, rows, action, reward, q_next, term, np.zeros_like(cut), f, skip)
            else:
                kern.step(t + 1, *step)
            diverged |= not (np.array_equal(kern.w, agent.qfn.weight.numpy().reshape(-1))
                             and np.array_equal(kern.trace, agent.trace.numpy()))
        assert diverged, mutation
