"""Atomic checkpoints of a training run, loaded without running code (not a paper concept:
reliability plumbing).

A checkpoint is one ``torch.save`` file written to a temporary name in the same
directory, flushed to disk and renamed over ``checkpoint.pt`` (``os.replace``
is atomic on POSIX), so a crash mid-write leaves the previous checkpoint intact.

Safe loading. A pickle can name any Python callable, so ``torch.load(...,
weights_only=False)`` of someone else's ``checkpoint.pt`` runs whatever code the file asks
for. :func:`load_checkpoint` uses ``weights_only=True``, whose unpickler rebuilds only
tensors, ``torch.Size`` / dtype / device, ``None``, bool, int, float, complex, str, bytes, and
``list`` / ``tuple`` / ``dict`` / ``OrderedDict`` of those; any other global the file names is
refused before it is called. No global is added to that allow-list, numpy's included: numpy
arrays (``ep_count``, the physics state of ``PopulationCartPole``, the ``uint32`` key of
``np.random.get_state()``) and numpy scalars are stored by :func:`save_checkpoint` as a
one-key dict ``{_NDARRAY or _NPSCALAR: (dtype.str, shape, raw bytes as a uint8 tensor)}`` and
rebuilt by :func:`load_checkpoint` with the same dtype (byte order included) and shape.
Everything else keeps its Python type (tuples stay tuples, for ``np.random.set_state`` and
``random.setstate``; ``OrderedDict`` stays ``OrderedDict``, with the ``_metadata`` attribute of
an ``nn.Module`` state dict), and an object referenced twice is one object again after loading,
so the learners get back exactly what they saved. :func:`save_checkpoint` refuses any other leaf
type, object and structured numpy arrays, and non-primitive dict keys (``TypeError``), and a
dict that already uses a tag key (``ValueError``), so that a checkpoint that could not be loaded
back is never written. The file holds ``{"format": FORMAT, "format_version": 2, "state": ...}``.

A file that names a global outside the allow-list (tampered with, or written before format
version 2, when numpy arrays were pickled as such), a truncated or corrupt file, and a file that
is not such a checkpoint are refused with one line, ``UserError("<path>: refusing to load
checkpoint: <why>")``, which the CLI prints before exiting with status 2.
"""

from __future__ import annotations

import os
import random
import re
import tempfile
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from introspective_dqn.config import UserError

CHECKPOINT_NAME = "checkpoint.pt"
FORMAT = "introspective_dqn checkpoint"
FORMAT_VERSION = 2
_NDARRAY = "__introspective_dqn.ndarray__"  # tag keys: see the module docstring
_NPSCALAR = "__introspective_dqn.numpy_scalar__"
_TAGS = (_NDARRAY, _NPSCALAR)
# leaves stored as they are (all of them rebuilt by the weights_only unpickler), and dict keys
_ATOMS = (type(None), bool, int, float, complex, str, bytes, torch.Size, torch.dtype, torch.device)
_TENSORS = (torch.Tensor, torch.nn.Parameter)
_KEYS = (type(None), bool, int, float, str)


def checkpoint_path(run_dir: str) -> str:
    return os.path.join(run_dir, CHECKPOINT_NAME)


def save_checkpoint(run_dir: str, state: dict[str, Any]) -> str:
    """Write ``state`` to ``run_dir/checkpoint.pt`` atomically; returns the path.

    Raises ``TypeError`` / ``ValueError``, writing nothing, if ``state`` holds a leaf that
    :func:`load_checkpoint` could not give back (see the module docstring)."""
    payload = {"format": FORMAT, "format_version": FORMAT_VERSION, "state": _encode(state, {}, "state")}
    path = checkpoint_path(run_dir)
    fd, tmp = tempfile.mkstemp(prefix=".checkpoint-", suffix=".tmp", dir=run_dir)
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(payload, fh)
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; a checkpoint is an ordinary file
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


