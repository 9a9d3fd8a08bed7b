"""IntrospectiveShaping transform in plain TorchRL rollouts / collectors."""

import copy
import io
import warnings

import pytest
import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import GymEnv, RewardSum, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs
from torchrl.modules import MLP, EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss

from introspective_dqn.core.potential import QueuePotential
from introspective_dqn.core.queue import ExperienceQueue
from introspective_dqn.core.returns import monte_carlo_returns
from introspective_dqn.core.shaping import IntrospectionRecorder, shaping_reward
from introspective_dqn.core.similarity import GaussianSimilarity
from introspective_dqn.envs.torchrl_env import make_torchrl_env
from introspective_dqn.transforms import IntrospectiveShaping, TakenShapingStream, taken_shaping

SIGMA = torch.tensor([0.48, 0.6, 0.0419, 0.7])
GAMMA = 0.9


def build(num_envs=2, max_steps=12, next_action="taken", q_fn=None, prefill=True, seed=0):
    torch.manual_seed(seed)
    q = ExperienceQueue(200, 4, num_envs)
    if prefill:  # non-zero potentials from the first step
        q.insert(torch.randn(num_envs, 50, 4) * 0.05, torch.randint(0, 2, (num_envs, 50)), torch.rand(num_envs, 50) * 10)
    rec = IntrospectionRecorder(q, GAMMA, max_steps)
    pot = QueuePotential(q, GaussianSimilarity(sigma=SIGMA), rho=0.5)
    tr = IntrospectiveShaping.from_parts(pot, rec, GAMMA, 2, next_action=next_action, q_fn=q_fn)
    env = TransformedEnv(make_torchrl_env(num_envs=num_envs, max_steps=max_steps, seed=seed), tr)
    return env, q, pot


def test_phi_is_the_queue_potential_and_terminal_truncation_handled():
    env, q, pot = build(num_envs=2, max_steps=20)
    td = env.rollout(120, break_when_any_done=False)
    phi = td["next", "phi"][..., 0]
    term = td["next", "terminated"][..., 0]
    trunc = td["next", "truncated"][..., 0]
    assert term.any() and trunc.any()
    f = taken_shaping(td, GAMMA)[..., 0]  # [2, T-1]
    # by hand from the logged Φ: a' = the next action taken, Φ(terminal) = 0, truncation uses phi_next
    T = phi.shape[1]
    for k in range(2):
        for t in range(T - 1):
            if term[k, t]:
                nxt = torch.zeros(())
            elif trunc[k, t]:
                nxt = td["next", "phi_next"][k, t, 0]
                assert nxt != 0
            else:
                nxt = phi[k, t + 1]
            want = shaping_reward(phi[k, t:t + 1], nxt.reshape(1), GAMMA, term[k, t:t + 1])
            torch.testing.assert_close(f[k, t:t + 1], want)
        assert torch.all(td["next", "phi_next"][k][~trunc[k]] == 0)
    torch.testing.assert_close(f[term[:, :-1]], -phi[:, :-1][term[:, :-1]])


def test_phi_matches_a_fresh_potential_within_first_episode():
    env, q, pot = build(num_envs=1, max_steps=50)
    snap = ExperienceQueue(200, 4, 1)
    snap.load_state_dict(q.state_dict())
    ref = QueuePotential(snap, GaussianSimilarity(sigma=SIGMA), rho=0.5)
    td = env.rollout(100, break_when_any_done=True)  # one episode: the queue is unchanged until its end
    want = ref.phi(td["observation"].reshape(1, -1, 4), td["action"].reshape(1, -1))
    torch.testing.assert_close(td["next", "phi"].reshape(1, -1), want)
    assert int(q.size) > 50  # the finished episode was offered to the queue


def test_greedy_mode_writes_exact_f_per_transition():
    qf = lambda obs: torch.stack([obs[..., 0], -obs[..., 0]], -1)  # noqa: E731 - a fixed "Q" for â
    env, q, pot = build(num_envs=2, max_steps=12, next_action="greedy", q_fn=qf)
    td = env.rollout(40, break_when_any_done=False)
    phi, phi_next = td["next", "phi"], td["next", "phi_next"]
    term = td["next", "terminated"]
    torch.testing.assert_close(td["next", "shaping"], shaping_reward(phi, phi_next, GAMMA, term))
    torch.testing.assert_close(td["next", "shaped_reward"], td["next", "reward"] + td["next", "shaping"])
    assert (phi_next[term] == 0).all() and (phi_next[~term] != 0).any()


