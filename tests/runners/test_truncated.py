"""``shaping.truncated``: what a time-limited episode offers the queue (eq. 3 / Alg. 1 lines 18–22).

On a −1-a-step task the last steps of a truncated episode get q ≈ −1 (the cut hides the rest), the
highest q there is, so under ``offer`` (eq. 3 on every episode) they fill the queue; ``drop`` offers
only the episodes that terminate.
"""

import pytest

from introspective_dqn.config import ConfigError
from introspective_dqn.runners import run_training
from introspective_dqn.runners.checkpoint import load_checkpoint
from introspective_dqn.runners.q_lambda_numba import numba_unsupported

# MountainCar with a 20-step cap: no episode can reach the goal, so every one is truncated
BASE = ["env=mountaincar", "env.max_steps=20", "shaping=introspective", "shaping.q_floor=queue_min",
        "agent.backend=torch", "population=3", "train.episodes=6", "logging.tensorboard=false",
        "logging.progress=false"]


def _queue(run_dir):
    return load_checkpoint(str(run_dir))["parts"]["queue"]


def test_truncated_episodes_fill_the_queue_under_offer_and_none_enter_under_drop(tmp_path, cfg_factory):
    run_training(cfg_factory(*BASE, "shaping.truncated=offer"), str(tmp_path / "offer"))
    q = _queue(tmp_path / "offer")
    assert q["size"].tolist() == [6 * 20] * 3  # every step of every (truncated) episode was offered
    best = q["q"].masked_fill(~q["valid"], float("-inf")).amax(-1)
    assert best.tolist() == [-1.0] * 3  # the artefact: a failed episode's last step has the best q
    run_training(cfg_factory(*BASE, "shaping.truncated=drop"), str(tmp_path / "drop"))
    assert _queue(tmp_path / "drop")["size"].tolist() == [0, 0, 0]


def test_drop_keeps_the_episodes_that_terminate(tmp_path, cfg_factory):
    # CartPole's episodes terminate (the pole falls) long before a 1000-step cap: all are offered
    run_training(cfg_factory("env=cartpole", "shaping=introspective", "agent.backend=torch", "population=2",
                             "train.episodes=5", "shaping.truncated=drop", "logging.tensorboard=false",
                             "logging.progress=false"), str(tmp_path / "cp"))
    q = _queue(tmp_path / "cp")
    assert (q["size"] > 0).all()


@pytest.mark.parametrize("shaping", [["shaping=none", "agent.sil_weight=0.1"], ["shaping=introspective"]],
                         ids=["sil_queue", "introspective"])
def test_the_stacked_dqn_drops_truncated_episodes_too(tmp_path, cfg_factory, shaping):
    dqn = ["agent=dqn", "qfunction=mlp", "agent.learner=stacked", "env=mountaincar", "env.max_steps=20",
           "population=2", "train.frames=200", "agent.learning_starts=50", "agent.batch_size=16",
           "logging.tensorboard=false", "logging.progress=false", *shaping]
    for mode, size in (("offer", [200, 200]), ("drop", [0, 0])):
        run_training(cfg_factory(*dqn, f"shaping.truncated={mode}"), str(tmp_path / mode))
        assert load_checkpoint(str(tmp_path / mode))["parts"]["shaping"]["queue"]["size"].tolist() == size, mode


def test_truncated_is_not_compiled_and_needs_a_loop_that_has_it(cfg_factory, tmp_path):
    why = numba_unsupported(cfg_factory("env=cartpole", "shaping=introspective", "shaping.truncated=drop"))
    assert why is not None and "shaping.truncated" in why
    with pytest.raises(ConfigError, match="shaping.truncated=drop"):  # the one-member TorchRL DQN learner
        run_training(cfg_factory("agent=dqn", "qfunction=mlp", "agent.learner=torchrl", "shaping=introspective",
                                 "shaping.truncated=drop", "train.frames=50", "logging.tensorboard=false",
                                 "logging.progress=false"), str(tmp_path / "dqn"))
    with pytest.raises(ConfigError, match="shaping.truncated must be offer|drop"):
        cfg_factory("shaping.truncated=bootstrap")
