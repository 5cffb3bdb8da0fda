"""Interval Q-M / M-Q-M: the inner maximisation and minimisation over the probability intervals,
by the LP's dual at every candidate threshold (:func:`interval_mass`), with the greedy as its
fallback and check.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from qmanip.kernels.bounds import _bound_tables, _bound_values, _store, _zero_state, bound_iterate
from qmanip.kernels.jitcache import njit
from qmanip.kernels.loops import _ahead
from qmanip.kernels.prefetch import prefetch
from qmanip.kernels.records import BoundParams, IntervalArrays

__all__ = ["interval_iterate", "interval_sweep"]


@njit(cache=True, nogil=True, error_model="numpy")
def greedy_mass(vals, width, order, n, rest, best_first):
    """Extra value from giving ``rest`` mass on top of the lower ends: to the largest
    ``vals`` first (``best_first``) or the smallest first, at most ``width`` each; equal values
    in index order (a stable sort's order). ``order`` ``(>= n,)`` is scratch."""
    if rest <= 0.0:
        return 0.0
    # order[r] = the item of rank r, each rank counted by comparisons without branches: two
    # insertion sorts per state-action pair, whose mispredicted branches were the interval
    # sweep's cost, took twice as long (130 ns a call on 9 successors against 66)
    for k in range(n):
        x = vals[k]
        r = 0
        if best_first:
            for j in range(k):
                r += vals[j] >= x
            for j in range(k + 1, n):
                r += vals[j] > x
        else:
            for j in range(k):
                r += vals[j] <= x
            for j in range(k + 1, n):
                r += vals[j] < x
        order[r] = k
    extra = 0.0
    m = rest
    for i in range(n):
        if m <= 0.0:
            break
        k = order[i]
        give = width[k] if width[k] < m else m
        extra += give * vals[k]
        m -= give
    if m > 0.0 and n > 0:  # rounding left some mass: the extreme value takes it (conservative)
        extra += m * vals[order[0]]
    return extra


@njit(cache=True, nogil=True)
def mass_width(n):
    """The length :func:`interval_mass` needs of its item and scratch arrays for ``n`` items:
    ``n`` rounded up to a multiple of 8 (whole vectors of candidates) and of 3 (items a pass)."""
    return max((n + 7) // 8 * 8, (n + 2) // 3 * 3)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _hinge3(acc, item, cand, nn, first):
    """``acc[0][j]`` (+)= ``sum w_i (u_i - bu_j)^+`` and ``acc[1][j]`` (+)= ``sum w_i (bl_j - l_i)^+``
    over three items, ``item = (u0, l0, w0, u1, l1, w1, u2, l2, w2)``, for every candidate
    ``j < nn`` of ``cand = (bu, bl)``: three items a pass (read once, as scalars), added in a fixed
    order, so the sums are the same at any vector width."""
    u0, l0, w0, u1, l1, w1, u2, l2, w2 = item
    bu, bl = cand
    accu, accl = acc
    for j in range(nn):
        cu = bu[j]
        cl = bl[j]
        a0 = u0 - cu
        a1 = u1 - cu
        a2 = u2 - cu
        b0 = cl - l0
        b1 = cl - l1
        b2 = cl - l2
        tu = (w0 * (a0 if a0 > 0.0 else 0.0) + w1 * (a1 if a1 > 0.0 else 0.0)) + w2 * (a2 if a2 > 0.0 else 0.0)
        tl = (w0 * (b0 if b0 > 0.0 else 0.0) + w1 * (b1 if b1 > 0.0 else 0.0)) + w2 * (b2 if b2 > 0.0 else 0.0)
        if first:
            accu[j] = tu
            accl[j] = tl
        else:
            accu[j] += tu
            accl[j] += tl


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def interval_mass(items, n, rest, wsum, ends, work):
    """``(max, min)`` over ``q`` with ``0 <= q <= w`` and ``sum q = rest`` of ``sum q bu`` and of
    ``sum q bl``: the extra value of the mass left above the lower ends. ``items = (bu, bl, w)``:
    the ``n`` items, in arrays at least :func:`mass_width` ``(n)`` long (the entries from ``n``
    on are scratch); ``wsum`` the widths' sum, ``ends = (max bu, min bl)``;
    ``work = (accu, accl, order)``: scratch, as long and ``(>= n,)``.

    By LP duality the max is ``min_lam lam rest + sum_i w_i (bu_i - lam)^+`` (at any ``lam`` an
    upper bound), a convex piecewise linear function of ``lam`` whose minimum lies at one of the
    ``bu_j``. Every candidate is evaluated: ``n^2`` hinge terms vectorised over the candidates, no
    sort. Each candidate's value is taken relative to ``top rest`` (the candidate ``top``, whose
    terms are all exactly 0), so where one item can take all the mass (the support model) the
    result is ``top rest`` exactly, as the greedy's. The min is ``max_lam lam rest - sum_i w_i
    (lam - bl_i)^+``, relative to ``bottom rest``. The value is the greedy's (:func:`greedy_mass`)
    up to rounding: ``n + 2`` roundings of a value at most 3 times the values' scale. Where the
    widths cannot hold ``rest`` (``wsum < rest``, by rounding), the greedy, which gives the
    remainder to the extreme value (conservative), decides."""
    bu, bl, w = items
    top, bottom = ends
    accu, accl, order = work
    eu = 0.0
    el = 0.0
    if rest > 0.0 and wsum < rest:
        eu = greedy_mass(bu, w, order, n, rest, True)
        el = greedy_mass(bl, w, order, n, rest, False)
    elif rest > 0.0:
        n3 = (n + 2) // 3 * 3
        for i in range(n, n3):  # items of zero width: their terms are 0
            w[i] = 0.0
            bu[i] = bu[0]
            bl[i] = bl[0]
        nn = (n + 7) // 8 * 8  # whole vectors of candidates: those from n on are summed, never used
        for i in range(0, n3, 3):
            _hinge3((accu, accl), (bu[i], bl[i], w[i], bu[i + 1], bl[i + 1], w[i + 1], bu[i + 2], bl[i + 2], w[i + 2]),
                    (bu, bl), nn, i == 0)
        gu = np.inf
        gl = -np.inf
        for j in range(n):
            gu = min(gu, accu[j] - (top - bu[j]) * rest)
            gl = max(gl, (bl[j] - bottom) * rest - accl[j])
        eu = top * rest + gu
        el = bottom * rest + gl
    return eu, el


@njit(cache=True, nogil=True, error_model="numpy")
def _interval_rows(lo_s, hi_s, m, bp, unseen, cur, nxt):
    # unseen: (2,) the backed-up values of unseen successors, for UB and LB
    A = m.next_state.shape[1]
    K = m.next_state.shape[2]
    v_in = cur.v
    width = mass_width(K + 1)  # K successors and the unseen mass
    bu = np.zeros(width)
    bl = np.zeros(width)
    w = np.zeros(width)
    accu = np.zeros(width)
    accl = np.zeros(width)
    order = np.empty(K + 1, dtype=np.int64)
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
            wsum = 0.0
            top = -np.inf
            bottom = np.inf
            for k in range(K):
                prefetch(v_in, m.next_state[t, a, k])
                h = m.hi[s, a, k]
                if h > 0.0:
                    j = m.next_state[s, a, k]
                    r = m.reward[s, a, k]
                    x = (r + bp.ub_shift) + v_in[j, 0]
                    y = (r + bp.lb_shift) + v_in[j, 1]
                    p = m.lo[s, a, k]
                    bu[n] = x
                    bl[n] = y
                    w[n] = h - p
                    base_u += p * x
                    base_l += p * y
                    mass += p
                    wsum += h - p
                    top = max(top, x)
                    bottom = min(bottom, y)
                    n += 1
            if m.miss[s, a] > 0.0:
                bu[n] = unseen[0]
                bl[n] = unseen[1]
                w[n] = m.miss[s, a]
                wsum += m.miss[s, a]
                top = max(top, unseen[0])
                bottom = min(bottom, unseen[1])
                n += 1
            if n == 0:  # nothing known: keep the start
                u = cur.ub[s, a]
                l = cur.lb[s, a]
            else:
                eu, el = interval_mass((bu, bl, w), n, 1.0 - mass, wsum, (top, bottom), (accu, accl, order))
                u = base_u + eu
                l = base_l + el
            change, vu, vl = _store(s, a, (u, l), bp.monotone, cur, nxt, (change, vu, vl))
        nxt.v[s, 0] = bp.gamma * vu
        nxt.v[s, 1] = bp.gamma * vl
    return change


@njit(cache=True, parallel=True)
def _interval_par(nchunks, m, bp, unseen, cur, nxt):
    S = m.next_state.shape[0]
    changes = np.zeros(nchunks)
    for c in prange(nchunks):
        changes[c] = _interval_rows(c * S // nchunks, (c + 1) * S // nchunks, m, bp, unseen, cur, nxt)
    return changes.max()


@njit(cache=True)
def _interval_sweep(m, bp, nchunks, cur, nxt):
    """One synchronous interval Q-M / M-Q-M sweep from ``cur`` into ``nxt``; an unseen successor
    is worth the extremes ``r_hi + gamma max V_UB`` and ``r_lo + gamma min V_LB``."""
    unseen = np.empty(2)
    unseen[0] = (bp.r_hi + bp.ub_shift) + cur.v[:, 0].max()
    unseen[1] = (bp.r_lo + bp.lb_shift) + cur.v[:, 1].min()
    if nchunks == 1:
        S = m.next_state.shape[0]
        return _interval_rows(S - S, S, m, bp, unseen, cur, nxt)  # S - S: see _pm_sweep
    return _interval_par(nchunks, m, bp, unseen, cur, nxt)


def interval_iterate(m: IntervalArrays, bp: BoundParams, ub0, lb0, tol: float, max_sweeps: int, nchunks: int, *,
                     progress=None, trace=None):
    """Interval Q-M (``bp.monotone=False``) or M-Q-M sweeps until the change is ``<= tol``;
    ``progress(sweeps, change)``, if given, is called every few sweeps; ``trace`` (length
    ``max_sweeps`` or 0, default 0) receives the change of every sweep. The loop is
    :func:`qmanip.kernels.bounds.bound_iterate`'s, which runs this family's sweep on
    :class:`IntervalArrays`.

    Returns ``(ub, lb, sweeps, last_change)``.
    """
    trace = np.zeros(0) if trace is None else trace
    return bound_iterate(m, bp, ub0, lb0, tol, max_sweeps, nchunks, trace, progress=progress)


def interval_sweep(m: IntervalArrays, bp: BoundParams, ub, lb, nchunks: int = 1):
    """One interval Q-M (``bp.monotone=False``) or M-Q-M sweep of ``(ub, lb)``; returns ``(ub', lb')``."""
    cur, nxt = _bound_tables(ub, lb)
    _bound_values(cur, m.terminal, bp.gamma)
    _interval_sweep(m, bp, int(nchunks), cur, nxt)
    return nxt.ub, nxt.lb
