"""State-action potentials built from stored states (paper §3.2 eq. 4; §2.3 eq. 2), one module each:

* :mod:`~introspective_dqn.core.potential.kernel`: the masked max that both equations share
  (:func:`masked_max_potential`), the :class:`Potential` protocol, and the checks every potential makes;
* :mod:`~introspective_dqn.core.potential.queue_potential`: :class:`QueuePotential`, eq. 4 over the
  agent's experience queue, ``Phi(s, a) = rho * max_{(s_i, a_i = a) in PQ} g(s, s_i, Sigma) * q_i``;
* :mod:`~introspective_dqn.core.potential.embedding`: :class:`EmbeddingQueuePotential`, eq. 4 under the
  penultimate-layer similarity;
* :mod:`~introspective_dqn.core.potential.demonstrations`: :class:`DemonstrationPotential`, RLfD's
  static eq. 2, ``Phi(s, a) = rho * max_{(s^d, a^d = a)} g(s, s^d, Sigma)``.
"""

from introspective_dqn.core.potential.demonstrations import DemonstrationPotential
from introspective_dqn.core.potential.embedding import EmbeddingQueuePotential
from introspective_dqn.core.potential.kernel import (
    DEFAULT_MAX_ELEMENTS,
    PhiTrace,
    Potential,
    action_penalty_table,
    masked_max_potential,
    phi_at,
)
from introspective_dqn.core.potential.queue_potential import QueuePotential

__all__ = [
    "Potential",
    "phi_at",
    "QueuePotential",
    "DemonstrationPotential",
    "masked_max_potential",
    "action_penalty_table",
    "DEFAULT_MAX_ELEMENTS",
    "EmbeddingQueuePotential",
    "PhiTrace",
]
