"""Finished members leave the batch: the tile Q(λ) population shrinks to the members still training.

Run bookkeeping, not a paper concept (Algorithm 1 is unchanged for every member).  A population
runs until its slowest member has finished ``train.episodes``; the members that have finished
*retire* (:class:`Retirement`) and their steps are skipped, but a batched step over P rows costs
about as much with one live row as with P.  So when at most half of the batch's rows are still
live, the runner rebuilds its per-member parts (learner, weight table, queue, recorder, potential,
tallies) for the live members only and carries their state over row by row: a study's step work
then follows the members still training, not P × the slowest (so a study's wall time is not set by its slowest member).

Every per-member computation is row-wise (the population == single-run tests), so a member's
rows do not depend on which other members share its batch: a shrunk run writes the same
``metrics.csv`` as one that keeps every row (``train.compact=false``, the reference; tested).

The state moves by ``state_dict``: an entry whose leading dimension is the population size in
both modules (P in the source, the live count in the rebuilt one) is per-member and its rows
are selected; every other entry is shared and copied.  Checkpoints stay full-size: before one is
written, the batch's rows are put back into the full-P parts (:meth:`LiveBatch.sync`), so a
resumed run rebuilds the full population, restores it, and shrinks again at once.

The env is not rebuilt: :class:`LiveEnv` steps the full-P env, sending the retired members a
no-op action and returning the live rows (a retired CartPole just integrates; a retired Mario
emulator is parked by envs/retire.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from introspective_dqn.envs.retire import retire_members

__all__ = ["LiveBatch", "LiveEnv", "Retirement", "Shrunk", "shrink", "put_rows", "take_rows"]


def _rows_of(x, rows: np.ndarray):
    return x[rows] if isinstance(x, np.ndarray) else x.index_select(0, torch.as_tensor(rows, device=x.device))


def _per_member(x, y, P_x: int, P_y: int) -> bool:
    """``x`` (of a P_x-member part) and ``y`` (of a P_y-member one) are one member's rows each."""
    return (P_x != P_y and hasattr(x, "shape") and hasattr(y, "shape") and len(x.shape) >= 1
            and len(y.shape) >= 1 and x.shape[0] == P_x and y.shape[0] == P_y)


def take_rows(src: dict, like: dict, rows: np.ndarray, P_src: int) -> dict:
    """The state ``src`` of a P_src-member part restricted to the members ``rows`` (in that order),
    for a part whose fresh state is ``like``; shared entries are copied as they are."""
    R = len(rows)
    return {k: _rows_of(src[k], rows) if _per_member(src[k], v, P_src, R) else src[k] for k, v in like.items()}


def put_rows(home: dict, part: dict, rows: np.ndarray, P_home: int) -> dict:
    """``home`` (a P_home-member state) with the members ``rows`` replaced by the rows of ``part``
    (a ``len(rows)``-member state of the same part).  A per-member entry whose trailing shape
    differs (a recorder that has grown since) takes ``part``'s shape; its other rows are zero."""
    out = dict(home)
    R = len(rows)
    for k, v in part.items():
        h = home[k]
        if not _per_member(h, v, P_home, R):
            out[k] = v
            continue
        if isinstance(h, np.ndarray):
            new = h.copy()
            new[rows] = v
        else:
            new = h.clone() if tuple(h.shape[1:]) == tuple(v.shape[1:]) else h.new_zeros((P_home, *v.shape[1:]))
            new[torch.as_tensor(rows, device=h.device)] = v
        out[k] = new
    return out


class LiveEnv:
    """A full-P vector env seen through the members ``live`` (its rows): ``step`` takes their
    actions (the others get action 0), ``reset`` their mask; both return their rows."""

    def __init__(self, env, live: np.ndarray):
        self.env, self.live = env, live
        self._action = np.zeros(env.num_envs, dtype=np.int64)

    def step(self, action: np.ndarray):
        self._action[self.live] = action
        obs, rew, term, trunc, info = self.env.step(self._action)
        if info and "_emulator_restart" in info:
            info = {**info, "_emulator_restart": np.asarray(info["_emulator_restart"])[self.live]}
        return obs[self.live], rew[self.live], term[self.live], trunc[self.live], info

    def reset(self, *, seed=None, options=None):
        mask = np.zeros(self.env.num_envs, dtype=bool)
        mask[self.live] = options["reset_mask"]
        obs, info = self.env.reset(options={"reset_mask": mask})
        return obs[self.live], info


