"""External demonstrations: file format, loading, and queue seeding (paper §3.3).

The on-disk format is specified in ``docs/demo-format.md`` (one ``.npz`` with
keys ``obs``, ``action``, optional ``reward``, ``episode``, ``env_id``,
``n_actions``).  :func:`load_demos` validates every field and fails with one
line ``"<path>: field '<name>': <what is wrong>"`` (:class:`DemoFormatError`, a
``ValueError``); :func:`save_demos` writes the format and runs the same checks
first, so an invalid set is never written.

§3.3: demonstrations are episodes ending in an end state; each step's q is the
Monte Carlo estimate of eq. 3 to the end of its episode (no bootstrap), with
reward 1 per step when the file carries no reward.  :meth:`Demonstrations.seed_queue`
offers every demo triple to every population member's queue (Alg. 1 line 4),
tagged ``source = 1`` -- or to a subset of the members, each with its own γ (members of
different configs batched in one population).
"""

from __future__ import annotations

import dataclasses
import os
import zipfile
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .queue import SOURCE_DEMO, ExperienceQueue
from .returns import lengths_to_mask, monte_carlo_returns

__all__ = ["DemoFormatError", "Demonstrations", "load_demos", "save_demos", "REQUIRED_KEYS"]

REQUIRED_KEYS = ("obs", "action", "episode", "env_id", "n_actions")


class DemoFormatError(ValueError):
    """A demonstration file (or the arrays given to ``save_demos``) violates docs/demo-format.md."""


def _fail(path: Any, field: str, what: str) -> DemoFormatError:
    msg = f"{path}: field '{field}': {what}"
    return DemoFormatError(" ".join(msg.split("\n")))


