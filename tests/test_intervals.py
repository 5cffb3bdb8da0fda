import numpy as np
import pytest
from hypothesis import given, strategies as st
from scipy.optimize import linprog

import qmanip as qm
from qmanip import domains
from qmanip import kernels
from qmanip.cli import main
from qmanip.bounds.intervals import IntervalModel, count_intervals
from brute import brute_vi, optimal_actions, problems


@given(problems(), st.integers(0, 2**31), st.booleans())
def test_support_intervals_equal_the_papers_operators_exactly(p, seed, monotone):
    rng = np.random.default_rng(seed)
    ub0 = rng.normal(scale=5, size=(p.S, p.A)) + 10
    lb0 = ub0 - 20
    iv = IntervalModel.support(p)
    S, A, K = p.next_state.shape
    params = kernels.BoundParams(gamma=p.gamma, ub_shift=0.0, lb_shift=0.0, monotone=monotone)
    lite = kernels.lite_model(p.next_state, p.lite_model, p.target_reward, p.terminal)
    arrays = kernels.interval_arrays(p.next_state, iv.lo, iv.hi, iv.miss_hi, p.target_reward, p.terminal)
    a = kernels.bound_iterate(lite, params, ub0, lb0, tol=1e-10, max_sweeps=500, nchunks=1, trace=np.zeros(0))
    b = kernels.interval_iterate(arrays, params, ub0, lb0, tol=1e-10, max_sweeps=500, nchunks=1)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[2] == b[2]


@given(problems())
def test_exact_probabilities_converge_to_q_star(p):
    Q = brute_vi(p, p.target_reward)
    for method in ("iqm", "imqm"):
        b = qm.compute_bounds(p, method, intervals=IntervalModel.exact(p), tol=1e-12)
        slack = 2 * b.margin + p.gamma * b.residual / (1 - p.gamma) + 1e-9
        assert np.abs(b.ub - Q).max() <= slack and np.abs(b.lb - Q).max() <= slack
        pr = qm.prune(p, b)
        assert pr.zero_shot and pr.keep[optimal_actions(Q)].all()


@given(problems(), st.integers(0, 2**31), st.floats(0.0, 0.5))
def test_random_valid_intervals_are_sound(p, seed, scale):
    rng = np.random.default_rng(seed)
    reach = p.prob > 0
    lo = np.where(reach, np.maximum(p.prob - scale * rng.random(p.prob.shape), 0), 0.0)
    hi = np.where(reach, np.minimum(p.prob + scale * rng.random(p.prob.shape), 1), 0.0)
    iv = IntervalModel(lo, hi, np.zeros((p.S, p.A))).validate(p)
    assert iv.contains(p.prob).all()
    Q = brute_vi(p, p.target_reward)
    for method in ("iqm", "imqm"):
        b = qm.compute_bounds(p, method, intervals=iv)
        assert (b.ub >= Q - 1e-11).all() and (b.lb <= Q + 1e-11).all()
        assert qm.prune(p, b).keep[optimal_actions(Q)].all()
    # tighter than the support-only lite model
    plain = qm.mqm_bounds(p)
    b = qm.mqm_bounds(p, intervals=iv)
    assert (b.ub <= plain.ub + 1e-8).all() and (b.lb >= plain.lb - 1e-8).all()


@given(st.integers(1, 9), st.integers(0, 2**31))
def test_greedy_inner_problem_equals_linear_programming(n, seed):
    rng = np.random.default_rng(seed)
    vals = rng.normal(size=n)
    p = rng.dirichlet(np.ones(n))
    lo = np.maximum(p - rng.random(n) * 0.3, 0)
    hi = np.minimum(p + rng.random(n) * 0.3, 1)
    order = np.empty(n, dtype=np.int64)
    for best_first, sign in ((True, -1.0), (False, 1.0)):
        greedy = (lo * vals).sum() + kernels.greedy_mass(vals, hi - lo, order, n, 1 - lo.sum(), best_first)
        lp = linprog(sign * vals, A_eq=np.ones((1, n)), b_eq=[1.0], bounds=list(zip(lo, hi)), method="highs")
        assert lp.success
        assert abs(greedy - sign * lp.fun) < 1e-9


def _exact_mass(vals, width, rest, best_first):
    """The inner problem solved in exact rationals: the mass ``rest`` to the best values first,
    at most ``width`` each (the LP's optimum)."""
    from fractions import Fraction

    m, out = Fraction(rest), Fraction(0)
    for k in sorted(range(len(vals)), key=lambda k: vals[k], reverse=best_first):
        give = min(Fraction(width[k]), m)
        out += give * Fraction(vals[k])
        m -= give
    return out, m


@st.composite
def _inner_problems(draw):
    """Items of the interval inner problem with the awkward cases: ties, zero widths, one item,
    lengths around the vector widths (7-9, 15-17), widths summing to exactly the mass, values of
    one sign and large magnitudes."""
    n = draw(st.sampled_from([1, 2, 3, 4, 7, 8, 9, 10, 15, 16, 17]))
    seed = draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    scale = draw(st.sampled_from([1.0, 1e-3, 1e6]))
    kind = draw(st.sampled_from(["normal", "ties", "positive", "negative"]))
    vals = rng.normal(size=n) * scale
    if kind == "ties":
        vals = rng.integers(-2, 3, size=n) * scale * 0.5
    elif kind == "positive":
        vals = np.abs(vals) + scale
    elif kind == "negative":
        vals = -np.abs(vals) - scale
    width = rng.random(n) * draw(st.sampled_from([0.05, 0.3, 1.0]))
    width[rng.random(n) < 0.2] = 0.0
    total = float(width.sum())
    rest = draw(st.sampled_from(["inside", "all", "zero", "over"]))
    rest = {"inside": total * rng.random(), "all": total, "zero": 0.0, "over": total * 1.5 + 1e-3}[rest]
    return vals, width, min(rest, 1.0)


