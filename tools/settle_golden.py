"""Regenerate tests/golden/settle_schedule.json: the settling scheduler's sweeps, margin and kept
count on fixed problems (``python tools/settle_golden.py``; ``--check`` compares instead).

The golden file pins *how* the scheduler stops, which its property tests do not: they check that
the bounds stay sound and that the kept set is never larger than a full-precision run's. A
change meant to reschedule (a new stopping rule, a new margin) changes the sweeps or the margins
here; rerun this script and say why in the commit. A kept count that changes is a change of
result, not of schedule: find out why before regenerating.
"""

import argparse
import json
import sys
from pathlib import Path

import qmanip as qm
from qmanip import domains
from qmanip.bounds.intervals import IntervalModel

GOLDEN = Path(__file__).resolve().parent.parent / "tests" / "golden" / "settle_schedule.json"
#: domain -> (options, seed) of the pinned problems
PROBLEMS = {"grid": (dict(n=24, spacing=6), 3), "random": (dict(S=400, A=4, K=3), 3), "dollar-euro": (dict(sbf=3), 5)}
#: (domain, delta, method) pinned
CASES = [("dollar-euro", 0.0, "mqm"), ("dollar-euro", 0.0, "qm"), ("dollar-euro", 0.01, "iqm"),
         ("dollar-euro", 0.01, "mqm"), ("grid", 0.0, "iqm"), ("grid", 0.0, "mqm"), ("grid", 0.0, "qm"),
         ("grid", 0.01, "iqm"), ("grid", 0.01, "mqm"), ("grid", 0.01, "qm"), ("random", 0.0, "iqm"),
         ("random", 0.0, "mqm"), ("random", 0.0, "qm")]


def problem(name: str):
    kw, seed = PROBLEMS[name]
    return domains.make(name, seed=seed, **kw)


def schedule(case) -> dict:
    """The scheduler's ``sweeps``, ``margin`` and ``kept`` on one pinned case."""
    name, delta, method = case
    p = problem(name)
    extra = {"intervals": IntervalModel.widened(p, 0.05)} if method == "iqm" else {}
    b = qm.compute_bounds(p, method, stop="decisions", delta=delta, **extra)
    return {"domain": name, "delta": delta, "method": method, "sweeps": int(b.iterations), "margin": float(b.margin),
            "kept": int(qm.prune(p, b, delta).kept)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare with the golden file instead of writing it")
    args = ap.parse_args(argv)
    rows = [schedule(c) for c in CASES]
    if args.check:
        old = json.loads(GOLDEN.read_text())["cases"]
        diff = [(o, n) for o, n in zip(old, rows) if o != n]
        for o, n in diff:
            print(f"{o['domain']} {o['delta']} {o['method']}: {o} -> {n}")
        return 1 if diff else 0
    GOLDEN.write_text(json.dumps({"about": "tools/settle_golden.py writes this file; tests/test_soundness.py reads it",
                                  "cases": rows}, indent=1) + "\n")
    print(f"wrote {len(rows)} cases to {GOLDEN}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