def test_collector_stream_equals_one_long_rollout_and_queue_gets_mc_returns():
    env, q, _ = build(num_envs=1, max_steps=30, prefill=False)
    col = Collector(env, None, frames_per_batch=7, total_frames=140)  # batches cut episodes
    stream = TakenShapingStream(GAMMA)
    batches, done_parts = [], []
    for b in col:
        batches.append(b.clone())
        done_parts.append(stream.push(b))
    col.shutdown()
    import tensordict

    full = tensordict.cat(batches, dim=-1)
    got = tensordict.cat(done_parts, dim=-1)
    torch.testing.assert_close(got["next", "shaping"], taken_shaping(full, GAMMA))
    assert got.shape[-1] == full.shape[-1] - 1
    # every finished episode's MC returns went into the queue, across batch boundaries
    done = full["next", "done"].reshape(-1)
    rew = full["next", "reward"].reshape(-1)
    ends = torch.nonzero(done).flatten().tolist()
    start, qs = 0, []
    for e in ends:
        qs.append(monte_carlo_returns(rew[start:e + 1][None], GAMMA)[0])
        start = e + 1
    want = torch.sort(torch.cat(qs), descending=True).values[:200]
    have = torch.sort(q.entries(0)[2], descending=True).values
    torch.testing.assert_close(have, want)


def test_bad_next_action_rejected():
    with pytest.raises(ValueError, match="next_action"):
        build(next_action="sometimes")


@pytest.mark.parametrize("next_action", ["taken", "greedy"])
@pytest.mark.parametrize("num_envs,frames_per_batch", [(1, 10), (3, 7)])
def test_batch_postproc_equals_the_per_step_transform(next_action, num_envs, frames_per_batch):
    """BatchIntrospectiveShaping as a Collector postproc gives the per-step transform's Φ, F and queue."""
    import tensordict

    from introspective_dqn.transforms import BatchIntrospectiveShaping

    qf = (lambda obs: torch.stack([obs[..., 0], -obs[..., 0]], -1)) if next_action == "greedy" else None  # noqa: E731
    runs = {}
    for mode in ("step", "batch"):
        env, q, pot = build(num_envs=num_envs, max_steps=9, next_action=next_action, q_fn=qf, seed=5)
        post = None
        if mode == "batch":
            env = make_torchrl_env(num_envs=num_envs, max_steps=9, seed=5)
            rec = IntrospectionRecorder(q, GAMMA, 9)
            post = BatchIntrospectiveShaping(pot, rec, GAMMA, 2, next_action=next_action, q_fn=qf)
        torch.manual_seed(11)  # the same random actions in both runs
        col = Collector(env, None, frames_per_batch=frames_per_batch * num_envs, total_frames=30 * frames_per_batch
                        * num_envs, postproc=post)
        batches = [b.clone() for b in col]  # many episode ends, some batches with two
        col.shutdown()
        runs[mode] = (tensordict.cat(batches, dim=-1), q)
    (a, qa), (b, qb) = runs["step"], runs["batch"]
    torch.testing.assert_close(a["action"], b["action"], rtol=0, atol=0)
    keys = [("next", "phi"), ("next", "phi_next")] + ([("next", "shaping")] if next_action == "greedy" else [])
    for key in keys:
        # float32 rounding of the log-domain GEMM: one query per step against a padded batch
        torch.testing.assert_close(a[key], b[key], rtol=1e-5, atol=1e-5)
    assert (a["next", "phi"] != 0).any()
    for name in ("obs", "action", "q", "valid", "stamp"):
        torch.testing.assert_close(getattr(qa, name), getattr(qb, name), rtol=0, atol=0)


# ---------------------------------------------------------------------------------------------
# The TorchRL user's transform: IntrospectiveShaping(capacity=..., rho=..., gamma=...)
# ---------------------------------------------------------------------------------------------
@pytest.fixture(autouse=True)
def _seeded_torch():
    """Random actions, ε draws and network weights come from torch's global generator: each test
    starts it from the same seed, so what a test sees does not depend on which tests ran before."""
    torch.manual_seed(0)


def cartpole(*transforms, seed=0):
    env = TransformedEnv(GymEnv("CartPole-v1"))
    for t in transforms:
        env.append_transform(t)
    env.set_seed(seed)
    return env


