"""`python -m introspective_dqn.showcase` (what `make run` runs), end to end at a tiny size."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from introspective_dqn import analyze
from introspective_dqn.analysis import showcase

NAMES = ("Q(λ)", "introspective", "introspective + 10 demos")
TINY = ("--seeds", "2", "--episodes", "5", "--last", "3", "--smooth", "2")


def _exit_code(argv) -> int:
    try:
        return showcase.main(argv)
    except SystemExit as e:  # argparse's errors
        return e.code


def _files(root: Path) -> dict[str, int]:
    return {p.relative_to(root).as_posix(): p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """One tiny showcase (2 seeds x 5 episodes per condition), run through the real CLI jobs."""
    out = tmp_path_factory.mktemp("showcase") / "sc"
    proc = subprocess.run([sys.executable, "-m", "introspective_dqn.showcase", "--out", str(out), *TINY],
                          capture_output=True, text=True, timeout=120)
    return out, proc


@pytest.mark.slow
def test_tiny_showcase_prints_the_table_and_writes_the_figure(tiny):
    out, proc = tiny
    assert proc.returncode == 0, proc.stderr
    rows = {}
    for line in proc.stdout.splitlines():
        for name in NAMES:  # the longest name that starts the line
            if line.startswith(name + " ") and len(name) > len(rows.get(line, "")):
                rows[line] = name
    assert sorted(rows.values()) == sorted(NAMES), proc.stdout
    for line, name in rows.items():
        cells = line[len(name):].split()
        assert cells[0] == "2"  # seeds
        float(cells[1]), float(cells[2])  # final mean, IQM
        if name != "Q(λ)":
            assert 0.0 <= float(cells[-1]) <= 1.0  # Welch p against Q(λ)
    png = out / "learning_curves.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert str(png) in proc.stdout
    assert f"tensorboard --logdir {out}" in proc.stdout
    assert (out / "summary.txt").read_text().strip() in proc.stdout


@pytest.mark.slow
def test_tiny_showcase_is_a_sweep_the_analysis_reads(tiny):
    out, proc = tiny
    assert proc.returncode == 0, proc.stderr
    df = analyze.load_sweep(out, progress=False)
    # each job's overrides are its condition alone, so `analyze OUT --baseline shaping=none` works
    assert analyze.choose_baseline(df["condition"], "shaping=none") == "shaping=none"
    assert df["condition"].nunique() == 3
    per_run = df.groupby(["condition", "seed"]).size()
    assert len(per_run) == 6 and (per_run == 5).all()  # 3 conditions x seeds 0, 1 x 5 episodes
    for c in showcase.CONDITIONS:
        assert (out / c.job / "tb").is_dir()
    demos = df[df["job"] == "introspective_demos"]["condition"].iloc[0]
    assert "demos=" in demos and "shaping=introspective" in demos


@pytest.mark.slow
def test_a_second_showcase_into_the_same_folder_is_refused(tiny, capsys):
    out, proc = tiny
    assert proc.returncode == 0, proc.stderr
    before = _files(out)
    assert _exit_code(["--out", str(out), *TINY]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("showcase: error:") and "--force" in err and "\n" not in err
    assert _files(out) == before  # nothing written, nothing lost


@pytest.mark.parametrize("argv, needle", [
    (["--seeds", "1"], "--seeds must be >= 2"),
    (["--episodes", "0"], "--episodes must be >= 1"),
    (["shaping=rlfd"], "sets shaping itself"),
    (["train.episodes=3"], "sets train.episodes itself"),
    (["agent.lam"], "is not KEY=VALUE"),
    (["--no-such-option"], "unrecognized arguments"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, needle):
    out = tmp_path / "sc"
    assert _exit_code(["--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "\n" not in err and err.startswith("showcase: error:")
    assert not out.exists()


def test_force_never_replaces_unrelated_files(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine")
    assert _exit_code(["--out", str(tmp_path), "--force", *TINY]) == 2
    assert "not a showcase's" in capsys.readouterr().err
    assert (tmp_path / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]
