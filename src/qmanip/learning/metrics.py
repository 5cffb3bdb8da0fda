"""Learning metrics (docs/guide/learning.md, "What is measured"): normalised score and steps to threshold."""

from __future__ import annotations

import numpy as np

from qmanip import kernels
from qmanip.learning.stats import RESAMPLES, bootstrap_ci

__all__ = ["normalised_score", "steps_to_threshold", "uniform_return", "THRESHOLD", "PLATEAU_TAIL", "plateau",
           "area_deficit", "deficit_ratio", "deficit_ratio_ci"]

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
    model = kernels.slot_model(next_state, prob, reward, terminal)
    _, v, _, _ = kernels.expect_iterate(model, 1.0, np.zeros((S, A)), 0.0, int(horizon), kernels.chunks_for(S, A, K),
                                         policy=uniform)
    return float(initial @ v)


#: The plateau of a mean curve is the mean of its last this fraction of evaluations.
PLATEAU_TAIL = 0.1


def plateau(curve: np.ndarray, tail: float = PLATEAU_TAIL) -> float:
    """The level a mean curve ``(E,)`` settles at: the mean of its last ``tail`` fraction."""
    curve = np.asarray(curve, dtype=np.float64)
    n = max(1, int(np.ceil(tail * curve.size)))
    return float(curve[-n:].mean())


def area_deficit(curve: np.ndarray, best: float, floor: float, eval_every: int) -> float:
    """Steps lost to the best plateau: ``eval_every * sum_e max(0, best - curve_e) / (best - floor)``.

    ``curve`` ``(E,)`` is a mean curve of returns over seeds, ``best`` the best plateau among the
    curves compared, ``floor`` the return that counts as no progress (the uniform-random
    policy's). A curve at ``floor`` for ``T`` steps that then jumps to ``best`` loses ``T`` steps.
    """
    span = best - floor
    if not span > 0:
        span = 1.0
    lost = np.maximum(0.0, best - np.asarray(curve, dtype=np.float64)).sum()
    return float(eval_every * lost / span)


def deficit_ratio(returns: np.ndarray, baseline: np.ndarray, floor: float, eval_every: int,
                  tail: float = PLATEAU_TAIL) -> tuple[float, float, float]:
    """``(deficit, baseline deficit, ratio)`` of two sets of curves ``(B, E)`` and ``(B', E)``:
    each method's mean curve against the better of their two plateaus (:func:`area_deficit`);
    the ratio is ``nan`` when the baseline loses nothing."""
    m, b = np.asarray(returns).mean(axis=0), np.asarray(baseline).mean(axis=0)
    best = max(plateau(m, tail), plateau(b, tail))
    d, db = area_deficit(m, best, floor, eval_every), area_deficit(b, best, floor, eval_every)
    return d, db, (d / db if db > 0 else float("nan"))


def deficit_ratio_ci(returns: np.ndarray, baseline: np.ndarray, floor: float, eval_every: int, *,
                     paired: bool, resamples: int = RESAMPLES, level: float = 0.95, seed: int = 0,
                     tail: float = PLATEAU_TAIL) -> tuple[float, float]:
    """Bootstrap interval (:func:`qmanip.learning.stats.bootstrap_ci`) of :func:`deficit_ratio`'s ratio over
    seeds; ``paired`` when both sets of curves come from the same seeds (resampled together: a
    method against itself gets exactly 1). ``nan`` where undefined."""
    x, y = np.asarray(returns, dtype=np.float64), np.asarray(baseline, dtype=np.float64)
    n = max(1, int(np.ceil(tail * x.shape[1])))

    def ratio(ma, mb):  # the mean curves (..., E)
        best = np.maximum(ma[..., -n:].mean(axis=-1), mb[..., -n:].mean(axis=-1))
        span = np.where(best - floor > 0, best - floor, 1.0)
        da = eval_every * np.maximum(0.0, best[..., None] - ma).sum(axis=-1) / span
        db = eval_every * np.maximum(0.0, best[..., None] - mb).sum(axis=-1) / span
        return np.where(db > 0, da / np.where(db > 0, db, 1.0), np.nan)
    if paired and x.shape[0] != y.shape[0]:
        raise ValueError(f"paired: {x.shape[0]} and {y.shape[0]} seeds; paired curves share their seeds")
    _, lo, hi = bootstrap_ci(ratio, x, y, paired=paired, means=True, level=level, resamples=resamples, seed=seed)
    return float(lo), float(hi)