def load_checkpoint(run_dir: str) -> dict[str, Any] | None:
    """The checkpoint in ``run_dir``, or None if there is none; ``UserError`` (one line) if the
    file is tampered with, truncated, corrupt or not a checkpoint (see the module docstring)."""
    path = checkpoint_path(run_dir)
    if not os.path.exists(path):
        return None

    def refuse(why: str) -> UserError:
        return UserError(f"{path}: refusing to load checkpoint: {why}")

    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except OSError as e:
        raise refuse(f"it cannot be read ({e.strerror or _one_line(e)})") from None
    except Exception as e:  # whatever the file makes the unpickler raise is the file's fault
        found = re.search(r"GLOBAL ([\w.]+)", str(e))
        if found is None:
            raise refuse(f"the file is truncated, corrupt or not a checkpoint ({_one_line(e)})") from None
        old = (" (a checkpoint written before format version 2 pickled numpy arrays; start afresh with"
               " resume=false overwrite=true)" if found.group(1).startswith("numpy") else "")
        raise refuse(f"it names the Python global {found.group(1)}, which a checkpoint never holds "
                     f"(tampered with, or not written by introspective_dqn){old}") from None
    if not (isinstance(payload, dict) and payload.get("format") == FORMAT and "state" in payload):
        raise refuse("it is not an introspective_dqn checkpoint")
    if payload.get("format_version") != FORMAT_VERSION:
        raise refuse(f"format version {payload.get('format_version')!r}, this code reads {FORMAT_VERSION}")
    try:
        return _decode(payload["state"], {})
    except (TypeError, ValueError, RecursionError) as e:
        raise refuse(f"the file is corrupt ({_one_line(e)})") from None


def _one_line(e: BaseException) -> str:
    """The gist of an exception's message in one line (for ``weights_only`` refusals, the
    paragraph naming what was refused, not torch's advice around it)."""
    paras = [p.strip() for p in str(e).split("\n\n") if p.strip()]
    if len(paras) > 1 and paras[0].startswith("Weights only load failed"):
        paras = [p for p in paras[1:] if not p.startswith("Check the documentation")] or paras
    msg = " ".join(paras[0].split()) if paras else ""
    msg = re.split(r"(?<=\.)\s", msg, maxsplit=1)[0][:200]
    return f"{type(e).__name__}: {msg}" if msg else type(e).__name__


def _encode(x: Any, memo: dict[int, Any], where: str) -> Any:
    """``x`` with numpy arrays and scalars replaced by tagged tensors (see the module docstring);
    ``memo`` maps ``id`` of a container already seen to its encoded form (and keeps it alive)."""
    t = type(x)
    if t in _ATOMS or t in _TENSORS:
        return x
    if id(x) in memo:
        return memo[id(x)][1]
    if t is np.ndarray or isinstance(x, np.generic):
        arr = np.asarray(x)
        if arr.dtype.hasobject or arr.dtype.fields is not None or arr.dtype.subdtype is not None:
            raise TypeError(f"{where}: a numpy array of dtype {arr.dtype} cannot be stored in a checkpoint")
        raw = torch.from_numpy(np.array(arr, order="C").reshape(-1).view(np.uint8))
        out = {(_NDARRAY if t is np.ndarray else _NPSCALAR): (arr.dtype.str, tuple(arr.shape), raw)}
    elif t is list:
        out = []
        memo[id(x)] = (x, out)  # before the items: a list may hold itself
        out.extend(_encode(v, memo, f"{where}[{i}]") for i, v in enumerate(x))
    elif t is tuple:
        out = tuple(_encode(v, memo, f"{where}[{i}]") for i, v in enumerate(x))
    elif t is dict or t is OrderedDict:
        out = t()
        memo[id(x)] = (x, out)
        for k, v in x.items():
            if type(k) not in _KEYS or k in _TAGS:
                raise (TypeError if type(k) not in _KEYS else ValueError)(
                    f"{where}: the key {k!r} cannot be stored in a checkpoint")
            out[k] = _encode(v, memo, f"{where}[{k!r}]")
        for k, v in getattr(x, "__dict__", {}).items():  # a module state_dict's versions: ``_metadata``
            out.__dict__[k] = _encode(v, memo, f"{where}.{k}")
    else:
        raise TypeError(f"{where}: a {t.__module__}.{t.__qualname__} cannot be stored in a checkpoint "
                        "(tensors, numpy arrays, primitives, lists, tuples and dicts can)")
    memo[id(x)] = (x, out)
    return out