class LiveBatch:
    """Which members the batch's rows are (``live``, ascending full-P indices) and the full-P parts
    they came from (``home``: name -> an object with ``state_dict``/``load_state_dict``, the parts
    the run context checkpoints).  ``parts`` are the batch's own (the home ones until it shrinks)."""

    def __init__(self, P: int, home: dict):
        self.P, self.home = P, home
        self.parts = dict(home)
        self.live = np.arange(P)
        self._rows = torch.arange(P)

    @property
    def shrunk(self) -> bool:
        return len(self.live) < self.P

    @property
    def rows(self) -> torch.Tensor | None:
        """The members of the batch's rows as a tensor, None while the batch is the population."""
        return self._rows if self.shrunk else None

    def full(self, x):
        """A batch-row array (numpy or tensor) as a full-P one, zero in the rows that left."""
        if not self.shrunk:
            return x
        if isinstance(x, np.ndarray):
            out = np.zeros((self.P, *x.shape[1:]), dtype=x.dtype)
            out[self.live] = x
            return out
        return x.new_zeros((self.P, *x.shape[1:])).index_copy_(0, self._rows.to(x.device), x)

    def should_shrink(self, retired: np.ndarray) -> bool:
        """True when at most half of the batch's rows are members still training (and some are)."""
        n_live = int((~retired[self.live]).sum())
        return 0 < n_live <= len(self.live) // 2

    def sync(self, *names: str) -> None:
        """Put the batch's rows of the parts ``names`` (all if none) back into the full-P parts."""
        if not self.shrunk:
            return
        for name in names or tuple(self.home):
            home, part = self.home[name], self.parts[name]
            home.load_state_dict(put_rows(home.state_dict(), self.state_of(name, part, back=True), self.live, self.P))

    def state_of(self, name: str, part, back: bool = False) -> dict:
        """``part``'s state; with ``back``, a part holding member-global indices (it has
        ``moved_members``: the learner's traces) has them moved from the batch's rows to the full
        population's."""
        state = part.state_dict()
        if back and hasattr(part, "moved_members"):
            pos = torch.arange(len(self.live))
            state = part.moved_members(state, pos, torch.as_tensor(self.live), self.home[name].K)
        return state

    def shrink(self, keep: np.ndarray, fresh: dict) -> None:
        """Make the batch its rows ``keep`` (positions in the batch, ascending): ``fresh`` (name ->
        part, built for the members ``live[keep]``) is loaded with those members' rows of the
        current parts and becomes the batch's."""
        self.sync()  # the members that leave now: their last state into the full-P parts
        for name, part in fresh.items():
            state = take_rows(self.parts[name].state_dict(), part.state_dict(), keep, len(self.live))
            if hasattr(part, "moved_members"):  # member-global indices: to the new rows
                state = part.moved_members(state, torch.as_tensor(keep), torch.arange(len(keep)), part.K)
            part.load_state_dict(state)
        self.parts, self.live = fresh, self.live[keep]
        self._rows = torch.as_tensor(self.live)


class Retirement:
    """The members past ``train.episodes``, who retire (module docstring): ``mask [P]`` (numpy, over the whole
    population), and for the batch's rows (``live``, all members until the batch shrinks):
    ``rows`` (numpy) and as tensors ``tensor`` (their steps are skipped) and ``active`` (the
    others), both None while no row of the batch has retired.  Their envs are parked
    (:func:`~introspective_dqn.envs.retire.retire_members`), those of a resumed run's retired
    members at once."""

    def __init__(self, env, episodes, device: torch.device):  # episodes: the harness's EpisodeLog
        self.env, self.episodes, self.device = env, episodes, device
        self.mask = np.zeros(episodes.P, dtype=bool)
        self.live = np.arange(episodes.P)
        self.tensor = self.active = None
        self.update(np.arange(episodes.P))

    @property
    def rows(self) -> np.ndarray:
        return self.mask[self.live]

    def update(self, finished: np.ndarray) -> bool:
        """Retire the ``finished`` members that have now ended their last episode; True if any did."""
        if self.episodes.n_episodes is None:
            return False
        newly = np.zeros_like(self.mask)
        newly[finished[self.episodes.count[finished] >= self.episodes.n_episodes]] = True
        newly &= ~self.mask
        if not newly.any():
            return False
        self.mask |= newly
        retire_members(self.env, self.mask, newly)
        self.follow(self.live)
        return True

    def follow(self, live: np.ndarray) -> None:
        """The batch's rows are now the members ``live``."""
        self.live = live
        rows = self.rows
        self.tensor = torch.from_numpy(rows.copy()).to(self.device) if rows.any() else None
        self.active = None if self.tensor is None else ~self.tensor


@dataclass
class Shrunk:
    """What the loop continues with after :func:`shrink`: the rebuilt parts and the live rows of its
    per-step tensors."""

    agent: Any
    potential: Any
    recorder: Any
    tally: Any
    members: Any
    f_gamma: Any
    env: LiveEnv
    obs: torch.Tensor
    idx: torch.Tensor
    action: torch.Tensor
    phi: torch.Tensor | None


def shrink(batch: LiveBatch, retired: Retirement, env, build, loop: tuple, rho_of) -> Shrunk:
    """The batch rebuilt for its rows still training: ``build(rows)`` gives fresh parts for those
    members (the loop's own builder, e.g. runners/q_lambda.py's ``batch_parts``), their state moves
    over row by row, and ``loop`` (``obs, action, phi``) keeps the live rows."""
    keep = np.flatnonzero(~retired.rows)
    parts, potential, members, f_gamma = build(batch.live[keep])
    batch.shrink(keep, parts)
    retired.follow(batch.live)
    pick = torch.as_tensor(keep)
    obs, action, phi = (None if x is None else x.index_select(0, pick.to(x.device)) for x in loop)
    rho_of(potential)  # the rows' ρ at their episode counts
    agent = parts["agent"]
    return Shrunk(agent, potential, parts.get("recorder"), parts["tally"], members, f_gamma,
                  LiveEnv(env, batch.live), obs, agent.qfn.features(obs), action, phi)
