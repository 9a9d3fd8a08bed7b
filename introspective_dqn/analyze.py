"""Analyse Hydra sweeps of training runs: tidy table, summary statistics, learning curves.

Usage::

    python -m introspective_dqn.analyze SWEEP_DIR [SWEEP_DIR ...] [--baseline KEY=VALUE[,...]]
        [--out DIR] [--metric return|length|shaped_return] [--threshold X] [--block 100]
        [--last 100] [--ignore KEY ...] [--keep-constant] [--x episodes|env_steps|both]
        [--figure NAME] [--episodes N]

``--episodes N`` keeps each run's first N episodes only, so that conditions run for different
numbers of episodes are summarised (final window, AUC, blocks, curves) at one budget.

Input (the training code's contract): each job directory holds ``metrics.csv`` (one row
per finished episode per population member: ``member, seed, episode, env_steps, return,
length`` [, ``wall_time``, ``shaped_return``, ...]) and ``.hydra/overrides.yaml``. A
SWEEP_DIR may be a Hydra multirun folder (``0/``, ``1/``, ...), a single run folder, or
any folder tree: every ``metrics.csv`` whose folder has ``.hydra/overrides.yaml`` is a job.

Conditions. A job's condition label (the ``condition`` column, the machine key) is its
override list without the seed-like keys (``seed``, ``population``, ``hydra.*``,
``device``, ``logging.*`` and every ``--ignore`` pattern; fnmatch globs such as
``train.*`` are allowed) and without the overrides that every job of all the SWEEP_DIRs
given together shares (e.g. ``env=cartpole`` or ``+experiment=NAME`` in
``-m env=cartpole shaping=none,introspective``; listed once in ``summary.md``;
``--keep-constant`` keeps them; when all jobs form one condition nothing is dropped).
The rest is joined with commas in override order, e.g. ``shaping=introspective,agent.lam=0.4``
(leading ``+``/``++`` are dropped from keys; no remaining override gives ``default``). Jobs
whose labels have the same set of overrides are pooled. An independent run is a unique
``(condition, seed)``, where ``seed`` is the member's own seed from ``metrics.csv``; a job
with population P gives P runs. If two jobs produce the same ``(condition, seed)`` only the
first (in path order) is kept, with a warning.

Names. Legends and summary tables show a readable ``name`` per condition (the tidy and
summary tables keep ``condition`` as well; :func:`display_name`): ``shaping=none`` ->
``Q(λ)`` (``DQN`` on the DQN path), ``shaping=introspective`` -> ``introspective``,
``shaping=rlfd`` -> ``RLfD``, each ``+ N demos`` when the job had demonstrations (N
counted in the file), ``agent.lam=0.4`` -> ``λ = 0.4``, ``similarity=embedding`` ->
``embedding similarity``; ``experiment/condition=X`` (and ``experiment/path=X``) stand for
what ``conf/experiment/condition/X.yaml`` sets, and the demos that a preset sets come from
the job's ``.hydra/config.yaml``; e.g. the paper's Fig. 3 sweep is named ``Q(λ)``,
``RLfD + 10 demos``, ``introspective + 10 demos``. Unknown keys stay ``key=value``.

Baseline. ``--baseline key=value[,key=value]`` picks the condition whose overrides include
all the given pairs (any order; pairs shared by every job may be given too), so
``--baseline shaping=none`` finds ``env=mario,shaping=none`` when ``env`` varies. Matching
no condition, or several, is an error that lists them. Without ``--baseline``: the unique
condition with ``shaping=none`` or ``experiment/condition=plain``, else the first label
alphabetically.

Truncation. Runs of a condition can end after different numbers of episodes (e.g. an
env-step budget). Per condition, every run is cut to the smallest episode count among its
seeds; a comparison with the baseline is made on ``min(n_condition, n_baseline)``
episodes. Differences are reported as warnings and as ``episodes_min``/``episodes_max``.
``tidy.csv`` holds the untruncated data; the env-step curves use it too (interpolated
onto the env-step range covered by all seeds).

Statistics (see :mod:`introspective_dqn.stats` for formulas and citations):

* final performance = mean over the last ``--last`` (100) episodes of each seed; mean over
  seeds with a 95 % percentile-bootstrap CI, and the IQM over seeds;
* AUC = mean over all (compared) episodes of each seed (= whole-run mean return);
* episodes-to-threshold (``--threshold``): per seed, episodes until the trailing
  100-episode mean reaches the threshold; median over seeds (``inf`` when most seeds never
  reach it) and the fraction of seeds that reach it;
* versus the baseline: difference of means of final performance and of AUC with stratified
  bootstrap CIs, Cohen's d, Welch p-values on the per-seed whole-run means and on the last
  100-episode block, the probability of improvement, and the fraction of 100-episode blocks
  whose Welch test gives p < 0.05 (the paper's "t-test ... every hundredth step").

Outputs (in ``--out``, default ``FIRST_SWEEP_DIR/analysis``; nothing is written elsewhere):
``tidy.csv`` (+ ``tidy.parquet`` if pyarrow is installed), ``summary.csv``, ``summary.md``,
``curves_<name>_episodes.{png,pdf}`` and ``curves_<name>_env_steps.{png,pdf}``, one pair
per SWEEP_DIR (or one named ``--figure``). A figure's title names the study
(:func:`figure_title`): the ``--figure`` name, else the preset (``+experiment=NAME``) that all
of its jobs were run with, else its conditions' names.

Bad input ends the CLI with one ``analyze: error: ...`` line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import fnmatch
import functools
import math
import re
import sys
import warnings
import zipfile
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from introspective_dqn import plots
from introspective_dqn import stats as st

__all__ = [
    "AnalysisError",
    "AnalysisWarning",
    "DEFAULT_IGNORE",
    "REQUIRED_COLUMNS",
    "choose_baseline",
    "condition_label",
    "constant_overrides",
    "display_name",
    "figure_title",
    "find_jobs",
    "first_episodes",
    "load_sweep",
    "main",
    "plot_curves",
    "read_metrics",
    "run_matrix",
    "summarize",
    "summary_markdown",
    "truncate_common",
]

REQUIRED_COLUMNS = ("member", "seed", "episode", "env_steps", "return", "length")
OPTIONAL_COLUMNS = ("wall_time", "shaped_return")
DEFAULT_IGNORE = ("seed", "population", "hydra.*", "device", "logging.*")
METRICS = ("return", "length", "shaped_return")
_TIDY_FRONT = ("sweep", "job", "condition", "name", "member", "seed", "episode", "env_steps")


class AnalysisError(Exception):
    """Bad input; the CLI prints the message as one line and exits with code 2."""


class AnalysisWarning(UserWarning):
    """Something in the data worth knowing (truncation, duplicates, dropped rows)."""


def _warn(msg: str) -> None:
    warnings.warn(msg, AnalysisWarning, stacklevel=3)


def _one_line(msg: object) -> str:
    return " ".join(str(msg).split())


# ------------------------------------------------------------------------------ loading


def _natural_key(path: Path) -> list:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.as_posix())]


def find_jobs(root: str | Path, exclude: Path | None = None) -> list[Path]:
    """Job directories under ``root``: folders with ``metrics.csv`` and ``.hydra/overrides.yaml``.

    ``root`` itself may be a job. Searched recursively, sorted in natural order
    (``2`` before ``10``); folders under ``exclude`` (the output folder) are skipped.
    """
    root = Path(root)
    if not root.is_dir():
        raise AnalysisError(f"{root}: not a directory")
    found = sorted((p.parent for p in root.rglob("metrics.csv")), key=_natural_key)
    if exclude is not None:
        ex = exclude.resolve()
        found = [p for p in found if not p.resolve().is_relative_to(ex)]
    jobs = [p for p in found if (p / ".hydra" / "overrides.yaml").is_file()]
    if not jobs:
        if found:
            raise AnalysisError(
                f"{root}: found metrics.csv but no .hydra/overrides.yaml next to it (e.g. in {found[0]})"
            )
        raise AnalysisError(f"{root}: no metrics.csv found (expected a Hydra run or multirun folder)")
    return jobs


def read_overrides(job_dir: Path) -> list[str]:
    """The job's Hydra override strings from ``.hydra/overrides.yaml``."""
    path = Path(job_dir) / ".hydra" / "overrides.yaml"
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise AnalysisError(f"{path}: cannot read overrides: {_one_line(e)}") from None
    if data is None:
        return []
    if not isinstance(data, list):
        raise AnalysisError(f"{path}: expected a YAML list of override strings")
    return [str(o).strip() for o in data]


