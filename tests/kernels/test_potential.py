"""``kernels.potential`` (``build_keys``, ``write_key``, ``queue_phi``, ``build_demo_keys``,
``demo_phi``; ``compact_write``, ``build_compact``, ``log_phi``) against its torch twins ``potential.QueuePotential`` and
``potential.DemonstrationPotential`` with ``similarity.GaussianSimilarity(sigma=...)``.

Modes: ``max_product`` with every q >= 0 (torch's log-domain fast path), ``max_product`` with
some q < 0 (torch's masked kernel, for every member; the kernel still takes its log-domain path
for a member whose own queue has no q < 0), ``nearest``; the demonstration potential with
shared and per-member σ.  Inputs: σ a scalar, a ``[d]`` vector, ``[P, d]`` and ``[P, 1]`` per
member (the kernel's ``[P|1, d]`` ``inv_sigma`` rows as the runner builds them); ρ a float or one
per member; empty queues and members (Φ = 0), query actions no entry holds, out of range and
negative (Φ = 0), q = 0 entries, duplicate states, queries exactly at an entry, near entries, and
far away (g underflows: flushed below e^−80 in torch's masked kernel, not in the log domain).

Bound asserted (float32 rounding; torch expands ``|x_w − y_w|²`` as a GEMM, the kernel sums
``(x_w − y_w)²``): with ``s = |x_w|² + max_i |y_w,i|² + max_i |log q_i| + 1`` over the member's
entries (whitened states ``x_w = x / σ``),

    |Φ_kernel − Φ_torch| <= |Φ_torch| · (exp((d + 3) · eps32 · s) − 1 + 4 eps32) + 4e-35 · |ρ| · max_i |q_i|

(the first term the exponent's rounding, the second the e^−80 flush one side applies and the
other does not).  ``nearest`` picks an entry: where several matching entries lie within the
exponent's rounding of the nearest (exact float64 distances), either side may pick any of them,
and each side is then held to the bound against the float64 ``ρ g_j q_j`` of one of those.
Worst measured (two runs of 1 500 / 800 / 300 cases): relative error 1.8e-4 (queue, hypothesis
inputs, whitened states up to |x_w|² ~ 10³), 1.6e-4 (demonstrations), 1.0e-5 (CartPole's σ over
its state box, the paper's setting); the error reached at most 0.37 of the bound.

Keys: ``build_keys`` whitens with the same float32 multiply as torch (``kx`` equals
``GaussianSimilarity.whiten_`` of the queue states **bitwise**); after a run of FILTER merges
with ``write_key`` at the written slots the incrementally maintained keys are **identical** to a
fresh ``build_keys`` (every array, the −inf entries and the q < 0 counts included).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from introspective_dqn.core.potential import DemonstrationPotential, QueuePotential
from introspective_dqn.core.queue import ExperienceQueue
from introspective_dqn.core.similarity import GaussianSimilarity
from introspective_dqn.kernels import potential as kpotential
from introspective_dqn.kernels.potential import (
    MAX_PRODUCT,
    NEAREST,
    build_compact,
    build_demo_keys,
    build_keys,
    compact_write,
    demo_key_arrays,
    demo_phi,
    log_phi,
    queue_phi,
    write_key,
)
from introspective_dqn.kernels.queue import filter_insert

EPS32 = float(np.finfo(np.float32).eps)
ABS_FLUSH = 4e-35
CARTPOLE_SIGMA = [0.48, 0.6, 0.0419, 0.7]
WORST = {"rel": 0.0, "ratio": 0.0}


def inv_sigma_rows(sim: GaussianSimilarity, P: int, d: int) -> np.ndarray:
    """``[P|1, d]`` float32 1/σ, as ``runners.q_lambda_numba._inv_sigma`` builds it."""
    inv = sim.inv_sigma.numpy().astype(np.float32)
    if inv.ndim == 2:
        return np.ascontiguousarray(np.broadcast_to(inv, (P, d)))
    return np.ascontiguousarray(np.broadcast_to(inv.reshape(-1), (d,)).reshape(1, d))


def fresh_keys(queue: ExperienceQueue, A: int, inv: np.ndarray) -> tuple:
    P, C, d = queue.population, queue.capacity, queue.obs_dim
    keys = (np.zeros((P, d, C), np.float32), np.zeros((P, C), np.float32), np.full((P, C), -1, np.int64),
            np.full((P, A, C), -np.inf, np.float32), np.zeros(P, np.int64))
    qo, qa, qq, qv = queue.storage()[:4]
    build_keys(qo, qa, qq, qv, inv, *keys)
    return keys


def make_sigma(kind: str, P: int, d: int, gen) -> float | list:
    if kind == "scalar":
        return float(gen.choice([0.3, 1.0, 2.5]))
    if kind == "vector":
        return gen.uniform(0.2, 2.0, d).tolist()
    if kind == "member":
        return gen.uniform(0.2, 2.0, (P, d)).tolist()
    return gen.uniform(0.2, 2.0, (P, 1)).tolist()  # isotropic per member


@st.composite
def cases(draw):
    P = draw(st.integers(1, 3))
    C = draw(st.one_of(st.integers(1, 8), st.sampled_from([9, 15, 16, 17, 23, 32])))  # the 8-lane max's tails
    d = draw(st.integers(1, 4))
    A = draw(st.integers(1, 3))
    mode = draw(st.sampled_from(["max_product", "max_product", "nearest"]))
    signs = draw(st.sampled_from(["nonneg", "mixed"]))
    sigma = draw(st.sampled_from(["scalar", "vector", "member", "member1"]))
    rho = draw(st.sampled_from(["float", "member"]))
    scale = draw(st.sampled_from([0.5, 2.0, 5.0]))  # spread of the states, in units of σ ~ 1
    seed = draw(st.integers(0, 2**32 - 1))
    return P, C, d, A, mode, signs, sigma, rho, scale, seed


def fill_queue(gen, P, C, d, A, signs, scale):
    """A torch queue with a few episodes: duplicates, q = 0, one member sometimes left empty."""
    queue = ExperienceQueue(C, d, population=P)
    empty = int(gen.integers(-1, P)) if P > 1 else -1
    for _ in range(int(gen.integers(0, 4))):
        N = int(gen.integers(1, C + 3))
        obs = (gen.standard_normal((P, N, d)) * scale).astype(np.float32)
        if N > 1:
            obs[:, 1] = obs[:, 0]  # a duplicate state
        q = gen.choice([0.0, 0.5, 1.0, 3.0, 20.0, 1e4], (P, N)) * gen.uniform(0.5, 1.5, (P, N))
        q[gen.random((P, N)) < 0.2] = 0.0
        if signs == "mixed":
            q[gen.random((P, N)) < 0.4] *= -1
        action = gen.integers(0, A, (P, N))
        mask = np.ones((P, N), bool)
        if empty >= 0:
            mask[empty] = False
        queue.insert(torch.from_numpy(obs), torch.from_numpy(action), torch.from_numpy(q.astype(np.float32)),
                     mask=torch.from_numpy(mask))
    return queue


def queries(gen, queue: ExperienceQueue, A, scale, B, sigma_scale):
    """``[P, B, d]`` query states and ``[P, B]`` actions: at entries, near, far, random."""
    P, C, d = queue.population, queue.capacity, queue.obs_dim
    x = (gen.standard_normal((P, B, d)) * scale).astype(np.float32)
    for p in range(P):
        for b in range(B):
            c = int(gen.integers(0, C))
            kind = b % 5
            if kind == 0:
                x[p, b] = queue.obs[p, c].numpy()
            elif kind == 1:
                x[p, b] = queue.obs[p, c].numpy() + (gen.standard_normal(d) * 0.1 * sigma_scale).astype(np.float32)
            elif kind == 2:  # 9 … 40 σ away: exponents from −40 to −800
                x[p, b] = queue.obs[p, c].numpy() + np.float32(gen.uniform(9, 40) * sigma_scale) / np.sqrt(d)
    action = gen.integers(0, A, (P, B))
    action[:, 0] = -1 if B > 4 else action[:, 0]
    if B > 5:
        action[:, 5] = A  # outside [0, A): no entry holds it
    return x, action


def bound_terms(xw, yw_sq_max, logq_max, d, rho, qmax):
    """``(rel, abs)`` of the module docstring's bound: a value v is held to ``|v| · rel + abs``."""
    s = (xw.astype(np.float64) ** 2).sum() + yw_sq_max + logq_max + 1.0
    return float(np.expm1((d + 3) * EPS32 * s) + 4 * EPS32), ABS_FLUSH * abs(float(rho)) * qmax


