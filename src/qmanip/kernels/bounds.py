"""Q-M / M-Q-M bound backups (UB and LB fused: the slot arrays are read once per sweep); their
loop is :func:`qmanip.kernels.sweeps.sweep_loop`.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from qmanip.kernels.jitcache import njit
from qmanip.kernels.loops import _ahead, _chunked, _small
from qmanip.kernels.prefetch import prefetch
from qmanip.kernels.records import BoundParams, BoundTables, IntervalArrays, LiteModel, stop
from qmanip.kernels.sweeps import sweep_loop

__all__ = ["bound_iterate", "bound_sweep"]


def _bound_tables(ub0, lb0):
    """NumPy work tables of the bound iterations: the start (its ``v`` recomputed from ``ub``, ``lb``
    at the start of every call) and a spare."""
    S, A = ub0.shape
    return (BoundTables(np.array(ub0, dtype=np.float64), np.array(lb0, dtype=np.float64), np.zeros((S, 2))),
            BoundTables(np.empty((S, A)), np.empty((S, A)), np.empty((S, 2))))


@njit(cache=True)
def _bound_values(t, terminal, gamma):
    """Zero the terminal rows of ``t.ub``, ``t.lb`` (in place) and fill ``t.v`` with gamma times
    the state values of both."""
    S, A = t.ub.shape
    for s in range(S):
        if terminal[s]:
            for a in range(A):
                t.ub[s, a] = 0.0
                t.lb[s, a] = 0.0
            t.v[s, 0] = 0.0
            t.v[s, 1] = 0.0
        else:
            t.v[s, 0] = gamma * t.ub[s].max()
            t.v[s, 1] = gamma * t.lb[s].max()


@njit(cache=True, nogil=True, error_model="numpy")
def _zero_state(s, nxt):
    """A terminal state's row of a bound sweep: bounds and values exactly 0."""
    for a in range(nxt.ub.shape[1]):
        nxt.ub[s, a] = 0.0
        nxt.lb[s, a] = 0.0
    nxt.v[s, 0] = 0.0
    nxt.v[s, 1] = 0.0


@njit(cache=True, nogil=True, error_model="numpy")
def _store(s, a, backed_up, monotone, cur, nxt, folded):
    """Store one pair's backed-up bounds ``(u, l)`` (M-Q-M clamps them by the previous iterate)
    and fold them into ``folded``: the sweep's change and the state's values (maxima over its
    actions), ``(change, vu, vl)``; returns the three folded."""
    u, l = backed_up
    change, vu, vl = folded
    if monotone:
        u = min(u, cur.ub[s, a])
        l = max(l, cur.lb[s, a])
    nxt.ub[s, a] = u
    nxt.lb[s, a] = l
    return max(change, max(abs(u - cur.ub[s, a]), abs(l - cur.lb[s, a]))), max(vu, u), max(vl, l)


@njit(cache=True, nogil=True, error_model="numpy")
def _bound_rows(lo, hi, m, bp, cur, nxt):
    # The state loop's frame (terminal rows, the prefetch target, the state's running maxima) is
    # written again in intervals._interval_rows on purpose: it wraps each family's slot loop, the
    # hot code of a sweep, and a shared helper taking the slot loop would be a compiled function
    # as an argument, which numba does not cache (kernels/__init__.py).
    A = m.next_state.shape[1]
    K = m.next_state.shape[2]
    n = m.rewards.shape[0]
    w0 = m.weights[0]
    w1 = m.weights[1] if n > 1 else 0.0  # one reward: w0 R + 0 R, which is w0 R (R is finite)
    ub_shift = bp.ub_shift
    lb_shift = bp.lb_shift
    v_in = cur.v
    ahead = _ahead(A * K)
    change = 0.0
    for s in range(lo, hi):
        if m.terminal[s]:
            _zero_state(s, nxt)
            continue
        t = min(s + ahead, hi - 1)
        vu = -np.inf
        vl = -np.inf
        ns = m.next_state[s]
        rm = m.reach[s]
        r0 = m.rewards[0, s]
        r1 = m.rewards[1 if n > 1 else 0, s]
        for a in range(A):
            u = -np.inf
            l = np.inf
            for k in range(K):
                prefetch(v_in, m.next_state[t, a, k])
                if rm[a, k]:
                    j = ns[a, k]
                    r = w0 * r0[a, k] + w1 * r1[a, k]  # as combine.Linear sums it
                    u = max(u, (r + ub_shift) + v_in[j, 0])
                    l = min(l, (r + lb_shift) + v_in[j, 1])
            if u == -np.inf:  # no known successor (estimated lite models): keep the start
                u = cur.ub[s, a]
                l = cur.lb[s, a]
            change, vu, vl = _store(s, a, (u, l), bp.monotone, cur, nxt, (change, vu, vl))
        nxt.v[s, 0] = bp.gamma * vu
        nxt.v[s, 1] = bp.gamma * vl
    return change


