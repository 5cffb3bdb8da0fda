"""The interval models' contracts, exactly: every validation message (field, index, what is wrong),
the constructors' names, and count_intervals at its edges (one observation, untried pairs, slots
never hit, all hits on one slot, the unseen mass). Written against the survivors of a mutation run
(CONTRIBUTING.md, "Mutation testing"): each case pins a behaviour the property tests left free."""

import numpy as np
import pytest
from scipy import stats

import qmanip as qm
from qmanip.errors import ProblemError
from qmanip.bounds.intervals import IntervalModel, count_intervals


def _problem(K=2, terminal_last=True):
    """Three states, one action, two slots; the last state terminal."""
    nxt = np.array([[[1, 2]], [[2, 0]], [[2, 2]]])
    prob = np.array([[[0.5, 0.5]], [[0.25, 0.75]], [[1.0, 0.0]]])
    rew = np.array([[[[1.0, -2.0]], [[3.0, 0.5]], [[0.0, 0.0]]]])
    term = np.array([False, False, terminal_last])
    return qm.Problem(nxt, prob, rew, term, np.array([1.0, 0.0, 0.0]), 0.9)


def _model(p, **change):
    lo = np.zeros(p.next_state.shape)
    hi = np.ones(p.next_state.shape)
    kw = dict(lo=lo, hi=hi, miss_hi=np.zeros(p.next_state.shape[:2]))
    kw.update(change)
    return IntervalModel(**kw)


def test_the_constructors_name_their_models():
    p = _problem()
    assert IntervalModel.exact(p).name == "exact"
    assert IntervalModel.support(p).name == "support"
    assert IntervalModel.widened(p, 0.05).name == "width 0.05"
    assert count_intervals(p, np.ones(p.next_state.shape, int)).name == "counts, failure_prob 0.05"
    s = IntervalModel.support(p, lite_model=np.ones(p.next_state.shape, bool))
    assert s.hi.dtype == np.float64 and (s.hi == 1.0).all()      # the given lite model, not the problem's
    np.testing.assert_array_equal(IntervalModel.support(p).hi, p.lite_model.astype(float))


@pytest.mark.parametrize("change, says", [
    (dict(lo=np.zeros((3, 1, 3))), r"intervals\.lo: expected float64 array of shape \(3, 1, 2\)"),
    (dict(lo=np.zeros((3, 1, 2), np.float32)), r"intervals\.lo: expected float64 array of shape \(3, 1, 2\)"),
    (dict(hi=[[[1.0, 1.0]]] * 3), r"intervals\.hi: expected float64 array of shape"),
    (dict(hi=np.where(np.arange(6).reshape(3, 1, 2) == 3, np.nan, 1.0)), r"intervals\.hi\[1, 0, 1\]: not finite"),
    (dict(miss_hi=np.zeros((3, 2))), r"intervals\.miss_hi: expected shape \(3, 1\), got \(3, 2\)"),
    (dict(lo=np.where(np.arange(6).reshape(3, 1, 2) == 2, -0.1, 0.0)), r"intervals\.lo\[1, 0, 0\]: below 0"),
    (dict(hi=np.where(np.arange(6).reshape(3, 1, 2) == 1, 1.5, 1.0)), r"intervals\.hi\[0, 0, 1\]: above 1"),
    (dict(lo=np.full((3, 1, 2), 0.6), hi=np.full((3, 1, 2), 0.5)), r"intervals\.lo\[0, 0, 0\]: above hi"),
    (dict(miss_hi=np.array([[0.0], [1.5], [0.0]])), r"intervals\.miss_hi\[1, 0\]: not in \[0, 1\]"),
    (dict(miss_hi=np.array([[0.0], [-0.5], [0.0]])), r"intervals\.miss_hi\[1, 0\]: not in \[0, 1\]"),
    (dict(lo=np.full((3, 1, 2), 0.6)), r"intervals\.lo\[0, 0\]: sums to 1\.2 > 1"),
    (dict(hi=np.full((3, 1, 2), 0.3)), r"intervals\.hi\[0, 0\]: sums to 0\.6 < 1"),
    (dict(r_lo=1.0, r_hi=0.0), r"intervals\.r_lo/r_hi: expected finite r_lo <= r_hi, got 1\.0, 0\.0"),
    (dict(r_lo=float("nan")), r"intervals\.r_lo/r_hi: expected finite"),
])
def test_every_validation_message_names_the_field_and_index(change, says):
    with pytest.raises(ProblemError, match=says):
        _model(_problem(), **change).validate(_problem())


def test_validation_accepts_the_edges():
    p = _problem()
    # miss_hi of exactly 0 and 1, sums of exactly 1 on both sides, a terminal row that sums to nothing
    hi = np.array([[[0.5, 0.5]], [[0.0, 0.0]], [[0.0, 0.0]]])
    m = _model(p, lo=hi.copy(), hi=hi, miss_hi=np.array([[0.0], [1.0], [0.0]]))
    assert m.validate(p) is m
    # a terminal row may break the sums (it is never backed up)
    _model(p, lo=np.array([[[0.0, 0.0]], [[0.0, 0.0]], [[0.9, 0.9]]]), hi=np.full((3, 1, 2), 0.9)).validate(p)


