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
    assert ax.lines[0].get_label() == "Q(λ) (n=8)"  # display name, baseline first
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


def _figure_titles(monkeypatch, argv) -> list[str]:
    """The titles the CLI gives its figures (one per figure, episodes axis only)."""
    from introspective_dqn.analysis import report

    titles, plot = [], report.plot_curves

    def spy(*a, **kw):
        titles.append(kw.get("title"))
        return plot(*a, **kw)

    monkeypatch.setattr(report, "plot_curves", spy)
    assert analyze.main([*argv, "--x", "episodes", "--n-boot", "50", "--block", "10", "--last", "10",
                         "--no-progress"]) == 0
    return titles


def test_cli_figure_title_names_the_study_not_the_folder(tmp_path, monkeypatch):
    """The title is the --figure name, else the preset every job of the figure ran with (even when
    --ignore experiment keeps it out of the labels), else the conditions' names; never the path."""
    preset = make_sweep(tmp_path / "fig1", {BASE: 0.0, BIG: 5.0}, job_seeds=(0,), population=2, n_episodes=20,
                        extra_overrides=["+experiment=paper_cartpole_fig1"])
    plain = make_sweep(tmp_path / "plain", {BASE: 0.0, BIG: 5.0}, job_seeds=(0,), population=2, n_episodes=20)
    assert _figure_titles(monkeypatch, [str(preset)]) == ["paper_cartpole_fig1"]
    assert _figure_titles(monkeypatch, [str(preset), "--ignore", "experiment"]) == ["paper_cartpole_fig1"]
    assert _figure_titles(monkeypatch, [str(plain)]) == ["Q(λ) vs introspective"]
    # two sweeps, one figure each: each is titled by its own jobs (the baseline is in the first)
    assert _figure_titles(monkeypatch, [str(preset), str(plain), "--out", str(tmp_path / "both"),
                                        "--baseline", "shaping=none,experiment=paper_cartpole_fig1"]) == [
        "paper_cartpole_fig1", "Q(λ) vs introspective"]
    assert _figure_titles(monkeypatch, [str(preset), str(plain), "--figure", "Fig. 1",
                                        "--out", str(tmp_path / "one")]) == ["Fig. 1"]
    # jobs run with different presets: the conditions name the figure
    mixed = tmp_path / "mixed"
    make_sweep(mixed / "a", {BASE: 0.0}, job_seeds=(0,), population=2, n_episodes=20,
               extra_overrides=["+experiment=paper_cartpole_fig1"])
    make_sweep(mixed / "b", {BIG: 5.0}, job_seeds=(0,), population=2, n_episodes=20,
               extra_overrides=["+experiment=paper_cartpole_fig3"])
    assert _figure_titles(monkeypatch, [str(mixed), "--ignore", "experiment"]) == ["Q(λ) vs introspective"]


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


# ------------------------------------------------------- constant overrides, --baseline, names

REPO_CONF = Path(__file__).resolve().parents[2] / "conf"


def _job(path: Path, overrides, effect=0.0, seed=0, config: str | None = None, hydra: str | None = None,
         n_episodes=30, population=2):
    write_job(path, [*overrides, f"seed={seed}", f"population={population}"], seed, population, n_episodes,
              effect, np.random.default_rng(seed))
    if config is not None:
        (path / ".hydra" / "config.yaml").write_text(config)
    if hydra is not None:
        (path / ".hydra" / "hydra.yaml").write_text(hydra)


def test_constant_overrides_left_out_of_labels(tmp_path):
    # a sweep such as -m env=cartpole shaping=none,introspective (+ a constant train.episodes)
    make_sweep(tmp_path, {BASE: 0.0, BIG: 20.0}, job_seeds=(0,), population=2, n_episodes=30,
               extra_overrides=["env=cartpole", "+experiment=paper_cartpole_fig1", "train.episodes=30"])
    df = analyze.load_sweep(tmp_path, progress=False)
    assert set(df["condition"]) == {BASE, BIG}
    assert df.attrs["constant_overrides"] == ["env=cartpole", "experiment=paper_cartpole_fig1", "train.episodes=30"]
    s = analyze.summarize(df, n_resamples=50, block=10, last=10)
    assert s.attrs["constant_overrides"] == df.attrs["constant_overrides"]
    assert "Common to every job (left out of the labels): `env=cartpole`" in analyze.summary_markdown(s)
    kept = analyze.load_sweep(tmp_path, progress=False, drop_constant=False)
    assert set(kept["condition"]) == {f"{c},env=cartpole,experiment=paper_cartpole_fig1,train.episodes=30"
                                      for c in (BASE, BIG)}
    assert kept.attrs["constant_overrides"] == []


