"""``kernels.rng`` (``member_key``, ``uniform``) against its torch twin ``introspective_dqn.core.rng``
(``member_keys``, ``uniform``, ``uniform_grid``).

Asserted: **bit-identical** results.  The member keys are equal as integers and every float32
uniform has the same bit pattern (compared as int32), for arbitrary int64 seeds (negative ones,
ones above 2**32 that fold onto the same low 32 bits, the extremes), counters up to ~2**40 (also
just around multiples of 2**32, where ``counter · n + lane`` wraps in the 32-bit mask), every lane
of draws of width n = 1 … 17, and per-member counters.
"""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from introspective_dqn.core import rng
from introspective_dqn.kernels import rng as krng

INT64 = st.integers(-(2**63), 2**63 - 1)
# seeds: anything an int64 holds, with the interesting ones drawn often
SEEDS = st.one_of(
    st.integers(-(2**40), 2**40),
    INT64,
    st.sampled_from([0, 1, -1, 2**31 - 1, 2**31, 2**32 - 1, 2**32, 2**32 + 1, -(2**32), 2**63 - 1, -(2**63)]),
)
# counters: small, up to ~2**40, and around multiples of 2**32 (the mask of counter * n + lane)
COUNTERS = st.one_of(
    st.integers(0, 1000),
    st.integers(0, 2**40),
    st.builds(lambda m, o: max(0, m * 2**32 + o), st.integers(0, 256), st.integers(-40, 40)),
)


def bits(a) -> np.ndarray:
    """The float32 values' bit patterns (so that e.g. a value that only prints the same fails)."""
    return np.ascontiguousarray(np.asarray(a, dtype=np.float32)).view(np.int32)


def kernel_draws(key: int, counter: int, n: int) -> np.ndarray:
    return np.array([krng.uniform(np.int64(key), np.int64(counter), np.int64(n), np.int64(lane))
                     for lane in range(n)], dtype=np.float32)


@settings(max_examples=200, deadline=None)
@given(seeds=st.lists(SEEDS, min_size=1, max_size=6))
def test_member_key_is_member_keys(seeds):
    torch_keys = rng.member_keys(torch.tensor(seeds, dtype=torch.int64)).tolist()
    kernel_keys = [int(krng.member_key(np.int64(s))) for s in seeds]
    assert kernel_keys == torch_keys
    assert all(0 <= k < 2**32 for k in kernel_keys)
    # a seed and the seed 2**32 away share a key (only the low 32 bits are used)
    for s, k in zip(seeds, kernel_keys, strict=True):
        folded = s + 2**32 if s + 2**32 < 2**63 else s - 2**32
        assert int(krng.member_key(np.int64(folded))) == k


@settings(max_examples=200, deadline=None)
@given(seeds=st.lists(SEEDS, min_size=1, max_size=4), counter=COUNTERS, n=st.integers(1, 17))
def test_uniform_bit_identical_every_lane(seeds, counter, n):
    keys = rng.member_keys(torch.tensor(seeds, dtype=torch.int64))
    want = rng.uniform(keys, counter, n).numpy()  # [P, n]
    for p, key in enumerate(keys.tolist()):
        got = kernel_draws(key, counter, n)
        np.testing.assert_array_equal(bits(got), bits(want[p]))
        assert ((got >= 0.0) & (got < 1.0)).all()


@settings(max_examples=100, deadline=None)
@given(seeds=st.lists(SEEDS, min_size=1, max_size=4), data=st.data(), n=st.integers(1, 9))
def test_uniform_per_member_counters(seeds, data, n):
    """``rng.uniform`` with a ``[P]`` counter tensor: member p at its own counter."""
    P = len(seeds)
    counters = data.draw(st.lists(COUNTERS, min_size=P, max_size=P))
    keys = rng.member_keys(torch.tensor(seeds, dtype=torch.int64))
    want = rng.uniform(keys, torch.tensor(counters, dtype=torch.int64), n).numpy()
    for p, key in enumerate(keys.tolist()):
        np.testing.assert_array_equal(bits(kernel_draws(key, counters[p], n)), bits(want[p]))


@settings(max_examples=60, deadline=None)
@given(seeds=st.lists(SEEDS, min_size=1, max_size=3), start=COUNTERS, S=st.integers(1, 12),
       n=st.integers(1, 8), stride=st.integers(1, 3), purpose=st.integers(0, 2))
def test_uniform_grid_bit_identical(seeds, start, S, n, stride, purpose):
    """``uniform_grid`` at the learners' counters ``step · stride + purpose`` (stride 2: Q(λ))."""
    keys = rng.member_keys(torch.tensor(seeds, dtype=torch.int64))
    counters = (torch.arange(S, dtype=torch.int64) + start) * stride + purpose
    grid = rng.uniform_grid(keys, counters, n).numpy()  # [P, S, n]
    for p, key in enumerate(keys.tolist()):
        for s, c in enumerate(counters.tolist()):
            np.testing.assert_array_equal(bits(kernel_draws(key, c, n)), bits(grid[p, s]))


def test_the_comparison_sees_a_lane_or_counter_off_by_one():
    """Control: neighbouring lanes, counters and keys give other bits, so an off-by-one in the
    kernel's lane or counter arithmetic cannot pass the tests above."""
    keys = rng.member_keys(torch.tensor([0, 1, 2**33, -5]))
    for key in keys.tolist():
        for counter in (0, 7, 2**40):
            row = kernel_draws(key, counter, 6)
            assert len(set(bits(row).tolist())) == 6  # every lane differs
            assert not np.array_equal(bits(row), bits(kernel_draws(key, counter + 1, 6)))
            assert not np.array_equal(bits(row[1:]), bits(kernel_draws(key, counter, 7)[2:]))
            assert not np.array_equal(bits(row), bits(kernel_draws(key ^ 1, counter, 6)))