def _split_label(label: str) -> list[str]:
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


def _kept_overrides(overrides: Iterable[str], ignore: Iterable[str]) -> list[str]:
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
    parts = _kept_overrides(overrides, ignore)
    return (",".join(parts) if parts else "default"), tuple(sorted(parts))


def _label_pairs(label: str) -> frozenset[str]:
    return frozenset() if label == "default" else frozenset(_kept_overrides(_split_label(label), ()))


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

_PACKAGE_CONF = Path(__file__).resolve().parents[1] / "conf"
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
    parts = [] if label == "default" else _kept_overrides(_split_label(label), ())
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


def _read_yaml_dict(path: Path) -> dict | None:
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def read_metrics(path: str | Path, required: Sequence[str] = REQUIRED_COLUMNS) -> pd.DataFrame:
    """Read and validate one ``metrics.csv``; errors are one line naming the file."""
    path = Path(path)
    try:
        df = pd.read_csv(path)
    except pd.errors.EmptyDataError:
        raise AnalysisError(f"{path}: empty file (no header)") from None
    except (OSError, pd.errors.ParserError, UnicodeDecodeError) as e:
        raise AnalysisError(f"{path}: cannot parse CSV: {_one_line(e)}") from None
    df.columns = [str(c).strip() for c in df.columns]
    missing = [c for c in required if c not in df.columns]
    if missing:
        raise AnalysisError(f"{path}: missing column {', '.join(repr(c) for c in missing)}")
    for c in (*required, *[c for c in OPTIONAL_COLUMNS if c in df.columns]):
        df[c] = pd.to_numeric(df[c], errors="coerce")
    bad = df[list(required)].isna().any(axis=1)
    if bad.any():
        _warn(f"{path}: dropped {int(bad.sum())} row(s) with missing/non-numeric values")
        df = df[~bad]
    if df.empty:
        raise AnalysisError(f"{path}: no complete rows")
    for c in ("member", "seed", "episode"):
        df[c] = df[c].astype(np.int64)
    if df.duplicated(["member", "episode"]).any():
        # the monitor appends: a job re-run in the same folder starts again at episode 0
        restart = df.groupby("member")["episode"].diff().le(0)
        segment = restart.astype(int).groupby(df["member"]).cumsum()
        keep = segment == segment.groupby(df["member"]).transform("max")
        _warn(
            f"{path}: episode numbers restart within a member (appended re-run?); "
            f"keeping the last run, dropping {int((~keep).sum())} row(s)"
        )
        df = df[keep]
        if df.duplicated(["member", "episode"]).any():
            raise AnalysisError(f"{path}: duplicate (member, episode) rows")
    seeds_per_member = df.groupby("member")["seed"].nunique()
    if (seeds_per_member > 1).any():
        raise AnalysisError(f"{path}: member {int(seeds_per_member.idxmax())} has more than one seed")
    df = df.sort_values(["member", "episode"], kind="stable").reset_index(drop=True)
    n = df.groupby("member")["episode"].transform("size")
    first = df.groupby("member")["episode"].transform("min")
    last = df.groupby("member")["episode"].transform("max")
    if ((first != 0) | (last != n - 1)).any():
        _warn(f"{path}: episode numbers are not 0..n-1 for every member; using row order")
    return df