@pytest.mark.parametrize("delta, ok", [(0.0, False), (1.0, False), (1.5, False), (-0.1, False), (1e-9, True),
                                       (0.999, True)])
def test_count_intervals_checks_delta(delta, ok):
    p = _problem()
    c = np.ones(p.next_state.shape, int)
    if ok:
        count_intervals(p, c, delta)
    else:
        with pytest.raises(ValueError, match=rf"failure_prob: expected a number in \(0, 1\), got {delta!r}"):
            count_intervals(p, c, delta)


def test_count_intervals_checks_counts():
    p = _problem()
    with pytest.raises(ValueError, match=r"counts: expected shape \(3, 1, 2\), got \(3, 1\)"):
        count_intervals(p, np.ones((3, 1), int))
    with pytest.raises(ValueError, match="^counts: negative entries$"):
        count_intervals(p, -np.ones((3, 1, 2), int))
    support = p.lite_model.copy()
    c = np.zeros((3, 1, 2), int)
    c[2, 0, 1] = 1   # one count on a slot outside the support
    with pytest.raises(ValueError, match="^counts: transitions counted outside the given support$"):
        count_intervals(p, c, support=support)


def _cp(k, n, alpha):
    """The exact two-sided Clopper-Pearson interval at level 1 - alpha (scipy's binomtest)."""
    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence_level=1 - alpha, method="exact")
    return ci.low, ci.high


def test_count_intervals_at_their_edges():
    p = _problem()
    c = np.zeros((3, 1, 2), int)
    c[0, 0] = [3, 0]      # every hit on one slot: [CP low, 1] there, the other slot unseen
    c[1, 0] = [0, 0]      # never tried: unseen mass 1
    m = count_intervals(p, c, 0.1)
    M = 1 + 1             # one observed slot plus one unseen mass for the one tried pair
    alpha = 0.1 / M
    lo, hi = _cp(3, 3, alpha)
    assert m.lo[0, 0, 0] == pytest.approx(lo, rel=1e-9) and m.hi[0, 0, 0] == 1.0 == pytest.approx(hi)
    assert m.lo[0, 0, 1] == 0.0 == m.hi[0, 0, 1]           # not observed, not seen
    assert m.miss_hi[0, 0] == pytest.approx(1 - alpha ** (1 / 3), rel=1e-12)
    assert m.miss_hi[1, 0] == 1.0 and (m.hi[1, 0] == 0).all()
    assert (m.r_lo, m.r_hi) == (1.0, 1.0)                  # the one known slot's reward
    # given rewards and bounds are used as given
    r = np.full((3, 1, 2), 7.0)
    assert (count_intervals(p, c, 0.1, rewards=r).r_lo, count_intervals(p, c, 0.1, rewards=r).r_hi) == (7.0, 7.0)
    assert count_intervals(p, c, 0.1, reward_bounds=(-1.0, 2.0)).r_hi == 2.0
    # nothing counted at all: M is still 1, every pair untried
    z = count_intervals(p, np.zeros((3, 1, 2), int))
    assert (z.miss_hi[~p.terminal] == 1.0).all() and (z.r_lo, z.r_hi) == (0.0, 0.0)


def test_count_intervals_on_a_given_support():
    p = _problem()
    c = np.zeros((3, 1, 2), int)
    c[0, 0] = [2, 1]      # both support slots hit
    c[1, 0] = [0, 4]      # one support slot never hit
    m = count_intervals(p, c, 0.2, support=p.lite_model)
    M = 4                 # every support slot of a tried pair
    alpha = 0.2 / M
    for (s, k), (hits, n) in {(0, 0): (2, 3), (0, 1): (1, 3), (1, 0): (0, 4), (1, 1): (4, 4)}.items():
        lo, hi = _cp(hits, n, alpha)
        assert m.lo[s, 0, k] == pytest.approx(lo, rel=1e-9, abs=1e-15)
        assert m.hi[s, 0, k] == pytest.approx(hi, rel=1e-9)
    assert (m.miss_hi == 0).all()
    # an untried pair of the support gets [0, 1] on its slots
    c[1, 0] = 0
    u = count_intervals(p, c, 0.2, support=p.lite_model)
    assert (u.lo[1, 0] == 0).all() and (u.hi[1, 0] == 1).all()


def test_count_intervals_take_any_truthy_support():
    """``support`` as integers (0/1 or 0/2) is the same lite model as its booleans."""
    p = _problem()
    c = np.zeros((3, 1, 2), int)
    c[0, 0] = [2, 1]
    c[1, 0] = [0, 4]
    want = count_intervals(p, c, 0.2, support=p.lite_model)
    for ints in (p.lite_model.astype(int), 2 * p.lite_model.astype(int)):
        got = count_intervals(p, c, 0.2, support=ints)
        for name in ("lo", "hi", "miss_hi"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