@njit(cache=True, parallel=True)
def _bound_par(nchunks, m, bp, cur, nxt):
    S = m.next_state.shape[0]
    changes = np.zeros(nchunks)
    for c in prange(nchunks):
        changes[c] = _bound_rows(c * S // nchunks, (c + 1) * S // nchunks, m, bp, cur, nxt)
    return changes.max()


@njit(cache=True)
def _bound_sweep(m, bp, nchunks, cur, nxt):
    """One synchronous Q-M (``bp.monotone`` False) or M-Q-M sweep from ``cur`` into ``nxt``;
    returns its sup-norm change."""
    if nchunks == 1:
        S = m.next_state.shape[0]
        return _bound_rows(S - S, S, m, bp, cur, nxt)  # S - S: see _pm_sweep
    return _bound_par(nchunks, m, bp, cur, nxt)


@njit(cache=True)
def _bound_alloc_loop(m, bp, stp, trace, ub0, lb0):
    S, A = ub0.shape
    cur = BoundTables(ub0.copy(), lb0.copy(), np.zeros((S, 2)))
    return sweep_loop(m, bp, stp, trace, cur, BoundTables(np.empty((S, A)), np.empty((S, A)), np.empty((S, 2))))


def bound_iterate(m: LiteModel | IntervalArrays, bp: BoundParams, ub0, lb0, tol: float, max_sweeps: int, nchunks: int,
                  trace, *, progress=None):
    """Iterate the Q-M (``bp.monotone=False``) or M-Q-M (``True``) operators, or with
    :class:`IntervalArrays` their interval versions (:func:`qmanip.kernels.intervals.interval_iterate`).

    UB backs up ``max_k [R + ub_shift + gamma V_UB(s')]`` and LB
    ``min_k [R + lb_shift + gamma V_LB(s')]`` over reachable slots; M-Q-M also clamps
    by the previous iterate. Stops when the sup-norm change is ``<= tol``. ``trace``
    (length ``max_sweeps`` or 0) receives the change of every sweep; ``progress(sweeps, change)``,
    if given, is called every few sweeps.
    Returns ``(ub, lb, sweeps, last_change)``.
    """
    stp = stop(tol, max_sweeps, nchunks)
    if progress is None and _small(ub0):  # small: allocate inside numba (shorter dispatch)
        cur, _, sweeps, change = _bound_alloc_loop(m, bp, stp, trace, ub0, lb0)
        return cur.ub, cur.lb, sweeps, change
    cur, nxt = _bound_tables(ub0, lb0)

    def run(c, n_, k, tr):
        return sweep_loop(m, bp, stp._replace(max_sweeps=k), tr, c, n_)
    cur, sweeps, change = _chunked(run, cur, nxt, max_sweeps, tol, m.next_state.size, progress, trace)
    return cur.ub, cur.lb, sweeps, change


def bound_sweep(m: LiteModel, bp: BoundParams, ub, lb, nchunks: int = 1):
    """One Q-M (``bp.monotone=False``) or M-Q-M sweep of ``(ub, lb)`` ``(S, A)``; returns ``(ub', lb')``."""
    cur, nxt = _bound_tables(ub, lb)
    _bound_values(cur, m.terminal, bp.gamma)
    _bound_sweep(m, bp, int(nchunks), cur, nxt)
    return nxt.ub, nxt.lb
