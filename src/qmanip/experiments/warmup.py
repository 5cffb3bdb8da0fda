"""The first stage of a run: the compiled kernels its units need, compiled (a fresh install) or
loaded from numba's cache (every later run), once, in the driver.

Without it, every worker would compile the same kernels at the same time on a fresh install (a
minute or two on two cores) while the progress display sat at zero units. Compiled here first,
the workers then load them from the cache; a unit's numbers do not depend on it.
"""

from __future__ import annotations

import time
import warnings

__all__ = ["warm_kernels"]


def warm_kernels(units) -> float:
    """Run each kind and method of ``units`` once on a small built-in problem, which compiles or
    loads every kernel they call; returns the seconds it took."""
    from qmanip import domains
    from qmanip.bounds.front import compute_bounds, mqm_bounds
    from qmanip.bounds.pruning import prune
    from qmanip.errors import ApproximateBoundsWarning
    from qmanip.learning import hyperparameters, learn
    from qmanip.learning.train import shifted_target

    t0 = time.perf_counter()
    kinds = {u.kind for u in units}
    methods = sorted({u.method for u in units if u.kind == "learn"})
    p = domains.make("dollar-euro", sbf=2, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ApproximateBoundsWarning)
        if kinds & {"bounds", "runtime"}:
            for method in sorted({u.method for u in units if u.kind in ("bounds", "runtime")}):
                prune(p, compute_bounds(p, method))
        if "shift" in kinds or any(u.options.shift is not None for u in units):
            mqm_bounds(shifted_target(p, 0.01, 0), source_problem=p, stop="tolerance")
        h = hyperparameters("dollar-euro")
        for method in methods:   # the learning loop and each method's own set-up (bounds, sources, intervals)
            learn("dollar-euro", method, seeds=[0], sbf=2, steps=2 * h.eval_every)
    return time.perf_counter() - t0
