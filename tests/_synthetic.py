"""Synthetic Hydra sweep folders with known effects, for the analysis tests and notebook test.

Layout written by :func:`make_sweep`::

    root/multirun.yaml
    root/0/metrics.csv, root/0/.hydra/overrides.yaml, root/0/.hydra/config.yaml
    root/1/...

Every member's return curve is ``base(episode) + effect + seed_offset + noise`` with
``base`` a saturating learning curve, ``seed_offset ~ N(0, seed_sd)`` per member and
``noise ~ N(0, noise_sd)`` per episode; ``length = max(1, round(return))`` (CartPole-like)
and ``env_steps`` is the cumulative length.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

COLUMNS = ("member", "seed", "episode", "env_steps", "return", "shaped_return", "length", "wall_time")


def base_curve(n_episodes: int) -> np.ndarray:
    ep = np.arange(n_episodes)
    return 20.0 + 150.0 * (1.0 - np.exp(-ep / 80.0))


def write_job(
    job_dir: Path,
    overrides: Sequence[str],
    seed: int,
    population: int,
    n_episodes: int | Sequence[int],
    effect: float,
    rng: np.random.Generator,
    noise_sd: float = 20.0,
    seed_sd: float = 8.0,
    drop_columns: Sequence[str] = (),
) -> pd.DataFrame:
    """One job folder; ``n_episodes`` may be one count per member."""
    job_dir = Path(job_dir)
    (job_dir / ".hydra").mkdir(parents=True, exist_ok=True)
    lines = "".join(f"- {o}\n" for o in overrides)
    (job_dir / ".hydra" / "overrides.yaml").write_text(lines)
    (job_dir / ".hydra" / "config.yaml").write_text(f"seed: {seed}\npopulation: {population}\n")
    counts = [n_episodes] * population if isinstance(n_episodes, int) else list(n_episodes)
    frames = []
    for m, n in enumerate(counts):
        ret = base_curve(n) + effect + rng.normal(0, seed_sd) + rng.normal(0, noise_sd, n)
        length = np.maximum(1, np.round(ret)).astype(int)
        frames.append(pd.DataFrame({
            "member": m,
            "seed": seed + m,
            "episode": np.arange(n),
            "env_steps": np.cumsum(length),
            "return": ret,
            "shaped_return": ret + 1.0,
            "length": length,
            "wall_time": np.linspace(0.0, 1.0, n),
        }))
    df = pd.concat(frames, ignore_index=True).drop(columns=list(drop_columns))
    df.to_csv(job_dir / "metrics.csv", index=False)
    return df


def make_sweep(
    root: Path,
    conditions: dict[str, float],
    job_seeds: Sequence[int] = (0, 4),
    population: int = 4,
    n_episodes: int = 300,
    extra_overrides: Sequence[str] = (),
    rng_seed: int = 0,
    **kw,
) -> Path:
    """A multirun folder: one job per (condition, job seed); ``conditions`` maps an override
    string such as ``"shaping=introspective"`` (comma-separated for several) to its effect."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(rng_seed)
    i = 0
    for cond, effect in conditions.items():
        for s in job_seeds:
            overrides = [*cond.split(","), f"seed={s}", f"population={population}", *extra_overrides]
            write_job(root / str(i), overrides, s, population, n_episodes, effect, rng, **kw)
            i += 1
    (root / "multirun.yaml").write_text("hydra:\n  mode: MULTIRUN\n")
    return root
