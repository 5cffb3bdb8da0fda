"""Compute one group of units (same kind, domain, SBF, method and variant; many seeds).

Every function returns ``[(unit, DataFrame), ...]``: one tidy table per unit. A unit's
numbers depend only on the unit (its seed included), never on the group it ran in.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import pandas as pd

from .. import domains
from ..bounds import compute_bounds
from ..errors import ApproximateBoundsWarning
from ..learn import hyperparameters, learn
from ..prune import prune
from .specs import QUICK_STEPS_FRACTION, Unit, variant_options

__all__ = ["run_group", "budget"]


def budget(domain: str, quick: bool) -> dict:
    """Step budget of a learn unit: the domain's, or a quarter of it with ``--quick``."""
    h = hyperparameters(domain)
    if not quick:
        return {}
    steps = max(h.eval_every, int(h.steps * QUICK_STEPS_FRACTION) // h.eval_every * h.eval_every)
    return {"steps": steps}


def _meta(u: Unit) -> dict:
    return {"kind": u.kind, "domain": u.domain, "sbf": u.sbf, "method": u.method, "variant": u.variant,
            "seed": u.seed, "quick": u.quick}


#: Stored curves keep at most this many evaluations (evenly spaced, first and last included);
#: steps to threshold and the other metrics come from every evaluation.
CURVE_POINTS = 300


def _learn(units: list[Unit]):
    u0 = units[0]
    r = learn(u0.domain, u0.method, [u.seed for u in units], sbf=u0.sbf,
              domain_options=variant_options(u0.variant, u0.domain), **budget(u0.domain, u0.quick))
    pick = np.unique(np.linspace(0, r.eval_steps.size - 1, CURVE_POINTS + 1).round().astype(int))
    out = []
    for i, u in enumerate(units):
        E = pick.size
        df = pd.DataFrame({
            **{k: [v] * E for k, v in _meta(u).items()},
            "step": r.eval_steps[pick], "return": r.returns[i, pick], "score": r.score[i, pick],
            "steps_to_threshold": np.full(E, r.steps_to_threshold[i]), "censored": np.full(E, r.censored[i]),
            "pruned_fraction": np.full(E, r.pruned_fraction[i]), "zero_shot": np.full(E, r.zero_shot[i]),
            "sound": np.full(E, r.sound[i]), "source_steps": np.full(E, r.source_steps[i]),
            "v_opt": np.full(E, r.v_opt[i]), "v_rand": np.full(E, r.v_rand[i]), "budget": np.full(E, r.hyper.steps),
        })
        out.append((u, df))
    return out


def _bounds(units: list[Unit]):
    out = []
    for u in units:
        p = domains.make(u.domain, sbf=u.sbf, seed=u.seed, **variant_options(u.variant, u.domain))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ApproximateBoundsWarning)
            b = compute_bounds(p, u.method)
        pr = prune(p, b)
        lay = domains.layout(u.domain)
        rows, cols = np.divmod(np.arange(p.S), lay.cols)
        bits = (pr.keep * (1 << np.arange(p.A))).sum(axis=1)
        out.append((u, pd.DataFrame({
            **{k: [v] * p.S for k, v in _meta(u).items()},
            "state": np.arange(p.S), "row": rows, "col": cols, "kept": pr.keep.sum(axis=1), "kept_bits": bits,
            "terminal": p.terminal, "pruned_fraction": np.full(p.S, pr.pruned_fraction),
            "zero_shot": np.full(p.S, pr.zero_shot), "iterations": np.full(p.S, b.iterations),
        })))
    return out


def _runtime(units: list[Unit], repeats: int = 3):
    out = []
    for u in units:
        p = domains.make(u.domain, sbf=u.sbf, seed=u.seed, **variant_options(u.variant, u.domain))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ApproximateBoundsWarning)
            compute_bounds(p, u.method)  # load the compiled kernels
            times, b = [], None
            for _ in range(repeats):
                t = time.perf_counter()
                b = compute_bounds(p, u.method)
                times.append(time.perf_counter() - t)
        out.append((u, pd.DataFrame({**{k: [v] for k, v in _meta(u).items()}, "seconds": [float(np.median(times))],
                                     "iterations": [b.iterations], "sound": [b.sound]})))
    return out


_KINDS = {"learn": _learn, "bounds": _bounds, "runtime": _runtime}


def run_group(units: list[Unit]):
    """Compute a group of units (all with the same :attr:`Unit.group`)."""
    if len({u.group for u in units}) != 1:
        raise ValueError("units: a group must share kind, domain, sbf, method and variant")
    return _KINDS[units[0].kind](list(units))