def load_sweep(
    paths: str | Path | Sequence[str | Path],
    ignore: Iterable[str] = (),
    metric: str | None = None,
    progress: bool = True,
    exclude: str | Path | None = None,
    drop_constant: bool = True,
) -> pd.DataFrame:
    """Read every job under ``paths`` into one tidy DataFrame (one row per episode per run).

    Columns: ``sweep`` (the path argument the job was found under), ``job`` (job folder
    relative to it), ``condition`` (the machine key, see :func:`condition_label`; ``ignore``
    adds patterns to :data:`DEFAULT_IGNORE`; with ``drop_constant`` the overrides shared by
    every job of all ``paths``, :func:`constant_overrides`, are left out too), ``name`` (the
    readable :func:`display_name`, unique per condition), ``member, seed, episode,
    env_steps, return, length, wall_time, shaped_return`` (optional columns are NaN when
    absent) and any further columns of the CSVs. ``metric``, if given, must be a column of
    every file. ``attrs["constant_overrides"]`` lists the overrides left out as constant;
    ``attrs["presets"]`` maps each job's ``(sweep, job)`` to the value of its ``experiment``
    override (the preset; ``None`` without one), whatever ``ignore`` says.  A tqdm progress bar runs over jobs when ``progress`` (and stderr is a terminal).
    """
    from tqdm.auto import tqdm

    if isinstance(paths, str | Path):
        paths = [paths]
    if not paths:
        raise AnalysisError("no sweep directory given")
    ignore = (*DEFAULT_IGNORE, *ignore)
    required = tuple(REQUIRED_COLUMNS) + ((metric,) if metric and metric not in REQUIRED_COLUMNS else ())
    exclude_path = Path(exclude) if exclude is not None else None
    jobs = [(str(p), Path(p), j) for p in paths for j in find_jobs(p, exclude_path)]
    raw = [read_overrides(job) for _, _, job in jobs]
    kept = [_kept_overrides(r, ignore) for r in raw]
    constant = constant_overrides(kept) if drop_constant else []

    labels: dict[tuple, str] = {}  # order-free key -> first label seen
    first_job: dict[str, Path] = {}
    frames = []
    presets: dict[tuple[str, str], str | None] = {}
    for (sweep, root, job), parts, job_raw in tqdm(list(zip(jobs, kept, raw, strict=True)), desc="reading jobs",
                                                   unit="job", disable=None if progress else True):
        label, key = condition_label([p for p in parts if p not in constant], ())
        label = labels.setdefault(key, label)
        first_job.setdefault(label, job)
        df = read_metrics(job / "metrics.csv", required)
        rel = job.relative_to(root).as_posix()
        presets[(sweep, rel)] = next((v for k, _, v in (o.partition("=") for o in _kept_overrides(job_raw, ()))
                                      if k == "experiment"), None)
        df.insert(0, "condition", label)
        df.insert(0, "job", rel)
        df.insert(0, "sweep", sweep)
        frames.append(df)
    tidy = pd.concat(frames, ignore_index=True)
    for c in OPTIONAL_COLUMNS:
        if c not in tidy.columns:
            tidy[c] = np.nan

    names = {}
    for label, job in first_job.items():
        hydra_file = _read_yaml_dict(job / ".hydra" / "hydra.yaml") or {}
        hydra_cfg = hydra_file.get("hydra") if isinstance(hydra_file.get("hydra"), dict) else None
        names[label] = display_name(label, _read_yaml_dict(job / ".hydra" / "config.yaml"), hydra_cfg)
    counts = pd.Series(list(names.values())).value_counts()
    names = {c: (n if counts[n] == 1 else f"{n} [{c}]") for c, n in names.items()}
    tidy.insert(tidy.columns.get_loc("condition") + 1, "name", tidy["condition"].map(names))

    # one independent run = one (condition, seed); keep the first job that produced it
    runs = tidy[["condition", "seed", "sweep", "job"]].drop_duplicates()
    dup = runs.duplicated(["condition", "seed"], keep="first")
    if dup.any():
        for _, r in runs[dup].iterrows():
            _warn(f"condition {r.condition!r} seed {r.seed} appears in more than one job; ignoring {r.sweep}/{r.job}")
        drop = runs[dup].set_index(["condition", "seed", "sweep", "job"]).index
        idx = tidy.set_index(["condition", "seed", "sweep", "job"]).index
        tidy = tidy[~idx.isin(drop)].reset_index(drop=True)

    front = [c for c in (*_TIDY_FRONT, *METRICS[:2], *OPTIONAL_COLUMNS) if c in tidy.columns]
    rest = [c for c in tidy.columns if c not in front]
    tidy = tidy[front + rest].copy()
    tidy.attrs["constant_overrides"] = list(constant)
    tidy.attrs["presets"] = presets
    return tidy


