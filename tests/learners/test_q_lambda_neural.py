"""Neural Watkins Q(λ): the trace update by hand, member independence, the CLI."""

import copy
import subprocess
import sys
from pathlib import Path

import torch

from introspective_dqn.learners.q_lambda_neural import NeuralWatkinsQLambda
from introspective_dqn.qfunctions.mlp import MLPQ

ROOT = Path(__file__).resolve().parents[2]


def nets(P, seed=0):
    out = []
    for k in range(P):
        torch.manual_seed(seed + k)
        out.append(MLPQ(2, 2, [3]))
    return out


def test_trace_update_matches_hand_computation():
    g, lam, alpha = 0.9, 0.8, 0.1
    ref = copy.deepcopy(nets(1)[0])
    agent = NeuralWatkinsQLambda(nets(1), g, lam, alpha, 0.0, [0])
    steps = [  # obs, action, reward, next obs, term, cut, shaping
        (torch.tensor([0.3, -0.2]), 1, 1.0, torch.tensor([0.1, 0.4]), False, False, 0.25),
        (torch.tensor([0.1, 0.4]), 0, 0.5, torch.tensor([-0.3, 0.2]), False, True, -0.1),
        (torch.tensor([-0.3, 0.2]), 1, 2.0, torch.tensor([0.0, 0.0]), True, False, 0.0),
    ]
    e = {n: torch.zeros_like(p) for n, p in ref.named_parameters()}
    for obs, a, r, nobs, term, cut, f in steps:
        # by hand: δ = r + F + γ(1-term) max Q(s') - Q(s,a); e = γλe + ∇Q(s,a); θ += αδe; cut → e = 0
        with torch.no_grad():
            qn = 0.0 if term else float(ref(nobs).max())
        ref.zero_grad()
        qsa = ref(obs)[a]
        qsa.backward()
        delta = r + f + g * qn - float(qsa.detach())
        with torch.no_grad():
            for n, p in ref.named_parameters():
                e[n] = g * lam * e[n] + p.grad
                p.add_(alpha * delta * e[n])
                if cut:
                    e[n].zero_()
        d = agent.update(obs[None], torch.tensor([a]), torch.tensor([r]),
                         agent.q_values(nobs[None]).amax(-1), torch.tensor([term]), torch.tensor([cut]),
                         torch.tensor([f]))
        torch.testing.assert_close(float(d[0]), delta, atol=1e-5, rtol=1e-5)
        for n, p in ref.named_parameters():
            torch.testing.assert_close(agent.params[n][0], p.detach(), atol=1e-6, rtol=1e-5)
            torch.testing.assert_close(agent.traces[n][0], e[n], atol=1e-6, rtol=1e-5)


def test_adam_step_matches_torch_adam():
    """optimizer="adam": e as by hand, then torch.optim.Adam on the gradient g = -δe of each step."""
    g, lam, alpha = 0.9, 0.8, 0.01
    ref = copy.deepcopy(nets(1)[0])
    opt = torch.optim.Adam(ref.parameters(), lr=alpha)
    agent = NeuralWatkinsQLambda(nets(1), g, lam, alpha, 0.0, [0], optimizer="adam")
    e = {n: torch.zeros_like(p) for n, p in ref.named_parameters()}
    torch.manual_seed(3)
    for i in range(6):
        obs, nobs, a, r = torch.randn(2), torch.randn(2), i % 2, float(torch.rand(()))
        term, cut = i == 5, i == 2
        with torch.no_grad():
            qn = 0.0 if term else float(ref(nobs).max())
        ref.zero_grad()
        qsa = ref(obs)[a]
        qsa.backward()
        delta = r + g * qn - float(qsa.detach())
        with torch.no_grad():
            for n, p in ref.named_parameters():
                e[n] = g * lam * e[n] + p.grad
                p.grad = -delta * e[n]
        opt.step()
        if cut:
            e = {n: torch.zeros_like(v) for n, v in e.items()}
        d = agent.update(obs[None], torch.tensor([a]), torch.tensor([r]), agent.q_values(nobs[None]).amax(-1),
                         torch.tensor([term]), torch.tensor([cut]))
        torch.testing.assert_close(float(d[0]), delta, atol=1e-5, rtol=1e-5)
        for n, p in ref.named_parameters():
            torch.testing.assert_close(agent.params[n][0], p.detach(), atol=1e-6, rtol=1e-5)


