"""Population DQN: member k equals a single DQNLoss + Adam member, members never mix, own replay and streams."""

import copy

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.data import Categorical
from torchrl.modules import EGreedyModule, QValueModule

from introspective_dqn.config import DQNConfig
from introspective_dqn.learners.dqn import DQNLearner
from introspective_dqn.learners.dqn_population import PopulationDQNLearner, member_grad_norms
from introspective_dqn.qfunctions.mlp import MLPQ

OBS, A = 4, 2
#: max |Δθ| allowed between member k and its single-member DQNLoss twin after UPDATES updates
#: (measured on CPU float32, both impls: 0 for unclipped members, ≤ 6e-8 for a clipped one, whose
#: per-member norm sums in another order than clip_grad_norm_'s; docs/deviations.md "Neural populations")
ATOL = 1e-6
UPDATES = 50


def cfg(**kw):
    base = dict(batch_size=32, buffer_size=200, learning_starts=0, train_frequency=10, target_update=100,
                lr=1e-3, max_grad_norm=1.0, gamma=0.99)
    return DQNConfig(**{**base, **kw})


def nets(P, seed=0, hidden=(16, 12)):
    out = []
    for k in range(P):
        torch.manual_seed(seed + k)
        out.append(MLPQ(OBS, A, hidden))
    return out


def transitions(P, T, seed=0, reward_scale=None):
    """Random transitions ``[P, T]``; member k's rewards scaled by ``reward_scale[k]`` (so the members'
    gradient norms differ), some terminations and some truncations (done without terminated)."""
    g = torch.Generator().manual_seed(seed)
    scale = torch.ones(P) if reward_scale is None else torch.as_tensor(reward_scale, dtype=torch.float32)
    term = torch.rand(P, T, 1, generator=g) < 0.1
    trunc = (torch.rand(P, T, 1, generator=g) < 0.1) & ~term
    return TensorDict({
        "observation": torch.randn(P, T, OBS, generator=g),
        "action": torch.randint(0, A, (P, T), generator=g),
        "next": {"observation": torch.randn(P, T, OBS, generator=g),
                 "reward": torch.randn(P, T, 1, generator=g) * scale[:, None, None],
                 "terminated": term, "truncated": trunc, "done": term | trunc},
    }, batch_size=[P, T])


def single_member(a, model):
    """The project's one-member DQNLearner (DQNLoss, Adam, clip_grad_norm_, Hard/SoftUpdate) on a copy of ``model``."""
    m = copy.deepcopy(model)
    qnet = TensorDictSequential(TensorDictModule(m.trunk, in_keys=["observation"], out_keys=["embed"]),
                                TensorDictModule(m.head, in_keys=["embed"], out_keys=["action_value"]))
    actor = TensorDictSequential(qnet, QValueModule(spec=Categorical(A), action_value_key="action_value"))
    return DQNLearner(a, actor, Categorical(A, shape=(1,)), frames=1000, device=torch.device("cpu")), m


def assert_params(got: dict, want: dict, atol=ATOL):
    diff = max(float((got[k] - want[k]).abs().max()) for k in want)
    assert diff <= atol, f"max |Δθ| = {diff:.3g} > {atol}"
    return diff


@pytest.mark.parametrize("impl", ["bmm", "vmap"])
@pytest.mark.parametrize("kw", [{}, {"double_dqn": True}, {"tau": 0.3}], ids=["dqn", "double", "soft"])
def test_each_member_matches_a_single_dqnloss_member(impl, kw):
    """Member k after UPDATES updates on its own batches equals DQNLearner (TorchRL's DQNLoss + Adam +
    clip_grad_norm_ + target updater) fed the same batches from the same initial network. The members'
    rewards differ in scale so that clipping is active for some members and not for others; target syncs
    happen every 10 updates."""
    P, a = 3, cfg(lr=1e-2, **kw)  # a large step, so that double DQN's online argmax differs from the target's
    models = nets(P)
    pop = PopulationDQNLearner(a, models, A, frames=1000, seeds=[7, 8, 9], impl=impl)
    pop.extend(transitions(P, 150, reward_scale=[0.05, 1.0, 20.0]))
    refs = [single_member(a, m) for m in models]

    s = pop.sample()  # clipping must bind for some member and not for another
    grads = torch.autograd.grad(pop.loss(s).sum(), list(pop.params.parameters()))
    norms = member_grad_norms(grads)
    assert norms.min() < a.max_grad_norm < norms.max(), norms

    for _ in range(UPDATES):
        loss, sample, synced = pop.update()
        for k, (ref, _) in enumerate(refs):
            ref.rb.sample = lambda k=k, s=sample: s[k].clone()
            ref_loss, _, ref_synced = ref.update()
            assert ref_synced == synced
            assert abs(float(loss[k]) - ref_loss) <= 1e-4 * max(1.0, abs(ref_loss)), (k, float(loss[k]), ref_loss)
            # the (clipped) gradient member k took is DQNLoss's: not scaled by 1/P, not clipped by a shared norm
            grads = dict(zip(pop.member_state_dict(k), (p.grad[k] for p in pop.params.parameters()), strict=True))
            assert_params(grads, {n: p.grad for n, p in refs[k][1].named_parameters()})
    assert pop.n_updates == UPDATES and UPDATES // pop.sync_every >= 4
    for k, (_, m) in enumerate(refs):
        assert_params(pop.member_state_dict(k), {n: p.detach() for n, p in m.named_parameters()})
        tgt = refs[k][0].loss_module.target_value_network_params.flatten_keys(".")
        want = dict(zip(pop.member_state_dict(k, target=True), tgt.values(), strict=True))
        assert_params(pop.member_state_dict(k, target=True), want)


