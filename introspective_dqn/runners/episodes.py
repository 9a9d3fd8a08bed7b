"""Episode bookkeeping for every loop (plumbing, not a paper concept): the sums of the episodes in
flight (:class:`EpisodeTally`), the finished episodes' rows and per-member statistics
(:class:`EpisodeLog`, one ``metrics.csv`` row per finished episode), and the run's summary
(:func:`summarize_run`)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from introspective_dqn.runners.monitor import RunMonitor

__all__ = ["EpisodeTally", "EpisodeLog", "summarize_run"]


def summarize_run(lengths, returns, t, P, elapsed, stopped_early) -> dict:
    """Mean ± std across members of each member's mean over its last 100 episodes."""
    last = [np.mean(x[-100:]) for x in lengths if x]
    last_r = [np.mean(x[-100:]) for x in returns if x]
    n_ep = min((len(x) for x in lengths), default=0)
    nan = float("nan")
    return {
        "episodes_per_member": n_ep,
        "mean_last100_length": float(np.mean(last)) if last else nan,
        "std_last100_length": float(np.std(last)) if last else nan,
        "mean_last100_return": float(np.mean(last_r)) if last_r else nan,
        "std_last100_return": float(np.std(last_r)) if last_r else nan,
        "agent_steps": int(t) * P,  # P steps per loop step, a retired member's skipped ones included
        "sps": int(t) * P / max(elapsed, 1e-9),
        # the members' steps in finished episodes: an episode-budget run's real work (retired members skip)
        "episode_steps": int(sum(sum(x) for x in lengths)),
        "stopped_early": stopped_early,
    }


class EpisodeTally:
    """Running sums of every member's episode in flight: start step, return, shaped return, Σ|F|.

    The one owner of the episode sums for every loop: the lockstep loops call :meth:`add` and
    :meth:`clear` at each env step (the step counter is the env step of every member); the DQN
    loops hand over a collector batch at a time (:meth:`add_frames`).  Returns are summed in
    float64, in step order, on the loop's device.
    """

    def __init__(self, P: int, device: torch.device | str = "cpu"):
        self.start = np.zeros(P, dtype=np.int64)
        self.ret = torch.zeros(P, dtype=torch.float64, device=device)
        self.shaped = torch.zeros(P, dtype=torch.float64, device=device)
        self.abs_f = torch.zeros(P, dtype=torch.float64, device=device)

    def add(self, reward: torch.Tensor, shaping: torch.Tensor | None) -> None:
        self.ret += reward
        if shaping is None:
            self.shaped += reward
        else:
            self.shaped += reward + shaping
            self.abs_f += shaping.abs()

    def clear(self, done: torch.Tensor, finished: np.ndarray, t: int) -> None:
        """Start new episodes at step ``t`` for the ``done [P]`` members (``finished``: their indices)."""
        self.start[finished] = t
        for x in (self.ret, self.shaped, self.abs_f):
            x.masked_fill_(done, 0.0)

    def add_frames(self, reward: np.ndarray, shaping: np.ndarray | None, done: np.ndarray, step0: int,
                   on_end: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int], None]) -> None:
        """A collector batch of every member, ``[P, T]`` env steps ``step0 + 1 … step0 + T``, summed
        frame by frame as :meth:`add` sums a lockstep step.  At each step where episodes end,
        ``on_end(members, lengths, returns, shaped_returns, step)``, then their sums restart."""
        r = torch.as_tensor(np.asarray(reward, dtype=np.float64), device=self.ret.device)
        f = None if shaping is None else torch.as_tensor(np.asarray(shaping, dtype=np.float64), device=self.ret.device)
        done_t = torch.as_tensor(np.asarray(done, dtype=bool), device=self.ret.device)
        for t in range(r.shape[1]):  # a loop over the T frames of a batch, vectorised over members
            self.add(r[:, t], None if f is None else f[:, t])
            ends = np.flatnonzero(done[:, t])
            if ends.size:
                step = step0 + t + 1
                idx = torch.as_tensor(ends, device=self.ret.device)
                on_end(ends, step - self.start[ends], self.ret[idx].cpu().numpy(), self.shaped[idx].cpu().numpy(), step)
                self.clear(done_t[:, t], ends, step)

    def restart(self, t: int) -> None:
        """Every member starts a new episode at step ``t`` (a resume that restarts the env)."""
        self.start[:] = t
        for x in (self.ret, self.shaped, self.abs_f):
            x.zero_()

    def state_dict(self) -> dict:
        return {"start": self.start.copy(), "ret": self.ret, "shaped": self.shaped, "abs_f": self.abs_f}

    def load_state_dict(self, state: dict) -> None:
        self.start = np.array(state["start"], dtype=np.int64)
        for name in ("ret", "shaped", "abs_f"):
            getattr(self, name).copy_(state[name])


