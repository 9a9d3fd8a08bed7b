"""``hydra/launcher=population``: a Hydra multirun's batchable jobs trained as one population each.

A study is conditions × seeds.  The basic and joblib launchers run one process per job; this
launcher groups the jobs that can share one batch of tensor ops and trains each group as one
population (:class:`introspective_dqn.runners.harness.RunContext` with ``jobs=``) on an engine
(:mod:`introspective_dqn.engines`): ``hydra.launcher.engine=local`` (default; a process pool of
``hydra.launcher.n_workers`` processes, default the number of cores), ``ray`` (one Ray task per
group; ``hydra.launcher.ray.init.address``, ``hydra.launcher.ray.remote.num_cpus``) or
``submitit`` (one SLURM array job per group; ``hydra.launcher.submitit.*``).

* **What batches.** Jobs of the tile Q(λ) loop whose configs are equal but for the
  :data:`BATCHED_KEYS`: ``seed`` and ``population`` (their members join the batch, job j's member k
  seeded ``seed_j + k``), γ, λ, α, ε, ρ with its schedule keys, σ of the raw-state similarity,
  ``env.max_steps`` (CartPole, MountainCar, Acrobot) and whether demos seed the queue (one demos file per population);
  each member keeps its job's values (:class:`introspective_dqn.factories.Members`).  Keys that
  change tensor shapes or the algorithm (capacity, tilings, bins, hash size, the env, the
  similarity kind, ``shaping=none|introspective|rlfd``) split the populations.  DQN jobs that
  name ``agent.learner=stacked`` batch over :data:`DQN_BATCHED_KEYS` (seeds, ρ and its schedule,
  σ); the other TorchRL learners' jobs are groups of one, run as the basic launcher would.
  ``hydra.launcher.max_members=N`` caps a population at N members (whole jobs): Mario's
  emulators step one member after another, so on a cluster many small populations run faster.
* **Outputs.** Every job gets its own directory exactly where the basic launcher puts it
  (Hydra's own ``run_job`` writes ``.hydra/``), with its own ``metrics.csv`` (its member
  indices and seeds), TensorBoard run and summary; ``introspective_dqn.analyze`` reads them
  unchanged.  Each job's rows equal its basic-launcher run's (tested).
* **Checkpoints.** A group's checkpoint is ``<sweep dir>/.population/<jobs>/checkpoint.pt``;
  rerunning the same multirun resumes every group from it, under any engine.
* **Failures.** A group that fails marks its jobs failed; the other groups finish, and Hydra
  reports the failures job by job at the end.
"""

# (no "from __future__ import annotations": Hydra loads plugins outside sys.modules, where dataclasses cannot resolve string annotations)

import copy
import dataclasses
import logging
from dataclasses import asdict
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import (
    JobReturn,
    JobStatus,
    configure_log,
    filter_overrides,
    run_job,
    setup_globals,
)
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict

log = logging.getLogger(__name__)

#: config keys that may differ between the jobs of one population (each member keeps its job's value)
BATCHED_KEYS = ("seed", "population", "agent.gamma", "agent.lam", "agent.alpha", "agent.epsilon", "shaping.rho",
                "shaping.rho_end", "shaping.rho_decay_episodes", "similarity.sigma", "env.max_steps", "demos")
#: the same for DQN on the stacked learner (``agent.learner=stacked``): its optimiser and
#: schedules are shared scalars, so only the seeds and the shaping's per-member values batch
DQN_BATCHED_KEYS = ("seed", "population", "shaping.rho", "shaping.rho_end", "shaping.rho_decay_episodes",
                    "similarity.sigma")


@dataclasses.dataclass
class RayConf:
    #: keyword arguments of ray.init: address=auto or host:port joins a running cluster, null starts one here
    init: dict[str, Any] = dataclasses.field(default_factory=lambda: {"address": None})
    #: keyword arguments of ray.remote for each group's task (max_retries: retries of a group lost with its node)
    remote: dict[str, Any] = dataclasses.field(default_factory=lambda: {"num_cpus": 1, "max_retries": 3})


@dataclasses.dataclass
class SubmititConf:
    #: slurm, local (the jobs as processes on this machine) or null (slurm where sbatch exists)
    cluster: str | None = None
    #: the job files and logs (%j: the job id)
    folder: str = "${hydra.sweep.dir}/.submitit/%j"
    timeout_min: int = 1440
    cpus_per_task: int = 1
    mem_gb: float | None = None
    partition: str | None = None
    #: groups running at once (SLURM's array %)
    array_parallelism: int = 256
    #: requeues after a timeout (a preemption does not count)
    max_num_timeout: int = 3
    #: seconds before the time limit at which SLURM sends the preemption warning (USR2)
    signal_delay_s: int = 120
    additional_parameters: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: shell lines run before each job (module load, source venv)
    setup: list[str] = dataclasses.field(default_factory=list)
    #: seconds between the launcher's looks at its jobs
    poll_s: float = 1.0