def test_constant_overrides_rules():
    jobs = [["env=cartpole", "shaping=none"], ["shaping=introspective", "env=cartpole"], ["env=cartpole"]]
    assert analyze.constant_overrides(jobs) == ["env=cartpole"]
    # a single condition overall keeps its label (nothing is "constant" between conditions)
    assert analyze.constant_overrides([["env=cartpole", "shaping=none"], ["shaping=none", "env=cartpole"]]) == []
    assert analyze.constant_overrides([]) == []


def test_constant_nothing_left_gives_default_and_single_condition_keeps_label(tmp_path):
    _job(tmp_path / "a" / "0", ["env=cartpole"])
    _job(tmp_path / "a" / "1", ["env=cartpole", BIG], 10.0)
    df = analyze.load_sweep(tmp_path / "a", progress=False)
    assert set(df["condition"]) == {"default", BIG}
    assert set(df["name"]) == {"default", "introspective"}
    _job(tmp_path / "b" / "0", ["env=cartpole", BIG], seed=0)
    _job(tmp_path / "b" / "1", ["env=cartpole", BIG], seed=2)
    one = analyze.load_sweep(tmp_path / "b", progress=False)
    assert set(one["condition"]) == {f"env=cartpole,{BIG}"} and one["seed"].nunique() == 4
    assert set(one["name"]) == {"introspective, CartPole"}
    assert analyze.summarize(one, n_resamples=50, block=10, last=10, quiet=True).attrs["baseline"] == f"env=cartpole,{BIG}"


def test_constant_is_computed_over_all_sweep_dirs_together(tmp_path):
    # x=1 is constant within a/, x=2 within b/: together they vary, so both stay
    make_sweep(tmp_path / "a", {BASE: 0.0, BIG: 5.0}, job_seeds=(0,), population=2, n_episodes=20,
               extra_overrides=["x=1", "env=cartpole"])
    make_sweep(tmp_path / "b", {BASE: 0.0}, job_seeds=(0,), population=2, n_episodes=20,
               extra_overrides=["x=2", "env=cartpole"])
    df = analyze.load_sweep([tmp_path / "a", tmp_path / "b"], progress=False)
    assert set(df["condition"]) == {f"{BASE},x=1", f"{BIG},x=1", f"{BASE},x=2"}
    assert df.attrs["constant_overrides"] == ["env=cartpole"]


def test_cli_sweep_with_constant_override(tmp_path, capsys):
    sw = make_sweep(tmp_path / "sw", {BIG: 30.0, BASE: 0.0}, job_seeds=(0,), population=3, n_episodes=40,
                    extra_overrides=["env=cartpole"])
    assert analyze.main([str(sw), "--baseline", "shaping=none", "--x", "episodes", "--n-boot", "50",
                         "--block", "20", "--last", "20", "--no-progress"]) == 0
    s = pd.read_csv(sw / "analysis" / "summary.csv")
    assert list(s["condition"]) == [BASE, BIG] and list(s["name"]) == ["Q(λ)", "introspective"]
    capsys.readouterr()
    # --keep-constant: the labels keep env=cartpole and --baseline still matches by subset
    out = tmp_path / "keep"
    assert analyze.main([str(sw), "--keep-constant", "--baseline", "shaping=none", "--out", str(out),
                         "--x", "episodes", "--n-boot", "50", "--block", "20", "--last", "20",
                         "--no-progress"]) == 0
    s = pd.read_csv(out / "summary.csv")
    assert list(s["condition"]) == ["shaping=none,env=cartpole", "shaping=introspective,env=cartpole"]


