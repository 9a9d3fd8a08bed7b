"""Self-imitation (Oh et al. 2018) from the introspective queue: the tile Q(λ) step and the stacked
DQN loss by hand, their member contracts, the runs that use them (``shaping=none`` with a queue,
a resume, a population) and the configs that cannot."""

import copy
import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from introspective_dqn.config import ConfigError, DQNConfig
from introspective_dqn.core import rng
from introspective_dqn.core.queue import ExperienceQueue
from introspective_dqn.learners.dqn_population import PopulationDQNLearner
from introspective_dqn.learners.q_lambda import WatkinsQLambda
from introspective_dqn.qfunctions.mlp import MLPQ
from introspective_dqn.qfunctions.tile import LinearQ, OneHotCoder
from introspective_dqn.runners import run_training, stacked_dqn
from introspective_dqn.runners.checkpoint import load_checkpoint
from introspective_dqn.runners.q_lambda_numba import numba_unsupported, uses_numba

ROOT = Path(__file__).resolve().parents[2]
QUIET = ["logging.progress=false", "logging.tensorboard=false"]


def rows(path):
    with open(Path(path) / "metrics.csv") as fh:
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(fh)]


# ------------------------------------------------------------------ tile Q(λ)
def grid_learner(P=1, alpha=0.5, sil_weight=0.4, seeds=None, normalize_alpha=True):
    """Two integer features in 0..2 (one-hot: n_active = 2, 6 features), 2 actions, random weights."""
    q = LinearQ(OneHotCoder([0, 0], [2, 2]), n_actions=2, population=P)
    q.weight.data.copy_(torch.linspace(-1.0, 1.0, 12).view(1, 6, 2))  # the same in every member
    seeds = torch.arange(P) + 3 if seeds is None else torch.as_tensor(seeds)
    return WatkinsQLambda(q, 1.0, 0.5, alpha, 0.0, seeds, trace_threshold=0.0, max_trace_len=8,
                          normalize_alpha=normalize_alpha, sil_weight=sil_weight)


def filled_queue(P=1, q_values=((5.0, 4.0, 3.0),), empty=()):
    """Each member's queue holds the states (i, 2 − i) with action i % 2 and the given q, in order."""
    n = len(q_values[0])
    queue = ExperienceQueue(capacity=8, obs_dim=2, population=P)
    obs = torch.tensor([[float(i), float(2 - i)] for i in range(n)]).expand(P, n, 2)
    action = (torch.arange(n) % 2).expand(P, n)
    mask = torch.ones(P, n, dtype=torch.bool)
    for p in empty:
        mask[p] = False
    queue.insert(obs.contiguous(), action.contiguous(), torch.tensor(q_values).expand(P, n).contiguous(), mask)
    return queue


def drawn(agent, queue, t, member=0):
    """The slot member ``member`` draws at step ``t``, recomputed from the stream by hand."""
    u = float(rng.uniform(rng.purpose_keys(agent.keys, rng.Purpose.SELF_IMITATION), t, 1)[member, 0])
    j = min(int(u * int(queue.size[member])), int(queue.size[member]) - 1)
    return int(torch.nonzero(queue.valid[member])[j, 0])


def test_tile_step_equals_the_hand_computed_one():
    agent, queue = grid_learner(), filled_queue(q_values=((50.0, 40.0, 30.0),))
    w0 = agent.qfn.weight.detach().clone()
    t = 11
    slot = drawn(agent, queue, t)
    s, a, R = queue.obs[0, slot], int(queue.action[0, slot]), float(queue.q[0, slot])
    feats = [int(s[0]), 3 + int(s[1])]  # one-hot: dimension i owns features 3i .. 3i + 2
    q_sa = float(w0[0, feats[0], a] + w0[0, feats[1], a])
    gap = agent.self_imitate(queue, t)
    assert float(gap[0]) == pytest.approx(R - q_sa)
    want = w0.clone()
    for f in feats:  # α · w_sil / n_active · max(R − Q, 0) on each active weight of a
        want[0, f, a] += 0.5 * 0.4 / 2 * (R - q_sa)
    torch.testing.assert_close(agent.qfn.weight, want, rtol=0, atol=1e-6)
    # Q(s, a) itself moved by α · w_sil · (R − Q), and no other weight moved
    assert float(agent.qfn.weight[0, feats, a].sum()) == pytest.approx(q_sa + 0.5 * 0.4 * (R - q_sa), abs=1e-5)
    changed = (agent.qfn.weight != w0).nonzero().tolist()
    assert sorted(changed) == sorted([0, f, a] for f in feats)


