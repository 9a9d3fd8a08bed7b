"""Tests of introspective_dqn.analyze on synthetic sweep folders with known effects."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from introspective_dqn import analyze

try:  # tests/ is on sys.path under pytest's default (prepend) import mode
    from _synthetic import make_sweep, write_job
except ImportError:  # pragma: no cover - tests/ imported as a package
    from tests._synthetic import make_sweep, write_job

BASE, BIG, NULL = "shaping=none", "shaping=introspective", "shaping=rlfd"


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    """3 conditions x 2 jobs x population 4 = 8 seeds each; introspective is +50, rlfd +0."""
    root = tmp_path_factory.mktemp("sweeps") / "multirun"
    return make_sweep(root, {BASE: 0.0, BIG: 50.0, NULL: 0.0}, rng_seed=0)


@pytest.fixture(scope="module")
def tidy(sweep) -> pd.DataFrame:
    return analyze.load_sweep(sweep, progress=False)


@pytest.fixture(scope="module")
def summary(tidy) -> pd.DataFrame:
    return analyze.summarize(tidy, n_resamples=500, threshold=150.0)


def _row(summary, label):
    return summary.set_index("condition").loc[label]


def _files(root: Path) -> dict[str, int]:
    return {p.relative_to(root).as_posix(): p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}


# ---------------------------------------------------------------------------- loading


def test_labels_seeds_and_population(tidy):
    assert set(tidy["condition"]) == {BASE, BIG, NULL}
    runs = tidy.groupby("condition")["seed"].nunique()
    assert (runs == 8).all()  # 2 jobs x population 4
    # several members in one metrics.csv; seed = job seed + member
    job0 = tidy[tidy["job"] == "0"]
    assert sorted(job0["member"].unique()) == [0, 1, 2, 3]
    assert sorted(job0["seed"].unique()) == [0, 1, 2, 3]
    assert sorted(tidy[tidy["job"] == "1"]["seed"].unique()) == [4, 5, 6, 7]
    assert len(tidy) == 3 * 8 * 300
    for col in ("condition", "job", "member", "seed", "episode", "env_steps", "return", "length", "shaped_return"):
        assert col in tidy.columns


def test_condition_label_rules():
    over = ["shaping=introspective", "seed=3", "population=4", "agent.lam=0.4",
            "+experiment=paper_cartpole_fig1", "hydra.verbose=true", "train.episodes=10"]
    label, key = analyze.condition_label(over)
    assert label == "shaping=introspective,agent.lam=0.4,experiment=paper_cartpole_fig1,train.episodes=10"
    label2, key2 = analyze.condition_label(list(reversed(over)), [*analyze.DEFAULT_IGNORE, "train.*"])
    assert "train" not in label2 and set(key2) == set(key) - {"train.episodes=10"}
    assert analyze.condition_label(["seed=1", "population=2"]) == ("default", ())


def test_ignore_option_and_nested_folders(tmp_path):
    make_sweep(tmp_path / "a" / "multirun", {BASE: 0.0}, extra_overrides=["train.device=cpu"], n_episodes=50)
    make_sweep(tmp_path / "b" / "deeper" / "x", {BIG: 5.0}, extra_overrides=["train.device=cuda"], n_episodes=50)
    df = analyze.load_sweep(tmp_path, progress=False)
    assert set(df["condition"]) == {f"{BASE},train.device=cpu", f"{BIG},train.device=cuda"}
    df = analyze.load_sweep(tmp_path, ignore=["train.*"], progress=False)
    assert set(df["condition"]) == {BASE, BIG}
    # a single run folder is accepted as well
    one = analyze.load_sweep(tmp_path / "a" / "multirun" / "0", progress=False)
    assert one["seed"].nunique() == 4 and set(one["job"]) == {"."}


def test_same_condition_pooled_across_jobs_and_duplicates_dropped(tmp_path):
    rng = np.random.default_rng(0)
    write_job(tmp_path / "0", [BASE, "seed=0", "population=2"], 0, 2, 30, 0.0, rng)
    write_job(tmp_path / "1", ["seed=2", BASE, "population=2"], 2, 2, 30, 0.0, rng)
    write_job(tmp_path / "2", [BASE, "seed=3", "population=2"], 3, 2, 30, 0.0, rng)  # seed 3 again
    with pytest.warns(analyze.AnalysisWarning, match="seed 3 appears in more than one job"):
        df = analyze.load_sweep(tmp_path, progress=False)
    assert sorted(df["seed"].unique()) == [0, 1, 2, 3, 4]
    assert len(df) == 5 * 30
    assert set(df.loc[df["seed"] == 3, "job"]) == {"1"}


def test_optional_shaped_return_may_be_absent(tmp_path):
    write_job(tmp_path / "0", [BASE, "seed=0"], 0, 2, 20, 0.0, np.random.default_rng(0),
              drop_columns=["shaped_return", "wall_time"])
    df = analyze.load_sweep(tmp_path, progress=False)
    assert df["shaped_return"].isna().all()
    with pytest.raises(analyze.AnalysisError, match="metrics.csv: missing column 'shaped_return'"):
        analyze.load_sweep(tmp_path, metric="shaped_return", progress=False)


def test_appended_rerun_keeps_last_run(tmp_path):
    rng = np.random.default_rng(0)
    first = write_job(tmp_path / "0", [BASE, "seed=0"], 0, 1, 20, 0.0, rng)
    second = write_job(tmp_path / "tmp", [BASE, "seed=0"], 0, 1, 12, 0.0, rng)
    pd.concat([first, second]).to_csv(tmp_path / "0" / "metrics.csv", index=False)
    (tmp_path / "tmp" / "metrics.csv").unlink()
    with pytest.warns(analyze.AnalysisWarning, match="restart"):
        df = analyze.load_sweep(tmp_path, progress=False)
    assert len(df) == 12
    np.testing.assert_allclose(df["return"], second["return"])


# ------------------------------------------------------------------------- statistics


def test_finds_the_big_effect(summary):
    r = _row(summary, BIG)
    assert r.p_welch_run < 0.01
    assert r.p_welch_last_block < 0.01
    assert r.final_diff_ci_low > 0 and r.auc_diff_ci_low > 0
    assert 30 < r.auc_diff < 70  # true effect +50
    assert r.frac_blocks_significant == 1.0 and r.n_blocks == 3
    assert r.poi_final > 0.9 and r.final_cohens_d > 2


def test_does_not_find_the_null_effect(summary):
    r = _row(summary, NULL)
    assert r.final_diff_ci_low < 0 < r.final_diff_ci_high
    assert r.auc_diff_ci_low < 0 < r.auc_diff_ci_high
    assert r.p_welch_run > 0.05
    assert 0.2 < r.poi_auc < 0.8


def test_summary_layout(summary):
    assert list(summary["condition"]) == [BASE, BIG, NULL]  # baseline first
    assert summary.attrs["baseline"] == BASE
    base = _row(summary, BASE)
    assert bool(base.is_baseline) and math.isnan(base.p_welch_run)
    assert (summary["n_seeds"] == 8).all() and (summary["episodes"] == 300).all()
    assert base.final_ci_low < base.final_mean < base.final_ci_high
    # the faster learner reaches the threshold sooner
    assert _row(summary, BIG).ett_median < base.ett_median
    md = analyze.summary_markdown(summary)
    assert f"`{BIG}`" in md and "(baseline)" in md


def test_summary_matches_direct_computation(tidy, summary):
    def runs(label):
        sub = tidy[tidy["condition"] == label].sort_values(["seed", "episode"])
        return np.stack([g["return"].to_numpy() for _, g in sub.groupby("seed")])

    big, base = runs(BIG), runs(BASE)
    r = _row(summary, BIG)
    assert r.final_diff == pytest.approx(big[:, -100:].mean() - base[:, -100:].mean())
    assert r.auc_diff == pytest.approx(big.mean() - base.mean())
    import scipy.stats

    assert r.p_welch_run == pytest.approx(
        scipy.stats.ttest_ind(big.mean(1), base.mean(1), equal_var=False).pvalue
    )


def test_baseline_choice():
    assert analyze.choose_baseline([BIG, BASE, NULL]) == BASE
    assert analyze.choose_baseline(["b=1", "a=1"]) == "a=1"  # no shaping=none: alphabetical
    assert analyze.choose_baseline(["shaping=none,x=1", "shaping=none,x=2"]) == "shaping=none,x=1"
    assert analyze.choose_baseline(["agent.lam=0.4,shaping=rlfd", "x=1"], "shaping=rlfd,agent.lam=0.4") == (
        "agent.lam=0.4,shaping=rlfd"
    )
    with pytest.raises(analyze.AnalysisError, match="not found"):
        analyze.choose_baseline([BASE], "shaping=nope")


def test_truncation_to_common_length(tmp_path):
    rng = np.random.default_rng(0)
    write_job(tmp_path / "0", [BASE, "seed=0", "population=3"], 0, 3, [120, 150, 130], 0.0, rng)
    write_job(tmp_path / "1", [BIG, "seed=0", "population=3"], 0, 3, 140, 20.0, rng)
    df = analyze.load_sweep(tmp_path, progress=False)
    with pytest.warns(analyze.AnalysisWarning, match="truncating all 3 seeds to 120"):
        s = analyze.summarize(df, n_resamples=200)
    base, big = _row(s, BASE), _row(s, BIG)
    assert (base.episodes, base.episodes_min, base.episodes_max) == (120, 120, 150)
    assert big.episodes == 140 and big.episodes_compared == 120 and big.n_blocks == 1


# ---------------------------------------------------------------------------- plotting


def test_plot_curves_returns_figure(tidy):
    fig = analyze.plot_curves(tidy, x="episodes", n_resamples=100)
    ax = fig.axes[0]
    assert len(ax.lines) == 3 and len(ax.collections) == 3
    assert ax.lines[0].get_label().startswith(BASE)
    assert len(ax.lines[0].get_xdata()) == 300
    fig = analyze.plot_curves(tidy, x="env_steps", n_resamples=100, n_points=50)
    assert len(fig.axes[0].lines[0].get_xdata()) == 50


# ---------------------------------------------------------------------------------- CLI


def test_cli_writes_outputs(sweep, tmp_path, capsys):
    out = tmp_path / "out"
    before = _files(sweep)
    rc = analyze.main([str(sweep), "--out", str(out), "--n-boot", "200", "--threshold", "150", "--no-progress"])
    assert rc == 0
    for name in ("tidy.csv", "summary.csv", "summary.md", "curves_multirun_episodes.png",
                 "curves_multirun_episodes.pdf", "curves_multirun_env_steps.png", "curves_multirun_env_steps.pdf"):
        assert (out / name).stat().st_size > 0, name
    assert _files(sweep) == before  # nothing written outside --out
    s = pd.read_csv(out / "summary.csv")
    assert list(s["condition"]) == [BASE, BIG, NULL]
    assert s.loc[1, "p_welch_run"] < 0.01
    assert "shaping=introspective" in capsys.readouterr().out


def test_cli_default_out_baseline_and_figure(tmp_path):
    sw = make_sweep(tmp_path / "sw", {BASE: 0.0, BIG: 30.0}, job_seeds=(0,), population=3, n_episodes=60)
    rc = analyze.main([str(sw), "--baseline", BIG, "--x", "episodes", "--figure", "fig 1",
                       "--n-boot", "100", "--block", "20", "--no-progress"])
    assert rc == 0
    out = sw / "analysis"
    assert (out / "curves_fig_1_episodes.png").exists()
    assert not (out / "curves_fig_1_env_steps.png").exists()
    s = pd.read_csv(out / "summary.csv")
    assert s.loc[0, "condition"] == BIG and s.loc[1, "n_blocks"] == 3
    # re-running does not pick up its own output folder
    assert analyze.main([str(sw), "--x", "episodes", "--n-boot", "100", "--no-progress"]) == 0


def _cli_error(argv, capsys) -> str:
    with pytest.raises(SystemExit) as e:
        analyze.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("analyze: error: ") and "\n" not in err
    return err


def test_error_empty_folder(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert "no metrics.csv found" in _cli_error([str(tmp_path / "empty")], capsys)
    assert "not a directory" in _cli_error([str(tmp_path / "missing")], capsys)


def test_error_missing_column(tmp_path, capsys):
    write_job(tmp_path / "0", [BASE, "seed=0"], 0, 1, 10, 0.0, np.random.default_rng(0), drop_columns=["env_steps"])
    err = _cli_error([str(tmp_path), "--no-progress"], capsys)
    assert str(tmp_path / "0" / "metrics.csv") in err and "'env_steps'" in err
    assert not (tmp_path / "analysis").exists()


def test_error_unknown_baseline(sweep, tmp_path, capsys):
    err = _cli_error([str(sweep), "--baseline", "shaping=bogus", "--out", str(tmp_path / "o"), "--no-progress"], capsys)
    assert "shaping=bogus" in err and BASE in err
    assert not (tmp_path / "o").exists()


def test_error_via_subprocess(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "introspective_dqn.analyze", str(tmp_path)],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "no metrics.csv found" in proc.stderr