def phi_bound(phi_t, xw, yw_sq_max, logq_max, d, rho, qmax):
    rel, ab = bound_terms(xw, yw_sq_max, logq_max, d, rho, qmax)
    return abs(float(phi_t)) * rel + ab


def member_stats(queue, p, inv):
    v = queue.valid[p].numpy()
    if not v.any():
        return 0.0, 0.0, 0.0
    yw = queue.obs[p].numpy()[v].astype(np.float64) * inv.astype(np.float64)
    q = np.abs(queue.q[p].numpy()[v].astype(np.float64))
    logq = np.abs(np.log(q[q > 0])) if (q > 0).any() else np.zeros(1)
    return float((yw**2).sum(1).max()), float(logq.max()), float(q.max())


def check_phi(queue, sim, rho_t, mode, x, action, A, inv):
    P, B, d = x.shape
    pot = QueuePotential(queue, sim, rho=rho_t, mode=mode)
    want = pot.phi(torch.from_numpy(x), torch.from_numpy(action)).numpy()
    keys = fresh_keys(queue, A, inv)
    rho = (rho_t.numpy() if isinstance(rho_t, torch.Tensor) else np.full(P, rho_t)).astype(np.float32)
    xw_buf = np.empty(d, np.float32)
    e = np.empty(queue.capacity, np.float32)
    kmode = NEAREST if mode == "nearest" else MAX_PRODUCT
    for p in range(P):
        inv_p = inv[p if inv.shape[0] > 1 else 0]
        yw_sq, logq, qmax = member_stats(queue, p, inv_p)
        for b in range(B):
            got = queue_phi(*keys, np.int64(p), np.ascontiguousarray(x[p, b]), np.int64(action[p, b]), inv_p,
                            np.int64(kmode), np.float32(rho[p]), xw_buf, e)
            xw = x[p, b] * inv_p
            rel, ab = bound_terms(xw, yw_sq, logq, d, rho[p], qmax)
            bound = abs(float(want[p, b])) * rel + ab
            a = int(action[p, b])
            holds = queue.valid[p].numpy() & (queue.action[p].numpy() == a)
            if not holds.any():  # empty, or no entry with this action (or out of range): exactly 0
                assert got == 0.0 and want[p, b] == 0.0, (p, b, got, want[p, b])
                continue
            if mode == "nearest":
                check_nearest(queue, p, x[p, b], inv_p, a, rho[p], got, want[p, b], rel, ab, d)
                continue
            diff = abs(float(got) - float(want[p, b]))
            assert diff <= bound, f"member {p} query {b}: kernel {got} torch {want[p, b]} bound {bound}"
            record(diff, want[p, b], bound)