def test_without_normalize_alpha_every_active_weight_moves_by_alpha_w_gap():
    agent, queue = grid_learner(normalize_alpha=False), filled_queue(q_values=((50.0, 40.0, 30.0),))
    w0 = agent.qfn.weight.detach().clone()
    gap = float(agent.self_imitate(queue, 2)[0])
    moved = agent.qfn.weight - w0
    assert sorted(moved[moved != 0].tolist()) == pytest.approx([0.5 * 0.4 * gap] * 2)


def test_draws_are_uniform_over_the_valid_entries():
    agent, queue = grid_learner(), filled_queue(q_values=((5.0, 4.0, 3.0, 2.0, 1.0),))
    u = rng.uniform(agent.sil_keys, torch.arange(4000), 1)  # member 0's stream over 4000 steps
    slots = queue.draw(u.view(1, -1))[0]
    assert bool(queue.valid[0, slots].all())
    counts = torch.bincount(slots, minlength=queue.capacity)[queue.valid[0]]
    assert counts.sum() == 4000 and bool((counts > 650).all())  # 800 each expected
    assert [drawn(agent, queue, t) for t in range(20)] == [int(queue.draw(u[t:t + 1].view(1, 1))) for t in range(20)]


def test_no_change_where_the_return_is_below_q():
    agent, queue = grid_learner(), filled_queue(q_values=((-50.0, -40.0, -30.0),))
    w0 = agent.qfn.weight.detach().clone()
    for t in range(10):
        assert float(agent.self_imitate(queue, t)[0]) == 0.0
    assert torch.equal(agent.qfn.weight, w0)


def test_members_with_empty_queues_or_skipped_steps_do_not_move():
    agent, queue = grid_learner(P=3), filled_queue(P=3, q_values=((50.0, 40.0, 30.0),), empty=(1,))
    w0 = agent.qfn.weight.detach().clone()
    gap = agent.self_imitate(queue, 4, skip=torch.tensor([False, False, True]))
    assert gap[0] > 0 and gap[1] == 0 and gap[2] == 0
    assert not torch.equal(agent.qfn.weight[0], w0[0])
    assert torch.equal(agent.qfn.weight[1:], w0[1:])


def test_member_k_with_its_own_weight_equals_its_one_member_learner():
    weights = torch.tensor([0.0, 0.4, 0.8], dtype=torch.float64)
    alphas = torch.tensor([0.5, 0.25, 0.1], dtype=torch.float64)
    q_values = ((50.0, 40.0, 30.0),)
    pop = grid_learner(P=3, alpha=alphas, sil_weight=weights, seeds=[3, 4, 5])
    queue = filled_queue(P=3, q_values=q_values)
    w0 = pop.qfn.weight.detach().clone()
    for t in range(6):
        pop.self_imitate(queue, t)
    assert torch.equal(pop.qfn.weight[0], w0[0])  # weight 0: untouched
    for k in (1, 2):
        one = grid_learner(P=1, alpha=float(alphas[k]), sil_weight=float(weights[k]), seeds=[3 + k])
        one_queue = filled_queue(P=1, q_values=q_values)
        for t in range(6):
            one.self_imitate(one_queue, t)
        assert torch.equal(pop.qfn.weight[k], one.qfn.weight[0]), k
    assert pop.per_member("sil_weight").tolist() == weights.tolist()


def _td_steps(agent, n=6):
    """n TD updates on a fixed toy trajectory; returns the δs."""
    P = agent.qfn.weight.shape[0]
    out = []
    for t in range(n):
        s = torch.tensor([[float(t % 3), float((t + 1) % 3)]]).expand(P, 2)
        s2 = torch.tensor([[float((t + 1) % 3), float(t % 3)]]).expand(P, 2)
        q_next = agent.qfn.values(agent.qfn.features(s2))
        out.append(agent.update(agent.qfn.features(s), torch.full((P,), t % 2), torch.ones(P), q_next,
                                torch.zeros(P, dtype=torch.bool), torch.tensor([t == 3] * P)))
    return torch.stack(out)