def _names(df: pd.DataFrame) -> dict[str, str]:
    """condition -> display name (the condition itself where the table has no ``name``)."""
    if "name" not in df.columns:
        return {c: c for c in df["condition"].unique()}
    return df.groupby("condition", sort=False)["name"].first().to_dict()


# ------------------------------------------------------------------------- reshaping


def _seed_sizes(df: pd.DataFrame) -> pd.DataFrame:
    sizes = df.groupby(["condition", "seed"]).size().rename("n").reset_index()
    return sizes.groupby("condition")["n"].agg(["count", "min", "max"])


def truncate_common(df: pd.DataFrame, quiet: bool = False) -> pd.DataFrame:
    """Cut every run of a condition to that condition's smallest episode count.

    Adds ``idx``, the 0-based episode position within the run (row order after sorting by
    episode). Warns (unless ``quiet``) for every condition whose seeds differ in length.
    """
    df = df.sort_values(["condition", "seed", "episode"], kind="stable").copy()
    df["idx"] = df.groupby(["condition", "seed"]).cumcount()
    sizes = _seed_sizes(df)
    if not quiet:
        for cond, r in sizes[sizes["min"] != sizes["max"]].iterrows():
            _warn(
                f"condition {cond!r}: seeds have {r['min']}..{r['max']} episodes; "
                f"truncating all {r['count']} seeds to {r['min']}"
            )
    n_common = df["condition"].map(sizes["min"])
    return df[df["idx"] < n_common].reset_index(drop=True)


def first_episodes(df: pd.DataFrame, n: int) -> pd.DataFrame:
    """Each run's (condition and seed's) first ``n`` episodes, in episode order (``--episodes``)."""
    df = df.sort_values(["condition", "seed", "episode"], kind="stable")
    return df[df.groupby(["condition", "seed"]).cumcount() < n].reset_index(drop=True)


def run_matrix(df: pd.DataFrame, condition: str, column: str = "return", n: int | None = None):
    """``(seeds, values [n_seeds, n_episodes])`` of one condition of a :func:`truncate_common` table.

    ``n`` cuts further to the first ``n`` episodes.
    """
    sub = df[df["condition"] == condition]
    if sub.empty:
        raise AnalysisError(f"condition {condition!r} not in the data")
    wide = sub.pivot(index="seed", columns="idx", values=column).sort_index()
    values = wide.to_numpy(dtype=float)
    if n is not None:
        values = values[:, :n]
    return wide.index.to_numpy(), values


def _ordered_conditions(conditions: Iterable[str], baseline: str | None) -> list[str]:
    conds = sorted(set(conditions))
    if baseline in conds:
        conds.remove(baseline)
        conds.insert(0, baseline)
    return conds


def _unshaped(label: str) -> bool:
    pairs = _label_pairs(label)
    return "shaping=none" in pairs or "experiment/condition=plain" in pairs


