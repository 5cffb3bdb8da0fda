"""Exact solvers on the padded arrays: value iteration, Q-variants, policy evaluation.

All results carry a proven sup-norm error bound ``error`` on Q: synchronous value
iteration stopped when ``||Q_{k+1} - Q_k|| <= eps`` is within ``c eps / (1 - c)`` of its
fixed point, plus an allowance for float rounding (:func:`rounding_allowance`). ``c`` is
:attr:`Problem.contraction <qmanip.Problem>`, the Lipschitz constant of the stored rows'
Bellman operator: ``gamma`` when the rows sum to exactly 1, a few units in the last place
above it when rounding leaves them a little off (docs/TOLERANCES.md).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from qmanip import kernels
from qmanip.model.problem import Problem

__all__ = [
    "Solution",
    "QVariants",
    "value_iteration",
    "q_star",
    "q_mu",
    "source_variants",
    "evaluate_policy",
    "greedy_policy",
    "rounding_allowance",
    "check_variants",
    "DEFAULT_TOL",
]

from qmanip._defaults import DEFAULT_TOL  # noqa: E402
from qmanip._deprecate import old_names

_EPS = np.finfo(np.float64).eps


def stop_error(problem: Problem, change) -> float | np.ndarray:
    """``c change / (1 - c)``, ``c`` = ``problem.contraction``: how far an iterate of the stored
    rows' Bellman operator whose last sweep (or residual) moved by ``change`` is from its fixed point."""
    c = problem.contraction
    return c * change / (1 - c)


def _value_scale(problem: Problem, reward: np.ndarray) -> float:
    """``max |reward| / (1 - c)`` over the slots backups read: a bound of every ``|Q|`` of ``reward``."""
    return _abs_max(reward, problem.read_slots()) / (1 - problem.contraction)


def rounding_allowance(scale: float, terms: int, gamma: float) -> float:
    """A bound on accumulated float64 rounding in iterated backups of magnitude ``<= scale``.

    One backup sums ``terms`` terms of size ``<= scale`` (error ``<= (terms + 2) eps scale``); the
    error is contracted by ``gamma`` each sweep, so it stays below
    ``(terms + 2) eps scale / (1 - gamma)``. Doubled for safety.
    """
    return 2.0 * (terms + 2) * _EPS * max(float(scale), 1.0) / (1.0 - gamma)


@dataclass(frozen=True, eq=False)
class Solution:
    """``q`` ``(S, A)``, ``v`` ``(S,)``, ``sweeps`` run and ``error``: proven ``||q - Q_exact||_inf`` bound."""

    q: np.ndarray
    v: np.ndarray
    sweeps: int
    error: float


def _reward(problem: Problem, reward) -> np.ndarray:
    if reward is None:
        return problem.target_reward
    r = np.ascontiguousarray(reward, dtype=np.float64)
    if r.shape == (problem.S, problem.A):
        r = np.ascontiguousarray(np.broadcast_to(r[..., None], problem.next_state.shape))
    if r.shape != problem.next_state.shape:
        raise ValueError(f"reward: expected shape {problem.next_state.shape} or {(problem.S, problem.A)}, got {r.shape}")
    if not (np.isfinite(r.min()) and np.isfinite(r.max())):
        raise ValueError("reward: contains non-finite values")
    return r


def _slots(problem: Problem, reward: np.ndarray) -> kernels.SlotModel:
    """The expectation model of ``problem`` with slot reward ``reward``."""
    return kernels.slot_model(problem.next_state, problem.prob, reward, problem.terminal)


def _abs_max(r: np.ndarray, where: np.ndarray | None = None) -> float:
    """``max |r|`` (over the entries where ``where`` is True; 0 if none) without an ``|r|`` temporary."""
    if where is None:
        return float(max(r.max(), -r.min())) if r.size else 0.0
    return float(max(r.max(where=where, initial=0.0), -r.min(where=where, initial=0.0)))


def _stage(progress, name: str):
    """``progress(stage, sweeps, change)`` bound to one stage name, as the kernels' ``(sweeps, change)`` callback."""
    return None if progress is None else (lambda n, c: progress(name, int(n), float(c)))


