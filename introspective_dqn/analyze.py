"""Analyse Hydra sweeps of training runs: tidy table, summary statistics, learning curves.

Usage::

    python -m introspective_dqn.analyze SWEEP_DIR [SWEEP_DIR ...] [--baseline KEY=VALUE[,...]]
        [--out DIR] [--metric return|length|shaped_return] [--threshold X] [--block 100]
        [--last 100] [--ignore KEY ...] [--keep-constant] [--x episodes|env_steps|both]
        [--figure NAME] [--episodes N]

``--episodes N`` keeps each run's first N episodes only, so that conditions run for different
numbers of episodes are summarised (final window, AUC, blocks, curves) at one budget.

Input (the training code's contract): each job directory holds ``metrics.csv`` (one row
per finished episode per population member: ``member, seed, episode, env_steps, return,
length`` [, ``wall_time``, ``shaped_return``, ...]) and ``.hydra/overrides.yaml``. A
SWEEP_DIR may be a Hydra multirun folder (``0/``, ``1/``, ...), a single run folder, or
any folder tree: every ``metrics.csv`` whose folder has ``.hydra/overrides.yaml`` is a job.

Conditions. A job's condition label (the ``condition`` column, the machine key) is its
override list without the seed-like keys (``seed``, ``population``, ``hydra.*``,
``device``, ``logging.*`` and every ``--ignore`` pattern; fnmatch globs such as
``train.*`` are allowed) and without the overrides that every job of all the SWEEP_DIRs
given together shares (e.g. ``env=cartpole`` or ``+experiment=NAME`` in
``-m env=cartpole shaping=none,introspective``; listed once in ``summary.md``;
``--keep-constant`` keeps them; when all jobs form one condition nothing is dropped).
The rest is joined with commas in override order, e.g. ``shaping=introspective,agent.lam=0.4``
(leading ``+``/``++`` are dropped from keys; no remaining override gives ``default``). Jobs
whose labels have the same set of overrides are pooled. An independent run is a unique
``(condition, seed)``, where ``seed`` is the member's own seed from ``metrics.csv``; a job
with population P gives P runs. If two jobs produce the same ``(condition, seed)`` only the
first (in path order) is kept, with a warning.

Names. Legends and summary tables show a readable ``name`` per condition (the tidy and
summary tables keep ``condition`` as well; :func:`display_name`): ``shaping=none`` ->
``Q(λ)`` (``DQN`` on the DQN path), ``shaping=introspective`` -> ``introspective``,
``shaping=rlfd`` -> ``RLfD``, each ``+ N demos`` when the job had demonstrations (N
counted in the file), ``agent.lam=0.4`` -> ``λ = 0.4``, ``similarity=embedding`` ->
``embedding similarity``; ``experiment/condition=X`` (and ``experiment/path=X``) stand for
what ``conf/experiment/condition/X.yaml`` sets, and the demos that a preset sets come from
the job's ``.hydra/config.yaml``; e.g. the paper's Fig. 3 sweep is named ``Q(λ)``,
``RLfD + 10 demos``, ``introspective + 10 demos``. Unknown keys stay ``key=value``.

Baseline. ``--baseline key=value[,key=value]`` picks the condition whose overrides include
all the given pairs (any order; pairs shared by every job may be given too), so
``--baseline shaping=none`` finds ``env=mario,shaping=none`` when ``env`` varies. Matching
no condition, or several, is an error that lists them. Without ``--baseline``: the unique
condition with ``shaping=none`` or ``experiment/condition=plain``, else the first label
alphabetically.

Truncation. Runs of a condition can end after different numbers of episodes (e.g. an
env-step budget). Per condition, every run is cut to the smallest episode count among its
seeds; a comparison with the baseline is made on ``min(n_condition, n_baseline)``
episodes. Differences are reported as warnings and as ``episodes_min``/``episodes_max``.
``tidy.csv`` holds the untruncated data; the env-step curves use it too (interpolated
onto the env-step range covered by all seeds).

Statistics (see :mod:`introspective_dqn.analysis.stats` for formulas and citations):

* final performance = mean over the last ``--last`` (100) episodes of each seed; mean over
  seeds with a 95 % percentile-bootstrap CI, and the IQM over seeds;
* AUC = mean over all (compared) episodes of each seed (= whole-run mean return);
* episodes-to-threshold (``--threshold``): per seed, episodes until the trailing
  100-episode mean reaches the threshold; median over seeds (``inf`` when most seeds never
  reach it) and the fraction of seeds that reach it;
* versus the baseline: difference of means of final performance and of AUC with stratified
  bootstrap CIs, Cohen's d, Welch p-values on the per-seed whole-run means and on the last
  100-episode block, the probability of improvement, and the fraction of 100-episode blocks
  whose Welch test gives p < 0.05 (the paper's "t-test ... every hundredth step").

Outputs (in ``--out``, default ``FIRST_SWEEP_DIR/analysis``; nothing is written elsewhere):
``tidy.csv`` (+ ``tidy.parquet`` if pyarrow is installed), ``summary.csv``, ``summary.md``,
``curves_<name>_episodes.{png,pdf}`` and ``curves_<name>_env_steps.{png,pdf}``, one pair
per SWEEP_DIR (or one named ``--figure``). A figure's title names the study
(:func:`figure_title`): the ``--figure`` name, else the preset (``+experiment=NAME``) that all
of its jobs were run with, else its conditions' names.

Bad input ends the CLI with one ``analyze: error: ...`` line on stderr and exit code 2.

This module is the public face of :mod:`introspective_dqn.analysis`, where each part has its
module: ``sweep`` (loading), ``conditions`` (labels and names), ``summary`` (the statistics
against the baseline), ``report`` (the curves, the titles, the command line), ``stats`` and
``plots``.
"""

from __future__ import annotations

import sys

from introspective_dqn.analysis.conditions import (
    DEFAULT_IGNORE,
    condition_label,
    constant_overrides,
    display_name,
)
from introspective_dqn.analysis.errors import AnalysisError, AnalysisWarning
from introspective_dqn.analysis.report import figure_title, main, plot_curves
from introspective_dqn.analysis.summary import (
    choose_baseline,
    first_episodes,
    run_matrix,
    summarize,
    summary_markdown,
    truncate_common,
)
from introspective_dqn.analysis.sweep import (
    METRICS,
    OPTIONAL_COLUMNS,
    REQUIRED_COLUMNS,
    find_jobs,
    load_sweep,
    read_metrics,
    read_overrides,
)

__all__ = [
    "AnalysisError",
    "AnalysisWarning",
    "DEFAULT_IGNORE",
    "METRICS",
    "OPTIONAL_COLUMNS",
    "REQUIRED_COLUMNS",
    "choose_baseline",
    "condition_label",
    "constant_overrides",
    "display_name",
    "figure_title",
    "find_jobs",
    "first_episodes",
    "load_sweep",
    "main",
    "plot_curves",
    "read_metrics",
    "read_overrides",
    "run_matrix",
    "summarize",
    "summary_markdown",
    "truncate_common",
]

if __name__ == "__main__":
    sys.exit(main())
