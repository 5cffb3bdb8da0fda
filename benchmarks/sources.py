"""The sources' solver at scale: ``mqm_bounds`` (``stop="decisions"``) with the sources by value
iteration and by modified policy iteration, stage by stage.

Run:  python benchmarks/sources.py [--states 1000000]

Builds ``domains.make("random", S, A=9, K=9, seed=0)``, warms the kernels on a small problem of the
same family, then times ``mqm_bounds`` twice: with ``evals=0`` (plain value iteration, the solver
before #23) and with the default (modified policy iteration). Each source stage (one source
tolerance of the settling schedule) is timed by wrapping :func:`qmanip.bounds.front._variants`. The two
kept sets are compared pair by pair.
"""

from __future__ import annotations

from qmanip._defaults import own_process

own_process()  # a process qmanip owns: numba's OpenMP threads wait passively, as under the CLI

import argparse
import time

import numpy as np

import qmanip as qm
import qmanip.bounds.front as front
from qmanip import domains
from qmanip import kernels


def timed_run(p, evals):
    stages = []
    real = front._variants

    def wrapped(*args, **kw):
        t = time.perf_counter()
        v = real(*args, **kw, evals=evals)
        stages.append((args[2], v.sweeps, time.perf_counter() - t))
        return v
    front._variants = wrapped
    try:
        t = time.perf_counter()
        b = qm.mqm_bounds(p)
        return time.perf_counter() - t, b, stages
    finally:
        front._variants = real


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=1_000_000)
    args = ap.parse_args()
    t = time.perf_counter()
    p = domains.make("random", S=args.states, seed=0)
    print(f"problem: S={p.S:,}, A={p.A}, K={p.K}, built in {time.perf_counter() - t:.1f} s")
    warm = domains.make("random", S=2000, seed=1)
    for evals in (0, None):
        timed_run(warm, evals)
    rows = {}
    for name, evals in (("value iteration (evals=0)", 0), (f"modified PI (evals <= {kernels.mpi_evals(p.A)})", None)):
        secs, b, stages = timed_run(p, evals)
        rows[name] = (secs, b, qm.prune(p, b))
        print(f"\n{name}: mqm_bounds {secs:.1f} s, margin {b.margin:.2g}, kept {rows[name][2].kept:,}")
        print("| source tolerance | full sweeps (cumulative) | seconds |\n|---|---|---|")
        for tol, sweeps, s in stages:
            print(f"| {tol:.2g} | {sweeps} | {s:.2f} |")
    (a, ra), (b, rb) = rows.items()
    same = np.array_equal(ra[2].keep, rb[2].keep)
    print(f"\nsame kept set: {'yes' if same else 'NO'}; speed-up {ra[0] / rb[0]:.2f}x; target (#23) 15 s: "
          f"{'met' if rb[0] <= 15 else f'not met, by {rb[0] - 15:.1f} s'}")


if __name__ == "__main__":
    main()