@given(_inner_problems())
def test_the_dual_inner_problem_is_the_exact_lp_within_its_rounding(case):
    """``interval_mass`` (the LP dual at its threshold) against the exact optimum in
    rationals, within the rounding its docstring states: ``3 (n + 2)`` roundings of the values'
    scale. Where the widths cannot hold the mass, the greedy decides: the remainder goes to the
    extreme value, so the upper bound stays above and the lower below."""
    vals, width, rest = case
    n = len(vals)
    size = kernels.mass_width(n)
    bu, bl, w = np.zeros(size), np.zeros(size), np.zeros(size)
    bu[:n], bl[:n], w[:n] = vals, vals, width
    work = (np.zeros(size), np.zeros(size), np.empty(n, dtype=np.int64))
    up, down = kernels.interval_mass((bu, bl, w), n, rest, float(width.sum()), (float(vals.max()), float(vals.min())), work)
    scale = max(float(np.abs(vals).max()), 1e-300)
    tol = 3 * (n + 2) * np.finfo(float).eps * scale
    for got, best_first in ((up, True), (down, False)):
        exact, left = _exact_mass(vals, width, rest, best_first)
        if left > 0:   # infeasible: the remainder to the extreme value
            exact += left * (max(vals) if best_first else min(vals))
        assert abs(got - float(exact)) <= tol, (got, float(exact), tol)
    assert np.array_equal(w[:n], width) and np.array_equal(bu[:n], vals)  # the items are left as they were


def test_count_intervals_cover_at_the_promised_rate():
    rng = np.random.default_rng(0)
    p = domains.make("dollar-euro", sbf=4, seed=1)
    delta = 0.2
    misses_support = misses_open = 0
    trials = 300
    live = ~p.terminal
    for _ in range(trials):
        n = rng.integers(1, 60, size=(p.S, p.A))
        counts = np.stack([[rng.multinomial(n[s, a], p.prob[s, a]) for a in range(p.A)] for s in range(p.S)])
        iv = count_intervals(p, counts, delta, support=p.lite_model)
        misses_support += not iv.contains(p.prob)[live].all()
        open_ = count_intervals(p, counts, delta)
        seen = counts > 0
        ok_seen = (~seen | ((p.prob >= open_.lo) & (p.prob <= open_.hi))).all(axis=2)
        unseen_mass = np.where(seen, 0.0, p.prob).sum(axis=2)
        ok = ok_seen & (unseen_mass <= open_.miss_hi + 1e-12)
        misses_open += not ok[live].all()
    assert misses_support / trials <= delta and misses_open / trials <= delta


def test_count_intervals_are_sound_bounds_with_high_probability():
    p = domains.make("autogen-linear", sbf=3, seed=2)
    Q = brute_vi(p, p.target_reward)
    rng = np.random.default_rng(1)
    counts = np.stack([[rng.multinomial(200, p.prob[s, a]) for a in range(p.A)] for s in range(p.S)])
    iv = count_intervals(p, counts, 0.05, support=p.lite_model)
    b = qm.qm_bounds(p, intervals=iv)
    assert (b.ub >= Q - 1e-9).all() and (b.lb <= Q + 1e-9).all()
    assert qm.prune(p, b).pruned_fraction > qm.prune(p, qm.qm_bounds(p)).pruned_fraction


def test_interval_model_validation():
    p = domains.make("dollar-euro", sbf=2, seed=0)
    iv = IntervalModel.widened(p, 0.1)
    with pytest.raises(qm.ProblemError, match=r"intervals.lo\[.*\]: above hi"):
        IntervalModel(iv.hi + 0.01, iv.hi, iv.miss_hi).validate(p)
    with pytest.raises(qm.ProblemError, match="sums to"):
        IntervalModel(iv.lo * 0.5, iv.lo * 0.5, iv.miss_hi).validate(p)
    with pytest.raises(qm.ProblemError, match="intervals.hi.*above 1"):
        IntervalModel(iv.lo, iv.hi + 1, iv.miss_hi).validate(p)
    with pytest.raises(ValueError, match="needs intervals"):
        qm.compute_bounds(p, "imqm")
    with pytest.raises(ValueError, match="width"):
        IntervalModel.widened(p, -1)


def test_cli_interval_bounds(tmp_path, capsys):
    f = domains.make("race-track", sbf=5, seed=0).save(tmp_path / "rt.npz")
    assert main(["bounds", str(f), "--method", "imqm", "--width", "0.05", "--json"]) == 0
    import json
    wide = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert main(["bounds", str(f), "--method", "mqm", "--json"]) == 0
    plain = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert wide["method"] == "imqm" and wide["pruned_fraction"] > plain["pruned_fraction"]
    assert main(["bounds", str(f), "--method", "mqm", "--width", "0.1"]) == 2
