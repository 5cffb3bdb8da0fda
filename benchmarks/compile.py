"""What a cold numba cache costs: each entry point's first call, compiling, then loading.

Run:  python benchmarks/compile.py

Runs the stages below twice, each time in a fresh process on one private cache directory: first
on an empty cache (every kernel compiles: what a fresh clone or a fresh install pays, and what
dominates the default tests' time there), then on the cache the first process filled (every
kernel loads). A stage's time includes whatever it is the first to need, so the order matters:
later stages reuse the kernels earlier ones compiled. Prints one Markdown table.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

STAGES = r"""
import json, sys, time
import numpy as np
t0 = time.perf_counter()
import qmanip as qm
from qmanip import domains
out = {"import": time.perf_counter() - t0}

def stage(name, fn):
    t = time.perf_counter()
    fn()
    out[name] = time.perf_counter() - t

p64 = domains.make("dollar-euro")                      # int64 next_state (the paper's domains)
p32 = domains.make("random", S=60, A=4, K=3)            # int32 next_state (random and grid)
stage("source_variants, int64", lambda: qm.source_variants(p64))
stage("source_variants, int32", lambda: qm.source_variants(p32))
stage("qm_bounds, int64", lambda: qm.qm_bounds(p64))
stage("mqm_bounds, int64", lambda: qm.mqm_bounds(p64))
stage("qm_bounds + mqm_bounds, int32", lambda: (qm.qm_bounds(p32), qm.mqm_bounds(p32)))
stage("prune", lambda: qm.prune(p64, qm.mqm_bounds(p64)))
stage("evaluate_policy", lambda: qm.evaluate_policy(p64, np.zeros(p64.S, np.int64)))
stage("learn (mqm, 2 seeds)", lambda: qm.learn("dollar-euro", "mqm", seeds=[0, 1], sbf=2, steps=200))
stage("learn (sqb)", lambda: qm.learn("dollar-euro", "sqb", seeds=[0], sbf=2, steps=200))
print(json.dumps(out))
"""


def run(cache: str) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache}
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", STAGES], env=env, capture_output=True, text=True, check=True)
    out = json.loads(p.stdout.strip().splitlines()[-1])
    out["whole process"] = time.perf_counter() - t
    return out


def main() -> None:
    with tempfile.TemporaryDirectory() as cache:
        cold = run(cache)
        warm = run(cache)
    print("| stage | cold cache s | warm cache s |")
    print("|---|---|---|")
    for name in cold:
        print(f"| {name} | {cold[name]:.2f} | {warm[name]:.2f} |")


if __name__ == "__main__":
    main()
