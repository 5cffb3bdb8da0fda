"""Student-t confidence intervals over seeds (scipy): the one place qmanip computes them."""

from __future__ import annotations

import numpy as np
from scipy import stats

__all__ = ["t_band", "t_interval", "median_ci", "mean_ci", "fmt_steps", "fmt_range"]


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


def _resample_index(n: int, resamples: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, n, size=(resamples, n))


def median_ci(values, censored=None, level: float = 0.95, resamples: int = 2000, seed: int = 0):
    """Median and percentile-bootstrap interval of ``values`` where ``censored`` entries are
    "not reached" (+inf), so no statistic is ever averaged in at the budget: ``(median, low,
    high)``, each a data value or ``inf`` (``numpy.random.default_rng(seed)``). The median is
    the lower one of an even count (``inverted_cdf``), so it is always an observed value."""
    x = np.asarray(values, dtype=np.float64).copy()
    if censored is not None:
        x[np.asarray(censored, dtype=bool)] = np.inf
    med = float(np.quantile(x, 0.5, method="inverted_cdf"))
    if x.size < 2:
        return med, med, med
    boot = np.quantile(x[_resample_index(x.size, resamples, seed)], 0.5, axis=1, method="inverted_cdf")
    lo, hi = np.quantile(boot, [(1 - level) / 2, (1 + level) / 2], method="inverted_cdf")
    return med, float(lo), float(hi)


def mean_ci(values, level: float = 0.95, resamples: int = 2000, seed: int = 0, axis: int = 0):
    """Mean and percentile-bootstrap interval of the mean along ``axis`` (seeds): ``(mean, low,
    high)``. Resampled means stay inside the values' range, so a bounded quantity (a fraction,
    a normalised score) gets a bounded interval."""
    x = np.moveaxis(np.asarray(values, dtype=np.float64), axis, 0)
    n = x.shape[0]
    m = x.mean(axis=0)
    if n < 2:
        return m, m, m
    w = np.random.default_rng(seed).multinomial(n, np.full(n, 1.0 / n), size=resamples) / n
    boot = np.tensordot(w, x, axes=(1, 0))
    lo, hi = np.quantile(boot, [(1 - level) / 2, (1 + level) / 2], axis=0)
    return m, lo, hi


def fmt_steps(x: float) -> str:
    """A step count, or "not reached" for ``inf``."""
    return "not reached" if not np.isfinite(x) else f"{x:,.0f}"


def fmt_range(lo: float, hi: float, fmt=fmt_steps) -> str:
    """``"lo to hi"`` (never a hyphen, which reads as a minus sign)."""
    return f"{fmt(lo)} to {fmt(hi)}"
