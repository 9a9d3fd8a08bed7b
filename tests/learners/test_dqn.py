"""DQN from TorchRL parts: learning smoke test, embedding refresh on target sync, the CLI commands."""

import csv
import subprocess
import sys
from pathlib import Path

import pytest

from introspective_dqn.config import ConfigError
from introspective_dqn.learners.dqn import train_dqn

ROOT = Path(__file__).resolve().parents[2]
QUIET = ["logging.progress=false", "logging.tensorboard=false"]


def lengths(path):
    with open(path / "metrics.csv") as fh:
        return [int(r["length"]) for r in csv.DictReader(fh)]


def test_short_dqn_run_improves_over_initial_return(tmp_path, cfg_factory):
    cfg = cfg_factory("agent=dqn", "qfunction=mlp", "shaping=none", "train.frames=12000", "agent.learning_starts=1000",
                      "agent.exploration_fraction=0.25", "agent.target_update=200", "agent.lr=1e-3", "seed=0", *QUIET)
    train_dqn(cfg, str(tmp_path))
    ln = lengths(tmp_path)
    first, last = sum(ln[:20]) / 20, sum(ln[-10:]) / 10
    assert last > 3 * first and last > 100, (first, last)


def test_embedding_cache_refreshed_exactly_at_target_syncs(tmp_path, cfg_factory):
    cfg = cfg_factory("agent=dqn", "qfunction=mlp", "shaping=introspective", "similarity=embedding",
                      "train.frames=1500", "agent.learning_starts=300", "agent.target_update=100",
                      "agent.train_frequency=10", *QUIET)
    res = train_dqn(cfg, str(tmp_path))
    assert res["n_updates"] > 0
    assert res["embedding_refreshes"] == res["n_updates"] // 10  # one sync every 100 / 10 updates
    cfg = cfg_factory("agent=dqn", "qfunction=mlp", "shaping=introspective", "similarity=embedding",
                      "similarity.refresh_every=3", "train.frames=1500", "agent.learning_starts=300", *QUIET)
    res = train_dqn(cfg, str(tmp_path / "every3"))
    assert res["embedding_refreshes"] == res["n_updates"] // 3


def test_dqn_population_is_one_per_process(tmp_path, cfg_factory):
    with pytest.raises(ConfigError, match="multirun"):
        train_dqn(cfg_factory("agent=dqn", "population=2", *QUIET), str(tmp_path))


@pytest.mark.parametrize("args", [
    ["qfunction=mlp", "shaping=introspective", "similarity=embedding", "shaping.next_action=greedy"],
    ["qfunction=mlp", "shaping=introspective", "similarity=raw"],
    ["qfunction=tile", "shaping=none"],
    ["qfunction=mlp", "shaping=introspective", "similarity=raw", "agent.estimator=td_lambda",
     "agent.double_dqn=true"],
])
def test_cli_dqn_commands(tmp_path, args):
    out = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "introspective_dqn.train", "env=cartpole", "agent=dqn", *args,
                          "train.frames=600", "agent.learning_starts=200", "logging.progress=false",
                          f"hydra.run.dir={out}"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    with open(out / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert rows and {r["member"] for r in rows} == {"0"}
    assert all(int(r["env_steps"]) <= 600 for r in rows)
    if "shaping=introspective" in args:
        assert any(r["shaped_return"] != r["return"] for r in rows)
    assert (out / "tb").exists()


def test_cli_bad_dqn_value_is_one_line(tmp_path):
    res = subprocess.run([sys.executable, "-m", "introspective_dqn.train", "agent=dqn", "agent.lr=0",
                          f"hydra.run.dir={tmp_path}"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert "agent.lr must be > 0" in res.stderr


def test_example_script_runs():
    sys.path.insert(0, str(ROOT / "scripts"))
    from example_torchrl_shaping import main

    out = main(frames=400)
    assert out["episodes"] > 0 and out["mean_abs_F"] > 0 and min(out["queue_size"]) > 0


def test_dqn_tensorboard_keys(tmp_path, cfg_factory):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = cfg_factory("agent=dqn", "qfunction=mlp", "shaping=introspective", "similarity=embedding",
                      "train.frames=1200", "agent.learning_starts=300", "logging.log_every=200",
                      "logging.progress=false")
    train_dqn(cfg, str(tmp_path))
    acc = EventAccumulator(str(tmp_path / "tb"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"losses/td_loss", "losses/q_values", "charts/SPS", "charts/episodic_return", "charts/episodic_length",
            "charts/epsilon", "time/sampling", "time/training", "embedding/refreshes", "queue/size"} <= tags
