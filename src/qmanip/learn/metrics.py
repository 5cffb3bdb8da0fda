"""Learning metrics (DESIGN section 5): normalised score and steps to threshold."""

from __future__ import annotations

import numpy as np

from .. import _kernels

__all__ = ["normalised_score", "steps_to_threshold", "uniform_return", "THRESHOLD"]

THRESHOLD = 0.99


def normalised_score(returns: np.ndarray, v_opt: np.ndarray, v_rand: np.ndarray) -> np.ndarray:
    """``(V - V_rand) / (V_opt - V_rand)`` per seed row; 1 where ``V_opt == V_rand`` and V reaches it."""
    returns = np.asarray(returns, dtype=np.float64)
    span = (np.asarray(v_opt) - np.asarray(v_rand))[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        score = (returns - np.asarray(v_rand)[:, None]) / span
    flat = np.abs(span) < 1e-12
    return np.where(flat, np.where(returns >= np.asarray(v_opt)[:, None] - 1e-12, 1.0, 0.0), score)


def steps_to_threshold(score: np.ndarray, steps: np.ndarray, budget: int, threshold: float = THRESHOLD):
    """First evaluation step from which the score stays ``>= threshold`` to the end.

    Returns ``(steps_to_threshold (B,), censored (B,))``; a seed that never stays above it
    gets ``budget`` and ``censored=True``.
    """
    ok = np.asarray(score) >= threshold
    stays = np.logical_and.accumulate(ok[:, ::-1], axis=1)[:, ::-1]
    reached = stays.any(axis=1)
    first = np.argmax(stays, axis=1)
    out = np.where(reached, np.asarray(steps)[first], budget)
    return out.astype(np.int64), ~reached


def uniform_return(next_state, prob, reward, terminal, initial, horizon: int) -> float:
    """Undiscounted return over ``horizon`` of the uniform random policy (exact DP).

    ``horizon`` synchronous policy-evaluation sweeps with discount 1 from V = 0, by the
    compiled expectation kernel (no ``(S, A, K)`` temporaries).
    """
    S, A, K = next_state.shape
    uniform = np.full((S, A), 1.0 / A)
    model = _kernels.slot_model(next_state, prob, reward, terminal)
    _, v, _, _ = _kernels.expect_iterate(model, 1.0, np.zeros((S, A)), 0.0, int(horizon), _kernels.chunks_for(S, A, K),
                                         policy=uniform)
    return float(initial @ v)
