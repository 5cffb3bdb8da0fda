"""Student-t confidence intervals over seeds (scipy): the one place qmanip computes them."""

from __future__ import annotations

import numpy as np
from scipy import stats

__all__ = ["t_band", "t_interval"]


def t_band(values, level: float = 0.95, axis: int = 0):
    """Mean and Student-t interval of the mean along ``axis`` (seeds): ``(mean, low, high)``.
    With fewer than two values the interval is the mean itself."""
    values = np.asarray(values, dtype=np.float64)
    m = values.mean(axis=axis)
    n = values.shape[axis]
    if n < 2:
        return m, m, m
    half = float(stats.t.ppf(0.5 + level / 2, n - 1)) * values.std(axis=axis, ddof=1) / np.sqrt(n)
    return m, m - half, m + half


def t_interval(x, level: float = 0.95) -> tuple[float, float]:
    """Student-t interval of the mean of ``x`` (``(mean, mean)`` for fewer than two values
    or no spread)."""
    _, lo, hi = t_band(np.ravel(x), level)
    return float(lo), float(hi)