def _relabel(progress, name: str):
    """``progress`` with its stage name replaced by ``name``."""
    return None if progress is None else (lambda _stage, n, c: progress(name, n, c))


def _check_tol(tol: float) -> float:
    tol = float(tol)
    if not (tol > 0 and np.isfinite(tol)):
        raise ValueError(f"tol: expected a finite number > 0, got {tol!r}")
    return tol


def value_iteration(problem: Problem, reward: np.ndarray | None = None, *, tol: float = DEFAULT_TOL,
                    max_sweeps: int = 1_000_000, q0: np.ndarray | None = None, progress=None) -> Solution:
    """Q* of ``reward`` ``(S, A, K)`` (default: the target reward) under the true dynamics.

    Synchronous sweeps ``Q(s,a) <- sum_k p_k [R_k + gamma max_a' Q(s'_k, a')]`` from ``q0``
    (default 0) until the change is ``<= tol``. ``progress(stage, sweeps, change)``, if
    given, is called every few sweeps (the result is the same with or without it).
    """
    r = _reward(problem, reward)
    tol = _check_tol(tol)
    S, A, K = problem.next_state.shape
    q0 = np.zeros((S, A)) if q0 is None else np.array(q0, dtype=np.float64)
    q, gv, sweeps, change = kernels.expect_iterate(
        _slots(problem, r), problem.gamma, q0, tol, int(max_sweeps), kernels.chunks_for(S, A, K),
        progress=_stage(progress, "value iteration"))
    v = np.where(problem.terminal, 0.0, q.max(axis=1))
    err = stop_error(problem, change) + rounding_allowance(_value_scale(problem, r), K, problem.contraction)
    return Solution(q=q, v=v, sweeps=int(sweeps), error=float(err))


def q_star(problem: Problem, reward: np.ndarray | None = None, **kw) -> Solution:
    """Optimal Q of ``reward`` (alias of :func:`value_iteration`)."""
    return value_iteration(problem, reward, **kw)


def q_mu(problem: Problem, reward: np.ndarray | None = None, **kw) -> Solution:
    """Q of the *worst* policy, ``Q^mu_R = -Q*_{-R}`` (paper, Lemma 1)."""
    r = _reward(problem, reward)
    sol = value_iteration(problem, -r, **kw)
    return Solution(q=-sol.q, v=-sol.v, sweeps=sol.sweeps, error=sol.error)


@dataclass(frozen=True, eq=False)
class QVariants:
    """Per-source Q-variants, each ``(n, S, A)``, with their proven errors ``(n,)``.

    ``q_abs`` (``Q*_{|R_i|}``) is filled only when requested, for the nonlinear initialisation;
    that initialisation is approximate (not proven sound), so it carries no error of its own.
    """

    q_star: np.ndarray
    q_mu: np.ndarray
    error_star: np.ndarray
    error_mu: np.ndarray
    q_abs: np.ndarray | None = None
    sweeps: int = 0


