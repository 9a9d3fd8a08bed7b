"""Counter-based random numbers, compiled: the twin of :mod:`introspective_dqn.core.rng`.

A uniform is a pure function of (member key, counter, lane): Thomas Mueller's 32-bit mixer in
two keyed rounds, on int64 values holding uint32, exactly as the torch ops compute it, so both
backends draw the same numbers (tested bit for bit).
"""

from __future__ import annotations

import numpy as np

from ._ops import njit

MASK32 = 0xFFFFFFFF
_MUL = 0x45D9F3B
_GOLDEN = 0x9E3779B9
_INV24 = np.float32(1.0 / (1 << 24))


@njit(inline="always")
def mix32(x):
    """Twin of ``rng._mix32`` (one int64 holding a uint32)."""
    x = (((x >> 16) ^ x) * _MUL) & MASK32
    x = (((x >> 16) ^ x) * _MUL) & MASK32
    return (x >> 16) ^ x


@njit
def member_key(seed):
    """Twin of ``rng.member_keys`` for one seed."""
    s = np.int64(seed) & MASK32
    return mix32(mix32(s) ^ _GOLDEN)


@njit(inline="always")
def uniform(key, counter, n, lane):
    """Twin of ``rng.uniform(keys, counter, n)[p, lane]``: a float32 in ``[0, 1)``."""
    c = (counter * n + lane) & MASK32
    h = mix32(c ^ key)
    h = mix32((h + key * 0x2545F491 + 0x632BE5AB) & MASK32)
    return np.float32(h >> 8) * _INV24