def record(diff, want, bound):
    if abs(float(want)) > 1e-30:
        WORST["rel"] = max(WORST["rel"], diff / abs(float(want)))
    if bound > 0:
        WORST["ratio"] = max(WORST["ratio"], diff / bound)


def check_nearest(queue, p, x, inv_p, a, rho, got, want, rel, ab, d):
    """Nearest: ρ g_j q_j of the matching entry nearest to x; near-ties may go either way."""
    holds = np.flatnonzero(queue.valid[p].numpy() & (queue.action[p].numpy() == a))
    y = queue.obs[p].numpy()[holds].astype(np.float64) * inv_p.astype(np.float64)
    xw = x.astype(np.float64) * inv_p.astype(np.float64)
    dist = ((y - xw) ** 2).sum(1)
    q = queue.q[p].numpy()[holds].astype(np.float64)
    s = (xw**2).sum() + (y**2).sum(1).max() + 1.0
    tie = np.flatnonzero(dist <= dist.min() + 4 * (d + 3) * EPS32 * s)  # within the exponent's rounding
    g = np.where(dist / 2 > 80, 0.0, np.exp(-dist / 2))
    ref = float(rho) * g[tie] * q[tie]  # float64 Φ of each candidate
    if len(tie) == 1 or np.ptp(ref) == 0.0:  # one candidate (or all alike): kernel against torch
        diff = abs(float(got) - float(want))
        bound = abs(float(want)) * rel + ab
        assert diff <= bound, f"nearest: kernel {got} torch {want} bound {bound}"
        record(diff, want, bound)
    for side in (got, want):  # each side is the Φ of one of the near-tied candidates, to the bound
        assert (np.abs(float(side) - ref) <= np.abs(ref) * rel + ab).any(), f"nearest: {side} is none of {ref}"