def check_variants(problem: Problem, variants: "QVariants", field: str = "variants",
                   stacklevel: int = 3) -> "QVariants":
    """User-supplied ``variants`` checked against the ``problem`` they were solved in, before any
    work: ``q_star`` and ``q_mu`` of shape ``(n, S, A)`` and finite, ``error_star`` and ``error_mu``
    of shape ``(n,)``, finite and ``>= 0``, ``q_abs`` (when given) ``(n, S, A)`` and finite, and
    ``Q^mu <= Q*`` within the stated errors (the worst policy never beats the best). Values at
    ``problem``'s terminal states, 0 by definition, are read as 0: when any is not, a copy with
    those rows zeroed is returned, with a :class:`~qmanip.errors.TerminalValuesWarning` naming
    the first. Anything else wrong raises ``ValueError`` naming the field and the entry."""
    import warnings

    from qmanip.errors import TerminalValuesWarning

    n, S, A = problem.n_sources, problem.S, problem.A
    if not isinstance(variants, QVariants):
        raise ValueError(f"{field}: expected a qmanip.solve.QVariants, got {type(variants).__name__}")
    tables = {"q_star": variants.q_star, "q_mu": variants.q_mu}
    if variants.q_abs is not None:
        tables["q_abs"] = variants.q_abs
    for name, q in tables.items():
        q = np.asarray(q)
        if q.shape != (n, S, A) or q.dtype.kind not in "fiu":
            raise ValueError(f"{field}.{name}: expected numbers of shape {(n, S, A)}, got {q.dtype} {q.shape}")
        bad = ~np.isfinite(q)
        if bad.any():
            raise ValueError(f"{field}.{name}{list(map(int, np.argwhere(bad)[0]))}: {float(q[bad][0])!r} is not finite")
    for name in ("error_star", "error_mu"):
        e = np.asarray(getattr(variants, name), dtype=np.float64)
        if e.shape != (n,):
            raise ValueError(f"{field}.{name}: expected shape ({n},), got {e.shape}")
        bad = ~(np.isfinite(e) & (e >= 0))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"{field}.{name}[{i}]: {float(e[i])!r} is not a finite error >= 0")
    live = ~problem.terminal
    slack = (np.asarray(variants.error_star, dtype=np.float64) + np.asarray(variants.error_mu, dtype=np.float64))
    over = (np.asarray(variants.q_mu) - np.asarray(variants.q_star) > slack[:, None, None]) & live[None, :, None]
    if over.any():
        i, s, a = map(int, np.argwhere(over)[0])
        raise ValueError(f"{field}: q_mu[{i}, {s}, {a}] = {float(variants.q_mu[i, s, a])!r} exceeds q_star[{i}, {s}, "
                         f"{a}] = {float(variants.q_star[i, s, a])!r} by more than their errors: the worst policy's value cannot "
                         f"exceed the best's, so these are not the Q-variants of this problem")
    term = problem.terminal
    off = {name: np.asarray(q)[:, term] != 0 for name, q in tables.items()} if term.any() else {}
    first = next(((name, m) for name, m in off.items() if m.any()), None)
    if first is None:
        return variants
    name, m = first
    i, j, a = map(int, np.argwhere(m)[0])
    s = int(np.flatnonzero(term)[j])
    warnings.warn(f"{field}.{name}[{i}, {s}, {a}] is {float(tables[name][i, s, a])!r} at a terminal state of the sources' "
                  f"model, where every value is 0; the terminal rows were read as 0",
                  TerminalValuesWarning, stacklevel=stacklevel)
    zeroed = {name: np.where(term[None, :, None], 0.0, np.asarray(q, dtype=np.float64)) for name, q in tables.items()}
    return replace(variants, **zeroed)


def _variants(problem: Problem, rewards: np.ndarray, tol: float, max_sweeps: int, progress,
              start: "QVariants | None" = None, consume: bool = False, evals: int | None = None) -> "QVariants":
    """Q* and Q^mu of every reward in ``rewards`` ``(n, S, A, K)`` by value iteration, one
    reward after the other, each pass computing Q*_R and Q*_{-R} together (continued from
    ``start``'s tables when given), with proven errors. ``consume=True``
    continues in ``start``'s own table when it has one (``start`` is then overwritten)."""
    S, A, K = problem.next_state.shape
    m = kernels.source_model(problem.next_state, problem.prob, rewards, problem.terminal)
    q0 = None
    if start is not None:
        block = start.q_star.base
        if consume and block is not None and block is start.q_mu.base and block.shape == (2 * len(rewards), S, A):
            q0 = block
            np.negative(q0[1::2], out=q0[1::2])
        else:
            q0 = np.empty((2 * len(rewards), S, A))
            q0[0::2] = start.q_star
            np.negative(start.q_mu, out=q0[1::2])
    q, sweeps, changes = kernels.pm_iterate(m, problem.gamma, tol, max_sweeps, kernels.chunks_for(S, A, K), progress,
                                             q0=q0, evals=evals)
    rnd = np.array([rounding_allowance(_value_scale(problem, r), K, problem.contraction) for r in rewards])
    np.negative(q[1::2], out=q[1::2])  # Q^mu = -Q*_{-R}, in place: both are views of one table
    return QVariants(q_star=q[0::2], q_mu=q[1::2], error_star=stop_error(problem, changes[0::2]) + rnd,
                    error_mu=stop_error(problem, changes[1::2]) + rnd, sweeps=int(sweeps) + (start.sweeps if start else 0))


