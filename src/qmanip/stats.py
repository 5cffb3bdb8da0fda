"""Student-t confidence intervals over seeds (scipy)."""

from __future__ import annotations

import numpy as np
from scipy import stats

__all__ = ["t_interval"]


def t_interval(x, level: float = 0.95) -> tuple[float, float]:
    """Student-t interval of the mean of ``x`` (``(mean, mean)`` for fewer than two values
    or no spread)."""
    x = np.asarray(x, dtype=np.float64)
    m = float(x.mean())
    sd = float(x.std(ddof=1)) if x.size > 1 else 0.0
    if sd == 0.0:
        return m, m
    half = float(stats.t.ppf(0.5 + level / 2, x.size - 1)) * sd / np.sqrt(x.size)
    return m - half, m + half
