"""The sources' Q-variants: Q* of R_i and of -R_i for every source (Q^mu_R = -Q*_{-R}) by modified
policy iteration (:func:`pm_iterate`), one source at a time.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import prange

from qmanip.kernels.evaluation import (
    DENSE_EVAL_STATES, EvalWork, _pm_adopt, _pm_eval_sweep, _pm_policy, _pm_shift_par, _pm_shift_rows,
    _pm_solve_policy, _pm_transpose, eval_work
)
from qmanip.kernels.jitcache import njit
from qmanip.kernels.loops import HUGE_PAGE_BYTES, _ahead, _chunked
from qmanip.kernels.prefetch import prefetch
from qmanip.kernels.records import _F64, SlotModel, ValueTables, _check, _check_slots, read_only, stop

__all__ = ["SourceModel", "pm_iterate", "pm_sweep", "source_model"]


class SourceModel(NamedTuple):
    """What the sources' value iteration reads: ``rewards`` float64 ``(n, S, A, K)``."""

    next_state: np.ndarray
    prob: np.ndarray
    rewards: np.ndarray
    terminal: np.ndarray


def source_model(next_state, prob, rewards, terminal) -> SourceModel:
    """A :class:`SourceModel`, shapes and dtypes checked."""
    _check_slots(next_state, terminal, prob=(prob, _F64))
    _check("rewards", rewards, _F64, (rewards.shape[0],) + next_state.shape if isinstance(rewards, np.ndarray)
           and rewards.ndim == 4 else (-1,))
    return SourceModel(*read_only(next_state, prob, rewards, terminal))


@njit(cache=True, nogil=True, error_model="numpy")
def _pm_rows(lo, hi, m, gamma, cur, nxt, work, track):
    # one source (m: a SlotModel of its reward): q (2, S, A) for +R and -R; v (S, 2) gamma * V of
    # each. Returns the largest change of q and of v of each channel, and with track, how many
    # entries of work.policy changed: each channel's first action of largest new q (as
    # _pm_greedy_rows), adopted with its slots while they are in the cache
    A = m.next_state.shape[1]
    K = m.next_state.shape[2]
    q_in, v_in, q_out, v_out = cur.q, cur.v, nxt.q, nxt.v
    cp = 0.0
    cm = 0.0
    dp = 0.0
    dm = 0.0
    changed = 0
    ahead = _ahead(A * K)
    for s in range(lo, hi):
        t = min(s + ahead, hi - 1)
        if m.terminal[s]:
            for a in range(A):
                q_out[0, s, a] = 0.0
                q_out[1, s, a] = 0.0
            v_out[s, 0] = 0.0
            v_out[s, 1] = 0.0
            ap = 0
            am = 0
        else:
            bp = -np.inf
            bm = -np.inf
            ap = 0
            am = 0
            for a in range(A):
                qp = 0.0
                qn = 0.0
                for k in range(K):
                    prefetch(v_in, m.next_state[t, a, k])
                    p = m.prob[s, a, k]
                    if p != 0.0:
                        j = m.next_state[s, a, k]
                        r = m.reward[s, a, k]
                        qp += p * (r + v_in[j, 0])
                        qn += p * (-r + v_in[j, 1])
                cp = max(cp, abs(qp - q_in[0, s, a]))
                cm = max(cm, abs(qn - q_in[1, s, a]))
                q_out[0, s, a] = qp
                q_out[1, s, a] = qn
                if a > 0 and qp > q_out[0, s, ap]:
                    ap = a
                if a > 0 and qn > q_out[1, s, am]:
                    am = a
                bp = max(bp, qp)
                bm = max(bm, qn)
            v_out[s, 0] = gamma * bp
            v_out[s, 1] = gamma * bm
        dp = max(dp, abs(v_out[s, 0] - v_in[s, 0]))
        dm = max(dm, abs(v_out[s, 1] - v_in[s, 1]))
        if track:
            changed += _pm_adopt(work, 0, s, ap, m) + _pm_adopt(work, 1, s, am, m)
    return cp, cm, dp, dm, changed