def source_variants(problem: Problem, *, tol: float = DEFAULT_TOL, absolute: bool = False,
                    progress=None, start: "QVariants | None" = None, evals: int | None = None) -> QVariants:
    """Q*_i and Q^mu_i (and with ``absolute=True`` Q*_{|R_i|}) for every source reward: one
    source after the other, Q*_i and Q^mu_i in one pass (the slot arrays are read once a sweep
    for both; see :func:`qmanip.kernels.pm_iterate`). ``start``: an earlier result to continue
    from (to a finer ``tol``). ``progress(stage, sweeps, change)`` as :func:`value_iteration`.
    ``evals``: evaluation sweeps per full sweep of the modified policy iteration (default
    :func:`qmanip.kernels.mpi_evals`; 0 is plain value iteration, whose float order the
    baselines' greedy source policies keep)."""
    tol = _check_tol(tol)
    var = _variants(problem, problem.source_rewards, tol, 1_000_000,
                    _stage(progress, f"{problem.n_sources} sources: Q* and Q^mu"), start, evals=evals)
    if absolute:
        n = problem.n_sources
        absq = np.stack([value_iteration(problem, np.abs(R), tol=tol,
                                         progress=_relabel(progress, f"source {i + 1}/{n}: Q* of |R|")).q
                         for i, R in enumerate(problem.source_rewards)])
        var = replace(var, q_abs=absq)
    return var


def _policy_weights(problem: Problem, policy) -> tuple[np.ndarray, float]:
    """``(w, c)``: the policy as ``(S, A)`` weights and the Lipschitz constant of its evaluation
    operator, ``problem.contraction`` times the largest weight row's mass (exact arithmetic). Rows
    of an ``(S, A)`` policy may sum to 1 within :data:`~qmanip.model.validation.ROW_SUM_TOL`; they are
    normalised as the problem's rows are (:func:`~qmanip.model.validation.normalised_rows`)."""
    from qmanip.model.validation import ROW_SUM_TOL, normalised_rows

    pol = np.asarray(policy)
    S, A = problem.S, problem.A
    if pol.shape == (S,):
        if pol.dtype.kind not in "iu" or (pol < 0).any() or (pol >= A).any():
            raise ValueError(f"policy: expected action indices in 0..{A - 1}, shape ({S},)")
        w = np.zeros((S, A))
        w[np.arange(S), pol] = 1.0
        return w, problem.contraction
    if pol.shape == (S, A):
        w = np.asarray(pol, dtype=np.float64)
        sums = w.sum(1)
        if not np.isfinite(w).all() or (w < 0).any() or (np.abs(sums - 1) > ROW_SUM_TOL).any():
            raise ValueError("policy: each row of an (S, A) policy must be a probability distribution")
        w, err = normalised_rows(w, sums, problem.terminal)
        if err == 0.0:
            return w, problem.contraction
        c = float(np.nextafter(problem.contraction * (1.0 + err), np.inf))
        if not c < 1.0:
            raise ValueError(f"policy: rows that sum to 1 only within {err:.3g} (float64 rounding) at gamma "
                             f"{problem.gamma!r} leave no proven finite Q^pi")
        return w, c
    raise ValueError(f"policy: expected shape ({S},) or ({S}, {A}), got {pol.shape}")


#: Up to this many states :func:`evaluate_policy` solves the linear system directly.
DENSE_STATES = 3000
#: ``method="linear"`` is refused above this many states (its dense system would be >= 3.2 GB).
LINEAR_MAX_STATES = 20_000


