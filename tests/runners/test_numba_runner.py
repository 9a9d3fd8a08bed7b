"""The compiled tile Q(λ) loop (``agent.backend=numba``, runners/q_lambda_numba.py): its own exact
contracts (member k is a ``population=1`` run of seed s + k; a resume continues bit for bit), its
agreement with the torch reference until the first floating-point divergence, and its one-line
refusal of the configs its kernels do not cover."""

import csv
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from introspective_dqn.config import ConfigError
from introspective_dqn.runners import run_training
from introspective_dqn.runners.checkpoint import load_checkpoint
from introspective_dqn.runners.q_lambda_numba import numba_unsupported, uses_numba

try:
    from _resume import same
except ImportError:
    from tests._resume import same

DEMOS = "data/demos/cartpole_10.npz"
QUIET = ["logging.progress=false", "logging.tensorboard=false"]
NUMBA = ["agent.backend=numba", *QUIET]
CASES = {
    "none": ["shaping=none", "train.episodes=30"],
    "introspective": ["shaping=introspective", "train.episodes=30"],
    "nearest": ["shaping=introspective", "shaping.mode=nearest", "train.episodes=20"],
    "demos_exponential_rho": ["shaping=introspective", f"demos={DEMOS}", "shaping.rho_schedule=exponential",
                              "shaping.rho_decay_episodes=3", "train.episodes=6", "env.max_steps=300"],
    "rlfd": ["shaping=rlfd", f"demos={DEMOS}", "train.episodes=8", "env.max_steps=300"],
    "gamma_below_one": ["shaping=introspective", "agent.gamma=0.95", "agent.lam=0.8", "train.episodes=25"],
}


def rows(path: Path) -> list[dict]:
    with open(path / "metrics.csv") as fh:
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(fh)]


@pytest.mark.parametrize("name", list(CASES))
def test_member_k_is_the_single_run_of_seed_s_plus_k(tmp_path, cfg_factory, name):
    run_training(cfg_factory("seed=4", "population=3", *NUMBA, *CASES[name]), str(tmp_path / "pop"))
    pop = rows(tmp_path / "pop")
    for k in range(3):
        run_training(cfg_factory(f"seed={4 + k}", "population=1", *NUMBA, *CASES[name]), str(tmp_path / f"m{k}"))
        alone = [{**r, "member": str(k)} for r in rows(tmp_path / f"m{k}")]
        assert [r for r in pop if r["member"] == str(k)] == alone, f"member {k}"


@pytest.mark.parametrize("name,stop", [("introspective", 301), ("demos_exponential_rho", 130), ("rlfd", 130)])
def test_a_resume_continues_bit_for_bit(tmp_path, cfg_factory, name, stop):
    args = ["seed=2", "population=3", *NUMBA, *CASES[name], "train.checkpoint_every=97"]
    run_training(cfg_factory(*args), str(tmp_path / "whole"))
    stopped = run_training(cfg_factory(*args), str(tmp_path / "cut"), stop_after=stop)
    assert stopped["stopped_early"]
    run_training(cfg_factory(*args), str(tmp_path / "cut"))
    assert rows(tmp_path / "cut") == rows(tmp_path / "whole")
    a, b = load_checkpoint(str(tmp_path / "whole")), load_checkpoint(str(tmp_path / "cut"))
    same(a["parts"]["agent"], b["parts"]["agent"], "agent")
    if "queue" in a["parts"]:
        same(a["parts"]["queue"], b["parts"]["queue"], "queue")


def test_the_unshaped_loop_writes_the_torch_rows(tmp_path, cfg_factory):
    """Without Φ the only rounding that differs is Q's 16-term sum; these members never see it."""
    base = ["seed=11", "population=4", "shaping=none", "train.episodes=60", *QUIET]
    run_training(cfg_factory(*base, "agent.backend=numba"), str(tmp_path / "numba"))
    run_training(cfg_factory(*base, "agent.backend=torch"), str(tmp_path / "torch"))
    assert rows(tmp_path / "numba") == rows(tmp_path / "torch")


