"""The convex coverage set (CCS) of a multi-objective problem by optimistic linear support, with
the bounds doing part of the work (docs/theory/preferences.md, "The convex coverage set").

Optimistic linear support (OLS; Roijers, Whiteson and Oliehoek 2015) builds the CCS one
preference at a time: it solves the preferences at the corners of the partial CCS's upper surface
``max_{v in CCS} w . v`` (over the simplex ``w >= 0, sum w = 1``), most promising first, until no
corner can improve on it by more than ``eps``. A corner's promise is OLS's optimistic bound: the
least value at ``w`` that the values already solved allow, the linear program
``min {sum_j lambda_j V*_{w_j} : sum_j lambda_j w_j = w, lambda >= 0}``.

:func:`ccs` runs OLS and, at each corner it would solve, first asks M-Q-M, started from the
objectives and every preference solved so far (:mod:`qmanip.bounds.preferences`):

- a corner whose proven upper bound at the start, ``mu . max_a UB(s, a)``, is within ``eps`` of
  the partial CCS needs no solve (skipped by proof);
- a corner whose bounds prove the greedy policy ``eps``-optimal there (zero-shot) needs only
  that policy's evaluation, for its value vector ``psi``;
- any other corner is solved exactly (value iteration), as OLS does.

``method="ols"`` is plain OLS with the same solver, ``eps`` and corner order, for comparison.
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from qmanip.model.problem import Problem
from qmanip.solve.solvers import DEFAULT_TOL, greedy_policy, value_iteration

__all__ = ["CCS", "ccs", "corner_weights", "CCS_METHODS"]

#: ``"qmanip"``: OLS with the bounds' skips and zero-shot evaluations; ``"ols"``: plain OLS.
CCS_METHODS = ("qmanip", "ols")


@dataclass(frozen=True, eq=False)
class CCS:
    """A convex coverage set within ``eps``: ``max_k w . v_k >= V*_w(mu) - eps - e`` at every
    preference ``w`` of the simplex, ``e`` the largest ``sum_i |w_i| psi_error_i`` of the policy
    evaluations that give the vectors (:func:`~qmanip.solve.evaluate_policy`'s proven errors: a
    linear solve's round-off on small problems). The value iterations' errors enter OLS's
    optimistic values, so they cost no coverage.

    ``vectors`` ``(k, d)``: the value vectors ``mu . psi^pi`` at the start of the CCS's policies;
    ``weights`` ``(k, d)``: a preference where each is optimal (the corner it was found at);
    ``policies`` ``(k, S)``; ``work``: what it took: ``solves`` (exact solves: value iterations of
    a scalarised target, the sources' ``Q*`` and ``Q^mu`` included), ``evaluations`` (policies
    evaluated for their ``psi``, ``d`` rewards each), ``sweeps`` (of the solves, evaluations and
    bounds), ``corners`` (corner weights examined), ``skipped_by_bound`` (corners the bounds
    proved could not improve by more than ``eps``), ``zero_shot`` (corners whose policy the
    bounds proved optimal), ``seconds``. ``method``, ``eps``; ``complete``: False when
    ``max_corners`` stopped the search with corners left (the set then covers only the preferences
    examined)."""

    vectors: np.ndarray
    weights: np.ndarray
    policies: np.ndarray
    work: dict
    method: str
    eps: float
    complete: bool = True

    def value(self, w) -> float:
        """``max_{v in CCS} w . v``: the CCS's value at preference ``w``."""
        return float((self.vectors @ np.asarray(w, dtype=np.float64)).max())


def corner_weights(vectors: np.ndarray) -> np.ndarray:
    """The corners ``(c, d)`` of the upper surface ``max_k w . v_k`` over the simplex: the
    vertices of the polytope ``{(w, y): w >= 0, sum w = 1, y >= w . v_k}`` (capped above), by
    qhull's halfspace intersection in ``(w_1, ..., w_{d-1}, y)``; the combinatorial enumeration of
    :func:`_corners_by_subsets` where qhull refuses a degenerate set."""
    from scipy.spatial import HalfspaceIntersection

    V = np.atleast_2d(np.asarray(vectors, dtype=np.float64))
    k, d = V.shape
    scale = max(1.0, float(np.abs(V).max()))
    top = 4.0 * scale + 1.0
    # halfspaces A x + b <= 0 in x = (w_1..w_{d-1}, y), with w_d = 1 - sum(w_1..w_{d-1})
    rows = [np.concatenate([V[:, :-1] - V[:, -1:], -np.ones((k, 1)), V[:, -1:]], axis=1)]
    rows.append(np.concatenate([-np.eye(d - 1), np.zeros((d - 1, 2))], axis=1))
    rows.append(np.concatenate([np.ones((1, d - 1)), [[0.0, -1.0]]], axis=1))
    rows.append(np.concatenate([np.zeros((1, d - 1)), [[1.0, -top]]], axis=1))
    hs = np.concatenate(rows)
    w0 = np.full(d, 1.0 / d)
    inside = np.concatenate([w0[:-1], [0.5 * ((V @ w0).max() + top)]])
    try:
        pts = HalfspaceIntersection(hs, inside).intersections
    except Exception:   # qhull: a degenerate set (few vectors in many dimensions)
        return _corners_by_subsets(V)
    pts = pts[pts[:, -1] < top - 1e-9 * top]
    w = np.concatenate([pts[:, :-1], 1.0 - pts[:, :-1].sum(axis=1, keepdims=True)], axis=1)
    w = np.clip(w, 0.0, None)
    w /= np.maximum(w.sum(axis=1, keepdims=True), 1e-300)
    return np.unique(np.round(w, 12), axis=0)


def _weakly_dominated(V: np.ndarray) -> tuple[list[int], np.ndarray]:
    """The vectors ``(k, d)`` whose region of the simplex (where they attain ``max_j w . v_j``) has
    no interior: those are the upper surface nowhere alone, so dropping them leaves it unchanged
    (and with them the spurious corners their touching points make). A region is a polytope
    whose vertices are corners of the surface; it has an interior exactly when ``d`` of those
    are affinely independent. Of equal vectors the first stays; then one is dropped at a time
    and the rest checked again. Returns the indices dropped and the corners of the rest."""
    V = np.asarray(V, dtype=np.float64)
    d = V.shape[1]
    tol = 1e-9 * max(1.0, float(np.abs(V).max(initial=0.0)))
    dropped = [j for j in range(len(V)) if any(np.abs(V[j] - V[i]).max() <= tol for i in range(j))]
    keep = [k for k in range(len(V)) if k not in dropped]
    C = corner_weights(V[keep])
    while len(keep) > 1:
        vals = C @ V[keep].T
        at = vals >= vals.max(axis=1, keepdims=True) - tol
        for i, k in enumerate(keep):
            P = C[at[:, i]]
            if len(P) < d or np.linalg.matrix_rank(P[1:] - P[0], tol=1e-9) < d - 1:
                dropped.append(k)
                keep.remove(k)
                C = corner_weights(V[keep])
                break
        else:
            break
    return dropped, C


def _corners_by_subsets(V: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """:func:`corner_weights` by solving every choice of ``d`` of the constraints ``y = w . v_k``
    and ``w_i = 0`` with ``sum w = 1`` (``C(k + d, d)`` small systems)."""
    k, d = V.shape
    rows = np.concatenate([np.concatenate([-V, np.ones((k, 1))], axis=1),
                           np.concatenate([np.eye(d), np.zeros((d, 1))], axis=1)])
    simplex = np.concatenate([np.ones(d), [0.0]])
    rhs = np.zeros(d + 1)
    rhs[-1] = 1.0
    scale = max(1.0, float(np.abs(V).max()))
    out = []
    for idx in combinations(range(k + d), d):
        M = np.vstack([rows[list(idx)], simplex])
        try:
            x = np.linalg.solve(M, rhs)
        except np.linalg.LinAlgError:
            continue
        w, y = x[:d], x[d]
        if not np.isfinite(x).all() or (w < -tol).any() or y < (V @ w).max() - 1e-9 * scale:
            continue
        out.append(np.clip(w, 0.0, None) / max(np.clip(w, 0.0, None).sum(), 1e-300))
    if not out:
        return np.zeros((0, d))
    return np.unique(np.round(np.array(out), 12), axis=0)


def _objective_variants(problem: Problem, tol: float):
    """The objectives' :class:`~qmanip.solve.QVariants` for preferences on the simplex: each
    ``Q*_i`` solved (with its error), and in place of ``Q^mu_i`` the reward-range lower bound of
    Q-M's start (:func:`~qmanip.bounds.operators.qm_start`, error 0). Every use of ``Q^mu`` in the
    bounds is as a lower value (M-Q-M's ``LB0`` with weights ``>= 0``; ``Q*_{-e_i} = -Q^mu_i`` as an
    upper value), so a lower bound of it keeps them sound; the lower bounds then come from the
    solved policies (generalised policy improvement), and no ``Q^mu`` is solved."""
    from qmanip.bounds.operators import qm_start
    from qmanip.bounds.start import reward_range
    from qmanip.solve.solvers import QVariants

    read = problem.read_slots()
    q, err, sweeps, low = [], [], 0, []
    for i in range(problem.n_sources):
        sol = value_iteration(problem, problem.source_rewards[i], tol=tol)
        q.append(sol.q)
        err.append(sol.error)
        sweeps += int(sol.sweeps)
        lo, hi = reward_range(problem.source_rewards[i], read)
        low.append(qm_start(min(lo, 0.0), max(hi, 0.0), problem.contraction)[1])
    q_star = np.stack(q)
    q_mu = np.broadcast_to(np.array(low)[:, None, None], q_star.shape).copy()
    q_mu[:, problem.terminal] = 0.0
    return QVariants(q_star=q_star, q_mu=np.minimum(q_mu, q_star), error_star=np.array(err),
                     error_mu=np.zeros(problem.n_sources), sweeps=sweeps)


def _optimistic(w: np.ndarray, W: np.ndarray, values: np.ndarray) -> float:
    """OLS's optimistic value at ``w``: ``min {sum_j lambda_j values_j : sum_j lambda_j W_j = w,
    lambda >= 0}`` (``inf`` when ``w`` is outside the cone of the solved preferences)."""
    from scipy.optimize import linprog

    r = linprog(values, A_eq=W.T, b_eq=w, bounds=(0, None), method="highs")
    return float(r.fun) if r.status == 0 else np.inf


def ccs(problem: Problem, *, eps: float = 1e-6, method: str = "qmanip", tol: float = DEFAULT_TOL,
        max_corners: int = 10_000) -> CCS:
    """The CCS of ``problem``'s objectives (its sources) within ``eps``, by optimistic linear
    support (module docstring); ``method`` one of :data:`CCS_METHODS`."""
    from qmanip.bounds.front import mqm_bounds
    from qmanip.bounds.preferences import Solved, policy_features, start_vector
    from qmanip.bounds.pruning import prune

    if method not in CCS_METHODS:
        raise ValueError(f"method: expected one of {', '.join(CCS_METHODS)}, got {method!r}")
    eps = float(eps)
    if not (np.isfinite(eps) and eps >= 0):
        raise ValueError(f"eps: expected a finite number >= 0, got {eps!r}")
    d = problem.n_sources
    if d < 2:
        raise ValueError(f"problem: a coverage set needs at least 2 objectives (sources), got {d}")
    t0 = time.perf_counter()
    mu = problem.initial
    work = {"solves": 0, "evaluations": 0, "sweeps": 0, "corners": 0, "skipped_by_bound": 0, "zero_shot": 0}
    variants = None
    if method == "qmanip":  # the objectives are sources: their Q* (OLS's first d solves) start every bound
        variants = _objective_variants(problem, tol)
        work["solves"] += d
        work["sweeps"] += int(variants.sweeps)
    vectors: list[np.ndarray] = []
    found_at: list[np.ndarray] = []
    policies: list[np.ndarray] = []
    solved_w, solved_v = [], []   # every preference solved or evaluated, and its proven value at mu
    s_w, s_q, s_e, s_pi, s_psi, s_pe = [], [], [], [], [], []
    solved = None   # the Solved record of the lists above, rebuilt only after they grow
    queue = [(-np.inf, False, i, tuple(np.eye(d)[i])) for i in range(d)]   # the simplex's corners first
    heapq.heapify(queue)
    visited: set = set()   # corners examined (never examined again)
    prio_of: dict = {}     # each corner's last computed priority

    while queue and work["corners"] < max_corners:
        entry = heapq.heappop(queue)
        key = entry[-1]
        w = np.array(key)
        wk = tuple(np.round(w, 12))
        current = max((float(w @ v) for v in vectors), default=-np.inf)
        if solved_w:   # OLS's own test: the optimistic value cannot improve by more than eps
            fresh = _optimistic(w, np.array(solved_w), np.array(solved_v)) - current
            if fresh > eps and queue and fresh < -queue[0][0]:
                # a queued priority is an upper bound of the corner's present one (the optimistic
                # values only fall, the surface only rises): another may now be the most promising
                prio_of[wk] = fresh
                heapq.heappush(queue, (-fresh,) + entry[1:])
                continue
        visited.add(wk)
        work["corners"] += 1
        if solved_w and fresh <= eps:
            continue
        target = problem.with_weights(w)
        pi = None
        if method == "qmanip":
            if solved is None:
                solved = Solved(weights=np.array(s_w).reshape(-1, d),
                                q_star=np.array(s_q).reshape(-1, problem.S, problem.A),
                                error=np.array(s_e, dtype=np.float64),
                                policy=np.array(s_pi, dtype=np.int64).reshape(-1, problem.S),
                                psi=np.array(s_psi).reshape(-1, d, problem.S, problem.A),
                                psi_error=np.array(s_pe, dtype=np.float64).reshape(-1, d))
            b = mqm_bounds(target, variants=variants, solved=solved, tol=tol)
            work["sweeps"] += int(b.iterations)
            upper = float(mu @ np.where(problem.terminal, 0.0, b.ub.max(axis=1)))
            if vectors and upper - current <= eps:
                work["skipped_by_bound"] += 1
                solved_w.append(w)
                solved_v.append(upper)   # a proven upper bound of V*_w: OLS's test may use it
                continue
            pr = prune(target, b)
            if pr.zero_shot and pr.zero_shot_epsilon <= eps:
                pi = pr.policy
                work["zero_shot"] += 1
                q_w, e_w = b.ub, float((b.ub - b.lb)[~problem.terminal].max(initial=0.0))
        if pi is None:
            sol = value_iteration(target, tol=tol)
            work["solves"] += 1
            work["sweeps"] += int(sol.sweeps)
            pi = greedy_policy(sol.q)
            q_w, e_w = sol.q, float(sol.error)
        psi, psi_err, sweeps = policy_features(problem, pi, tol=tol)
        work["evaluations"] += 1
        work["sweeps"] += sweeps
        v = start_vector(problem, psi, pi)
        solved = None
        s_w.append(w)
        s_q.append(q_w)
        s_e.append(e_w)
        s_pi.append(pi)
        s_psi.append(psi)
        s_pe.append(psi_err)
        solved_w.append(w)
        solved_v.append(float(mu @ np.where(problem.terminal, 0.0, q_w.max(axis=1))) + e_w)
        if float(w @ v) > current + eps or not vectors:
            vectors.append(v)
            found_at.append(w)
            policies.append(pi)
            dropped, corners = _weakly_dominated(np.array(vectors))
            for k in sorted(dropped, reverse=True):
                del vectors[k], found_at[k], policies[k]
            # the queue is the new upper surface's corners not examined yet: a corner the new
            # vector has cut off is no corner any more (Roijers' OLS drops it); among equal
            # priorities (infinite: outside the solved preferences' cone) the simplex's own first
            queue = []
            W, U = np.array(solved_w), np.array(solved_v)
            for i, c in enumerate(corners):
                ck = tuple(np.round(c, 12))
                if ck in visited:
                    continue
                if ck not in prio_of:   # a corner queued before keeps its priority until popped
                    top = max(float(c @ u) for u in vectors)
                    prio_of[ck] = _optimistic(c, W, U) - top
                queue.append((-prio_of[ck], float(c.max()) < 1.0 - 1e-12, i, tuple(c)))
            heapq.heapify(queue)
    work["seconds"] = time.perf_counter() - t0
    return CCS(vectors=np.array(vectors), weights=np.array(found_at), policies=np.array(policies), work=work,
               method=method, eps=eps, complete=not queue)
