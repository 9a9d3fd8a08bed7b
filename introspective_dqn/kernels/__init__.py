"""Compiled CPU kernels of the tile Q(λ) path (numba, ``nopython``, ``cache=True``).

Each module shadows one torch module of the paper core and each kernel names its torch twin,
the equation or the algorithm line it implements.  The torch code stays the readable reference
(and the CUDA path); ``tests/kernels/`` pairs every kernel with its twin.

=========================  ==========================================  ==============================
kernel module              torch twin                                  paper
=========================  ==========================================  ==============================
``kernels.rng``            :mod:`introspective_dqn.core.rng`                (plumbing: counter-based RNG)
``kernels.tile``           :mod:`introspective_dqn.qfunctions.tile`    §4.1 tile coding, linear Q
``kernels.q_lambda``       :mod:`introspective_dqn.learners.q_lambda`  Alg. 1 lines 7, 12, 13
``kernels.returns``        :mod:`introspective_dqn.core.returns`            eq. 3, Alg. 1 lines 18–21
``kernels.queue``          :mod:`introspective_dqn.core.queue`              Alg. 2 FILTER
``kernels.potential``      :mod:`introspective_dqn.core.potential`          eqs. 1, 2, 4
``kernels.cartpole``       :mod:`introspective_dqn.envs.cartpole`      §4.1 (gymnasium's physics)
``kernels.fused``          :mod:`introspective_dqn.runners.q_lambda`   Alg. 1, the whole step
=========================  ==========================================  ==============================

The kernels work in place on the storage of the same tensors the torch path owns
(``Tensor.numpy()`` shares memory), so state dicts and checkpoints keep their layout.
"""

from __future__ import annotations

__all__ = ["available"]


def available() -> str | None:
    """None where numba can be imported, else the reason it cannot (one line)."""
    try:
        import numba  # noqa: F401
    except Exception as e:  # pragma: no cover - numba is a dependency
        return f"numba cannot be imported ({type(e).__name__}: {e})"
    return None
