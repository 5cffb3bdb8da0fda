"""Getting problems in: Problem.save / Problem.load at scale, and from_gymnasium on toy-text models.

Run:  python benchmarks/io.py [--states 1000000] [--lake-size 300] [--repeats 3]

1. ``domains.make("random", S)`` saved with ``Problem.save`` to a temporary file, then loaded
   by ``Problem.load`` in a fresh Python process: seconds and that process's peak resident
   memory (Linux ``VmHWM``).
2. ``from_gymnasium`` on Gymnasium's Taxi-v4 (500 states; median of repeats) and on a
   ``lake-size`` x ``lake-size`` slippery FrozenLake built from ``generate_random_map``, converted
   in a fresh process: seconds and peak memory. ``--lake-size 0`` skips it.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from qmanip import domains

# peak resident memory of the child's own address space (VmHWM; getrusage's maxrss would
# carry the parent's over the fork)
_PEAK = "def peak():\n    return [int(l.split()[1]) for l in open('/proc/self/status') if l.startswith('VmHWM')][0] / 1e6\n"

_LOAD = _PEAK + """
import sys, time
import qmanip as qm
t = time.perf_counter()
p = qm.Problem.load(sys.argv[1])
print(time.perf_counter() - t, peak(), p.S)
"""

_LAKE = _PEAK + """
import sys, time
from gymnasium.envs.toy_text.frozen_lake import FrozenLakeEnv, generate_random_map
from qmanip.gym import from_gymnasium
env = FrozenLakeEnv(desc=generate_random_map(size=int(sys.argv[1]), p=0.9, seed=0), is_slippery=True)
before = peak()
t = time.perf_counter()
p = from_gymnasium(env, gamma=0.99)
print(time.perf_counter() - t, before, peak(), p.S, p.K)
"""


def _fresh(code: str, *args) -> list[float]:
    out = subprocess.run([sys.executable, "-c", code, *map(str, args)], check=True, capture_output=True, text=True)
    return [float(x) for x in out.stdout.split()]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=1_000_000)
    ap.add_argument("--lake-size", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    p = domains.make("random", S=args.states, A=9, K=9, seed=0)
    arrays = sum(x.nbytes for x in (p.next_state, p.prob, p.source_rewards, p.terminal, p.initial))
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        f = p.save(Path(tmp) / "p.npz")
        t_save = time.perf_counter() - t
        size = f.stat().st_size
        del p
        loads = [_fresh(_LOAD, f) for _ in range(args.repeats)]
    print(f"random problem, S = {args.states:,}, A = 9, K = 9: {arrays / 1e9:.2f} GB of arrays, "
          f"file {size / 1e9:.2f} GB, saved in {t_save:.1f} s")
    print("| Problem.load (fresh process) | seconds | peak resident memory GB |\n|---|---|---|")
    print(f"| median of {args.repeats} | {statistics.median(x[0] for x in loads):.2f} | "
          f"{statistics.median(x[1] for x in loads):.2f} |")

    import gymnasium

    from qmanip.model.gymnasium import from_gymnasium

    taxi = gymnasium.make("Taxi-v4")
    from_gymnasium(taxi, gamma=0.99)
    times = []
    for _ in range(max(args.repeats, 5)):
        t = time.perf_counter()
        from_gymnasium(taxi, gamma=0.99)
        times.append(time.perf_counter() - t)
    print("\n| from_gymnasium | states | K | seconds | peak memory GB (before -> after the conversion) |")
    print("|---|---|---|---|---|")
    print(f"| Taxi-v4 | 500 | - | {statistics.median(times):.3f} | - |")
    if args.lake_size:
        t, before, after, S, K = _fresh(_LAKE, args.lake_size)
        print(f"| FrozenLake {args.lake_size}x{args.lake_size}, slippery (fresh process) | {int(S):,} | {int(K)} | "
              f"{t:.2f} | {before:.2f} -> {after:.2f} |")
        dense = S * 4 * S * 8
        print(f"\n(a dense (S, A, S) table of this lake would be {dense / 1e9:,.0f} GB)")
    print(f"numpy {np.__version__}")


if __name__ == "__main__":
    main()
