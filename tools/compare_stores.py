"""Compare two qmanip result stores unit by unit, timing columns aside:
python tools/compare_stores.py A B  (exit status 1 if they differ)."""

import sys

import numpy as np
import pandas as pd

from qmanip.experiments import Store

TIMING = {"seconds"}


def tables(root):
    s = Store(root)
    out = {}
    for kind in ("learn", "bounds", "runtime"):
        df = s.read(kind)
        if df.empty:
            continue
        if "returns" in df:
            df["returns"] = df["returns"].map(lambda a: tuple(np.asarray(a).tolist()))
        cols = [c for c in df.columns if c not in TIMING]
        out[kind] = df[cols].sort_values([c for c in ("unit", "state") if c in cols]).reset_index(drop=True)
    return out


def main(a, b) -> int:
    ta, tb = tables(a), tables(b)
    bad = 0
    for kind in sorted(set(ta) | set(tb)):
        x, y = ta.get(kind, pd.DataFrame()), tb.get(kind, pd.DataFrame())
        units = (x["unit"].nunique() if len(x) else 0, y["unit"].nunique() if len(y) else 0)
        try:
            pd.testing.assert_frame_equal(x, y, check_exact=True)
            print(f"{kind}: {units[0]} units in A, {units[1]} in B: equal")
        except AssertionError as e:
            bad += 1
            print(f"{kind}: {units[0]} units in A, {units[1]} in B: DIFFER ({str(e)[:300]})")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