def dqn_policy(env, eps=0.5):
    actor = QValueActor(MLP(in_features=4, out_features=2, num_cells=[16]), in_keys=["observation"],
                        spec=env.action_spec)
    return actor, TensorDictSequential(actor, EGreedyModule(env.action_spec, eps_init=eps, eps_end=eps))


def test_the_env_specs_give_dims_batch_and_sigma_and_the_repr_shows_the_settings():
    sh = IntrospectiveShaping(capacity=300, rho=0.2, gamma=0.99)
    assert "sigma='from the specs'" in repr(sh)  # not built before it is appended
    env = cartpole(StepCounter(max_steps=30), sh)
    d = sh._dims
    assert (d["obs_dim"], d["n_actions"], tuple(d["batch_size"])) == (4, 2, ())
    assert (sh.queue.capacity, sh.queue.obs_dim, sh.queue.population) == (300, 4, 1)
    # a tenth of the spec's range where bounded (x: ±4.8, θ: ±0.4189), 1 where unbounded (velocities)
    torch.testing.assert_close(sh.sigma, torch.tensor([0.96, 1.0, 0.0837758, 1.0]))
    assert sh.rho == 0.2 and sh.potential.rho == 0.2 and sh.recorder.gamma == 0.99 and sh.gamma == 0.99
    r = repr(sh)
    for part in ("capacity=300", "rho=0.2", "gamma=0.99", "mode='max_product'", "next_action='greedy'",
                 "obs_dim=4", "n_actions=2", "batch_size=[]", "sigma=[0.96, 1, 0.08378, 1]", "queue=[0/300]"):
        assert part in r, (part, r)
    check_env_specs(env)
    sh.rho = 0.5  # schedules set it on the potential
    assert sh.potential.rho == 0.5


@pytest.mark.parametrize("kwargs,match", [
    ({"capacity": 0}, "capacity"), ({"rho": -1.0}, "rho"), ({"gamma": 1.5}, "gamma"),
    ({"mode": "closest"}, "mode"), ({"next_action": "sometimes"}, "next_action"), ({"sigma": [0.0]}, "sigma"),
    ({"obs_dim": 0}, "obs_dim"),
])
def test_bad_arguments_fail_at_construction_naming_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        IntrospectiveShaping(**kwargs)


@pytest.mark.parametrize("env_id,kwargs,match", [
    ("CartPole-v1", {"obs_dim": 3}, "obs_dim=3"),
    ("MountainCar-v0", {"n_actions": 2}, "n_actions=2"),  # 3-action MountainCar: no longer silent
    ("CartPole-v1", {"sigma": [0.5, 0.5, 0.5]}, "sigma"),
    ("CartPole-v1", {"obs_key": "pixels"}, "obs_key"),
    ("CartPole-v1", {"reward_key": "bonus"}, "reward_key"),
])
def test_mismatches_fail_when_appended_in_one_line_naming_the_argument(env_id, kwargs, match):
    env = TransformedEnv(GymEnv(env_id))
    with pytest.raises(ValueError, match=match) as err:
        env.append_transform(IntrospectiveShaping(**kwargs))
    assert "\n" not in str(err.value)


def test_shaped_reward_is_a_reward_that_reward_sum_and_losses_see():
    sh = IntrospectiveShaping(capacity=500, gamma=0.99)
    env = cartpole(StepCounter(max_steps=40), sh, RewardSum(in_keys=["reward", "shaped_reward"]))
    assert env.reward_keys == ["reward", "shaped_reward"]
    assert "shaped_reward" in env.full_reward_spec.keys()
    td = env.rollout(150, break_when_any_done=False)
    nxt = td["next"]
    torch.testing.assert_close(nxt["shaped_reward"], nxt["reward"] + nxt["shaping"])
    done = nxt["done"].squeeze(-1)
    # RewardSum on the shaped reward: its episode sums; the env's return stays the env's (+1 a step)
    assert torch.equal(nxt["episode_reward"][done], nxt["step_count"][done].float())
    starts = torch.cat([torch.tensor([0]), torch.nonzero(done).squeeze(1)[:-1] + 1])
    for s, e in zip(starts.tolist(), torch.nonzero(done).squeeze(1).tolist(), strict=True):
        torch.testing.assert_close(nxt["episode_shaped_reward"][e], nxt["shaped_reward"][s:e + 1].sum(0))
    assert (nxt["episode_shaped_reward"][done] != nxt["episode_reward"][done]).any()