@njit(cache=True, parallel=True)
def _pm_par(nchunks, m, gamma, cur, nxt, work, track):
    S = m.next_state.shape[0]
    per = np.zeros((nchunks, 4))
    adopted = np.zeros(nchunks, np.int64)
    for c in prange(nchunks):
        per[c, 0], per[c, 1], per[c, 2], per[c, 3], adopted[c] = _pm_rows(
            c * S // nchunks, (c + 1) * S // nchunks, m, gamma, cur, nxt, work, track)
    out = np.zeros(5)
    for c in range(nchunks):
        for i in range(4):
            out[i] = max(out[i], per[c, i])
    out[4] = adopted.sum()
    return out


@njit(cache=True)
def _pm_sweep(m, gamma, nchunks, cur, nxt, work, track):
    """One synchronous sweep of Q*_R and Q*_{-R} from ``cur`` into ``nxt`` (``nxt.q`` may be
    ``cur.q``); returns ``(5,)``: the largest change of Q of each channel, of gamma V of each, and
    with ``track`` how many greedy actions changed (adopted into ``work`` with their slots)."""
    if nchunks == 1:
        out = np.empty(5)
        # the first state as an int64, not the literal 0, for which numba compiles the rows again
        S = m.next_state.shape[0]
        out[0], out[1], out[2], out[3], out[4] = _pm_rows(S - S, S, m, gamma, cur, nxt, work, track)
        return out
    return _pm_par(nchunks, m, gamma, cur, nxt, work, track)


@njit(cache=True, nogil=True)
def _pm_values_rows(lo, hi, m, gamma, t):
    A = t.q.shape[2]
    for s in range(lo, hi):
        for c in range(2):
            if m.terminal[s]:
                t.v[s, c] = 0.0
            else:
                best = t.q[c, s, 0]
                for a in range(1, A):
                    best = max(best, t.q[c, s, a])
                t.v[s, c] = gamma * best


@njit(cache=True, parallel=True)
def _pm_values_par(nchunks, m, gamma, t):
    S = t.q.shape[1]
    for c in prange(nchunks):
        _pm_values_rows(c * S // nchunks, (c + 1) * S // nchunks, m, gamma, t)


@njit(cache=True)
def _pm_values(m, gamma, t, nchunks=1):
    """Fill ``t.v`` with gamma times the state values of ``t.q``'s two tables (0 at terminal states)."""
    S = t.q.shape[1]
    if nchunks == 1:
        _pm_values_rows(S - S, S, m, gamma, t)
    else:
        _pm_values_par(nchunks, m, gamma, t)


@njit(cache=True)
def _pm_loop(m, gamma, stp, evals, cur, nxt, work):
    """Modified policy iteration of both channels: per round, ``evals`` Jacobi evaluation sweeps of
    the greedy policies of ``cur.q`` (over ``(S, K)``: 1/A of a full sweep's slots), then one full
    Bellman sweep. Stops on the full sweep's residual ``||T V - V||`` (``V`` the evaluated values,
    per channel), which proves ``||Q - Q*|| <= gamma residual / (1 - gamma)`` for the swept ``Q``;
    with ``evals == 0`` (value iteration) on the change of ``Q`` between sweeps, as before #23.

    From the second evaluation sweep of a round on, the live values are moved by an Aitken
    estimate of what is left of the slowest error mode, the constant one (``P_pi 1 = 1`` off
    terminal states, so it decays only gamma-fold a sweep while the rest decays at gamma times the
    chain's mixing rate): with ``m`` the mean change of the sweep and ``rho`` its ratio to the
    last one's (clipped to ``[0, min(gamma, EXTRAPOLATE_RATE)]``), ``v += rho / (1 - rho) * m``.
    On the random family (a NumPy replica at 10^5 states) that makes an evaluation sweep cut a
    fixed policy's error about 3-fold instead of 1.1-fold; at 10^6 one source's Q* and Q^mu to
    1e-6 took 8 full sweeps and 10.7 s against 10 and 34.1 s (benchmarks/RESULTS.md). The proof of
    the error does not depend on it. A round stops moving once a sweep's largest change grows,
    and the shift is off for good after :data:`EXTRAPOLATE_STALLS` rounds without a new lowest
    residual, which leaves the plain, convergent rounds. Every round ends on a full sweep, and
    ``work`` carries the last residual and the switch in and out, so a restarted loop continues
    exactly where it stopped.

    ``nxt.q`` may be ``cur.q`` (the callers here pass one table): a full sweep reads each entry of
    Q before it writes it, and everything else reads the values ``v``, so Q is updated in place
    with the same bits and without a second ``(2, S, A)`` table.

    Above :data:`EXTRAPOLATE_MAX_GAMMA`, on at most :data:`DENSE_EVAL_STATES` states, each policy
    is evaluated exactly instead (:func:`_pm_solve_policy`: policy iteration), and the loop stops
    once a full sweep keeps the policy. With :data:`FLOOR_STALLS`, it stops at the rounding floor."""
    policy, last = work.policy, work.last
    if work.adopted[0] < 0:  # a fresh start; a continued loop's values are its last full sweep's
        _pm_values(m, gamma, cur, stp.nchunks)
    changes = last.copy()
    moved = np.empty(2)
    total = np.empty(2)
    shift = np.empty(2)
    before = np.zeros(2)
    sweeps = 0
    S = cur.v.shape[0]
    live = S - m.terminal.sum()
    dense = evals > 0 and gamma > EXTRAPOLATE_MAX_GAMMA and S <= DENSE_EVAL_STATES
    while sweeps < stp.max_sweeps:
        if dense:
            # policy iteration: a policy the last full sweep kept is optimal up to rounding, and
            # its exact values are what that sweep read, so no round can lower the residual
            if _pm_policy(stp.nchunks, m, cur.q, work) == 0 or work.stalls[0] >= FLOOR_STALLS:
                break
            _pm_solve_policy(m, gamma, policy, cur.v)
        elif evals > 0:
            changed = _pm_policy(stp.nchunks, m, cur.q, work)
            v_in, v_out = work.values, work.spare
            _pm_transpose(stp.nchunks, cur.v, v_in, False)  # (S, 2) -> (2, S): one channel contiguous
            # evaluate until well below the last residual, and no further than the tolerance asks;
            # a policy the last full sweep kept is evaluated to the tolerance (policy iteration)
            enough = gamma * 0.5 * stp.tol if changed == 0 else \
                gamma * max(EVAL_FRACTION * changes.max(), 0.5 * stp.tol)
            on = work.extrapolating[0] and gamma <= EXTRAPOLATE_MAX_GAMMA
            worst_before = np.inf
            for it in range(evals):
                _pm_eval_sweep(stp.nchunks, m.terminal, work, gamma, v_in, v_out, moved, total)
                worst = max(moved[0], moved[1])
                if on and live > 0:
                    if it > 0 and worst > worst_before:  # a shift overshot: plain sweeps this round
                        on = False
                    else:
                        for c in range(2):  # the mean change's decay rate, at most gamma (Aitken)
                            rho = 0.0 if it == 0 or before[c] == 0.0 else total[c] / before[c]
                            rho = min(max(rho, 0.0), gamma, EXTRAPOLATE_RATE) if np.isfinite(rho) else 0.0
                            shift[c] = rho / (1.0 - rho) * total[c] / live
                        if it > 0 and stp.nchunks == 1:
                            _pm_shift_rows(S - S, S, m.terminal, v_out, shift)
                        elif it > 0:
                            _pm_shift_par(stp.nchunks, m.terminal, v_out, shift)
                        before[:] = total
                worst_before = worst
                v_in, v_out = v_out, v_in
                if worst <= enough:
                    break
            _pm_transpose(stp.nchunks, cur.v, v_in, True)
        swept = _pm_sweep(m, gamma, stp.nchunks, cur, nxt, work, evals > 0)
        sweeps += 1
        if evals == 0:  # value iteration: the change of Q between sweeps (>= the residual of V)
            changes[0] = swept[0]
            changes[1] = swept[1]
        else:
            work.adopted[0] = np.int64(swept[4])
            for c in range(2):  # the residual of the values the sweep read (v holds gamma V)
                changes[c] = swept[2 + c] / gamma
            if changes.max() < work.best_residual[0]:
                work.best_residual[0] = changes.max()
                work.stalls[0] = 0
            else:
                work.stalls[0] += 1
                if work.stalls[0] >= EXTRAPOLATE_STALLS:
                    work.extrapolating[0] = False
        cur, nxt = nxt, cur
        last[:] = changes
        if changes.max() <= stp.tol:
            break
        if evals > 0 and work.stalls[0] >= FLOOR_STALLS and work.best_residual[0] <= FLOOR_ULPS * EPS * _abs_max_v(cur.v) / gamma:
            break  # at the rounding floor, which no further sweep lowers; the residual still proves the error
    return cur, nxt, sweeps, changes


@njit(cache=True)
def _pm_alloc_loop(m, gamma, stp, evals, q0):
    S = q0.shape[1]
    K = m.next_state.shape[2]
    cur = ValueTables(q0.copy(), np.zeros((S, 2)))
    work = EvalWork(np.full((2, S), -1, np.int64), np.empty((2, S, K), m.next_state.dtype), np.empty((2, S, K)),
                    np.empty((2, S, K)), np.empty((2, S)), np.empty((2, S)), np.full(2, np.inf),
                    np.ones(1, np.bool_), np.full(1, np.inf), np.zeros(1, np.int64), np.full(1, -1, np.int64))  # as eval_work, which numba cannot call
    return _pm_loop(m, gamma, stp, evals, cur, ValueTables(cur.q, np.empty((S, 2))), work)


#: The sources' evaluation extrapolates only up to this discount (measured there; nearer 1 a wrong
#: estimate took a property test's near-1 discounts from seconds to minutes).
EXTRAPOLATE_MAX_GAMMA = 0.99

#: The largest decay rate the sources' evaluation extrapolates: a shift is at most 19 times the
#: mean change, so one wrong estimate costs little even where gamma is 1 - 1e-12.
EXTRAPOLATE_RATE = 0.95

#: The sources' modified policy iteration stops short of ``tol`` once the full sweeps' residual
#: has not reached a new low for this many rounds and that low is within :data:`FLOOR_ULPS` units
#: of the values' last place: rounding then holds it there (a ``tol`` below float64's reach, such
#: as 1e-14 on values of 10, ran such problems to the 10^6-sweep cap; value iteration reaches an
#: exact floating-point fixed point there instead). The result keeps the residual it reached, so
#: its proven error is honest, only larger than ``tol``.
FLOOR_STALLS = 8

#: See :data:`FLOOR_STALLS`.
FLOOR_ULPS = 64.0

EPS = float(np.finfo(np.float64).eps)


@njit(cache=True)
def _abs_max_v(v):
    out = 0.0
    for s in range(v.shape[0]):
        for c in range(v.shape[1]):
            out = max(out, abs(v[s, c]))
    return out


#: The sources' evaluation stops shifting the values for good after this many rounds in a row
#: without a new lowest residual (the plain rounds of modified policy iteration always converge).
EXTRAPOLATE_STALLS = 3

#: The sources' evaluation sweeps stop once one moves the values by at most this fraction of the
#: last full sweep's residual (or after :func:`mpi_evals` sweeps).
EVAL_FRACTION = 0.1


def mpi_evals(A: int) -> int:
    """The most evaluation sweeps per full sweep of the sources' modified policy iteration."""
    return 4 * max(1, int(A))


def _one_source(m: SourceModel, i: int):
    """Source ``i`` of ``m`` as the :class:`SlotModel` its value iteration reads."""
    return SlotModel(m.next_state, m.prob, m.rewards[i], m.terminal)


def pm_iterate(m: SourceModel, gamma: float, tol: float, max_sweeps: int, nchunks: int, progress=None, q0=None,
               evals: int | None = None):
    """Solve every source's reward and its negation, one source after the other: modified policy
    iteration by default (:func:`_pm_loop`, ``evals`` evaluation sweeps of the greedy policies per
    full Bellman sweep, default :func:`mpi_evals`), each source until its last full sweep's residual
    ``||T V - V||`` is ``<= tol`` for both channels, so a source's result does not depend on the
    others; ``evals=0`` is plain value iteration, stopped on the change of Q between sweeps (which
    bounds the residual). Starts from 0, or from ``q0`` ``(2n, S, A)`` to continue an earlier run
    (a float64 C-ordered ``q0`` is used as the work table and overwritten). ``progress(sweeps,
    change)``, if given, is called every few sweeps of each source.
    Returns ``(q (2n, S, A), full sweeps of the slowest source, residuals (2n,))``: channel ``2i``
    is ``Q*_{R_i}``, ``2i + 1`` is ``Q*_{-R_i}``."""
    S, A, K = m.next_state.shape
    evals = mpi_evals(A) if evals is None else int(evals)
    n = m.rewards.shape[0]
    q = np.zeros((2 * n, S, A)) if q0 is None else np.ascontiguousarray(q0, dtype=np.float64)
    changes = np.empty(2 * n)
    most = 0
    stp = stop(tol, max_sweeps, nchunks)
    for i in range(n):
        one, start = _one_source(m, i), q[2 * i:2 * i + 2]
        if progress is None and S * A * 8 < HUGE_PAGE_BYTES:
            cur, _, sweeps, ch = _pm_alloc_loop(one, gamma, stp, evals, start)
        else:
            work = eval_work(S, K, m.next_state.dtype)

            def run(c, n_, k, _, one=one, work=work):
                return _pm_loop(one, gamma, stp._replace(max_sweeps=k), evals, c, n_, work)
            cur, sweeps, ch = _chunked(run, ValueTables(start, np.zeros((S, 2))), ValueTables(start, np.empty((S, 2))),
                                       max_sweeps, tol, m.next_state.size, progress)
        if cur.q.ctypes.data != start.ctypes.data:
            start[...] = cur.q
        changes[2 * i:2 * i + 2] = ch
        most = max(most, int(sweeps))
    return q, most, changes


def pm_sweep(m: SlotModel, gamma: float, q, nchunks: int = 1):
    """One sweep of one source's ``q`` ``(2, S, A)`` (Q of ``R`` and of ``-R``, ``R`` = ``m.reward``);
    returns the next ``(2, S, A)``."""
    C, S, A = q.shape
    cur = ValueTables(np.array(q, dtype=np.float64), np.zeros((S, 2)))
    _pm_values(m, gamma, cur)
    nxt = ValueTables(np.empty((C, S, A)), np.empty((S, 2)))
    _pm_sweep(m, gamma, int(nchunks), cur, nxt, eval_work(0, m.next_state.shape[2], m.next_state.dtype), False)
    return nxt.q
