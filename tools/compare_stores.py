"""Compare two qmanip result stores unit by unit (timing columns aside): python tools/compare_stores.py A B"""
import sys
from pathlib import Path
import pandas as pd
import pyarrow.parquet as pq

TIMING = {"seconds"}
a, b = Path(sys.argv[1]), Path(sys.argv[2])
fa = sorted((a / "units").rglob("*.parquet"))
fb = {f.relative_to(b): f for f in (b / "units").rglob("*.parquet")}
bad = 0
missing = 0
for f in fa:
    rel = f.relative_to(a)
    if rel not in fb:
        missing += 1
        continue
    x = pq.read_table(f).to_pandas()
    y = pq.read_table(fb[rel]).to_pandas()
    cols = [c for c in x.columns if c not in TIMING]
    try:
        pd.testing.assert_frame_equal(x[cols], y[[c for c in cols]], check_exact=True)
    except AssertionError as e:
        bad += 1
        if bad <= 5:
            print("DIFF", rel, str(e)[:300])
print(f"{len(fa)} units in A, {len(fb)} in B, {missing} missing from B, {bad} differ")