def test_attach_loss_reads_the_shaped_reward_and_misuse_fails_loudly():
    sh = IntrospectiveShaping(capacity=500, gamma=0.99)
    env = cartpole(StepCounter(max_steps=40), sh)
    actor, explore = dqn_policy(env)
    loss = DQNLoss(actor, delay_value=True)
    loss.make_value_estimator(gamma=0.9)
    with pytest.raises(ValueError, match="gamma=0.99 but the loss discounts with 0.9"):
        sh.attach_loss(loss)
    loss.make_value_estimator(gamma=0.99)
    sh.attach_loss(loss)
    assert loss.tensor_keys.reward == "shaped_reward"
    batch = env.rollout(60, explore, break_when_any_done=False)
    loss(batch)["loss"].backward()
    loss.set_keys(reward="reward")  # back on the unshaped reward: no longer silent
    with pytest.raises(ValueError, match="reads the reward 'reward', not the shaped 'shaped_reward'"):
        loss(batch)
    with pytest.raises(ValueError, match="must be a TorchRL loss"):
        sh.attach_loss(torch.nn.Linear(2, 2))


def test_taken_mode_streams_f_and_an_unpushed_stream_fails_loudly():
    sh = IntrospectiveShaping(capacity=500, gamma=0.99, next_action="taken")
    sh.unpushed_warning_frames = 40
    env = cartpole(StepCounter(max_steps=25), sh)
    assert env.reward_keys == ["reward"]  # F needs the next step: the env has no shaped reward
    actor, explore = dqn_policy(env)
    loss = DQNLoss(actor, delay_value=True)
    loss.make_value_estimator(gamma=0.99)
    sh.attach_loss(loss)
    col = Collector(env, explore, frames_per_batch=30, total_frames=90)
    it = iter(col)
    with pytest.warns(UserWarning, match=r"no stream pushed.*shaping\.stream\(\)"):
        first = next(it)
        next(it)
    with pytest.raises(ValueError, match=r"stream = shaping\.stream\(\)"):  # the loss's batch skipped it
        loss(first)
    stream = sh.stream()
    parts = [stream.push(first.clone()), stream.push(next(it))]
    col.shutdown()
    last = stream.flush()  # the held-back step reaches the buffer too
    assert last is not None and last.shape[-1] == 1 and stream.flush() is None
    import tensordict as tdm

    got = tdm.cat([*parts, last], dim=-1)
    assert got.shape[-1] == 60
    loss(got)  # streamed batches carry ("next", "shaped_reward")
    torch.testing.assert_close(got["next", "shaping"][:-1], taken_shaping(got, 0.99))
    with pytest.raises(ValueError, match="next_action='greedy' writes F in the env"):
        IntrospectiveShaping().stream()


def _queue_state(sh):
    return {n: getattr(sh.queue, n).clone() for n in ("obs", "action", "q", "valid", "stamp", "size", "next_stamp")}


def test_a_later_step_counter_truncation_is_seen_wherever_the_transform_sits():
    runs = {}
    for order in ("counter_first", "counter_after", "collector_max_frames"):
        torch.manual_seed(0)
        sh = IntrospectiveShaping(capacity=5000, gamma=0.99, next_action="taken")
        ts = {"counter_first": [StepCounter(max_steps=10), sh], "counter_after": [sh, StepCounter(max_steps=10)],
              "collector_max_frames": [sh]}[order]
        env = cartpole(*ts)
        col = Collector(env, None, frames_per_batch=50, total_frames=200,
                        max_frames_per_traj=10 if order == "collector_max_frames" else -1)
        batches = [b.clone() for b in col]
        col.shutdown()
        runs[order] = (_queue_state(sh), tdm_cat(batches))
    ref_q, ref = runs["counter_first"]
    assert int(ref_q["size"]) == 200  # every step reached the queue (20 truncated episodes)
    for order in ("counter_after", "collector_max_frames"):
        q, td = runs[order]
        for name, t in ref_q.items():
            assert torch.equal(q[name], t), (order, name)
        torch.testing.assert_close(td["next", "phi_next"], ref["next", "phi_next"])  # Φ(s', â) at truncations
        boot = td["next", "phi_next"] != 0
        assert boot.sum() >= 10 and not (boot & ~td["next", "truncated"]).any()