@dataclasses.dataclass
class PopulationLauncherConf:
    _target_: str = "hydra_plugins.introspective_population_launcher.population_launcher.PopulationLauncher"
    #: where the groups train: local (a process pool here), ray (tasks on a Ray cluster), submitit (SLURM jobs)
    engine: str = "local"
    #: local engine: processes that train groups at once (None: the number of cores)
    n_workers: int | None = None
    #: hydra-joblib-launcher's name for n_workers, accepted so that joblib commands keep working
    n_jobs: int | None = None
    #: members per population at most (None: no cap); for emulator-bound envs, whose members step
    #: one after another in a population's process, so that a cluster runs them side by side
    max_members: int | None = None
    ray: RayConf = dataclasses.field(default_factory=RayConf)
    submitit: SubmititConf = dataclasses.field(default_factory=SubmititConf)


ConfigStore.instance().store(group="hydra/launcher", name="population", node=PopulationLauncherConf,
                             provider="introspective_dqn")


def group_key(cfg) -> str | None:
    """Jobs with equal keys train as one population; None: the job runs on its own."""
    from introspective_dqn.runners import is_batchable

    if not is_batchable(cfg):
        return None
    d = asdict(cfg)
    if cfg.agent.name == "dqn":
        for key in DQN_BATCHED_KEYS:
            node, _, leaf = key.rpartition(".")
            (d[node] if node else d).pop(leaf)
        return repr(sorted(d.items()))
    keep = set()
    if cfg.env.name == "mario":
        keep.add("env.max_steps")  # the emulators take one time limit (the numpy envs one per member)
    if cfg.shaping.name != "introspective":
        keep.add("demos")  # RLfD needs demos in every member, no shaping none
    for key in set(BATCHED_KEYS) - keep:
        node, _, leaf = key.rpartition(".")
        (d[node] if node else d).pop(leaf)
    return repr(sorted(d.items()))


def split_by_size(members: list[int], sizes: dict[int, int], max_members: int | None) -> list[list[int]]:
    """Consecutive jobs of a group, cut into populations of at most ``max_members`` members (a
    job larger than that is a population of its own); None: one population."""
    if max_members is None:
        return [members]
    out: list[list[int]] = [[]]
    for i in members:
        if out[-1] and sum(sizes.get(j, 1) for j in out[-1]) + sizes.get(i, 1) > max_members:
            out.append([])
        out[-1].append(i)
    return out


def split_by_demos(members: list[int], demos: dict[int, str | None]) -> list[list[int]]:
    """Jobs with and without the same demos file share a population (the file seeds the queues of
    the members that name it); jobs naming different files do not: one population per file, the
    jobs without demos joining the first."""
    files = list(dict.fromkeys(demos.get(i) for i in members if demos.get(i) is not None))
    if len(files) <= 1:
        return [members]
    return [[i for i in members if demos.get(i) == f or (demos.get(i) is None and f == files[0])] for f in files]


