"""Numbers published with the paper, for side-by-side tables (data only)."""

from __future__ import annotations

__all__ = ["RUNTIME_SECONDS", "AUTHORS_AREA_RATIO"]

#: The paper's bound-computation times in seconds (Table 'running1'), at each domain's smallest,
#: middle and largest SBF of the ``runtime`` spec; keyed by (domain, options).
RUNTIME_SECONDS = {
    ("dollar-euro", ""): (0.05, 0.04, 0.03),
    ("race-track", ""): (0.13, 0.12, 0.15),
    ("frozen-lake", ""): (0.04, 0.04, 0.04),
    ("autogen-linear", ""): (0.11, 0.11, 0.12),
    ("autogen-cubic", ""): (0.23, 1.2, 0.42),
    ("autogen-linear", "noise=0.01"): (0.12, 0.12, 0.13),
}

#: The authors' M-Q-M area-deficit ratio to QL from their stored result curves (30 runs; steps
#: lost to the best plateau, from the mean curve), read from their repository's result files.
AUTHORS_AREA_RATIO = {("dollar-euro", 1): 0.0, ("dollar-euro", 2): 0.20, ("dollar-euro", 3): 0.49,
                      ("dollar-euro", 4): 0.57}