def tdm_cat(batches):
    import tensordict as tdm

    return tdm.cat(batches, dim=-1)


def test_a_hand_written_step_loop_and_a_rollout_see_later_truncations_too():
    from torchrl.envs.utils import step_mdp

    sh = IntrospectiveShaping(capacity=500)
    env = cartpole(sh, StepCounter(max_steps=10))
    td = env.reset()
    for _ in range(10):
        td = step_mdp(env.step(env.rand_action(td)))
    assert bool(td["truncated"]) and not bool(td["terminated"]) and int(sh.queue.size) == 0
    env.reset()  # the episode the StepCounter truncated ends before the reset drops anything
    assert int(sh.queue.size) == 10 and int(sh.recorder.length) == 0
    env.rollout(30, break_when_any_done=False)  # two truncations inside (post-step hook), one at its last step
    assert int(sh.queue.size) == 30 and int(sh.recorder.length) == 10
    sh.state_dict()  # the last one is settled by the next reset, step or checkpoint
    assert int(sh.queue.size) == 40 and int(sh.recorder.length) == 0


def test_state_dict_holds_the_queue_and_a_mid_run_collector_round_trip_restores_it():
    def make():
        return cartpole(StepCounter(max_steps=40), IntrospectiveShaping(capacity=60, max_len=4))

    env = make()
    col = Collector(env, dqn_policy(env)[1], frames_per_batch=30, total_frames=600)
    it = iter(col)
    for _ in range(7):
        next(it)
    sh = IntrospectiveShaping.find(col)
    keys = set(sh.state_dict())
    assert {"queue.obs", "queue.q", "queue.stamp", "recorder.obs", "recorder.length", "similarity.inv_sigma"} <= keys
    assert any(k.endswith("queue.obs") for k in env.state_dict())
    assert sh.recorder.max_len > 4 and int(sh.recorder.length) > 0  # a grown buffer, an episode in flight
    buf = io.BytesIO()
    torch.save(col.state_dict(), buf)
    buf.seek(0)
    env2 = make()
    col2 = Collector(env2, dqn_policy(env2)[1], frames_per_batch=30, total_frames=600)
    col2.load_state_dict(torch.load(buf, weights_only=True))
    sh2 = IntrospectiveShaping.find(col2)
    for name, t in _queue_state(sh).items():
        assert torch.equal(getattr(sh2.queue, name), t), name
    for name in ("obs", "action", "reward", "length"):
        assert torch.equal(getattr(sh2.recorder, name), getattr(sh.recorder, name)), name
    obs = torch.randn(1, 5, 4) * 0.05
    act = torch.randint(0, 2, (1, 5))
    torch.testing.assert_close(sh2.potential.phi(obs, act), sh.potential.phi(obs, act))
    next(iter(col2))  # and the run goes on from there
    col.shutdown()
    col2.shutdown()


def test_clone_shares_the_queue_deepcopy_copies_it_and_to_moves_it():
    sh = IntrospectiveShaping(capacity=100)
    env = cartpole(StepCounter(max_steps=20), sh)
    env.rollout(45, break_when_any_done=False)
    twin = sh.clone()
    assert twin.queue is sh.queue and twin.parent is None
    other = copy.deepcopy(sh)
    assert other.queue is not sh.queue and other.recorder.queue is other.queue
    assert torch.equal(other.queue.q, sh.queue.q)
    assert sh.queue in sh.modules() and sh.recorder in sh.modules() and sh.similarity in sh.modules()
    env.to("cpu")  # the queue's buffers are the module tree's: env.to(device) moves them
    assert any(b is sh.queue.obs for b in env.transform.buffers())
    env.rollout(5)


def test_negative_returns_warn_once_under_max_product_and_nearest_reads_the_nearest_entry():
    for mode in ("max_product", "nearest"):
        torch.manual_seed(0)
        sh = IntrospectiveShaping(capacity=1000, rho=0.2, gamma=0.99, mode=mode)
        env = TransformedEnv(GymEnv("MountainCar-v0"), StepCounter(max_steps=50))
        env.append_transform(sh)
        check_env_specs(env)
        env.set_seed(0)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            env.rollout(200, break_when_any_done=False)  # 4 episodes of −1 a step
        ours = [w for w in caught if "IntrospectiveShaping" in str(w.message)]
        obs, act, q, _ = sh.queue.entries(0)
        assert bool((q < 0).all())
        i = int(q.argmin())  # the worst stored step
        phi = float(sh.potential.phi(obs[i][None, None], act[i][None, None]))
        if mode == "max_product":
            assert len(ours) == 1 and "mode='nearest'" in str(ours[0].message)
            assert phi > 0.2 * float(q[i]) + 1.0  # a far entry's product near 0 wins, not this one
        else:
            assert ours == []
            torch.testing.assert_close(phi, 0.2 * float(q[i]))  # ρ g q of the entry itself (g = 1)