@settings(max_examples=150, deadline=None)
@given(case=cases())
def test_queue_phi_matches_queue_potential(case):
    P, C, d, A, mode, signs, sigma_kind, rho_kind, scale, seed = case
    gen = np.random.default_rng(seed)
    queue = fill_queue(gen, P, C, d, A, signs, scale)
    sigma = make_sigma(sigma_kind, P, d, gen)
    sim = GaussianSimilarity(sigma=torch.tensor(sigma, dtype=torch.float64))
    inv = inv_sigma_rows(sim, P, d)
    rho_t = float(gen.choice([0.2, 1.0, 3.7])) if rho_kind == "float" else torch.tensor(
        gen.uniform(0.05, 4.0, P), dtype=torch.float32)
    x, action = queries(gen, queue, A, scale, 12, float(np.mean(sigma)))
    check_phi(queue, sim, rho_t, mode, x, action, A, inv)


@settings(max_examples=25, deadline=None)
@given(mode=st.sampled_from(["max_product", "nearest"]), signs=st.sampled_from(["nonneg", "mixed"]),
       seed=st.integers(0, 2**32 - 1))
def test_queue_phi_cartpole_sigma(mode, signs, seed):
    """CartPole's σ over its state box (whitened states of norm up to ~10: the widest GEMM
    cancellation the paper's setting meets), 2 actions, a queue of 64."""
    gen = np.random.default_rng(seed)
    P, C, d, A = 2, 64, 4, 2
    queue = ExperienceQueue(C, d, population=P)
    box = np.array([2.4, 3.0, 0.2095, 3.5], np.float32)
    obs = (gen.uniform(-1, 1, (P, 80, d)) * box).astype(np.float32)
    q = gen.uniform(1, 500, (P, 80)) * (np.where(gen.random((P, 80)) < 0.3, -1, 1) if signs == "mixed" else 1)
    queue.insert(torch.from_numpy(obs), torch.from_numpy(gen.integers(0, A, (P, 80))),
                 torch.from_numpy(q.astype(np.float32)))
    sim = GaussianSimilarity(sigma=CARTPOLE_SIGMA)
    x = (gen.uniform(-1, 1, (P, 16, d)) * box).astype(np.float32)
    x[:, :4] = obs[:, :4] + (gen.standard_normal((P, 4, d)) * 0.05 * np.array(CARTPOLE_SIGMA)).astype(np.float32)
    check_phi(queue, sim, 0.2, mode, x, gen.integers(0, A, (P, 16)), A, inv_sigma_rows(sim, P, d))


