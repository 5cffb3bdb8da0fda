"""Compiled sweeps over the padded ``(S, A, K)`` arrays (numba), behind typed records.

The arrays a sweep reads are grouped into one record, checked once at the Python boundary
(:func:`slot_model`, :func:`lite_model`, :func:`interval_arrays`):

- :class:`SlotModel` ``(next_state, prob, reward, terminal)``: expectation backups (value
  iteration, policy evaluation, Q* and Q^mu together);
- :class:`LiteModel` ``(next_state, reach, reward, terminal)``: the Q-M / M-Q-M backups,
  which read only which slots are reachable;
- :class:`IntervalArrays` ``(next_state, lo, hi, miss, reward, terminal)``: interval Q-M / M-Q-M;
- :class:`BoundParams` ``(gamma, ub_shift, lb_shift, monotone, r_lo, r_hi)``: the scalars of
  a bound sweep (noise shifts, M-Q-M's clamp, the rewards of unseen transitions).

Every sweep is synchronous (Jacobi): it reads ``*_in`` and writes ``*_out``, so states are
independent and the result does not depend on the number of threads. Each backup comes as a
serial row function (``_*_rows``), a parallel wrapper that splits the states into chunks
(``_*_par``) and a loop of sweeps (``_*_loop``); the Python entry points (``*_iterate``) pick
one by the number of chunks.

Why four loops and not one skeleton parameterised by the backup: numba can take a compiled
function as an argument, but it then compiles the taking function anew in every process (its
cache key holds the dispatcher's identity: a two-line skeleton called with two backups missed
the cache on every run, four fresh compilations each time), which would add about half a
second to every first call. The loops therefore stay one per backup; they share the start
(:func:`_bound_start`), the row helpers (:func:`_zero_state`, :func:`_settle`) and the
Python driver (:func:`_chunked`).

Work tables: for large problems the entry points allocate them with NumPy and pass them to
the compiled loops: NumPy advises transparent huge pages for arrays of 4 MB and more on
Linux, so the randomly gathered value tables cost fewer TLB misses than tables allocated
inside numba (``python benchmarks/scale.py`` at 10^6 states: M-Q-M sweep 0.31 s before,
0.24-0.26 s after). Small problems allocate inside numba (``_*_alloc_loop``), which keeps
the per-call dispatch short.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from numba import njit, prange

__all__ = ["SlotModel", "LiteModel", "IntervalArrays", "SourceModel", "BoundParams", "slot_model", "lite_model",
           "interval_arrays", "source_model", "expect_iterate", "pm_iterate", "bound_iterate", "interval_iterate",
           "reachable_states", "chunks_for"]

#: NumPy advises transparent huge pages from this array size up (Linux); smaller work tables
#: are allocated inside numba.
HUGE_PAGE_BYTES = 1 << 22

#: Below this many slots a sweep runs on one thread (parallel launch costs more than it saves).
PARALLEL_SLOTS = 200_000

#: With a progress callback, each compiled call runs about this many slot updates
#: (at least one sweep) before reporting.
PROGRESS_SLOTS = 20_000_000


# --------------------------------------------------------------------------------------
# Records (checked at the boundary)
# --------------------------------------------------------------------------------------
class SlotModel(NamedTuple):
    """What an expectation backup reads: ``next_state`` int32/int64 ``(S, A, K)``, ``prob`` and
    ``reward`` float64 ``(S, A, K)``, ``terminal`` bool ``(S,)``."""

    next_state: np.ndarray
    prob: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray


class LiteModel(NamedTuple):
    """What a Q-M / M-Q-M backup reads: ``reach`` bool ``(S, A, K)`` in place of ``prob``."""

    next_state: np.ndarray
    reach: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray


class IntervalArrays(NamedTuple):
    """What an interval backup reads: per-slot probability bounds ``lo``, ``hi`` ``(S, A, K)``
    and the unseen mass ``miss`` ``(S, A)``."""

    next_state: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    miss: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray


class BoundParams(NamedTuple):
    """Scalars of a bound sweep: UB backs up ``R + ub_shift``, LB ``R + lb_shift``; ``monotone``
    clamps by the previous iterate (M-Q-M); ``[r_lo, r_hi]`` bounds unseen transitions' rewards."""

    gamma: float
    ub_shift: float
    lb_shift: float
    monotone: bool
    r_lo: float = 0.0
    r_hi: float = 0.0