def test_batched_envs_give_one_queue_row_per_sub_env_on_the_outer_env_only():
    def make():
        return TransformedEnv(GymEnv("CartPole-v1"), StepCounter(max_steps=15))

    sh = IntrospectiveShaping(capacity=100)
    env = TransformedEnv(SerialEnv(3, make), sh)
    assert sh.queue.population == 3 and tuple(sh._dims["batch_size"]) == (3,)
    check_env_specs(env)
    env.rollout(40, break_when_any_done=False)
    assert (sh.queue.size >= 15).all()
    with pytest.raises(RuntimeError, match="outer env"):
        SerialEnv(2, lambda: TransformedEnv(GymEnv("CartPole-v1"), IntrospectiveShaping()))
    with pytest.raises(ValueError, match="batch_size"):  # a built queue does not fit another batch
        TransformedEnv(SerialEnv(2, make), sh.clone())


@pytest.mark.slow
def test_parallel_env_keeps_the_queues_in_the_main_process():
    from torchrl.envs import ParallelEnv

    env = TransformedEnv(ParallelEnv(2, lambda: TransformedEnv(GymEnv("CartPole-v1"), StepCounter(max_steps=20))),
                         IntrospectiveShaping(capacity=100))
    sh = IntrospectiveShaping.find(env)
    check_env_specs(env)
    col = Collector(env, None, frames_per_batch=40, total_frames=160)
    for _ in col:
        pass
    col.shutdown()
    assert sh.queue.population == 2 and (sh.queue.size >= 20).all()


def test_from_parts_checks_gamma_and_population():
    q = ExperienceQueue(50, 4, 2)
    rec = IntrospectionRecorder(q, 0.9, 10)
    pot = QueuePotential(q, GaussianSimilarity(sigma=SIGMA), rho=0.5)
    with pytest.raises(ValueError, match="gamma=0.99 but the recorder's gamma is 0.9"):
        IntrospectiveShaping.from_parts(pot, rec, 0.99, 2)
    tr = IntrospectiveShaping.from_parts(pot, rec, 0.9, 2)
    assert tr.queue is q and "queue.obs" in tr.state_dict()
    with pytest.raises(ValueError, match="the queue has 2 rows"):
        TransformedEnv(GymEnv("CartPole-v1"), tr)


def test_the_class_docstring_example_runs():
    import doctest

    import introspective_dqn.transforms as mod

    finder = doctest.DocTestFinder()
    (test,) = [t for t in finder.find(mod.IntrospectiveShaping, "IntrospectiveShaping", module=mod) if t.examples]
    runner = doctest.DocTestRunner(optionflags=doctest.NORMALIZE_WHITESPACE)
    runner.run(test)
    assert runner.summarize(verbose=False).failed == 0


def test_a_q_value_actor_as_q_fn_picks_the_greedy_next_action():
    from tensordict import TensorDict

    actor, _ = dqn_policy(cartpole())
    sh = IntrospectiveShaping(capacity=200, q_fn=actor)
    env = cartpole(StepCounter(max_steps=20), sh)
    td = env.rollout(60, break_when_any_done=False)
    assert int(sh.queue.size) > 0
    nobs = td["next", "observation"]
    a_hat = actor(TensorDict(observation=nobs, batch_size=nobs.shape[:1]))["action_value"].argmax(-1)
    want = sh.potential.phi(nobs[None], a_hat[None])[0]
    got = torch.cat([sh._phi_greedy(nobs[t:t + 1]) for t in range(nobs.shape[0])])  # one sub-env
    torch.testing.assert_close(got, want)
    phi_all = torch.stack([sh.potential.phi(nobs[None], torch.full_like(a_hat, a)[None])[0] for a in (0, 1)], -1)
    assert not torch.allclose(want, phi_all.amax(-1))  # not the Φ-greedy default's