def test_maximiser_in_every_slot():
    """The log-domain max runs in 8 lanes plus a tail: with the one near entry at each slot in turn
    (19 entries 6σ apart, queried at one of them) Φ is that entry's, for the queue and the demos."""
    C, d = 19, 2
    pts = np.stack([np.arange(C) * 6.0, np.zeros(C)], 1).astype(np.float32)
    q = np.linspace(1.0, 50.0, C).astype(np.float32)
    queue = ExperienceQueue(C, d)
    queue.insert(torch.from_numpy(pts)[None], torch.zeros(1, C, dtype=torch.long), torch.from_numpy(q)[None])
    sim = GaussianSimilarity(sigma=1.0)
    inv = inv_sigma_rows(sim, 1, d)
    keys = fresh_keys(queue, 1, inv)
    demo = DemonstrationPotential(torch.from_numpy(pts), torch.zeros(C, dtype=torch.long), sim)
    dx, dlog = demo_key_arrays(1, 1, d, C)
    build_demo_keys(pts, np.zeros(C, np.int64), np.int64(1), inv, dx, dlog)
    xw, e = np.empty(d, np.float32), np.empty(C, np.float32)
    for c in range(C):
        x = queue.obs[0, c].numpy() + np.float32(0.25)
        want = float(QueuePotential(queue, sim).phi(torch.from_numpy(x)[None, None], torch.zeros(1, 1, dtype=torch.long)))
        got = float(queue_phi(*keys, np.int64(0), x, np.int64(0), inv[0], np.int64(MAX_PRODUCT), np.float32(1), xw, e))
        exact = float(queue.q[0, c]) * np.exp(-0.0625)  # |Δ|² = 2 · 0.25²
        assert got == pytest.approx(exact, rel=1e-6), c  # the kernel's difference form: near exact
        yw_sq, logq, qmax = member_stats(queue, 0, inv[0])
        assert abs(got - want) <= phi_bound(want, x * inv[0], yw_sq, logq, d, 1.0, qmax), c
        want_d = float(demo.phi(torch.from_numpy(x)[None, None], torch.zeros(1, 1, dtype=torch.long)))
        got_d = float(demo_phi(dx, dlog, np.int64(0), x, np.int64(0), inv[0], np.float32(1), xw, e))
        assert got_d == pytest.approx(np.exp(-0.0625), rel=1e-6), c
        assert abs(got_d - want_d) <= phi_bound(want_d, x * inv[0], yw_sq, 0.0, d, 1.0, 1.0), c


def test_empty_queue_and_missing_action_give_zero():
    queue = ExperienceQueue(4, 2, population=2)
    queue.insert(torch.ones(2, 1, 2), torch.tensor([[0], [0]]), torch.tensor([[5.0], [5.0]]),
                 mask=torch.tensor([[True], [False]]))  # member 1 stays empty
    sim = GaussianSimilarity(sigma=1.0)
    inv = inv_sigma_rows(sim, 2, 2)
    keys = fresh_keys(queue, 2, inv)
    xw, e = np.empty(2, np.float32), np.empty(4, np.float32)
    for mode in (MAX_PRODUCT, NEAREST):
        x = np.ones(2, np.float32)
        assert queue_phi(*keys, np.int64(0), x, np.int64(0), inv[0], np.int64(mode), np.float32(1), xw, e) == 5.0
        assert queue_phi(*keys, np.int64(0), x, np.int64(1), inv[0], np.int64(mode), np.float32(1), xw, e) == 0.0
        assert queue_phi(*keys, np.int64(1), x, np.int64(0), inv[0], np.int64(mode), np.float32(1), xw, e) == 0.0
    torch_phi = QueuePotential(queue, sim).phi(torch.ones(2, 2, 2), torch.tensor([[0, 1], [0, 1]]))
    assert torch_phi.tolist() == [[5.0, 0.0], [0.0, 0.0]]


def test_keys_whitened_like_torch():
    """``kx`` is torch's whitening, bitwise; ``klog`` is log q (float32, within one ulp of the
    exact log; torch's float32 log may differ from it by an ulp, inside the Φ bound) where the
    entry holds the action and q > 0, the module's "no entry" value (−10³⁰) everywhere else."""
    gen = np.random.default_rng(0)
    for sigma in ([0.3, 1.7, 0.0419], [[0.5, 2.0, 0.7], [1.1, 0.2, 3.0]], 0.48):
        queue = fill_queue(gen, 2, 6, 3, 2, "mixed", 2.0)
        sim = GaussianSimilarity(sigma=torch.tensor(sigma, dtype=torch.float64))
        kx, kq, ka, klog, kneg = fresh_keys(queue, 2, inv_sigma_rows(sim, 2, 3))
        whitened = sim.whiten_(queue.obs).numpy()  # [P, C, d]
        np.testing.assert_array_equal(kx.transpose(0, 2, 1).view(np.int32), whitened.view(np.int32))
        v, q, a = queue.valid.numpy(), queue.q.numpy(), queue.action.numpy()
        np.testing.assert_array_equal(ka, np.where(v, a, -1))
        np.testing.assert_array_equal(kneg, (v & (q < 0)).sum(1))
        no_match = getattr(kpotential, "_NO_MATCH", np.float32(-np.inf))  # −inf or a finite −10³⁰
        assert no_match <= -1e30
        for k in range(2):
            hold = v & (a == k) & (q > 0)
            np.testing.assert_array_equal(klog[:, k][~hold], no_match)
            log64 = np.log(q[hold].astype(np.float64))  # float32 log q, to one ulp
            assert (np.abs(klog[:, k][hold] - log64) <= np.spacing(np.abs(log64).astype(np.float32))).all()


