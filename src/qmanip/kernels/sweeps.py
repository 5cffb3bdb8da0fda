"""The one compiled loop of the synchronous sweeps: Q-M / M-Q-M, their interval and L1-ball versions
and the expectation backups (value iteration, policy evaluation) all run :func:`sweep_loop`.

numba picks each family's two steps by the records' types when it compiles the loop
(:func:`family_values`, :func:`family_sweep`): a sweep passed as an argument would make the loop
uncacheable (numba caches no function that takes another compiled function; measured: a cache
miss in every process).
"""

from __future__ import annotations

import numpy as np
from numba.extending import overload

from qmanip.kernels.jitcache import njit
from qmanip.kernels.records import BallArrays, BoundParams, ExpectParams, IntervalArrays

__all__ = ["sweep_loop", "family_values", "family_sweep"]


def _is(t, cls) -> bool:
    return getattr(t, "instance_class", None) is cls


def family_values(m, params, t):
    """Fill ``t``'s values from its Q tables (terminal rows zeroed) before a sweep (compiled code only)."""
    raise TypeError("family_values runs inside compiled code only")


def family_sweep(m, params, nchunks, cur, nxt):
    """One synchronous sweep of ``m``'s family from ``cur`` into ``nxt``; returns its sup-norm
    change (compiled code only)."""
    raise TypeError("family_sweep runs inside compiled code only")


@overload(family_values)
def _family_values(m, params, t):
    if _is(params, BoundParams):
        from qmanip.kernels.bounds import _bound_values

        return lambda m, params, t: _bound_values(t, m.terminal, params.gamma)
    if _is(params, ExpectParams):
        from qmanip.kernels.expectation import _expect_values

        return lambda m, params, t: _expect_values(m, params.gamma, params.policy, t)


@overload(family_sweep)
def _family_sweep(m, params, nchunks, cur, nxt):
    if _is(params, BoundParams) and _is(m, BallArrays):
        from qmanip.kernels.ball import _ball_sweep

        return lambda m, params, nchunks, cur, nxt: _ball_sweep(m, params, nchunks, cur, nxt)
    if _is(params, BoundParams) and _is(m, IntervalArrays):
        from qmanip.kernels.intervals import _interval_sweep

        return lambda m, params, nchunks, cur, nxt: _interval_sweep(m, params, nchunks, cur, nxt)
    if _is(params, BoundParams):
        from qmanip.kernels.bounds import _bound_sweep

        return lambda m, params, nchunks, cur, nxt: _bound_sweep(m, params, nchunks, cur, nxt)
    if _is(params, ExpectParams):
        from qmanip.kernels.expectation import _expect_sweep

        return lambda m, params, nchunks, cur, nxt: _expect_sweep(m, params.gamma, params.policy, nchunks, cur, nxt)


@njit(cache=True)
def sweep_loop(m, params, stp, trace, cur, nxt):
    """Sweeps of ``m``'s family from ``cur`` (its values recomputed first, so a loop restarts
    anywhere) until the change is ``<= stp.tol`` or ``stp.max_sweeps``; ``trace`` (length 0 or
    more) receives the change of each sweep. Returns ``(latest, spare, sweeps, last_change)``."""
    family_values(m, params, cur)
    change = np.inf
    sweeps = 0
    while sweeps < stp.max_sweeps:
        change = family_sweep(m, params, stp.nchunks, cur, nxt)
        if trace.shape[0] > sweeps:
            trace[sweeps] = change
        sweeps += 1
        cur, nxt = nxt, cur
        if change <= stp.tol:
            break
    return cur, nxt, sweeps, change
