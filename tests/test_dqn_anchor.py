"""scripts/dqn_anchor.py: returns at fixed frame budgets, on a hand-made sweep."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def job(d: Path, overrides, seed, rows):
    (d / ".hydra").mkdir(parents=True)
    (d / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    lines = ["member,seed,episode,env_steps,return,shaped_return,length,wall_time,interrupted"]
    for i, (steps, ret) in enumerate(rows):
        lines.append(f"0,{seed},{i},{steps},{ret},{ret},{int(ret)},0.0,0")
    (d / "metrics.csv").write_text("\n".join(lines) + "\n")


def test_window_means_and_welch(tmp_path):
    # episodes end at 5k, 15k, 19k, 20k env steps; the 10k window before 20k holds the last three
    for s in range(3):
        job(tmp_path / "none" / str(s), ["shaping=none", f"seed={s}"], s,
            [(5000, 10), (15000, 20 + s), (19000, 30 + s), (20000, 40 + s)])
        job(tmp_path / "intro" / str(s), ["shaping=introspective", f"seed={s}"], s,
            [(5000, 100), (15000, 200 + s), (19000, 300 + s), (20000, 400 + s)])
    res = subprocess.run([sys.executable, "scripts/dqn_anchor.py", str(tmp_path / "none"), str(tmp_path / "intro"),
                          "--at", "10000", "--at", "20000"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    rows = {line.split("|")[1].strip(): line for line in res.stdout.splitlines() if line.startswith("| `")}
    # baseline at 20k: per seed mean(20+s, 30+s, 40+s) = 30 + s -> 31.0 ± 1.0 over seeds 0..2; at 10k: 10
    assert "10.0 ± 0.0" in rows["`shaping=none`"] and "31.0 ± 1.0" in rows["`shaping=none`"]
    assert "301.0 ± 1.0" in rows["`shaping=introspective`"]
    p = float(rows["`shaping=introspective`"].rstrip(" |").rsplit("|", 1)[1])  # Welch p ~ 1e-6, not "0.00"
    assert 0 < p < 1e-3
    # --seeds keeps seeds 1 and 2 only: per seed 30 + s -> 31.5 ± 0.7
    res = subprocess.run([sys.executable, "scripts/dqn_anchor.py", str(tmp_path / "none"), str(tmp_path / "intro"),
                          "--at", "20000", "--seeds", "1:3"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    rows = {line.split("|")[1].strip(): line for line in res.stdout.splitlines() if line.startswith("| `")}
    assert "| 2 |" in rows["`shaping=none`"] and "31.5 ± 0.7" in rows["`shaping=none`"]
    bad = subprocess.run([sys.executable, "scripts/dqn_anchor.py", str(tmp_path / "none"), "--seeds", "x"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "--seeds must be A:B" in bad.stderr