def choose_baseline(
    conditions: Iterable[str], baseline: str | None = None, constant: Iterable[str] = ()
) -> str:
    """The baseline condition label.

    Given ``baseline`` (``key=value[,key=value...]``): a label equal to it, or else the
    one condition whose overrides include all of its pairs (any order; pairs listed in
    ``constant``, the overrides every job shares, are not needed in the label). No match,
    or several, is an :class:`AnalysisError` naming the conditions. Otherwise: the unique
    condition with ``shaping=none`` (or ``experiment/condition=plain``), or failing that
    the first label alphabetically.
    """
    conds = sorted(set(conditions))
    if not conds:
        raise AnalysisError("no conditions in the data")
    if baseline is not None:
        if baseline in conds:
            return baseline
        want = frozenset(_kept_overrides(_split_label(baseline), ())) - frozenset(constant)
        matches = [c for c in conds if want <= _label_pairs(c)]
        if len(matches) == 1:
            return matches[0]
        if matches:
            raise AnalysisError(
                f"baseline {baseline!r} matches {len(matches)} conditions: {' | '.join(matches)}; "
                "add key=value pairs to pick one"
            )
        raise AnalysisError(f"baseline {baseline!r} not found; conditions are: {' | '.join(conds)}")
    none = [c for c in conds if _unshaped(c)]
    return none[0] if len(none) == 1 else conds[0]


# ------------------------------------------------------------------------ statistics


def summarize(
    df: pd.DataFrame,
    baseline: str | None = None,
    metric: str = "return",
    block: int = 100,
    last: int = 100,
    threshold: float | None = None,
    window: int = 100,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
    quiet: bool = False,
) -> pd.DataFrame:
    """One row per condition (baseline first) with per-condition and versus-baseline statistics.

    ``condition`` is the label (the key ``baseline`` is matched against, see
    :func:`choose_baseline`), ``name`` its display name (the table's ``name`` column, or the
    label). Per condition (on its own common episode count): ``n_seeds``, ``episodes`` (common),
    ``episodes_min``/``episodes_max`` (before truncation), ``final_mean`` with
    ``final_ci_low``/``final_ci_high`` (bootstrap CI of the mean over seeds), ``final_iqm``,
    ``auc_mean`` with its CI; with ``threshold``: ``ett_median`` (episodes to threshold,
    median over seeds, ``inf`` = not reached), ``ett_reached`` (fraction of seeds),
    ``steps_to_threshold_median`` (env steps at that episode).

    Versus the baseline (NaN in the baseline's row), on the first
    ``episodes_compared = min(episodes, baseline episodes)`` episodes of both:
    ``final_diff``/``auc_diff`` (condition minus baseline, difference of means over seeds)
    with stratified bootstrap CIs, ``final_cohens_d``/``auc_cohens_d``, ``p_welch_run``
    (Welch on per-seed whole-run means), ``p_welch_last_block`` (Welch on the last full
    ``block``), ``poi_final``/``poi_auc`` (probability of improvement), ``n_blocks`` and
    ``frac_blocks_significant`` (fraction of blocks with Welch p < 0.05, uncorrected).
    """
    if metric not in df.columns:
        raise AnalysisError(f"metric {metric!r} is not a column of the data")
    data = df.dropna(subset=[metric])
    if data.empty:
        raise AnalysisError(f"metric {metric!r} has no values")
    constant = list(df.attrs.get("constant_overrides", ()))
    base = choose_baseline(data["condition"], baseline, constant)
    names = _names(data)
    sizes = _seed_sizes(data)
    trunc = truncate_common(data, quiet=quiet)
    conds = _ordered_conditions(trunc["condition"], base)
    mats = {c: run_matrix(trunc, c, metric)[1] for c in conds}
    steps = {c: run_matrix(trunc, c, "env_steps")[1] for c in conds}
    boot = dict(n_resamples=n_resamples, confidence=confidence, seed=seed)

    few = [c for c in conds if mats[c].shape[0] < 2]
    if few and not quiet:
        _warn(f"fewer than 2 seeds (no CI or t-test) for: {', '.join(few)}")
    rows = []
    for c in conds:
        m = mats[c]
        final = st.final_performance(m, last)
        auc = st.area_under_curve(m)
        row = {
            "condition": c,
            "name": names.get(c, c),
            "is_baseline": c == base,
            "n_seeds": m.shape[0],
            "episodes": m.shape[1],
            "episodes_min": int(sizes.loc[c, "min"]),
            "episodes_max": int(sizes.loc[c, "max"]),
            "final_mean": float(final.mean()),
        }
        row["final_ci_low"], row["final_ci_high"] = st.bootstrap_ci([final], "mean", **boot)
        row["final_iqm"] = float(st.iqm(final))
        row["auc_mean"] = float(auc.mean())
        row["auc_ci_low"], row["auc_ci_high"] = st.bootstrap_ci([auc], "mean", **boot)
        if threshold is not None:
            ett = np.array([st.episodes_to_threshold(r, threshold, window) for r in m])
            reached = np.isfinite(ett)
            at = [s[int(e) - 1] if np.isfinite(e) else np.inf for s, e in zip(steps[c], ett, strict=True)]
            row["ett_median"] = float(np.median(ett))
            row["ett_reached"] = float(reached.mean())
            row["steps_to_threshold_median"] = float(np.median(at))
        row.update(_compare(m, mats[base], last, block, boot) if c != base else {})
        rows.append(row)
    out = pd.DataFrame(rows)
    cmp_cols = list(_compare(mats[base], mats[base], last, block, boot).keys())
    for col in cmp_cols:
        if col not in out.columns:
            out[col] = np.nan
    out.attrs.update(
        baseline=base, baseline_name=names.get(base, base), constant_overrides=constant,
        metric=metric, block=block, last=last, threshold=threshold,
        window=window, n_resamples=n_resamples, confidence=confidence,
    )
    return out


