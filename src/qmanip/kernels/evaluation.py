"""The evaluation half of the sources' modified policy iteration: the greedy policies, their
Jacobi evaluation sweeps in blocks (the same bits on any number of threads), the constant-mode
shift, and the exact solve of a policy for discounts next to 1.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import prange

from qmanip.kernels.jitcache import njit
from qmanip.kernels.loops import _ahead
from qmanip.kernels.prefetch import prefetch


@njit(cache=True, nogil=True, inline="always")
def _pm_adopt(work, c, s, a, m):
    # channel c's greedy action at state s is a: where it changed, record it and copy its slots
    # from the model m; returns 1 if it changed, else 0. Indexes m's arrays and takes no row
    # views: views passed to a call cost reference counts on both threads (10^7-cell grid:
    # 0.53 s a full sweep with them, 0.25 s without)
    if work.policy[c, s] == a:
        return 0
    work.policy[c, s] = a
    for k in range(m.next_state.shape[2]):
        work.next_state[c, s, k] = m.next_state[s, a, k]
        work.prob[c, s, k] = m.prob[s, a, k]
        work.reward[c, s, k] = m.reward[s, a, k]
    return 1


class EvalWork(NamedTuple):
    """The sources' policy evaluation's work arrays.

    - ``policy`` ``(2, S)``: the greedy action of each channel (``-1`` before the first round);
    - ``next_state``, ``prob``, ``reward`` ``(2, S, K)``: that action's slots, copied when it
      changes, so that an evaluation sweep streams them instead of reading one scattered row of
      each ``(S, A, K)`` array per state (10^6 random states, A = K = 9: 0.08 s a sweep against
      0.28 s);
    - ``values``, ``spare`` ``(2, S)``: gamma times each channel's values during the evaluation,
      one channel contiguous (a sweep evaluates one channel after the other, and one channel's
      values stay in the caches better than both interleaved);
    - ``last`` ``(2,)``: the last full sweep's residuals;
    - ``extrapolating`` ``(1,)`` bool: whether the evaluation still shifts the values by its
      estimate of the slowest (constant) error mode;
    - ``best_residual`` ``(1,)``: the lowest full-sweep residual so far;
    - ``stalls`` ``(1,)`` int64: the full sweeps since that lowest residual;
    - ``adopted`` ``(1,)``: how many entries of ``policy`` the last full sweep changed when it
      adopted the greedy actions of the Q it wrote, or -1 when ``policy`` is not yet greedy for
      the current Q (a fresh start)."""

    policy: np.ndarray
    next_state: np.ndarray
    prob: np.ndarray
    reward: np.ndarray
    values: np.ndarray
    spare: np.ndarray
    last: np.ndarray
    extrapolating: np.ndarray
    best_residual: np.ndarray
    stalls: np.ndarray
    adopted: np.ndarray


def eval_work(S: int, K: int, index_dtype) -> EvalWork:
    """Fresh :class:`EvalWork` for ``S`` states of ``K`` slots, successors of ``index_dtype``."""
    return EvalWork(np.full((2, S), -1, np.int64), np.empty((2, S, K), index_dtype), np.empty((2, S, K)),
                    np.empty((2, S, K)), np.empty((2, S)), np.empty((2, S)), np.full(2, np.inf),
                    np.ones(1, np.bool_), np.full(1, np.inf), np.zeros(1, np.int64), np.full(1, -1, np.int64))


@njit(cache=True, nogil=True)
def _pm_greedy_rows(lo, hi, m, q, work):
    # policy[c, s] = the first action of largest q[c, s] for the states lo..hi, its slots copied
    # where it changed; returns how many entries changed
    A = q.shape[2]
    changed = 0
    for c in range(2):
        for s in range(lo, hi):
            best = 0
            for a in range(1, A):
                if q[c, s, a] > q[c, s, best]:
                    best = a
            changed += _pm_adopt(work, c, s, best, m)
    return changed


@njit(cache=True, parallel=True)
def _pm_greedy_par(nchunks, m, q, work):
    S = q.shape[1]
    per = np.zeros(nchunks, np.int64)
    for c in prange(nchunks):
        per[c] = _pm_greedy_rows(c * S // nchunks, (c + 1) * S // nchunks, m, q, work)
    return per.sum()


@njit(cache=True)
def _pm_greedy(nchunks, m, q, work):
    """The greedy policies of ``q`` ``(2, S, A)`` into ``work`` (:func:`_pm_greedy_rows`); returns
    how many entries changed."""
    if nchunks == 1:
        S = q.shape[1]
        return _pm_greedy_rows(S - S, S, m, q, work)
    return _pm_greedy_par(nchunks, m, q, work)


@njit(cache=True)
def _pm_policy(nchunks, m, q, work):
    """Make ``work.policy`` greedy for ``q``: what the last full sweep adopted, or on a fresh start
    :func:`_pm_greedy`; returns how many entries changed."""
    if work.adopted[0] >= 0:
        changed = work.adopted[0]
    else:
        changed = _pm_greedy(nchunks, m, q, work)
    work.adopted[0] = -1
    return changed


#: States per block of the evaluation sweep's sums of changes (:func:`_pm_eval_sweep`): fixed,
#: so that the sums are the same whatever the threads.
SUM_BLOCK = 1 << 14


@njit(cache=True, nogil=True, error_model="numpy")
def _pm_eval_rows(lo, hi, terminal, work, gamma, c, v_in, v_out):
    # one evaluation sweep of channel c's greedy policy over the states lo..hi, from its copied
    # slots: v (2, S) = gamma * V; returns the largest |change| and the sum of the changes over
    # the live states, added in state order
    K = work.next_state.shape[2]
    sign = 1.0 if c == 0 else -1.0
    vi, vo = v_in[c], v_out[c]
    ns, pr, rw = work.next_state[c], work.prob[c], work.reward[c]
    ahead = _ahead(K)
    moved = 0.0
    total = 0.0
    for s in range(lo, hi):
        if terminal[s]:
            vo[s] = 0.0
            continue
        t = min(s + ahead, hi - 1)
        acc = 0.0
        for k in range(K):
            prefetch(vi, ns[t, k])
            p = pr[s, k]
            if p != 0.0:
                acc += p * (sign * rw[s, k] + vi[ns[s, k]])
        vo[s] = gamma * acc
        d = vo[s] - vi[s]
        moved = max(moved, abs(d))
        total += d
    return moved, total


@njit(cache=True, nogil=True, inline="always")
def _pm_eval_block(b, c, terminal, work, gamma, v_in, v_out, per):
    # per[b, c] = (largest |change|, sum of changes) of channel c over block b's states
    S = v_in.shape[1]
    per[b, c, 0], per[b, c, 1] = _pm_eval_rows(b * SUM_BLOCK, min(S, (b + 1) * SUM_BLOCK), terminal, work, gamma,
                                               c, v_in, v_out)


@njit(cache=True, parallel=True)
def _pm_eval_par(terminal, work, gamma, v_in, v_out, per):
    for c in range(2):  # all threads on one channel's values, then on the other's
        for b in prange(per.shape[0]):
            _pm_eval_block(b, c, terminal, work, gamma, v_in, v_out, per)


@njit(cache=True)
def _pm_eval_sweep(nchunks, terminal, work, gamma, v_in, v_out, moved, total):
    """One evaluation sweep of both channels' greedy policies from ``v_in`` into ``v_out``
    ``(2, S)``; ``moved`` ``(2,)`` gets each channel's largest change and ``total`` ``(2,)`` the
    sum of its changes over the live states, in blocks of :data:`SUM_BLOCK` states, each added in
    state order and the blocks in order: the same bits serial (``nchunks == 1``) and on any
    number of threads."""
    S = v_in.shape[1]
    per = np.empty(((S + SUM_BLOCK - 1) // SUM_BLOCK, 2, 2))
    if nchunks == 1:
        for b in range(per.shape[0]):
            for c in range(2):
                _pm_eval_block(b, c, terminal, work, gamma, v_in, v_out, per)
    else:
        _pm_eval_par(terminal, work, gamma, v_in, v_out, per)
    for c in range(2):
        moved[c] = 0.0
        total[c] = 0.0
        for b in range(per.shape[0]):
            moved[c] = max(moved[c], per[b, c, 0])
            total[c] += per[b, c, 1]


@njit(cache=True, nogil=True)
def _pm_transpose_rows(lo, hi, v, w, back):
    for s in range(lo, hi):
        if back:
            v[s, 0] = w[0, s]
            v[s, 1] = w[1, s]
        else:
            w[0, s] = v[s, 0]
            w[1, s] = v[s, 1]


@njit(cache=True, parallel=True)
def _pm_transpose_par(nchunks, v, w, back):
    S = v.shape[0]
    for c in prange(nchunks):
        _pm_transpose_rows(c * S // nchunks, (c + 1) * S // nchunks, v, w, back)


@njit(cache=True)
def _pm_transpose(nchunks, v, w, back):
    """``w`` ``(2, S)`` = ``v`` ``(S, 2)`` transposed, or with ``back`` the other way."""
    if nchunks == 1:
        S = v.shape[0]
        _pm_transpose_rows(S - S, S, v, w, back)
    else:
        _pm_transpose_par(nchunks, v, w, back)


@njit(cache=True, nogil=True)
def _pm_shift_rows(lo, hi, terminal, v, shift):
    for s in range(lo, hi):
        if not terminal[s]:
            v[0, s] += shift[0]
            v[1, s] += shift[1]


@njit(cache=True, parallel=True)
def _pm_shift_par(nchunks, terminal, v, shift):
    """``v[c, s] += shift[c]`` on every live state ``s`` (``v`` ``(2, S)``)."""
    S = v.shape[1]
    for c in prange(nchunks):
        _pm_shift_rows(c * S // nchunks, (c + 1) * S // nchunks, terminal, v, shift)


#: The sources' modified policy iteration evaluates each policy exactly, by a dense solve of
#: ``(I - gamma P_pi) w = gamma r_pi`` (policy iteration), on problems of at most this many states
#: with a discount above :data:`EXTRAPOLATE_MAX_GAMMA`: there sweeps cut the error of a fixed
#: policy only gamma-fold, so before this a 5-state problem at gamma 1 - 1e-12 ran its 10^6-round
#: cap (about 3 s) to an error near the values' own size.
DENSE_EVAL_STATES = 64


@njit(cache=True, nogil=True, error_model="numpy")
def _pm_solve_policy(m, gamma, policy, w):
    """``w[:, c]`` = ``gamma V`` of the policy ``policy[c]`` (``(2, S)``) of both channels (reward
    ``+R`` and ``-R``): Gaussian elimination with partial pivoting of the dense ``(S, S)``
    system, terminal states 0. Serial and in a fixed order, so the same bits with any threads."""
    S, _, K = m.next_state.shape
    M = np.empty((S, S))
    b = np.empty(S)
    for c in range(2):
        sign = 1.0 if c == 0 else -1.0
        M[:, :] = 0.0
        for s in range(S):
            M[s, s] = 1.0
            b[s] = 0.0
            if m.terminal[s]:
                continue
            a = policy[c, s]
            for k in range(K):
                p = m.prob[s, a, k]
                if p != 0.0:
                    b[s] += p * sign * m.reward[s, a, k]
                    M[s, m.next_state[s, a, k]] -= gamma * p
            b[s] *= gamma
        for j in range(S):  # forward elimination
            piv = j
            for i in range(j + 1, S):
                if abs(M[i, j]) > abs(M[piv, j]):
                    piv = i
            if piv != j:
                for col in range(S):
                    M[j, col], M[piv, col] = M[piv, col], M[j, col]
                b[j], b[piv] = b[piv], b[j]
            if M[j, j] == 0.0:
                continue  # singular only at gamma 1; the residual proves whatever comes out
            for i in range(j + 1, S):
                f = M[i, j] / M[j, j]
                if f != 0.0:
                    for col in range(j, S):
                        M[i, col] -= f * M[j, col]
                    b[i] -= f * b[j]
        for j in range(S - 1, -1, -1):  # back substitution
            acc = b[j]
            for col in range(j + 1, S):
                acc -= M[j, col] * w[col, c]
            w[j, c] = acc / M[j, j] if M[j, j] != 0.0 else 0.0
        for s in range(S):
            if m.terminal[s]:
                w[s, c] = 0.0
