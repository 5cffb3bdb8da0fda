"""The paper's operators, each applied once: pure functions of typed records, with no stopping
rule, progress, timing or error margin inside.

The drivers iterate them (:mod:`qmanip.solve` to a tolerance with proven errors,
:mod:`qmanip.bounds` with the soundness margins, :mod:`qmanip.bounds.settle` until no pruning
decision can change). Every sweep here is the compiled sweep those loops run (:mod:`qmanip.kernels`),
and every one has a dense NumPy twin in ``tests/twins.py``, written from the paper's equations,
that the property tests compare it with. With ``B(s, a, k) = R(s, a, k) + gamma V(s'_k)`` and
``V(s) = max_a Q(s, a)`` (0 at terminal states):

- :func:`expectation_sweep`: ``Q'(s, a) = sum_k p_k B(s, a, k)`` (value iteration; with a policy,
  ``V(s) = sum_a pi(s, a) Q(s, a)``: policy evaluation).
- :func:`source_sweep`: the expectation sweep of ``R`` and of ``-R`` together, whose fixed points
  are ``Q*_R`` and ``-Q^mu_R`` (paper, Lemma 1: ``Q^mu_R = -Q*_{-R}``).
- :func:`qm_sweep`: the Q-M operators (paper, "Q-M Bellman Operators"):
  ``UB' = max_k B_UB``, ``LB' = min_k B_LB`` over the reachable slots, ``B_UB`` backing up
  ``R + ub_shift`` and ``B_LB`` ``R + lb_shift`` (noise, paper "Noisy Combination Function").
- :func:`mqm_sweep`: the M-Q-M operators (paper, "M-Q-M Bellman Operators"):
  ``UB' = min(UB, max_k B_UB)``, ``LB' = max(LB, min_k B_LB)``.
- :func:`interval_qm_sweep`, :func:`interval_mqm_sweep`: the same with the best and worst
  distribution inside per-slot probability intervals in place of ``max_k`` and ``min_k`` (beyond
  the paper; :mod:`qmanip.bounds.intervals`).
- :func:`ball_mqm_sweep`: M-Q-M with the best and worst rows within an L1 distance of known rows
  in place of ``max_k`` and ``min_k`` (beyond the paper; a change of dynamics, :mod:`qmanip.bounds.shift`).
- :func:`qm_start`: Q-M's reward-range start, valid with terminal states for rewards of either sign.
- :func:`mqm_start`: M-Q-M's start from the sources' Q-variants (paper, "Initializing the Bounds",
  Lemma; signed weights by ``c Q*_R = |c| Q^mu_{-R}``).

The records the sweeps read, built with their shapes and dtypes checked: :func:`slot_model`
(``next_state``, ``prob``, ``reward``, ``terminal``), :func:`lite_model` (``reach`` in place of
``prob``), :func:`interval_arrays`, and :class:`BoundParams` (gamma, noise shifts, and for the
interval sweeps the rewards of unseen transitions).
"""

from __future__ import annotations

import numpy as np

from qmanip import kernels
from qmanip.kernels.records import (
    BallArrays, BoundParams, IntervalArrays, LiteModel, SlotModel, ball_arrays, interval_arrays, lite_model, slot_model
)

__all__ = ["expectation_sweep", "source_sweep", "qm_sweep", "mqm_sweep", "interval_qm_sweep", "interval_mqm_sweep",
           "ball_mqm_sweep", "qm_start", "mqm_start", "nonlinear_start", "SlotModel", "LiteModel", "IntervalArrays",
           "BallArrays", "BoundParams", "slot_model", "lite_model", "interval_arrays", "ball_arrays"]


def _tables(model, ub, lb):
    shape = model.next_state.shape[:2]
    ub, lb = np.asarray(ub, dtype=np.float64), np.asarray(lb, dtype=np.float64)
    if ub.shape != shape or lb.shape != shape:
        raise ValueError(f"ub, lb: expected shape {shape}, got {ub.shape} and {lb.shape}")
    return ub, lb


def expectation_sweep(model: SlotModel, gamma: float, q: np.ndarray, policy: np.ndarray | None = None) -> np.ndarray:
    """One expectation sweep of ``q`` ``(S, A)``: greedy, or with ``policy`` ``(S, A)`` weights."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != model.next_state.shape[:2]:
        raise ValueError(f"q: expected shape {model.next_state.shape[:2]}, got {q.shape}")
    return kernels.expect_sweep(model, float(gamma), q, policy)


def source_sweep(model: SlotModel, gamma: float, q: np.ndarray) -> np.ndarray:
    """One sweep of ``q`` ``(2, S, A)``: the Q of ``model.reward`` and of its negation."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (2,) + model.next_state.shape[:2]:
        raise ValueError(f"q: expected shape {(2,) + model.next_state.shape[:2]}, got {q.shape}")
    return kernels.pm_sweep(model, float(gamma), q)


def qm_sweep(model: LiteModel, params: BoundParams, ub, lb) -> tuple[np.ndarray, np.ndarray]:
    """One Q-M sweep of ``(ub, lb)`` ``(S, A)``; a pair with no reachable slot keeps its value."""
    return kernels.bound_sweep(model, params._replace(monotone=False), *_tables(model, ub, lb))


