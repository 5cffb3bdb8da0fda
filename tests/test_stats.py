"""The across-task statistics (Agarwal et al. 2021) against brute-force definitions, and their
stratified bootstrap."""

import itertools

import numpy as np
import pytest
from hypothesis import given, strategies as st
from scipy import stats as sps

from qmanip.learning import stats


def _tasks(draw, n_tasks, runs):
    vals = st.sampled_from([0.0, 0.25, 0.5, 0.75, 1.0, -0.3, 0.9999])  # ties on purpose
    return [np.array(draw(st.lists(vals, min_size=runs, max_size=runs))) for _ in range(n_tasks)]


@st.composite
def task_sets(draw):
    T = draw(st.integers(1, 5))
    runs = draw(st.integers(1, 6))
    return _tasks(draw, T, runs), _tasks(draw, T, draw(st.integers(1, 6)))


@given(case=task_sets())
def test_iqm_is_the_mean_of_the_middle_half(case):
    x, _ = case
    pooled = np.sort(np.concatenate(x))
    n = pooled.size
    cut = int(0.25 * n)  # scipy's trim_mean cuts floor(0.25 n) from each end
    assert stats.iqm(*x) == pytest.approx(pooled[cut:n - cut].mean(), rel=1e-12, abs=1e-15)


@given(case=task_sets())
def test_probability_of_improvement_counts_pairs_ties_half(case):
    x, y = case
    per = []
    for a, b in zip(x, y):
        wins = sum(1.0 if p > q else 0.5 if p == q else 0.0 for p, q in itertools.product(a, b))
        per.append(wins / (a.size * b.size))
        u = sps.mannwhitneyu(a, b, alternative="greater").statistic if not np.array_equal(a, b) else 0.5 * a.size * b.size
        assert per[-1] == pytest.approx(u / (a.size * b.size))
    assert stats.probability_of_improvement(x, y) == pytest.approx(np.mean(per), rel=1e-12)


@given(case=task_sets())
def test_the_profile_averages_the_share_above_each_threshold_over_tasks(case):
    x, _ = case
    taus = np.array([-1.0, 0.0, 0.5, 0.9999, 1.0])
    want = [np.mean([np.mean([v > t for v in task]) for task in x]) for t in taus]
    np.testing.assert_allclose(stats.score_profile(taus, *x), want, rtol=1e-12)


def test_the_bootstrap_is_stratified_by_task():
    """Each task's runs are resampled on their own: a task of one repeated value keeps it in every
    resample, so tasks of constants give a degenerate interval, and the interval holds the point."""
    const = [np.full(8, 0.3), np.full(8, 0.7)]
    v, lo, hi = stats.iqm_ci(const)
    assert v == lo == hi == pytest.approx(0.5)
    rng = np.random.default_rng(1)
    x = [rng.random(10) for _ in range(6)]
    y = [rng.random(10) * 0.5 for _ in range(6)]
    v, lo, hi = stats.improvement_ci(x, y)
    assert lo <= v <= hi and lo > 0.5
    v, lo, hi = stats.profile_ci(np.linspace(0, 1, 6), x)
    assert (lo <= v + 1e-12).all() and (v <= hi + 1e-12).all() and v[0] == 1.0
    with pytest.raises(ValueError, match="tasks"):
        stats.improvement_ci(x, y[:2])
