"""Expectation backups: value iteration (greedy) and policy evaluation (given weights); their
loop is :func:`qmanip.kernels.sweeps.sweep_loop`.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from qmanip.kernels.jitcache import njit
from qmanip.kernels.loops import _ahead, _chunked, _small
from qmanip.kernels.prefetch import prefetch
from qmanip.kernels.records import ExpectParams, SlotModel, ValueTables, stop
from qmanip.kernels.sweeps import sweep_loop

__all__ = ["expect_iterate", "expect_sweep"]


@njit(cache=True, nogil=True, error_model="numpy")
def _expect_rows(lo, hi, m, gamma, policy, cur, nxt):
    # policy: (S, A) weights, or (0, 0) for the greedy backup
    A = m.next_state.shape[1]
    K = m.next_state.shape[2]
    use_policy = policy.shape[0] > 0
    q_in, v_in, q_out, v_out = cur.q, cur.v, nxt.q, nxt.v
    ahead = _ahead(A * K)
    change = 0.0
    for s in range(lo, hi):
        if m.terminal[s]:
            for a in range(A):
                q_out[s, a] = 0.0
            v_out[s] = 0.0
            continue
        t = min(s + ahead, hi - 1)
        best = -np.inf
        acc = 0.0
        ns = m.next_state[s]
        pr = m.prob[s]
        rw = m.reward[s]
        for a in range(A):
            q = 0.0
            for k in range(K):
                prefetch(v_in, m.next_state[t, a, k])
                p = pr[a, k]
                if p != 0.0:
                    q += p * (rw[a, k] + v_in[ns[a, k]])
            change = max(change, abs(q - q_in[s, a]))
            q_out[s, a] = q
            if use_policy:
                acc += policy[s, a] * q
            else:
                best = max(best, q)
        v_out[s] = gamma * (acc if use_policy else best)
    return change


@njit(cache=True, parallel=True)
def _expect_par(nchunks, m, gamma, policy, cur, nxt):
    # Every family splits its rows into chunks like this (bounds, intervals, the sources): a prange
    # over a row function is the part numba parallelises, and the row function cannot be an
    # argument of a cached kernel (kernels/__init__.py), so each family has its own five lines.
    S = m.next_state.shape[0]
    changes = np.zeros(nchunks)
    for c in prange(nchunks):
        changes[c] = _expect_rows(c * S // nchunks, (c + 1) * S // nchunks, m, gamma, policy, cur, nxt)
    return changes.max()


@njit(cache=True)
def _expect_sweep(m, gamma, policy, nchunks, cur, nxt):
    """One synchronous expectation sweep from ``cur`` into ``nxt``; returns its sup-norm change."""
    if nchunks == 1:
        S = m.next_state.shape[0]
        return _expect_rows(S - S, S, m, gamma, policy, cur, nxt)  # S - S: see _pm_sweep
    return _expect_par(nchunks, m, gamma, policy, cur, nxt)


@njit(cache=True)
def _expect_values(m, gamma, policy, t):
    """Zero ``t.q``'s terminal rows and fill ``t.v`` from ``t.q`` (any start: the loops restart)."""
    S, A = t.q.shape
    use_policy = policy.shape[0] > 0
    for s in range(S):
        if m.terminal[s]:
            for a in range(A):
                t.q[s, a] = 0.0
            t.v[s] = 0.0
        elif use_policy:
            acc = 0.0
            for a in range(A):
                acc += policy[s, a] * t.q[s, a]
            t.v[s] = gamma * acc
        else:
            t.v[s] = gamma * t.q[s].max()


@njit(cache=True)
def _expect_alloc_loop(m, ep, stp, q0):
    S, A = q0.shape
    cur = ValueTables(q0.copy(), np.zeros(S))
    return sweep_loop(m, ep, stp, np.zeros(0), cur, ValueTables(np.empty((S, A)), np.empty(S)))


_NO_POLICY = np.zeros((0, 0))
_NO_TRACE = np.zeros(0)


def expect_iterate(m: SlotModel, gamma: float, q0, tol: float, max_sweeps: int, nchunks: int, policy=None,
                   progress=None):
    """Iterate the expectation backup of ``m`` from ``q0`` until the sup-norm change is ``<= tol``:
    greedy (value iteration) or, with ``policy`` ``(S, A)`` weights, policy evaluation.

    ``progress(sweeps, change)``, if given, is called every few sweeps.
    Returns ``(q, gamma * v, sweeps, last_change)``.
    """
    S, A = q0.shape
    ep = ExpectParams(float(gamma), _NO_POLICY if policy is None else policy)
    stp = stop(tol, max_sweeps, nchunks)
    if progress is None and _small(q0):
        cur, _, sweeps, change = _expect_alloc_loop(m, ep, stp, np.asarray(q0, dtype=np.float64))
        return cur.q, cur.v, sweeps, change
    cur = ValueTables(np.array(q0, dtype=np.float64), np.zeros(S))  # v is recomputed from q at every call
    nxt = ValueTables(np.empty((S, A)), np.empty(S))

    def run(c, n_, k, _):
        return sweep_loop(m, ep, stp._replace(max_sweeps=k), _NO_TRACE, c, n_)
    cur, sweeps, change = _chunked(run, cur, nxt, max_sweeps, tol, m.next_state.size, progress)
    return cur.q, cur.v, sweeps, change


def expect_sweep(m: SlotModel, gamma: float, q, policy=None, nchunks: int = 1):
    """One synchronous expectation sweep of ``q`` ``(S, A)``: ``q'(s, a) = sum_k p_k [R_k + gamma V(s'_k)]``
    with ``V = max_a q`` (or ``sum_a policy(s, a) q(s, a)``), 0 at terminal states. Returns ``q'``."""
    S, A = q.shape
    policy = _NO_POLICY if policy is None else policy
    cur = ValueTables(np.array(q, dtype=np.float64), np.zeros(S))
    nxt = ValueTables(np.empty((S, A)), np.empty(S))
    _expect_values(m, gamma, policy, cur)
    _expect_sweep(m, gamma, policy, int(nchunks), cur, nxt)
    return nxt.q
