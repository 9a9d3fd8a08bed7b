"""Algorithm 1 on CartPole, the whole step fused: the compiled twin of the loop in
:func:`~introspective_dqn.runners.q_lambda.train_q_lambda` (CleanRL style, top to bottom, for
every member in turn):

* lines 10–11 — the env step (:func:`~introspective_dqn.kernels.cartpole.step`);
* line 12 — a′ in s′, ε-greedy from Q;
* line 13 — F = γΦ(s′, a′)(1 − terminal) − Φ(s, a) and the Watkins Q(λ) update;
* line 14 — record (s_t, a_t, r_t);
* lines 18–22 — at an episode's end: the Monte Carlo returns (eq. 3), FILTER (Alg. 2) into the
  member's queue (against a min-heap of its rank keys kept across episodes) and its keys, the next ρ of the schedule, retirement at ``train.episodes``, and
  the next episode's start state, first action (lines 6–7) and Φ under the updated queue.

One call advances the batch by up to ``n_steps`` steps and returns to Python only when a log,
a checkpoint, a stop check or the end is due, when the row buffer is nearly full, or when a
member has used up its prefetched start states.  The finished episodes come back as rows of the
event buffers (step, member, length, return, shaped return, mean |F|), in the order the torch
loop writes them (step, then member).  A retired member costs nothing: its steps are skipped.
"""

from __future__ import annotations

import math

import numpy as np

from ._ops import njit
from .cartpole import reset as env_reset
from .cartpole import step as env_step
from .potential import MAX_PRODUCT, compact_write, demo_phi, log_phi, queue_phi, write_key
from .q_lambda import NEXT_ACTION, RESET_ACTION, epsilon_greedy, watkins_update
from .queue import filter_insert_heaped
from .returns import mc_returns
from .tile import linear_q, tile_rows

#: why a call returned
RAN = 0          # n_steps done
ROWS_FULL = 1    # the event buffers cannot take another step's rows
NEED_STARTS = 2  # a live member has no prefetched start state left
ALL_RETIRED = 3  # every member has finished its episodes

SHAPING_NONE = 0
SHAPING_QUEUE = 1
SHAPING_DEMOS = 2

SCHEDULE_CONSTANT = 0
SCHEDULE_LINEAR = 1
SCHEDULE_EXPONENTIAL = 2


@njit(inline="always")
def rho_after(kind, rho0, rho_end, decay, episodes):
    """Twin of :meth:`~introspective_dqn.factories.RhoSchedule.at` for one member (float64, then float32)."""
    e = np.float64(episodes)
    if kind == SCHEDULE_LINEAR:
        x = e / decay
        if x > 1.0:
            x = 1.0
        return np.float32(rho0 + (rho_end - rho0) * x)
    return np.float32(rho_end + (rho0 - rho_end) * math.exp(-e / decay))


@njit(inline="always")
def _phi(p, x, a, shaping, keys, demo_keys, work):
    """Φ(x, a) of member ``p`` under its current queue (eq. 4) or the demos (eq. 2); 0 unshaped."""
    kind, inv_sigma, mode, rho = shaping[0], shaping[1], shaping[2], shaping[3]
    inv = inv_sigma[p if inv_sigma.shape[0] > 1 else 0]
    xw, e = work[3], work[4]
    if kind == SHAPING_QUEUE:
        kx, kq, ka, klog, kneg = keys[0], keys[1], keys[2], keys[3], keys[4]
        if mode == MAX_PRODUCT and kneg[p] == 0:  # the log-domain max over that action's entries
            return log_phi(keys[5], keys[6], keys[7], p, x, a, inv, rho[p], xw, e)
        return queue_phi(kx, kq, ka, klog, kneg, p, x, a, inv, mode, rho[p], xw, e)
    if kind == SHAPING_DEMOS:
        return demo_phi(demo_keys[0], demo_keys[1], p, x, a, inv, rho[p], xw, e)
    return np.float32(0.0)


@njit(inline="always")
def _first_action(p, t, x, agent, coder, loop, shaping, keys, demo_keys, work):
    """Alg. 1 lines 6–7 for member ``p`` in state ``x``: its tiles, an ε-greedy first action at step
    ``t`` (the reset lane) and its Φ, into ``loop``."""
    w, rng_keys, epsilon, n_features, n_actions = agent[0], agent[5], agent[10], agent[11], agent[12]
    obs, action, phi, rows = loop
    qn, scaled = work[2], work[5]
    for k in range(x.shape[0]):
        obs[p, k] = x[k]
    tile_rows(coder, x, p * n_features, rows[p], scaled)
    linear_q(w, rows[p], n_actions, qn)
    a0, _ = epsilon_greedy(qn, rng_keys[p], t, RESET_ACTION, epsilon[p])
    action[p] = a0
    phi[p] = _phi(p, x, a0, shaping, keys, demo_keys, work)  # under the updated queue and ρ


