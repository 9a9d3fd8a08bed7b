"""The potentials Φ(s, a), compiled: twins of :class:`~introspective_dqn.core.potential.QueuePotential`
(eq. 4, both readings) and :class:`~introspective_dqn.core.potential.DemonstrationPotential` (eq. 2), with
the Gaussian g of eq. 1 (:class:`~introspective_dqn.core.similarity.GaussianSimilarity`, diagonal σ).

A member's keys are kept as a structure of arrays, rewritten only at the slots FILTER wrote:
the whitened states ``kx [P, d, C]`` (``s · (1/σ)``, the same float32 multiply as the torch
whitening), the q values ``kq [P, C]``, the actions ``ka [P, C]`` (−1: an empty slot) and per
action ``klog [P, A, C]`` = ``log q`` where the entry holds that action and q > 0, else −10³⁰
(a finite "minus infinity", whose exp is 0).

* ``max_product`` (eq. 4 as printed) with every q ≥ 0: the log-domain max
  ``Φ = ρ exp(max_i (log q_i − |x_w − y_w,i|²/2))`` — one ``exp`` per query, the identity the
  torch fast path uses (module docstring of :mod:`introspective_dqn.core.potential`); the fused loop
  takes it over per-action lists of the entries (:func:`log_phi`, bitwise the same value);
* ``max_product`` with a q < 0 in the member's queue: ``max_i g_i q_i`` over the matching entries,
  g flushed to 0 below e^−80 as the torch kernel does;
* ``nearest`` (the §3.2 text): ``ρ g_j q_j`` of the matching entry nearest to s (the first in
  storage order on a tie);
* the demonstration potential (eq. 2): ``ρ max_i g_i`` over the demos with the queried action,
  whose keys are kept per action (they never change).

Φ is 0 where no entry has the queried action.  The distance is summed as ``Σ (x_w − y_w)²``
rather than torch's GEMM expansion ``|x_w|² − 2 x_w·y_w + |y_w|²``, so Φ agrees to float32
rounding, with the compiled side the more accurate one (the bound is in tests/kernels).
"""

from __future__ import annotations

import math

import numpy as np

from ._ops import njit

MAX_PRODUCT = 0
NEAREST = 1
_UNDERFLOW = np.float32(-80.0)
_G_MIN = np.float32(1.9e-35)
#: "no entry": a finite minus infinity (exp of it is 0), so the log-domain max may assume finite values
_NO_MATCH = np.float32(-1e30)


@njit(inline="always")
def _g(expo):
    """Twin of GaussianSimilarity.from_keys' clamp and flush for one exponent ``−|Δ|²/2``."""
    if expo > 0.0:
        expo = np.float32(0.0)
    if expo < _UNDERFLOW:
        return np.float32(0.0)
    g = np.float32(math.exp(expo))
    return np.float32(0.0) if g <= _G_MIN else g


@njit(inline="always")
def _lane_max(e, C):
    """``max(e[:C])`` (at least −10³⁰) in 8 independent lanes: a max is exact in any order, and
    eight chains run 5.7× faster here than one."""
    b0 = b1 = b2 = b3 = b4 = b5 = b6 = b7 = _NO_MATCH
    n8 = C - C % 8
    for c in range(0, n8, 8):
        v = e[c]
        b0 = v if v > b0 else b0
        v = e[c + 1]
        b1 = v if v > b1 else b1
        v = e[c + 2]
        b2 = v if v > b2 else b2
        v = e[c + 3]
        b3 = v if v > b3 else b3
        v = e[c + 4]
        b4 = v if v > b4 else b4
        v = e[c + 5]
        b5 = v if v > b5 else b5
        v = e[c + 6]
        b6 = v if v > b6 else b6
        v = e[c + 7]
        b7 = v if v > b7 else b7
    best = max(max(max(b0, b1), max(b2, b3)), max(max(b4, b5), max(b6, b7)))
    for c in range(n8, C):
        best = max(best, e[c])
    return best


@njit(inline="always")
def _subtract_half_sq(kx, xw, e, C):
    """``e[c] −= |xw − kx[:, c]|²/2`` for the first C keys (``kx [d, ≥C]``); vectorises."""
    for k in range(kx.shape[0]):
        xk = xw[k]
        row = kx[k]
        for c in range(C):
            diff = xk - row[c]
            e[c] -= np.float32(0.5) * diff * diff


