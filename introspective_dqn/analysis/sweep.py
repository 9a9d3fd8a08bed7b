"""Loading a sweep: every job folder (``metrics.csv`` beside ``.hydra/overrides.yaml``) read,
checked and joined into one tidy table with each row's condition and name (see
:mod:`introspective_dqn.analyze`, "Input")."""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from introspective_dqn.analysis.conditions import (
    DEFAULT_IGNORE,
    condition_label,
    constant_overrides,
    display_name,
    kept_overrides,
)
from introspective_dqn.analysis.errors import AnalysisError, one_line, warn

REQUIRED_COLUMNS = ("member", "seed", "episode", "env_steps", "return", "length")
OPTIONAL_COLUMNS = ("wall_time", "shaped_return")
METRICS = ("return", "length", "shaped_return")
_TIDY_FRONT = ("sweep", "job", "condition", "name", "member", "seed", "episode", "env_steps")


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
        raise AnalysisError(f"{path}: cannot read overrides: {one_line(e)}") from None
    if data is None:
        return []
    if not isinstance(data, list):
        raise AnalysisError(f"{path}: expected a YAML list of override strings")
    return [str(o).strip() for o in data]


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
        raise AnalysisError(f"{path}: cannot parse CSV: {one_line(e)}") from None
    df.columns = [str(c).strip() for c in df.columns]
    missing = [c for c in required if c not in df.columns]
    if missing:
        raise AnalysisError(f"{path}: missing column {', '.join(repr(c) for c in missing)}")
    for c in (*required, *[c for c in OPTIONAL_COLUMNS if c in df.columns]):
        df[c] = pd.to_numeric(df[c], errors="coerce")
    bad = df[list(required)].isna().any(axis=1)
    if bad.any():
        warn(f"{path}: dropped {int(bad.sum())} row(s) with missing/non-numeric values")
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
        warn(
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
        warn(f"{path}: episode numbers are not 0..n-1 for every member; using row order")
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
    kept = [kept_overrides(r, ignore) for r in raw]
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
        presets[(sweep, rel)] = next((v for k, _, v in (o.partition("=") for o in kept_overrides(job_raw, ()))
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
            warn(f"condition {r.condition!r} seed {r.seed} appears in more than one job; ignoring {r.sweep}/{r.job}")
        drop = runs[dup].set_index(["condition", "seed", "sweep", "job"]).index
        idx = tidy.set_index(["condition", "seed", "sweep", "job"]).index
        tidy = tidy[~idx.isin(drop)].reset_index(drop=True)

    front = [c for c in (*_TIDY_FRONT, *METRICS[:2], *OPTIONAL_COLUMNS) if c in tidy.columns]
    rest = [c for c in tidy.columns if c not in front]
    tidy = tidy[front + rest].copy()
    tidy.attrs["constant_overrides"] = list(constant)
    tidy.attrs["presets"] = presets
    return tidy


def condition_names(df: pd.DataFrame) -> dict[str, str]:
    """condition -> display name (the condition itself where the table has no ``name``)."""
    if "name" not in df.columns:
        return {c: c for c in df["condition"].unique()}
    return df.groupby("condition", sort=False)["name"].first().to_dict()
