"""``config.check_combination``: every rule between config groups, each with its one-line error,
and the combinations next to each rule that stay allowed."""

import pytest

from introspective_dqn.config import ConfigError, check_combination, stacked_dqn

DEMOS = "data/demos/cartpole_10.npz"

REFUSED = [
    (["agent=dqn", "qfunction=mlp", "agent.learner=torchrl", "population=2"], "trains one member per process"),
    (["agent=dqn", "agent.learner=stacked", "qfunction=tile"], "agent.learner=stacked needs qfunction=mlp"),
    (["agent=dqn", "qfunction=tile", "qfunction.init=1.0"], "qfunction.init is only implemented for agent=q_lambda"),
    (["qfunction=mlp", "device=cuda"], "agent=q_lambda qfunction=mlp runs on device=cpu"),
    (["shaping=introspective", "shaping.shape_at=sample"], "shaping.shape_at=sample needs agent=dqn"),
    (["qfunction=mlp", "shaping=introspective", "shaping.truncated=drop"], "shaping.truncated=drop is implemented"),
    (["agent=dqn", "qfunction=mlp", "agent.learner=torchrl", "agent.sil_weight=0.1"],
     "agent.sil_weight > 0 needs agent.learner=stacked"),
    (["qfunction=mlp", "agent.sil_weight=0.1"], "not the neural Q(λ)"),
    (["shaping=rlfd", f"demos={DEMOS}", "agent.sil_weight=0.1"], "shaping=rlfd keeps no queue"),
    (["shaping=none", f"demos={DEMOS}"], "demos= is only used with"),
    (["shaping=rlfd"], "shaping=rlfd needs demos=PATH"),
    (["shaping=introspective", "similarity=embedding"], "similarity=embedding needs qfunction=mlp"),
    (["shaping=introspective", "similarity=tile", "qfunction=mlp"], "similarity=tile needs qfunction=tile"),
    (["env=mario", "shaping=introspective", "similarity=tile"], "similarity=tile needs qfunction=tile on a tile-coded"),
]

ALLOWED = [
    [],  # the defaults
    ["agent=dqn", "qfunction=mlp", "population=2"],  # learner=auto: stacked
    ["agent=dqn", "qfunction=mlp", "agent.learner=stacked", "shaping=introspective", "shaping.shape_at=sample"],
    ["agent=dqn", "qfunction=mlp", "agent.sil_weight=0.1"],  # auto picks stacked for SIL
    ["shaping=none", f"demos={DEMOS}", "agent.sil_weight=0.1"],  # demos seed SIL's queue
    ["shaping=rlfd", f"demos={DEMOS}"],
    ["shaping=none", "similarity=embedding"],  # no shaping: the similarity is never built
    ["shaping=introspective", "similarity=tile"],  # tile Q on CartPole's box
    ["shaping=introspective", "shaping.truncated=drop"],
    ["agent=dqn", "qfunction=mlp", "shaping=introspective", "similarity=embedding"],
]


@pytest.mark.parametrize("overrides,needle", REFUSED, ids=[" ".join(o) for o, _ in REFUSED])
def test_each_rule_refuses_its_combination_in_one_line(cfg_factory, overrides, needle):
    with pytest.raises(ConfigError) as err:
        check_combination(cfg_factory(*overrides))
    msg = str(err.value)
    assert needle in msg and "\n" not in msg


@pytest.mark.parametrize("overrides", ALLOWED, ids=[" ".join(o) or "defaults" for o in ALLOWED])
def test_the_neighbouring_combinations_are_allowed(cfg_factory, overrides):
    check_combination(cfg_factory(*overrides))


def test_stacked_dqn_reads_learner_population_and_sil(cfg_factory):
    assert not stacked_dqn(cfg_factory())  # q_lambda
    assert not stacked_dqn(cfg_factory("agent=dqn", "qfunction=mlp"))
    assert stacked_dqn(cfg_factory("agent=dqn", "qfunction=mlp", "population=2"))
    assert stacked_dqn(cfg_factory("agent=dqn", "qfunction=mlp", "agent.sil_weight=0.1"))
    assert not stacked_dqn(cfg_factory("agent=dqn", "qfunction=mlp", "agent.learner=torchrl", "population=2"))


def test_a_refused_combination_stops_the_cli_in_one_line(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    res = subprocess.run([sys.executable, "-m", "introspective_dqn.train", "shaping=introspective",
                          "similarity=embedding", f"hydra.run.dir={tmp_path}", "logging.progress=false"],
                         cwd=root, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert lines == ["error: similarity=embedding needs qfunction=mlp (the Q-network's penultimate layer)"]
    assert not (tmp_path / "metrics.csv").exists()
