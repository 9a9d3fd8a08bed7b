"""Several Hydra jobs trained as one population: each job's rows equal its own run's."""

import csv
from pathlib import Path

import pytest

from introspective_dqn.runners import run_training
from introspective_dqn.runners.checkpoint import load_checkpoint
from introspective_dqn.runners.harness import Job, population_config

QUIET = ["logging.progress=false", "logging.tensorboard=false"]


def rows(path):
    with open(path / "metrics.csv") as fh:
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(fh)]


@pytest.mark.parametrize("extra", [["shaping=none"], ["shaping=introspective"],
                                   ["shaping=rlfd", "demos=data/demos/cartpole_10.npz"]])
def test_each_job_of_a_population_writes_the_rows_of_its_own_run(tmp_path, cfg_factory, extra):
    specs = [("seed=0", "population=2"), ("seed=10", "population=3"), ("seed=5", "population=1")]
    jobs = [Job(cfg_factory(*s, "train.episodes=20", *extra, *QUIET), str(tmp_path / f"job{i}"))
            for i, s in enumerate(specs)]
    summaries = run_training(population_config(jobs), str(tmp_path / "group"), jobs=jobs)
    assert len(summaries) == 3 and [s["agent_steps"] % j.cfg.population for s, j in zip(summaries, jobs, strict=True)] == [0] * 3
    for i, job in enumerate(jobs):
        alone = tmp_path / f"alone{i}"
        summary = run_training(job.cfg, str(alone))
        got, want = rows(tmp_path / f"job{i}"), rows(alone)
        if "shaping=rlfd" in extra:
            # RLfD's keys are the demos, shared by all members: one [P·B, d+2] x [d+2, C] GEMM, whose
            # rows MKL rounds by M = P·B on some CPUs (AMD EPYC: M = 5-11 differ from M = 1-3 and
            # >= 12; docs/deviations.md). The episodes are the same; Φ agrees to float32 rounding.
            assert [{**r, "shaped_return": None} for r in got] == [{**r, "shaped_return": None} for r in want]
            for g, w in zip(got, want, strict=True):
                assert float(g["shaped_return"]) == pytest.approx(float(w["shaped_return"]), rel=1e-6), f"job {i}"
        else:
            assert got == want, f"job {i}"
        assert summaries[i]["mean_last100_length"] == summary["mean_last100_length"]
    ckpt = load_checkpoint(tmp_path / "group")
    assert ckpt["finished"] and [j["out_dir"] for j in ckpt["jobs"]] == [j.out_dir for j in jobs]
    assert not (tmp_path / "job0" / "checkpoint.pt").exists()  # the group's checkpoint is the group dir's


def test_an_interrupted_population_of_jobs_resumes_to_the_same_rows(tmp_path, cfg_factory):
    def jobs(root):
        return [Job(cfg_factory(f"seed={s}", "population=2", "train.episodes=25", "shaping=introspective", *QUIET),
                    str(root / f"job{s}")) for s in (0, 7)]

    ref, run = jobs(tmp_path / "ref"), jobs(tmp_path / "run")
    run_training(population_config(ref), str(tmp_path / "ref" / "group"), jobs=ref)
    out = run_training(population_config(run), str(tmp_path / "run" / "group"), jobs=run, stop_after=300)
    assert all(s["stopped_early"] for s in out)
    run_training(population_config(run), str(tmp_path / "run" / "group"), jobs=run)
    for a, b in zip(ref, run, strict=True):
        assert rows(Path(a.out_dir)) == rows(Path(b.out_dir))
