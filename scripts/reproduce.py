"""Reproduce the paper's figures: run each preset's sweep, analyse it, write docs/figures/.

    python scripts/reproduce.py                       # CartPole Figs. 1-3 at paper scale + reduced Mario
    python scripts/reproduce.py --only paper_cartpole_fig1
    python scripts/reproduce.py --only paper_cartpole_fig1 --override train.episodes=20 --override population=4

For each preset it runs ``python -m introspective_dqn.train -m +experiment=NAME`` (the preset's
own launcher: hydra-joblib-launcher with 2 workers) into ``--runs/NAME``, then
``python -m introspective_dqn.analyze`` with the preset's baseline into ``--out/NAME``
(summary.csv, summary.md, learning curves in PNG and PDF), and prints the wall time of each
step. Nothing here re-implements a runner: the sweeps are Hydra's, the statistics the
analysis module's. A failing step stops the script with its exit status.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: preset -> (baseline label for analyze, extra analyze arguments)
PRESETS: dict[str, tuple[str, list[str]]] = {
    "paper_cartpole_fig1": ("shaping=none", ["--metric", "length"]),
    "paper_cartpole_fig2": ("shaping=none,agent.lam=0.25", ["--metric", "length"]),
    "paper_cartpole_fig3": ("experiment/condition=plain", ["--metric", "length"]),
    "paper_mario_fig5_local": ("experiment/condition=plain", ["--metric", "return"]),
    "paper_mario_fig6_local": ("experiment/condition=plain", ["--metric", "return"]),
}


def run(cmd: list[str]) -> float:
    print("$", " ".join(cmd), flush=True)
    t0 = time.perf_counter()
    res = subprocess.run(cmd, cwd=ROOT)
    if res.returncode != 0:
        print(f"reproduce: step failed with exit status {res.returncode}: {' '.join(cmd)}", file=sys.stderr)
        sys.exit(res.returncode)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", action="append", choices=sorted(PRESETS), help="run only these presets")
    ap.add_argument("--override", action="append", default=[], help="extra Hydra override for every job")
    ap.add_argument("--runs", default=str(ROOT / "runs" / "reproduce"), help="where the sweeps go")
    ap.add_argument("--out", default=str(ROOT / "docs" / "figures"), help="where figures and summaries go")
    args = ap.parse_args(argv)
    names = args.only or list(PRESETS)
    timings: list[tuple[str, float, float]] = []
    for name in names:
        baseline, extra = PRESETS[name]
        sweep = Path(args.runs) / name
        if sweep.exists():
            shutil.rmtree(sweep)
        t_train = run([sys.executable, "-m", "introspective_dqn.train", "-m", f"+experiment={name}",
                       f"hydra.sweep.dir={sweep}", *args.override])
        t_an = run([sys.executable, "-m", "introspective_dqn.analyze", str(sweep), "--baseline", baseline,
                    "--ignore", "experiment", "--ignore", "demos", "--ignore", "train.*", "--out", str(Path(args.out) / name),
                    "--no-progress", "--figure", name, *extra])
        timings.append((name, t_train, t_an))
    print("\nwall time per preset (train sweep, analysis):")
    for name, t_train, t_an in timings:
        print(f"  {name:<26} {t_train / 60:8.1f} min  {t_an:6.1f} s")
    print(f"  {'total':<26} {sum(t for _, t, _ in timings) / 60:8.1f} min")


if __name__ == "__main__":
    main()