@settings(max_examples=80, deadline=None)
@given(case=cases(), n_episodes=st.integers(1, 8))
def test_write_key_updates_equal_fresh_build(case, n_episodes):
    """FILTER merges through the kernel, ``write_key`` at the written slots (as ``fused.run`` does):
    the keys stay identical to ``build_keys`` of the resulting queue."""
    P, C, d, A, _, signs, sigma_kind, *_, scale, seed = case
    gen = np.random.default_rng(seed)
    queue = fill_queue(gen, P, C, d, A, signs, scale)
    sim = GaussianSimilarity(sigma=torch.tensor(make_sigma(sigma_kind, P, d, gen), dtype=torch.float64))
    inv = inv_sigma_rows(sim, P, d)
    keys = fresh_keys(queue, A, inv)
    st_ = queue.storage()
    work = [np.empty(16, np.float32), np.empty(16, np.int64), np.empty(C, np.int64), np.empty(C, np.int64),
            np.empty(C, np.int64)]  # scratch q, scratch keys, heap keys, heap slots, written
    for _ in range(n_episodes):
        p = int(gen.integers(0, P))
        n = int(gen.integers(0, 16))
        obs = (gen.standard_normal((n, d)) * scale).astype(np.float32)
        q = gen.choice([0.0, 1.0, 2.0, 7.5, -1.0 if signs == "mixed" else 0.5], n).astype(np.float32)
        count = filter_insert(*st_, np.int64(p), obs, gen.integers(0, A, n).astype(np.int64), q, np.int64(n), *work)
        inv_p = inv[p if inv.shape[0] > 1 else 0]
        for c in work[4][:count]:
            write_key(*keys, np.int64(p), np.int64(c), st_[0][p, c], np.int64(st_[1][p, c]), np.float32(st_[2][p, c]),
                      True, inv_p)
        queue.changed_in_place()
        for got, want in zip(keys, fresh_keys(queue, A, inv), strict=True):
            np.testing.assert_array_equal(got, want)
    # clearing a slot through write_key (valid False) also matches a fresh build of that queue
    p, c = 0, 0
    was = st_[3][p, c]
    st_[3][p, c] = False
    write_key(*keys, np.int64(p), np.int64(c), st_[0][p, c], np.int64(st_[1][p, c]), np.float32(st_[2][p, c]),
              False, inv[0])
    for got, want in zip(keys, fresh_keys(queue, A, inv), strict=True):
        np.testing.assert_array_equal(got, want)
    st_[3][p, c] = was


def compact_arrays(P, A, d, C):
    return (np.zeros((P, A, d, C), np.float32), np.zeros((P, A, C), np.float32), np.zeros((P, A), np.int64),
            np.full((P, C), -1, np.int64), np.zeros((P, A, C), np.int64))


def compact_sets(compact, P, A):
    """Per (member, action): the set of (slot, whitened state bytes, log q bits) its list holds."""
    ax, alog, an, apos, aslot = compact
    out = {}
    for p in range(P):
        for a in range(A):
            n = int(an[p, a])
            out[p, a] = {(int(aslot[p, a, i]), ax[p, a, :, i].tobytes(), int(alog[p, a, i].view(np.int32)))
                         for i in range(n)}
            assert len(out[p, a]) == n
            for i in range(n):
                assert apos[p, aslot[p, a, i]] == i
    return out


