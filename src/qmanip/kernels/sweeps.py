"""Compiled sweeps over the padded ``(S, A, K)`` arrays (numba), behind typed records.

The arrays a sweep reads are grouped into one record, checked once at the Python boundary
(:func:`slot_model`, :func:`lite_model`, :func:`interval_arrays`):

- :class:`SlotModel` ``(next_state, prob, reward, terminal)``: expectation backups (value
  iteration, policy evaluation, Q* and Q^mu together);
- :class:`LiteModel` ``(next_state, reach, rewards, weights, terminal)``: the Q-M / M-Q-M
  backups, which read only which slots are reachable, and the reward ``w_1 R_1 + w_2 R_2`` of
  a linear target of two sources from their own arrays (no ``(S, A, K)`` target array);
- :class:`IntervalArrays` ``(next_state, lo, hi, miss, reward, terminal)``: interval Q-M / M-Q-M;
- :class:`BoundParams` ``(gamma, ub_shift, lb_shift, monotone, r_lo, r_hi)``: the scalars of
  a bound sweep (noise shifts, M-Q-M's clamp, the rewards of unseen transitions);
- :class:`Stop` ``(tol, max_sweeps, nchunks)``: when a loop stops and how a sweep is split.

An iterate is a record too: :class:`ValueTables` ``(q, v)`` or :class:`BoundTables`
``(ub, lb, v)``, ``v`` holding gamma times the state values. Every sweep is synchronous (Jacobi):
it reads one record and writes its spare, so states are independent and the result does not
depend on the number of threads. Each backup comes as a serial row function (``_*_rows``), a
parallel wrapper that splits the states into chunks (``_*_par``), one sweep (``_*_sweep``) and a
loop of sweeps (``_*_loop``) that calls that sweep. The Python entry points are the loops
(``*_iterate``) and the single sweeps (``expect_sweep``, ``bound_sweep``, ``interval_sweep``,
``pm_sweep``: what :mod:`qmanip.bounds.operators` exposes and the tests compare with dense twins), so a
sweep under test is the sweep the loops run.

Why four loops and not one skeleton parameterised by the backup: numba can take a compiled
function as an argument, but it then compiles the taking function anew in every process (its
cache key holds the dispatcher's identity: a two-line skeleton called with two backups missed
the cache on every run, four fresh compilations each time), which would add about half a
second to every first call. The loops therefore stay one per backup; they share the start
(:func:`_bound_values`), the row helpers (:func:`_zero_state`, :func:`_store`) and the
Python driver (:func:`_chunked`).

Every sweep's slot loop also hints the value-table rows of the successors
:data:`PREFETCH_SLOTS` slots ahead into the caches (:mod:`qmanip.kernels.prefetch`): a hint, so the
same bits, and on scattered successors the loads' misses overlap (10^6 random states, the
sources' full sweep: 0.21-0.23 s against 0.56 s). The sources' kernels index the model's arrays
directly instead of taking per-state row views, whose reference counts both threads contend
for when a view is passed to a call.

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
from numba import prange

from qmanip.kernels.jitcache import njit  # numba.njit with qmanip's own cache (safe for processes compiling at once)
from qmanip.kernels.prefetch import prefetch, prefetch_row

__all__ = ["SlotModel", "LiteModel", "IntervalArrays", "SourceModel", "BoundParams", "Stop", "ValueTables",
           "BoundTables", "slot_model", "lite_model", "interval_arrays", "source_model", "stop", "expect_iterate",
           "pm_iterate", "bound_iterate", "interval_iterate", "expect_sweep", "bound_sweep", "interval_sweep",
           "pm_sweep", "reachable_states", "chunks_for", "read_only"]

#: NumPy advises transparent huge pages from this array size up (Linux); smaller work tables
#: are allocated inside numba.
HUGE_PAGE_BYTES = 1 << 22

#: Below this many slots a sweep runs on one thread (parallel launch costs more than it saves).
PARALLEL_SLOTS = 200_000

#: With a progress callback, each compiled call runs about this many slot updates
#: (at least one sweep) before reporting.
PROGRESS_SLOTS = 20_000_000

#: A sweep hints the successors' values of the slots this far ahead into the caches
#: (:mod:`qmanip.kernels.prefetch`), rounded up to whole states. 10^6 random states, A = K = 9, the
#: sources' full sweep (scratch, same process, min of 5): 0.56 s without, 0.34 s 16 slots ahead,
#: 0.23 s 64, 0.21 s 160.
PREFETCH_SLOTS = 96


@njit(cache=True, nogil=True)
def _ahead(slots):
    """How many states ahead a sweep of ``slots`` slots per state prefetches (at least 1)."""
    return max(1, (PREFETCH_SLOTS + slots - 1) // slots)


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
    """What a Q-M / M-Q-M backup reads: ``reach`` bool ``(S, A, K)`` in place of ``prob``, and
    the slot reward ``w_1 R_1 + w_2 R_2`` (as :class:`qmanip.model.combine.Linear` sums it) of
    ``rewards`` ``(n, S, A, K)`` and ``weights`` ``(n,)``, ``n`` 1 or 2; one reward of weight 1
    is that reward, bit for bit (up to the sign of a zero)."""

    next_state: np.ndarray
    reach: np.ndarray
    rewards: np.ndarray
    weights: np.ndarray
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


def read_only(*arrays) -> list:
    """Read-only views of ``arrays`` (the arrays themselves where already read-only). The kernels
    only read a model, and numba compiles a kernel once per mix of writable and read-only
    fields: the bound kernels ran 5 signatures in the tests before, 2 since (int32 and int64) (the
    same for the learners' :class:`qmanip.learning.loop.Mdp`)."""
    out = []
    for a in arrays:
        if a.flags.writeable:
            a = a.view()
            a.flags.writeable = False
        out.append(a)
    return out


def slot_model(next_state, prob, reward, terminal) -> SlotModel:
    """A :class:`SlotModel` of read-only views, shapes and dtypes checked."""
    _check_slots(next_state, terminal, prob=(prob, _F64), reward=(reward, _F64))
    return SlotModel(*read_only(next_state, prob, reward, terminal))


def lite_model(next_state, reach, reward, terminal, weights=None) -> LiteModel:
    """A :class:`LiteModel` of read-only views, shapes and dtypes checked: ``reward`` ``(S, A, K)``,
    or with ``weights`` ``(n,)`` the sources' ``(n, S, A, K)`` rewards of a linear target of one
    or two sources (the sweep sums ``w_1 R_1 + w_2 R_2`` inline: a loop over more sources cost the
    10^6-state sweep 40%). Rewards must be finite, as a Problem's are (one reward is read as
    ``w R + 0 R``)."""
    if weights is None:
        _check_slots(next_state, terminal, reach=(reach, _BOOL), reward=(reward, _F64))
        rewards, w = reward[None], np.ones(1)
    else:
        w = np.ascontiguousarray(weights, dtype=np.float64)
        _check("weights", w, _F64, (w.shape[0],) if w.ndim == 1 and 1 <= w.size <= 2 else (-1,))
        _check("rewards", reward, _F64, (w.shape[0],) + next_state.shape)
        _check_slots(next_state, terminal, reach=(reach, _BOOL))
        rewards = reward
    return LiteModel(*read_only(next_state, reach, rewards, w, terminal))


def interval_arrays(next_state, lo, hi, miss, reward, terminal) -> IntervalArrays:
    """An :class:`IntervalArrays` of read-only views, shapes and dtypes checked."""
    _check_slots(next_state, terminal, lo=(lo, _F64), hi=(hi, _F64), reward=(reward, _F64))
    _check("miss", miss, _F64, next_state.shape[:2])
    return IntervalArrays(*read_only(next_state, lo, hi, miss, reward, terminal))


class Stop(NamedTuple):
    """When a compiled loop stops: after ``max_sweeps`` sweeps or once a sweep changes the values
    by at most ``tol``; ``nchunks``: state chunks per sweep (1: serial)."""

    tol: float
    max_sweeps: int
    nchunks: int


class ValueTables(NamedTuple):
    """An expectation iterate: ``q`` ``(S, A)`` (or ``(2, S, A)``: Q of ``R`` and of ``-R``) and ``v``,
    gamma times its state values, ``(S,)`` (or ``(S, 2)``, both interleaved)."""

    q: np.ndarray
    v: np.ndarray


class BoundTables(NamedTuple):
    """A bound iterate: ``ub``, ``lb`` ``(S, A)`` and ``v`` ``(S, 2)``: gamma times ``max_a ub`` and
    ``max_a lb``, interleaved so that one successor's two values share a cache line."""

    ub: np.ndarray
    lb: np.ndarray
    v: np.ndarray


def stop(tol: float, max_sweeps: int, nchunks: int) -> Stop:
    """A :class:`Stop` with the types the loops read."""
    return Stop(float(tol), int(max_sweeps), int(nchunks))


# --------------------------------------------------------------------------------------
# The Python driver shared by every loop
# --------------------------------------------------------------------------------------
def _chunked(run, cur, nxt, max_sweeps, tol, slots, progress, trace=None):
    """Drive a restartable compiled loop, in one call or, with ``progress``, in chunks of
    sweeps with ``progress(sweeps, change)`` after each (the sweeps are the same either way).

    ``cur``, ``nxt``: the iterate's tables and their spare. ``run(cur, nxt, n, trace)`` runs up
    to ``n`` sweeps from ``cur`` and returns ``(latest, spare, sweeps, change)``, where
    ``change`` is the last sweep's (a scalar, or one per iterate). Returns ``(latest, sweeps, change)``.
    """
    step = max_sweeps if progress is None else max(1, PROGRESS_SLOTS // max(slots, 1))
    done = 0
    while True:
        n = min(step, max_sweeps - done)
        cur, nxt, sweeps, change = run(cur, nxt, n, None if trace is None else trace[done:])
        done += sweeps
        worst = float(np.max(change))
        if progress is not None:
            progress(done, worst)
        if worst <= tol or done >= max_sweeps or sweeps < n:
            return cur, done, change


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
def _expect_rows(lo, hi, m, gamma, policy, cur, nxt):
    # policy: (S, A) weights, or (0, 0) for the greedy backup
    A = m.next_state.shape[1]
    K = m.next_state.shape[2]
    use_policy = policy.shape[0] > 0
    q_in, v_in, q_out, v_out = cur.q, cur.v, nxt.q, nxt.v
    ahead = _ahead(A * K)
    change = 0.0
    for s in range(lo, hi):
        if m.terminal[s]:
            for a in range(A):
                q_out[s, a] = 0.0
            v_out[s] = 0.0
            continue
        t = min(s + ahead, hi - 1)
        best = -np.inf
        acc = 0.0
        ns = m.next_state[s]
        pr = m.prob[s]
        rw = m.reward[s]
        for a in range(A):
            q = 0.0
            for k in range(K):
                prefetch(v_in, m.next_state[t, a, k])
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
def _expect_par(nchunks, m, gamma, policy, cur, nxt):
    S = m.next_state.shape[0]
    changes = np.zeros(nchunks)
    for c in prange(nchunks):
        changes[c] = _expect_rows(c * S // nchunks, (c + 1) * S // nchunks, m, gamma, policy, cur, nxt)
    return changes.max()


@njit(cache=True)
def _expect_sweep(m, gamma, policy, nchunks, cur, nxt):
    """One synchronous expectation sweep from ``cur`` into ``nxt``; returns its sup-norm change."""
    if nchunks == 1:
        S = m.next_state.shape[0]
        return _expect_rows(S - S, S, m, gamma, policy, cur, nxt)  # S - S: see _pm_sweep
    return _expect_par(nchunks, m, gamma, policy, cur, nxt)


@njit(cache=True)
def _expect_values(m, gamma, policy, t):
    """Zero ``t.q``'s terminal rows and fill ``t.v`` from ``t.q`` (any start: the loops restart)."""
    S, A = t.q.shape
    use_policy = policy.shape[0] > 0
    for s in range(S):
        if m.terminal[s]:
            for a in range(A):
                t.q[s, a] = 0.0
            t.v[s] = 0.0
        elif use_policy:
            acc = 0.0
            for a in range(A):
                acc += policy[s, a] * t.q[s, a]
            t.v[s] = gamma * acc
        else:
            t.v[s] = gamma * t.q[s].max()


@njit(cache=True)
def _expect_loop(m, gamma, policy, stp, cur, nxt):
    _expect_values(m, gamma, policy, cur)
    change = np.inf
    sweeps = 0
    while sweeps < stp.max_sweeps:
        change = _expect_sweep(m, gamma, policy, stp.nchunks, cur, nxt)
        sweeps += 1
        cur, nxt = nxt, cur
        if change <= stp.tol:
            break
    return cur, nxt, sweeps, change


@njit(cache=True)
def _expect_alloc_loop(m, gamma, policy, stp, q0):
    S, A = q0.shape
    cur = ValueTables(q0.copy(), np.zeros(S))
    return _expect_loop(m, gamma, policy, stp, cur, ValueTables(np.empty((S, A)), np.empty(S)))


_NO_POLICY = np.zeros((0, 0))


def expect_iterate(m: SlotModel, gamma: float, q0, tol: float, max_sweeps: int, nchunks: int, policy=None,
                   progress=None):
    """Iterate the expectation backup of ``m`` from ``q0`` until the sup-norm change is ``<= tol``:
    greedy (value iteration) or, with ``policy`` ``(S, A)`` weights, policy evaluation.

    ``progress(sweeps, change)``, if given, is called every few sweeps.
    Returns ``(q, gamma * v, sweeps, last_change)``.
    """
    S, A = q0.shape
    policy = _NO_POLICY if policy is None else policy
    stp = stop(tol, max_sweeps, nchunks)
    if progress is None and _small(q0):
        cur, _, sweeps, change = _expect_alloc_loop(m, gamma, policy, stp, np.asarray(q0, dtype=np.float64))
        return cur.q, cur.v, sweeps, change
    cur = ValueTables(np.array(q0, dtype=np.float64), np.zeros(S))  # v is recomputed from q at every call
    nxt = ValueTables(np.empty((S, A)), np.empty(S))

    def run(c, n_, k, _):
        return _expect_loop(m, gamma, policy, stp._replace(max_sweeps=k), c, n_)
    cur, sweeps, change = _chunked(run, cur, nxt, max_sweeps, tol, m.next_state.size, progress)
    return cur.q, cur.v, sweeps, change


def expect_sweep(m: SlotModel, gamma: float, q, policy=None, nchunks: int = 1):
    """One synchronous expectation sweep of ``q`` ``(S, A)``: ``q'(s, a) = sum_k p_k [R_k + gamma V(s'_k)]``
    with ``V = max_a q`` (or ``sum_a policy(s, a) q(s, a)``), 0 at terminal states. Returns ``q'``."""
    S, A = q.shape
    policy = _NO_POLICY if policy is None else policy
    cur = ValueTables(np.array(q, dtype=np.float64), np.zeros(S))
    nxt = ValueTables(np.empty((S, A)), np.empty(S))
    _expect_values(m, gamma, policy, cur)
    _expect_sweep(m, gamma, policy, int(nchunks), cur, nxt)
    return nxt.q


# --------------------------------------------------------------------------------------
# Q-M / M-Q-M bound backups (UB and LB fused: the slot arrays are read once per sweep)
# --------------------------------------------------------------------------------------
def _bound_tables(ub0, lb0):
    """NumPy work tables of the bound iterations: the start (its ``v`` recomputed from ``ub``, ``lb``
    at the start of every call) and a spare."""
    S, A = ub0.shape
    return (BoundTables(np.array(ub0, dtype=np.float64), np.array(lb0, dtype=np.float64), np.zeros((S, 2))),
            BoundTables(np.empty((S, A)), np.empty((S, A)), np.empty((S, 2))))


@njit(cache=True)
def _bound_values(t, terminal, gamma):
    """Zero the terminal rows of ``t.ub``, ``t.lb`` (in place) and fill ``t.v`` with gamma times
    the state values of both."""
    S, A = t.ub.shape
    for s in range(S):
        if terminal[s]:
            for a in range(A):
                t.ub[s, a] = 0.0
                t.lb[s, a] = 0.0
            t.v[s, 0] = 0.0
            t.v[s, 1] = 0.0
        else:
            t.v[s, 0] = gamma * t.ub[s].max()
            t.v[s, 1] = gamma * t.lb[s].max()


@njit(cache=True, nogil=True, error_model="numpy")
def _zero_state(s, nxt):
    """A terminal state's row of a bound sweep: bounds and values exactly 0."""
    for a in range(nxt.ub.shape[1]):
        nxt.ub[s, a] = 0.0
        nxt.lb[s, a] = 0.0
    nxt.v[s, 0] = 0.0
    nxt.v[s, 1] = 0.0


@njit(cache=True, nogil=True, error_model="numpy")
def _store(s, a, u, l, monotone, cur, nxt):
    """Store one pair's backed-up bounds (M-Q-M clamps them by the previous iterate); returns
    ``(change, ub, lb)`` of the pair as stored."""
    if monotone:
        u = min(u, cur.ub[s, a])
        l = max(l, cur.lb[s, a])
    nxt.ub[s, a] = u
    nxt.lb[s, a] = l
    return max(abs(u - cur.ub[s, a]), abs(l - cur.lb[s, a])), u, l


@njit(cache=True, nogil=True, error_model="numpy")
def _bound_rows(lo, hi, m, bp, cur, nxt):
    A = m.next_state.shape[1]
    K = m.next_state.shape[2]
    n = m.rewards.shape[0]
    w0 = m.weights[0]
    w1 = m.weights[1] if n > 1 else 0.0  # one reward: w0 R + 0 R, which is w0 R (R is finite)
    ub_shift = bp.ub_shift
    lb_shift = bp.lb_shift
    v_in = cur.v
    ahead = _ahead(A * K)
    change = 0.0
    for s in range(lo, hi):
        if m.terminal[s]:
            _zero_state(s, nxt)
            continue
        t = min(s + ahead, hi - 1)
        vu = -np.inf
        vl = -np.inf
        ns = m.next_state[s]
        rm = m.reach[s]
        r0 = m.rewards[0, s]
        r1 = m.rewards[1 if n > 1 else 0, s]
        for a in range(A):
            u = -np.inf
            l = np.inf
            for k in range(K):
                prefetch(v_in, m.next_state[t, a, k])
                if rm[a, k]:
                    j = ns[a, k]
                    r = w0 * r0[a, k] + w1 * r1[a, k]  # as combine.Linear sums it
                    u = max(u, (r + ub_shift) + v_in[j, 0])
                    l = min(l, (r + lb_shift) + v_in[j, 1])
            if u == -np.inf:  # no known successor (estimated lite models): keep the start
                u = cur.ub[s, a]
                l = cur.lb[s, a]
            d, u, l = _store(s, a, u, l, bp.monotone, cur, nxt)
            change = max(change, d)
            vu = max(vu, u)
            vl = max(vl, l)
        nxt.v[s, 0] = bp.gamma * vu
        nxt.v[s, 1] = bp.gamma * vl
    return change


@njit(cache=True, parallel=True)
def _bound_par(nchunks, m, bp, cur, nxt):
    S = m.next_state.shape[0]
    changes = np.zeros(nchunks)
    for c in prange(nchunks):
        changes[c] = _bound_rows(c * S // nchunks, (c + 1) * S // nchunks, m, bp, cur, nxt)
    return changes.max()


@njit(cache=True)
def _bound_sweep(m, bp, nchunks, cur, nxt):
    """One synchronous Q-M (``bp.monotone`` False) or M-Q-M sweep from ``cur`` into ``nxt``;
    returns its sup-norm change."""
    if nchunks == 1:
        S = m.next_state.shape[0]
        return _bound_rows(S - S, S, m, bp, cur, nxt)  # S - S: see _pm_sweep
    return _bound_par(nchunks, m, bp, cur, nxt)


@njit(cache=True)
def _bound_loop(m, bp, stp, trace, cur, nxt):
    _bound_values(cur, m.terminal, bp.gamma)
    change = np.inf
    sweeps = 0
    while sweeps < stp.max_sweeps:
        change = _bound_sweep(m, bp, stp.nchunks, cur, nxt)
        if trace.shape[0] > sweeps:
            trace[sweeps] = change
        sweeps += 1
        cur, nxt = nxt, cur
        if change <= stp.tol:
            break
    return cur, nxt, sweeps, change


@njit(cache=True)
def _bound_alloc_loop(m, bp, stp, trace, ub0, lb0):
    S, A = ub0.shape
    cur = BoundTables(ub0.copy(), lb0.copy(), np.zeros((S, 2)))
    return _bound_loop(m, bp, stp, trace, cur, BoundTables(np.empty((S, A)), np.empty((S, A)), np.empty((S, 2))))


def bound_iterate(m: LiteModel, bp: BoundParams, ub0, lb0, tol: float, max_sweeps: int, nchunks: int, trace, *,
                  progress=None):
    """Iterate the Q-M (``bp.monotone=False``) or M-Q-M (``True``) operators.

    UB backs up ``max_k [R + ub_shift + gamma V_UB(s')]`` and LB
    ``min_k [R + lb_shift + gamma V_LB(s')]`` over reachable slots; M-Q-M also clamps
    by the previous iterate. Stops when the sup-norm change is ``<= tol``. ``trace``
    (length ``max_sweeps`` or 0) receives the change of every sweep; ``progress(sweeps, change)``,
    if given, is called every few sweeps.
    Returns ``(ub, lb, sweeps, last_change)``.
    """
    stp = stop(tol, max_sweeps, nchunks)
    if progress is None and _small(ub0):  # small: allocate inside numba (shorter dispatch)
        cur, _, sweeps, change = _bound_alloc_loop(m, bp, stp, trace, ub0, lb0)
        return cur.ub, cur.lb, sweeps, change
    cur, nxt = _bound_tables(ub0, lb0)

    def run(c, n_, k, tr):
        return _bound_loop(m, bp, stp._replace(max_sweeps=k), tr, c, n_)
    cur, sweeps, change = _chunked(run, cur, nxt, max_sweeps, tol, m.next_state.size, progress, trace)
    return cur.ub, cur.lb, sweeps, change


def bound_sweep(m: LiteModel, bp: BoundParams, ub, lb, nchunks: int = 1):
    """One Q-M (``bp.monotone=False``) or M-Q-M sweep of ``(ub, lb)`` ``(S, A)``; returns ``(ub', lb')``."""
    cur, nxt = _bound_tables(ub, lb)
    _bound_values(cur, m.terminal, bp.gamma)
    _bound_sweep(m, bp, int(nchunks), cur, nxt)
    return nxt.ub, nxt.lb


#: How far down its queue :func:`reachable_states` hints a state's slot rows into the caches.
REACH_AHEAD = 16


@njit(cache=True)
def reachable_states(next_state, reach, terminal, start, policy):
    """States reachable from ``start`` (bool ``(S,)``) following ``policy`` (``(S,)`` ints, or
    ``-1`` everywhere for all actions) through reachable slots; terminal states end paths.

    Breadth first, so that the states to expand next are known a while ahead: the slot rows of
    the state ``REACH_AHEAD`` places down the queue are hinted into the caches, its policy entry
    twice as far (10^6 random states and a policy: 0.14 s a call, against 0.30 s depth first
    without hints; benchmarks/README.md)."""
    S, A, K = next_state.shape
    seen = start.copy()
    queue = np.empty(S, dtype=np.int64)  # each state enters at most once
    tail = 0
    for s in range(S):
        if seen[s]:
            queue[tail] = s
            tail += 1
    head = 0
    while head < tail:
        if head + 2 * REACH_AHEAD < tail:
            prefetch(policy, queue[head + 2 * REACH_AHEAD])
        if head + REACH_AHEAD < tail:
            ahead = queue[head + REACH_AHEAD]
            b = policy[ahead]
            prefetch_row(next_state, ahead, max(b, 0))
            prefetch_row(reach, ahead, max(b, 0))
        s = queue[head]
        head += 1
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
                        queue[tail] = j
                        tail += 1
    return seen


# --------------------------------------------------------------------------------------
# Interval Q-M / M-Q-M: the inner maximisation / minimisation over the intervals, by the LP's
# dual at every candidate threshold (interval_mass); the greedy is its fallback and its check
# --------------------------------------------------------------------------------------
@njit(cache=True, nogil=True, error_model="numpy")
def greedy_mass(vals, width, order, n, rest, best_first):
    """Extra value from giving ``rest`` mass on top of the lower ends: to the largest
    ``vals`` first (``best_first``) or the smallest first, at most ``width`` each; equal values
    in index order (a stable sort's order). ``order`` ``(>= n,)`` is scratch."""
    if rest <= 0.0:
        return 0.0
    # order[r] = the item of rank r, each rank counted by comparisons without branches: two
    # insertion sorts per state-action pair, whose mispredicted branches were the interval
    # sweep's cost, took twice as long (130 ns a call on 9 successors against 66)
    for k in range(n):
        x = vals[k]
        r = 0
        if best_first:
            for j in range(k):
                r += vals[j] >= x
            for j in range(k + 1, n):
                r += vals[j] > x
        else:
            for j in range(k):
                r += vals[j] <= x
            for j in range(k + 1, n):
                r += vals[j] < x
        order[r] = k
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


@njit(cache=True, nogil=True)
def mass_width(n):
    """The length :func:`interval_mass` needs of its item and scratch arrays for ``n`` items:
    ``n`` rounded up to a multiple of 8 (whole vectors of candidates) and of 3 (items a pass)."""
    return max((n + 7) // 8 * 8, (n + 2) // 3 * 3)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _hinge3(acc, item, cand, nn, first):
    """``acc[0][j]`` (+)= ``sum w_i (u_i - bu_j)^+`` and ``acc[1][j]`` (+)= ``sum w_i (bl_j - l_i)^+``
    over three items, ``item = (u0, l0, w0, u1, l1, w1, u2, l2, w2)``, for every candidate
    ``j < nn`` of ``cand = (bu, bl)``: three items a pass (read once, as scalars), added in a fixed
    order, so the sums are the same at any vector width."""
    u0, l0, w0, u1, l1, w1, u2, l2, w2 = item
    bu, bl = cand
    accu, accl = acc
    for j in range(nn):
        cu = bu[j]
        cl = bl[j]
        a0 = u0 - cu
        a1 = u1 - cu
        a2 = u2 - cu
        b0 = cl - l0
        b1 = cl - l1
        b2 = cl - l2
        tu = (w0 * (a0 if a0 > 0.0 else 0.0) + w1 * (a1 if a1 > 0.0 else 0.0)) + w2 * (a2 if a2 > 0.0 else 0.0)
        tl = (w0 * (b0 if b0 > 0.0 else 0.0) + w1 * (b1 if b1 > 0.0 else 0.0)) + w2 * (b2 if b2 > 0.0 else 0.0)
        if first:
            accu[j] = tu
            accl[j] = tl
        else:
            accu[j] += tu
            accl[j] += tl


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def interval_mass(items, n, rest, wsum, ends, work):
    """``(max, min)`` over ``q`` with ``0 <= q <= w`` and ``sum q = rest`` of ``sum q bu`` and of
    ``sum q bl``: the extra value of the mass left above the lower ends. ``items = (bu, bl, w)``:
    the ``n`` items, in arrays at least :func:`mass_width` ``(n)`` long (the entries from ``n``
    on are scratch); ``wsum`` the widths' sum, ``ends = (max bu, min bl)``;
    ``work = (accu, accl, order)``: scratch, as long and ``(>= n,)``.

    By LP duality the max is ``min_lam lam rest + sum_i w_i (bu_i - lam)^+`` (at any ``lam`` an
    upper bound), a convex piecewise linear function of ``lam`` whose minimum lies at one of the
    ``bu_j``. Every candidate is evaluated: ``n^2`` hinge terms vectorised over the candidates, no
    sort. Each candidate's value is taken relative to ``top rest`` (the candidate ``top``, whose
    terms are all exactly 0), so where one item can take all the mass (the support model) the
    result is ``top rest`` exactly, as the greedy's. The min is ``max_lam lam rest - sum_i w_i
    (lam - bl_i)^+``, relative to ``bottom rest``. The value is the greedy's (:func:`greedy_mass`)
    up to rounding: ``n + 2`` roundings of a value at most 3 times the values' scale. Where the
    widths cannot hold ``rest`` (``wsum < rest``, by rounding), the greedy, which gives the
    remainder to the extreme value (conservative), decides."""
    bu, bl, w = items
    top, bottom = ends
    accu, accl, order = work
    eu = 0.0
    el = 0.0
    if rest > 0.0 and wsum < rest:
        eu = greedy_mass(bu, w, order, n, rest, True)
        el = greedy_mass(bl, w, order, n, rest, False)
    elif rest > 0.0:
        n3 = (n + 2) // 3 * 3
        for i in range(n, n3):  # items of zero width: their terms are 0
            w[i] = 0.0
            bu[i] = bu[0]
            bl[i] = bl[0]
        nn = (n + 7) // 8 * 8  # whole vectors of candidates: those from n on are summed, never used
        for i in range(0, n3, 3):
            _hinge3((accu, accl), (bu[i], bl[i], w[i], bu[i + 1], bl[i + 1], w[i + 1], bu[i + 2], bl[i + 2], w[i + 2]),
                    (bu, bl), nn, i == 0)
        gu = np.inf
        gl = -np.inf
        for j in range(n):
            gu = min(gu, accu[j] - (top - bu[j]) * rest)
            gl = max(gl, (bl[j] - bottom) * rest - accl[j])
        eu = top * rest + gu
        el = bottom * rest + gl
    return eu, el


@njit(cache=True, nogil=True, error_model="numpy")
def _interval_rows(lo_s, hi_s, m, bp, unseen, cur, nxt):
    # unseen: (2,) the backed-up values of unseen successors, for UB and LB
    A = m.next_state.shape[1]
    K = m.next_state.shape[2]
    v_in = cur.v
    width = mass_width(K + 1)  # K successors and the unseen mass
    bu = np.zeros(width)
    bl = np.zeros(width)
    w = np.zeros(width)
    accu = np.zeros(width)
    accl = np.zeros(width)
    order = np.empty(K + 1, dtype=np.int64)
    ahead = _ahead(A * K)
    change = 0.0
    for s in range(lo_s, hi_s):
        if m.terminal[s]:
            _zero_state(s, nxt)
            continue
        t = min(s + ahead, hi_s - 1)
        vu = -np.inf
        vl = -np.inf
        for a in range(A):
            n = 0
            base_u = 0.0
            base_l = 0.0
            mass = 0.0
            wsum = 0.0
            top = -np.inf
            bottom = np.inf
            for k in range(K):
                prefetch(v_in, m.next_state[t, a, k])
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
                    wsum += h - p
                    top = max(top, x)
                    bottom = min(bottom, y)
                    n += 1
            if m.miss[s, a] > 0.0:
                bu[n] = unseen[0]
                bl[n] = unseen[1]
                w[n] = m.miss[s, a]
                wsum += m.miss[s, a]
                top = max(top, unseen[0])
                bottom = min(bottom, unseen[1])
                n += 1
            if n == 0:  # nothing known: keep the start
                u = cur.ub[s, a]
                l = cur.lb[s, a]
            else:
                eu, el = interval_mass((bu, bl, w), n, 1.0 - mass, wsum, (top, bottom), (accu, accl, order))
                u = base_u + eu
                l = base_l + el
            d, u, l = _store(s, a, u, l, bp.monotone, cur, nxt)
            change = max(change, d)
            vu = max(vu, u)
            vl = max(vl, l)
        nxt.v[s, 0] = bp.gamma * vu
        nxt.v[s, 1] = bp.gamma * vl
    return change


@njit(cache=True, parallel=True)
def _interval_par(nchunks, m, bp, unseen, cur, nxt):
    S = m.next_state.shape[0]
    changes = np.zeros(nchunks)
    for c in prange(nchunks):
        changes[c] = _interval_rows(c * S // nchunks, (c + 1) * S // nchunks, m, bp, unseen, cur, nxt)
    return changes.max()


@njit(cache=True)
def _interval_sweep(m, bp, nchunks, cur, nxt):
    """One synchronous interval Q-M / M-Q-M sweep from ``cur`` into ``nxt``; an unseen successor
    is worth the extremes ``r_hi + gamma max V_UB`` and ``r_lo + gamma min V_LB``."""
    unseen = np.empty(2)
    unseen[0] = (bp.r_hi + bp.ub_shift) + cur.v[:, 0].max()
    unseen[1] = (bp.r_lo + bp.lb_shift) + cur.v[:, 1].min()
    if nchunks == 1:
        S = m.next_state.shape[0]
        return _interval_rows(S - S, S, m, bp, unseen, cur, nxt)  # S - S: see _pm_sweep
    return _interval_par(nchunks, m, bp, unseen, cur, nxt)


@njit(cache=True)
def _interval_loop(m, bp, stp, trace, cur, nxt):
    _bound_values(cur, m.terminal, bp.gamma)
    change = np.inf
    sweeps = 0
    while sweeps < stp.max_sweeps:
        change = _interval_sweep(m, bp, stp.nchunks, cur, nxt)
        if trace.shape[0] > sweeps:
            trace[sweeps] = change
        sweeps += 1
        cur, nxt = nxt, cur
        if change <= stp.tol:
            break
    return cur, nxt, sweeps, change


@njit(cache=True)
def _interval_alloc_loop(m, bp, stp, trace, ub0, lb0):
    S, A = ub0.shape
    cur = BoundTables(ub0.copy(), lb0.copy(), np.zeros((S, 2)))
    return _interval_loop(m, bp, stp, trace, cur, BoundTables(np.empty((S, A)), np.empty((S, A)), np.empty((S, 2))))


def interval_iterate(m: IntervalArrays, bp: BoundParams, ub0, lb0, tol: float, max_sweeps: int, nchunks: int, *,
                     progress=None, trace=None):
    """Interval Q-M (``bp.monotone=False``) or M-Q-M sweeps until the change is ``<= tol``;
    ``progress(sweeps, change)``, if given, is called every few sweeps; ``trace`` (length
    ``max_sweeps`` or 0, default 0) receives the change of every sweep, as in :func:`bound_iterate`.

    Returns ``(ub, lb, sweeps, last_change)``.
    """
    stp = stop(tol, max_sweeps, nchunks)
    trace = np.zeros(0) if trace is None else trace
    if progress is None and _small(ub0):
        cur, _, sweeps, change = _interval_alloc_loop(m, bp, stp, trace, ub0, lb0)
        return cur.ub, cur.lb, sweeps, change
    cur, nxt = _bound_tables(ub0, lb0)

    def run(c, n_, k, tr):
        return _interval_loop(m, bp, stp._replace(max_sweeps=k), tr, c, n_)
    cur, sweeps, change = _chunked(run, cur, nxt, max_sweeps, tol, m.next_state.size, progress, trace)
    return cur.ub, cur.lb, sweeps, change


def interval_sweep(m: IntervalArrays, bp: BoundParams, ub, lb, nchunks: int = 1):
    """One interval Q-M (``bp.monotone=False``) or M-Q-M sweep of ``(ub, lb)``; returns ``(ub', lb')``."""
    cur, nxt = _bound_tables(ub, lb)
    _bound_values(cur, m.terminal, bp.gamma)
    _interval_sweep(m, bp, int(nchunks), cur, nxt)
    return nxt.ub, nxt.lb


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
    return SourceModel(*read_only(next_state, prob, rewards, terminal))


@njit(cache=True, nogil=True, inline="always")
def _pm_adopt(work, c, s, a, m):
    # channel c's greedy action at state s is a: where it changed, record it and copy its slots
    # from the model m; returns 1 if it changed, else 0. Indexes m's arrays and takes no row
    # views: views passed to a call cost reference counts on both threads (10^7-cell grid:
    # 0.53 s a full sweep with them, 0.25 s without)
    if work.policy[c, s] == a:
        return 0
    work.policy[c, s] = a
    for k in range(m.next_state.shape[2]):
        work.next_state[c, s, k] = m.next_state[s, a, k]
        work.prob[c, s, k] = m.prob[s, a, k]
        work.reward[c, s, k] = m.reward[s, a, k]
    return 1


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


class EvalWork(NamedTuple):
    """The sources' policy evaluation's work arrays.

    - ``policy`` ``(2, S)``: the greedy action of each channel (``-1`` before the first round);
    - ``next_state``, ``prob``, ``reward`` ``(2, S, K)``: that action's slots, copied when it
      changes, so that an evaluation sweep streams them instead of reading one scattered row of
      each ``(S, A, K)`` array per state (10^6 random states, A = K = 9: 0.08 s a sweep against
      0.28 s);
    - ``values``, ``spare`` ``(2, S)``: gamma times each channel's values during the evaluation,
      one channel contiguous (a sweep evaluates one channel after the other, and one channel's
      values stay in the caches better than both interleaved);
    - ``last`` ``(2,)``: the last full sweep's residuals;
    - ``extrapolate`` ``(3,)``: whether the evaluation still shifts the values by its estimate of
      the slowest (constant) error mode (1 or 0), the lowest residual so far and the rounds since;
    - ``adopted`` ``(1,)``: how many entries of ``policy`` the last full sweep changed when it
      adopted the greedy actions of the Q it wrote, or -1 when ``policy`` is not yet greedy for
      the current Q (a fresh start)."""

    policy: np.ndarray
    next_state: np.ndarray
    prob: np.ndarray
    reward: np.ndarray
    values: np.ndarray
    spare: np.ndarray
    last: np.ndarray
    extrapolate: np.ndarray
    adopted: np.ndarray


def eval_work(S: int, K: int, index_dtype) -> EvalWork:
    """Fresh :class:`EvalWork` for ``S`` states of ``K`` slots, successors of ``index_dtype``."""
    return EvalWork(np.full((2, S), -1, np.int64), np.empty((2, S, K), index_dtype), np.empty((2, S, K)),
                    np.empty((2, S, K)), np.empty((2, S)), np.empty((2, S)), np.full(2, np.inf),
                    np.array([1.0, np.inf, 0.0]), np.full(1, -1, np.int64))


@njit(cache=True, nogil=True)
def _pm_greedy_rows(lo, hi, m, q, work):
    # policy[c, s] = the first action of largest q[c, s] for the states lo..hi, its slots copied
    # where it changed; returns how many entries changed
    A = q.shape[2]
    changed = 0
    for c in range(2):
        for s in range(lo, hi):
            best = 0
            for a in range(1, A):
                if q[c, s, a] > q[c, s, best]:
                    best = a
            changed += _pm_adopt(work, c, s, best, m)
    return changed


@njit(cache=True, parallel=True)
def _pm_greedy_par(nchunks, m, q, work):
    S = q.shape[1]
    per = np.zeros(nchunks, np.int64)
    for c in prange(nchunks):
        per[c] = _pm_greedy_rows(c * S // nchunks, (c + 1) * S // nchunks, m, q, work)
    return per.sum()


@njit(cache=True)
def _pm_greedy(nchunks, m, q, work):
    """The greedy policies of ``q`` ``(2, S, A)`` into ``work`` (:func:`_pm_greedy_rows`); returns
    how many entries changed."""
    if nchunks == 1:
        S = q.shape[1]
        return _pm_greedy_rows(S - S, S, m, q, work)
    return _pm_greedy_par(nchunks, m, q, work)


@njit(cache=True)
def _pm_policy(nchunks, m, q, work):
    """Make ``work.policy`` greedy for ``q``: what the last full sweep adopted, or on a fresh start
    :func:`_pm_greedy`; returns how many entries changed."""
    if work.adopted[0] >= 0:
        changed = work.adopted[0]
    else:
        changed = _pm_greedy(nchunks, m, q, work)
    work.adopted[0] = -1
    return changed


#: States per block of the evaluation sweep's sums of changes (:func:`_pm_eval_sweep`): fixed,
#: so that the sums are the same whatever the threads.
SUM_BLOCK = 1 << 14


@njit(cache=True, nogil=True, error_model="numpy")
def _pm_eval_rows(lo, hi, terminal, work, gamma, c, v_in, v_out):
    # one evaluation sweep of channel c's greedy policy over the states lo..hi, from its copied
    # slots: v (2, S) = gamma * V; returns the largest |change| and the sum of the changes over
    # the live states, added in state order
    K = work.next_state.shape[2]
    sign = 1.0 if c == 0 else -1.0
    vi, vo = v_in[c], v_out[c]
    ns, pr, rw = work.next_state[c], work.prob[c], work.reward[c]
    ahead = _ahead(K)
    moved = 0.0
    total = 0.0
    for s in range(lo, hi):
        if terminal[s]:
            vo[s] = 0.0
            continue
        t = min(s + ahead, hi - 1)
        acc = 0.0
        for k in range(K):
            prefetch(vi, ns[t, k])
            p = pr[s, k]
            if p != 0.0:
                acc += p * (sign * rw[s, k] + vi[ns[s, k]])
        vo[s] = gamma * acc
        d = vo[s] - vi[s]
        moved = max(moved, abs(d))
        total += d
    return moved, total


@njit(cache=True, nogil=True, inline="always")
def _pm_eval_block(b, c, terminal, work, gamma, v_in, v_out, per):
    # per[b, c] = (largest |change|, sum of changes) of channel c over block b's states
    S = v_in.shape[1]
    per[b, c, 0], per[b, c, 1] = _pm_eval_rows(b * SUM_BLOCK, min(S, (b + 1) * SUM_BLOCK), terminal, work, gamma,
                                               c, v_in, v_out)


@njit(cache=True, parallel=True)
def _pm_eval_par(terminal, work, gamma, v_in, v_out, per):
    for c in range(2):  # all threads on one channel's values, then on the other's
        for b in prange(per.shape[0]):
            _pm_eval_block(b, c, terminal, work, gamma, v_in, v_out, per)


@njit(cache=True)
def _pm_eval_sweep(nchunks, terminal, work, gamma, v_in, v_out, moved, total):
    """One evaluation sweep of both channels' greedy policies from ``v_in`` into ``v_out``
    ``(2, S)``; ``moved`` ``(2,)`` gets each channel's largest change and ``total`` ``(2,)`` the
    sum of its changes over the live states, in blocks of :data:`SUM_BLOCK` states, each added in
    state order and the blocks in order: the same bits serial (``nchunks == 1``) and on any
    number of threads."""
    S = v_in.shape[1]
    per = np.empty(((S + SUM_BLOCK - 1) // SUM_BLOCK, 2, 2))
    if nchunks == 1:
        for b in range(per.shape[0]):
            for c in range(2):
                _pm_eval_block(b, c, terminal, work, gamma, v_in, v_out, per)
    else:
        _pm_eval_par(terminal, work, gamma, v_in, v_out, per)
    for c in range(2):
        moved[c] = 0.0
        total[c] = 0.0
        for b in range(per.shape[0]):
            moved[c] = max(moved[c], per[b, c, 0])
            total[c] += per[b, c, 1]


@njit(cache=True, nogil=True)
def _pm_transpose_rows(lo, hi, v, w, back):
    for s in range(lo, hi):
        if back:
            v[s, 0] = w[0, s]
            v[s, 1] = w[1, s]
        else:
            w[0, s] = v[s, 0]
            w[1, s] = v[s, 1]


@njit(cache=True, parallel=True)
def _pm_transpose_par(nchunks, v, w, back):
    S = v.shape[0]
    for c in prange(nchunks):
        _pm_transpose_rows(c * S // nchunks, (c + 1) * S // nchunks, v, w, back)


@njit(cache=True)
def _pm_transpose(nchunks, v, w, back):
    """``w`` ``(2, S)`` = ``v`` ``(S, 2)`` transposed, or with ``back`` the other way."""
    if nchunks == 1:
        S = v.shape[0]
        _pm_transpose_rows(S - S, S, v, w, back)
    else:
        _pm_transpose_par(nchunks, v, w, back)


@njit(cache=True, nogil=True)
def _pm_shift_rows(lo, hi, terminal, v, shift):
    for s in range(lo, hi):
        if not terminal[s]:
            v[0, s] += shift[0]
            v[1, s] += shift[1]


@njit(cache=True, parallel=True)
def _pm_shift_par(nchunks, terminal, v, shift):
    """``v[c, s] += shift[c]`` on every live state ``s`` (``v`` ``(2, S)``)."""
    S = v.shape[1]
    for c in prange(nchunks):
        _pm_shift_rows(c * S // nchunks, (c + 1) * S // nchunks, terminal, v, shift)


#: The sources' modified policy iteration evaluates each policy exactly, by a dense solve of
#: ``(I - gamma P_pi) w = gamma r_pi`` (policy iteration), on problems of at most this many states
#: with a discount above :data:`EXTRAPOLATE_MAX_GAMMA`: there sweeps cut the error of a fixed
#: policy only gamma-fold, so before this a 5-state problem at gamma 1 - 1e-12 ran its 10^6-round
#: cap (about 3 s) to an error near the values' own size.
DENSE_EVAL_STATES = 64


@njit(cache=True, nogil=True, error_model="numpy")
def _pm_solve_policy(m, gamma, policy, w):
    """``w[:, c]`` = ``gamma V`` of the policy ``policy[c]`` (``(2, S)``) of both channels (reward
    ``+R`` and ``-R``): Gaussian elimination with partial pivoting of the dense ``(S, S)``
    system, terminal states 0. Serial and in a fixed order, so the same bits with any threads."""
    S, _, K = m.next_state.shape
    M = np.empty((S, S))
    b = np.empty(S)
    for c in range(2):
        sign = 1.0 if c == 0 else -1.0
        M[:, :] = 0.0
        for s in range(S):
            M[s, s] = 1.0
            b[s] = 0.0
            if m.terminal[s]:
                continue
            a = policy[c, s]
            for k in range(K):
                p = m.prob[s, a, k]
                if p != 0.0:
                    b[s] += p * sign * m.reward[s, a, k]
                    M[s, m.next_state[s, a, k]] -= gamma * p
            b[s] *= gamma
        for j in range(S):  # forward elimination
            piv = j
            for i in range(j + 1, S):
                if abs(M[i, j]) > abs(M[piv, j]):
                    piv = i
            if piv != j:
                for col in range(S):
                    M[j, col], M[piv, col] = M[piv, col], M[j, col]
                b[j], b[piv] = b[piv], b[j]
            if M[j, j] == 0.0:
                continue  # singular only at gamma 1; the residual proves whatever comes out
            for i in range(j + 1, S):
                f = M[i, j] / M[j, j]
                if f != 0.0:
                    for col in range(j, S):
                        M[i, col] -= f * M[j, col]
                    b[i] -= f * b[j]
        for j in range(S - 1, -1, -1):  # back substitution
            acc = b[j]
            for col in range(j + 1, S):
                acc -= M[j, col] * w[col, c]
            w[j, c] = acc / M[j, j] if M[j, j] != 0.0 else 0.0
        for s in range(S):
            if m.terminal[s]:
                w[s, c] = 0.0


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
    1e-6 took 8 full sweeps and 10.7 s against 10 and 34.1 s (benchmarks/README.md). The proof of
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
    policy, last, ext = work.policy, work.last, work.extrapolate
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
            if _pm_policy(stp.nchunks, m, cur.q, work) == 0 or ext[2] >= FLOOR_STALLS:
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
            on = ext[0] != 0.0 and gamma <= EXTRAPOLATE_MAX_GAMMA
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
            if changes.max() < ext[1]:
                ext[1] = changes.max()
                ext[2] = 0.0
            else:
                ext[2] += 1.0
                if ext[2] >= EXTRAPOLATE_STALLS:
                    ext[0] = 0.0
        cur, nxt = nxt, cur
        last[:] = changes
        if changes.max() <= stp.tol:
            break
        if evals > 0 and ext[2] >= FLOOR_STALLS and ext[1] <= FLOOR_ULPS * EPS * _abs_max_v(cur.v) / gamma:
            break  # at the rounding floor, which no further sweep lowers; the residual still proves the error
    return cur, nxt, sweeps, changes


@njit(cache=True)
def _pm_alloc_loop(m, gamma, stp, evals, q0):
    S = q0.shape[1]
    K = m.next_state.shape[2]
    cur = ValueTables(q0.copy(), np.zeros((S, 2)))
    work = EvalWork(np.full((2, S), -1, np.int64), np.empty((2, S, K), m.next_state.dtype), np.empty((2, S, K)),
                    np.empty((2, S, K)), np.empty((2, S)), np.empty((2, S)), np.full(2, np.inf),
                    np.array([1.0, np.inf, 0.0]), np.full(1, -1, np.int64))  # as eval_work, which numba cannot call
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
    """Value iteration of every source's reward and of its negation, one source after the other
    (each until both its sweeps change Q by ``<= tol``, so a source's result does not depend on
    the others), from 0 or from ``q0`` ``(2n, S, A)`` to continue an earlier run (a float64
    C-ordered ``q0`` is used as the work table and overwritten). ``progress(sweeps, change)``,
    if given, is called every few sweeps of each source.
    Returns ``(q (2n, S, A), full sweeps of the slowest source, residuals (2n,))``: channel ``2i``
    is ``Q*_{R_i}``, ``2i + 1`` is ``Q*_{-R_i}``. Modified policy iteration (:func:`_pm_loop`) with
    ``evals`` evaluation sweeps per full sweep (default :func:`mpi_evals`; 0 is value iteration);
    the residual is the last full sweep's ``||T V - V||`` either way."""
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