def test_update_runs_the_step_after_td_and_weight_zero_changes_nothing():
    queue = filled_queue(q_values=((50.0, 40.0, 30.0),))
    plain, off, on = grid_learner(sil_weight=0.0), grid_learner(sil_weight=0.0), grid_learner()
    off.set_sil_queue(queue)
    on.set_sil_queue(queue)
    d_plain, d_off = _td_steps(plain), _td_steps(off)
    _td_steps(on)
    assert torch.equal(d_plain, d_off) and torch.equal(plain.qfn.weight, off.qfn.weight)
    assert not torch.equal(plain.qfn.weight, on.qfn.weight)
    # by hand: TD update, then the SIL step at the same t, step by step
    ref = grid_learner()
    for t in range(6):
        s = torch.tensor([[float(t % 3), float((t + 1) % 3)]])
        s2 = torch.tensor([[float((t + 1) % 3), float(t % 3)]])
        q_next = ref.qfn.values(ref.qfn.features(s2))
        ref.update(ref.qfn.features(s), torch.tensor([t % 2]), torch.ones(1), q_next, torch.zeros(1, dtype=torch.bool),
                   torch.tensor([t == 3]))
        ref.self_imitate(queue, t)
    assert torch.equal(ref.qfn.weight, on.qfn.weight)
    assert "sil_keys" not in on.state_dict()  # derived from the seeds: checkpoints keep their layout


def test_bad_weight_and_queue_are_refused():
    with pytest.raises(ValueError, match="sil_weight"):
        grid_learner(sil_weight=-0.1)
    with pytest.raises(ValueError, match="2 members"):
        grid_learner(P=1).set_sil_queue(filled_queue(P=2, q_values=((1.0, 2.0, 3.0),)))


# ------------------------------------------------------------------ stacked DQN
def dqn_learner(P=2, seeds=None, sil_weight=0.5, hidden=(8,)):
    a = DQNConfig(batch_size=6, buffer_size=64, learning_starts=0, sil_weight=sil_weight)
    seeds = list(range(10, 10 + P)) if seeds is None else seeds
    nets = []
    for s in seeds:
        torch.manual_seed(s)
        nets.append(MLPQ(2, 2, hidden))
    return PopulationDQNLearner(a, nets, 2, frames=100, seeds=seeds), nets


