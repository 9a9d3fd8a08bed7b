"""``python -m introspective_dqn.showcase``: what introspection does, side by side, in ~2 minutes.

Three conditions on tile-coded Watkins Q(λ) CartPole with the paper's settings (§4.1, the
defaults of ``conf/``): plain Q(λ) (``shaping=none``), introspective Q(λ) (Alg. 1, the
queue potential of eq. 4) and introspective Q(λ) whose queue the 10 shipped demonstrations
seed (§3.3, ``data/demos/cartpole_10.npz``; paper Fig. 3's condition). Each condition is one
population of ``--seeds`` members (seeds 0..P-1, the same seeds in every condition) trained by
the real command line, ``python -m introspective_dqn.train``, in its own run directory::

    OUT/q_lambda/                  metrics.csv, tb/, .hydra/overrides.yaml  [- shaping=none]
    OUT/introspective/             ...                                      [- shaping=introspective]
    OUT/introspective_demos/       ...                    [- shaping=introspective, - demos=PATH]
    OUT/conf/showcase.yaml         the shared settings (population, episodes), the jobs' primary config
    OUT/learning_curves.png        mean episode length per episode, with 95 % bootstrap bands
    OUT/summary.txt                the printed table

The shared settings live in the generated primary config (``--config-dir OUT/conf
--config-name showcase``, which includes ``conf/config.yaml``), so each job's overrides are
its condition alone and ``python -m introspective_dqn.analyze OUT --baseline shaping=none``
reads the folder as it reads a Hydra multirun. Up to ``--jobs`` (2) conditions train at
once, one process each, the most expensive first.

The table and the figure reuse :mod:`introspective_dqn.analyze` (``load_sweep``,
``summarize``, ``plot_curves``) and :mod:`introspective_dqn.analysis.stats` (``welch_test``): final =
a seed's mean episode length over its last ``--last`` episodes; mean and IQM over seeds; a
95 % percentile-bootstrap CI of the mean over seeds; Welch's t-test of those per-seed final
means against Q(λ).

Bad input (an option out of range, an ``--out`` that already holds files without
``--force``, a Hydra override of a key the showcase sets) ends with one
``showcase: error: ...`` line and exit status 2; a training job that fails ends it with
that job's error line and its exit status, and its log names what went wrong.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import shutil
import subprocess
import sys
import time
import warnings
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

__all__ = ["CONDITIONS", "Condition", "main"]

ROOT = Path(__file__).resolve().parents[2]
DEMOS = ROOT / "data" / "demos" / "cartpole_10.npz"
#: what a user may not override, the showcase sets these itself: these keys and their subkeys ...
RESERVED = ("shaping", "demos", "population", "seed", "train.episodes", "train.frames",
            "hydra.run.dir", "resume", "overwrite")
#: ... and these groups' choices (their subkeys, e.g. agent.lam=0.4, are the user's)
RESERVED_GROUPS = ("env", "agent", "qfunction")


@dataclass(frozen=True)
class Condition:
    name: str  # as printed
    job: str  # its run directory under OUT
    overrides: tuple[str, ...]


CONDITIONS = (
    Condition("Q(λ)", "q_lambda", ("shaping=none",)),
    Condition("introspective", "introspective", ("shaping=introspective",)),
    Condition("introspective + 10 demos", "introspective_demos",
              ("shaping=introspective", f"demos={DEMOS}")),
)
BASELINE = CONDITIONS[0].name
#: training order: the most expensive first (the demo-seeded members soon run ~1000-step episodes)
ORDER = ("introspective_demos", "introspective", "q_lambda")
OUTPUTS = ("conf", "learning_curves.png", "summary.txt", "analysis", *(c.job for c in CONDITIONS))


class ShowcaseError(Exception):
    """Bad input: one line on stderr, exit status 2."""


class JobFailed(Exception):
    def __init__(self, msg: str, code: int):
        super().__init__(msg)
        self.code = code


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, not argparse's usage + error
        print(f"showcase: error: {message} (see --help)", file=sys.stderr)
        raise SystemExit(2)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="python -m introspective_dqn.showcase",
        description="Q(λ), introspective Q(λ) and introspective Q(λ) + 10 demos on CartPole, "
                    "side by side: a table with CIs and p-values, and learning curves.",
    )
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE",
                   help="extra Hydra overrides for every condition (e.g. agent.lam=0.4)")
    p.add_argument("--out", help="showcase folder (default: runs/showcase/DATE_TIME)")
    p.add_argument("--force", action="store_true", help="replace the showcase files already in --out")
    p.add_argument("--seeds", type=int, default=10, help="seeds (population members) per condition (10)")
    p.add_argument("--episodes", type=int, default=100, help="episodes per seed (100)")
    p.add_argument("--last", type=int, default=20, help="final = mean of each seed's last N episodes (20)")
    p.add_argument("--smooth", type=int, default=10, help="running-mean window of the curves (10)")
    p.add_argument("--jobs", type=int, default=2, help="conditions trained at once (2)")
    return p


# --------------------------------------------------------------------------- set up


def _check(args: argparse.Namespace) -> Path:
    for flag, low in (("seeds", 2), ("episodes", 1), ("last", 1), ("smooth", 1), ("jobs", 1)):
        if getattr(args, flag) < low:
            raise ShowcaseError(f"--{flag} must be >= {low}, got {getattr(args, flag)}")
    for o in args.overrides:
        key, eq, _ = o.partition("=")
        key = key.strip().lstrip("+~")
        if not eq or not key:
            raise ShowcaseError(f"override {o!r} is not KEY=VALUE")
        if key in RESERVED_GROUPS or any(key == r or key.startswith(r + ".") for r in RESERVED):
            raise ShowcaseError(f"override {o!r}: the showcase sets {key} itself "
                                "(use --seeds/--episodes, or the training CLI for other setups)")
    if not DEMOS.is_file():
        raise ShowcaseError(f"demonstrations not found: {DEMOS}")
    if args.out is None:
        out = Path("runs") / "showcase" / _dt.datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    else:
        out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ShowcaseError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        ours = [n for n in OUTPUTS if (out / n).exists()]
        if not args.force:
            what = "a showcase" if ours else "files"
            raise ShowcaseError(f"--out {out} already holds {what}; choose another folder or add --force")
        others = sorted(p.name for p in out.iterdir() if p.name not in OUTPUTS)
        if others:  # --force replaces a showcase, never unrelated files
            raise ShowcaseError(f"--out {out} holds files that are not a showcase's ({', '.join(others[:3])}); "
                                "choose another folder")
    return out


def _write_config(out: Path, args: argparse.Namespace) -> Path:
    conf = out / "conf"
    conf.mkdir(parents=True, exist_ok=True)
    (conf / "showcase.yaml").write_text(
        "# Written by python -m introspective_dqn.showcase: the settings its jobs share. The primary\n"
        "# config of every job (--config-dir THIS_FOLDER --config-name showcase); conf/config.yaml\n"
        "# gives the rest (the paper's CartPole settings). Each job's overrides are its condition.\n"
        "defaults:\n  - config\n  - _self_\n"
        f"seed: 0\npopulation: {args.seeds}\n"
        f"train:\n  episodes: {args.episodes}\n"
        "logging:\n  progress: false   # jobs run side by side; follow them in TensorBoard\n"
    )
    return conf


def _command(cond: Condition, out: Path, conf: Path, extra: Sequence[str]) -> list[str]:
    return [sys.executable, "-m", "introspective_dqn.train",
            "--config-dir", str(conf.resolve()), "--config-name", "showcase",
            *cond.overrides, *extra, f"hydra.run.dir={(out / cond.job).resolve()}"]


# ---------------------------------------------------------------------------- train


def _train(cond: Condition, out: Path, conf: Path, extra: Sequence[str]) -> float:
    job = out / cond.job
    job.mkdir(parents=True, exist_ok=True)
    log = job / "stdout.log"
    start = time.perf_counter()
    with open(log, "w") as fh:
        fh.write(" ".join(_command(cond, out, conf, extra)) + "\n")
        fh.flush()
        rc = subprocess.run(_command(cond, out, conf, extra), stdout=fh, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, env={**os.environ, "PYTHONPATH": _pythonpath()}).returncode
    took = time.perf_counter() - start
    if rc != 0:
        lines = [ln for ln in log.read_text().splitlines() if ln.strip()]
        errs = [ln for ln in lines if ln.startswith("error:")]
        last = (errs or lines or ["(no output)"])[-1]
        raise JobFailed(f"{cond.name} failed (exit {rc}): {last.removeprefix('error: ')} [log: {log}]", rc)
    print(f"  {cond.name:<26} done in {took:5.1f} s", flush=True)
    return took


def _pythonpath() -> str:
    # the jobs import this checkout's package, whatever the working directory
    old = os.environ.get("PYTHONPATH")
    return str(ROOT) + (os.pathsep + old if old else "")


def _train_all(out: Path, conf: Path, args: argparse.Namespace) -> None:
    by_job = {c.job: c for c in CONDITIONS}
    todo = [by_job[j] for j in ORDER]
    with ThreadPoolExecutor(max_workers=min(args.jobs, len(todo))) as pool:
        futures = [pool.submit(_train, c, out, conf, args.overrides) for c in todo]
        for f in as_completed(futures):
            if f.exception() is not None:  # the first failure: start nothing more, report it
                for g in futures:
                    g.cancel()
                raise f.exception()


# -------------------------------------------------------------------------- analyse


def _analyse(out: Path, args: argparse.Namespace) -> str:
    import matplotlib

    matplotlib.use("Agg")
    from introspective_dqn.analysis import stats as st
    from introspective_dqn.analysis.errors import AnalysisWarning
    from introspective_dqn.analysis.report import plot_curves
    from introspective_dqn.analysis.summary import run_matrix, summarize, truncate_common
    from introspective_dqn.analysis.sweep import load_sweep

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AnalysisWarning)
        df = load_sweep(out, progress=False)
        names = {c.job: c.name for c in CONDITIONS}
        df = df[df["job"].isin(names)].copy()
        df["condition"] = df["job"].map(names)
        summary = summarize(df, baseline=BASELINE, metric="length", last=args.last,
                            block=max(args.episodes, 1), quiet=True).set_index("condition")
        trunc = truncate_common(df, quiet=True)
        finals = {c.name: st.final_performance(run_matrix(trunc, c.name, "length")[1], args.last)
                  for c in CONDITIONS}
        fig = plot_curves(df, metric="length", x="episodes", smooth=args.smooth, baseline=BASELINE,
                          title=f"CartPole, tile Q(λ), paper settings: {args.seeds} seeds per condition")
    fig.axes[0].set_ylabel(f"episode length (running mean over {args.smooth})")
    fig.savefig(out / "learning_curves.png", dpi=120)

    n_eps = int(summary["episodes"].min())
    last = min(args.last, n_eps)
    head = f"{'condition':<26} {'seeds':>5} {'final mean':>10} {'IQM':>7}  {'95 % CI':<16} {'p vs Q(λ)':>9}"
    lines = [
        f"Episode length on CartPole (max {_max_steps(out)} steps), final = each seed's mean over its "
        f"last {last} of {n_eps} episodes:",
        "",
        head,
        "-" * len(head),
    ]
    for c in CONDITIONS:
        r = summary.loc[c.name]
        ci = f"[{r.final_ci_low:.1f}, {r.final_ci_high:.1f}]"
        p = "" if c.name == BASELINE else _fmt_p(st.welch_test(finals[c.name], finals[BASELINE]).p)
        lines.append(f"{c.name:<26} {int(r.n_seeds):>5} {r.final_mean:>10.1f} {r.final_iqm:>7.1f}  {ci:<16} {p:>9}")
    lines += [
        "",
        "mean and IQM over seeds; CI: 95 % percentile bootstrap of the mean over seeds;",
        "p: Welch's t-test of the per-seed final means against Q(λ).",
    ]
    return "\n".join(ln.rstrip() for ln in lines)


def _fmt_p(p: float) -> str:
    if p != p:  # nan
        return "–"
    return f"{p:.1e}" if p < 1e-3 else f"{p:.3f}"


def _max_steps(out: Path) -> str:
    import yaml

    try:
        cfg = yaml.safe_load((out / CONDITIONS[0].job / ".hydra" / "config.yaml").read_text())
        return str(cfg["env"]["max_steps"])
    except (OSError, KeyError, TypeError, yaml.YAMLError):
        return "?"


# ------------------------------------------------------------------------------ CLI


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        out = _check(args)
        start = time.perf_counter()
        if args.force:
            for name in OUTPUTS:
                p = out / name
                if p.is_dir():
                    shutil.rmtree(p)
                elif p.exists():
                    p.unlink()
        conf = _write_config(out, args)
        print(f"showcase: {len(CONDITIONS)} conditions x {args.seeds} seeds x {args.episodes} episodes "
              f"of tile Q(λ) CartPole (paper settings), {min(args.jobs, len(CONDITIONS))} at a time, into {out}",
              flush=True)
        _train_all(out, conf, args)
        table = _analyse(out, args)
    except ShowcaseError as e:
        print(f"showcase: error: {e}", file=sys.stderr)
        return 2
    except JobFailed as e:
        print(f"showcase: error: {e}", file=sys.stderr)
        return e.code
    except KeyboardInterrupt:  # the jobs got the signal too: they checkpoint and stop
        print(f"showcase: interrupted; the jobs' checkpoints and metrics are in {out}", file=sys.stderr)
        return 130
    (out / "summary.txt").write_text(table + "\n")
    print()
    print(table)
    print()
    print(f"learning curves: {out / 'learning_curves.png'}")
    print(f"TensorBoard:     tensorboard --logdir {out}")
    print(f"more statistics: python -m introspective_dqn.analyze {out} --baseline shaping=none --metric length")
    print(f"(all in {time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