def test_baseline_matches_a_subset_of_pairs():
    conds = ["env=cartpole,shaping=none", "env=cartpole,shaping=introspective", "env=mario,shaping=introspective"]
    assert analyze.choose_baseline(conds, "shaping=none") == "env=cartpole,shaping=none"
    assert analyze.choose_baseline(conds, "shaping=introspective,env=mario") == "env=mario,shaping=introspective"
    assert analyze.choose_baseline(conds, "+shaping=none") == "env=cartpole,shaping=none"  # + is dropped
    # pairs that every job shares (left out of the labels) need not be in the label
    assert analyze.choose_baseline([BASE, BIG], "env=cartpole,shaping=none", constant=["env=cartpole"]) == BASE
    with pytest.raises(analyze.AnalysisError, match="not found"):
        analyze.choose_baseline([BASE, BIG], "env=cartpole,shaping=none")
    # a comma inside brackets is part of a value
    assert analyze.choose_baseline(["x=[1,2],shaping=none", "x=[3],shaping=none"], "x=[1,2]") == "x=[1,2],shaping=none"


def test_baseline_subset_through_load_sweep_when_env_varies(tmp_path):
    make_sweep(tmp_path, {"env=cartpole,shaping=none": 0.0, "env=cartpole,shaping=introspective": 5.0,
                          "env=mario,shaping=introspective": 5.0}, job_seeds=(0,), population=2, n_episodes=20)
    df = analyze.load_sweep(tmp_path, progress=False)
    assert "env=cartpole,shaping=none" in set(df["condition"])  # env varies: not dropped
    s = analyze.summarize(df, baseline="shaping=none", n_resamples=50, block=10, last=10)
    assert s.attrs["baseline"] == "env=cartpole,shaping=none"


def test_error_ambiguous_baseline(tmp_path, capsys):
    make_sweep(tmp_path, {"shaping=none,agent.lam=0.25": 0.0, "shaping=none,agent.lam=0.4": 0.0,
                          "shaping=introspective,agent.lam=0.25": 5.0}, job_seeds=(0,), population=2, n_episodes=20)
    err = _cli_error([str(tmp_path), "--baseline", "shaping=none", "--no-progress"], capsys)
    assert "'shaping=none' matches 2 conditions: shaping=none,agent.lam=0.25 | shaping=none,agent.lam=0.4" in err
    assert "shaping=introspective" not in err  # only the matches are listed
    assert not (tmp_path / "analysis").exists()
    err = _cli_error([str(tmp_path), "--baseline", "shaping=rlfd", "--no-progress"], capsys)
    assert "not found; conditions are: shaping=introspective,agent.lam=0.25 | " in err
    # adding a pair picks one
    assert analyze.main([str(tmp_path), "--baseline", "agent.lam=0.4,shaping=none", "--x", "episodes",
                         "--n-boot", "50", "--block", "10", "--last", "10", "--no-progress"]) == 0


def _write_demos(path: Path, episodes: int) -> Path:
    lengths = np.arange(3, 3 + episodes)
    n = int(lengths.sum())
    np.savez(path, obs=np.zeros((n, 4), np.float32), action=np.zeros(n, np.int64),
             episode=np.repeat(np.arange(episodes), lengths), env_id=np.array("CartPole-v1"),
             n_actions=np.array(2))
    return path