def test_shaped_runs_follow_the_torch_trajectory(tmp_path, cfg_factory):
    """Identical actions until the first floating-point divergence: over the first episodes the
    lengths and returns are the torch path's and the shaped returns agree to float32 rounding."""
    base = ["seed=0", "population=4", "shaping=introspective", f"demos={DEMOS}", "train.episodes=5",
            "env.max_steps=400", *QUIET]
    run_training(cfg_factory(*base, "agent.backend=numba"), str(tmp_path / "numba"))
    run_training(cfg_factory(*base, "agent.backend=torch"), str(tmp_path / "torch"))
    a, b = rows(tmp_path / "numba"), rows(tmp_path / "torch")
    assert len(a) == len(b) == 20
    for x, y in zip(a, b, strict=True):
        assert (x["member"], x["episode"], x["length"], x["return"]) == (y["member"], y["episode"], y["length"],
                                                                          y["return"])
        assert abs(float(x["shaped_return"]) - float(y["shaped_return"])) <= 1e-4 * max(1.0, abs(float(y["return"])))


def test_checkpoints_keep_the_torch_layout(tmp_path, cfg_factory):
    args = ["seed=1", "population=2", "shaping=introspective", "train.episodes=10", *QUIET]
    run_training(cfg_factory(*args, "agent.backend=numba"), str(tmp_path / "numba"))
    run_training(cfg_factory(*args, "agent.backend=torch"), str(tmp_path / "torch"))
    a, b = load_checkpoint(str(tmp_path / "numba")), load_checkpoint(str(tmp_path / "torch"))
    assert set(a["parts"]) == set(b["parts"])
    for part in ("agent", "queue", "recorder", "tally"):
        pa, pb = a["parts"][part], b["parts"][part]
        assert set(pa) == set(pb), part
        for key, v in pa.items():
            if isinstance(v, torch.Tensor):
                assert v.shape == pb[key].shape and v.dtype == pb[key].dtype, (part, key)


@pytest.mark.parametrize("override,needle", [
    ("device=cuda", "device=cuda needs agent.backend=torch"),
    ("similarity=tile", "similarity=tile needs agent.backend=torch"),
    ("shaping.normalize=q_range", "q_range needs agent.backend=torch"),
])
def test_configs_the_kernels_do_not_cover_are_refused_in_one_line(cfg_factory, override, needle):
    cfg = cfg_factory("shaping=introspective", "agent.backend=numba", override)
    assert needle in numba_unsupported(cfg)
    with pytest.raises(ConfigError, match=needle.split(" needs")[0]):
        uses_numba(cfg)
    auto = cfg_factory("shaping=introspective", override)  # auto: the torch loop takes these
    assert not uses_numba(auto)


def test_auto_picks_the_compiled_loop_on_cpu_cartpole(cfg_factory):
    assert uses_numba(cfg_factory("shaping=introspective"))
    assert not uses_numba(cfg_factory("shaping=introspective", "agent.backend=torch"))


def test_a_real_sigterm_checkpoints_and_the_rerun_continues_bit_for_bit(tmp_path):
    """SIGTERM to a running ``python -m introspective_dqn.train`` (the kernel is between calls at
    most a second): it checkpoints and exits 0, and the same command resumes to the rows of an
    uninterrupted run.  A frames budget keeps the run long enough for the signal to land."""
    root = Path(__file__).resolve().parents[2]
    args = [sys.executable, "-m", "introspective_dqn.train", "population=3", "seed=5", "shaping=introspective",
            "train.episodes=null", "train.frames=300000", "agent.backend=numba", *QUIET]
    ref = subprocess.run([*args, f"hydra.run.dir={tmp_path / 'ref'}"], cwd=root, capture_output=True, text=True,
                         timeout=600)
    assert ref.returncode == 0, ref.stderr[-2000:]
    run = tmp_path / "run"
    proc = subprocess.Popen([*args, f"hydra.run.dir={run}"], cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if (run / "metrics.csv").exists() and len(rows(run)) >= 30:
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the run finished before it could be interrupted"
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0 and "checkpoint written" in out, err[-2000:]
    assert len(rows(run)) < len(rows(tmp_path / "ref"))
    res = subprocess.run([*args, f"hydra.run.dir={run}"], cwd=root, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0 and "resuming" in res.stdout, res.stderr[-2000:]
    assert rows(run) == rows(tmp_path / "ref")
