"""Numbers published with the paper, for side-by-side tables (data only)."""

from __future__ import annotations

__all__ = ["RUNTIME_SECONDS"]

#: The paper's bound-computation times in seconds (Table 'running1'), at each domain's smallest,
#: middle and largest SBF of the ``runtime`` spec; keyed by (domain, variant).
RUNTIME_SECONDS = {
    ("dollar-euro", ""): (0.05, 0.04, 0.03),
    ("race-track", ""): (0.13, 0.12, 0.15),
    ("frozen-lake", ""): (0.04, 0.04, 0.04),
    ("autogen-linear", ""): (0.11, 0.11, 0.12),
    ("autogen-cubic", ""): (0.23, 1.2, 0.42),
    ("autogen-linear", "noise=0.01"): (0.12, 0.12, 0.13),
}
