"""Property tests (hypothesis): random shapes, masks, ties, ±inf and NaN inputs."""

import heapq
import os
import tempfile

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from introspective_dqn.core.demos import DemoFormatError, load_demos, save_demos
from introspective_dqn.core.potential import DemonstrationPotential, QueuePotential
from introspective_dqn.core.queue import ExperienceQueue
from introspective_dqn.core.returns import monte_carlo_returns
from introspective_dqn.core.similarity import GaussianSimilarity

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def insert_streams(draw):
    P = draw(st.integers(1, 3))
    C = draw(st.integers(1, 6))
    d = draw(st.integers(1, 3))
    n_calls = draw(st.integers(1, 4))
    calls = []
    for _ in range(n_calls):
        N = draw(st.integers(0, 8))
        q = draw(st.lists(st.sampled_from([-2.0, 0.0, 1.0, 1.0, 3.5, 7.0]), min_size=P * N, max_size=P * N))
        mask = draw(st.lists(st.booleans(), min_size=P * N, max_size=P * N))
        calls.append((N, q, mask))
    return P, C, d, calls


@FAST
@given(insert_streams())
def test_queue_invariants_after_every_insert(stream):
    P, C, d, calls = stream
    queue = ExperienceQueue(C, d, population=P)
    heaps = [[] for _ in range(P)]  # Alg. 2 with heapq: (q, -order) so older wins ties
    order = 0
    for N, q, mask in calls:
        qt = torch.tensor(q, dtype=torch.float32).view(P, N)
        mt = torch.tensor(mask, dtype=torch.bool).view(P, N)
        # masked-out positions may hold garbage, even NaN/inf: it must be ignored
        qt = torch.where(mt, qt, torch.tensor(float("nan")))
        queue.insert(torch.randn(P, N, d), torch.randint(0, 3, (P, N)), qt, mask=mt)
        for p in range(P):
            for n in range(N):
                if not mask[p * N + n]:
                    continue
                item = (q[p * N + n], -order - n)
                if len(heaps[p]) < C:
                    heapq.heappush(heaps[p], item)
                elif item[0] > heaps[p][0][0]:
                    heapq.heapreplace(heaps[p], item)
        order += N
        assert torch.equal(queue.size, queue.valid.sum(1))
        assert int(queue.size.max()) <= C
        assert bool(torch.isfinite(queue.q[queue.valid]).all())
        for p in range(P):
            assert sorted(queue.q[p][queue.valid[p]].tolist()) == sorted(x for x, _ in heaps[p])


@FAST
@given(st.integers(1, 3), st.integers(1, 5), st.sampled_from([float("nan"), float("inf"), -float("inf")]))
def test_queue_rejects_non_finite_q_clearly(P, N, bad):
    queue = ExperienceQueue(4, 2, population=P)
    q = torch.zeros(P, N)
    q[-1, -1] = bad
    with pytest.raises(ValueError, match="NaN|infinite"):
        queue.insert(torch.zeros(P, N, 2), torch.zeros(P, N, dtype=torch.long), q)
    assert int(queue.size.sum()) == 0  # nothing half-inserted


@FAST
@given(st.integers(1, 3), st.integers(1, 40), st.integers(1, 4), st.integers(1, 3),
       st.floats(0.01, 10.0), st.booleans(), st.integers(0, 2**31 - 1))
def test_potentials_finite_and_zero_when_empty(P, C, B, d, sigma, fill, seed):
    g = torch.Generator().manual_seed(seed)
    queue = ExperienceQueue(C, d, population=P)
    pot = QueuePotential(queue, GaussianSimilarity(sigma=sigma), rho=0.3)
    obs = torch.randn(P, B, d, generator=g) * 100  # far away states too
    act = torch.randint(0, 3, (P, B), generator=g)
    if not fill:
        assert torch.equal(pot.phi(obs, act), torch.zeros(P, B))
        return
    queue.insert(torch.randn(P, C, d, generator=g), torch.randint(0, 3, (P, C), generator=g),
                 torch.randn(P, C, generator=g) * 1e6)
    for mode in ("max_product", "nearest"):
        pot.mode = mode
        phi = pot.phi(obs, act)
        assert phi.shape == (P, B) and bool(torch.isfinite(phi).all())
    demo = DemonstrationPotential(torch.randn(C, d, generator=g), torch.randint(0, 3, (C,), generator=g),
                                  GaussianSimilarity(sigma=sigma))
    out = demo.phi(obs, act)
    assert bool(torch.isfinite(out).all()) and bool((out >= 0).all()) and bool((out <= 1).all())


@FAST
@given(st.integers(1, 3), st.integers(1, 300), st.floats(0.0, 1.0), st.integers(0, 2**31 - 1))
def test_monte_carlo_returns_recursion(batch, T, gamma, seed):
    r = torch.randn(batch, T, generator=torch.Generator().manual_seed(seed)) * 10
    q = monte_carlo_returns(r, gamma)
    assert q.shape == r.shape and bool(torch.isfinite(q).all())
    # q_T-1 = r_T-1, q_t = r_t + γ q_t+1 (eq. 3 with r_k)
    torch.testing.assert_close(q[..., -1], r[..., -1], rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(q[..., :-1], r[..., :-1] + gamma * q[..., 1:], rtol=1e-4, atol=1e-2)


def _valid_demo_bytes():
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "d.npz")
        rng = np.random.default_rng(0)
        save_demos(path, obs=rng.normal(size=(12, 4)).astype(np.float32), action=rng.integers(0, 2, 12),
                   episode=np.repeat([0, 1, 2], 4), env_id="CartPole-v1", n_actions=2)
        with open(path, "rb") as fh:
            return fh.read()


VALID = _valid_demo_bytes()


@settings(max_examples=120, deadline=None)
@given(st.lists(st.tuples(st.integers(0, len(VALID) - 1), st.integers(0, 255)), min_size=1, max_size=12),
       st.integers(0, len(VALID)))
def test_corrupted_demo_files_give_a_clear_error(tmp_path_factory, edits, cut):
    data = bytearray(VALID[:cut] if cut < len(VALID) // 3 else VALID)
    for pos, byte in edits:
        if pos < len(data):
            data[pos] = byte
    path = tmp_path_factory.mktemp("fuzz") / "demo.npz"
    path.write_bytes(bytes(data))
    try:
        demos = load_demos(path, obs_dim=4, n_actions=2, env_id="CartPole-v1")
    except DemoFormatError as e:  # the only exception allowed, with one line naming the file
        msg = str(e)
        assert "\n" not in msg and str(path) in msg and "field '" in msg
        return
    # a corruption that left the file valid: then it must really be valid
    assert demos.obs.shape[1] == 4 and bool(torch.isfinite(demos.obs).all())
    assert int(demos.action.min()) >= 0 and int(demos.action.max()) < 2
