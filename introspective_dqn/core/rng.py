"""Counter-based random numbers, one independent stream per population member.

Not from the paper: this is the plumbing that lets P seeds train as one batch
while member k's results stay bitwise identical to a single run with seed
``s + k`` (the population contract).

``torch.Generator`` is one stream per generator, so drawing one number per
member from P generators needs a Python loop over seeds.  Instead a random
number here is a pure function of ``(member seed, counter, lane)``: a 32-bit
integer hash (Thomas Mueller's ``0x45d9f3b`` mixer, applied in two keyed
rounds) evaluated as ordinary tensor ops.  The caller passes the counter, e.g.
the member's own step number, so the numbers a member sees never depend on
what the other members did, on the population size, or on the device.

All arithmetic stays below 2**63 in int64, so results are identical on CPU and
CUDA.
"""

from __future__ import annotations

import enum

import torch


class Purpose(enum.IntEnum):
    """What a learner draws a step's random numbers for (the lane of its counter).

    A learner at step t draws its actions at counter ``t * LANES_PER_STEP + purpose``, so the
    two draws of one step are unrelated and a member's numbers depend only on its own seed
    and step.  The purposes from :attr:`SELF_IMITATION` on are not lanes of that layout (it
    stays two counters a step, so adding one changes no earlier draw): each draws from its own
    stream, :func:`purpose_keys` of the member keys, at a counter of its own.
    """

    #: ε-greedy a′ in s′ (Alg. 1 line 12)
    NEXT_ACTION = 0
    #: ε-greedy first action of a new episode (Alg. 1 line 7)
    RESET_ACTION = 1
    #: self-imitation's draw of stored queue entries (its own stream, :func:`purpose_keys`)
    SELF_IMITATION = 2


#: counters a learner uses per step for its actions (:attr:`Purpose.NEXT_ACTION` and
#: :attr:`Purpose.RESET_ACTION`; the later purposes have streams of their own)
LANES_PER_STEP = 2

_MASK32 = 0xFFFFFFFF
_MUL = 0x45D9F3B  # < 2**27, so a 32-bit value times it stays below 2**59
_GOLDEN = 0x9E3779B9


def _mix32(x: torch.Tensor) -> torch.Tensor:
    """Bijective 32-bit avalanche mixer on int64 tensors holding uint32 values."""
    x = ((x >> 16) ^ x) * _MUL & _MASK32
    x = ((x >> 16) ^ x) * _MUL & _MASK32
    return (x >> 16) ^ x


def member_keys(seeds: torch.Tensor) -> torch.Tensor:
    """Derive a 32-bit stream key for each member seed ``[P]`` (int64)."""
    s = seeds.to(torch.int64) & _MASK32
    return _mix32(_mix32(s) ^ _GOLDEN)


def purpose_keys(keys: torch.Tensor, purpose: Purpose | int) -> torch.Tensor:
    """The member stream keys ``[P]`` of ``purpose``'s own stream, derived from ``keys [P]``
    (:func:`member_keys`): a keyed remix, so the stream's numbers are unrelated to those of the
    member's action lanes at every counter."""
    return _mix32(keys ^ ((int(purpose) * _GOLDEN) & _MASK32))


def uniform(keys: torch.Tensor, counter: torch.Tensor | int, n: int) -> torch.Tensor:
    """``[P, n]`` float32 uniforms in ``[0, 1)`` for stream ``keys [P]`` at ``counter``.

    ``counter`` is an int or a ``[P]`` int64 tensor.  Different ``(counter, lane)``
    pairs give unrelated numbers; the caller must not reuse a counter value for
    a different purpose (see :class:`introspective_dqn.learners.q_lambda` for
    the counter layout it uses).
    """
    if not torch.is_tensor(counter):
        counter = torch.full_like(keys, int(counter))
    return _hash_uniform(keys[:, None], counter.to(torch.int64)[:, None], n)


def uniform_grid(keys: torch.Tensor, counters: torch.Tensor, n: int) -> torch.Tensor:
    """``[P, S, n]`` uniforms for every member at each of the ``S`` counters.

    ``uniform_grid(k, c, n)[:, s]`` equals ``uniform(k, c[s], n)``: drawing a
    block of future steps at once gives the same numbers as drawing them one by one.
    """
    return _hash_uniform(keys[:, None, None], counters.to(torch.int64)[None, :, None], n)


def _hash_uniform(keys: torch.Tensor, counter: torch.Tensor, n: int) -> torch.Tensor:
    lanes = torch.arange(n, device=keys.device, dtype=torch.int64)
    c = (counter * n + lanes) & _MASK32
    h = _mix32(c ^ keys)
    h = _mix32((h + keys * 0x2545F491 + 0x632BE5AB) & _MASK32)
    return (h >> 8).to(torch.float32) * (1.0 / (1 << 24))
