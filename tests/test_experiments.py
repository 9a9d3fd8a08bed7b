"""Experiment presets (conf/experiment/) and sweeps on the real Hydra launchers.

* Every preset composes, once per condition of its ``hydra.sweeper.params`` (the cartesian
  product the basic sweeper runs), and passes the schemas' range checks. A preset that names a
  config group option whose YAML does not exist (``conf/<group>/<option>.yaml``, e.g. after a
  rename) fails with the missing files named.
* Tiny 2-job sweeps through hydra-joblib-launcher, hydra-submitit-launcher (``submitit_local``:
  real subprocesses) and hydra-ray-launcher (a local Ray with 2 CPUs) each write one
  ``metrics.csv`` per job, and ``python -m introspective_dqn.analyze SWEEP_DIR`` summarises them.
  These fail (never skip) when a launcher does not work; they skip only when its package cannot
  be installed at all (see ``_require``).
"""

from __future__ import annotations

import copy
import csv
import itertools
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import OmegaConf, open_dict

from introspective_dqn.config import check_combination, register_configs, to_object

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
EXPERIMENTS = CONF / "experiment"
PRESETS = sorted(p.stem for p in EXPERIMENTS.glob("*.yaml"))
#: groups of the app (hydra/* options may come from plugins' ConfigStore entries)
APP_GROUPS = ("env", "agent", "qfunction", "shaping", "similarity", "experiment")
TINY = ["train.episodes=3", "population=2", "logging.tensorboard=false", "logging.progress=false"]

register_configs()


# ------------------------------------------------------------------------- helpers
def _defaults_refs(path: Path, group_dir: str, seen: set[Path] | None = None):
    """``(group, option)`` pairs a config file's defaults list names, recursively for the
    configs of conf/experiment/ it includes."""
    seen = set() if seen is None else seen
    if path in seen or not path.is_file():
        return
    seen.add(path)
    data = yaml.safe_load(path.read_text()) or {}
    for entry in data.get("defaults", []) or []:
        if isinstance(entry, str):
            if entry == "_self_":
                continue
            name = entry.lstrip("/")
            base = CONF if entry.startswith("/") else CONF / group_dir
            yield from _defaults_refs(base / f"{name}.yaml", str(Path(group_dir, name).parent), seen)
            continue
        for key, option in entry.items():
            key = key.removeprefix("override").strip()
            group = key.split("@")[0]
            group = group.lstrip("/") if group.startswith("/") else f"{group_dir}/{group}"
            yield group, str(option)
            if group.split("/")[0] == "experiment":
                yield from _defaults_refs(CONF / group / f"{option}.yaml", group, seen)


def _override_refs(overrides: list[str]):
    """``(group, option)`` pairs named by ``group=option`` overrides, and what those options name."""
    for o in overrides:
        key, _, value = o.partition("=")
        group = key.lstrip("+~")
        if group.split("/")[0] in APP_GROUPS and (CONF / group).is_dir():
            yield group, value
            yield from _defaults_refs(CONF / group / f"{value}.yaml", group)


def _missing(refs) -> list[str]:
    out = []
    for group, option in refs:
        if group.split("/")[0] in APP_GROUPS and not (CONF / group / f"{option}.yaml").is_file():
            out.append(f"conf/{group}/{option}.yaml")
    return sorted(set(out))


def _option_name(group: str, option: str) -> str | None:
    """The ``name`` an app group option sets (None for experiment/* and unknown files)."""
    path = CONF / group / f"{option}.yaml"
    if "/" in group or not path.is_file():
        return None
    data = yaml.safe_load(path.read_text()) or {}
    return data.get("name", (data.get(group) or {}).get("name"))


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        return compose("config", overrides=overrides, return_hydra_config=True)


def _conditions(cfg) -> list[list[str]]:
    """The override lists the basic sweeper makes of ``hydra.sweeper.params`` (cartesian product)."""
    params = OmegaConf.to_container(cfg.hydra.sweeper.params) or {}
    parser = OverridesParser.create()
    axes = []
    for key, value in params.items():
        (ov,) = parser.parse_overrides([f"{key}={value}"])
        k = ov.get_key_element()
        if ov.is_sweep_override():
            values = list(ov.sweep_string_iterator())
            if k == "seed":  # seeds change no composition: the first and the last stand for all
                values = sorted({values[0], values[-1]}, key=values.index)
            axes.append([f"{k}={v}" for v in values])
        else:
            axes.append([f"{k}={ov.get_value_element_as_str()}"])
    return [list(c) for c in itertools.product(*axes)]