def _check(name: str, a, dtypes, shape) -> None:
    if not isinstance(a, np.ndarray) or a.dtype not in dtypes or a.shape != shape:
        got = f"{a.dtype} {a.shape}" if isinstance(a, np.ndarray) else type(a).__name__
        raise ValueError(f"{name}: expected {'/'.join(np.dtype(d).name for d in dtypes)} {shape}, got {got}")


_INDEX = (np.dtype(np.int32), np.dtype(np.int64))
_F64 = (np.dtype(np.float64),)
_BOOL = (np.dtype(np.bool_),)


def _check_slots(next_state, terminal, **slot_arrays) -> None:
    if not isinstance(next_state, np.ndarray) or next_state.ndim != 3:
        raise ValueError("next_state: expected an (S, A, K) index array")
    shape = next_state.shape
    _check("next_state", next_state, _INDEX, shape)
    _check("terminal", terminal, _BOOL, shape[:1])
    for name, (a, dtypes) in slot_arrays.items():
        _check(name, a, dtypes, shape)


def slot_model(next_state, prob, reward, terminal) -> SlotModel:
    """A :class:`SlotModel`, shapes and dtypes checked."""
    _check_slots(next_state, terminal, prob=(prob, _F64), reward=(reward, _F64))
    return SlotModel(next_state, prob, reward, terminal)


def lite_model(next_state, reach, reward, terminal) -> LiteModel:
    """A :class:`LiteModel`, shapes and dtypes checked."""
    _check_slots(next_state, terminal, reach=(reach, _BOOL), reward=(reward, _F64))
    return LiteModel(next_state, reach, reward, terminal)


def interval_arrays(next_state, lo, hi, miss, reward, terminal) -> IntervalArrays:
    """An :class:`IntervalArrays`, shapes and dtypes checked."""
    _check_slots(next_state, terminal, lo=(lo, _F64), hi=(hi, _F64), reward=(reward, _F64))
    _check("miss", miss, _F64, next_state.shape[:2])
    return IntervalArrays(next_state, lo, hi, miss, reward, terminal)