def test_display_name_rules(tmp_path):
    name = analyze.display_name
    assert name("shaping=none") == "Q(λ)"
    assert name("shaping=introspective") == "introspective"
    assert name("shaping=rlfd") == "RLfD"
    assert name("agent.lam=0.4,shaping=introspective") == "introspective, λ = 0.4"  # the method first
    assert name("shaping=none,agent.lam=0.25") == "Q(λ), λ = 0.25"
    assert name("similarity=embedding,shaping.rho=0.5") == "embedding similarity, ρ = 0.5"
    assert name("shaping=none", config={"agent": {"name": "dqn"}}) == "DQN"
    assert name("shaping=introspective,agent=dqn") == "introspective, DQN"
    assert name("shaping.capacity=100") == "queue capacity = 100"
    assert name("shaping.mode=nearest") == "nearest-entry Φ"
    assert name("foo.bar=3,shaping=none") == "Q(λ), foo.bar=3"  # unknown keys stay key=value
    assert name("agent.lam=0.4,foo=[1,2]") == "λ = 0.4, foo=[1,2]"  # a list value keeps its comma
    assert name("default") == "default"
    demos = _write_demos(tmp_path / "my_demos.npz", 3)
    assert name(f"shaping=rlfd,demos={demos}") == "RLfD + 3 demos"
    # demos from the composed config when the label does not name them
    assert name("shaping=introspective", config={"demos": str(demos)}) == "introspective + 3 demos"
    assert name("shaping=none", config={"demos": None}) == "Q(λ)"
    # unreadable demo file: its stem
    assert name("shaping=introspective,demos=/nowhere/cartpole_7.npz") == "introspective + demos cartpole_7"
    assert name(f"demos={demos}") == "3 demos"
    assert name("demos=null,shaping.rho=1") == "no demos, ρ = 1"


def test_display_name_of_condition_configs(tmp_path):
    name = analyze.display_name
    # read from conf/experiment/condition/*.yaml and conf/experiment/path/*.yaml
    assert name("experiment/condition=plain", conf_dirs=[REPO_CONF]) == "Q(λ)"
    assert name("experiment/condition=rlfd", conf_dirs=[REPO_CONF]) == "RLfD"
    assert name("experiment/condition=introspective_rho1.0", conf_dirs=[REPO_CONF]) == "introspective, ρ = 1.0"
    assert name("experiment/path=dqn_embedding", conf_dirs=[REPO_CONF]) == "DQN, MLP, embedding similarity"
    assert name("experiment/path=q_lambda_tile", conf_dirs=[REPO_CONF]) == "Q(λ), tile coding, tile similarity"
    # a condition file of one's own, and an explicit override beats what the file sets
    cond = tmp_path / "conf" / "experiment" / "condition"
    cond.mkdir(parents=True)
    (cond / "mine.yaml").write_text("defaults:\n  - override /shaping: introspective\nshaping:\n  rho: 0.7\n")
    assert name("experiment/condition=mine", conf_dirs=[tmp_path / "conf"]) == "introspective, ρ = 0.7"
    assert name("experiment/condition=mine,shaping.rho=0.1", conf_dirs=[tmp_path / "conf"]) == (
        "introspective, ρ = 0.1"
    )
    # no file: the known condition names
    nowhere = [tmp_path / "none"]
    assert name("experiment/condition=plain", conf_dirs=nowhere) == "Q(λ)"
    assert name("experiment/condition=introspective_rho0.2", conf_dirs=nowhere) == "introspective, ρ = 0.2"
    assert name("experiment/condition=other", conf_dirs=nowhere) == "experiment/condition=other"


FIG3_HYDRA = """hydra:
  runtime:
    cwd: {cwd}
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: {conf}
      schema: file
      provider: main
"""


