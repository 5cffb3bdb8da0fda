"""What every loop shares: the work tables' sizes, the prefetch distance, and the Python driver
that runs a restartable compiled loop in one call or in progress chunks (:func:`_chunked`).
"""

from __future__ import annotations

import numba
import numpy as np

from qmanip.kernels.jitcache import njit

__all__ = ["chunks_for"]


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