def _compare(m: np.ndarray, b: np.ndarray, last: int, block: int, boot: dict) -> dict:
    """Statistics of condition curves ``m`` versus baseline curves ``b`` ([seeds, episodes])."""
    n = min(m.shape[1], b.shape[1])
    m, b = m[:, :n], b[:, :n]
    fm, fb = st.final_performance(m, last), st.final_performance(b, last)
    am, ab = st.area_under_curve(m), st.area_under_curve(b)
    r: dict = {"episodes_compared": n}
    r["final_diff"] = float(fm.mean() - fb.mean())
    r["final_diff_ci_low"], r["final_diff_ci_high"] = st.bootstrap_diff_ci(fm, fb, np.mean, **boot)
    r["final_cohens_d"] = st.cohens_d(fm, fb)
    r["auc_diff"] = float(am.mean() - ab.mean())
    r["auc_diff_ci_low"], r["auc_diff_ci_high"] = st.bootstrap_diff_ci(am, ab, np.mean, **boot)
    r["auc_cohens_d"] = st.cohens_d(am, ab)
    r["p_welch_run"] = float(st.whole_run_welch(m, b).p)
    blocks = st.blockwise_welch(m, b, block) if n >= block else None
    r["n_blocks"] = 0 if blocks is None else len(blocks.p)
    r["p_welch_last_block"] = float(blocks.p[-1]) if r["n_blocks"] else float("nan")
    r["frac_blocks_significant"] = float(np.mean(blocks.p < 0.05)) if r["n_blocks"] else float("nan")
    r["poi_final"] = st.probability_of_improvement(fm, fb)
    r["poi_auc"] = st.probability_of_improvement(am, ab)
    return r


