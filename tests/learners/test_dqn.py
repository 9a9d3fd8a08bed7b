"""DQN from TorchRL parts: learning smoke test, embedding refresh on target sync, the CLI commands."""

import csv
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from introspective_dqn.config import ConfigError
from introspective_dqn.runners.checkpoint import load_checkpoint
from introspective_dqn.runners.dqn import train_dqn

try:
    from _resume import same
except ImportError:  # pragma: no cover - run from another rootdir
    from tests._resume import same

ROOT = Path(__file__).resolve().parents[2]
QUIET = ["logging.progress=false", "logging.tensorboard=false"]


def lengths(path):
    with open(path / "metrics.csv") as fh:
        return [int(r["length"]) for r in csv.DictReader(fh)]


@pytest.mark.parametrize("seed", [0, 1])
def test_short_dqn_run_improves_over_initial_return(tmp_path, cfg_factory, seed):
    """DQN learns CartPole in 4000 frames, whatever the seed: the episodes that end in the last
    1000 frames are on average at least twice as long as the first 20 (mostly random: ε anneals
    from 1) and at least 50 steps.  Every seed of 0-11 passes with a margin (77-189 steps there,
    2.6-9.5× the first 20 episodes' 18-30), so the two seeds here are not picked to pass; a
    learner that does not learn ends near 10 steps (an untrained network's greedy action) or at
    the random policy's ~22."""
    frames = 4000
    cfg = cfg_factory("agent=dqn", "qfunction=mlp", "shaping=none", f"train.frames={frames}",
                      "agent.learning_starts=500", "agent.train_frequency=4", "agent.batch_size=64",
                      "agent.exploration_fraction=0.25", "agent.target_update=100", "agent.lr=1e-3", f"seed={seed}",
                      *QUIET)
    train_dqn(cfg, str(tmp_path))
    with open(tmp_path / "metrics.csv") as fh:
        rows = [(int(r["env_steps"]), int(r["length"])) for r in csv.DictReader(fh)]
    first = sum(ln for _, ln in rows[:20]) / 20
    late = [ln for end, ln in rows if end > frames - 1000]
    assert len(rows) > 20 and late
    late_mean = sum(late) / len(late)
    assert late_mean >= 2 * first and late_mean >= 50, (first, late_mean)


def _trunk(state, prefix):
    """The trunk (embedding) weights of a DQNLoss state dict: ``{"0.weight": ..., "2.bias": ...}``."""
    head = f"{prefix}.module.0.module.0.module."
    return {k[len(head):]: v for k, v in state.items() if k.startswith(head)}


@pytest.mark.parametrize("frames,synced_last", [(1500, False), (1390, True)])
def test_embedding_snapshot_is_the_online_trunk_of_the_last_target_sync(tmp_path, cfg_factory, frames, synced_last):
    """With hard target updates the embedding snapshot is refreshed at every target sync, so at the end
    of a run it holds exactly the target network's trunk (copied from the online one at that sync),
    and the online trunk only if the run's last gradient step was a sync."""
    cfg = cfg_factory("agent=dqn", "qfunction=mlp", "shaping=introspective", "similarity=embedding",
                      f"train.frames={frames}", "agent.learning_starts=300", "agent.target_update=100",
                      "agent.train_frequency=10", *QUIET)
    res = train_dqn(cfg, str(tmp_path))
    assert res["n_updates"] > 20 and (res["n_updates"] % 10 == 0) == synced_last
    assert res["embedding_refreshes"] == res["n_updates"] // 10  # one sync every 100 / 10 updates
    parts = load_checkpoint(tmp_path)["parts"]
    snap = parts["shaping"]["embedding_snapshot"]
    net = parts["learner"]["loss_module"]
    target, online = _trunk(net, "target_value_network_params"), _trunk(net, "value_network_params")
    assert set(snap) == set(target) == set(online) and snap
    same(dict(snap), target, "snapshot vs target trunk")
    equal_online = all(torch.equal(snap[k], online[k]) for k in snap)
    assert equal_online == synced_last