@njit
def _log_max(lg, kx, xw, e, C):
    """``max_c (lg[c] − |xw − kx[:, c]|²/2)`` over the first C keys (``e [≥ C]`` work space): the
    log of eq. 4's max before ρ."""
    for c in range(C):
        e[c] = lg[c]
    _subtract_half_sq(kx, xw, e, C)
    return _lane_max(e, C)


@njit
def _near_max(kx, xw, e, C):
    """``max_c −|xw − kx[:, c]|²/2`` over the first C keys: the log of eq. 2's max of g."""
    for c in range(C):
        e[c] = np.float32(0.0)
    _subtract_half_sq(kx, xw, e, C)
    return _lane_max(e, C)


@njit
def write_key(kx, kq, ka, klog, kneg, p, slot, obs, action, q, valid, inv_sigma):
    """Bring member ``p``'s key at ``slot`` up to date with the queue entry ``(obs [d], action, q,
    valid)``; ``inv_sigma [d]`` the member's ``1/σ`` (float32); ``kneg [P]`` counts the member's
    valid entries with q < 0."""
    A = klog.shape[1]
    if ka[p, slot] >= 0 and kq[p, slot] < 0.0:
        kneg[p] -= 1
    for k in range(kx.shape[1]):
        kx[p, k, slot] = obs[k] * inv_sigma[k]
    for a in range(A):
        klog[p, a, slot] = _NO_MATCH
    if valid and action >= 0:
        ka[p, slot] = action
        kq[p, slot] = q
        if q < 0.0:
            kneg[p] += 1
        if action < A and q > 0.0:
            klog[p, action, slot] = np.float32(math.log(q))
    else:
        ka[p, slot] = -1
        kq[p, slot] = np.float32(0.0)


@njit
def build_keys(qobs, qaction, qq, qvalid, inv_sigma, kx, kq, ka, klog, kneg):
    """All members' keys from their queues (``inv_sigma [P|1, d]``): at the start of a run and
    after a resume."""
    P, C = qq.shape
    for p in range(P):
        kneg[p] = 0
        ka[p, :] = -1
        kq[p, :] = 0.0
        inv = inv_sigma[p if inv_sigma.shape[0] > 1 else 0]
        for c in range(C):
            write_key(kx, kq, ka, klog, kneg, p, c, qobs[p, c], qaction[p, c], qq[p, c], qvalid[p, c], inv)


@njit
def queue_phi(kx, kq, ka, klog, kneg, p, x, action, inv_sigma, mode, rho, xw, e):
    """Φ(x, action) of member ``p`` (eq. 4, before nothing: ρ included); ``x [d]`` float32,
    ``xw [d]`` float32 and ``e [C]`` float32 are work space."""
    d = kx.shape[1]
    C = kx.shape[2]
    A = klog.shape[1]
    if action < 0 or action >= A:
        return np.float32(0.0)
    for k in range(d):
        xw[k] = x[k] * inv_sigma[k]
    if mode == MAX_PRODUCT and kneg[p] == 0:
        return np.float32(math.exp(_log_max(klog[p, action], kx[p], xw, e, kx.shape[2]))) * rho
    # the masked kernel: matching entries only
    for c in range(C):
        e[c] = np.float32(0.0)
    for k in range(d):
        xk = xw[k]
        row = kx[p, k]
        for c in range(C):
            diff = xk - row[c]
            e[c] += diff * diff
    found = False
    best = np.float32(0.0)
    if mode == NEAREST:
        near = np.float32(np.inf)
        j = -1
        for c in range(C):
            if ka[p, c] == action and e[c] < near:
                near = e[c]
                j = c
        if j < 0:
            return np.float32(0.0)
        return _g(np.float32(-0.5) * near) * kq[p, j] * rho
    for c in range(C):
        if ka[p, c] == action:
            v = _g(np.float32(-0.5) * e[c]) * kq[p, c]
            if not found or v > best:
                best = v
                found = True
    return best * rho if found else np.float32(0.0)


def demo_key_arrays(Pk: int, n_actions: int, d: int, N: int) -> tuple:
    """Empty keys of :func:`build_demo_keys` for N demos: ``(dx [Pk, A, d, N], dn [A])``."""
    return np.zeros((Pk, n_actions, d, N), np.float32), np.zeros(n_actions, np.int64)


