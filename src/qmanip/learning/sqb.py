"""Clipping of the loop's updates: into fixed bounds (``mqm-clip``), or the SQB baseline's
(Adamczyk et al. 2024) bounds recomputed from an empirical model during learning, as the paper
describes them or as the authors' code computes them.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from qmanip.kernels.jitcache import njit  # numba.njit with qmanip's own cache (safe for processes compiling at once)

__all__ = ["CLIP_NONE", "CLIP_STATIC", "CLIP_SQB", "CLIP_SQB_REFERENCE", "Sqb", "sqb_refresh", "sqb_reference_bounds",
           "refresh_and_clip"]

#: Clipping of the updated Q value: none; into fixed bounds (``mqm-clip``); into SQB's bounds
#: from the current estimate, recomputed at every refresh; the authors' SQB.
CLIP_NONE, CLIP_STATIC, CLIP_SQB, CLIP_SQB_REFERENCE = 0, 1, 2, 3


class Sqb(NamedTuple):
    """One seed's clipping state: the bounds ``lo``, ``hi`` ``(S, A)`` updates are clipped into, and
    SQB's empirical model, transition ``counts`` ``(S, A, K)`` and the last reward of each pair
    ``rewards`` ``(S, A)`` (``(1, 1, 1)`` and ``(1, 1)`` when unused)."""

    counts: np.ndarray
    rewards: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


@njit(inline="always")
def _visits(counts, s, a):
    """How often the pair ``(s, a)`` was tried: the sum of its counts, in slot order."""
    n = 0.0
    for k in range(counts.shape[2]):
        n += counts[s, a, k]
    return n


@njit(cache=True)
def sqb_refresh(mdp, sqb, q, gamma):
    """SQB's bounds (Adamczyk et al. 2024, hard-max case) from the Bellman residual of ``q``
    on the empirical model ``counts`` ``(S, A, K)`` (transition counts, or true probabilities),
    in place: the previous bounds are replaced, never intersected.

    The empirical model is completed so that it is an MDP: a pair never tried keeps residual
    0 (any model whose reward makes its backup equal ``q`` there), as does a terminal state.
    With ``T q`` the backup and ``delta = T q - q`` over all pairs, every ``Q*`` of that model
    satisfies ``T q + gamma min(delta) / (1 - gamma) <= Q* <= T q + gamma max(delta) / (1 - gamma)``;
    tried pairs get these bounds, the others ``(-inf, inf)`` (in ``sqb.lo``, ``sqb.hi``).
    """
    next_state, reward, terminal, counts, lo, hi = mdp.next_state, mdp.reward, mdp.terminal, sqb.counts, sqb.lo, sqb.hi
    S, A, K = next_state.shape
    dmin = 0.0
    dmax = 0.0
    backup = np.full((S, A), np.nan)
    for s in range(S):
        if terminal[s]:
            continue
        for a in range(A):
            n = _visits(counts, s, a)
            if n == 0:
                continue
            acc = 0.0
            for k in range(K):
                c = counts[s, a, k]
                if c != 0.0:
                    j = next_state[s, a, k]
                    v = 0.0
                    if not terminal[j]:
                        v = q[j, 0]
                        for b in range(1, A):
                            if q[j, b] > v:
                                v = q[j, b]
                    acc += c * (reward[s, a, k] + gamma * v)
            t = acc / n
            backup[s, a] = t
            d = t - q[s, a]
            if d < dmin:
                dmin = d
            if d > dmax:
                dmax = d
    for s in range(S):
        for a in range(A):
            t = backup[s, a]
            if t == t:  # tried
                lo[s, a] = t + gamma * dmin / (1.0 - gamma)
                hi[s, a] = t + gamma * dmax / (1.0 - gamma)
            else:
                lo[s, a] = -np.inf
                hi[s, a] = np.inf


@njit(cache=True)
def sqb_reference_bounds(mdp, sqb, q, gamma, beta):
    """The authors' SQB bounds, in place (replaced at every call), as their code computes them.

    ``rtab`` ``(S, A)``: the last reward seen on each pair (0 if never tried); ``counts``
    ``(S, A, K)``. With ``pi`` the softmax of ``beta q`` and ``qc = q - (max q + min q) / 2``, their
    soft backup reads ``Qj(s', a') = log(pi(a'|s') sum_{s,a} P(s'|s,a) exp(beta qc(s,a)) + 1e-12) / beta``
    (the successor's index where the textbook backup has the predecessor's); then
    ``delta = rtab + gamma Qj - q`` (0 at terminal states), ``L = q + delta + gamma min(delta) / (1 - gamma)``
    and ``U = q + delta + gamma max(delta) / (1 - gamma)``, clipped to ``[min rtab, max rtab] / (1 - gamma)``
    (``rtab`` is ``sqb.rewards``, ``counts`` ``sqb.counts``; the bounds go into ``sqb.lo``, ``sqb.hi``).
    """
    next_state, terminal, counts, rtab, lo, hi = mdp.next_state, mdp.terminal, sqb.counts, sqb.rewards, sqb.lo, sqb.hi
    S, A, K = next_state.shape
    qmax = q.max()
    qmin = q.min()
    base = 0.5 * (qmax + qmin)
    into = np.zeros(S)
    for s in range(S):
        for a in range(A):
            n = _visits(counts, s, a)
            if n == 0.0:
                continue
            w = np.exp(beta * (q[s, a] - base)) / n
            for k in range(K):
                c = counts[s, a, k]
                if c != 0.0:
                    into[next_state[s, a, k]] += c * w
    delta = np.zeros((S, A))
    for s in range(S):
        if terminal[s]:
            continue
        m = q[s].max()
        z = 0.0
        for a in range(A):
            z += np.exp(beta * (q[s, a] - m))
        for a in range(A):
            pi = np.exp(beta * (q[s, a] - m)) / z
            qj = np.log(pi * into[s] + 1e-12) / beta
            delta[s, a] = rtab[s, a] + gamma * qj - q[s, a]
    dmin = delta.min()
    dmax = delta.max()
    rlo = rtab.min() / (1.0 - gamma)
    rhi = rtab.max() / (1.0 - gamma)
    for s in range(S):
        for a in range(A):
            lo[s, a] = max(q[s, a] + delta[s, a] + gamma * dmin / (1.0 - gamma), rlo)
            hi[s, a] = min(q[s, a] + delta[s, a] + gamma * dmax / (1.0 - gamma), rhi)


@njit(cache=True)
def refresh_and_clip(step, r, td, new, mdp, q, sqb, sc):
    """SQB's bookkeeping for one update ``step = (t, s, a, k)`` (model counts, refreshes) and the
    clipped value."""
    t, s, a, k = step
    lo, hi = sqb.lo, sqb.hi
    if sc.clip_mode == CLIP_SQB or sc.clip_mode == CLIP_SQB_REFERENCE:
        sqb.counts[s, a, k] += 1.0
        sqb.rewards[s, a] = r
        if (t + 1) % sc.refresh == 0 and t + 1 > sc.refresh_after:
            if sc.clip_mode == CLIP_SQB:
                sqb_refresh(mdp, sqb, q, sc.gamma)
            else:
                sqb_reference_bounds(mdp, sqb, q, sc.gamma, sc.sqb_beta)
    if sc.clip_mode == CLIP_SQB_REFERENCE and not (lo[s, a] > -np.inf and hi[s, a] < np.inf and td > sc.clip_gate):
        return new
    if new < lo[s, a]:
        new = lo[s, a]
    if new > hi[s, a]:
        new = hi[s, a]
    return new