def test_members_stay_independent():
    def run(obs1_scale, optimizer):
        agent = NeuralWatkinsQLambda(nets(2), 0.99, 0.9, 0.05, 0.1, [0, 1], optimizer=optimizer)
        torch.manual_seed(5)
        for _ in range(5):
            obs = torch.randn(2, 2)
            obs[1] *= obs1_scale  # member 1's data differs between the two runs
            nobs = torch.randn(2, 2)
            agent.update(obs, torch.tensor([0, 1]), torch.tensor([1.0, 3.0 * obs1_scale]),
                         agent.q_values(nobs).amax(-1), torch.tensor([False, False]),
                         torch.tensor([False, obs1_scale > 1]))
        return agent.params

    for optimizer in NeuralWatkinsQLambda.OPTIMIZERS:
        a, b = run(1.0, optimizer), run(7.0, optimizer)
        for k in a:
            torch.testing.assert_close(a[k][0], b[k][0], rtol=0, atol=0)
            assert not torch.allclose(a[k][1], b[k][1])


def test_cli_neural_q_lambda(tmp_path):
    out = tmp_path / "ql"
    res = subprocess.run([sys.executable, "-m", "introspective_dqn.train", "env=cartpole", "agent=q_lambda",
                          "qfunction=mlp", "shaping=introspective", "train.episodes=3", "population=2",
                          "logging.progress=false", f"hydra.run.dir={out}"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    rows = (out / "metrics.csv").read_text().splitlines()
    from introspective_dqn.runners.monitor import METRIC_COLUMNS

    assert rows[0].split(",") == list(METRIC_COLUMNS)
    assert len(rows) == 1 + 2 * 3


def test_resume_continues_from_the_checkpoint(tmp_path, cfg_factory, monkeypatch):
    import csv
    import shutil

    from introspective_dqn.runners.checkpoint import load_checkpoint
    from introspective_dqn.runners.q_lambda_neural import train_q_lambda_neural

    try:
        from _resume import same
    except ImportError:  # pragma: no cover
        from tests._resume import same

    run, copy_dir = tmp_path / "run", tmp_path / "copy"
    args = ["agent=q_lambda", "qfunction=mlp", "shaping=introspective", "similarity=embedding",
            "similarity.refresh_every=50", "population=2", "train.episodes=null", "train.checkpoint_every=100",
            "logging.progress=false", "logging.tensorboard=false"]
    assert train_q_lambda_neural(cfg_factory(*args, "train.frames=600"), str(run), stop_after=250)["stopped_early"]
    first = load_checkpoint(run)
    assert not first["finished"] and first["parts"]["agent"]["t"] == 250
    # resuming with nothing left to run restores every tensor and checkpoints it again unchanged
    shutil.copytree(run, copy_dir)
    train_q_lambda_neural(cfg_factory(*args, "train.frames=250"), str(copy_dir))
    again = load_checkpoint(copy_dir)
    same(first["parts"]["agent"], again["parts"]["agent"], "agent")
    for key in ("queue", "embedding_snapshot", "embedding_refreshes"):
        same(first["parts"]["shaping"][key], again["parts"]["shaping"][key], key)
    # resuming to the end continues the run
    res = train_q_lambda_neural(cfg_factory(*args, "train.frames=600"), str(run))
    final = load_checkpoint(run)
    assert not res["stopped_early"] and final["finished"] and final["parts"]["agent"]["t"] == 600
    with open(run / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    for m in ("0", "1"):
        eps = [int(r["episode"]) for r in rows if r["member"] == m]
        assert eps == list(range(len(eps))) and len(eps) > 5  # none duplicated, none missing


def test_default_neural_q_lambda_learns_cartpole(tmp_path, cfg_factory):
    """The README's `agent=q_lambda qfunction=mlp` with its defaults (Adam) beats a random policy (~22 steps)
    on CartPole within 4000 steps per member; with plain SGD (the old default) all four members stay at the
    initial network's constant action (~9.6 steps; docs/deviations.md, "Neural Q(λ)")."""
    import pandas as pd

    from introspective_dqn.runners.q_lambda_neural import train_q_lambda_neural

    cfg = cfg_factory("agent=q_lambda", "qfunction=mlp", "shaping=none", "population=4", "seed=2000",
                      "train.episodes=null", "train.frames=4000", "logging.progress=false", "logging.tensorboard=false")
    assert cfg.qfunction.optimizer == "adam" and cfg.agent.gamma == 1.0  # the defaults under test
    train_q_lambda_neural(cfg, str(tmp_path))
    m = pd.read_csv(tmp_path / "metrics.csv")
    first, last = m.groupby("member").head(20).length.mean(), m.groupby("member").tail(20).length.mean()
    assert first < 12 and last > 22 + 5, (first, last)  # measured: 9.6 -> 33.0
