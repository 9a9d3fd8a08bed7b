"""``kernels.returns.mc_returns`` against its torch twins: ``returns.reward_to_go``,
``returns.monte_carlo_returns`` and the path ``shaping.IntrospectionRecorder.end_rows`` takes
(γ = 1: a float64 reversed cumulative sum; other γ: the doubling scan; one γ per member: each
row as its float γ gives it), with the episode padded to a longer T as the recorder pads every
finishing member to the longest episode.

Asserted: **identical** float32 returns (bit patterns, compared as int32, also for ±inf from
float32 overflow; against torch on a *padded* row, with γ ≠ 1, a return that is exactly zero may
differ in the sign of the zero — the kernel's −0.0 is what torch gives on the unpadded row, the
padded scan's extra rounds add g · 0.0 = +0.0 to it; values equal, see ``test_zero_sign_after_padding``) for γ in {0, 0.5, 0.99, 1, 1 − 2**−40, random}, lengths 1 … 2000 (powers of
two and their neighbours drawn often: the scan's round count), rewards of random sign over twelve
decades and up to 3e38 (float64 sums that overflow float32), all-ones (CartPole), integers and
signed zeros; and that the kernel reads ``reward[:length]`` only and writes ``out[:length]`` only.
For γ ≠ 1 the float64 scan itself (the kernel's work buffer after the call, a white-box check of
the docstring's "the same float64 operations in the same order") is asserted bit-identical to
``reward_to_go``'s float64 result: the float32 cast alone would hide e.g. a fused multiply-add
in the scan (the control test shows it does).
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from introspective_dqn.core.queue import ExperienceQueue
from introspective_dqn.core.returns import monte_carlo_returns, reward_to_go
from introspective_dqn.core.shaping import IntrospectionRecorder
from introspective_dqn.kernels.returns import mc_returns

GAMMAS = st.one_of(st.sampled_from([0.0, 0.5, 0.99, 1.0, 1.0 - 2.0**-40, 0.9, 1e-3]), st.floats(0.0, 1.0))
LENGTHS = st.one_of(
    st.integers(1, 40),
    st.integers(1, 2000),
    st.sampled_from([1, 2, 3, 4, 5, 7, 8, 9, 15, 16, 17, 31, 32, 33, 255, 256, 257, 1023, 1024, 1025, 2000]),
)
KINDS = st.sampled_from(["normal", "decades", "huge", "ones", "integers", "zeros"])


def rewards(kind: str, n: int, seed: int) -> np.ndarray:
    gen = np.random.default_rng(seed)
    if kind == "normal":
        r = gen.standard_normal(n)
    elif kind == "decades":  # random signs over twelve decades: cancellation, absorption
        r = gen.choice([-1.0, 1.0], n) * 10.0 ** gen.uniform(-6, 6, n)
    elif kind == "huge":  # float64 sums far beyond float32's range (the cast gives ±inf)
        r = gen.choice([-1.0, 1.0, 1.0], n) * gen.uniform(1e36, 3.4e38, n)
    elif kind == "ones":
        r = np.ones(n)
    elif kind == "integers":
        r = gen.integers(-3, 4, n).astype(np.float64)
    else:
        r = gen.choice([0.0, -0.0], n)
    return r.astype(np.float32)


def bits(a) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a, dtype=np.float32)).view(np.int32)


def assert_identical(got: np.ndarray, want: np.ndarray, padded: bool, msg: str = "") -> None:
    """Bit patterns equal; where torch ran on a padded row (γ ≠ 1), a return that is exactly zero
    may be −0.0 in the kernel and +0.0 in torch (torch's extra scan rounds add g · 0.0 = +0.0 to
    it: the one difference, in the sign of a zero, documented in the module docstring)."""
    np.testing.assert_array_equal(got, want, err_msg=msg)  # values (±0 equal), ±inf, count
    same = bits(got) == bits(want)
    if padded:
        same |= (got == 0) & (want == 0)
    assert same.all(), f"{msg}: bits differ at {np.flatnonzero(~same)[:8].tolist()}"


def run_kernel(r: np.ndarray, length: int, gamma: float, pad: int, scan: list | None = None) -> np.ndarray:
    """The kernel on a buffer longer than the episode, its tail garbage (NaN, huge); ``scan``: gets
    the float64 work buffer's first ``length`` values (the scan's result before the cast)."""
    buf = np.full(length + pad, np.nan, dtype=np.float32)
    buf[length:][::2] = 3e38
    buf[:length] = r
    out = np.full(length + pad, -7.0, dtype=np.float32)
    scratch = np.full(length + pad, np.nan, dtype=np.float64)
    mc_returns(buf, np.int64(length), np.float64(gamma), out, scratch)
    assert (out[length:] == -7.0).all()  # nothing written past the episode
    if scan is not None:
        scan.append(scratch[:length].copy())
    return out[:length].copy()


@settings(max_examples=200, deadline=None)
@given(gamma=GAMMAS, length=LENGTHS, kind=KINDS, seed=st.integers(0, 2**32 - 1), pad=st.integers(0, 300))
def test_mc_returns_identical_to_reward_to_go(gamma, length, kind, seed, pad):
    r = rewards(kind, length, seed)
    scan = []
    got = run_kernel(r, length, gamma, pad, scan)
    exact = reward_to_go(torch.from_numpy(r).to(torch.float64)[None], gamma)[0]
    exact64 = exact.numpy()
    np.testing.assert_array_equal(bits(got), bits(exact.to(torch.float32)))  # the episode alone: every bit
    if gamma != 1.0:  # "the same float64 operations in the same order": the scan itself, before the cast
        np.testing.assert_array_equal(scan[0].view(np.int64), exact64.view(np.int64))
    padded = torch.zeros(1, length + pad, dtype=torch.float64)  # zero padding, as the recorder masks it
    padded[0, :length] = torch.from_numpy(r).to(torch.float64)
    want = reward_to_go(padded, gamma).to(torch.float32)[0, :length].numpy()
    assert_identical(got, want, padded=pad > 0)
    masked = torch.full((1, length + pad), float("nan"))
    masked[0, :length] = torch.from_numpy(r)
    public = monte_carlo_returns(masked, gamma, lengths=torch.tensor([length]))[0, :length].numpy()
    assert_identical(got, public, padded=pad > 0)
    if gamma == 1.0:  # the recorder's float γ = 1 path: cumsum of the float32 rewards in float64
        cs = torch.from_numpy(r).flip(-1).cumsum(-1, dtype=torch.float64).flip(-1).to(torch.float32).numpy()
        np.testing.assert_array_equal(bits(got), bits(cs))


@st.composite
def recorder_cases(draw):
    P = draw(st.integers(1, 4))
    per_member = draw(st.booleans())
    if per_member and P > 1:
        gamma = draw(st.lists(GAMMAS, min_size=P, max_size=P))
    else:
        gamma = draw(GAMMAS)
    lengths = draw(st.lists(st.one_of(st.integers(1, 40), st.integers(1, 700)), min_size=P, max_size=P))
    rows = sorted(draw(st.sets(st.integers(0, P - 1), min_size=1)))
    kinds = draw(st.lists(KINDS, min_size=P, max_size=P))
    seed = draw(st.integers(0, 2**32 - 1))
    return P, gamma, lengths, rows, kinds, seed


@settings(max_examples=100, deadline=None)
@given(case=recorder_cases())
def test_mc_returns_identical_to_the_recorder(case):
    """``IntrospectionRecorder.end_rows``: the returns it hands to FILTER (padded to the longest
    finishing episode) against the kernel on each member's own episode."""
    P, gamma, lengths, rows, kinds, seed = case
    queue = ExperienceQueue(4, 1, population=P)
    g = torch.tensor(gamma, dtype=torch.float64) if isinstance(gamma, list) else gamma
    rec = IntrospectionRecorder(queue, g, max_len=max(lengths) + 5)
    episodes = [rewards(kinds[p], lengths[p], seed + p) for p in range(P)]
    with torch.no_grad():
        rec.reward.fill_(float("nan"))  # stale slots past each episode: the recorder masks them
        for p in range(P):
            rec.reward[p, :lengths[p]] = torch.from_numpy(episodes[p])
            rec.length[p] = lengths[p]
    seen = {}

    def spy(rows_t, obs, action, q, mask, n_valid=None):
        seen.update(rows=rows_t.clone(), q=q.clone(), mask=mask.clone())

    queue.insert_rows = spy
    rec.end_rows(torch.tensor(rows, dtype=torch.long))
    assert seen["rows"].tolist() == rows
    assert seen["q"].shape[1] == max(lengths[p] for p in rows)
    for i, p in enumerate(rows):
        gp = gamma[p] if isinstance(gamma, list) else gamma
        got = run_kernel(episodes[p], lengths[p], gp, pad=3)
        assert_identical(got, seen["q"][i, :lengths[p]].numpy(), padded=lengths[p] < seen["q"].shape[1],
                         msg=f"member {p}")
        assert seen["mask"][i].sum() == lengths[p]