@settings(max_examples=60, deadline=None)
@given(case=cases(), n_episodes=st.integers(1, 8))
def test_compact_lists_and_log_phi(case, n_episodes):
    """The per-action compact lists (``compact_write`` after each ``write_key``) hold the same
    entries as a fresh ``build_compact`` (list order is unspecified: compared as sets, with
    ``apos`` the inverse of ``aslot``), and ``log_phi`` over them is **bitwise** ``queue_phi``'s
    log-domain value (and so within the bound of ``QueuePotential``'s fast path)."""
    P, C, d, A, _, _, sigma_kind, *_, scale, seed = case
    gen = np.random.default_rng(seed)
    queue = fill_queue(gen, P, C, d, A, "nonneg", scale)
    sim = GaussianSimilarity(sigma=torch.tensor(make_sigma(sigma_kind, P, d, gen), dtype=torch.float64))
    inv = inv_sigma_rows(sim, P, d)
    keys = fresh_keys(queue, A, inv)
    compact = compact_arrays(P, A, d, C)
    build_compact(keys[0], keys[2], keys[1], *compact)
    st_ = queue.storage()
    work = [np.empty(16, np.float32), np.empty(16, np.int64), np.empty(C, np.int64), np.empty(C, np.int64),
            np.empty(C, np.int64)]
    xw, e = np.empty(d, np.float32), np.empty(C, np.float32)
    for _ in range(n_episodes):
        p = int(gen.integers(0, P))
        n = int(gen.integers(0, 16))
        obs = (gen.standard_normal((n, d)) * scale).astype(np.float32)
        q = gen.choice([0.0, 1.0, 2.0, 7.5, 1e3], n).astype(np.float32)
        count = filter_insert(*st_, np.int64(p), obs, gen.integers(0, A, n).astype(np.int64), q, np.int64(n), *work)
        inv_p = inv[p if inv.shape[0] > 1 else 0]
        for c in work[4][:count]:
            write_key(*keys, np.int64(p), np.int64(c), st_[0][p, c], np.int64(st_[1][p, c]), np.float32(st_[2][p, c]),
                      True, inv_p)
            compact_write(*compact, keys[0], keys[2], keys[1], np.int64(p), np.int64(c))
        queue.changed_in_place()
        fresh = compact_arrays(P, A, d, C)
        build_compact(keys[0], keys[2], keys[1], *fresh)
        assert compact_sets(compact, P, A) == compact_sets(fresh, P, A)
        x, action = queries(gen, queue, A, scale, 8, 1.0)
        for m in range(P):
            inv_m = inv[m if inv.shape[0] > 1 else 0]
            for b in range(8):
                args = (np.int64(m), np.ascontiguousarray(x[m, b]), np.int64(action[m, b]), inv_m)
                ref = queue_phi(*keys, *args, np.int64(MAX_PRODUCT), np.float32(0.7), xw, e)
                got = log_phi(*compact[:3], *args, np.float32(0.7), xw, e)
                assert np.float32(got).view(np.int32) == np.float32(ref).view(np.int32), (m, b, got, ref)


# ----------------------------------------------------------------------------- demonstrations


@settings(max_examples=100, deadline=None)
@given(P=st.integers(1, 3), N=st.one_of(st.integers(1, 12), st.integers(13, 40)), d=st.integers(1, 4),
       A=st.integers(1, 3),
       sigma_kind=st.sampled_from(["scalar", "vector", "member", "member1"]),
       rho_kind=st.sampled_from(["float", "member"]), scale=st.sampled_from([0.5, 2.0, 5.0]),
       seed=st.integers(0, 2**32 - 1))
