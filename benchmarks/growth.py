"""How the cost of the bounds grows with the state count: the scalable gridworld end to end.

Run:  python benchmarks/growth.py [--sides 100,316,1000,3163]

For each side ``n`` (``domains.make("grid", n=n)``: Dollar-Euro's rules on an n x n grid, two
sources, target ``R1 + R2``, n^2 cells) and each of ``qm_bounds`` and ``mqm_bounds`` (default
``stop="decisions"``), a fresh child process builds the problem, computes the bounds and prunes.
It reports the bounds' seconds, the peak resident memory (``VmHWM``) after building and after the
bounds, each less the child's own before building (interpreter, imports, the warm-up: about
0.23 GB) and against the Problem's array bytes, and the pruned share of the state-action pairs.
Each child compiles nothing: a small grid warms the numba cache in it first.
"""

from __future__ import annotations

from qmanip._defaults import own_process

own_process()  # a process qmanip owns: numba's OpenMP threads wait passively, as under the CLI

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, sys, time
import qmanip as qm

def hwm():
    for line in open('/proc/self/status'):
        if line.startswith('VmHWM:'):
            return int(line.split()[1]) * 1024

n, method = int(sys.argv[1]), sys.argv[2]
w = qm.domains.make('grid', n=24)
qm.prune(w, qm.compute_bounds(w, method))
del w
base = hwm()
p = qm.domains.make('grid', n=n)
arrays = sum(a.nbytes for a in (p.next_state, p.prob, p.source_rewards, p.terminal, p.initial))
built = hwm()
t = time.perf_counter()
b = qm.compute_bounds(p, method)
seconds = time.perf_counter() - t
pr = qm.prune(p, b)
print(json.dumps(dict(S=p.S, arrays=arrays, base=base, built=built, peak=hwm(), seconds=seconds,
                      pruned=1.0 - float(pr.keep.sum()) / pr.keep.size)))
"""


def run(n: int, method: str) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(n), method], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sides", default="100,316,1000,3163", help="grid sides n (n*n cells), comma-separated")
    args = ap.parse_args()
    print("| cells | arrays GB | method | bounds s | s per 10^6 cells | build, peak over base GB (x arrays) | "
          "bounds, peak over base GB (x arrays) | pruned % |\n|---|---|---|---|---|---|---|---|")
    for n in (int(x) for x in args.sides.split(",") if x):
        for method in ("qm", "mqm"):
            r = run(n, method)
            a, built, peak = r["arrays"], r["built"] - r["base"], r["peak"] - r["base"]
            print(f"| {r['S']:,} | {a / 1e9:.3f} | {method} | {r['seconds']:.2f} | {r['seconds'] / r['S'] * 1e6:.2f} | "
                  f"{built / 1e9:.2f} ({built / a:.2f}) | {peak / 1e9:.2f} ({peak / a:.2f}) | "
                  f"{100 * r['pruned']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