@njit(inline="always")
def _end_episode(p, t, n_ev, env, agent, coder, loop, tally, episodes, shaping, queue, recorder, keys,
                 demo_keys, events, work):
    """Member ``p``'s episode ended at step ``t`` (Alg. 1 lines 18–22): its row, eq. 3 and FILTER,
    its keys, ρ's next value, retirement or the next episode.  Returns the rows written."""
    state, steps, _, starts, used = env
    start, ret, shaped, abs_f = tally
    count, retired, n_episodes = episodes
    kind, inv_sigma, schedule, rho, mc_gamma = shaping[0], shaping[1], shaping[6], shaping[3], shaping[5]
    qobs, qaction, qq, qvalid, qsource, qstamp, qrank, qsize, next_stamp, heap_key, heap_slot, heap_n = queue
    robs, raction, rreward, rlength = recorder
    kx, kq, ka, klog, kneg, ax, alog, an, apos, aslot = keys
    nobs, mc, mc64, sq, skey, written = work[0], work[6], work[7], work[8], work[9], work[10]
    ev_t, ev_member, ev_len, ev_ret, ev_shaped, ev_abs_f = events
    length = t - start[p]
    ev_t[n_ev], ev_member[n_ev], ev_len[n_ev] = t, p, length
    ev_ret[n_ev], ev_shaped[n_ev], ev_abs_f[n_ev] = ret[p], shaped[p], abs_f[p] / length
    if kind == SHAPING_QUEUE:  # eq. 3, then Alg. 2 FILTER into the member's queue and its keys
        L = rlength[p]
        mc_returns(rreward[p], L, mc_gamma[p], mc, mc64)
        n_w = filter_insert_heaped(qobs, qaction, qq, qvalid, qsource, qstamp, qrank, qsize, next_stamp, p,
                                   robs[p], raction[p], mc, L, sq, skey, heap_key, heap_slot, heap_n, written)
        inv = inv_sigma[p if inv_sigma.shape[0] > 1 else 0]
        for i in range(n_w):
            c = written[i]
            write_key(kx, kq, ka, klog, kneg, p, c, qobs[p, c], qaction[p, c], qq[p, c], True, inv)
            compact_write(ax, alog, an, apos, aslot, kx, ka, kq, p, c)
        rlength[p] = 0
    count[p] += 1
    if kind != SHAPING_NONE and schedule != SCHEDULE_CONSTANT:
        rho[p] = rho_after(schedule, shaping[7][p], shaping[8][p], shaping[9][p], count[p])
    start[p] = t
    ret[p] = shaped[p] = abs_f[p] = 0.0
    if n_episodes >= 0 and count[p] >= n_episodes:
        retired[p] = True  # its last episode: never reset again
        return 1
    env_reset(state, steps, p, starts[p, used[p]], nobs)  # the next episode (Alg. 1 lines 6-7)
    used[p] += 1
    _first_action(p, t, nobs, agent, coder, loop, shaping, keys, demo_keys, work)
    return 1