def test_loss_equals_dqnloss_per_member():
    """At fixed parameters the per-member loss is DQNLoss's on that member's rows (TD0, l2, mean)."""
    P, a = 3, cfg(double_dqn=True, lr=1e-2)
    models = nets(P, seed=3)
    pop = PopulationDQNLearner(a, models, A, frames=1000, seeds=[0, 1, 2])
    pop.extend(transitions(P, 64, seed=4))
    for _ in range(5):  # let target and online differ, so double DQN's argmax matters
        pop.update()
    sample = pop.sample()
    nxt = sample["next", "observation"]
    online_b = pop.q_values(pop.params.data, nxt).argmax(-1)
    assert bool((online_b != pop.q_values(pop.target, nxt).argmax(-1)).any())
    got = pop.loss(sample)
    for k in range(P):
        ref, m = single_member(a, models[k])
        m.load_state_dict(pop.member_state_dict(k))  # the loss module holds m's parameters
        target = ref.loss_module.target_value_network_params.flatten_keys(".")
        for dst, src in zip(target.values(), pop.member_state_dict(k, target=True).values(), strict=True):
            dst.data.copy_(src)
        want = float(ref.loss_module(sample[k].clone())["loss"].detach())
        assert abs(float(got[k].detach()) - want) <= 1e-5 * max(1.0, abs(want)), (k, float(got[k].detach()), want)


@pytest.mark.parametrize("impl", ["bmm", "vmap"])
def test_members_never_mix(impl):
    """Perturbing member 1's replay data changes member 1 only: members 0 and 2 end bitwise equal.
    Fails if the loss, the clipping (a global norm over the stacked tensors), the optimizer or the
    replay sampling let one member's batch reach another member."""
    P, a = 3, cfg()

    def run(bump):
        pop = PopulationDQNLearner(a, nets(P), A, frames=1000, seeds=[0, 1, 2], impl=impl)
        data = transitions(P, 120, reward_scale=[1.0, 1.0, 1.0])
        data["next", "reward"][1] *= bump
        pop.extend(data)
        for _ in range(20):
            pop.update()
        return [pop.member_state_dict(k) for k in range(P)]

    base, bumped = run(1.0), run(50.0)
    for k in (0, 2):
        for n in base[k]:
            assert torch.equal(base[k][n], bumped[k][n]), (k, n)
    assert any(not torch.equal(base[1][n], bumped[1][n]) for n in base[1])


def test_member_depends_on_its_own_seed_only():
    """Member with seed s in a population of 3 trains like a population of one with seed s on the same data."""
    a = cfg()
    models, data = nets(3, seed=10), transitions(3, 100, seed=2)
    big = PopulationDQNLearner(a, models, A, frames=1000, seeds=[5, 6, 7])
    one = PopulationDQNLearner(a, models[1:2], A, frames=1000, seeds=[6])
    big.extend(data)
    one.extend(data[1:2])
    for _ in range(20):
        _, s_big, _ = big.update()
        _, s_one, _ = one.update()
        assert torch.equal(s_big["observation"][1], s_one["observation"][0])
    assert_params(big.member_state_dict(1), one.member_state_dict(0))


def test_replay_rows_are_the_members_own_transitions():
    P, T, a = 4, 90, cfg(batch_size=64, buffer_size=60)
    pop = PopulationDQNLearner(a, nets(P), A, frames=1000, seeds=[0, 1, 2, 3])
    data = transitions(P, T)
    data["observation"][:] = torch.arange(P, dtype=torch.float32)[:, None, None] * 1000 + \
        torch.arange(T, dtype=torch.float32)[None, :, None]
    pop.extend(data[:, :50])
    pop.extend(data[:, 50])  # a single step [P]
    pop.extend(data[:, 51:])  # the ring wraps: slots hold steps 30..89
    assert len(pop.rb) == 60
    seen = [set() for _ in range(P)]
    for _ in range(20):
        s = pop.sample()
        obs = s["observation"][..., 0]
        owner, step = obs // 1000, obs % 1000
        assert torch.equal(owner, torch.arange(P, dtype=torch.float32)[:, None].expand_as(owner))
        assert bool((step >= 30).all())
        for k in range(P):
            seen[k] |= set(step[k].long().tolist())
        pop.n_updates += 1  # the replay stream's counter
    assert all(len(x) == 60 for x in seen)  # uniform over the member's 60 slots
    s = pop.sample()
    idx = s["observation"][..., 0] % 1000
    assert not torch.equal(idx[0], idx[1])  # the members' streams differ


