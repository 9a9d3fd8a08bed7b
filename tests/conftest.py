"""Shared helpers: compose the project's Hydra config in-process."""

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from introspective_dqn.config import register_configs, to_object

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "conf")

register_configs()


def make_cfg(*overrides: str):
    with initialize_config_dir(config_dir=CONF, version_base=None):
        return to_object(compose("config", overrides=list(overrides)))


@pytest.fixture
def cfg_factory():
    return make_cfg