def evaluate_policy(problem: Problem, policy, reward: np.ndarray | None = None, *,
                    method: str = "auto", tol: float = DEFAULT_TOL) -> Solution:
    """Q^pi of a policy (``(S,)`` actions or ``(S, A)`` probabilities) on ``reward``.

    ``method="linear"`` solves ``(I - gamma P_pi) V = R_pi`` (dense) and proves its ``error`` from
    the residual of the result: with ``rho = ||T_pi q - q||`` (one backup of the solved ``q``),
    ``||q - Q^pi|| <= rho / (1 - c)`` because ``T_pi`` is a ``c``-contraction (``c`` the problem's
    :attr:`~qmanip.Problem.contraction`, times the largest weight row's mass for an ``(S, A)``
    policy), plus the rounding allowance of that one backup (``K`` terms, ``K + A`` for a
    stochastic policy). ``"iterative"`` runs synchronous policy evaluation with the proven bound
    ``c eps / (1 - c)``; ``"auto"`` is linear up to :data:`DENSE_STATES` states.
    """
    w, c = _policy_weights(problem, policy)
    r = _reward(problem, reward)
    S, A, K = problem.next_state.shape
    g = problem.gamma
    # a stochastic policy's value sums A weighted terms more per backup than a deterministic one's
    terms = K + (A if (np.count_nonzero(w, axis=1) > 1).any() else 0)
    if method == "auto":
        method = "linear" if S <= DENSE_STATES else "iterative"
    if method == "linear" and S > LINEAR_MAX_STATES:
        raise ValueError(f"method: 'linear' builds a dense {S} x {S} system ({8 * S * S / 1e9:.3g} GB); "
                         f"it is allowed up to {LINEAR_MAX_STATES:,} states, use 'iterative'")
    if method == "linear":
        live = ~problem.terminal
        coef = (w[:, :, None] * problem.prob) * live[:, None, None]  # (S, A, K)
        rows = np.broadcast_to(np.arange(S)[:, None, None], coef.shape)
        P = np.zeros((S, S))
        np.add.at(P, (rows.ravel(), problem.next_state.ravel()), coef.ravel())
        R_pi = (coef * r).sum(axis=(1, 2))
        V = np.linalg.solve(np.eye(S) - g * P, R_pi)
        V[problem.terminal] = 0.0
        q = (problem.prob * (r + g * V[problem.next_state])).sum(axis=2)
        q[problem.terminal] = 0.0
        # one backup of q gives its residual (compiled, no temporaries), hence a proven error
        _, _, _, rho = kernels.expect_iterate(_slots(problem, r), g, q, 0.0, 1, kernels.chunks_for(S, A, K), policy=w)
        scale = max(_abs_max(q), _abs_max(r, problem.read_slots()))
        error = rho / (1 - c) + (terms + 2) * 4 * _EPS * max(scale, 1.0) / (1 - c)
        return Solution(q=q, v=V, sweeps=0, error=float(error))
    if method == "iterative":
        tol = _check_tol(tol)
        q, _, sweeps, change = kernels.expect_iterate(
            _slots(problem, r), g, np.zeros((S, A)), tol, 1_000_000, kernels.chunks_for(S, A, K), policy=w)
        v = np.where(problem.terminal, 0.0, (w * q).sum(axis=1))
        scale = _abs_max(r, problem.read_slots()) / (1 - c)
        return Solution(q=q, v=v, sweeps=int(sweeps),
                        error=float(c * change / (1 - c) + rounding_allowance(scale, terms, c)))
    raise ValueError(f"method: expected 'auto', 'linear' or 'iterative', got {method!r}")


def greedy_policy(q: np.ndarray, keep: np.ndarray | None = None) -> np.ndarray:
    """``argmax_a q(s, a)`` over kept actions (first on ties), int64 ``(S,)``."""
    q = np.asarray(q, dtype=np.float64)
    if keep is not None:
        q = np.where(keep, q, -np.inf)
    return np.argmax(q, axis=1).astype(np.int64)


#: ``Variants``: the name of 0.1 of :class:`QVariants`, for one release
__getattr__ = old_names(__name__, {"Variants": QVariants})
