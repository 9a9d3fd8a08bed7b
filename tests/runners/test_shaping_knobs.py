"""The ablation knobs of issue 14 reach every runner's F and Φ: ``shaping.gamma`` (the γ of
F = γΦ(s′, a′) − Φ(s, a)), ``shaping.normalize=q_range`` and ``similarity.bandwidth_scale``.

Each knob set to its neutral value writes the rows of the default run (so it is the value the
runner uses, not a second copy of it), and set otherwise changes the shaped returns."""

import csv
from pathlib import Path

import pytest

from introspective_dqn.config import ConfigError
from introspective_dqn.runners import run_training

QUIET = ["logging.progress=false", "logging.tensorboard=false"]
DQN = ["agent=dqn", "qfunction=mlp", "train.frames=1200", "agent.learning_starts=300", "agent.batch_size=32",
       "agent.buffer_size=600", "agent.target_update=100", "agent.lr=1e-3", "agent.gamma=0.9"]
RUNNERS = {
    "tile_q_lambda": ["agent.gamma=0.9", "train.episodes=15", "population=2"],
    "neural_q_lambda": ["agent=q_lambda", "qfunction=mlp", "agent.gamma=0.9", "train.episodes=10"],
    "dqn_torchrl": [*DQN, "agent.learner=torchrl"],
    "dqn_stacked": [*DQN, "agent.learner=stacked", "population=2"],
}


def rows(path):
    with open(Path(path) / "metrics.csv") as fh:
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(fh)]


def run(tmp_path, cfg_factory, name, *extra):
    out = tmp_path / name
    run_training(cfg_factory(*QUIET, "shaping=introspective", "similarity=raw", *extra), str(out))
    return rows(out)


@pytest.mark.parametrize("runner", list(RUNNERS))
def test_shaping_gamma_is_the_gamma_of_F(tmp_path, cfg_factory, runner):
    base = RUNNERS[runner]
    default = run(tmp_path, cfg_factory, "default", *base)
    assert run(tmp_path, cfg_factory, "same", *base, "shaping.gamma=0.9") == default
    assert run(tmp_path, cfg_factory, "one", *base, "shaping.gamma=1.0") != default


@pytest.mark.parametrize("runner", ["tile_q_lambda", "dqn_stacked"])
def test_q_range_normalisation_reaches_the_runner(tmp_path, cfg_factory, runner):
    base = RUNNERS[runner]
    assert (run(tmp_path, cfg_factory, "plain", *base)
            != run(tmp_path, cfg_factory, "norm", *base, "shaping.normalize=q_range"))


def test_bandwidth_scale_reaches_the_embedding(tmp_path, cfg_factory):
    base = [*RUNNERS["dqn_stacked"], "similarity=embedding"]
    default = run(tmp_path, cfg_factory, "default", *base)
    assert run(tmp_path, cfg_factory, "one", *base, "similarity.bandwidth_scale=1.0") == default
    assert run(tmp_path, cfg_factory, "wide", *base, "similarity.bandwidth_scale=4.0") != default


@pytest.mark.parametrize("bad, match", [
    (["shaping=rlfd", "shaping.normalize=q_range"], "normalize"),
    (["shaping.gamma=1.5"], "shaping.gamma"),
    (["similarity.bandwidth_scale=0"], "bandwidth_scale"),
])
def test_bad_knob_values_fail_in_one_line(cfg_factory, bad, match):
    with pytest.raises(ConfigError, match=match):
        cfg_factory("shaping=introspective", *bad)