def _resolve_job(cfg):
    """Resolve the job config the way a job sees it (``${hydra:...}`` included) and run the checks."""
    HydraConfig.instance().set_config(cfg)
    try:
        job = copy.deepcopy(cfg)
        with open_dict(job):
            del job["hydra"]
        OmegaConf.resolve(job)
        return to_object(job)
    finally:
        HydraConfig.instance().cfg = None  # leave no Hydra state to other tests


# ---------------------------------------------------------------- composition
@pytest.mark.parametrize("preset", PRESETS)
def test_preset_composes_for_every_condition(preset):
    refs = list(_defaults_refs(EXPERIMENTS / f"{preset}.yaml", "experiment"))
    missing_base = _missing(refs)
    if missing_base:
        pytest.fail(f"{preset}: names config files that do not exist: {', '.join(missing_base)}")
    base = ["+experiment=" + preset]
    cfg = _compose(base)
    tile = cfg.agent.name == "q_lambda" and cfg.qfunction.name == "tile"
    stacked = cfg.agent.name == "dqn" and cfg.agent.learner == "stacked"
    if tile or stacked:  # batchable presets batch their conditions' seeds with the population launcher
        assert cfg.hydra.launcher._target_.endswith("PopulationLauncher"), "batchable presets default to population"
    else:
        assert cfg.hydra.launcher._target_.endswith("JoblibLauncher"), "TorchRL one-member presets default to joblib"
        assert cfg.hydra.launcher.n_jobs == 2
    conditions = _conditions(cfg)
    assert len(conditions) >= 2, f"{preset}: hydra.sweeper.params must sweep at least 2 conditions"
    for cond in conditions:
        miss = _missing(_override_refs(cond))
        assert not miss, f"{preset} {' '.join(cond)}: names config files that do not exist: {', '.join(miss)}"
        job_cfg = _resolve_job(_compose(base + cond))
        check_combination(job_cfg)  # a preset's condition breaks no rule between config groups
        # each condition really selects what it names (and nothing the preset sets undoes it)
        for group, option in _override_refs(cond):
            want = _option_name(group, option)
            if want is not None:
                got = getattr(job_cfg, group).name
                assert got == want, f"{preset} {cond}: {group}.name is {got}, the condition selects {want}"
        if job_cfg.demos is not None:
            assert Path(job_cfg.demos).is_file(), f"{preset} {cond}: demos={job_cfg.demos} does not exist"
        # seeds come from population or from a seed sweep, never both (overlapping seeds)
        if any(c.startswith("seed=") for c in cond):
            assert job_cfg.population == 1, f"{preset}: a seed sweep needs population=1"


#: where a user reads a preset's name: the README, docs/, the scripts and benchmarks, the presets' headers
NAMING_FILES = [ROOT / "README.md", ROOT / "Makefile", *sorted((ROOT / "docs").glob("*.md")),
                *sorted((ROOT / "scripts").glob("*.*")), *sorted((ROOT / "benchmarks").glob("*.py")),
                *sorted(EXPERIMENTS.glob("*.yaml"))]
#: ``+experiment=NAME`` with a lower-case name (``NAME``, ``paper_cartpole_figN`` are placeholders)
PRESET_REF = re.compile(r"(?<![\w/])\+{0,2}experiment=([a-z0-9_]+)(?![\w/])")


def test_every_preset_named_anywhere_is_a_file_of_conf_experiment():
    """A renamed or deleted preset leaves no command behind that names it (and the list of presets,
    from conf/experiment/*.yaml, is not empty, so the parametrized tests cannot vanish)."""
    assert PRESETS, f"no presets in {EXPERIMENTS}"
    named = {(m, p.relative_to(ROOT).as_posix()) for p in NAMING_FILES if p.is_file()
             for m in PRESET_REF.findall(p.read_text(errors="replace"))}
    assert named, "no +experiment=NAME found: the pattern is stale"
    dangling = sorted(f"{where}: +experiment={name}" for name, where in named if name not in PRESETS)
    assert not dangling, "names a preset that conf/experiment/ does not have:\n" + "\n".join(dangling)