@dataclass(frozen=True)
class Demonstrations:
    """A validated demonstration set (all steps of all episodes, episodes back to back).

    Attributes:
        obs: ``[N, d]`` float32 states.
        action: ``[N]`` long actions in ``[0, n_actions)``.
        reward: ``[N]`` float32 rewards (ones when the file had none).
        episode: ``[N]`` long episode index (0, 0, ..., 1, 1, ...).
        env_id: Gymnasium id the demos were recorded on.
        n_actions: size of the discrete action space.
        reward_given: whether the file carried ``reward``.
    """

    obs: Tensor
    action: Tensor
    reward: Tensor
    episode: Tensor
    env_id: str
    n_actions: int
    reward_given: bool = True

    @property
    def n_steps(self) -> int:
        return int(self.obs.shape[0])

    @property
    def obs_dim(self) -> int:
        return int(self.obs.shape[1])

    @property
    def n_episodes(self) -> int:
        """Number of episodes (a property)."""
        return int(self.episode[-1]) + 1 if self.n_steps else 0

    def episode_lengths(self) -> Tensor:
        """``[n_episodes]`` long: steps per episode."""
        return torch.bincount(self.episode, minlength=self.n_episodes)

    def episode_returns(self) -> Tensor:
        """``[n_episodes]`` float32: undiscounted return of each episode."""
        out = torch.zeros(self.n_episodes, dtype=torch.float64)
        return out.index_add_(0, self.episode, self.reward.double()).float()

    def _padded(self) -> tuple[Tensor, Tensor, Tensor]:
        """Rewards as ``[E, L_max]`` padded rows, plus the (row, col) of every step."""
        lengths = self.episode_lengths()
        starts = torch.cumsum(lengths, 0) - lengths
        col = torch.arange(self.n_steps) - starts[self.episode]
        padded = torch.zeros(self.n_episodes, int(lengths.max()), dtype=torch.float64)
        padded[self.episode, col] = self.reward.double()
        return padded, lengths, col

    def mc_values(self, gamma: float) -> Tensor:
        """``[N]`` float32 per-step Monte Carlo q (eq. 3), each to the end of its own episode."""
        padded, lengths, col = self._padded()
        q = monte_carlo_returns(padded, gamma, mask=lengths_to_mask(lengths, padded.shape[1]))
        return q[self.episode, col].float()

    def member_mc_values(self, gamma: Tensor) -> Tensor:
        """``[P, N]`` float32: :meth:`mc_values` under each member's ``gamma [P]`` (float64),
        bitwise ``mc_values(float(gamma[k]))`` for member k; one scan per distinct γ."""
        distinct, inverse = torch.unique(gamma.to(torch.float64), return_inverse=True)
        padded, lengths, col = self._padded()
        U, (E, L) = distinct.numel(), padded.shape
        mask = lengths_to_mask(lengths, L)[None].expand(U, E, L)
        q = monte_carlo_returns(padded[None].expand(U, E, L), distinct[:, None], mask=mask)
        q = q[:, self.episode, col].float()
        return q.index_select(0, inverse.to(q.device))

    def seed_queue(
        self, queue: ExperienceQueue, gamma: float | Tensor, members: Tensor | None = None
    ) -> ExperienceQueue:
        """Offer every ``(s, a, q)`` to the members of ``queue`` (source = 1), in file order.

        Args:
            queue: the population's queue.
            gamma: γ of the Monte Carlo q (eq. 3): a float, or one per member (``[P]``
                float64 values or a sequence); member k's q is bitwise that of the float γ_k.
            members: which members' queues receive the demos: a ``[P]`` bool mask (or a
                sequence of bools); None: all.  The others' queues stay empty; only their
                insertion-stamp counters advance (as for every member at every insert:
                the tie order within a member is unchanged).
        """
        if queue.obs_dim != self.obs_dim:
            raise ValueError(
                f"seed_queue: demos have obs_dim {self.obs_dim}, queue has {queue.obs_dim}"
            )
        P, N, dev = queue.population, self.n_steps, queue.device
        if isinstance(gamma, Tensor) and gamma.is_floating_point() and gamma.dtype != torch.float64:
            raise ValueError(f"seed_queue: gamma must be float64 values (or floats), got {gamma.dtype}")
        g = torch.as_tensor(gamma, dtype=torch.float64).cpu()
        if g.dim() > 1 or (g.dim() == 1 and g.shape[0] != P):
            raise ValueError(f"seed_queue: gamma must be a float or [P={P}] values, got shape {tuple(g.shape)}")
        if g.dim() == 0 or bool((g == g[0]).all()):
            q = self.mc_values(float(g.view(-1)[0])).to(dev)[None].expand(P, N)
        else:
            q = self.member_mc_values(g).to(dev)
        mask = None
        if members is not None:
            m = torch.as_tensor(members)
            if m.dtype != torch.bool or tuple(m.shape) != (P,):
                raise ValueError(f"seed_queue: members must be a bool mask [P={P}], got {m.dtype} {tuple(m.shape)}")
            mask = m.to(dev)[:, None].expand(P, N)
        queue.insert(
            self.obs.to(dev)[None].expand(P, N, self.obs_dim),
            self.action.to(dev)[None].expand(P, N),
            q,
            mask=mask,
            source=SOURCE_DEMO,
        )
        return queue

    def to(self, device: torch.device | str) -> Demonstrations:
        """A copy with the tensors on ``device``."""
        return dataclasses.replace(
            self,
            obs=self.obs.to(device),
            action=self.action.to(device),
            reward=self.reward.to(device),
            episode=self.episode.to(device),
        )