# --------------------------------------------------------------------------------------
# The Python driver shared by every loop
# --------------------------------------------------------------------------------------
def _chunked(run, pairs, max_sweeps, tol, slots, progress, trace=None):
    """Drive a restartable compiled loop, in one call or, with ``progress``, in chunks of
    sweeps with ``progress(sweeps, change)`` after each (the sweeps are the same either way).

    ``pairs``: ``(current, spare)`` buffers, one pair per iterate. ``run(current, spare, n,
    trace)`` runs up to ``n`` sweeps from ``current`` and returns ``(*latest, sweeps,
    *changes)``, one latest array per pair (it is one of the pair's two buffers).
    """
    step = max_sweeps if progress is None else max(1, PROGRESS_SLOTS // max(slots, 1))
    cur, spare = [a for a, _ in pairs], [b for _, b in pairs]
    done = 0
    while True:
        n = min(step, max_sweeps - done)
        out = run(cur, spare, n, None if trace is None else trace[done:])
        latest, sweeps, changes = out[:len(cur)], out[len(cur)], out[len(cur) + 1:]
        done += sweeps
        spare = [b if x.ctypes.data == a.ctypes.data else a for x, a, b in zip(latest, cur, spare)]
        cur = list(latest)
        change = max(changes)
        if progress is not None:
            progress(done, change)
        if change <= tol or done >= max_sweeps or sweeps < n:
            return (*cur, done, *changes)


def chunks_for(S: int, A: int, K: int) -> int:
    """Number of state chunks for the parallel sweeps (1 means serial)."""
    if S * A * K < PARALLEL_SLOTS:
        return 1
    return int(min(S, 8 * numba.get_num_threads()))


def _small(*tables) -> bool:
    """Whether every work table is small enough to allocate inside numba."""
    return all(t.size * 8 < HUGE_PAGE_BYTES for t in tables)


# --------------------------------------------------------------------------------------
# Expectation backups: value iteration (greedy) and policy evaluation (given weights)
# --------------------------------------------------------------------------------------
@njit(cache=True, nogil=True, error_model="numpy")
def _expect_rows(lo, hi, m, gamma, policy, use_policy, q_in, v_in, q_out, v_out):
    # v_in / v_out hold gamma * V (one multiply per state instead of one per slot)
    A = m.next_state.shape[1]
    K = m.next_state.shape[2]
    change = 0.0
    for s in range(lo, hi):
        if m.terminal[s]:
            for a in range(A):
                q_out[s, a] = 0.0
            v_out[s] = 0.0
            continue
        best = -np.inf
        acc = 0.0
        ns = m.next_state[s]
        pr = m.prob[s]
        rw = m.reward[s]
        for a in range(A):
            q = 0.0
            for k in range(K):
                p = pr[a, k]
                if p != 0.0:
                    q += p * (rw[a, k] + v_in[ns[a, k]])
            change = max(change, abs(q - q_in[s, a]))
            q_out[s, a] = q
            if use_policy:
                acc += policy[s, a] * q
            else:
                best = max(best, q)
        v_out[s] = gamma * (acc if use_policy else best)
    return change


@njit(cache=True, parallel=True)
def _expect_par(nchunks, m, gamma, policy, use_policy, q_in, v_in, q_out, v_out):
    S = m.next_state.shape[0]
    changes = np.zeros(nchunks)
    for c in prange(nchunks):
        changes[c] = _expect_rows(c * S // nchunks, (c + 1) * S // nchunks, m, gamma, policy, use_policy,
                                  q_in, v_in, q_out, v_out)
    return changes.max()


_NO_POLICY = np.zeros((1, 1))


def expect_iterate(m: SlotModel, gamma: float, q0, tol: float, max_sweeps: int, nchunks: int, policy=None,
                   progress=None):
    """Iterate the expectation backup of ``m`` from ``q0`` until the sup-norm change is ``<= tol``:
    greedy (value iteration) or, with ``policy`` ``(S, A)`` weights, policy evaluation.

    ``progress(sweeps, change)``, if given, is called every few sweeps.
    Returns ``(q, gamma * v, sweeps, last_change)``.
    """
    S, A = q0.shape
    use_policy = policy is not None
    policy = _NO_POLICY if policy is None else policy
    if progress is None and _small(q0):
        return _expect_alloc_loop(m, gamma, policy, use_policy, tol, max_sweeps, nchunks,
                                  np.asarray(q0, dtype=np.float64))
    q_in = np.array(q0, dtype=np.float64)
    v = np.zeros(S), np.empty(S)  # recomputed from q at the start of every call
    last = {}

    def run(cur, spare, n, _):
        q, last["gv"], sweeps, change = _expect_loop(m, gamma, policy, use_policy, tol, n, nchunks, cur[0], v[0],
                                                     spare[0], v[1])
        return q, sweeps, change
    q, sweeps, change = _chunked(run, [(q_in, np.empty_like(q_in))], max_sweeps, tol, m.next_state.size, progress)
    return q, last["gv"], sweeps, change


@njit(cache=True)
def _expect_alloc_loop(m, gamma, policy, use_policy, tol, max_sweeps, nchunks, q0):
    S, A = q0.shape
    return _expect_loop(m, gamma, policy, use_policy, tol, max_sweeps, nchunks, q0.copy(), np.zeros(S),
                        np.empty((S, A)), np.empty(S))


@njit(cache=True)
def _expect_loop(m, gamma, policy, use_policy, tol, max_sweeps, nchunks, q_in, v_in, q_out, v_out):
    S, A = q_in.shape
    for s in range(S):
        if m.terminal[s]:
            for a in range(A):
                q_in[s, a] = 0.0
        elif use_policy:
            acc = 0.0
            for a in range(A):
                acc += policy[s, a] * q_in[s, a]
            v_in[s] = gamma * acc
        else:
            v_in[s] = gamma * q_in[s].max()
    change = np.inf
    sweeps = 0
    while sweeps < max_sweeps:
        if nchunks == 1:
            change = _expect_rows(0, S, m, gamma, policy, use_policy, q_in, v_in, q_out, v_out)
        else:
            change = _expect_par(nchunks, m, gamma, policy, use_policy, q_in, v_in, q_out, v_out)
        sweeps += 1
        q_in, q_out = q_out, q_in
        v_in, v_out = v_out, v_in
        if change <= tol:
            break
    return q_in, v_in, sweeps, change


# --------------------------------------------------------------------------------------
# Q-M / M-Q-M bound backups (UB and LB fused: the slot arrays are read once per sweep)
# --------------------------------------------------------------------------------------
def _bound_buffers(ub0, lb0):
    """NumPy work tables for the bound iterations: the ``(current, spare)`` pairs of ``ub`` and
    ``lb`` ``(S, A)`` (current holds the start), and the two interleaved ``gamma * V`` tables
    ``(S, 2)`` (recomputed from ``ub``/``lb`` at the start of every call)."""
    S, A = ub0.shape
    pairs = [(np.array(ub0, dtype=np.float64), np.empty((S, A))), (np.array(lb0, dtype=np.float64), np.empty((S, A)))]
    return pairs, (np.zeros((S, 2)), np.empty((S, 2)))


@njit(cache=True)
def _bound_start(ub, lb, v, terminal, gamma):
    """Zero the terminal rows of the start ``ub``/``lb`` (in place) and fill ``v`` ``(S, 2)``
    with the interleaved ``gamma * V`` of both."""
    S, A = ub.shape
    for s in range(S):
        if terminal[s]:
            for a in range(A):
                ub[s, a] = 0.0
                lb[s, a] = 0.0
            v[s, 0] = 0.0
            v[s, 1] = 0.0
        else:
            v[s, 0] = gamma * ub[s].max()
            v[s, 1] = gamma * lb[s].max()


@njit(cache=True, nogil=True, error_model="numpy")
def _zero_state(s, ub_out, lb_out, v_out):
    """A terminal state's row of a bound sweep: bounds and values exactly 0."""
    for a in range(ub_out.shape[1]):
        ub_out[s, a] = 0.0
        lb_out[s, a] = 0.0
    v_out[s, 0] = 0.0
    v_out[s, 1] = 0.0


@njit(cache=True, nogil=True, error_model="numpy")
def _settle(u, l, s, a, monotone, ub_in, lb_in, ub_out, lb_out, change, vu, vl):
    """Store one pair's backed-up bounds (M-Q-M clamps them by the previous iterate); returns
    the sweep's running ``change`` and the state's running ``max_a`` of both bounds."""
    if monotone:
        u = min(u, ub_in[s, a])
        l = max(l, lb_in[s, a])
    ub_out[s, a] = u
    lb_out[s, a] = l
    return max(change, abs(u - ub_in[s, a]), abs(l - lb_in[s, a])), max(vu, u), max(vl, l)


@njit(cache=True, nogil=True, error_model="numpy")
def _bound_rows(lo, hi, m, bp, ub_in, lb_in, v_in, ub_out, lb_out, v_out):
    # v_in / v_out: (S, 2) gamma * V of the upper and lower bound, interleaved so that one
    # successor's two values share a cache line (one gather instead of two)
    A = m.next_state.shape[1]
    K = m.next_state.shape[2]
    ub_shift = bp.ub_shift
    lb_shift = bp.lb_shift
    change = 0.0
    for s in range(lo, hi):
        if m.terminal[s]:
            _zero_state(s, ub_out, lb_out, v_out)
            continue
        vu = -np.inf
        vl = -np.inf
        ns = m.next_state[s]
        rm = m.reach[s]
        rw = m.reward[s]
        for a in range(A):
            u = -np.inf
            l = np.inf
            for k in range(K):
                if rm[a, k]:
                    j = ns[a, k]
                    r = rw[a, k]
                    u = max(u, (r + ub_shift) + v_in[j, 0])
                    l = min(l, (r + lb_shift) + v_in[j, 1])
            if u == -np.inf:  # no known successor (estimated lite models): keep the start
                u = ub_in[s, a]
                l = lb_in[s, a]
            change, vu, vl = _settle(u, l, s, a, bp.monotone, ub_in, lb_in, ub_out, lb_out, change, vu, vl)
        v_out[s, 0] = bp.gamma * vu
        v_out[s, 1] = bp.gamma * vl
    return change


@njit(cache=True, parallel=True)
def _bound_par(nchunks, m, bp, ub_in, lb_in, v_in, ub_out, lb_out, v_out):
    S = m.next_state.shape[0]
    changes = np.zeros(nchunks)
    for c in prange(nchunks):
        changes[c] = _bound_rows(c * S // nchunks, (c + 1) * S // nchunks, m, bp, ub_in, lb_in, v_in,
                                 ub_out, lb_out, v_out)
    return changes.max()


def bound_iterate(m: LiteModel, bp: BoundParams, ub0, lb0, tol: float, max_sweeps: int, nchunks: int, trace,
                  progress=None):
    """Iterate the Q-M (``bp.monotone=False``) or M-Q-M (``True``) operators.

    UB backs up ``max_k [R + ub_shift + gamma V_UB(s')]`` and LB
    ``min_k [R + lb_shift + gamma V_LB(s')]`` over reachable slots; M-Q-M also clamps
    by the previous iterate. Stops when the sup-norm change is ``<= tol``. ``trace``
    (length ``max_sweeps`` or 0) receives the change of every sweep; ``progress(sweeps, change)``,
    if given, is called every few sweeps.
    Returns ``(ub, lb, sweeps, last_change)``.
    """
    if progress is None and _small(ub0):  # small: allocate inside numba (shorter dispatch)
        return _bound_alloc_loop(m, bp, tol, max_sweeps, nchunks, trace, ub0, lb0)
    pairs, v = _bound_buffers(ub0, lb0)

    def run(cur, spare, n, tr):
        return _bound_loop(m, bp, tol, n, nchunks, tr, cur[0], cur[1], v[0], spare[0], spare[1], v[1])
    return _chunked(run, pairs, max_sweeps, tol, m.next_state.size, progress, trace)


@njit(cache=True)
def _bound_alloc_loop(m, bp, tol, max_sweeps, nchunks, trace, ub0, lb0):
    S, A = ub0.shape
    return _bound_loop(m, bp, tol, max_sweeps, nchunks, trace, ub0.copy(), lb0.copy(), np.zeros((S, 2)),
                       np.empty((S, A)), np.empty((S, A)), np.empty((S, 2)))


@njit(cache=True)
def _bound_loop(m, bp, tol, max_sweeps, nchunks, trace, ub_in, lb_in, v_in, ub_out, lb_out, v_out):
    S, A = ub_in.shape
    _bound_start(ub_in, lb_in, v_in, m.terminal, bp.gamma)
    change = np.inf
    sweeps = 0
    while sweeps < max_sweeps:
        if nchunks == 1:
            change = _bound_rows(0, S, m, bp, ub_in, lb_in, v_in, ub_out, lb_out, v_out)
        else:
            change = _bound_par(nchunks, m, bp, ub_in, lb_in, v_in, ub_out, lb_out, v_out)
        if trace.shape[0] > sweeps:
            trace[sweeps] = change
        sweeps += 1
        ub_in, ub_out = ub_out, ub_in
        lb_in, lb_out = lb_out, lb_in
        v_in, v_out = v_out, v_in
        if change <= tol:
            break
    return ub_in, lb_in, sweeps, change


@njit(cache=True)
def reachable_states(next_state, reach, terminal, start, policy):
    """States reachable from ``start`` (bool ``(S,)``) following ``policy`` (``(S,)`` ints, or
    ``-1`` everywhere for all actions) through reachable slots; terminal states end paths."""
    S, A, K = next_state.shape
    seen = start.copy()
    stack = np.empty(S, dtype=np.int64)
    top = 0
    for s in range(S):
        if seen[s]:
            stack[top] = s
            top += 1
    while top > 0:
        top -= 1
        s = stack[top]
        if terminal[s]:
            continue
        for a in range(A):
            if policy[s] >= 0 and a != policy[s]:
                continue
            for k in range(K):
                if reach[s, a, k]:
                    j = next_state[s, a, k]
                    if not seen[j]:
                        seen[j] = True
                        stack[top] = j
                        top += 1
    return seen


# --------------------------------------------------------------------------------------
# Interval Q-M / M-Q-M: the greedy inner maximisation / minimisation over the intervals
# --------------------------------------------------------------------------------------
@njit(cache=True, nogil=True, error_model="numpy")
def greedy_mass(vals, width, order, n, rest, best_first):
    """Extra value from giving ``rest`` mass on top of the lower ends: to the largest
    ``vals`` first (``best_first``) or the smallest first, at most ``width`` each."""
    # insertion sort of order[:n] by vals
    for i in range(n):
        order[i] = i
    for i in range(1, n):
        x = order[i]
        j = i - 1
        while j >= 0 and ((vals[order[j]] < vals[x]) if best_first else (vals[order[j]] > vals[x])):
            order[j + 1] = order[j]
            j -= 1
        order[j + 1] = x
    extra = 0.0
    m = rest
    for i in range(n):
        if m <= 0.0:
            break
        k = order[i]
        give = width[k] if width[k] < m else m
        extra += give * vals[k]
        m -= give
    if m > 0.0 and n > 0:  # rounding left some mass: the extreme value takes it (conservative)
        extra += m * vals[order[0]]
    return extra


@njit(cache=True, nogil=True, error_model="numpy")
def _interval_rows(lo_s, hi_s, m, bp, bu_miss, bl_miss, ub_in, lb_in, v_in, ub_out, lb_out, v_out):
    A = m.next_state.shape[1]
    K = m.next_state.shape[2]
    bu = np.empty(K + 1)
    bl = np.empty(K + 1)
    w = np.empty(K + 1)
    order = np.empty(K + 1, dtype=np.int64)
    change = 0.0
    for s in range(lo_s, hi_s):
        if m.terminal[s]:
            _zero_state(s, ub_out, lb_out, v_out)
            continue
        vu = -np.inf
        vl = -np.inf
        for a in range(A):
            n = 0
            base_u = 0.0
            base_l = 0.0
            mass = 0.0
            for k in range(K):
                h = m.hi[s, a, k]
                if h > 0.0:
                    j = m.next_state[s, a, k]
                    r = m.reward[s, a, k]
                    x = (r + bp.ub_shift) + v_in[j, 0]
                    y = (r + bp.lb_shift) + v_in[j, 1]
                    p = m.lo[s, a, k]
                    bu[n] = x
                    bl[n] = y
                    w[n] = h - p
                    base_u += p * x
                    base_l += p * y
                    mass += p
                    n += 1
            if m.miss[s, a] > 0.0:
                bu[n] = bu_miss
                bl[n] = bl_miss
                w[n] = m.miss[s, a]
                n += 1
            if n == 0:  # nothing known: keep the start
                u = ub_in[s, a]
                l = lb_in[s, a]
            else:
                rest = 1.0 - mass
                u = base_u + greedy_mass(bu, w, order, n, rest, True)
                l = base_l + greedy_mass(bl, w, order, n, rest, False)
            change, vu, vl = _settle(u, l, s, a, bp.monotone, ub_in, lb_in, ub_out, lb_out, change, vu, vl)
        v_out[s, 0] = bp.gamma * vu
        v_out[s, 1] = bp.gamma * vl
    return change


@njit(cache=True, parallel=True)
def _interval_par(nchunks, m, bp, bu_miss, bl_miss, ub_in, lb_in, v_in, ub_out, lb_out, v_out):
    S = m.next_state.shape[0]
    changes = np.zeros(nchunks)
    for c in prange(nchunks):
        changes[c] = _interval_rows(c * S // nchunks, (c + 1) * S // nchunks, m, bp, bu_miss, bl_miss,
                                    ub_in, lb_in, v_in, ub_out, lb_out, v_out)
    return changes.max()


def interval_iterate(m: IntervalArrays, bp: BoundParams, ub0, lb0, tol: float, max_sweeps: int, nchunks: int,
                     progress=None):
    """Interval Q-M (``bp.monotone=False``) or M-Q-M sweeps until the change is ``<= tol``;
    ``progress(sweeps, change)``, if given, is called every few sweeps.

    Returns ``(ub, lb, sweeps, last_change)``.
    """
    if progress is None and _small(ub0):
        return _interval_alloc_loop(m, bp, tol, max_sweeps, nchunks, ub0, lb0)
    pairs, v = _bound_buffers(ub0, lb0)

    def run(cur, spare, n, _):
        return _interval_loop(m, bp, tol, n, nchunks, cur[0], cur[1], v[0], spare[0], spare[1], v[1])
    return _chunked(run, pairs, max_sweeps, tol, m.next_state.size, progress)


@njit(cache=True)
def _interval_alloc_loop(m, bp, tol, max_sweeps, nchunks, ub0, lb0):
    S, A = ub0.shape
    return _interval_loop(m, bp, tol, max_sweeps, nchunks, ub0.copy(), lb0.copy(), np.zeros((S, 2)),
                          np.empty((S, A)), np.empty((S, A)), np.empty((S, 2)))


@njit(cache=True)
def _interval_loop(m, bp, tol, max_sweeps, nchunks, ub_in, lb_in, v_in, ub_out, lb_out, v_out):
    S, A = ub_in.shape
    _bound_start(ub_in, lb_in, v_in, m.terminal, bp.gamma)
    change = np.inf
    sweeps = 0
    while sweeps < max_sweeps:
        vmax = v_in[:, 0].max()
        vmin = v_in[:, 1].min()
        bu_miss = (bp.r_hi + bp.ub_shift) + vmax
        bl_miss = (bp.r_lo + bp.lb_shift) + vmin
        if nchunks == 1:
            change = _interval_rows(0, S, m, bp, bu_miss, bl_miss, ub_in, lb_in, v_in, ub_out, lb_out, v_out)
        else:
            change = _interval_par(nchunks, m, bp, bu_miss, bl_miss, ub_in, lb_in, v_in, ub_out, lb_out, v_out)
        sweeps += 1
        ub_in, ub_out = ub_out, ub_in
        lb_in, lb_out = lb_out, lb_in
        v_in, v_out = v_out, v_in
        if change <= tol:
            break
    return ub_in, lb_in, sweeps, change


# --------------------------------------------------------------------------------------
# Q* of R_i and of -R_i for every source (Q^mu_R = -Q*_{-R}), one source at a time: a pass
# reads the slot arrays once for both signs, and each source has its own (S, 2) table of
# gamma * V (the random loads of V(s') cost most; one table of all 2n values interleaved
# falls out of the L3 cache at 10^6 states: 1.82 s a sweep for two sources against 1.68 s)
# --------------------------------------------------------------------------------------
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
    return SourceModel(next_state, prob, rewards, terminal)


@njit(cache=True, nogil=True, error_model="numpy")
def _pm_rows(lo, hi, next_state, prob, reward, terminal, gamma, q_in, v_in, q_out, v_out):
    # one source: q_* (2, S, A) for +R and -R; v_* (S, 2) gamma * V of each, interleaved
    A = next_state.shape[1]
    K = next_state.shape[2]
    cp = 0.0
    cm = 0.0
    for s in range(lo, hi):
        if terminal[s]:
            for a in range(A):
                q_out[0, s, a] = 0.0
                q_out[1, s, a] = 0.0
            v_out[s, 0] = 0.0
            v_out[s, 1] = 0.0
            continue
        bp = -np.inf
        bm = -np.inf
        ns = next_state[s]
        pr = prob[s]
        rw = reward[s]
        for a in range(A):
            qp = 0.0
            qn = 0.0
            for k in range(K):
                p = pr[a, k]
                if p != 0.0:
                    j = ns[a, k]
                    r = rw[a, k]
                    qp += p * (r + v_in[j, 0])
                    qn += p * (-r + v_in[j, 1])
            cp = max(cp, abs(qp - q_in[0, s, a]))
            cm = max(cm, abs(qn - q_in[1, s, a]))
            q_out[0, s, a] = qp
            q_out[1, s, a] = qn
            bp = max(bp, qp)
            bm = max(bm, qn)
        v_out[s, 0] = gamma * bp
        v_out[s, 1] = gamma * bm
    return cp, cm


@njit(cache=True, parallel=True)
def _pm_par(nchunks, m, gamma, q_in, v_in, q_out, v_out):
    # q_*: (2n, S, A), channel 2i Q* of R_i and 2i + 1 Q* of -R_i; v_*: (n, S, 2)
    S = m.next_state.shape[0]
    n = m.rewards.shape[0]
    per = np.zeros((n, nchunks, 2))
    for i in range(n):
        qi, qo, vi, vo, rw = q_in[2 * i:2 * i + 2], q_out[2 * i:2 * i + 2], v_in[i], v_out[i], m.rewards[i]
        for c in prange(nchunks):
            per[i, c, 0], per[i, c, 1] = _pm_rows(c * S // nchunks, (c + 1) * S // nchunks, m.next_state, m.prob, rw,
                                                  m.terminal, gamma, qi, vi, qo, vo)
    out = np.zeros(2 * n)
    for i in range(n):
        for c in range(nchunks):
            out[2 * i] = max(out[2 * i], per[i, c, 0])
            out[2 * i + 1] = max(out[2 * i + 1], per[i, c, 1])
    return out


def pm_iterate(m: SourceModel, gamma: float, tol: float, max_sweeps: int, nchunks: int, progress=None, q0=None):
    """Value iteration of every source's reward and of its negation, one source after the other
    (each until both its sweeps change Q by ``<= tol``, so a source's result does not depend on
    the others), from 0 or from ``q0`` ``(2n, S, A)`` to continue an earlier run (a float64
    C-ordered ``q0`` is used as the work table and overwritten). ``progress(sweeps, change)``,
    if given, is called every few sweeps of each source.
    Returns ``(q (2n, S, A), sweeps of the slowest source, changes (2n,))``: channel ``2i`` is
    ``Q*_{R_i}``, ``2i + 1`` is ``Q*_{-R_i}``."""
    S, A, K = m.next_state.shape
    n = m.rewards.shape[0]
    q = np.zeros((2 * n, S, A)) if q0 is None else np.ascontiguousarray(q0, dtype=np.float64)
    changes = np.empty(2 * n)
    most = 0
    for i in range(n):
        one = SourceModel(m.next_state, m.prob, m.rewards[i:i + 1], m.terminal)
        qi, sweeps, ch = _one_source(one, gamma, tol, max_sweeps, nchunks, progress, q[2 * i:2 * i + 2])
        if qi.ctypes.data != q[2 * i:2 * i + 2].ctypes.data:
            q[2 * i:2 * i + 2] = qi
        changes[2 * i:2 * i + 2] = ch
        most = max(most, int(sweeps))
    return q, most, changes


def _one_source(m: SourceModel, gamma, tol, max_sweeps, nchunks, progress, start):
    S, A, K = m.next_state.shape
    if progress is None and S * A * 8 < HUGE_PAGE_BYTES:
        return _pm_alloc_loop(m, gamma, tol, max_sweeps, nchunks, start)
    v = np.zeros((1, S, 2)), np.empty((1, S, 2))  # recomputed from q at the start of every call
    last = {}

    def run(cur, spare, n, _):
        q, sweeps, last["changes"] = _pm_loop(m, gamma, tol, n, nchunks, cur[0], v[0], spare[0], v[1])
        return q, sweeps, float(last["changes"].max())
    q, sweeps, _ = _chunked(run, [(start, np.empty_like(start))], max_sweeps, tol, m.next_state.size, progress)
    return q, sweeps, last["changes"]


@njit(cache=True)
def _pm_alloc_loop(m, gamma, tol, max_sweeps, nchunks, q0):
    C, S, A = q0.shape
    return _pm_loop(m, gamma, tol, max_sweeps, nchunks, q0.copy(), np.zeros((C // 2, S, 2)), np.empty((C, S, A)),
                    np.empty((C // 2, S, 2)))


@njit(cache=True)
def _pm_loop(m, gamma, tol, max_sweeps, nchunks, q_in, v_in, q_out, v_out):
    C, S, A = q_in.shape
    for s in range(S):  # gamma * V of the start (restartable from any q_in)
        for c in range(C):
            v_in[c // 2, s, c % 2] = 0.0 if m.terminal[s] else gamma * q_in[c, s].max()
    changes = np.full(C, np.inf)
    sweeps = 0
    while sweeps < max_sweeps:
        if nchunks == 1:
            for i in range(C // 2):
                changes[2 * i], changes[2 * i + 1] = _pm_rows(0, S, m.next_state, m.prob, m.rewards[i], m.terminal,
                                                              gamma, q_in[2 * i:2 * i + 2], v_in[i],
                                                              q_out[2 * i:2 * i + 2], v_out[i])
        else:
            changes = _pm_par(nchunks, m, gamma, q_in, v_in, q_out, v_out)
        sweeps += 1
        q_in, q_out = q_out, q_in
        v_in, v_out = v_out, v_in
        if changes.max() <= tol:
            break
    return q_in, sweeps, changes
