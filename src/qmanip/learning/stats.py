"""Bootstrap confidence intervals over seeds: the one place qmanip computes them."""

from __future__ import annotations

import numpy as np

__all__ = ["RESAMPLES", "bootstrap_ci", "median_ci", "mean_ci", "fmt_steps", "fmt_range", "iqm",
           "probability_of_improvement", "score_profile", "iqm_ci", "improvement_ci", "profile_ci"]


#: Bootstrap resamples of every interval qmanip reports (the CLI's, the API's and the report's).
RESAMPLES = 1000


def bootstrap_ci(statistic, *samples, paired: bool = False, means: bool = False, level: float = 0.95,
                 resamples: int = RESAMPLES, seed: int = 0) -> tuple:
    """``(value, low, high)``: a statistic of ``samples`` and its percentile-bootstrap interval over
    seeds, by :func:`scipy.stats.bootstrap` (``numpy.random.default_rng(seed)``) resampling each
    sample's seeds (axis 0).

    ``means=False``: ``statistic(*values)`` of 1-D samples, each resampled ``(..., n)``.
    ``means=True``: ``statistic(*means)`` of the samples' means over seeds, each ``(..., *rest)``
    (curves ``(seeds, E)`` stay cheap: a resample's mean is a weighted sum, never a gathered copy).
    ``paired``: the samples come from the same seeds and are resampled together, so a method
    against itself gets an interval of exactly its value. With fewer than two seeds the interval is
    the value."""
    from scipy import stats

    xs = [np.asarray(x, dtype=np.float64) for x in samples]
    ns = [x.shape[0] for x in xs]
    if paired and len(set(ns)) != 1:
        raise ValueError(f"paired: samples of {ns} seeds; paired samples share their seeds")

    def of(*idx, axis=-1):
        # idx: (..., n) resampled seed indices of each sample (the first for all when paired); the
        # result keeps the statistic's own shape first and the resamples last, as scipy reads it
        lead = idx[0].ndim - 1
        return np.moveaxis(_of(idx), tuple(range(lead)), tuple(range(-lead, 0))) if lead else _of(idx)

    def _of(idx):
        picks = idx * len(xs) if paired else idx
        if not means:
            return statistic(*(x[i] for x, i in zip(xs, picks)))
        out = []
        for x, i in zip(xs, picks):
            n = x.shape[0]
            w = (i[..., None] == np.arange(n)).sum(axis=-2) / i.shape[-1]   # (..., n) resampling weights
            out.append(np.tensordot(w, x, axes=(-1, 0)))
        return statistic(*out)

    full = [np.arange(n) for n in ns]
    value = of(*(full[:1] if paired else full))
    if min(ns) < 2:
        return value, value, value
    data = tuple(full[:1] if paired else full)
    with np.errstate(invalid="ignore", divide="ignore"):
        res = stats.bootstrap(data, of, n_resamples=resamples, vectorized=True, paired=False, axis=-1,
                              confidence_level=level, method="percentile", rng=np.random.default_rng(seed))
    return value, res.confidence_interval.low, res.confidence_interval.high


# ---- across tasks: the statistics of Agarwal et al. (2021), "Deep RL at the Edge of the Statistical
# Precipice" (the rliable library's definitions), over tasks = settings, runs = seeds ---------------
def iqm(*tasks: np.ndarray) -> np.ndarray:
    """Interquartile mean of every run of every task pooled (the mean of the middle 50%, a 25%
    trimmed mean), along the last axis of each ``(..., runs)`` task."""
    from scipy import stats

    return stats.trim_mean(np.concatenate(tasks, axis=-1), 0.25, axis=-1)


def probability_of_improvement(x: list, y: list) -> np.ndarray:
    """``P(X > Y)`` averaged over tasks: per task the share of run pairs where X scores above Y, ties
    counting one half (the Mann-Whitney U over ``n_x n_y``). ``x``, ``y``: per task ``(..., runs)``."""
    per = [((a[..., :, None] > b[..., None, :]) + 0.5 * (a[..., :, None] == b[..., None, :])).mean(axis=(-2, -1))
           for a, b in zip(x, y)]
    return np.mean(per, axis=0)


def score_profile(taus: np.ndarray, *tasks: np.ndarray) -> np.ndarray:
    """The performance profile: for each threshold ``tau``, the share of runs scoring above it, per
    task and then averaged over tasks (so every task weighs the same); ``(..., len(taus))``."""
    taus = np.asarray(taus, dtype=np.float64)
    return np.mean([(t[..., :, None] > taus).mean(axis=-2) for t in tasks], axis=0)


def iqm_ci(tasks: list, level: float = 0.95, resamples: int = RESAMPLES, seed: int = 0) -> tuple:
    """:func:`iqm` with a stratified bootstrap interval (each task's runs resampled on their own)."""
    return bootstrap_ci(iqm, *tasks, level=level, resamples=resamples, seed=seed)


def improvement_ci(x: list, y: list, level: float = 0.95, resamples: int = RESAMPLES, seed: int = 0) -> tuple:
    """:func:`probability_of_improvement` with a stratified bootstrap interval (every task of both
    methods resampled on its own)."""
    T = len(x)
    if len(y) != T:
        raise ValueError(f"x, y: {T} and {len(y)} tasks; the probability of improvement pairs them")
    return bootstrap_ci(lambda *t: probability_of_improvement(t[:T], t[T:]), *x, *y, level=level,
                        resamples=resamples, seed=seed)


def profile_ci(taus: np.ndarray, tasks: list, level: float = 0.95, resamples: int = RESAMPLES,
               seed: int = 0) -> tuple:
    """:func:`score_profile` with a stratified bootstrap band, each ``(len(taus),)``."""
    return bootstrap_ci(lambda *t: score_profile(taus, *t), *tasks, level=level, resamples=resamples, seed=seed)


def _median(x):
    return np.quantile(x, 0.5, axis=-1, method="inverted_cdf")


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


def _identity(x):
    return x


def mean_ci(values, level: float = 0.95, resamples: int = RESAMPLES, seed: int = 0, axis: int = 0):
    """Mean and bootstrap interval of the mean along ``axis`` (seeds): ``(mean, low, high)``.
    Resampled means stay inside the values' range, so a bounded quantity (a fraction, a
    normalised score) gets a bounded interval."""
    x = np.moveaxis(np.asarray(values, dtype=np.float64), axis, 0)
    return bootstrap_ci(_identity, x, means=True, level=level, resamples=resamples, seed=seed)


def fmt_steps(x: float) -> str:
    """A step count, or "not reached" for ``inf``."""
    return "not reached" if not np.isfinite(x) else f"{x:,.0f}"


def fmt_range(lo: float, hi: float, fmt=fmt_steps) -> str:
    """``"lo to hi"`` (never a hyphen, which reads as a minus sign)."""
    return f"{fmt(lo)} to {fmt(hi)}"
