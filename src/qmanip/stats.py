"""Bootstrap confidence intervals over seeds: the one place qmanip computes them."""

from __future__ import annotations

import numpy as np

__all__ = ["RESAMPLES", "bootstrap_ci", "median_ci", "mean_ci", "fmt_steps", "fmt_range"]


#: Bootstrap resamples of every interval qmanip reports (the CLI's, the API's and the report's).
RESAMPLES = 1000


def bootstrap_ci(statistic, *samples, paired: bool = False, level: float = 0.95, resamples: int = RESAMPLES,
                 seed: int = 0) -> tuple:
    """``(value, low, high)``: ``statistic(*samples, axis=-1)`` and its percentile-bootstrap interval
    over seeds, by :func:`scipy.stats.bootstrap` (``numpy.random.default_rng(seed)``).

    Each sample has its seeds on axis 0; ``statistic`` receives them on the last axis. ``paired``:
    the samples come from the same seeds and are resampled together, so a method against itself
    gets an interval of exactly its value. With fewer than two seeds the interval is the value."""
    from scipy import stats

    data = tuple(np.moveaxis(np.asarray(x, dtype=np.float64), 0, -1) for x in samples)
    value = statistic(*data, axis=-1)
    if min(x.shape[-1] for x in data) < 2:
        return value, value, value
    with np.errstate(invalid="ignore", divide="ignore"):
        res = stats.bootstrap(data, statistic, n_resamples=resamples, vectorized=True, paired=paired,
                              confidence_level=level, method="percentile", rng=np.random.default_rng(seed))
    return value, res.confidence_interval.low, res.confidence_interval.high


def _median(x, axis=-1):
    return np.quantile(x, 0.5, axis=axis, method="inverted_cdf")


def median_ci(values, censored=None, level: float = 0.95, resamples: int = RESAMPLES, seed: int = 0):
    """Median and bootstrap interval (:func:`bootstrap_ci`) of ``values`` where ``censored``
    entries are "not reached" (+inf), so no statistic is ever averaged in at the budget:
    ``(median, low, high)``, ``inf`` where not reached. The median is the lower one of an even count
    (``inverted_cdf``), so it is always an observed value."""
    x = np.asarray(values, dtype=np.float64).copy()
    if censored is not None:
        x[np.asarray(censored, dtype=bool)] = np.inf
    med, lo, hi = bootstrap_ci(_median, x, level=level, resamples=resamples, seed=seed)
    return float(med), float(lo), float(hi)


def _mean(x, axis=-1):
    return x.mean(axis=axis)


def mean_ci(values, level: float = 0.95, resamples: int = RESAMPLES, seed: int = 0, axis: int = 0):
    """Mean and bootstrap interval of the mean along ``axis`` (seeds): ``(mean, low, high)``.
    Resampled means stay inside the values' range, so a bounded quantity (a fraction, a
    normalised score) gets a bounded interval."""
    x = np.moveaxis(np.asarray(values, dtype=np.float64), axis, 0)
    return bootstrap_ci(_mean, x, level=level, resamples=resamples, seed=seed)


def fmt_steps(x: float) -> str:
    """A step count, or "not reached" for ``inf``."""
    return "not reached" if not np.isfinite(x) else f"{x:,.0f}"


def fmt_range(lo: float, hi: float, fmt=fmt_steps) -> str:
    """``"lo to hi"`` (never a hyphen, which reads as a minus sign)."""
    return f"{fmt(lo)} to {fmt(hi)}"