@njit
def run(n_steps, t0, env, agent, coder, loop, tally, episodes, shaping, queue, recorder, keys, demo_keys,
        abs_td, events):
    """Advance every live member by up to ``n_steps`` steps from step ``t0``; returns
    ``(steps done, rows written to events, why it returned)`` (module docstring)."""
    state, steps, max_steps, starts, used = env
    w, tr_row, tr_flat, trace, next_decay, rng_keys, ring, gamma, gamma_lambda, step_size, epsilon, \
        n_features, n_actions = agent
    obs, action, phi, rows = loop
    _, ret, shaped, abs_f = tally
    retired, n_episodes = episodes[1], episodes[2]
    kind, f_gamma = shaping[0], shaping[4]
    robs, raction, rreward, rlength = recorder
    P, d = obs.shape
    T, A, C, Tm = rows.shape[1], n_actions, queue[2].shape[1], max(recorder[0].shape[1], 1)
    work = (np.empty(d, np.float32), np.empty(T, np.int64), np.empty(A, np.float32), np.empty(d, np.float32),
            np.empty(max(C, demo_keys[0].shape[3], 1), np.float32), np.empty(d, np.float32),
            np.empty(Tm, np.float32), np.empty(Tm, np.float64), np.empty(Tm, np.float32), np.empty(Tm, np.int64),
            np.empty(max(C, 1), np.int64))
    nobs, nrows, qn, scaled = work[0], work[1], work[2], work[5]
    t, n_ev, why = t0, 0, RAN
    for _ in range(n_steps):
        if n_ev + P > events[0].shape[0]:
            why = ROWS_FULL
            break
        short = False
        for p in range(P):
            short = short or (not retired[p] and used[p] >= starts.shape[1])
        if short:
            why = NEED_STARTS
            break
        for p in range(P):
            if retired[p]:
                continue  # a retired member costs nothing
            a = action[p]
            # ENV STEP: Alg. 1 lines 10-11
            r, term, trunc = env_step(state, steps, p, a, max_steps[p], nobs)
            done = term or trunc
            # ALGO LOGIC: Alg. 1 line 12, a' in s', ε-greedy from Q before this step's update
            tile_rows(coder, nobs, p * n_features, nrows, scaled)
            linear_q(w, nrows, A, qn)
            a_next, exploratory = epsilon_greedy(qn, rng_keys[p], t, NEXT_ACTION, epsilon[p])
            # F = γ Φ(s', a') (1 − terminal) − Φ(s, a); Φ is fixed within an episode
            phi_next = np.float32(0.0)
            if kind != SHAPING_NONE and not term:
                phi_next = _phi(p, nobs, a_next, shaping, keys, demo_keys, work)
            f = f_gamma[p] * phi_next - phi[p] if kind != SHAPING_NONE else np.float32(0.0)
            if kind == SHAPING_QUEUE:  # Alg. 1 line 14: SC <- (s_t, a_t, r_t)
                L = rlength[p]
                for k in range(d):
                    robs[p, L, k] = obs[p, k]
                raction[p, L], rreward[p, L], rlength[p] = a, r, L + 1
            # ALGO LOGIC: Alg. 1 line 13, Watkins Q(λ); the trace is cut after an exploratory a' and at the end
            q_next_max = np.float32(0.0)
            if not term:
                q_next_max = qn[0]
                for b in range(1, A):
                    q_next_max = qn[b] if qn[b] > q_next_max else q_next_max
            K = ring[p]
            delta = watkins_update(w, rows[p], a, A, r, q_next_max, gamma[p], f, False, tr_row[p], tr_flat[p],
                                   trace[p], K, next_decay[p], t % K, step_size[p])
            next_decay[p] = np.float32(0.0) if (exploratory or done) else gamma_lambda[p]
            ret[p] += np.float64(r)
            shaped[p] += np.float64(r + f) if kind != SHAPING_NONE else np.float64(r)
            abs_f[p] += np.float64(abs(f))
            abs_td[p] += np.float64(abs(delta))
            for k in range(d):
                obs[p, k] = nobs[k]
            for j in range(T):
                rows[p, j] = nrows[j]
            action[p], phi[p] = a_next, phi_next
            if done:
                n_ev += _end_episode(p, t + 1, n_ev, env, agent, coder, loop, tally, episodes, shaping, queue,
                                     recorder, keys, demo_keys, events, work)
        t += 1
        if n_episodes >= 0:
            live = False
            for p in range(P):
                live = live or not retired[p]
            if not live:
                why = ALL_RETIRED
                break
    return t - t0, n_ev, why


@njit
def first_actions(agent, coder, loop, purpose, t, live):
    """Alg. 1 lines 6–7 for the ``live`` members: the active tiles of ``loop``'s states and an
    ε-greedy first action at step ``t`` for ``purpose`` (the torch loop's first ``observe``)."""
    w, _, _, _, _, rng_keys, _, _, _, _, epsilon, n_features, n_actions = agent
    obs, action, _, rows = loop
    qn = np.empty(n_actions, dtype=np.float32)
    scaled = np.empty(obs.shape[1], dtype=np.float32)
    for p in range(obs.shape[0]):
        if not live[p]:
            continue
        tile_rows(coder, obs[p], p * n_features, rows[p], scaled)
        linear_q(w, rows[p], n_actions, qn)
        action[p], _ = epsilon_greedy(qn, rng_keys[p], t, purpose, epsilon[p])


@njit
def potentials(shaping, keys, demo_keys, loop, live):
    """Φ(s, a) of the ``live`` members' current state-action pairs into ``loop``'s phi."""
    obs, action, phi, _ = loop
    d = obs.shape[1]
    work = (obs[0], obs[0], obs[0], np.empty(d, dtype=np.float32),
            np.empty(max(keys[0].shape[2], demo_keys[0].shape[3], 1), dtype=np.float32))
    for p in range(obs.shape[0]):
        if live[p]:
            phi[p] = _phi(p, obs[p], action[p], shaping, keys, demo_keys, work)