def mqm_sweep(model: LiteModel, params: BoundParams, ub, lb) -> tuple[np.ndarray, np.ndarray]:
    """One M-Q-M sweep of ``(ub, lb)`` ``(S, A)``: Q-M's backup, clamped by ``ub`` and ``lb``."""
    return kernels.bound_sweep(model, params._replace(monotone=True), *_tables(model, ub, lb))


def interval_qm_sweep(model: IntervalArrays, params: BoundParams, ub, lb) -> tuple[np.ndarray, np.ndarray]:
    """One interval Q-M sweep: the largest (smallest) expected backup over the distributions inside
    the intervals, an unseen successor worth ``r_hi + ub_shift + gamma max V_UB``
    (``r_lo + lb_shift + gamma min V_LB``)."""
    return kernels.interval_sweep(model, params._replace(monotone=False), *_tables(model, ub, lb))


def interval_mqm_sweep(model: IntervalArrays, params: BoundParams, ub, lb) -> tuple[np.ndarray, np.ndarray]:
    """One interval M-Q-M sweep: :func:`interval_qm_sweep` clamped by ``ub`` and ``lb``."""
    return kernels.interval_sweep(model, params._replace(monotone=True), *_tables(model, ub, lb))


def ball_mqm_sweep(model: BallArrays, params: BoundParams, ub, lb) -> tuple[np.ndarray, np.ndarray]:
    """One L1-ball M-Q-M sweep (beyond the paper; :mod:`qmanip.kernels.ball`): each pair's bounds
    the best and worst expected backups over the rows within ``model.radius`` (L1) of its centre
    row, clamped by ``ub`` and ``lb``."""
    return kernels.ball_sweep(model, params._replace(monotone=True), *_tables(model, ub, lb))


def qm_start(r_lo: float, r_hi: float, gamma: float, high: float = 0.0, low: float = 0.0) -> tuple[float, float]:
    """``(ub, lb)`` that bound every Q* whose per-step rewards lie in ``[r_lo + low, r_hi + high]``,
    with terminal states or without: ``ub = r_hi + gamma max(r_hi, 0) / (1 - gamma)`` and
    ``lb = r_lo + gamma min(r_lo, 0) / (1 - gamma)`` (``high``, ``low`` added first).

    With ``U`` the largest Q* of a non-terminal pair, ``Q* <= r_hi + gamma max(0, U)`` (a terminal
    successor is worth 0); for ``r_hi >= 0`` that gives ``U <= r_hi / (1 - gamma)``, for ``r_hi < 0``
    it gives ``U <= 0`` and so ``U <= r_hi`` (``R_max / (1 - gamma)`` would then be below Q*).
    For rows that may hold more than mass 1, pass their contraction (:attr:`Problem.contraction
    <qmanip.Problem>`, gamma times the largest row mass) as ``gamma``: the same steps hold with it.
    """
    hi, lo = r_hi + high, r_lo + low
    return hi + gamma * max(hi, 0.0) / (1 - gamma), lo + gamma * min(lo, 0.0) / (1 - gamma)


def mqm_start(weights, q_star: np.ndarray, q_mu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """M-Q-M's start for the linear target ``sum_i c_i R_i`` from the sources' ``Q*_i`` and
    ``Q^mu_i`` ``(n, S, A)``: ``UB0 = sum_i c_i X_i`` and ``LB0 = max_i [c_i X_i + sum_{j != i} c_j Y_j]``
    with ``X = Q*, Y = Q^mu`` where ``c >= 0`` and ``X = Q^mu, Y = Q*`` where ``c < 0``. One source
    at a time, ``(S, A)`` temporaries only; the sums run in source order."""
    c = np.asarray(weights, dtype=np.float64)
    n = c.size
    if q_star.shape[0] != n or q_mu.shape != q_star.shape:
        raise ValueError(f"q_star, q_mu: expected {n} tables of one shape, got {q_star.shape} and {q_mu.shape}")

    def best(i):  # >= the c_i R_i part of Q*
        return c[i] * (q_star[i] if c[i] >= 0 else q_mu[i])

    def worst(i):
        return c[i] * (q_mu[i] if c[i] >= 0 else q_star[i])
    ub0, total_worst = best(0), worst(0)
    for i in range(1, n):
        ub0 += best(i)
        total_worst += worst(i)
    lb0 = None
    for i in range(n):
        term = best(i)
        term -= worst(i)
        term += total_worst
        lb0 = term if lb0 is None else np.maximum(lb0, term, out=lb0)
    return ub0, lb0


def nonlinear_start(f, q_abs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The paper's start for a monotone nonlinear ``f``: ``UB0 = f(Q*_{|R_1|}, ...)``, ``LB0 = -UB0``
    (approximate: not proven to bound Q*)."""
    ub0 = np.asarray(f(np.maximum(q_abs, 0.0)), dtype=np.float64)
    return ub0, -ub0
