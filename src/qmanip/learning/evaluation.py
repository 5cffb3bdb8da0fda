"""How the loop evaluates a seed's greedy policy: its exact undiscounted return over the horizon
by finite-horizon dynamic programming (the paper's protocol), with greedy ties taken at random
where the protocol says so, or the mean of sampled episodes (the authors' protocol).
"""

from __future__ import annotations

import numpy as np

from qmanip.kernels.jitcache import njit  # numba.njit with qmanip's own cache (safe for processes compiling at once)
from qmanip.kernels.sampling import sample_slot, uniform
from qmanip.learning.greedy import act_greedy, greedy, value

__all__ = ["exact_return", "tied_return", "mixed_return", "mc_return"]


@njit(cache=True)
def exact_return(mdp, policy, horizon, v0, v1):
    """Undiscounted expected return of ``policy`` ``(S,)`` over ``horizon`` steps from ``mdp.init``
    (finite-horizon DP); ``v0``, ``v1`` ``(S,)`` are work tables."""
    S = mdp.next_state.shape[0]
    acts = np.empty((S, 1), dtype=np.int64)
    n = np.ones(S, dtype=np.int64)
    for s in range(S):
        acts[s, 0] = policy[s]
    return mixed_return(mdp, acts, n, horizon, v0, v1)


@njit(cache=True)
def tied_return(mdp, q, gr, horizon, v0, v1):
    """Undiscounted expected return over ``horizon`` steps of the greedy policy that draws
    uniformly among the kept actions tied at the greedy value (DP)."""
    S, A = q.shape
    acts = np.empty((S, A), dtype=np.int64)
    n = np.zeros(S, dtype=np.int64)
    for s in range(S):
        bv = value(q, gr, s, greedy(q, gr, s, gr.use_gpi), gr.use_gpi)
        for i in range(gr.n_kept[s]):
            a = gr.kept[s, i]
            if value(q, gr, s, a, gr.use_gpi) == bv:
                acts[s, n[s]] = a
                n[s] += 1
    return mixed_return(mdp, acts, n, horizon, v0, v1)


@njit(cache=True)
def mixed_return(mdp, acts, n, horizon, v0, v1):
    """Undiscounted expected return over ``horizon`` steps of the policy that takes each of the
    ``n[s]`` actions ``acts[s, :n[s]]`` with probability ``1 / n[s]`` (DP)."""
    S = mdp.next_state.shape[0]
    K = mdp.next_state.shape[2]
    m = acts.shape[1]
    # the policy's rows, gathered once: (S, m K) successor, weighted probability and reward
    js = np.zeros((S, m * K), dtype=np.int64)
    ps = np.zeros((S, m * K))
    rs = np.zeros((S, m * K))
    for s in range(S):
        v0[s] = 0.0
        if mdp.terminal[s]:
            continue
        w = 1.0 / n[s]
        for i in range(n[s]):
            a = acts[s, i]
            for k in range(K):
                p = w * mdp.prob[s, a, k]
                js[s, i * K + k] = mdp.next_state[s, a, k]
                ps[s, i * K + k] = p
                rs[s, i * K + k] = p * mdp.reward[s, a, k]
    for _ in range(horizon):
        for s in range(S):
            if mdp.terminal[s]:
                v1[s] = 0.0
                continue
            acc = 0.0
            for c in range(n[s] * K):
                p = ps[s, c]
                if p != 0.0:
                    acc += rs[s, c] + p * v0[js[s, c]]
            v1[s] = acc
        for s in range(S):
            v0[s] = v1[s]
    total = 0.0
    for s in range(S):
        total += mdp.init[s] * v0[s]
    return total


@njit(cache=True)
def mc_return(mdp, policy, q, gr, sc, rng):
    """Mean undiscounted return of ``sc.mc_rollouts`` greedy episodes of at most ``sc.horizon`` steps
    (ties at random with ``sc.ties_eval``), drawn from the evaluation stream ``rng``."""
    total = 0.0
    rollouts = sc.mc_rollouts
    for _ in range(rollouts):
        s = sample_slot(mdp.init_cum, uniform(rng))
        ret = 0.0
        for _t in range(sc.horizon):
            a = act_greedy(q, gr, s, policy[s], sc.ties_eval, rng)
            k = sample_slot(mdp.cum[s, a], uniform(rng))
            ret += mdp.reward[s, a, k]
            s = mdp.next_state[s, a, k]
            if mdp.terminal[s]:
                break
        total += ret
    return total / rollouts
