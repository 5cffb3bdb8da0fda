"""Random reward-adaptation problems of any size (tests, benchmarks, the scalable domain)."""

from __future__ import annotations

import numpy as np

from qmanip.model.combine import Combination, Linear
from qmanip.model.problem import Problem

__all__ = ["random_problem"]


def random_problem(S: int = 60, A: int = 9, K: int = 9, *, sources: int = 2, terminals: int = 1,
                   gamma: float = 0.9, combination: Combination | dict | str | None = None,
                   max_steps: int = 100, deterministic: bool = False, signed: bool = True,
                   seed: int | np.random.Generator | None = 0, name: str = "random") -> Problem:
    """A random Problem: each ``(s, a)`` has ``K`` successors (with repeats merged into one slot
    only by probability) drawn uniformly, Dirichlet(1) probabilities (one successor with
    probability 1 when ``deterministic``), normal source rewards (absolute values when
    ``signed=False``), the last ``terminals`` states absorbing, start state 0.
    Built with whole-array operations: memory ``O(S A K)``.
    """
    if S < 2 or A < 1 or K < 1:
        raise ValueError(f"S, A, K: expected S >= 2, A >= 1, K >= 1, got {S}, {A}, {K}")
    if K > S:
        raise ValueError(f"K: {K} successors per state-action need at least {K} states, got S={S}")
    if not 0 <= terminals < S:
        raise ValueError(f"terminals: expected 0..{S - 1}, got {terminals}")
    from qmanip._memory import problem_bytes, require

    # the arrays plus the builder's temporaries (about as much again), before any is allocated
    require(2 * problem_bytes(S, A, K, sources), f"random: S={S:,}, A={A}, K={K}, {sources} sources",
            error=ValueError)
    rng = np.random.default_rng(seed)
    idx = np.int32 if S < 2**31 else np.int64  # int32 halves the index traffic of every sweep
    nxt = rng.integers(0, S, size=(S, A, K), dtype=idx)
    if deterministic:
        prob = np.zeros((S, A, K))
        prob[..., 0] = 1.0
    else:
        prob = rng.standard_exponential(size=(S, A, K))  # Dirichlet(1) rows, normalised in place
        prob /= prob.sum(axis=2, keepdims=True)
    rew = rng.standard_normal(size=(sources, S, A, K))
    if not signed:
        np.abs(rew, out=rew)
    term = np.zeros(S, dtype=bool)
    if terminals:
        term[S - terminals:] = True
    init = np.zeros(S)
    init[0] = 1.0
    comb = Linear([1.0] * sources) if combination is None else combination
    return Problem(next_state=nxt, prob=prob, source_rewards=rew, terminal=term, initial=init,
                   gamma=gamma, combination=comb, max_steps=max_steps, name=name)