def test_dqn_sil_loss_equals_the_formula_and_its_gradient_autograds():
    learner, nets = dqn_learner()
    queue = filled_queue(P=2, q_values=((5.0, -4.0, 3.0),), empty=())
    learner.n_updates = 7
    loss = learner.sil_loss(queue)
    keys = rng.purpose_keys(rng.member_keys(torch.tensor([10, 11])), rng.Purpose.SELF_IMITATION)
    u = rng.uniform(keys, 7, 6)
    for k in range(2):
        size = int(queue.size[k])
        slots = torch.nonzero(queue.valid[k])[:, 0][(u[k] * size).long().clamp(max=size - 1)]
        net = copy.deepcopy(nets[k])
        pred = net(queue.obs[k, slots]).gather(-1, queue.action[k, slots][:, None])[:, 0]
        want = (0.5 * (queue.q[k, slots] - pred).clamp(min=0) ** 2).mean()
        assert float(loss[k].detach()) == pytest.approx(float(want), rel=1e-6)
        want.backward()
        grads = torch.autograd.grad(loss[k], list(learner.params.values(True, True)), retain_graph=True)
        by_name = dict(zip(learner.params.keys(True, True), grads, strict=True))
        for name, p in net.named_parameters():
            torch.testing.assert_close(by_name[tuple(name.split("."))][k], p.grad, rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(by_name[tuple(name.split("."))][1 - k], torch.zeros_like(p.grad))


def test_dqn_empty_queue_member_has_no_sil_loss_and_members_keep_their_streams():
    learner, _ = dqn_learner(P=2)
    queue = filled_queue(P=2, q_values=((50.0, 40.0, 30.0),), empty=(0,))
    loss = learner.sil_loss(queue)
    assert float(loss[0]) == 0.0 and float(loss[1]) > 0.0
    one, _ = dqn_learner(P=1, seeds=[11])
    one_queue = filled_queue(P=1, q_values=((50.0, 40.0, 30.0),))
    assert torch.equal(one.sil_loss(one_queue)[0], loss[1])


def _fill_replay(learner, P, T=20):
    from tensordict import TensorDict

    g = torch.Generator().manual_seed(0)
    obs = torch.rand(P, T, 2, generator=g)
    learner.extend(TensorDict({"observation": obs, "action": torch.randint(0, 2, (P, T), generator=g),
                               "next": {"observation": torch.rand(P, T, 2, generator=g),
                                        "reward": torch.ones(P, T, 1),
                                        "terminated": torch.zeros(P, T, 1, dtype=torch.bool)}}, [P, T]))


def test_dqn_update_adds_the_weighted_sil_loss_and_weight_zero_is_bitwise_off():
    queue = filled_queue(P=2, q_values=((50.0, 40.0, 30.0),))
    plain, _ = dqn_learner(sil_weight=0.0)
    off, _ = dqn_learner(sil_weight=0.0)
    on, _ = dqn_learner(sil_weight=0.5)
    for lr in (plain, off, on):
        _fill_replay(lr, 2)
    off.sil_queue = on.sil_queue = queue
    for _ in range(3):
        lp, lo = plain.update()[0], off.update()[0]
        on.update()
    assert torch.equal(lp, lo) and off.last_sil_loss is None
    for x, y in zip(plain.params.values(True, True), off.params.values(True, True), strict=True):
        assert torch.equal(x, y)
    assert on.last_sil_loss is not None and bool((on.last_sil_loss > 0).all())
    # the gradient of one step is ∇(L_TD + w · L_SIL): against autograd of the two losses
    ref, _ = dqn_learner(sil_weight=0.5)
    _fill_replay(ref, 2)
    ref.sil_queue = queue
    sample = ref.sample()
    total = (ref.loss(sample) + 0.5 * ref.sil_loss(queue)).sum()
    want = torch.autograd.grad(total, list(ref.params.values(True, True)))
    ref.optim.zero_grad(set_to_none=True)
    ref.update()
    got = [p.grad for p in ref.params.values(True, True)]
    for g, w in zip(got, want, strict=True):
        clip = (10.0 / (torch.stack([w.flatten(1).norm(dim=1) for w in want]).norm(dim=0) + 1e-6)).clamp(max=1.0)
        torch.testing.assert_close(g, w * clip.view((-1,) + (1,) * (w.dim() - 1)), rtol=1e-5, atol=1e-7)


# ------------------------------------------------------------------ runs
def test_train_cli_without_shaping_fills_the_queue_and_writes_rows(tmp_path):
    out = tmp_path / "run"
    subprocess.run([sys.executable, "-m", "introspective_dqn.train", "shaping=none", "agent.sil_weight=0.1",
                    "train.episodes=5", "logging.tensorboard=false", "logging.progress=false",
                    f"hydra.run.dir={out}"], cwd=ROOT, check=True, capture_output=True)
    assert len(rows(out)) == 5
    queue = load_checkpoint(str(out))["parts"]["queue"]
    assert int(queue["size"][0]) > 0 and float(queue["q"].max()) > 5


def test_tile_population_members_equal_their_one_member_runs_and_resume_exactly(tmp_path, cfg_factory):
    args = ["shaping=none", "agent.sil_weight=0.5", "train.episodes=15", "agent.backend=auto", *QUIET,
            "logging.log_every=50"]
    cfg = cfg_factory(*args, "seed=7", "population=3")
    assert not uses_numba(cfg)
    run_training(cfg, str(tmp_path / "pop"))  # members retire at different steps: the batch shrinks
    pop = rows(tmp_path / "pop")
    run_training(cfg_factory(*args, "seed=7", "population=3", "train.compact=false"), str(tmp_path / "full"))
    assert rows(tmp_path / "full") == pop
    run_training(cfg_factory(*args, "seed=9", "population=1"), str(tmp_path / "one"))
    assert [dict(r, member="0", seed="9") for r in pop if r["member"] == "2"] == rows(tmp_path / "one")
    plain = cfg_factory(*args[:1], "agent.sil_weight=0.0", *args[2:], "seed=7", "population=3")
    run_training(plain, str(tmp_path / "plain"))
    assert rows(tmp_path / "plain") != pop  # self-imitation changes the run
    # a stopped run resumes bit for bit
    assert run_training(cfg, str(tmp_path / "run"), stop_after=150)["stopped_early"]
    run_training(cfg, str(tmp_path / "run"))
    assert rows(tmp_path / "run") == pop


DQN = ["agent=dqn", "qfunction=mlp", "shaping=none", "agent.sil_weight=0.1", "agent.total_frames=1200",
       "agent.learning_starts=300", "agent.batch_size=32", "agent.buffer_size=600", "agent.target_update=100",
       "agent.lr=1e-3", *QUIET]


def test_dqn_population_without_shaping_fills_the_queues_and_member_k_is_its_own_run(tmp_path, cfg_factory):
    cfg = cfg_factory(*DQN, "seed=4", "population=2", "train.checkpoint_every=600")
    assert stacked_dqn(cfg)
    run_training(cfg, str(tmp_path / "pop"))
    got = rows(tmp_path / "pop")
    assert {r["member"] for r in got} == {"0", "1"}
    queue = load_checkpoint(str(tmp_path / "pop"))["parts"]["shaping"]["queue"]
    assert bool((queue["size"] > 0).all())
    run_training(cfg_factory(*DQN, "seed=5", "population=1"), str(tmp_path / "one"))
    assert [dict(r, member="0", seed="5") for r in got if r["member"] == "1"] == rows(tmp_path / "one")


def test_configs_self_imitation_does_not_cover(tmp_path, cfg_factory):
    assert stacked_dqn(cfg_factory("agent=dqn", "qfunction=mlp", "agent.sil_weight=0.1"))  # auto at P=1
    assert not stacked_dqn(cfg_factory("agent=dqn", "qfunction=mlp"))
    with pytest.raises(ConfigError, match="agent.sil_weight"):
        run_training(cfg_factory("agent=dqn", "qfunction=mlp", "agent.learner=torchrl", "agent.sil_weight=0.1"),
                     str(tmp_path / "a"))
    with pytest.raises(ConfigError, match="agent.sil_weight"):
        run_training(cfg_factory("agent=q_lambda", "qfunction=mlp", "agent.sil_weight=0.1"), str(tmp_path / "b"))
    with pytest.raises(ConfigError, match="agent.sil_weight"):
        run_training(cfg_factory("shaping=rlfd", "demos=data/demos/cartpole_10.npz", "agent.backend=torch",
                                 "agent.sil_weight=0.1"), str(tmp_path / "c"))
    numba_cfg = cfg_factory("shaping=none", "agent.sil_weight=0.1", "agent.backend=numba")
    assert "agent.sil_weight" in numba_unsupported(numba_cfg) and "\n" not in numba_unsupported(numba_cfg)
    with pytest.raises(ConfigError, match="agent.sil_weight"):
        uses_numba(numba_cfg)
    assert not uses_numba(cfg_factory("shaping=none", "agent.sil_weight=0.1"))  # auto: the torch loop
    with pytest.raises(ConfigError, match="agent.sil_weight"):
        cfg_factory("agent.sil_weight=-1")
    assert np.isclose(cfg_factory().agent.sil_weight, 0.0)


def test_shaping_none_builds_a_queue_only_for_self_imitation(cfg_factory):
    from introspective_dqn.factories import make_shaping

    assert make_shaping(cfg_factory("shaping=none"), 4, 2, 1.0, torch.device("cpu")) == (None, None, None)
    cfg = cfg_factory("shaping=none", "agent.sil_weight=0.1", "shaping.capacity=50",
                      "demos=data/demos/cartpole_10.npz")
    potential, queue, recorder = make_shaping(cfg, 4, 2, 1.0, torch.device("cpu"))
    assert potential is None and queue.capacity == 50 and recorder.queue is queue
    assert int(queue.size[0]) == 50 and float(queue.fraction_from_demos()[0]) == 1.0  # §3.3: demos seed it
    from introspective_dqn.config import check_combination

    with pytest.raises(ConfigError, match="demos="):  # demos with nothing to seed: refused before any part is built
        check_combination(cfg_factory("shaping=none", "demos=data/demos/cartpole_10.npz"))