class EpisodeLog:
    """Per-member finished-episode statistics: counts, each member's lengths and returns, the rows.

    ``n_episodes`` (``train.episodes``) caps the rows per member: a member that has finished
    its episodes writes no more rows (the tile Q(λ) runner retires it: never reset again, its steps
    ignored; the neural runners keep stepping it, its later episodes counted, not written).
    """

    def __init__(self, P: int, seeds: list[int], n_episodes: int | None, job_sizes: list[int] | None = None):
        self.P, self.n_episodes = P, n_episodes
        self.seeds = np.asarray(seeds, dtype=np.int64)
        sizes = job_sizes or [P]
        self.job_of = np.repeat(np.arange(len(sizes)), sizes)  # member -> its job
        self.local = np.arange(P) - np.repeat(np.cumsum([0, *sizes[:-1]]), sizes)  # member index within its job
        self.count = np.zeros(P, dtype=np.int64)
        self._complete = False
        self.lengths: list[list[int]] = [[] for _ in range(P)]
        self.returns: list[list[float]] = [[] for _ in range(P)]
        self.monitors: list[RunMonitor] = []
        self.bar = None

    def end(self, finished: np.ndarray, lengths: np.ndarray, returns: np.ndarray, shaped: np.ndarray,
            env_steps, step: int, interrupted: np.ndarray | None = None,
            before_write: Callable[[], None] | None = None) -> np.ndarray:
        """Record the episodes of the ``finished`` members (arrays aligned with it) and count them.

        Returns the members whose rows were written (``finished`` less those past
        ``n_episodes``).  ``before_write`` runs first when a shaped return is not finite
        (the run's non-finite guard: a NaN curve is never written).
        """
        keep = slice(None) if self.n_episodes is None else self.count[finished] < self.n_episodes
        rec = finished[keep]
        if rec.size:
            lens, rets, shaped_rets = lengths[keep], returns[keep], shaped[keep]
            if before_write is not None and not np.isfinite(shaped_rets).all():
                before_write()
            steps = np.full(rec.size, env_steps) if np.isscalar(env_steps) else np.asarray(env_steps)[keep]
            flags = None if interrupted is None else np.asarray(interrupted)[rec]
            jobs = self.job_of[rec]
            for j in (np.unique(jobs) if len(self.monitors) > 1 else (0,)):  # one job: all rows, as they are
                sel = slice(None) if len(self.monitors) == 1 else jobs == j
                r = rec[sel]
                self.monitors[j].episodes(self.local[r].tolist(), self.seeds[r].tolist(), self.count[r].tolist(),
                                          steps[sel].tolist(), rets[sel].tolist(), shaped_rets[sel].tolist(),
                                          lens[sel].tolist(), step=step,
                                          interrupted=None if flags is None else flags[sel].tolist())
            for m, ln, rt in zip(rec.tolist(), lens.tolist(), rets.tolist(), strict=True):
                self.lengths[m].append(ln)
                self.returns[m].append(rt)
            if self.n_episodes is not None and self.bar is not None:
                self.bar.update(rec.size)
        self.count[finished] += 1
        self._complete = self.n_episodes is not None and int(self.count.min()) >= self.n_episodes
        return rec

    def end_steps(self, steps: np.ndarray, finished: np.ndarray, lengths: np.ndarray, returns: np.ndarray,
                  shaped: np.ndarray, before_write: Callable[[], None] | None = None,
                  extra: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """:meth:`end` for the episodes of several steps at once: rows in step order, a step's members
        ascending (a member may finish several episodes).  The same rows, counts and summaries as one
        :meth:`end` call per step, written with one flush per job.  ``extra``: TensorBoard tag → one
        value per row, logged per step and job as the mean over the rows written (what
        :meth:`~introspective_dqn.runners.cadence.LogCadence.scalar_mean` logs).  Returns the mask of the rows written (those within
        ``n_episodes``)."""
        n = finished.size
        if n == 0:
            return np.zeros(0, dtype=bool)
        order = np.argsort(finished, kind="stable")  # each member's rows in step order
        srt = finished[order]
        first = np.r_[0, np.flatnonzero(srt[1:] != srt[:-1]) + 1]
        occ = np.empty(n, dtype=np.int64)
        occ[order] = np.arange(n) - np.repeat(first, np.diff(np.r_[first, n]))
        episode = self.count[finished] + occ  # each row's episode index
        keep = np.ones(n, dtype=bool) if self.n_episodes is None else episode < self.n_episodes
        if keep.any():
            if before_write is not None and not np.isfinite(shaped[keep]).all():
                before_write()
            rec = finished[keep]
            jobs = self.job_of[rec]
            cols = (steps[keep], rec, episode[keep], lengths[keep], returns[keep], shaped[keep])
            more = {k: np.asarray(v)[keep] for k, v in (extra or {}).items()}
            for j in (np.unique(jobs) if len(self.monitors) > 1 else (0,)):
                sel = slice(None) if len(self.monitors) == 1 else jobs == j
                st, r, ep, ln, rt, sh = (c[sel] for c in cols)
                st = st.tolist()
                self.monitors[j].episodes_at(st, self.local[r].tolist(), self.seeds[r].tolist(), ep.tolist(), st,
                                             rt.tolist(), sh.tolist(), ln.tolist(),
                                             extra={k: v[sel] for k, v in more.items()})
            for m, ln, rt in zip(rec.tolist(), lengths[keep].tolist(), returns[keep].tolist(), strict=True):
                self.lengths[m].append(ln)
                self.returns[m].append(rt)
            if self.n_episodes is not None and self.bar is not None:
                self.bar.update(int(keep.sum()))
        np.add.at(self.count, finished, 1)
        self._complete = self.n_episodes is not None and int(self.count.min()) >= self.n_episodes
        return keep

    def complete(self) -> bool:
        """Every member has finished ``n_episodes`` episodes."""
        return self._complete

    def state_dict(self) -> dict:
        return {"count": self.count.copy(), "lengths": self.lengths, "returns": self.returns}

    def load_state_dict(self, state: dict) -> None:
        self.count = np.array(state["count"], dtype=np.int64)
        self.lengths, self.returns = state["lengths"], state["returns"]
        self._complete = self.n_episodes is not None and int(self.count.min()) >= self.n_episodes