def test_epsilon_schedule_and_per_member_draws():
    a = cfg(eps_start=1.0, eps_end=0.05, exploration_fraction=0.5)
    frames = 4000
    pop = PopulationDQNLearner(a, nets(2), A, frames=frames, seeds=[0, 1])
    egreedy = EGreedyModule(Categorical(A), eps_init=a.eps_start, eps_end=a.eps_end,
                            annealing_num_steps=max(1, int(a.exploration_fraction * frames)))
    for chunk in (1, 10, 500, 989, 500, 1000):
        pop.step_exploration(chunk)
        egreedy.step(chunk)
        assert abs(pop.epsilon - float(egreedy.eps)) < 1e-4, (pop.frames, pop.epsilon, float(egreedy.eps))
    assert pop.epsilon == a.eps_end

    pop = PopulationDQNLearner(cfg(eps_start=1.0, eps_end=1.0), nets(2), A, frames=frames, seeds=[0, 1])
    obs = torch.zeros(2, OBS)
    acts = torch.stack([pop.act(obs) for _ in range(400)])  # ε = 1: uniform, and the members' draws differ
    assert 0.4 < float(acts.float().mean()) < 0.6 and not torch.equal(acts[:, 0], acts[:, 1])

    pop = PopulationDQNLearner(cfg(eps_start=0.0, eps_end=0.0), nets(2), A, frames=frames, seeds=[0, 1])
    obs = torch.randn(2, OBS)
    greedy = pop.q_values(pop.params.data, obs[:, None]).squeeze(1).argmax(-1)
    assert torch.equal(pop.act(obs), greedy)


def test_state_dict_round_trip_continues_bitwise():
    a = cfg()
    pop = PopulationDQNLearner(a, nets(2), A, frames=1000, seeds=[0, 1])
    pop.extend(transitions(2, 80))
    for _ in range(5):
        pop.update()
    state = copy.deepcopy(pop.state_dict())
    for _ in range(7):
        pop.update()
    twin = PopulationDQNLearner(a, nets(2, seed=99), A, frames=1000, seeds=[0, 1])
    twin.load_state_dict(state)
    for _ in range(7):
        twin.update()
    for k in range(2):
        for target in (False, True):
            a_, b_ = pop.member_state_dict(k, target), twin.member_state_dict(k, target)
            assert all(torch.equal(a_[n], b_[n]) for n in a_)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="TD0"):
        PopulationDQNLearner(cfg(estimator="td_lambda"), nets(2), A, 1000, [0, 1])
    with pytest.raises(ValueError, match="seeds"):
        PopulationDQNLearner(cfg(), nets(2), A, 1000, [0])
    pop = PopulationDQNLearner(cfg(), nets(2), A, 1000, [0, 1])
    with pytest.raises(ValueError, match=r"\[P=2"):
        pop.extend(transitions(3, 5))
    with pytest.raises(ValueError, match="lack"):
        pop.extend(transitions(2, 5).exclude(("next", "terminated")))
    with pytest.raises(ValueError, match="impl"):
        PopulationDQNLearner(cfg(), nets(2), A, 1000, [0, 1], impl="jit")


def test_sample_time_shaping_is_the_loss_on_rewards_plus_f():
    """``shaping_fn`` (shaping.shape_at=sample): the loss of a sample equals the plain loss of the
    same sample whose rewards are r + F, F computed from the sample's own (s, a, s', terminated)."""
    P, a = 2, cfg()
    pop = PopulationDQNLearner(a, nets(P, seed=5), A, frames=1000, seeds=[0, 1])
    pop.extend(transitions(P, 64, seed=6))
    sample = pop.sample()
    seen = {}

    def f(obs, action, next_obs, terminated):
        seen["shapes"] = (obs.shape, action.shape, next_obs.shape, terminated.shape)
        return obs[..., 0] * 0.5 - next_obs[..., 1] * (~terminated)

    pop.shaping_fn = f
    shaped = pop.loss(sample)
    assert seen["shapes"] == ((P, a.batch_size, OBS), (P, a.batch_size), (P, a.batch_size, OBS), (P, a.batch_size))
    pop.shaping_fn = None
    moved = sample.clone()
    nxt = moved["next"]
    moved["next", "reward"] = nxt["reward"] + f(moved["observation"], moved["action"], nxt["observation"],
                                                nxt["terminated"].squeeze(-1)).unsqueeze(-1)
    assert torch.equal(shaped, pop.loss(moved))
    assert not torch.equal(shaped, pop.loss(sample))
