"""The front door: command-line latency, each command a fresh process, as a user meets it
(medians of repeats, warm kernel cache).

Run:  python benchmarks/front_door.py [--repeats 5]

Targets (issue #37): ``qmanip --help`` <= 0.15 s; ``qmanip bounds dollar-euro --sbf 2`` and
``qmanip bounds FILE`` on a paper-sized file (Dollar-Euro, SBF 2, 45 states) <= 0.8 s wall;
``qmanip solve FILE`` the same; their own ``"seconds"`` <= 50 ms. The kernels' one-time loading
(numba reading its cache: ``"load_seconds"``) is reported apart. The same run also times
``python -c pass`` and ``python -c "import numpy, numba"``, the floor any command that computes
stands on. Takes about half a minute; the results go to benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _run(argv) -> tuple[float, str]:
    t = time.perf_counter()
    out = subprocess.run(argv, capture_output=True, text=True, check=True).stdout
    return time.perf_counter() - t, out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    py = sys.executable
    qmanip = [py, "-m", "qmanip.cli"]
    d = Path(tempfile.mkdtemp())
    de = d / "de.npz"
    subprocess.run(qmanip + ["make", "dollar-euro", "--sbf", "2", "--out", str(de)], check=True, capture_output=True)
    for cmd in (["bounds", str(de), "--json"], ["solve", str(de), "--json"]):  # compile once (cache)
        subprocess.run(qmanip + cmd, check=True, capture_output=True)
    rows = [("python -c pass", [py, "-c", "pass"], None), ("import numpy, numba", [py, "-c", "import numpy, numba"], None),
            ("qmanip --help", qmanip + ["--help"], 0.15),
            ("qmanip bounds dollar-euro --sbf 2 --json", qmanip + ["bounds", "dollar-euro", "--sbf", "2", "--json"], 0.8),
            ("qmanip bounds de.npz --json", qmanip + ["bounds", str(de), "--json"], 0.8),
            ("qmanip solve de.npz --json", qmanip + ["solve", str(de), "--json"], 0.8)]
    print(f"{args.repeats} runs each, medians; seconds: wall clock of the whole process\n")
    print("| command | wall s | target | met | \"seconds\" | \"load_seconds\" |\n|---|---|---|---|---|---|")
    for name, argv, target in rows:
        walls, secs, loads = [], [], []
        for _ in range(args.repeats):
            wall, out = _run(argv)
            walls.append(wall)
            if "--json" in argv:
                js = json.loads(out.strip().splitlines()[-1])
                secs.append(js["seconds"])
                loads.append(js["load_seconds"])
        w = statistics.median(walls)
        met = "" if target is None else ("yes" if w <= target else f"no (+{w - target:.2f} s)")
        s = f"{1e3 * statistics.median(secs):.1f} ms (target 50 ms: {'yes' if statistics.median(secs) <= 0.05 else 'no'})" \
            if secs else ""
        ld = f"{statistics.median(loads):.2f} s" if loads else ""
        print(f"| {name} | {w:.2f} | {'' if target is None else f'<= {target}'} | {met} | {s} | {ld} |")


if __name__ == "__main__":
    main()