def test_demo_phi_matches_demonstration_potential(P, N, d, A, sigma_kind, rho_kind, scale, seed):
    gen = np.random.default_rng(seed)
    obs = (gen.standard_normal((N, d)) * scale).astype(np.float32)
    action = gen.integers(0, A, N)
    sigma = make_sigma(sigma_kind, P, d, gen)
    sim = GaussianSimilarity(sigma=torch.tensor(sigma, dtype=torch.float64))
    rho = float(gen.choice([0.2, 1.0])) if rho_kind == "float" or sim.population is None else torch.tensor(
        gen.uniform(0.05, 4.0, P), dtype=torch.float32)
    Pp = sim.population or (P if isinstance(rho, torch.Tensor) else 1)
    pot = DemonstrationPotential(torch.from_numpy(obs), torch.from_numpy(action), sim, rho=rho)
    inv = inv_sigma_rows(sim, P, d)
    Pk = inv.shape[0]
    dx, dlog = demo_key_arrays(Pk, A, d, N)
    build_demo_keys(obs, action.astype(np.int64), np.int64(A), inv, dx, dlog)
    B = 10
    x = (gen.standard_normal((Pp, B, d)) * scale).astype(np.float32)
    x[:, 0] = obs[0]
    x[:, 1] = obs[-1] + np.float32(0.1)
    x[:, 2] = obs[0] + np.float32(30.0 * float(np.max(sigma)))  # g underflows
    qa = gen.integers(0, A, (Pp, B))
    qa[:, 3] = A  # no demo holds it
    want = pot.phi(torch.from_numpy(x), torch.from_numpy(qa)).numpy()
    rho_np = (rho.numpy() if isinstance(rho, torch.Tensor) else np.full(Pp, rho)).astype(np.float32)
    xw_buf, e = np.empty(d, np.float32), np.empty(N, np.float32)
    for p in range(Pp):
        inv_p = inv[p if Pk > 1 else 0]
        yw_sq = float(((obs.astype(np.float64) * inv_p) ** 2).sum(1).max())
        for b in range(B):
            got = demo_phi(dx, dlog, np.int64(p), np.ascontiguousarray(x[p, b]), np.int64(qa[p, b]), inv_p,
                           np.float32(rho_np[p]), xw_buf, e)
            if not (action == qa[p, b]).any():
                assert got == 0.0 and want[p, b] == 0.0
                continue
            bound = phi_bound(want[p, b], x[p, b] * inv_p, yw_sq, 0.0, d, rho_np[p], 1.0)
            diff = abs(float(got) - float(want[p, b]))
            assert diff <= bound, f"member {p} query {b}: kernel {got} torch {want[p, b]} bound {bound}"
            record(diff, want[p, b], bound)


def test_the_bound_sees_a_wrong_sigma_or_sign():
    """Control: the bound is tight enough that a kernel whitening with σ instead of 1/σ, or
    dropping the ½ of the exponent, fails it on ordinary inputs."""
    gen = np.random.default_rng(3)
    queue = fill_queue(gen, 1, 6, 3, 1, "nonneg", 1.0)
    while not queue.valid.any():
        queue = fill_queue(gen, 1, 6, 3, 1, "nonneg", 1.0)
    sim = GaussianSimilarity(sigma=[0.5, 0.8, 1.3])
    inv = inv_sigma_rows(sim, 1, 3)
    x = queue.obs[0, :1].numpy() + np.float32(0.3)
    want = float(QueuePotential(queue, sim).phi(torch.from_numpy(x)[None], torch.zeros(1, 1, dtype=torch.long)))
    yw_sq, logq, qmax = member_stats(queue, 0, inv[0])
    bound = phi_bound(want, x[0] * inv[0], yw_sq, logq, 3, 1.0, qmax)
    xw, e = np.empty(3, np.float32), np.empty(6, np.float32)
    wrong = (1.0 / inv).astype(np.float32)
    bad = queue_phi(*fresh_keys(queue, 1, wrong), np.int64(0), x[0], np.int64(0), wrong[0], np.int64(MAX_PRODUCT),
                    np.float32(1), xw, e)
    assert abs(float(bad) - want) > 100 * bound
    good = queue_phi(*fresh_keys(queue, 1, inv), np.int64(0), x[0], np.int64(0), inv[0], np.int64(MAX_PRODUCT),
                     np.float32(1), xw, e)
    assert abs(float(good) - want) <= bound
    half = np.sqrt(np.float32(2.0)) * inv  # |Δ|² instead of |Δ|²/2
    bad = queue_phi(*fresh_keys(queue, 1, half.astype(np.float32)), np.int64(0), x[0], np.int64(0),
                    half[0].astype(np.float32), np.int64(MAX_PRODUCT), np.float32(1), xw, e)
    assert abs(float(bad) - want) > 100 * bound or want == 0.0
