"""Training loops, one per algorithm, over one shared harness (:mod:`.harness`).

* :func:`~introspective_dqn.runners.q_lambda.train_q_lambda` — tile-coded Watkins Q(λ)
  (paper Alg. 1), CartPole and Mario, and its compiled twin
  :func:`~introspective_dqn.runners.q_lambda_numba.train_q_lambda_numba` (``agent.backend``);
* :func:`~introspective_dqn.runners.q_lambda_neural.train_q_lambda_neural` — Q(λ) with a
  neural Q on TorchRL's CartPole;
* :func:`~introspective_dqn.runners.dqn.train_dqn` — DQN from TorchRL parts (one member);
* :func:`~introspective_dqn.runners.dqn_population.train_dqn_population` — P DQN members in one
  process (``agent.learner=stacked``).

:func:`run_training` picks one from ``cfg.agent`` / ``cfg.qfunction``.  The TorchRL loops
are imported only when used (importing torchrl is slow, and it sets multiprocessing to
spawn).
"""

from __future__ import annotations

from introspective_dqn.config import Config, ConfigError, check_combination, stacked_dqn

__all__ = ["run_training", "is_batchable", "stacked_dqn"]


def is_batchable(cfg: Config) -> bool:
    """Whether several jobs of this kind can train as one population: the tile Q(λ) loop, and DQN
    on the stacked learner when the job names it (``agent.learner=stacked``), so that a job's rows
    do not depend on the launcher."""
    return (cfg.agent.name == "q_lambda" and cfg.qfunction.name != "mlp") or (
        cfg.agent.name == "dqn" and cfg.agent.learner == "stacked")


def _tile_loop(cfg: Config):
    """The tile Q(λ) loop of ``agent.backend``: the compiled step where it covers the config
    (``numba``, or ``auto``), else the torch reference."""
    from introspective_dqn.runners.q_lambda_numba import uses_numba

    if uses_numba(cfg):
        from introspective_dqn.runners.q_lambda_numba import train_q_lambda_numba

        return train_q_lambda_numba
    from introspective_dqn.runners.q_lambda import train_q_lambda

    return train_q_lambda


def run_training(cfg: Config, out_dir: str, stop_after: int | None = None, jobs=None):
    """Train ``cfg`` in ``out_dir``; returns the run summary (``stop_after``: see the harness).

    ``jobs``: several jobs trained as one population (tile Q(λ) only; see
    :func:`~introspective_dqn.runners.q_lambda.train_q_lambda`)."""
    for job_cfg in [cfg] if jobs is None else [j.cfg for j in jobs]:
        check_combination(job_cfg)
    if jobs is not None:
        if not is_batchable(cfg):
            raise ConfigError(f"agent={cfg.agent.name} qfunction={cfg.qfunction.name} runs one job per population")
        if cfg.agent.name == "dqn":
            from introspective_dqn.runners.dqn_population import train_dqn_population as train_jobs
        else:
            train_jobs = _tile_loop(cfg)

        return train_jobs(cfg, out_dir, stop_after=stop_after, jobs=jobs)
    if cfg.agent.name == "q_lambda" and cfg.qfunction.name != "mlp":
        train = _tile_loop(cfg)
    elif cfg.agent.name == "q_lambda":
        from introspective_dqn.runners.q_lambda_neural import train_q_lambda_neural as train
    elif stacked_dqn(cfg):
        from introspective_dqn.runners.dqn_population import train_dqn_population as train
    elif cfg.agent.name == "dqn":
        from introspective_dqn.runners.dqn import train_dqn as train
    else:
        raise ConfigError(f"agent={cfg.agent.name} is not implemented")
    return train(cfg, out_dir, stop_after=stop_after)
