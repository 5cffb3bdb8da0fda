"""Compare two qmanip result stores unit by unit, timing columns aside:
python tools/compare_stores.py A B  (exit status 1 if a unit both hold differs).

Prints, per kind: the units both stores hold and how many of them are equal, the units only one
holds, and the differing units counted by (fidelity, domain, method), so that a change meant to
touch one variant can be checked to touch nothing else."""

import sys
from collections import Counter

import numpy as np
import pandas as pd

from qmanip.experiments import Store

TIMING = {"seconds"}


def tables(root):
    s = Store(root)
    out = {}
    for kind in ("learn", "bounds", "runtime", "shift", "ccs"):
        df = s.read(kind)
        if df.empty:
            continue
        df = df.rename(columns={"variant": "options"})   # stores written before the column's rename
        if "returns" in df:
            df["returns"] = df["returns"].map(lambda a: tuple(np.asarray(a).tolist()))
        cols = [c for c in df.columns if c not in TIMING]
        out[kind] = df[cols].sort_values([c for c in ("unit", "state") if c in cols]).reset_index(drop=True)
    return out


def _by_unit(df):
    return {u: g.reset_index(drop=True) for u, g in df.groupby("unit", sort=True)} if len(df) else {}


def main(a, b) -> int:
    ta, tb = tables(a), tables(b)
    bad = 0
    for kind in sorted(set(ta) | set(tb)):
        x, y = _by_unit(ta.get(kind, pd.DataFrame())), _by_unit(tb.get(kind, pd.DataFrame()))
        both = sorted(set(x) & set(y))
        differ = []
        for u in both:
            try:
                pd.testing.assert_frame_equal(x[u], y[u], check_exact=True)
            except AssertionError:
                differ.append(u)
        bad += bool(differ)
        print(f"{kind}: {len(both)} units in both, {len(both) - len(differ)} equal, {len(differ)} differ; "
              f"{len(set(x) - set(y))} only in A, {len(set(y) - set(x))} only in B")
        if differ:
            rows = pd.concat([x[u].iloc[:1] for u in differ])
            for (fid, dom, m), n in sorted(Counter(zip(rows.fidelity, rows.domain, rows.method)).items()):
                print(f"  differ: {n} units of fidelity {fid}, {dom}, {m}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