def _reason(err: Exception) -> str:
    """A short one-line description of a low-level read error."""
    text = " ".join(str(err).split())
    if len(text) > 100:
        text = text[:97] + "..."
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _as_numpy(x: Any) -> np.ndarray:
    if isinstance(x, Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def _validate(
    path: Any,
    arrays: dict[str, np.ndarray],
    obs_dim: int | None,
    n_actions: int | None,
    env_id: str | None,
) -> Demonstrations:
    """Check every field of docs/demo-format.md; return tensors.  Raises DemoFormatError."""
    for key in REQUIRED_KEYS:
        if key not in arrays:
            raise _fail(path, key, "missing (required key)")

    # env_id: 0-d string
    e = arrays["env_id"]
    if e.shape != () or e.dtype.kind not in "US":
        raise _fail(path, "env_id", f"must be a 0-d string, got dtype {e.dtype} shape {e.shape}")
    file_env = e.item().decode() if e.dtype.kind == "S" else str(e.item())
    if not file_env:
        raise _fail(path, "env_id", "is empty")
    if env_id is not None and file_env != env_id:
        raise _fail(path, "env_id", f"is {file_env!r}, expected {env_id!r}")

    # n_actions: 0-d integer >= 1
    na = arrays["n_actions"]
    if na.shape != () or na.dtype.kind not in "iu":
        raise _fail(
            path, "n_actions", f"must be a 0-d integer, got dtype {na.dtype} shape {na.shape}"
        )
    file_na = int(na)
    if file_na < 1:
        raise _fail(path, "n_actions", f"must be >= 1, got {file_na}")
    if n_actions is not None and file_na != n_actions:
        raise _fail(path, "n_actions", f"is {file_na}, expected {n_actions}")

    # obs: float [N, d], finite
    obs = arrays["obs"]
    if obs.dtype.kind != "f":
        raise _fail(path, "obs", f"must be a float array, got dtype {obs.dtype}")
    if obs.ndim != 2:
        raise _fail(path, "obs", f"must be 2-D [N, obs_dim], got shape {obs.shape}")
    N, d = obs.shape
    if N == 0 or d == 0:
        raise _fail(path, "obs", f"must hold at least one step of dim >= 1, got shape {obs.shape}")
    if obs_dim is not None and d != obs_dim:
        raise _fail(path, "obs", f"has obs_dim {d}, expected {obs_dim}")
    obs32 = obs.astype(np.float32)
    if not np.isfinite(obs32).all():
        bad = int(np.argwhere(~np.isfinite(obs32))[0, 0])
        raise _fail(path, "obs", f"contains NaN or inf values (first at step {bad})")

    # action: integer [N] in [0, n_actions)
    act = arrays["action"]
    if act.dtype.kind not in "iu":
        raise _fail(path, "action", f"must be an integer array, got dtype {act.dtype}")
    if act.shape != (N,):
        raise _fail(path, "action", f"must have shape ({N},) like obs, got {act.shape}")
    out_of_range = (act < 0) | (act >= file_na)
    if out_of_range.any():
        i = int(np.argmax(out_of_range))
        raise _fail(
            path, "action", f"value {int(act[i])} at step {i} is outside [0, n_actions={file_na})"
        )

    # reward: optional real [N], finite
    reward_given = "reward" in arrays
    if reward_given:
        rew = arrays["reward"]
        if rew.dtype.kind not in "fiu":
            raise _fail(path, "reward", f"must be a float array, got dtype {rew.dtype}")
        if rew.shape != (N,):
            raise _fail(path, "reward", f"must have shape ({N},) like obs, got {rew.shape}")
        rew32 = rew.astype(np.float32)
        if not np.isfinite(rew32).all():
            raise _fail(path, "reward", "contains NaN or inf values")
    else:
        rew32 = np.ones(N, dtype=np.float32)

    # episode: integer [N], starts at 0, steps of 0 or 1
    ep = arrays["episode"]
    if ep.dtype.kind not in "iu":
        raise _fail(path, "episode", f"must be an integer array, got dtype {ep.dtype}")
    if ep.shape != (N,):
        raise _fail(path, "episode", f"must have shape ({N},) like obs, got {ep.shape}")
    ep64 = ep.astype(np.int64)
    if ep64[0] != 0:
        raise _fail(path, "episode", f"must start at 0, starts at {int(ep64[0])}")
    step = np.diff(ep64)
    bad_step = (step != 0) & (step != 1)
    if bad_step.any():
        i = int(np.argmax(bad_step))
        raise _fail(
            path,
            "episode",
            f"must be non-decreasing in steps of 0 or 1, goes {int(ep64[i])} -> {int(ep64[i + 1])} at step {i + 1}",
        )

    return Demonstrations(
        obs=torch.from_numpy(np.ascontiguousarray(obs32)),
        action=torch.from_numpy(act.astype(np.int64)),
        reward=torch.from_numpy(rew32),
        episode=torch.from_numpy(ep64),
        env_id=file_env,
        n_actions=file_na,
        reward_given=reward_given,
    )


def load_demos(
    path: str | os.PathLike,
    obs_dim: int | None = None,
    n_actions: int | None = None,
    env_id: str | None = None,
) -> Demonstrations:
    """Load and validate a demonstration ``.npz`` (docs/demo-format.md).

    Args:
        path: the file.
        obs_dim, n_actions, env_id: if given, the file must match them.

    Raises:
        DemoFormatError: one line ``"<path>: field '<name>': <what is wrong>"``
            (field ``'file'`` for a missing, unreadable, or non-npz file).
    """
    path_s = os.fspath(path)
    if not os.path.exists(path_s):
        raise _fail(path_s, "file", "does not exist")
    if not os.path.isfile(path_s):
        raise _fail(path_s, "file", "is not a regular file")
    try:
        is_zip = zipfile.is_zipfile(path_s)
    except OSError as err:
        raise _fail(path_s, "file", f"cannot be read ({err.strerror or err})") from None
    if not is_zip:
        raise _fail(path_s, "file", "is not an .npz archive (numpy savez)")
    arrays: dict[str, np.ndarray] = {}
    try:
        with np.load(path_s, allow_pickle=False) as data:
            if not isinstance(data, np.lib.npyio.NpzFile):
                raise _fail(path_s, "file", "is not an .npz archive (numpy savez)")
            for key in data.files:
                try:
                    arrays[key] = data[key]
                except DemoFormatError:
                    raise
                except Exception as err:  # corrupted member, pickled object array, ...
                    raise _fail(path_s, key, f"cannot be read ({_reason(err)})") from None
    except DemoFormatError:
        raise
    except Exception as err:  # corrupted archive
        raise _fail(path_s, "file", f"is not a readable .npz archive ({_reason(err)})") from None
    return _validate(path_s, arrays, obs_dim, n_actions, env_id)


def save_demos(
    path: str | os.PathLike,
    obs: Any,
    action: Any,
    episode: Any,
    env_id: str,
    n_actions: int,
    reward: Any | None = None,
) -> Demonstrations:
    """Validate and write a demonstration set in the format of docs/demo-format.md.

    ``obs [N,d]`` (stored float32), ``action [N]`` and ``episode [N]`` (stored
    int64), ``reward [N]`` (optional, float32), ``env_id`` (0-d str),
    ``n_actions`` (0-d int64).  Accepts numpy arrays, tensors or sequences.
    The file is written to exactly ``path`` (no ``.npz`` suffix is appended).
    Returns the validated :class:`Demonstrations`.
    """
    path_s = os.fspath(path)
    arrays: dict[str, np.ndarray] = {
        "obs": _as_numpy(obs),
        "action": _as_numpy(action),
        "episode": _as_numpy(episode),
        "env_id": np.array(str(env_id)),
        "n_actions": np.array(n_actions),
    }
    if reward is not None:
        arrays["reward"] = _as_numpy(reward)
    demos = _validate(path_s, arrays, None, None, None)
    out = {
        "obs": demos.obs.numpy(),
        "action": demos.action.numpy(),
        "episode": demos.episode.numpy(),
        "env_id": np.array(demos.env_id),
        "n_actions": np.array(demos.n_actions, dtype=np.int64),
    }
    if reward is not None:
        out["reward"] = demos.reward.numpy()
    parent = os.path.dirname(os.path.abspath(path_s))
    os.makedirs(parent, exist_ok=True)
    with open(path_s, "wb") as f:
        np.savez(f, **out)
    return demos