def _fmt(x, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if isinstance(x, float) and math.isinf(x):
        return "never" if x > 0 else "-inf"
    if isinstance(x, int | np.integer):
        return str(x)
    return f"{x:.{digits}g}"


def _fmt_p(p) -> str:
    if p is None or math.isnan(p):
        return "–"
    return f"{p:.2e}" if p < 1e-3 else f"{p:.3f}"


def _ci(mean, lo, hi) -> str:
    return f"{_fmt(mean)} [{_fmt(lo)}, {_fmt(hi)}]"


def _name_of(row) -> str:
    name = row.get("name") if hasattr(row, "get") else None
    return row.condition if name is None or (isinstance(name, float) and math.isnan(name)) else str(name)


def _cond_cell(name, label) -> str:
    """``name (`label`)``, or just ``label`` in code font when the name adds nothing."""
    return f"`{label}`" if name == label else f"{name} (`{label}`)"


def summary_markdown(summary: pd.DataFrame) -> str:
    """Render :func:`summarize`'s table (and its settings in ``attrs``) as Markdown."""
    a = summary.attrs
    pct = int(round(100 * a.get("confidence", 0.95)))
    base = a.get("baseline")
    base_name = a.get("baseline_name", base)
    common = a.get("constant_overrides") or []
    lines = [
        f"# Summary: metric `{a.get('metric', 'return')}`",
        "",
        f"Baseline: {_cond_cell(base_name, base)}. Final = mean of the last {a.get('last')} episodes per seed; "
        f"AUC = mean over all episodes per seed; [{pct}% percentile-bootstrap CI over seeds]; "
        f"IQM = interquartile mean over seeds.",
        "",
    ]
    if common:
        lines[-1:-1] = ["", "Common to every job (left out of the labels): "
                        + ", ".join(f"`{o}`" for o in common) + "."]
    has_ett = "ett_median" in summary.columns
    head = ["condition", "seeds", "episodes", "final mean", "final IQM", "AUC"]
    if has_ett:
        head += [f"episodes to {a.get('threshold'):g} (median)", "reached"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in summary.iterrows():
        eps = str(r.episodes) if r.episodes_min == r.episodes_max else f"{r.episodes} (of ≤{r.episodes_max})"
        cells = [
            _cond_cell(_name_of(r), r.condition) + (" (baseline)" if r.is_baseline else ""),
            str(r.n_seeds), eps,
            _ci(r.final_mean, r.final_ci_low, r.final_ci_high),
            _fmt(r.final_iqm),
            _ci(r.auc_mean, r.auc_ci_low, r.auc_ci_high),
        ]
        if has_ett:
            cells += [_fmt(r.ett_median), f"{r.ett_reached:.0%}"]
        lines.append("| " + " | ".join(cells) + " |")
    others = summary[~summary["is_baseline"]]
    if len(others):
        lines += [
            "",
            f"## Versus the baseline (condition − baseline; Welch t-tests over seeds, "
            f"blocks of {a.get('block')} episodes)",
            "",
        ]
        head = ["condition", "Δ final", "d (final)", "Δ AUC", "d (AUC)", "p (run mean)",
                "p (last block)", "P(improve) final", "blocks p<0.05"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for _, r in others.iterrows():
            blocks = "–" if not r.n_blocks else f"{r.frac_blocks_significant:.0%} of {int(r.n_blocks)}"
            lines.append("| " + " | ".join([
                _cond_cell(_name_of(r), r.condition),
                _ci(r.final_diff, r.final_diff_ci_low, r.final_diff_ci_high),
                _fmt(r.final_cohens_d),
                _ci(r.auc_diff, r.auc_diff_ci_low, r.auc_diff_ci_high),
                _fmt(r.auc_cohens_d),
                _fmt_p(r.p_welch_run),
                _fmt_p(r.p_welch_last_block),
                _fmt(r.poi_final),
                blocks,
            ]) + " |")
        lines += [
            "",
            "Blockwise test: each seed's episodes are averaged over consecutive "
            f"{a.get('block')}-episode blocks; at every block the per-seed block means of the two "
            "conditions are compared with Welch's t-test (no multiple-comparison correction: "
            "≈5% of blocks are expected below 0.05 when there is no effect).",
        ]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- plotting


def plot_curves(
    df: pd.DataFrame,
    metric: str = "return",
    x: str = "episodes",
    smooth: int = 100,
    baseline: str | None = None,
    confidence: float = 0.95,
    n_resamples: int = 1000,
    seed: int = 0,
    n_points: int = 500,
    title: str | None = None,
    ax=None,
    quiet: bool = True,
):
    """Learning curves, mean over seeds with bootstrap CI bands, one line per condition.

    The legend shows each condition's display name (the table's ``name`` column, if any).

    ``x="episodes"``: per condition on its common episode count (:func:`truncate_common`).
    ``x="env_steps"``: each seed's (untruncated) smoothed curve interpolated onto the env-step
    range covered by all seeds of the condition. Smoothing: trailing running mean over
    ``smooth`` episodes (``1`` = none). Returns the matplotlib Figure (drawn on ``ax`` if given).
    """
    if x not in ("episodes", "env_steps"):
        raise ValueError("x must be 'episodes' or 'env_steps'")
    data = df.dropna(subset=[metric])
    base = choose_baseline(data["condition"], baseline, df.attrs.get("constant_overrides", ())) if len(data) else None
    conds = _ordered_conditions(data["condition"], base)
    names = _names(data) if len(data) else {}
    curves = {}
    if x == "episodes":
        trunc = truncate_common(data, quiet=quiet)
        for c in conds:
            values = st.running_mean(run_matrix(trunc, c, metric)[1], smooth)
            curves[names[c]] = (np.arange(1, values.shape[1] + 1), values)
        xlabel = "episode"
    else:
        for c in conds:
            sub = data[data["condition"] == c].sort_values(["seed", "episode"])
            xs, ys = [], []
            for _, g in sub.groupby("seed", sort=True):
                xs.append(g["env_steps"].to_numpy(dtype=float))
                ys.append(st.running_mean(g[metric].to_numpy(dtype=float), smooth))
            grid, values = plots.interp_to_grid(xs, ys, n_points)
            if grid.size == 0:
                _warn(f"condition {c!r}: seeds' env-step ranges do not overlap; not plotted")
            curves[names[c]] = (grid, values)
        xlabel = "environment steps"
    if ax is None:
        fig = plots.new_figure()
        ax = fig.axes[0]
    else:
        fig = ax.figure
    smooth_txt = f", running mean over {smooth} episodes" if smooth > 1 else ""
    plots.draw_curves(
        ax, curves, confidence, n_resamples, seed, xlabel=xlabel,
        ylabel=f"{metric}{smooth_txt}", title=title,
    )
    return fig


# -------------------------------------------------------------------------------- CLI


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m introspective_dqn.analyze",
        description="Summarise and plot Hydra sweeps of introspective-dqn training runs.",
    )
    p.add_argument("sweep_dirs", nargs="+", metavar="SWEEP_DIR", help="multirun, run, or any folder tree of jobs")
    p.add_argument("--baseline", metavar="KEY=VALUE[,...]",
                   help="baseline condition: the one whose overrides include these (default: the one with "
                        "shaping=none or experiment/condition=plain)")
    p.add_argument("--out", help="output folder (default: FIRST_SWEEP_DIR/analysis)")
    p.add_argument("--metric", choices=METRICS, default="return")
    p.add_argument("--threshold", type=float, help="report episodes until the running mean reaches this")
    p.add_argument("--window", type=int, default=100, help="running-mean window for --threshold (100)")
    p.add_argument("--episodes", type=int, metavar="N",
                   help="use only each run's first N episodes (conditions compared at one budget)")
    p.add_argument("--block", type=int, default=100, help="episodes per t-test block (100)")
    p.add_argument("--last", type=int, default=100, help="episodes averaged for final performance (100)")
    p.add_argument("--smooth", type=int, default=100, help="running-mean window of the plotted curves (100)")
    p.add_argument("--ignore", action="append", default=[], metavar="KEY",
                   help="override key (fnmatch pattern) to leave out of condition labels; repeatable")
    p.add_argument("--keep-constant", action="store_true",
                   help="keep overrides that every job shares in the condition labels")
    p.add_argument("--x", choices=("episodes", "env_steps", "both"), default="both", help="curve x-axis")
    p.add_argument("--figure", help="draw all sweeps into one figure with this name")
    p.add_argument("--n-boot", type=int, default=2000, help="bootstrap resamples (2000)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap RNG seed")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def figure_title(df: pd.DataFrame, baseline: str | None = None, presets: dict | None = None) -> str:
    """The study that the rows of ``df`` show, for a figure's title: the preset
    (``experiment=NAME``) that every job of ``df`` was run with, else its conditions' display
    names in the legend's order (the ``baseline`` label first if ``df`` has it, else the one
    :func:`choose_baseline` picks), joined by " vs ".  ``presets`` maps ``(sweep, job)`` to a
    job's preset (default ``df.attrs["presets"]``, from :func:`load_sweep`)."""
    presets = df.attrs.get("presets", {}) if presets is None else presets
    found = {presets.get(k) for k in df[["sweep", "job"]].drop_duplicates().itertuples(index=False, name=None)}
    if len(found) == 1 and None not in found:
        return found.pop()
    if baseline not in set(df["condition"]):
        baseline = choose_baseline(df["condition"])
    names = _names(df)
    return " vs ".join(names[c] for c in _ordered_conditions(df["condition"], baseline))


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", text).strip("_") or "sweep"


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"analyze: warning: {_one_line(message)}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns 0, or raises ``SystemExit(2)`` after a one-line error."""
    import matplotlib

    matplotlib.use("Agg")
    args = _parser().parse_args(argv)
    old_show = warnings.showwarning
    warnings.showwarning = _show_warning
    try:
        return _run(args)
    except AnalysisError as e:
        print(f"analyze: error: {_one_line(e)}", file=sys.stderr)
        raise SystemExit(2) from None
    finally:
        warnings.showwarning = old_show


def _run(args: argparse.Namespace) -> int:
    for flag in ("block", "last", "window", "smooth", "n_boot"):
        if getattr(args, flag) < 1:
            raise AnalysisError(f"--{flag.replace('_', '-')} must be >= 1")
    if args.episodes is not None and args.episodes < 1:
        raise AnalysisError("--episodes must be >= 1")
    for d in args.sweep_dirs:
        if not Path(d).is_dir():
            raise AnalysisError(f"{d}: not a directory")
    out = Path(args.out) if args.out else Path(args.sweep_dirs[0]) / "analysis"
    if out.exists() and not out.is_dir():
        raise AnalysisError(f"--out {out}: exists and is not a directory")

    df = load_sweep(args.sweep_dirs, ignore=args.ignore, metric=args.metric,
                    progress=not args.no_progress, exclude=out, drop_constant=not args.keep_constant)
    if args.episodes is not None:
        df = first_episodes(df, args.episodes)
    # fail before writing anything
    base = choose_baseline(df["condition"], args.baseline, df.attrs["constant_overrides"])
    summary = summarize(
        df, baseline=base, metric=args.metric, block=args.block, last=args.last,
        threshold=args.threshold, window=args.window, n_resamples=args.n_boot, seed=args.seed,
    )

    out.mkdir(parents=True, exist_ok=True)
    written = []
    df.to_csv(out / "tidy.csv", index=False)
    written.append(out / "tidy.csv")
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        pass
    else:
        df.to_parquet(out / "tidy.parquet", index=False)
        written.append(out / "tidy.parquet")
    summary.to_csv(out / "summary.csv", index=False)
    md = summary_markdown(summary)
    (out / "summary.md").write_text(md)
    written += [out / "summary.csv", out / "summary.md"]

    if args.figure:
        groups = [(_safe_name(args.figure), args.figure, df)]
    else:
        groups, used = [], set()
        for sweep, g in df.groupby("sweep", sort=False):
            name = _safe_name(Path(sweep).resolve().name)
            while name in used:
                name += "_"
            used.add(name)
            groups.append((name, figure_title(g, base, df.attrs.get("presets", {})), g))
    xs = ("episodes", "env_steps") if args.x == "both" else (args.x,)
    for name, title, g in groups:
        for x in xs:
            # a sweep without the baseline condition still gets its figure
            fig = plot_curves(g, metric=args.metric, x=x, smooth=args.smooth,
                              baseline=base if (g["condition"] == base).any() else None,
                              n_resamples=min(args.n_boot, 1000), seed=args.seed, title=title)
            for ext in ("png", "pdf"):
                path = out / f"curves_{name}_{x}.{ext}"
                fig.savefig(path, dpi=150)
                written.append(path)
    print(md)
    print("wrote: " + ", ".join(str(p) for p in written))
    return 0


if __name__ == "__main__":
    sys.exit(main())
