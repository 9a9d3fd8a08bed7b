"""A job's condition: its label from the overrides (minus the seed-like and shared keys) and its
readable name (``shaping=none`` -> ``Q(λ)``; see :mod:`introspective_dqn.analyze`, "Conditions" and
"Names")."""

from __future__ import annotations

import fnmatch
import functools
import re
import zipfile
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import yaml

DEFAULT_IGNORE = ("seed", "population", "hydra.*", "device", "logging.*")


def split_label(label: str) -> list[str]:
    """Split a label (or a ``--baseline``) at the commas outside brackets/braces/quotes."""
    parts, depth, quote, cur = [], 0, "", []
    for ch in label:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[({":
            depth += 1
        elif ch in "])}":
            depth = max(0, depth - 1)
        elif ch == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    parts.append("".join(cur))
    return [p for p in (q.strip() for q in parts) if p]


def kept_overrides(overrides: Iterable[str], ignore: Iterable[str]) -> list[str]:
    """``key=value`` strings (key without leading ``+``) whose key matches no ``ignore`` pattern."""
    ignore = tuple(ignore)
    parts = []
    for o in overrides:
        key, eq, value = o.partition("=")
        key = key.strip().lstrip("+")
        if any(fnmatch.fnmatchcase(key, pat) for pat in ignore):
            continue
        parts.append(f"{key}{eq}{value.strip()}")
    return parts


def condition_label(overrides: Iterable[str], ignore: Iterable[str] = DEFAULT_IGNORE) -> tuple[str, tuple]:
    """Condition label of a job and its order-free key, from its overrides.

    Overrides whose key (leading ``+``/``++`` dropped) matches an ``ignore`` pattern
    (fnmatch) are left out; the rest are joined with ``,`` in their original order
    (``"default"`` if none remain). The key is the sorted tuple of the kept overrides.
    """
    parts = kept_overrides(overrides, ignore)
    return (",".join(parts) if parts else "default"), tuple(sorted(parts))


def label_pairs(label: str) -> frozenset[str]:
    return frozenset() if label == "default" else frozenset(kept_overrides(split_label(label), ()))


def constant_overrides(jobs_overrides: Sequence[Sequence[str]]) -> list[str]:
    """Overrides (``key=value``, as kept by :func:`condition_label`) shared by every job.

    Empty when the jobs form a single condition (all have the same override set): its
    label then keeps them, so that a lone condition still says what it is. Listed in the
    first job's order.
    """
    if not jobs_overrides:
        return []
    sets = [frozenset(o) for o in jobs_overrides]
    if len(set(sets)) < 2:
        return []
    common = frozenset.intersection(*sets)
    return [o for o in dict.fromkeys(jobs_overrides[0]) if o in common]


# ------------------------------------------------------------------------ display names

_PACKAGE_CONF = Path(__file__).resolve().parents[2] / "conf"
#: group-selection overrides whose value names a config file that sets several keys
_GROUP_CONFIGS = ("experiment/condition", "experiment/path")
#: experiment/condition names known without reading their file (conf/experiment/condition/)
_KNOWN_CONDITIONS = {
    "plain": [("shaping", "none"), ("demos", "null")],
    "rlfd": [("shaping", "rlfd")],
    "introspective": [("shaping", "introspective")],
}
_LEARNERS = {"q_lambda": "Q(λ)", "dqn": "DQN"}
_SHAPING = {"introspective": "introspective", "rlfd": "RLfD"}
_VALUE_NAMES = {
    "agent": _LEARNERS,
    "env": {"cartpole": "CartPole", "mario": "Mario", "mountaincar": "MountainCar", "acrobot": "Acrobot"},
    "qfunction": {"tile": "tile coding", "mlp": "MLP"},
    "similarity": {"raw": "raw-state similarity", "tile": "tile similarity", "embedding": "embedding similarity"},
    "shaping.mode": {"max_product": "max-product Φ", "nearest": "nearest-entry Φ"},
    "shaping.rho_schedule": {"constant": "constant ρ", "linear": "linear ρ decay",
                             "exponential": "exponential ρ decay"},
}
_KEY_SYMBOLS = {
    "agent.lam": "λ", "agent.gamma": "γ", "agent.alpha": "α", "agent.epsilon": "ε",
    "shaping.rho": "ρ", "shaping.rho_end": "ρ_end", "shaping.capacity": "queue capacity",
    "similarity.sigma": "σ", "env.reward_delay": "reward delay",
}
_NULL = ("", "null", "none", "~")


def _yaml_text(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def _flatten(d: dict, prefix: str = "") -> list[tuple[str, str]]:
    out = []
    for k, v in d.items():
        if not prefix and k == "defaults":
            continue
        key = f"{prefix}{k}"
        out += _flatten(v, key + ".") if isinstance(v, dict) else [(key, _yaml_text(v))]
    return out


def _group_config(group: str, name: str, conf_dirs: Sequence[Path]) -> list[tuple[str, str]] | None:
    """What ``group=name`` sets: its defaults' group choices and its own keys, as pairs."""
    for conf in conf_dirs:
        path = Path(conf) / group / f"{name}.yaml"
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except (OSError, yaml.YAMLError):
            continue
        if not isinstance(data, dict):
            continue
        pairs = []
        for entry in data.get("defaults") or []:
            if isinstance(entry, dict):
                for k, v in entry.items():
                    g = str(k).removeprefix("override").strip().lstrip("/")
                    if g and "/" not in g and v is not None:
                        pairs.append((g, _yaml_text(v)))
        return pairs + _flatten(data)
    if group == "experiment/condition":
        if name in _KNOWN_CONDITIONS:
            return list(_KNOWN_CONDITIONS[name])
        m = re.fullmatch(r"introspective_rho(.+)", name)
        if m:
            return [("shaping", "introspective"), ("shaping.rho", m.group(1))]
    return None


def _lookup(tree, dotted: str):
    for part in dotted.split("."):
        if isinstance(tree, dict) and part in tree:
            tree = tree[part]
        elif isinstance(tree, list) and part.isdigit() and int(part) < len(tree):
            tree = tree[int(part)]
        else:
            raise KeyError(dotted)
    return tree


@functools.lru_cache(maxsize=64)
def _count_demo_episodes(path: str) -> int | None:
    """Number of episodes in a demonstration file (docs/demo-format.md), or None if unreadable."""
    p = Path(path)
    if p.suffix != ".npz" or not p.is_file():
        return None
    try:
        with np.load(p, allow_pickle=False) as z:
            return int(np.unique(z["episode"]).size)  # npz members load lazily: only `episode`
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def _demos_text(value: str, hydra_cfg: dict | None) -> str:
    """``"10 demos"`` (episodes counted in the file) or, failing that, ``"demos STEM"``."""
    resolved: str | None = value
    if "${" in value:
        def sub(m):
            return str(_lookup(hydra_cfg or {}, m.group(1).strip()))

        try:
            resolved = re.sub(r"\$\{hydra:([^}]+)\}", sub, value)
        except KeyError:
            resolved = None
        if resolved is not None and "${" in resolved:
            resolved = None
    if resolved is not None:
        p = Path(resolved)
        cands = [p]
        if not p.is_absolute():  # relative to the job's working directory, else to ours
            try:
                cands = [Path(str(_lookup(hydra_cfg or {}, "runtime.cwd"))) / p, p]
            except KeyError:
                pass
        for c in cands:
            n = _count_demo_episodes(str(c))
            if n is not None:
                return f"{n} demo{'s' if n != 1 else ''}"
    return f"demos {Path(value).stem}"


def display_name(
    label: str,
    config: dict | None = None,
    hydra_cfg: dict | None = None,
    conf_dirs: Sequence[str | Path] = (),
) -> str:
    """A readable name for a condition label, e.g. ``"introspective + 10 demos"``, ``"Q(λ), λ = 0.4"``.

    ``config`` is the job's composed config (``.hydra/config.yaml``) and ``hydra_cfg`` the
    ``hydra`` node of ``.hydra/hydra.yaml``; both optional. Rules, per override of the label:

    * ``experiment/condition=X`` / ``experiment/path=X``: replaced by what
      ``conf/experiment/condition/X.yaml`` (resp. ``path/``) sets (its defaults' group
      choices and its keys), read from ``conf_dirs`` (default: the job's config directory,
      then this package's ``conf/``); known condition names if no file is found;
    * ``shaping=none`` -> the learner, ``"Q(λ)"`` (``"DQN"`` when ``agent=dqn``);
      ``shaping=introspective`` -> ``"introspective"``, ``shaping=rlfd`` -> ``"RLfD"``, each
      ``+ N demos`` when the run had demonstrations (``demos=`` from the label or else from
      ``config``; N counted in the file, or the file's stem if it cannot be read);
    * ``agent.lam=0.4`` -> ``"λ = 0.4"`` (likewise ρ, σ, γ, α, ε, queue capacity);
      ``similarity=embedding`` -> ``"embedding similarity"``; other known group choices
      (agent, env, qfunction, shaping.mode, shaping.rho_schedule) by name;
    * anything else stays ``key=value``.

    Pieces are joined with ``", "``, the method first; ``"default"`` stays ``"default"``.
    """
    parts = [] if label == "default" else kept_overrides(split_label(label), ())
    if not parts:
        return "default"
    config = config if isinstance(config, dict) else {}
    dirs = [Path(d) for d in conf_dirs]
    if not dirs:
        try:
            sources = _lookup(hydra_cfg or {}, "runtime.config_sources")
        except KeyError:
            sources = []
        for src in sources if isinstance(sources, list) else []:
            if isinstance(src, dict) and src.get("provider") == "main" and src.get("schema") == "file":
                dirs.append(Path(str(src.get("path"))))
        dirs.append(_PACKAGE_CONF)

    pairs = [tuple(p.split("=", 1)) if "=" in p else (p, "") for p in parts]
    explicit = {k for k, _ in pairs if k not in _GROUP_CONFIGS}
    kv: dict[str, str] = {}
    for k, v in pairs:
        sub = _group_config(k, v, dirs) if k in _GROUP_CONFIGS else None
        if sub is None:
            kv[k] = v
        else:
            for sk, sv in sub:
                if sk not in explicit:
                    kv[sk] = sv

    pieces = []
    if "shaping" in kv:
        shaping = kv.pop("shaping")
        if shaping == "none":
            agent = config.get("agent")
            learner = kv.pop("agent", None) or str(agent.get("name", "q_lambda") if isinstance(agent, dict) else "q_lambda")
            method = _LEARNERS.get(learner, learner)
            kv.pop("demos", None)  # train refuses demos= without shaping
        else:
            method = _SHAPING.get(shaping, f"shaping {shaping}")
            demos = kv.pop("demos", None)
            if demos is None:
                demos = config.get("demos")
                demos = None if demos is None else str(demos)
            if demos is not None and demos.strip().lower() not in _NULL:
                method += " + " + _demos_text(demos.strip(), hydra_cfg)
        pieces.append(method)
    if "demos" in kv:
        demos = kv.pop("demos")
        pieces.append("no demos" if demos.strip().lower() in _NULL else _demos_text(demos.strip(), hydra_cfg))
    for k, v in kv.items():
        if k in _VALUE_NAMES and v in _VALUE_NAMES[k]:
            pieces.append(_VALUE_NAMES[k][v])
        elif k in _KEY_SYMBOLS:
            pieces.append(f"{_KEY_SYMBOLS[k]} = {v}")
        else:
            pieces.append(f"{k}={v}")
    return ", ".join(pieces)
