"""The command line: ``python -m introspective_dqn.train [overrides]`` (Hydra).

The top of the layering: command line → runners (:mod:`introspective_dqn.runners`) →
learners, envs, shaping → the paper core.  This module owns what only a command line
has: the Hydra entry point and turning configuration and input errors into one line on
stderr and exit status 2 (nothing already written is lost); the run-directory policy
(``resume``, ``overwrite``) and the run's report are :mod:`introspective_dqn.runners.rundir`'s,
shared with the population launcher (``hydra_plugins/introspective_population_launcher``).
No other module imports this one.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from introspective_dqn.config import ConfigError, UserError, register_configs, to_object
from introspective_dqn.runners import run_training
from introspective_dqn.runners.rundir import check_out_dir, prepare_run_dir, report

register_configs()

__all__ = ["main"]


#: conf/ beside the package (an absolute path: Hydra would resolve a relative one against the
#: package of this module, where a source checkout has no conf/)
CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")


@hydra.main(version_base=None, config_path=CONF_DIR, config_name="config")
def _hydra_main(dcfg: DictConfig) -> dict:
    try:
        result = _run(dcfg)
    except (ConfigError, UserError) as e:
        if HydraConfig.get().mode == RunMode.MULTIRUN:
            raise  # let the launcher record a failed job; main() still prints one line
        # a single run: exit here (SystemExit passes through Hydra untouched)
        print(f"error: {_one_line(e)}", file=sys.stderr)
        raise SystemExit(2) from None
    objective = dcfg.get("objective")
    return float(result[objective]) if objective else result


def _run(dcfg: DictConfig) -> dict:
    cfg = to_object(dcfg)
    out_dir = HydraConfig.get().runtime.output_dir
    check_out_dir(out_dir)
    prepare_run_dir(cfg, out_dir)
    result = run_training(cfg, out_dir)
    print(report(cfg, out_dir, result))
    return result


def _one_line(e: BaseException) -> str:
    from omegaconf.errors import OmegaConfBaseException

    cause = e.__cause__
    if isinstance(cause, (ConfigError, UserError)):  # e.g. a launcher setting, wrapped by Hydra's instantiate
        return _one_line(cause)
    msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    if isinstance(cause, OmegaConfBaseException):
        cmsg = str(cause).strip().splitlines()[0]
        key = getattr(cause, "full_key", None)
        msg = f"{msg}: {cmsg}" + (f" (key: {key})" if key and key not in cmsg else "")
    elif isinstance(e, OmegaConfBaseException) and getattr(e, "full_key", None):
        msg = f"{msg} (key: {e.full_key})"
    return msg


def main() -> None:
    """Run Hydra, turning configuration and input errors into one line + exit status 2."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    os.environ.setdefault("HYDRA_FULL_ERROR", "1")  # let errors reach us; we format them
    try:
        _hydra_main()
    except (ConfigError, UserError, HydraException, OmegaConfBaseException) as e:
        print(f"error: {_one_line(e)}", file=sys.stderr)
        sys.exit(2)
    except OSError as e:  # e.g. Hydra cannot create or write the run directory
        where = f": {e.filename}" if e.filename else ""
        print(f"error: {e.strerror or e}{where}", file=sys.stderr)
        sys.exit(2)
