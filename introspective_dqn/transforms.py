"""Introspective shaping as a TorchRL :class:`~torchrl.envs.transforms.Transform`.

:class:`IntrospectiveShaping` can be appended to any ``TransformedEnv`` with a
flat observation and a discrete action and run under a plain
``torchrl.collectors.Collector`` (or ``env.rollout``).  Sub-env ``k`` of the
env's batch is population member ``k`` of the potential's queue (so a single,
unbatched env uses a queue of population 1).  At every step ``t`` it

* writes ``("next", "phi")`` = Φ(s_t, a_t) from the queue (eq. 4) — the
  potential of the transition's *own* state-action pair;
* writes ``("next", "phi_next")`` = Φ(s_{t+1}, â), the potential of the next
  state where no next action is taken: ``â`` is the greedy action of ``q_fn``
  (if given) or else the action maximising Φ(s_{t+1}, ·).  It is 0 where
  s_{t+1} is terminal (Φ(terminal) = 0); with ``next_action="taken"`` it is only
  computed on truncated steps (0 elsewhere), with ``"greedy"`` on every step;
* records (s_t, a_t, r_t) in an :class:`~introspective_dqn.shaping.IntrospectionRecorder`
  and, when sub-env k's episode ends (terminated or truncated), offers its Monte
  Carlo returns to member k's queue (Alg. 1 lines 18-22).  The recorder lives in
  the transform, so trajectories crossing collector-batch boundaries are
  recorded whole.  Φ of the finished step is computed *before* the insert, so
  the potential is fixed within an episode.

The shaping term F = γ Φ(s', a') − Φ(s, a) (``shaping_reward``; Φ(terminal) = 0,
truncation is not terminal) depends on the *next* action a', which a transform
only sees one step later.  Two exact choices (``shaping.next_action``):

* ``"greedy"``: a' = â (the greedy action of ``q_fn`` in s', chosen at collection
  time).  The transform then also writes ``("next", "shaping")`` and
  ``("next", "shaped_reward")`` = r + F on every step;
* ``"taken"`` (default): a' = the action actually taken in s' (the next step's
  ``("next", "phi")``), and â at a truncation, where no action is taken in s'.
  F of step t is complete once step t+1 is collected; :func:`taken_shaping`
  computes it along a trajectory and :class:`TakenShapingStream` does it over a
  stream of collector batches, holding back each batch's last step until the
  next batch arrives.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from introspective_dqn.shaping import IntrospectionRecorder, shaping_reward
from introspective_dqn.similarity import EmbeddingSimilarity

__all__ = ["IntrospectiveShaping", "BatchIntrospectiveShaping", "taken_shaping", "TakenShapingStream"]

PHI = "phi"
PHI_NEXT = "phi_next"
SHAPING = "shaping"
SHAPED_REWARD = "shaped_reward"
#: the fewest steps a batched Φ query gets (shorter batches are zero-padded): MKL rounds the rows
#: of a 5-11 row GEMM differently for one batch than for several (docs/deviations.md)
MIN_QUERY_STEPS = 16


class IntrospectiveShaping(Transform):
    """Attach Φ(s_t, a_t) to each step and keep the introspection queue up to date.

    Args:
        potential: ``phi(obs [P, B, d], action [P, B]) -> [P, B]``, e.g. a
            :class:`~introspective_dqn.potential.QueuePotential` over ``recorder.queue``.
        recorder: the episode recorder feeding the queue (None: the potential is
            static, e.g. RLfD).
        gamma: discount of F.
        n_actions: number of discrete actions.
        next_action: ``"taken"`` or ``"greedy"`` (see the module docstring).
        q_fn: ``obs [..., d] -> Q [..., A]`` for the greedy â (None: argmax of Φ).
        obs_key, action_key: where the (flat) observation and the action live;
            the action may be an index or one-hot.
    """

    def __init__(
        self,
        potential,
        recorder: IntrospectionRecorder | None,
        gamma: float,
        n_actions: int,
        next_action: str = "taken",
        q_fn: Callable[[Tensor], Tensor] | None = None,
        obs_key: str = "observation",
        action_key: str = "action",
    ) -> None:
        if next_action not in ("taken", "greedy"):
            raise ValueError(f"IntrospectiveShaping: next_action must be taken|greedy, got {next_action!r}")
        super().__init__(in_keys=[obs_key], out_keys=[PHI, PHI_NEXT])
        self.potential = potential
        self.recorder = recorder
        self.gamma = float(gamma)
        self.n_actions = int(n_actions)
        self.next_action = next_action
        self.q_fn = q_fn
        self.obs_key, self.action_key = obs_key, action_key

    # ---------------------------------------------------------------- helpers
    def _flat(self, x: Tensor, batch: torch.Size, trailing: int) -> Tensor:
        P = batch.numel()
        return x.reshape(P, *x.shape[len(batch):]) if trailing else x.reshape(P)

    def _action_index(self, a: Tensor, batch: torch.Size) -> Tensor:
        if a.dim() > len(batch):  # one-hot [..., A]
            a = a.reshape(batch.numel(), -1).argmax(-1)
        return a.reshape(batch.numel()).long()

    def _bootstrap_actions(self, obs: Tensor) -> Tensor:
        """â ``[P, T]`` in ``obs [P, T, d]``: greedy w.r.t. ``q_fn``, else argmax_a Φ(s', a)."""
        if self.q_fn is not None:
            with torch.no_grad():
                return self.q_fn(obs).argmax(-1)
        P, T, d = obs.shape
        A = self.n_actions
        acts = torch.arange(A, device=obs.device).repeat(P, T)
        phis = self.potential.phi(obs.repeat_interleave(A, dim=1), acts)
        return phis.view(P, T, A).argmax(-1)

    def _bootstrap_action(self, obs: Tensor) -> Tensor:
        """â ``[P]`` in ``obs [P, d]``."""
        return self._bootstrap_actions(obs[:, None, :])[:, 0]

    def _phi(self, obs: Tensor, action: Tensor) -> Tensor:
        return self.potential.phi(obs[:, None, :], action[:, None])[:, 0]

    # ------------------------------------------------------------------- step
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        batch = next_tensordict.batch_size
        obs = self._flat(tensordict.get(self.obs_key), batch, 1).float()
        act = self._action_index(tensordict.get(self.action_key), batch)
        nobs = self._flat(next_tensordict.get(self.obs_key), batch, 1).float()
        rew = next_tensordict.get("reward").reshape(batch.numel())
        term = next_tensordict.get("terminated").reshape(batch.numel())
        trunc = next_tensordict.get("truncated").reshape(batch.numel()) & ~term
        done = term | trunc

        phi = self._phi(obs, act)
        if self.next_action == "greedy" or bool(trunc.any()):
            phi_next = self._phi(nobs, self._bootstrap_action(nobs))
            phi_next = torch.where(term | (~trunc if self.next_action == "taken" else torch.zeros_like(term)),
                                   torch.zeros_like(phi_next), phi_next)
        else:
            phi_next = torch.zeros_like(phi)
        if self.recorder is not None:
            self.recorder.record(obs, act, rew.float())  # Alg. 1 line 14
            if bool(done.any()):
                self.recorder.end_episodes(done)  # Alg. 1 lines 18-22 (after Φ of this step)
        shape = (*batch, 1)
        next_tensordict.set(PHI, phi.reshape(shape))
        next_tensordict.set(PHI_NEXT, phi_next.reshape(shape))
        if self.next_action == "greedy":
            f = shaping_reward(phi, phi_next, self.gamma, term)
            next_tensordict.set(SHAPING, f.reshape(shape))
            next_tensordict.set(SHAPED_REWARD, (rew + f).reshape(shape).to(next_tensordict.get("reward").dtype))
        return next_tensordict

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        batch = tensordict_reset.batch_size
        if self.recorder is not None:  # a reset without a done drops the partial episode
            mask = None if tensordict is None else tensordict.get("_reset", None)
            if mask is None:
                self.recorder.reset()
            else:
                self.recorder.reset(mask.reshape(batch.numel()).to(self.recorder.length.device))
        zeros = torch.zeros((*batch, 1), dtype=torch.float32, device=tensordict_reset.device)
        for key in self._keys():
            tensordict_reset.set(key, zeros.clone())
        return tensordict_reset

    def _keys(self) -> list[str]:
        return [PHI, PHI_NEXT] + ([SHAPING, SHAPED_REWARD] if self.next_action == "greedy" else [])

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = (*observation_spec.shape, 1)
        for key in self._keys():
            observation_spec[key] = Unbounded(shape=shape, dtype=torch.float32, device=observation_spec.device)
        return observation_spec


class BatchIntrospectiveShaping(IntrospectiveShaping):
    """:class:`IntrospectiveShaping` for whole collector batches: a ``Collector(postproc=...)``.

    Same arguments and the same outputs (``("next", "phi")``, ``("next", "phi_next")``
    and, with ``"greedy"``, ``("next", "shaping")`` / ``("next", "shaped_reward")``), with
    the same semantics: Φ(s_t, a_t) under the queue as it stands at step t, the episode
    offered to the queue when it ends, Φ of its last step computed before that.  Instead of
    one Φ query per env step it processes a ``[..., T]`` batch (time last, the env batch
    flattened into members) in *rounds*: round k covers, for every sub-env, the steps
    between its k-th and (k+1)-th episode end in the batch; round 0 is one Φ query of all
    members' T steps, round k > 0 one query of the members with steps in it (whose queues just
    changed; ``phi_rows``), each with one
    :meth:`~introspective_dqn.shaping.IntrospectionRecorder.record_steps` and one
    ``end_episodes``.  A batch with no episode end is one round, so the Python loop runs
    over episode ends (usually 0-2 per batch), never over steps, and the queue's keys are
    read once per round instead of once per step (measured in ``benchmarks/bench_dqn.py``).

    It takes :class:`IntrospectiveShaping`'s arguments; appended to an env it behaves as that
    per-step transform, and as a collector postproc it shapes whole batches.  As a postproc it
    never sees the env's resets: the recorder must start empty (a fresh instance, or
    ``recorder.reset()``) when a new collector starts, and the collector must not reset
    mid-episode (``reset_at_each_iter=False``, the default).
    """

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        shape = td.batch_size
        T = shape[-1]
        P = shape[:-1].numel()
        obs = td.get(self.obs_key).reshape(P, T, -1).float()
        act = td.get(self.action_key)
        act = (act.reshape(P, T, -1).argmax(-1) if act.dim() > len(shape) else act.reshape(P, T)).long()
        nobs = td.get(("next", self.obs_key)).reshape(P, T, -1).float()
        rew = td.get(("next", "reward")).reshape(P, T).float()
        term = td.get(("next", "terminated")).reshape(P, T)
        trunc = td.get(("next", "truncated")).reshape(P, T) & ~term
        done = term | trunc
        seg = torch.cumsum(done, 1) - done.long()  # episode ends before step t, per sub-env
        n_rounds = int(seg[:, -1].max()) + 1
        # an embedding similarity whose embedding function embeds all members at once takes them all
        sim = getattr(self.potential, "similarity", None)
        embedded = isinstance(sim, EmbeddingSimilarity)
        by_rows = self.__dict__.get("_by_rows")
        if by_rows is None:
            by_rows = self.__dict__["_by_rows"] = not embedded or _embeds_rows(sim)
        # queries padded to MIN_QUERY_STEPS steps: the GEMMs behind Φ (and an MLP's â) then round
        # a member's rows the same whatever the number of members queried with it.  Not with an
        # embedding similarity: its Φ GEMM is 12x raw's (H + 3 = 87 columns, not d + 3 = 7), the
        # padding would add 60 % to it, and its queue's slot order already rounds P-dependently
        pad = 0 if embedded else max(0, MIN_QUERY_STEPS - T)
        obs_q, act_q, nobs_q = (torch.cat([x, x.new_zeros(P, pad, *x.shape[2:])], 1) if pad else x
                                for x in (obs, act, nobs))

        def phi_of(rows, o, a):  # Φ [R, T] of the members ``rows`` (None: all) under their queues now
            if rows is None:
                return self.potential.phi(o, a)[:, :T]
            return self.potential.phi_rows(rows, o.index_select(0, rows), a.index_select(0, rows))[:, :T]

        # with an embedding similarity, Φ(s, a) of round k > 0 updates round k - 1's query of the
        # same rows over the new queue entries only (QueuePotential.phi_rows_update): its
        # [R, T, 87] x [R, 87, C] GEMM is the shaping's costliest op. Raw similarity's GEMM is 12x
        # smaller, and the update's ~30 small ops would cost about what they save
        traced = embedded and hasattr(self.potential, "phi_rows_update")
        trace = None

        def phi_sa(rows):
            nonlocal trace
            if not traced:
                return phi_of(rows, obs_q, act_q)
            if rows is None:
                out, trace = self.potential.phi_traced(obs_q, act_q)
                return out[:, :T]
            o, a = obs_q.index_select(0, rows), act_q.index_select(0, rows)
            out, part = self.potential.phi_rows_update(rows, o, a, None if trace is None else trace.rows(rows))
            trace = None if part is None or trace is None else trace.put(rows, part)
            return out[:, :T]

        greedy = self.next_action == "greedy"
        boot = None
        phi = torch.zeros(P, T, device=obs.device)
        phi_next = torch.zeros(P, T, device=obs.device)
        for k in range(n_rounds):  # over episode boundaries, never over steps
            in_k = seg == k
            # round 0 queries every member; round k > 0 only those with steps in it, which are
            # exactly the members whose queue changed at the end of round k - 1
            rows = None if k == 0 or not by_rows else torch.nonzero(in_k.any(1)).squeeze(1)
            if rows is not None and rows.numel() == 0:
                continue
            sub = (lambda x: x) if rows is None else partial(torch.index_select, dim=0, index=rows)
            new = torch.where(sub(in_k), phi_sa(rows), sub(phi))
            phi = new if rows is None else phi.index_copy(0, rows, new)
            need = in_k & ~term & (torch.ones_like(trunc) if greedy else trunc)
            if greedy or bool(need.any()):  # Φ(s', â), before this round's episodes enter the queue
                if boot is None or self.q_fn is None:  # â of q_fn does not depend on the queue
                    boot = self._bootstrap_actions(nobs_q)
                new = torch.where(sub(need), phi_of(rows, nobs_q, boot), sub(phi_next))
                phi_next = new if rows is None else phi_next.index_copy(0, rows, new)
            if self.recorder is not None:
                self.recorder.record_steps(obs, act, rew, in_k)  # Alg. 1 line 14
                ends = (in_k & done).any(1)
                if k < n_rounds - 1 or bool(ends.any()):
                    self.recorder.end_episodes(ends)  # Alg. 1 lines 18-22
        out = (*shape, 1)
        td.set(("next", PHI), phi.reshape(out))
        td.set(("next", PHI_NEXT), phi_next.reshape(out))
        if greedy:
            f = shaping_reward(phi, phi_next, self.gamma, term)
            td.set(("next", SHAPING), f.reshape(out))
            td.set(("next", SHAPED_REWARD), (rew + f).reshape(out).to(td.get(("next", "reward")).dtype))
        return td


def _embeds_rows(sim: EmbeddingSimilarity) -> bool:
    """Whether the embedding function takes ``member=`` (embeds some members' rows)."""
    import inspect

    try:
        return "member" in inspect.signature(sim.embed_fn).parameters
    except (TypeError, ValueError):
        return False


def taken_shaping(traj: TensorDictBase, gamma: float) -> Tensor:
    """F_t (``[..., T-1, 1]``) with a' = the next action taken, for steps 0..T-2 of ``traj [..., T]``.

    ``traj`` is consecutive steps of the same sub-envs (a collector batch).  For
    step t: a non-final step uses the next step's ``("next", "phi")`` = Φ(s_{t+1},
    a_{t+1}); a terminated step uses 0; a truncated step uses ``("next", "phi_next")``.
    """
    phi = traj.get(("next", PHI))
    nxt = torch.where(traj.get(("next", "done"))[..., :-1, :], traj.get(("next", PHI_NEXT))[..., :-1, :],
                      phi[..., 1:, :])
    term = traj.get(("next", "terminated"))[..., :-1, :]
    return shaping_reward(phi[..., :-1, :], nxt, gamma, term)


class TakenShapingStream:
    """Completes F (``next_action="taken"``) over a stream of ``[N, T]`` collector batches.

    ``push(batch)`` returns the steps whose F is now known — the previous batch's
    held-back last step followed by all but the last step of ``batch`` — with
    ``("next", "shaping")`` and ``("next", "shaped_reward")`` = r + F set; the last
    step is held until the next call (it needs the next step's Φ).
    """

    def __init__(self, gamma: float) -> None:
        self.gamma = float(gamma)
        self.pending: TensorDictBase | None = None

    def push(self, batch: TensorDictBase) -> TensorDictBase:
        import tensordict

        # one concatenation of the held-back step with the new batch; the output and the next
        # held-back step are views of it (only the first batch, owned by the collector, is copied)
        first = self.pending is None
        seq = batch if first else tensordict.cat([self.pending, batch], dim=-1)
        out = seq[..., :-1]
        self.pending = seq[..., -1:].clone() if first else seq[..., -1:]
        phi, done = seq.get(("next", PHI)), seq.get(("next", "done"))
        nxt = torch.where(done[..., :-1, :], seq.get(("next", PHI_NEXT))[..., :-1, :], phi[..., 1:, :])
        f = shaping_reward(phi[..., :-1, :], nxt, self.gamma, seq.get(("next", "terminated"))[..., :-1, :])
        out.set(("next", SHAPING), f)
        out.set(("next", SHAPED_REWARD), out.get(("next", "reward")) + f.to(out.get(("next", "reward")).dtype))
        return out