class PopulationLauncher(Launcher):
    def __init__(self, engine: str = "local", n_workers: int | None = None, n_jobs: int | None = None,
                 max_members: int | None = None, ray: Any = None, submitit: Any = None) -> None:
        from introspective_dqn.config import ConfigError
        from introspective_dqn.engines import make_engine

        super().__init__()
        if n_workers is not None and n_workers < 1 or n_jobs is not None and n_jobs < 1:
            raise ConfigError(f"hydra.launcher.n_workers must be >= 1, got {n_workers if n_jobs is None else n_jobs}")
        self.n_workers = n_workers if n_workers is not None else n_jobs
        if max_members is not None and max_members < 1:
            raise ConfigError(f"hydra.launcher.max_members must be >= 1, got {max_members}")
        self.max_members = max_members
        self.engine = make_engine(engine, n_workers=self.n_workers, ray=_plain(ray), submitit=_plain(submitit))
        self.config: DictConfig | None = None
        self.task_function: TaskFunction | None = None
        self.hydra_context: HydraContext | None = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.hydra_context, self.task_function = config, hydra_context, task_function

    # ------------------------------------------------------------------ launch
    def launch(self, job_overrides, initial_job_idx: int) -> list[JobReturn]:
        from introspective_dqn.config import to_object
        from introspective_dqn.engines import Group

        setup_globals()
        assert self.config is not None and self.hydra_context is not None and self.task_function is not None
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        sweep_dir = Path(str(self.config.hydra.sweep.dir)).absolute()  # a Ray or SLURM worker's cwd is not ours
        sweep_dir.mkdir(parents=True, exist_ok=True)
        configs, groups, demo_files, sizes = [], {}, {}, {}
        for i, overrides in enumerate(job_overrides):
            idx = initial_job_idx + i
            sweep_config = self.hydra_context.config_loader.load_sweep_config(self.config, list(overrides))
            with open_dict(sweep_config):
                sweep_config.hydra.job.id = idx
                sweep_config.hydra.job.num = idx
            configs.append(sweep_config)
            try:
                cfg = to_object(_job_part(sweep_config))
                key, demo_files[i], sizes[i] = group_key(cfg), cfg.demos, cfg.population
            except Exception as e:  # a bad config: its own job reports the error the usual way
                log.debug(f"job #{idx} runs on its own: {e}")
                key = None
            groups.setdefault(key if key is not None else ("alone", i), []).append(i)
        groups = {(k, n, m): c for k, members in groups.items()
                  for n, g in enumerate(split_by_demos(members, demo_files))
                  for m, c in enumerate(split_by_size(g, sizes, self.max_members))}
        log.info(f"Launching {len(configs)} jobs as {len(groups)} populations")
        returns: list[JobReturn | None] = [None] * len(configs)
        pending: list[Group] = []
        for members in groups.values():
            group_dir = None
            if len(members) > 1:
                first, last = configs[members[0]].hydra.job.num, configs[members[-1]].hydra.job.num
                group_dir = str(sweep_dir / ".population" / f"jobs_{first}-{last}_{len(members)}")
            jobs = []
            for i in members:
                log.info(f"\t#{configs[i].hydra.job.num} : {' '.join(filter_overrides(job_overrides[i]))}")
                ret = run_job(hydra_context=self.hydra_context, task_function=_Prepare(group_dir),
                              config=configs[i], job_dir_key="hydra.sweep.dir", job_subdir_key="hydra.sweep.subdir")
                returns[i] = ret
                if ret.status == JobStatus.COMPLETED:
                    jobs.append((i, ret.return_value))
            configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
            if jobs:
                if group_dir is not None and len(jobs) == 1:
                    group_dir = None  # the others failed to start: the last one runs on its own
                pending.append(Group([i for i, _ in jobs], [job for _, job in jobs], group_dir))
        self._run(pending, returns)
        return returns  # type: ignore[return-value]

    def _run(self, groups, returns) -> None:
        """Train the groups on the engine and fill in their jobs' returns."""
        from introspective_dqn.runners.rundir import report

        objective = OmegaConf.select(self.config, "objective")

        def done(group, result) -> None:
            for k, (i, (cfg, out_dir)) in enumerate(zip(group.indices, group.jobs, strict=True)):
                ret = returns[i]
                if isinstance(result, BaseException):
                    ret.status, ret.return_value = JobStatus.FAILED, result
                else:
                    ret.status = JobStatus.COMPLETED
                    ret.return_value = float(result[k][objective]) if objective else result[k]
                    print(f"job #{ret.hydra_cfg.hydra.job.num}: {report(cfg, out_dir, result[k])}")

        self.engine.run(groups, done)


def _plain(node):
    """A launcher sub-config as plain dicts, its interpolations (``${hydra.sweep.dir}``) resolved."""
    return OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else node


def _job_part(sweep_config: DictConfig) -> DictConfig:
    """A sweep config without its ``hydra`` node, ``${hydra:...}`` resolved (what the job sees)."""
    HydraConfig.instance().set_config(sweep_config)
    job = copy.deepcopy(sweep_config)
    with open_dict(job):
        del job["hydra"]
    OmegaConf.resolve(job)
    return job


class _Prepare:
    """The task Hydra's ``run_job`` runs for each job: the job's config and run directory, checked
    and prepared (``resume`` / ``overwrite``), with no training yet."""

    def __init__(self, group_dir: str | None) -> None:
        self.group_dir = group_dir

    def __call__(self, dcfg: DictConfig):
        from introspective_dqn.config import to_object
        from introspective_dqn.runners.rundir import check_out_dir, prepare_run_dir

        cfg = to_object(dcfg)
        out_dir = HydraConfig.get().runtime.output_dir
        check_out_dir(out_dir)
        prepare_run_dir(cfg, out_dir, checkpoint_dir=self.group_dir)
        return cfg, out_dir
