"""DQN episode statistics: the runner's per-batch sums against TorchRL's StepCounter + RewardSum.

Both cases run the real ``train_dqn`` loop (unshaped, CartPole, one member), interleaved round by
round in one process, and write the same ``metrics.csv`` rows (checked).  The "transforms" case
appends ``Compose(StepCounter(), RewardSum())`` to the env and reads each episode's length and
return from their keys, as a TorchRL pipeline would; the default reads them from per-batch sums
(:class:`introspective_dqn.runners.episodes.EpisodeTally`).  Prints frames/s of each and the time ratio.

    python benchmarks/bench_dqn_episode_stats.py [--frames 6000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from conftest import make_cfg  # noqa: E402

from introspective_dqn.runners import dqn as dqn_runner  # noqa: E402


@contextmanager
def with_transforms():
    from torchrl.envs import Compose, RewardSum, StepCounter, TransformedEnv

    orig_env, orig_record = dqn_runner.TransformedEnv, dqn_runner.record_episodes

    def record(tally, batch, env_reward, shaped, step0, on_end):
        n = batch.numel()
        done = batch.get(("next", "done")).reshape(n).numpy()
        lengths = batch.get(("next", "step_count")).reshape(n).numpy()
        returns = batch.get(("next", "episode_reward")).reshape(n).numpy().astype(np.float64)
        for e in np.flatnonzero(done).tolist():
            on_end(np.zeros(1, dtype=np.int64), lengths[e:e + 1], returns[e:e + 1], returns[e:e + 1], step0 + e + 1)
        for key in ("step_count", "episode_reward"):
            batch.exclude(key, ("next", key), inplace=True)
        return n

    dqn_runner.TransformedEnv = lambda env: TransformedEnv(env, Compose(StepCounter(), RewardSum()))
    dqn_runner.record_episodes = record
    try:
        yield
    finally:
        dqn_runner.TransformedEnv, dqn_runner.record_episodes = orig_env, orig_record


def run(frames: int) -> tuple[float, list]:
    cfg = make_cfg("agent=dqn", "qfunction=mlp", "shaping=none", f"train.frames={frames}",
                   "agent.learning_starts=1000", "logging.progress=false", "logging.tensorboard=false", "seed=1")
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        dqn_runner.train_dqn(cfg, d)
        dt = time.perf_counter() - t0
        with open(Path(d) / "metrics.csv") as fh:
            rows = [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(fh)]
    return frames / dt, rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=6000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    best = {"sums": 0.0, "transforms": 0.0}
    for r in range(args.repeats):
        fps_sums, rows_sums = run(args.frames)
        with with_transforms():
            fps_tr, rows_tr = run(args.frames)
        assert rows_sums == rows_tr, "the two cases must write the same rows"
        best["sums"], best["transforms"] = max(best["sums"], fps_sums), max(best["transforms"], fps_tr)
        print(f"round {r}: per-batch sums {fps_sums:,.0f} frames/s, StepCounter+RewardSum {fps_tr:,.0f} frames/s, "
              f"time ratio transforms/sums {fps_sums / fps_tr:.2f}x")
    print(f"best of {args.repeats}: sums {best['sums']:,.0f}, transforms {best['transforms']:,.0f} frames/s; "
          f"time ratio transforms/sums {best['sums'] / best['transforms']:.2f}x")


if __name__ == "__main__":
    main()