def test_the_comparison_sees_a_summation_change():
    """Control: a float32 accumulation, or a scan that fuses its multiply-add (one rounding), gives
    other bits on these inputs, so the identity above constrains the arithmetic."""
    r = rewards("decades", 1500, 1)
    got = run_kernel(r, 1500, 1.0, 0)
    acc32 = np.flip(np.cumsum(np.flip(r), dtype=np.float32))
    assert not np.array_equal(bits(got), bits(acc32))
    r = rewards("decades", 300, 2)
    scan = []
    run_kernel(r, 300, 0.99, 0, scan)
    q = r.astype(np.float64).tolist()  # the doubling scan with a fused multiply-add (exact, then rounded)
    g, s = 0.99, 1
    while s < len(q):
        q = [float(Fraction(q[t + s]) * Fraction(g) + Fraction(q[t])) if t + s < len(q) else q[t]
             for t in range(len(q))]
        g, s = g * g, s * 2
    # (after the cast to float32 the two agree here: the float64 check of the scan is what sees it)
    assert not np.array_equal(scan[0], np.array(q))
    q = np.zeros(301)  # the sequential recurrence q_t = r_t + γ q_{t+1} in float64
    for t in range(299, -1, -1):
        q[t] = float(r[t]) + 0.99 * q[t + 1]
    assert not np.array_equal(scan[0], q[:300])


def test_zero_sign_after_padding():
    """The one difference: an exactly-zero return of a padded row (rewards −0.0, γ ≠ 1) is −0.0
    in the kernel and the unpadded torch scan, +0.0 in the padded torch scan."""
    r = np.array([-0.0], dtype=np.float32)
    got = run_kernel(r, 1, 0.5, 0)
    alone = reward_to_go(torch.tensor([[-0.0]], dtype=torch.float64), 0.5).to(torch.float32).numpy()[0]
    padded = reward_to_go(torch.tensor([[-0.0, 0.0]], dtype=torch.float64), 0.5).to(torch.float32).numpy()[0, :1]
    assert bits(got) == bits(alone) == bits(np.float32(-0.0))
    assert bits(padded) == bits(np.float32(0.0)) and got == padded
