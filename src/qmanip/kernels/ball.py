"""L1-ball backups: Q-M / M-Q-M for every target row within an L1 distance of a known row.

For a pair with centre row ``p`` over its slots, radius ``eps`` and backed-up outcome values
``b_k``, the upper backup is ``max { sum_k q_k b_k : q >= 0, sum q = 1, ||q - p||_1 <= eps, q on
the support }``: move ``eps / 2`` of mass from the lowest-valued outcomes to the highest-valued
one (``docs/SHIFT.md``). The lower backup mirrors it. With ``unseen``, the highest (lowest)
candidate may also be a state the slots do not list, worth the extreme ``r_hi + gamma max V_UB``
(``r_lo + gamma min V_LB``). The loop is :func:`qmanip.kernels.sweeps.sweep_loop`.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from qmanip.kernels.bounds import _store, _zero_state
from qmanip.kernels.jitcache import njit
from qmanip.kernels.loops import _ahead
from qmanip.kernels.prefetch import prefetch

__all__ = ["ball_move", "ball_sweep"]


@njit(cache=True, nogil=True, inline="always")
def ball_move(b, p, n, budget, best, taken):
    """The gain of moving up to ``budget`` of mass from the outcomes of lowest ``b`` to the value
    ``best``: ``sum_j t_j (best - b_j)`` with ``t_j <= p_j``, ``sum t_j <= budget``, taken lowest
    first (``taken`` bool ``(n,)`` work). Outcomes worth ``best`` gain nothing."""
    for j in range(n):
        taken[j] = False
    gain = 0.0
    while budget > 0.0:
        lowest = -1
        for j in range(n):
            if not taken[j] and p[j] > 0.0 and b[j] < best and (lowest < 0 or b[j] < b[lowest]):
                lowest = j
        if lowest < 0:
            break
        taken[lowest] = True
        t = min(p[lowest], budget)
        gain += t * (best - b[lowest])
        budget -= t
    return gain


@njit(cache=True, nogil=True, error_model="numpy")
def _ball_rows(lo_s, hi_s, m, bp, unseen, cur, nxt):
    # unseen: (2,) the backed-up values of a state the slots do not list, for UB and LB
    A = m.next_state.shape[1]
    K = m.next_state.shape[2]
    v_in = cur.v
    bu = np.empty(K)
    bl = np.empty(K)
    w = np.empty(K)
    taken = np.empty(K, dtype=np.bool_)
    ahead = _ahead(A * K)
    change = 0.0
    for s in range(lo_s, hi_s):
        if m.terminal[s]:
            _zero_state(s, nxt)
            continue
        t = min(s + ahead, hi_s - 1)
        vu = -np.inf
        vl = -np.inf
        for a in range(A):
            n = 0
            base_u = 0.0
            base_l = 0.0
            mass = 0.0
            top = -np.inf
            bottom = np.inf
            for k in range(K):
                prefetch(v_in, m.next_state[t, a, k])
                if m.reach[s, a, k]:
                    j = m.next_state[s, a, k]
                    r = m.reward[s, a, k]
                    x = (r + bp.ub_shift) + v_in[j, 0]
                    y = (r + bp.lb_shift) + v_in[j, 1]
                    p = m.prob[s, a, k]
                    bu[n] = x
                    bl[n] = -y        # the lower backup is the upper one of -b
                    w[n] = p
                    base_u += p * x
                    base_l += p * y
                    mass += p
                    top = max(top, x)
                    bottom = min(bottom, y)
                    n += 1
            if m.unseen[s, a]:
                top = max(top, unseen[0])
                bottom = min(bottom, unseen[1])
            if n == 0 and not m.unseen[s, a]:  # nothing known: keep the start
                u = cur.ub[s, a]
                l = cur.lb[s, a]
            else:
                budget = 0.5 * m.radius[s, a]
                free = max(1.0 - mass, 0.0)   # a centre row's missing mass goes anywhere on the support
                u = base_u + ball_move(bu, w, n, budget, top, taken) + free * top
                l = base_l - ball_move(bl, w, n, budget, -bottom, taken) + free * bottom
            change, vu, vl = _store(s, a, (u, l), bp.monotone, cur, nxt, (change, vu, vl))
        nxt.v[s, 0] = bp.gamma * vu
        nxt.v[s, 1] = bp.gamma * vl
    return change


@njit(cache=True, parallel=True)
def _ball_par(nchunks, m, bp, unseen, cur, nxt):
    S = m.next_state.shape[0]
    changes = np.zeros(nchunks)
    for c in prange(nchunks):
        changes[c] = _ball_rows(c * S // nchunks, (c + 1) * S // nchunks, m, bp, unseen, cur, nxt)
    return changes.max()


@njit(cache=True)
def _ball_sweep(m, bp, nchunks, cur, nxt):
    """One synchronous L1-ball Q-M / M-Q-M sweep from ``cur`` into ``nxt``; a state the slots do not
    list is worth the extremes ``r_hi + gamma max V_UB`` and ``r_lo + gamma min V_LB``."""
    unseen = np.empty(2)
    unseen[0] = (bp.r_hi + bp.ub_shift) + cur.v[:, 0].max()
    unseen[1] = (bp.r_lo + bp.lb_shift) + cur.v[:, 1].min()
    if nchunks == 1:
        S = m.next_state.shape[0]
        return _ball_rows(S - S, S, m, bp, unseen, cur, nxt)  # S - S: see _pm_sweep
    return _ball_par(nchunks, m, bp, unseen, cur, nxt)


def ball_sweep(m, bp, ub, lb, nchunks: int = 1):
    """One L1-ball Q-M (``bp.monotone=False``) or M-Q-M sweep of ``(ub, lb)`` ``(S, A)`` over the
    :class:`~qmanip.kernels.records.BallArrays` ``m``; returns ``(ub', lb')``."""
    from qmanip.kernels.bounds import _bound_tables, _bound_values

    cur, nxt = _bound_tables(ub, lb)
    _bound_values(cur, m.terminal, bp.gamma)
    _ball_sweep(m, bp, int(nchunks), cur, nxt)
    return nxt.ub, nxt.lb
