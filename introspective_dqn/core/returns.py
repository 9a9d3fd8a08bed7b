"""Monte Carlo returns of finished episodes (paper §3.1, eq. 3; Alg. 1 lines 18-21).

For an episode ``r_0 .. r_{T-1}`` ending in a terminal state the estimate stored
with each ``(s_t, a_t)`` is

    q_t = sum_{k=t}^{T-1} gamma^(k-t) r_k .

(The paper prints ``r_t`` inside the sum of eq. 3; the sum over ``k`` only makes
sense with ``r_k``, which is also what Alg. 1 lines 19-20 accumulate.)

Computation: the linear recurrence ``q_t = r_t + gamma q_{t+1}`` is solved by a
Hillis-Steele suffix scan in float64: after step ``j`` each ``q_t`` holds the
discounted sum of the next ``2^(j+1)`` rewards, via
``q_t += gamma^(2^j) * q_{t+2^j}``.  That is ``ceil(log2 T)`` whole-tensor ops
(about 10 for T = 1000; the only Python loop is over these doubling steps, never
over time steps, batch items or members), uses only non-negative powers
``gamma^(2^j) <= 1`` (no overflow or underflow trouble for any gamma in [0, 1] and
any T, unlike the ``gamma^-t``-scaled cumsum), and sums pairwise (accurate for
gamma = 1 and long T).
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["monte_carlo_returns", "lengths_to_mask", "reward_to_go"]


def lengths_to_mask(lengths: Tensor, T: int) -> Tensor:
    """``[..., T]`` bool prefix mask, True for the first ``lengths[...]`` steps."""
    return torch.arange(T, device=lengths.device) < lengths[..., None]


def monte_carlo_returns(
    reward: Tensor,
    gamma: float | Tensor,
    mask: Tensor | None = None,
    lengths: Tensor | None = None,
) -> Tensor:
    """Discounted reward-to-go ``q_t = sum_{k>=t} gamma^(k-t) r_k`` along the last axis.

    Args:
        reward: ``[..., T]`` rewards (any real dtype).
        gamma: discount in ``[0, 1]``; a float, or a tensor broadcastable to
            ``reward.shape[:-1]`` (e.g. one gamma per population member).
        mask: optional ``[..., T]`` bool *prefix* mask (True for the steps of the
            episode, False for padding after its end).
        lengths: optional ``[...]`` integer episode lengths (alternative to ``mask``).

    Returns:
        ``[..., T]`` returns, in ``reward``'s dtype if it is floating point else
        float32.  Padded steps contribute nothing and get ``q = 0``.  Computed
        internally in float64.
    """
    if not isinstance(reward, Tensor) or reward.dim() < 1:
        raise ValueError("monte_carlo_returns: reward must be a tensor with a time axis [..., T]")
    if reward.dtype == torch.bool or reward.is_complex():
        raise ValueError(f"monte_carlo_returns: reward must be real, got {reward.dtype}")
    if mask is not None and lengths is not None:
        raise ValueError("monte_carlo_returns: give at most one of mask and lengths")
    out_dtype = reward.dtype if reward.is_floating_point() else torch.float32
    T = reward.shape[-1]
    if lengths is not None:
        if tuple(lengths.shape) != tuple(reward.shape[:-1]) or lengths.is_floating_point():
            raise ValueError(
                f"monte_carlo_returns: lengths must be integer with shape {tuple(reward.shape[:-1])}, "
                f"got {lengths.dtype} {tuple(lengths.shape)}"
            )
        if bool(((lengths < 0) | (lengths > T)).any()):
            raise ValueError(f"monte_carlo_returns: lengths must lie in [0, T={T}]")
        mask = lengths_to_mask(lengths.to(reward.device), T)
    if mask is not None:
        if tuple(mask.shape) != tuple(reward.shape) or mask.dtype != torch.bool:
            raise ValueError(
                f"monte_carlo_returns: mask must be bool with shape {tuple(reward.shape)}, "
                f"got {mask.dtype} {tuple(mask.shape)}"
            )
        if T > 1 and bool((mask[..., 1:] & ~mask[..., :-1]).any()):
            raise ValueError(
                "monte_carlo_returns: mask must be a prefix mask (True steps, then only False padding)"
            )
    if isinstance(gamma, Tensor):
        g = gamma.to(device=reward.device, dtype=torch.float64)
        if bool(((g < 0) | (g > 1) | torch.isnan(g)).any()):
            raise ValueError("monte_carlo_returns: gamma must lie in [0, 1]")
        g = g[..., None]  # broadcast over the time axis
    else:
        if not 0.0 <= float(gamma) <= 1.0:
            raise ValueError(f"monte_carlo_returns: gamma must lie in [0, 1], got {gamma!r}")
        g = float(gamma)

    q = reward.to(torch.float64)
    if mask is not None:
        q = torch.where(mask, q, torch.zeros_like(q))
    else:
        q = q.clone()
    q = reward_to_go(q, g)
    if mask is not None:
        q = torch.where(mask, q, torch.zeros_like(q))
    return q.to(out_dtype)


def reward_to_go(q: Tensor, g: float | Tensor) -> Tensor:
    """The unchecked core of :func:`monte_carlo_returns`: ``[..., T]`` float64 rewards (zero
    padded) to ``sum_{k>=t} g^(k-t) r_k``; ``g`` a float or a ``[..., 1]`` float64 tensor.

    ``g == 1`` (the paper's CartPole): a reversed cumulative sum.  Otherwise a log-depth
    doubling scan, ``ceil(log2 T)`` rounds of one multiply-add each (no ``g^-t`` rescaling,
    which would overflow for long episodes).  A tensor ``g`` (one γ per row, e.g. per
    population member) gives each row what the float ``g`` of that row gives, bitwise:
    rows with ``g == 1`` take the cumulative sum, the others the scan.
    """
    if isinstance(g, float) and g == 1.0:
        return q.flip(-1).cumsum(-1).flip(-1)
    scan = _doubling_scan(q, g)
    if isinstance(g, Tensor):
        one = g == 1.0
        if bool(one.any()):  # those rows as the float path computes them (a sum, not the scan)
            return torch.where(one, q.flip(-1).cumsum(-1).flip(-1), scan)
    return scan


def _doubling_scan(q: Tensor, g: float | Tensor) -> Tensor:
    T = q.shape[-1]
    shift = 1
    while shift < T:
        # q_t += gamma^shift * q_{t+shift}  (q beyond T is 0); uses the old q.
        tail = q[..., shift:] * g
        q = torch.cat([q[..., :-shift] + tail, q[..., T - shift :]], dim=-1)
        g = g * g
        shift *= 2
    return q
