"""Monte Carlo returns of a finished episode (paper §3.1 eq. 3, Alg. 1 lines 18–21), compiled:
the twin of :func:`~introspective_dqn.core.returns.reward_to_go` as the recorder calls it.

``q_t = Σ_{k ≥ t} γ^(k−t) r_k`` in float64, cast to float32.  γ = 1 is a reversed cumulative sum;
any other γ the same log-depth doubling scan as the torch code (``q_t += γ^(2^j) q_{t+2^j}``, the
same float64 operations in the same order), so the returns are identical, not merely close (tested;
one exception of no consequence: where torch pads a row to a longer episode and the scan's extra
rounds add ``γ · 0.0``, an exact zero return comes out +0.0 there and −0.0 here).
"""

from __future__ import annotations

import numpy as np

from ._ops import njit


@njit
def mc_returns(reward, length, gamma, out, scratch):
    """``reward [≥ length]`` float32 → ``out[:length]`` float32 returns; ``scratch [≥ length]`` float64."""
    if gamma == 1.0:
        acc = 0.0
        for t in range(length - 1, -1, -1):
            acc += np.float64(reward[t])
            out[t] = np.float32(acc)
        return
    for t in range(length):
        scratch[t] = np.float64(reward[t])
    shift = 1
    g = gamma
    while shift < length:
        # ascending, in place: q[t + shift] is still the previous round's when q[t] reads it
        for t in range(length - shift):
            scratch[t] = scratch[t] + scratch[t + shift] * g
        g = g * g
        shift *= 2
    for t in range(length):
        out[t] = np.float32(scratch[t])