@pytest.mark.parametrize("preset", PRESETS)
def test_preset_is_global_documented_and_says_how_to_run_it(preset):
    """A preset sets top-level keys (``# @package _global_``: without it Hydra nests them under
    ``experiment.`` and they change nothing), shows its own command in its header, and has a row
    in the docs' table of presets."""
    text = (EXPERIMENTS / f"{preset}.yaml").read_text()
    assert text.splitlines()[0].strip() == "# @package _global_", f"{preset}: first line must be # @package _global_"
    assert f"python -m introspective_dqn.train -m +experiment={preset}" in text, f"{preset}: header lacks its command"
    row = re.compile(rf"^\|\s*`{re.escape(preset)}`\s*\|", re.M)
    docs = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    assert any(row.search(p.read_text()) for p in docs), f"{preset}: no | `{preset}` | row in README.md or docs/"


def _job(preset, *cond):
    return _resolve_job(_compose([f"+experiment={preset}", *cond]))


def test_paper_cartpole_settings():
    """Sec. 4.1: gamma 1, epsilon 0.05, alpha 1/16, lambda 0.25, 16 x 10 tiles, rho 0.2; 30 seeds."""
    cfg = _job("paper_cartpole_fig1", "shaping=introspective")
    a = cfg.agent
    assert (a.gamma, a.epsilon, a.alpha, a.lam) == (1.0, 0.05, 0.0625, 0.25)
    assert (cfg.qfunction.n_tilings, cfg.qfunction.bins) == (16, 10)
    assert cfg.shaping.rho == 0.2 and cfg.population == 30 and cfg.train.episodes == 1000
    assert _job("paper_cartpole_fig1", "shaping=none").shaping.name == "none"
    lams = {c.agent.lam for c in (_job("paper_cartpole_fig2", f"agent.lam={x}") for x in (0.4, 0.8))}
    assert lams == {0.4, 0.8}


