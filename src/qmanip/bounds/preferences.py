"""Solved preferences as sources: the start of M-Q-M for a preference ``w`` from preferences
``w_j`` already solved (multi-objective reward adaptation; docs/theory/preferences.md proves it).

With a vector reward ``r`` in ``R^d`` (the problem's sources) and the target ``w . r``:

- **Upper bound, from sublinearity.** ``Q*_w(s, a) = max_pi w . psi^pi(s, a)`` is a maximum of
  linear functions of ``w``: convex and positively homogeneous, so for any conic decomposition
  ``w = sum_d lambda_d u_d`` (``lambda >= 0``) over directions ``u_d`` whose ``Q*`` is known,
  ``Q*_w <= sum_d lambda_d Q*_{u_d}`` pointwise. The directions are the solved preferences and
  the objectives' ``+-e_i`` (``Q*_{e_i}`` the source's ``Q*``, ``Q*_{-e_i} = -Q^mu_i``), so the
  decomposition over the objectives alone is M-Q-M's ``UB0``. The best decomposition at a pair is
  a linear program whose optimum is a basic solution: :func:`preference_start` takes the pointwise
  minimum over every nonsingular ``d``-subset of the directions whose cone holds ``w``.
- **Lower bound, from generalised policy improvement** (Barreto et al. 2017). For every solved
  policy ``pi_j``, ``Q*_w(s, a) >= Q^{pi_j}_w(s, a) = w . psi^{pi_j}(s, a)``.

Every value read here carries its proven error (the solves' and policy evaluations'), a
decomposition that float arithmetic solves only approximately carries its residual priced at the
objectives' value range, and both bounds add a float-rounding allowance: the start is a proven
bound of ``Q*_w``, which M-Q-M's monotone sweeps keep and can only tighten.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from math import comb

import numpy as np

from qmanip.model.combine import Linear
from qmanip.model.problem import Problem
from qmanip.solve.solvers import DEFAULT_TOL, QVariants, evaluate_policy, greedy_policy, value_iteration

__all__ = ["Solved", "solve_preferences", "policy_features", "start_vector", "preference_start", "check_solved",
           "MAX_SUBSETS", "MAX_SUBSET_ENTRIES"]

#: :func:`preference_start` tries at most this many ``d``-subsets of the directions, and at most
#: :data:`MAX_SUBSET_ENTRIES` ``S * A`` entries of them; past either, the subsets of the directions
#: nearest to ``w`` (still sound, less tight).
MAX_SUBSETS = 2_000
MAX_SUBSET_ENTRIES = 50_000_000

_EPS = float(np.finfo(np.float64).eps)


@dataclass(frozen=True, eq=False)
class Solved:
    """Preferences solved on one problem's dynamics.

    ``weights`` ``(m, d)``: the preferences ``w_j`` (over the problem's ``d`` sources);
    ``q_star`` ``(m, S, A)``: ``Q*_{w_j}``, each within ``error[j]`` (sup norm) of the exact one;
    ``policy`` ``(m, S)``: a policy ``pi_j`` (any policy: the greedy one of ``q_star`` is the
    usual choice); ``psi`` ``(m, d, S, A)``: its successor features, ``psi[j, i] = Q^{pi_j}`` of
    source ``i``'s reward, each within ``psi_error[j, i]``. :func:`solve_preferences` computes them
    with proven errors; values given by hand are trusted as stated (:func:`check_solved` checks
    their shapes, finiteness and signs)."""

    weights: np.ndarray
    q_star: np.ndarray
    error: np.ndarray
    policy: np.ndarray
    psi: np.ndarray
    psi_error: np.ndarray

    @property
    def m(self) -> int:
        return int(self.weights.shape[0])


def solve_preferences(problem: Problem, weights, *, tol: float = DEFAULT_TOL) -> Solved:
    """Solve the preferences ``weights`` (``(m, d)``, or one ``(d,)``) on ``problem``'s dynamics:
    each ``Q*_{w_j}`` by value iteration, its greedy policy, and that policy's successor features by
    policy evaluation, every one with its proven error."""
    w = np.atleast_2d(np.asarray(weights, dtype=np.float64))
    if w.ndim != 2 or w.shape[1] != problem.n_sources or not np.isfinite(w).all():
        raise ValueError(f"weights: expected finite preferences of {problem.n_sources} numbers each, got shape "
                         f"{np.shape(weights)}")
    q, err, pol, psi, psi_err = [], [], [], [], []
    for wj in w:
        sol = value_iteration(problem, np.tensordot(wj, problem.source_rewards, axes=1), tol=tol)
        pi = greedy_policy(sol.q)
        f, f_err, _ = policy_features(problem, pi, tol=tol)
        q.append(sol.q)
        err.append(sol.error)
        pol.append(pi)
        psi.append(f)
        psi_err.append(f_err)
    return Solved(weights=w, q_star=np.stack(q), error=np.asarray(err, dtype=np.float64), policy=np.stack(pol),
                  psi=np.stack(psi), psi_error=np.asarray(psi_err, dtype=np.float64))


def policy_features(problem: Problem, policy: np.ndarray, *, tol: float = DEFAULT_TOL):
    """``(psi (d, S, A), psi_error (d,), sweeps)``: the successor features of ``policy`` ``(S,)``,
    ``psi[i] = Q^pi`` of source ``i``'s reward, each by :func:`~qmanip.solve.evaluate_policy` with its
    proven error, and the sweeps the evaluations took (0 for a linear solve)."""
    evals = [evaluate_policy(problem, policy, r, tol=tol) for r in problem.source_rewards]
    return (np.stack([e.q for e in evals]), np.array([e.error for e in evals], dtype=np.float64),
            sum(int(getattr(e, "sweeps", 0)) for e in evals))


def start_vector(problem: Problem, psi: np.ndarray, policy: np.ndarray) -> np.ndarray:
    """``sum_s mu(s) psi(s, pi(s))`` ``(d,)``: a policy's value vector at the start distribution
    from its successor features ``psi`` ``(d, S, A)`` (terminal states count 0)."""
    at = np.take_along_axis(psi, policy[None, :, None], axis=2)[..., 0]   # (d, S)
    return np.where(problem.terminal, 0.0, at) @ problem.initial


def check_solved(problem: Problem, solved: Solved) -> Solved:
    """``solved`` checked against ``problem`` before any work: shapes, finite values, errors
    ``>= 0``, policies in range."""
    if not isinstance(solved, Solved):
        raise ValueError(f"solved: expected a qmanip.bounds.preferences.Solved (solve_preferences), got "
                         f"{type(solved).__name__}")
    d, S, A = problem.n_sources, problem.S, problem.A
    m = solved.m
    want = {"weights": (m, d), "q_star": (m, S, A), "error": (m,), "policy": (m, S), "psi": (m, d, S, A),
            "psi_error": (m, d)}
    for name, shape in want.items():
        x = np.asarray(getattr(solved, name))
        if x.shape != shape:
            raise ValueError(f"solved.{name}: expected shape {shape}, got {x.shape}")
        if name != "policy" and not np.isfinite(x).all():
            raise ValueError(f"solved.{name}: not finite")
    for name in ("error", "psi_error"):
        if (np.asarray(getattr(solved, name)) < 0).any():
            raise ValueError(f"solved.{name}: errors must be >= 0")
    pol = np.asarray(solved.policy)
    if not np.issubdtype(pol.dtype, np.integer) or (pol < 0).any() or (pol >= A).any():
        raise ValueError(f"solved.policy: expected integer actions in 0..{A - 1}")
    return solved


def _directions(problem: Problem, variants: QVariants, solved: Solved):
    """The directions ``(u (D, d), Q*_u (D, S, A), error (D,), name)``: ``+e_i`` (source ``i``'s Q*),
    ``-e_i`` (``-Q^mu_i``) and the solved preferences."""
    d = problem.n_sources
    eye = np.eye(d)
    u = np.concatenate([eye, -eye, solved.weights])
    q = np.concatenate([variants.q_star, -variants.q_mu, solved.q_star])
    err = np.concatenate([variants.error_star, variants.error_mu, solved.error])
    names = [f"+source {i}" for i in range(d)] + [f"-source {i}" for i in range(d)] + \
        [f"solved {j}" for j in range(solved.m)]
    return u, q, err, names


def _objective_range(problem: Problem) -> np.ndarray:
    """``B_i``: ``|Q*_{+-e_i}| <= B_i`` at every pair, ``max |R_i| / (1 - c)`` over the rows' slots."""
    from qmanip.bounds.start import reward_range

    read = problem.read_slots()
    r = np.zeros(problem.n_sources)
    for i in range(problem.n_sources):   # read in place: no (n, S, A, K) copy of the rewards
        lo, hi = reward_range(problem.source_rewards[i], read)
        r[i] = 0.0 if lo > hi else max(abs(lo), abs(hi))
    return r / (1.0 - problem.contraction)


def preference_start(problem: Problem, variants: QVariants, solved: Solved):
    """``(ub0, lb0, margin, provenance)``: the start of M-Q-M for ``problem``'s linear target from
    the sources' ``variants`` and the ``solved`` preferences (module docstring), each already
    widened by its proven error (``margin``: the largest widening applied). ``provenance``:
    ``ub_from`` int ``(S, A)`` (the index into ``decompositions`` of the decomposition that gave
    each upper bound), ``decompositions`` (each a tuple of ``(direction name, lambda)``),
    ``lb_from`` int ``(S, A)`` (``-1``: none of the solved policies; ``j``: solved policy ``j``'s
    GPI bound ``w . psi^{pi_j}``) and the lower bounds' own table ``lb_gpi``."""
    base = problem.combination
    if not isinstance(base, Linear):
        raise ValueError("solved: preferences bound a linear combination without noise (the target w . r)")
    w = np.asarray(base.weights, dtype=np.float64)
    u, q, err, names = _directions(problem, variants, solved)
    d = u.shape[1]
    S, A = problem.S, problem.A
    B = _objective_range(problem)
    subsets = _subsets(u, w, S * A)
    q_abs_max = np.abs(q).reshape(len(u), -1).max(axis=1)   # (D,): each direction's largest |Q*_u|
    ub = np.full((S, A), np.inf)
    ub_from = np.full((S, A), -1, dtype=np.int64)
    decompositions = []
    widest = 0.0
    for idx in subsets:
        idx = list(idx)
        M = u[idx].T   # (d, d): the subset's directions as columns
        try:
            lam = np.linalg.solve(M, w)
        except np.linalg.LinAlgError:
            continue
        if not np.isfinite(lam).all() or (lam < -1e-12 * max(1.0, np.abs(lam).max())).any():
            continue   # w is outside this cone
        lam = np.maximum(lam, 0.0)
        # the residual of the float solve, w - M lam, priced at the objectives' ranges (sublinearity:
        # Q*_w <= Q*_{M lam} + Q*_r, |Q*_r| <= sum_i |r_i| B_i), with its own rounding
        r = w - M @ lam
        r_abs = np.abs(r) + 2 * d * _EPS * (np.abs(M) @ lam + np.abs(w))
        table = np.tensordot(lam, q[idx], axes=1)
        scale = float(np.abs(table).max(initial=0.0)) + float(lam @ q_abs_max[idx])
        widen = float(lam @ err[idx]) + float(r_abs @ B) + 2 * (d + 2) * _EPS * max(scale, 1.0)
        table += widen
        better = table < ub
        if better.any():
            k = len(decompositions)
            decompositions.append(tuple((names[i], float(x)) for i, x in zip(idx, lam) if x > 0))
            ub = np.where(better, table, ub)
            ub_from[better] = k
            widest = max(widest, widen)
    # GPI: w . psi^{pi_j} - sum_i |w_i| psi_error[j, i], with the rounding of the d-term sum
    gpi = np.tensordot(solved.psi, w, axes=([1], [0]))   # (m, S, A)
    psi_scale = np.abs(solved.psi).reshape(solved.m, d, -1).max(axis=2) @ np.abs(w) if solved.m else np.zeros(0)
    lb_widen = solved.psi_error @ np.abs(w) + 2 * (d + 2) * _EPS * np.maximum(psi_scale, 1.0)
    gpi -= lb_widen[:, None, None]
    if solved.m:
        lb_from = np.argmax(gpi, axis=0).astype(np.int64)
        lb = np.take_along_axis(gpi, lb_from[None], axis=0)[0]
    else:
        lb_from = np.full((S, A), -1, dtype=np.int64)
        lb = np.full((S, A), -np.inf)
    widest = max(widest, float(lb_widen.max(initial=0.0)))
    ub[problem.terminal] = 0.0
    lb[problem.terminal] = 0.0
    return ub, lb, widest, {"ub_from": ub_from, "decompositions": decompositions, "lb_from": lb_from, "lb_gpi": lb}


def _subsets(u: np.ndarray, w: np.ndarray, pairs: int) -> list[tuple[int, ...]]:
    """The ``d``-subsets of the directions to try: all of them while they fit in :data:`MAX_SUBSETS`
    and :data:`MAX_SUBSET_ENTRIES`, else those of the directions nearest to ``w`` (by angle; the
    objectives' corners always among them, so M-Q-M's own decomposition is tried)."""
    D, d = u.shape
    budget = max(1, min(MAX_SUBSETS, MAX_SUBSET_ENTRIES // max(pairs, 1)))
    if comb(D, d) <= budget:
        return list(combinations(range(D), d))
    norm = np.linalg.norm(u, axis=1) * max(np.linalg.norm(w), 1e-300)
    cos = (u @ w) / np.maximum(norm, 1e-300)
    # the objectives' own decomposition first (+e_i where w_i >= 0, -e_i where w_i < 0), then the
    # solved preferences nearest to w, then the other corners
    keep = [i if w[i] >= 0 else d + i for i in range(d)]
    rest = [int(i) for i in np.argsort(-cos) if i >= 2 * d] + [i for i in range(2 * d) if i not in keep]
    for i in rest:
        if comb(len(keep) + 1, d) > budget:
            break
        keep.append(i)
    return list(combinations(sorted(keep), d))