def test_embedding_refresh_every_n_updates(tmp_path, cfg_factory):
    cfg = cfg_factory("agent=dqn", "qfunction=mlp", "shaping=introspective", "similarity=embedding",
                      "similarity.refresh_every=3", "train.frames=1500", "agent.learning_starts=300", *QUIET)
    res = train_dqn(cfg, str(tmp_path))
    assert res["embedding_refreshes"] == res["n_updates"] // 3


def test_the_torchrl_learner_is_one_member_per_process(tmp_path, cfg_factory):
    from introspective_dqn.runners import run_training

    with pytest.raises(ConfigError, match="agent.learner=stacked"):
        run_training(cfg_factory("agent=dqn", "agent.learner=torchrl", "population=2", *QUIET), str(tmp_path))
    assert not (tmp_path / "metrics.csv").exists()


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


def test_example_script_shapes_the_reward_and_fills_one_queue_row_per_env():
    """scripts/example_torchrl_shaping.py (loaded from its file, sys.path untouched): the collector
    runs its frames; each of its 2 sub-envs has its own queue row, filled by finished episodes only;
    a row's largest q is eq. 3's discounted return of a whole episode, (1 − γ^L) / (1 − γ) for
    an episode length L ≤ 200 (the StepCounter's cap); and the reward the loss reads is shaped."""
    import importlib.util
    import math

    spec = importlib.util.spec_from_file_location("example_torchrl_shaping", ROOT / "scripts" /
                                                  "example_torchrl_shaping.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    frames, gamma = 400, 0.99
    out = example.main(frames=frames, num_envs=2, gamma=gamma)
    assert out["steps"] == frames and out["episodes"] >= 2
    assert len(out["queue_size"]) == len(out["queue_q_max"]) == 2
    assert all(0 < n for n in out["queue_size"]) and sum(out["queue_size"]) <= frames
    for q in out["queue_q_max"]:
        length = math.log(1 - q * (1 - gamma)) / math.log(gamma)
        assert abs(length - round(length)) < 1e-3 and 1 <= round(length) <= 200, q
    assert out["mean_abs_F"] > 0 and out["mean_shaped_return"] != out["mean_return"]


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


# ------------------------------------------------------------------ checkpoint and resume
RESUME = ["agent=dqn", "qfunction=mlp", "shaping=introspective", "similarity=embedding", "agent.learning_starts=300",
          "agent.train_frequency=10", "agent.target_update=100", "agent.estimator=td_lambda", "seed=3", *QUIET]


def interrupted_dqn(cfg, out, batches):
    res = train_dqn(cfg, str(out), stop_after=batches)
    assert res["stopped_early"]
    return load_checkpoint(out)


def test_dqn_resume_continues_from_the_restored_buffer_optimizer_and_epsilon(tmp_path, cfg_factory):
    """Interrupt at 800 frames, resume and train 400 more frames (40 more gradient steps).

    The resumed run cannot be compared with an uninterrupted one: on resume a new Collector resets the
    env (gymnasium's vector env has no snapshot, so the in-flight episode restarts from a fresh start
    state) and the step held back for F is dropped, so the two trajectories, replay buffers and sampled
    batches differ from the resume on.  What is checked instead, each failing if the resume lost the part:
    Adam's step count and ε continue from the checkpoint's values; the buffer's transitions before the
    checkpoint are kept; two resumes of the same checkpoint give bitwise the same networks, Adam state
    and buffer after the 400 frames (every random stream is restored)."""
    run, twin = tmp_path / "run", tmp_path / "twin"
    first = interrupted_dqn(cfg_factory(*RESUME, "train.frames=2000"), run, batches=80)
    learner = first["parts"]["learner"]
    assert not first["finished"] and first["parts"]["loop"]["collected"] == 800
    assert learner["optim"]["state"] and float(learner["optim"]["state"][0]["step"]) == learner["n_updates"] == 51
    shutil.copytree(run, twin)
    for d in (run, twin):  # 40 more batches of the same 2000-frame run
        assert train_dqn(cfg_factory(*RESUME, "train.frames=2000"), str(d), stop_after=40)["stopped_early"]
    a, b = (load_checkpoint(d)["parts"]["learner"] for d in (run, twin))
    assert a["n_updates"] == 51 + 40 and float(a["optim"]["state"][0]["step"]) == 91
    eps0, eps = float(learner["exploration"]["eps"]), float(a["exploration"]["eps"])
    slope = (1.0 - 0.05) / int(0.5 * 2000)  # EGreedy anneals over exploration_fraction * frames
    assert eps0 < 1.0 and eps == pytest.approx(max(0.05, eps0 - 400 * slope), abs=1e-6)
    n_old = first["parts"]["learner"]["replay_buffer"]["_storage"]["_len"]
    old = learner["replay_buffer"]["_storage"]["_storage"]
    new = a["replay_buffer"]["_storage"]["_storage"]
    same({k: v[:n_old] for k, v in old.items()}, {k: v[:n_old] for k, v in new.items()}, "buffer")
    for key in ("loss_module", "optim", "replay_buffer", "exploration"):
        same(a[key], b[key], key)


def test_dqn_interrupted_run_resumes_to_completion(tmp_path, cfg_factory):
    first = interrupted_dqn(cfg_factory(*RESUME, "train.frames=1500", "train.checkpoint_every=250"),
                            tmp_path, batches=60)
    n_rows = len(lengths(tmp_path))
    res = train_dqn(cfg_factory(*RESUME, "train.frames=1500", "train.checkpoint_every=250"), str(tmp_path))
    assert not res["stopped_early"]
    final = load_checkpoint(tmp_path)
    assert final["finished"] and final["parts"]["loop"]["collected"] == 1500
    with open(tmp_path / "metrics.csv") as fh:
        episodes = [int(r["episode"]) for r in csv.DictReader(fh)]
    assert episodes == list(range(len(episodes))) and len(episodes) > n_rows  # none duplicated, none missing
    # the buffer continues the interrupted one: its transitions are untouched, then new ones follow
    old_rb, new_rb = (c["parts"]["learner"]["replay_buffer"]["_storage"] for c in (first, final))
    old, new = old_rb["_storage"], new_rb["_storage"]  # flat {"key.sub": tensor [capacity, ...]}
    # shaping.next_action=taken holds each batch's last step back until F is known; the resume drops the
    # step held at the checkpoint (its next action belongs to the abandoned in-flight episode)
    assert old_rb["_len"] == 599 and new_rb["_len"] == 1498
    same({k: v[:599] for k, v in old.items()}, {k: v[:599] for k, v in new.items()}, "buffer")
    ids = new["collector.traj_ids"][:1498]
    assert bool((ids[1:] >= ids[:-1]).all()), "trajectory ids restart after the resume"
    # a finished run is not run again
    assert train_dqn(cfg_factory(*RESUME, "train.frames=1500"), str(tmp_path)) == final["summary"]


@pytest.mark.parametrize("args,message", [
    (["agent=dqn", "qfunction=mlp", "agent.lr=1e30", "agent.max_grad_norm=null", "train.frames=2000",
      "agent.learning_starts=300"], "non-finite TD error"),
    (["agent=q_lambda", "qfunction=mlp", "qfunction.alpha=1e12", "qfunction.optimizer=sgd", "population=2", "train.episodes=30"],
     "non-finite TD error"),
    (["agent=dqn", "qfunction=mlp", "shaping=introspective", "demos=/nonexistent/demos.npz", "train.frames=500"],
     "does not exist"),
])
def test_neural_paths_stop_with_one_line(tmp_path, args, message):
    """The guards and input errors of the TorchRL learners reach the CLI as one line and exit 2 (they are
    raised from a second import of introspective_dqn.train, so the error classes must be shared)."""
    res = subprocess.run([sys.executable, "-m", "introspective_dqn.train", *args, "logging.progress=false",
                          f"hydra.run.dir={tmp_path}"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 2, res.stderr[-1500:]
    assert message in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "checkpoint.pt").exists()  # a diverged run is never checkpointed
