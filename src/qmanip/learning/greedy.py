"""Greedy action selection over a seed's kept actions, shared by the loop and its evaluation.

A seed reads its greedy actions through a :class:`Greedy` record: the kept action indices of
each state first, and optionally GPI values acted on beside Q (``max(Q, gpi)``). Ties go to
the first kept action, or (:func:`greedy_random`) uniformly at random among the tied ones.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from qmanip.kernels.jitcache import njit  # numba.njit with qmanip's own cache (safe for processes compiling at once)
from qmanip.kernels.sampling import uniform

__all__ = ["Greedy", "value", "greedy", "greedy_random", "act_greedy"]


class Greedy(NamedTuple):
    """How one seed reads its greedy actions: ``kept`` ``(S, A)`` kept action indices first,
    ``n_kept`` ``(S,)``, and ``gpi`` ``(S, A)`` values acted on beside Q when ``use_gpi``."""

    kept: np.ndarray
    n_kept: np.ndarray
    gpi: np.ndarray
    use_gpi: bool


@njit(inline="always")
def value(q, gr, s, a, use_gpi):
    return max(q[s, a], gr.gpi[s, a]) if use_gpi else q[s, a]


@njit(inline="always")
def greedy(q, gr, s, use_gpi):
    """The kept action of largest ``q`` (or ``max(q, gpi)``) at ``s``, the first on ties."""
    kept = gr.kept[s]
    best = kept[0]
    bv = value(q, gr, s, best, use_gpi)
    for i in range(1, gr.n_kept[s]):
        a = kept[i]
        v = value(q, gr, s, a, use_gpi)
        if v > bv:
            bv = v
            best = a
    return best


@njit(inline="always")
def greedy_random(q, gr, s, rng):
    """:func:`greedy` with ties broken uniformly at random (draws only on a tie)."""
    use = gr.use_gpi
    best = greedy(q, gr, s, use)
    bv = value(q, gr, s, best, use)
    kept = gr.kept[s]
    ties = 0
    for i in range(gr.n_kept[s]):
        if value(q, gr, s, kept[i], use) == bv:
            ties += 1
    if ties == 1:
        return best
    pick = int(uniform(rng) * ties)
    for i in range(gr.n_kept[s]):
        a = kept[i]
        if value(q, gr, s, a, use) == bv:
            if pick == 0:
                return a
            pick -= 1
    return best


@njit(inline="always")
def act_greedy(q, gr, s, policy_s, random_ties, rng):
    """The greedy action: the cached ``policy_s``, or a fresh draw among ties."""
    if random_ties:
        return greedy_random(q, gr, s, rng)
    return policy_s
