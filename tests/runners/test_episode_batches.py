"""``EpisodeLog.end_steps`` (the compiled loop's many-steps-at-once row writer) gives the rows,
counts, summaries and TensorBoard scalars of one ``EpisodeLog.end`` call per step."""

import csv

import numpy as np
import pytest

from introspective_dqn.runners.episodes import EpisodeLog
from introspective_dqn.runners.monitor import RunMonitor


def events(seed: int, P: int, steps: int):
    """Random episode ends: a step's members ascending, a member ending several episodes."""
    rs = np.random.default_rng(seed)
    out = []
    for t in range(1, steps + 1):
        members = np.flatnonzero(rs.random(P) < 0.4)
        if members.size:
            out.append((t, members, rs.integers(1, 50, members.size), rs.normal(size=members.size) * 10,
                        rs.normal(size=members.size) * 10))
    return out


def logs(tmp_path, name, P, n_episodes, sizes):
    log = EpisodeLog(P, list(range(10, 10 + P)), n_episodes, sizes)
    log.monitors = [RunMonitor(str(tmp_path / name / f"job{j}"), tensorboard=True) for j in range(len(sizes))]
    return log


def rows(path):
    with open(path / "metrics.csv") as fh:
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(fh)]


def scalars(path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(path / "tb"))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


@pytest.mark.parametrize("n_episodes,sizes", [(None, [5]), (3, [5]), (4, [2, 3])])
def test_many_steps_at_once_write_what_one_call_per_step_writes(tmp_path, n_episodes, sizes):
    P = sum(sizes)
    ev = events(0, P, 40)
    one, many = logs(tmp_path, "one", P, n_episodes, sizes), logs(tmp_path, "many", P, n_episodes, sizes)
    for t, m, ln, rt, sh in ev:
        rec = one.end(m, ln, rt, sh, t, step=t)
        f = (sh - rt)[np.isin(m, rec)]  # an extra per-row value: logged as LogCadence.scalar_mean does
        for j, mon in enumerate(one.monitors):
            sel = one.job_of[rec] == j
            if sel.any():
                mon.scalar("shaping/mean_abs_F", float(f[sel].mean()), t)
    cat = [np.concatenate(x) for x in zip(*[(np.full(m.size, t), m, ln, rt, sh) for t, m, ln, rt, sh in ev],
                                          strict=True)]
    half = np.searchsorted(cat[0], 21)  # two calls, as two kernel calls would make them
    for sl in (slice(0, half), slice(half, None)):
        many.end_steps(*(c[sl] for c in cat), extra={"shaping/mean_abs_F": (cat[4] - cat[3])[sl]})
    for log in (one, many):
        for mon in log.monitors:
            mon.close()
    np.testing.assert_array_equal(one.count, many.count)
    assert one.lengths == many.lengths and one.returns == many.returns
    assert one.complete() == many.complete()
    for j in range(len(sizes)):
        a, b = tmp_path / "one" / f"job{j}", tmp_path / "many" / f"job{j}"
        assert rows(a) == rows(b) and len(rows(a)) > 0
        got, want = scalars(b), scalars(a)
        assert got == want and "shaping/mean_abs_F" in got


def test_a_non_finite_shaped_return_runs_the_guard_before_any_row(tmp_path):
    log = logs(tmp_path, "g", 2, None, [2])

    def guard():
        raise RuntimeError("guard")

    with pytest.raises(RuntimeError, match="guard"):
        log.end_steps(np.array([3, 4]), np.array([0, 1]), np.array([3, 4]), np.array([3.0, 4.0]),
                      np.array([3.0, np.nan]), before_write=guard)
    log.monitors[0].close()
    assert rows(tmp_path / "g" / "job0") == []