def _decode(x: Any, memo: dict[int, Any]) -> Any:
    """Undo :func:`_encode`; raises ``TypeError`` / ``ValueError`` on a malformed tagged array."""
    t = type(x)
    if t is not list and t is not tuple and t is not dict and t is not OrderedDict:
        return x
    if id(x) in memo:
        return memo[id(x)]
    if t is dict and len(x) == 1 and next(iter(x)) in _TAGS:
        (tag, spec), = x.items()
        out = _numpy(spec) if tag == _NDARRAY else _numpy(spec)[()]
    elif t is list:
        out = []
        memo[id(x)] = out
        out.extend(_decode(v, memo) for v in x)
    elif t is tuple:
        out = tuple(_decode(v, memo) for v in x)
    else:
        out = t()
        memo[id(x)] = out
        for k, v in x.items():
            out[k] = _decode(v, memo)
        for k, v in getattr(x, "__dict__", {}).items():
            out.__dict__[k] = _decode(v, memo)
    memo[id(x)] = out
    return out


def _numpy(spec: Any) -> np.ndarray:
    """The array of a tagged ``(dtype.str, shape, uint8 tensor)``, checked field by field."""
    if type(spec) is not tuple or len(spec) != 3:
        raise ValueError("a tagged numpy array is not (dtype, shape, bytes)")
    dtype_str, shape, raw = spec
    if type(dtype_str) is not str or type(shape) is not tuple or not all(type(n) is int and n >= 0 for n in shape):
        raise ValueError(f"a tagged numpy array has dtype {dtype_str!r} and shape {shape!r}")
    if type(raw) is not torch.Tensor or raw.dtype != torch.uint8 or raw.dim() != 1:
        raise ValueError("a tagged numpy array's bytes are not a 1-d uint8 tensor")
    dtype = np.dtype(dtype_str)
    if dtype.hasobject or dtype.fields is not None or dtype.subdtype is not None:
        raise ValueError(f"a tagged numpy array has dtype {dtype}")
    return raw.numpy().view(dtype).reshape(shape)


def rng_state(gym_envs: Sequence = ()) -> dict[str, Any]:
    """The process's torch / numpy / random generators and the ``np_random`` of ``gym_envs``."""
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "random": random.getstate(),
            "env": [e.unwrapped.np_random.bit_generator.state for e in gym_envs]}


def restore_rng(state: dict[str, Any], gym_envs: Sequence = (), process: bool = True, envs: bool = True) -> None:
    """Undo :func:`rng_state`; ``process`` / ``envs`` restore only one part (a learner may need
    the envs' generators before building its collector, and the process's after)."""
    if envs:
        for e, st in zip(gym_envs, state["env"], strict=True):
            e.unwrapped.np_random.bit_generator.state = st
    if process:
        torch.set_rng_state(state["torch"])
        np.random.set_state(state["numpy"])
        random.setstate(state["random"])


def shaping_state(queue, similarity=None, snapshot=None) -> dict[str, Any]:
    """The shaping side of a checkpoint: the queue, and for embedding similarity the trunk snapshot
    and its refresh count (``snapshot`` is its saved form).  ρ is not saved: it is a function of
    the episode counts (:class:`~introspective_dqn.factories.RhoSchedule`), which the harness saves."""
    return {"queue": queue.state_dict() if queue is not None else None,
            "embedding_snapshot": snapshot,
            "embedding_refreshes": similarity.n_refreshes if similarity is not None else 0}


def restore_shaping(state: dict[str, Any], queue, similarity=None, load_snapshot=None) -> None:
    """Undo :func:`shaping_state`; ``load_snapshot(saved)`` puts the trunk snapshot back, after
    which the similarity is refreshed (its cached entry embeddings are recomputed)."""
    if queue is not None:
        queue.load_state_dict(state["queue"])
    if load_snapshot is not None and state["embedding_snapshot"] is not None:
        load_snapshot(state["embedding_snapshot"])
        similarity.refresh()
        similarity.n_refreshes = state["embedding_refreshes"]
