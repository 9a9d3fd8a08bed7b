"""scripts/reproduce.py runs a preset's sweep on the real launcher, then the analysis."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_reproduce_tiny_fig1(tmp_path):
    res = subprocess.run([sys.executable, "scripts/reproduce.py", "--only", "paper_cartpole_fig1",
                          "--override", "train.episodes=4", "--override", "population=2",
                          "--override", "logging.tensorboard=false",
                          "--runs", str(tmp_path / "runs"), "--out", str(tmp_path / "fig")],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    out = tmp_path / "fig" / "paper_cartpole_fig1"
    for name in ("summary.csv", "summary.md", "curves_paper_cartpole_fig1_episodes.png",
                 "curves_paper_cartpole_fig1_episodes.pdf"):
        assert (out / name).stat().st_size > 0
    assert "shaping=introspective" in (out / "summary.md").read_text()
    assert "wall time per preset" in res.stdout