def test_paper_fig3_conditions_pair_shaping_and_demos(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the demos path must not depend on the working directory
    plain = _job("paper_cartpole_fig3", "experiment/condition=plain")
    rlfd = _job("paper_cartpole_fig3", "experiment/condition=rlfd")
    intro = _job("paper_cartpole_fig3", "experiment/condition=introspective")
    assert (plain.shaping.name, plain.demos) == ("none", None)
    assert rlfd.shaping.name == "rlfd" and intro.shaping.name == "introspective"
    demos = ROOT / "data" / "demos" / "cartpole_10.npz"
    assert Path(rlfd.demos).resolve() == Path(intro.demos).resolve() == demos.resolve()
    shaping_yaml = lambda name: yaml.safe_load((CONF / "shaping" / f"{name}.yaml").read_text())  # noqa: E731
    assert rlfd.shaping.rho == shaping_yaml("rlfd")["rho"]  # the preset does not overwrite RLfD's rho
    assert intro.shaping.rho == 0.2


def test_demos_path_from_another_cwd_on_the_cli(tmp_path):
    res = subprocess.run([sys.executable, "-m", "introspective_dqn.train", "+experiment=paper_cartpole_fig3",
                          "experiment/condition=rlfd", "--cfg", "job", "--resolve"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    demos = yaml.safe_load(res.stdout)["demos"]
    assert Path(demos).resolve() == (ROOT / "data" / "demos" / "cartpole_10.npz").resolve()


def test_paper_mario_settings():
    assert not _missing([("env", "mario"), ("agent", "q_lambda_mario")]), "conf/env/mario.yaml or agent/q_lambda_mario.yaml"
    fig5 = [_job("paper_mario_fig5", f"experiment/condition={c}")
            for c in ("plain", "introspective_rho0.2", "introspective_rho1.0")]
    for cfg in fig5:
        a = cfg.agent
        assert cfg.env.name == "mario" and (a.alpha, a.gamma, a.epsilon, a.lam) == (0.001, 0.9, 0.05, 0.5)
        assert cfg.population == 30
    assert [c.shaping.name for c in fig5] == ["none", "introspective", "introspective"]
    assert [c.shaping.rho for c in fig5[1:]] == [0.2, 1.0]
    local = _job("paper_mario_fig5_local", "experiment/condition=plain")
    assert local.population < 30 and local.train.episodes < fig5[0].train.episodes
    rlfd = _job("paper_mario_fig6", "experiment/condition=rlfd")
    assert Path(rlfd.demos).resolve() == (ROOT / "data" / "demos" / "mario_1-1_20.npz").resolve()


READING_KEYS = ("agent.alpha", "qfunction.layout", "qfunction.init", "env.tile_low", "env.tile_high")


def _reading_values(cfg) -> dict:
    return {k: OmegaConf.select(OmegaConf.structured(cfg), k) for k in READING_KEYS}


def test_readings_compose_and_paper_literal_is_the_default():
    """Calibrating the baseline: its readings (conf/experiment/reading/) compose; paper_literal is today's
    defaults, key for key and for the whole job config, so choosing it changes no number."""
    default = _resolve_job(_compose([]))
    literal = _resolve_job(_compose(["+experiment/reading=paper_literal"]))
    assert literal == default
    calibrated = _resolve_job(_compose(["+experiment/reading=calibrated"]))
    want = yaml.safe_load((EXPERIMENTS / "reading" / "calibrated.yaml").read_text())
    got = _reading_values(calibrated)
    for key in READING_KEYS:
        assert got[key] == OmegaConf.select(OmegaConf.create(want), key), key
    assert got != _reading_values(default), "calibrated must differ from paper_literal in some key"
    # the reading touches nothing but its keys: the defaults with those keys replaced are calibrated
    expected = OmegaConf.structured(default)
    for key in READING_KEYS:
        OmegaConf.update(expected, key, got[key])
    assert OmegaConf.to_container(expected) == OmegaConf.to_container(OmegaConf.structured(calibrated))
    # a reading given after a paper preset wins over the preset's alpha (base/paper_cartpole pins 1/16)
    fig2 = _resolve_job(_compose(["+experiment=paper_cartpole_fig2", "+experiment/reading=calibrated",
                                  "shaping=none"]))
    assert _reading_values(fig2) == got
    assert (fig2.agent.gamma, fig2.agent.epsilon, fig2.population) == (1.0, 0.05, 30)


def test_tile_bounds_presets():
    default = _resolve_job(_compose([]))
    wide = _resolve_job(_compose(["+experiment/tile_bounds=wide"]))
    tight = _resolve_job(_compose(["+experiment/tile_bounds=tight"]))
    assert wide == default
    assert tight.env.tile_high == [2.4, 2.0, 0.2095, 2.5] and tight.env.tile_low == [-2.4, -2.0, -0.2095, -2.5]


# ------------------------------------------------------------------- launchers
def _require(module: str, package: str) -> None:
    """Skip only when the launcher's package cannot be installed at all; a missing install fails."""
    try:
        __import__(module)
    except ImportError as e:
        if os.environ.get("INTROSPECTIVE_NO_SWEEP_EXTRA"):  # e.g. a platform without wheels for it
            pytest.skip(f"{package} cannot be installed here: {os.environ['INTROSPECTIVE_NO_SWEEP_EXTRA']}")
        pytest.fail(f"{package} is not installed ({e}); install the sweep extra: pip install -e '.[sweep]'")


def _session_procs(sid: int, marker: str | None = None) -> list[int]:
    """Live processes of session ``sid`` (or whose command line contains ``marker``)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            stat = (d / "stat").read_text()
            fields = stat[stat.rindex(")") + 2:].split()
            if fields[0] == "Z":
                continue
            if int(fields[3]) == sid or (marker and marker in (d / "cmdline").read_text(errors="replace")):
                out.append(int(d.name))
        except (OSError, ValueError):
            continue
    return out


def _run_sweep(tmp_path: Path, overrides: list[str], marker: str | None = None, timeout: int = 240):
    """Run a multirun in its own session from another cwd; fail on leftover processes."""
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", HYDRA_FULL_ERROR="1")
    proc = subprocess.Popen([sys.executable, "-m", "introspective_dqn.train", "-m", *overrides],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        pytest.fail(f"sweep timed out after {timeout} s:\n{out[-4000:]}")
    left = []
    for _ in range(50):  # workers may take a moment to notice that the driver is gone
        left = _session_procs(proc.pid, marker)
        if not left:
            break
        time.sleep(0.2)
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    assert not left, f"processes left after the sweep: {left}"
    assert proc.returncode == 0, out[-6000:]
    return out


def _check_sweep(sweep: Path, n_jobs: int, shapings: set[str]):
    jobs = sorted(p for p in sweep.iterdir() if p.is_dir() and p.name.isdigit())
    assert len(jobs) == n_jobs, f"expected {n_jobs} job folders in {sweep}, got {[p.name for p in jobs]}"
    names = set()
    for job in jobs:
        with open(job / "metrics.csv") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == 2 * 3, f"{job}: population 2 x 3 episodes expected"
        assert {r["seed"] for r in rows} == {"0", "1"}
        names.add(OmegaConf.load(job / ".hydra" / "config.yaml").shaping.name)
    assert names == shapings, "each job a different shaping"
    res = subprocess.run([sys.executable, "-m", "introspective_dqn.analyze", str(sweep), "--ignore", "experiment"],
                         capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-4000:]
    with open(sweep / "analysis" / "summary.csv") as fh:
        summary = list(csv.DictReader(fh))
    assert len(summary) == n_jobs
    return jobs


def test_joblib_sweep(tmp_path):
    _require("hydra_plugins.hydra_joblib_launcher", "hydra-joblib-launcher")
    sweep = tmp_path / "sweep"
    out = _run_sweep(tmp_path, ["+experiment=paper_cartpole_fig1", "hydra/launcher=joblib2", *TINY,
                                f"hydra.sweep.dir={sweep}"])
    assert "Joblib.Parallel(n_jobs=2" in out, out[-3000:]
    jobs = _check_sweep(sweep, 2, {"none", "introspective"})
    hydra_cfg = OmegaConf.load(jobs[0] / ".hydra" / "hydra.yaml")
    assert hydra_cfg.hydra.launcher._target_.endswith("JoblibLauncher")


def test_submitit_local_sweep(tmp_path):
    _require("hydra_plugins.hydra_submitit_launcher", "hydra-submitit-launcher")
    sweep = tmp_path / "sweep"
    out = _run_sweep(tmp_path, ["+experiment=paper_cartpole_fig3", "hydra/launcher=submitit_local",
                                "experiment/condition=rlfd,introspective", "hydra.launcher.timeout_min=10",
                                *TINY, f"hydra.sweep.dir={sweep}"])
    assert "Submitit 'local' sweep" in out, out[-3000:]
    _check_sweep(sweep, 2, {"rlfd", "introspective"})
    # the jobs really ran as submitit subprocesses: one result pickle each
    assert len(list((sweep / ".submitit").glob("*/*_result.pkl"))) == 2


def test_ray_sweep(tmp_path):
    _require("hydra_plugins.hydra_ray_launcher", "hydra-ray-launcher")
    sweep = tmp_path / "sweep"
    # a short private temp dir: Ray's socket paths must stay under the AF_UNIX length limit, and
    # its processes carry this path on their command lines, which finds any left behind
    ray_tmp = tempfile.mkdtemp(prefix="ray", dir="/tmp")
    try:
        out = _run_sweep(tmp_path, [
            "+experiment=paper_cartpole_fig3", "hydra/launcher=ray", "experiment/condition=plain,introspective",
            "hydra.launcher.ray.init.address=local", "+hydra.launcher.ray.init.num_cpus=2",
            "+hydra.launcher.ray.init.include_dashboard=false", f"+hydra.launcher.ray.init._temp_dir={ray_tmp}",
            "+hydra.launcher.ray.remote.max_retries=0", *TINY, f"hydra.sweep.dir={sweep}"],
            marker=ray_tmp, timeout=300)
    finally:
        subprocess.run(["rm", "-rf", ray_tmp], check=False)
    assert "Ray Launcher is launching 2 jobs" in out, out[-3000:]
    assert "(_run_job pid=" in out  # the jobs ran in Ray workers
    _check_sweep(sweep, 2, {"none", "introspective"})
