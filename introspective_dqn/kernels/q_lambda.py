"""Watkins Q(λ) with replacing traces over a truncated ring, compiled: twins of
:func:`~introspective_dqn.learners.q_lambda.epsilon_greedy` (with
:meth:`~introspective_dqn.learners.q_lambda.WatkinsQLambda.act`'s draws) and
:meth:`~introspective_dqn.learners.q_lambda.WatkinsQLambda.update` for one member (Alg. 1 lines 7,
12 and 13).

The ring, its per-member length ``K_k`` (slot ``t mod K_k``), the cut after an exploratory a′ or
an episode end, and the float32 arithmetic are the torch learner's: δ's bootstrap is the same
fused multiply-add, the trace decays by the same float32 γλ, each weight moves by
``trace · (δ · α/n)`` in ring order.  Only Q's 16-term sum is taken in another order (see
:func:`~introspective_dqn.kernels.tile.linear_q`).
"""

from __future__ import annotations

import numpy as np

from ._ops import fma32, njit
from .rng import uniform

NEXT_ACTION = 0
RESET_ACTION = 1
LANES_PER_STEP = 2


@njit(inline="always")
def epsilon_greedy(q, key, t, purpose, epsilon):
    """ε-greedy action in ``q [A]`` at step ``t`` for ``purpose`` (the counter ``t · 2 + purpose``),
    uniform tie-breaking among the greedy actions; returns ``(action, exploratory)``, exploratory
    meaning Q(s, action) < max_b Q(s, b) (Watkins' cut)."""
    A = q.shape[0]
    counter = t * LANES_PER_STEP + purpose
    n = A + 2
    qmax = q[0]
    for a in range(1, A):
        if q[a] > qmax:
            qmax = q[a]
    greedy = 0
    best = np.float32(-1.0)
    for a in range(A):
        if q[a] == qmax:
            u = uniform(key, counter, n, 2 + a) + np.float32(1.0)
            if u > best:
                best = u
                greedy = a
    if uniform(key, counter, n, 0) < epsilon:
        r = np.int64(uniform(key, counter, n, 1) * np.float32(A))
        action = r if r < A - 1 else A - 1
    else:
        action = greedy
    return action, not (q[action] == qmax)


@njit(inline="always")
def watkins_update(w, rows, action, n_actions, reward, q_next_max, gamma, shaping, skip,
                   tr_row, tr_flat, trace, K, decay, slot, step_size):
    """One online Watkins Q(λ) step of one member (Alg. 1 line 13); returns δ.

    ``rows [T]`` member-global features of s_t, ``q_next_max`` max_b Q(s_{t+1}, b) (0 at a terminal
    s_{t+1}), ``shaping`` F, ``skip``: δ = 0 (a retired member); ``tr_row``, ``tr_flat``, ``trace``
    the member's ring, flat (``[K_max · T]``, slot k at ``k·T … k·T + T − 1``; its first ``K`` =
    K_k slots in use), ``decay`` this step's trace factor (γλ, or 0 after a cut), ``slot`` = t mod
    K_k, ``step_size`` α/n (float32)."""
    T = rows.shape[0]
    q_sa = np.float32(0.0)
    for j in range(T):
        q_sa += w[rows[j] * n_actions + action]
    delta = fma32(q_next_max, gamma, reward - q_sa)
    delta = delta + shaping
    if skip:
        delta = np.float32(0.0)
    ds = delta * step_size
    # one pass over the ring in slot order: decay by γλ (or kill after a cut), replace the entries
    # of the features s_t activates, push (s_t, a_t) with trace 1 at its slot, and move each weight
    # by trace · δα/n.  A zero trace moves nothing (w + 0 = w: a weight is never -0), so it is skipped.
    # Within a slot the traces are set first, then the weights move, in the same (slot, tiling)
    # order as the torch learner's: the traces read no weight, so the order of the weights'
    # increments, and every result, is that of one fused pass (a slot's loops split so that the
    # first has no scattered store).
    for k in range(K):
        base = k * T
        if k == slot:
            for j in range(T):
                tr_row[base + j] = rows[j]
                f = rows[j] * n_actions + action
                tr_flat[base + j] = f
                trace[base + j] = np.float32(1.0)
                w[f] += ds
            continue
        for j in range(T):
            e = trace[base + j] * decay
            if tr_row[base + j] == rows[j]:
                e = np.float32(0.0)
            trace[base + j] = e
        for j in range(T):
            e = trace[base + j]
            if e != 0.0:
                w[tr_flat[base + j]] += e * ds
    return delta