def test_fig3_names_in_tidy_summary_markdown_and_legend(tmp_path, capsys):
    """The paper's Fig. 3 preset as train writes it: experiment/condition=..., demos set by the
    preset through a ${hydra:...} interpolation in .hydra/config.yaml."""
    sw = tmp_path / "fig3"
    hydra = FIG3_HYDRA.format(cwd=tmp_path, conf=REPO_CONF)
    demos = "demos: ${hydra:runtime.config_sources.1.path}/../data/demos/cartpole_10.npz\n"
    for i, (cond, effect, shaping) in enumerate([("plain", 0.0, "none"), ("rlfd", 10.0, "rlfd"),
                                                 ("introspective", 30.0, "introspective")]):
        cfg = f"agent:\n  name: q_lambda\nshaping:\n  name: {shaping}\n" + (
            "demos: null\n" if cond == "plain" else demos)
        _job(sw / str(i), [f"experiment/condition={cond}", "+experiment=paper_cartpole_fig3"], effect,
             config=cfg, hydra=hydra, n_episodes=40, population=3)
    assert analyze.main([str(sw), "--baseline", "experiment/condition=plain", "--x", "episodes",
                         "--n-boot", "50", "--block", "20", "--last", "20", "--no-progress"]) == 0
    out = sw / "analysis"
    s = pd.read_csv(out / "summary.csv")
    assert list(s["condition"]) == ["experiment/condition=plain", "experiment/condition=introspective",
                                    "experiment/condition=rlfd"]  # the machine key is unchanged
    assert list(s["name"]) == ["Q(λ)", "introspective + 10 demos", "RLfD + 10 demos"]
    tidy = pd.read_csv(out / "tidy.csv")
    assert dict(zip(tidy["condition"], tidy["name"], strict=True))["experiment/condition=rlfd"] == "RLfD + 10 demos"
    md = (out / "summary.md").read_text()
    assert "| introspective + 10 demos (`experiment/condition=introspective`) |" in md
    assert "| Q(λ) (`experiment/condition=plain`) (baseline) |" in md
    assert "Baseline: Q(λ) (`experiment/condition=plain`)" in md
    assert "`experiment=paper_cartpole_fig3`" in md  # the constant override, listed once
    capsys.readouterr()
    df = analyze.load_sweep(sw, progress=False)
    fig = analyze.plot_curves(df, x="episodes", n_resamples=50, smooth=5)
    labels = [ln.get_label() for ln in fig.axes[0].lines]
    assert labels == ["Q(λ) (n=3)", "introspective + 10 demos (n=3)", "RLfD + 10 demos (n=3)"]
    # the default baseline is the unshaped condition
    assert analyze.choose_baseline(df["condition"]) == "experiment/condition=plain"


def test_display_names_are_unique(tmp_path):
    # two spellings of the unshaped learner: the legend must still tell them apart
    make_sweep(tmp_path, {"shaping=none": 0.0, "experiment/condition=plain": 0.0, BIG: 1.0}, job_seeds=(0,),
               population=2, n_episodes=20)
    df = analyze.load_sweep(tmp_path, progress=False)
    names = dict(zip(df["condition"], df["name"], strict=True))
    assert names == {"shaping=none": "Q(λ) [shaping=none]",
                     "experiment/condition=plain": "Q(λ) [experiment/condition=plain]",
                     BIG: "introspective"}


def test_cli_sweep_dirs_without_the_baseline_get_their_figure(tmp_path):
    make_sweep(tmp_path / "a", {BASE: 0.0}, job_seeds=(0,), population=2, n_episodes=20)
    make_sweep(tmp_path / "b", {BIG: 5.0}, job_seeds=(0,), population=2, n_episodes=20)
    assert analyze.main([str(tmp_path / "a"), str(tmp_path / "b"), "--x", "episodes", "--n-boot", "50",
                         "--block", "10", "--last", "10", "--no-progress"]) == 0
    out = tmp_path / "a" / "analysis"
    assert (out / "curves_a_episodes.png").exists() and (out / "curves_b_episodes.png").exists()


def test_episodes_option_compares_every_condition_at_one_budget(tmp_path, capsys):
    """``--episodes N``: a 300-episode baseline against a 100-episode condition is summarised over
    the first 100 episodes of both (its final window is episodes 1-100, not 201-300)."""
    rng = np.random.default_rng(0)
    write_job(tmp_path / "0", [BASE, "seed=0", "population=4"], 0, 4, 300, 0.0, rng)
    write_job(tmp_path / "1", [BIG, "seed=0", "population=4"], 0, 4, 100, 20.0, rng)
    out = tmp_path / "out"
    assert analyze.main([str(tmp_path), "--episodes", "100", "--last", "50", "--out", str(out),
                         "--n-boot", "100", "--x", "episodes", "--no-progress"]) == 0
    tidy = pd.read_csv(out / "tidy.csv")
    assert tidy.groupby(["condition", "seed"]).size().eq(100).all()
    s = pd.read_csv(out / "summary.csv")
    base = s[s["condition"] == BASE].iloc[0]
    early = tidy[(tidy["condition"] == BASE) & (tidy["episode"] >= 50)].groupby("seed")["return"].mean().mean()
    assert base["episodes"] == 100 and base["final_mean"] == pytest.approx(early)
    assert _cli_error([str(tmp_path), "--episodes", "0", "--out", str(out)], capsys).endswith("--episodes must be >= 1")
