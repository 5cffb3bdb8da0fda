"""The stochastic branching factor (SBF) procedure (paper, appendix "MDP Generation").

For each ``(s, a)`` (``mode="paper"``, the default): draw ``k`` uniformly from ``1..SBF``
(capped at the support size), keep the most probable successor plus ``k - 1`` others drawn
without replacement from the rest of the support, and renormalise. ``mode="top"`` follows
the paper's reference code instead: one ``k`` per *state*, keeping the ``k`` most probable
successors of each of its actions. ``mode="reference"`` is that rule with the authors' exact
tie order: the last ``k`` entries of NumPy's default ``argsort`` of the dense row
``T[s, a, :]`` (zero entries dropped), so that equal probabilities are broken as their code
breaks them (dense rows: for problems up to :data:`DENSE_SBF_STATES` states). SBF=1 makes the
dynamics deterministic.
"""

from __future__ import annotations

import numpy as np

from qmanip.model.problem import Problem

__all__ = ["apply_sbf", "SBF_MODES"]

SBF_MODES = ("paper", "top", "reference")

#: ``mode="reference"`` builds dense ``(S, A, S)`` rows: allowed up to this many states.
DENSE_SBF_STATES = 5000


def _reference_keep(problem: Problem, k: np.ndarray) -> np.ndarray:
    """Bool ``(S, A, K)``: the slots among the last ``k[s]`` of ``argsort(T[s, a, :])``."""
    S, A, K = problem.next_state.shape
    if S > DENSE_SBF_STATES:
        raise ValueError(f"sbf_mode: 'reference' sorts dense rows; allowed up to {DENSE_SBF_STATES} states, got {S}")
    dense = np.zeros((S, A, S))
    s_idx = np.broadcast_to(np.arange(S)[:, None, None], (S, A, K))
    a_idx = np.broadcast_to(np.arange(A)[None, :, None], (S, A, K))
    np.add.at(dense, (s_idx, a_idx, problem.next_state), problem.prob)
    rank = np.argsort(np.argsort(dense, axis=2), axis=2)       # position of each state in argsort order
    slot_rank = np.take_along_axis(rank, problem.next_state.astype(np.int64), axis=2)
    return (slot_rank >= S - k[:, :, None]) & (problem.prob > 0)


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
    if mode == "reference":
        keep = _reference_keep(problem, np.broadcast_to(rng.integers(1, sbf + 1, size=(S, 1)), (S, A)))
        k = keep.sum(axis=2)
        key = np.where(keep, -prob, np.inf)                      # the kept slots, most probable first
    elif mode == "paper":
        k = rng.integers(1, sbf + 1, size=(S, A))
        key = rng.random((S, A, K))                              # random order of the other successors
    else:
        k = np.broadcast_to(rng.integers(1, sbf + 1, size=(S, 1)), (S, A))
        key = -prob                                              # most probable first
    if mode != "reference":
        k = np.minimum(k, np.maximum(count, 1))
        key = np.where(support, key, np.inf)                     # padded slots last
        np.put_along_axis(key, top[..., None], -np.inf, axis=2)  # the most probable slot first
    order = np.argsort(key, axis=2, kind="stable")[:, :, : min(sbf, K)]
    kept = np.arange(order.shape[2])[None, None, :] < k[..., None]
    new_prob = np.where(kept, np.take_along_axis(prob, order, axis=2), 0.0)
    total = new_prob.sum(axis=2, keepdims=True)
    np.divide(new_prob, total, out=new_prob, where=total > 0)  # terminal rows may hold no probability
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
