"""The stochastic branching factor (SBF) procedure (paper, appendix "MDP Generation").

For each ``(s, a)`` (``mode="paper"``, the default): draw ``k`` uniformly from ``1..SBF``
(capped at the support size), keep the most probable successor plus ``k - 1`` others drawn
without replacement from the rest of the support, and renormalise. ``mode="top"`` follows
the paper's reference code instead: one ``k`` per *state*, keeping the ``k`` most probable
successors of each of its actions. SBF=1 makes the dynamics deterministic.
"""

from __future__ import annotations

import numpy as np

from ..problem import Problem

__all__ = ["apply_sbf", "SBF_MODES"]

SBF_MODES = ("paper", "top")


def apply_sbf(problem: Problem, sbf: int, seed: int | np.random.Generator | None = 0,
              mode: str = "paper") -> Problem:
    """A new Problem whose every ``(s, a)`` keeps ``1..sbf`` of its successors (see module doc).

    The result has ``K = min(sbf, problem.K)`` slots, the kept most probable successor
    first. Whole-array operations: memory ``O(S A K)``.
    """
    if isinstance(sbf, bool) or not isinstance(sbf, (int, np.integer)) or sbf < 1:
        raise ValueError(f"sbf: expected an integer >= 1, got {sbf!r}")
    if mode not in SBF_MODES:
        raise ValueError(f"sbf_mode: expected one of {SBF_MODES}, got {mode!r}")
    rng = np.random.default_rng(seed)
    S, A, K = problem.next_state.shape
    prob = problem.prob
    support = prob > 0
    count = support.sum(axis=2)                                  # (S, A)
    top = np.argmax(prob, axis=2)                                # most probable slot, first on ties
    if mode == "paper":
        k = rng.integers(1, sbf + 1, size=(S, A))
        key = rng.random((S, A, K))                              # random order of the other successors
    else:
        k = np.broadcast_to(rng.integers(1, sbf + 1, size=(S, 1)), (S, A))
        key = -prob                                              # most probable first
    k = np.minimum(k, np.maximum(count, 1))
    key = np.where(support, key, np.inf)                         # padded slots last
    np.put_along_axis(key, top[..., None], -np.inf, axis=2)      # the most probable slot first
    order = np.argsort(key, axis=2, kind="stable")[:, :, : min(sbf, K)]
    kept = np.arange(order.shape[2])[None, None, :] < k[..., None]
    new_prob = np.where(kept, np.take_along_axis(prob, order, axis=2), 0.0)
    new_prob /= new_prob.sum(axis=2, keepdims=True)
    new_next = np.take_along_axis(problem.next_state, order, axis=2)
    new_next = np.where(kept, new_next, new_next[:, :, :1])
    idx = np.broadcast_to(order, (problem.n_sources,) + order.shape)
    new_rew = np.where(kept, np.take_along_axis(problem.source_rewards, idx, axis=3), 0.0)
    term = problem.terminal
    # terminal rows are never read; keep them a valid self-loop
    new_prob[term] = 0.0
    new_prob[term, :, 0] = 1.0
    new_next[term] = np.arange(S)[term, None, None]
    return problem.replace(next_state=new_next, prob=new_prob, source_rewards=new_rew)