@njit
def build_demo_keys(obs, action, n_actions, inv_sigma, dx, dn):
    """Keys of the demonstration potential, per action: the whitened states of the demos with
    action a in ``dx[p, a, :, :dn[a]]`` (in demo order), ``Pk`` = rows of ``inv_sigma`` (1: shared).
    The demos do not change, so each query reads only its action's demos."""
    N, d = obs.shape
    dn[:] = 0
    for i in range(N):
        a = action[i]
        if a < 0 or a >= n_actions:
            continue
        j = dn[a]
        for p in range(inv_sigma.shape[0]):
            for k in range(d):
                dx[p, a, k, j] = obs[i, k] * inv_sigma[p, k]
        dn[a] = j + 1


@njit
def demo_phi(dx, dn, p, x, action, inv_sigma, rho, xw, e):
    """RLfD's Φ(x, action) = ρ max_i g(x, s^d_i) over the demos with that action (eq. 2) for member
    ``p`` (keys row ``p``, or row 0 when shared); work space as :func:`queue_phi`."""
    row_p = p if dx.shape[0] > 1 else 0
    if action < 0 or action >= dn.shape[0] or dn[action] == 0:
        return np.float32(0.0)
    for k in range(xw.shape[0]):
        xw[k] = x[k] * inv_sigma[k]
    return _g(_near_max(dx[row_p, action], xw, e, dn[action])) * rho


# ------------------------------------------------------------------ per-action compact keys
# The log-domain max of eq. 4 reads only the entries that hold the queried action, so each
# member also keeps, per action, a compact list of those entries (q > 0): whitened states
# ``ax [P, A, d, C]``, ``log q`` in ``alog [P, A, C]``, their count ``an [P, A]``, each list
# position's slot ``aslot [P, A, C]`` and each slot's position ``apos [P, C]`` (−1: in no list).
# A write removes the slot's old entry (the list's last entry moves into its place) and appends
# the new one.  The max runs over the same values as over all C slots, so Φ is bitwise the same.

@njit
def compact_write(ax, alog, an, apos, aslot, kx, ka, kq, p, slot):
    """Bring member ``p``'s per-action lists up to date with its key at ``slot`` (after
    :func:`write_key`)."""
    i = apos[p, slot]
    if i >= 0:  # out of its old list: the last entry takes its place
        a_old = -1
        for a in range(aslot.shape[1]):
            if i < an[p, a] and aslot[p, a, i] == slot:
                a_old = a
                break
        last = an[p, a_old] - 1
        if i != last:
            moved = aslot[p, a_old, last]
            for k in range(ax.shape[2]):
                ax[p, a_old, k, i] = ax[p, a_old, k, last]
            alog[p, a_old, i] = alog[p, a_old, last]
            aslot[p, a_old, i] = moved
            apos[p, moved] = i
        an[p, a_old] = last
        apos[p, slot] = -1
    a = ka[p, slot]
    if a >= 0 and a < aslot.shape[1] and kq[p, slot] > 0.0:
        j = an[p, a]
        for k in range(ax.shape[2]):
            ax[p, a, k, j] = kx[p, k, slot]
        alog[p, a, j] = np.float32(math.log(kq[p, slot]))
        aslot[p, a, j] = slot
        apos[p, slot] = j
        an[p, a] = j + 1


@njit
def build_compact(kx, ka, kq, ax, alog, an, apos, aslot):
    """Every member's per-action lists from its keys (:func:`build_keys` first)."""
    an[:] = 0
    apos[:] = -1
    for p in range(kx.shape[0]):
        for c in range(kx.shape[2]):
            compact_write(ax, alog, an, apos, aslot, kx, ka, kq, p, c)


@njit
def log_phi(ax, alog, an, p, x, action, inv_sigma, rho, xw, e):
    """Φ(x, action) of member ``p`` on the log-domain path (``max_product``, every q ≥ 0) over its
    list of that action's entries: bitwise :func:`queue_phi`'s value."""
    if action < 0 or action >= an.shape[1]:
        return np.float32(0.0)
    for k in range(xw.shape[0]):
        xw[k] = x[k] * inv_sigma[k]
    return np.float32(math.exp(_log_max(alog[p, action], ax[p, action], xw, e, an[p, action]))) * rho
