import numpy as np

import qmanip.kernels.loops
import pytest
from hypothesis import given, settings, strategies as st

import qmanip as qm
from brute import brute_vi, linear_solve, make_problem, problems


@given(problems())
def test_value_iteration_matches_dense_and_linear_solve(p):
    R = p.target_reward
    sol = qm.value_iteration(p)
    ref = brute_vi(p, R)
    assert sol.error > 0
    assert np.abs(sol.q - ref).max() <= sol.error + 1e-12
    # the greedy policy's linear solve reproduces Q* (policy from the brute-force Q*)
    lin = linear_solve(p, R, np.argmax(ref, axis=1))
    assert np.abs(sol.q - lin).max() <= sol.error + 1e-9


@given(problems())
def test_q_mu_is_minus_q_star_of_minus_r(p):
    R = p.source_rewards[0]
    mu = qm.q_mu(p, R)
    assert np.abs(mu.q - brute_vi(p, R, mode="min")).max() <= mu.error + 1e-12
    neg = qm.value_iteration(p, -R)
    np.testing.assert_array_equal(mu.q, -neg.q)


@given(problems(), st.integers(0, 2**31))
def test_policy_evaluation_linear_and_iterative(p, seed):
    rng = np.random.default_rng(seed)
    pol = rng.integers(0, p.A, size=p.S)
    R = p.target_reward
    ref = linear_solve(p, R, pol)
    lin = qm.evaluate_policy(p, pol, method="linear")
    it = qm.evaluate_policy(p, pol, method="iterative")
    assert np.abs(lin.q - ref).max() <= 1e-9
    assert np.abs(it.q - ref).max() <= it.error + 1e-12
    # a stochastic policy equals the mixture of linear solves only through its own equations
    w = rng.dirichlet(np.ones(p.A), size=p.S)
    a = qm.evaluate_policy(p, w, method="linear").q
    b = qm.evaluate_policy(p, w, method="iterative")
    assert np.abs(a - b.q).max() <= b.error + 1e-9


def test_source_variants_shapes_and_abs():
    p = make_problem(np.random.default_rng(3), 6, 3, 2, 2, 0.9, 1)
    v = qm.source_variants(p, absolute=True)
    assert v.q_star.shape == v.q_mu.shape == v.q_abs.shape == (2, 6, 3)
    assert (v.q_star >= v.q_mu - 1e-9).all()
    assert (v.q_abs >= np.abs(v.q_star) - 1e-9).all()


def test_error_bound_is_honest_when_stopped_early():
    p = make_problem(np.random.default_rng(5), 7, 3, 3, 1, 0.95, 1)
    ref = brute_vi(p, p.target_reward)
    for sweeps in (1, 3, 10, 40):
        sol = qm.value_iteration(p, max_sweeps=sweeps)
        assert sol.sweeps == sweeps
        assert np.abs(sol.q - ref).max() <= sol.error


def test_bad_arguments():
    p = make_problem(np.random.default_rng(0), 4, 2, 2, 1, 0.9, 1)
    with pytest.raises(ValueError, match="reward"):
        qm.value_iteration(p, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="tol"):
        qm.value_iteration(p, tol=0)
    with pytest.raises(ValueError, match="policy"):
        qm.evaluate_policy(p, np.full(4, 7))
    with pytest.raises(ValueError, match="method"):
        qm.evaluate_policy(p, np.zeros(4, int), method="magic")


def test_progress_callbacks_change_nothing_and_report_every_stage(monkeypatch):
    monkeypatch.setattr(qmanip.kernels.loops, "PROGRESS_SLOTS", 50)  # a report every sweep or two
    p = make_problem(np.random.default_rng(11), 20, 3, 3, 2, 0.9, 2)
    calls = []

    def progress(stage, sweeps, change):
        calls.append((stage, sweeps, change))

    a = qm.value_iteration(p)
    b = qm.value_iteration(p, progress=progress)
    np.testing.assert_array_equal(a.q, b.q)
    assert (a.sweeps, a.error) == (b.sweeps, b.error)
    stages = [c[0] for c in calls]
    assert set(stages) == {"value iteration"} and calls[-1][1] == b.sweeps
    assert [c[1] for c in calls] == sorted(c[1] for c in calls)

    calls.clear()
    plain, shown = qm.mqm_bounds(p, trace=True), qm.mqm_bounds(p, trace=True, progress=progress)
    np.testing.assert_array_equal(plain.ub, shown.ub)
    np.testing.assert_array_equal(plain.lb, shown.lb)
    np.testing.assert_array_equal(plain.trace, shown.trace)
    assert plain.iterations == shown.iterations and plain.margin == shown.margin
    stages = list(dict.fromkeys(c[0] for c in calls))
    assert stages == ["2 sources: Q* and Q^mu", "M-Q-M"]
    assert calls[-1] == ("M-Q-M", shown.iterations, shown.residual)
    calls.clear()
    q = qm.qm_bounds(p, progress=progress)
    np.testing.assert_array_equal(q.ub, qm.qm_bounds(p).ub)
    assert {c[0] for c in calls} == {"Q-M"} and len(calls) > 1


def test_linear_policy_evaluation_refuses_a_dense_system_too_large():
    p = qm.domains.make("random", S=30_000, A=2, K=2, seed=0)
    with pytest.raises(ValueError, match="method: 'linear' builds a dense 30000 x 30000 system"):
        qm.evaluate_policy(p, np.zeros(p.S, dtype=np.int64), method="linear")
    sol = qm.evaluate_policy(p, np.zeros(p.S, dtype=np.int64))  # auto: iterative
    assert sol.sweeps > 0


@given(p=problems())
def test_modified_policy_iteration_meets_value_iteration(p):
    """The sources' solver (modified policy iteration) against plain value iteration (``evals=0``) and
    the dense reference: both within their proven errors of Q*, and M-Q-M keeps the same actions."""
    from qmanip import kernels

    m = kernels.source_model(p.next_state, p.prob, p.source_rewards, p.terminal)
    exact = [(brute_vi(p, R), brute_vi(p, -R)) for R in p.source_rewards]
    live = ~p.terminal
    for evals in (0, None, 1):
        q, _, changes = kernels.pm_iterate(m, p.gamma, 1e-11, 10**6, 1, evals=evals)
        g = p.gamma
        err = g * changes / (1 - g) + 1e-9 * (1 + np.abs(q).max())
        for i, (star, mu) in enumerate(exact):
            assert np.abs(q[2 * i] - star)[live].max() <= err[2 * i]
            assert np.abs(q[2 * i + 1] - mu)[live].max() <= err[2 * i + 1]


@settings(max_examples=60, deadline=None)
@given(p=problems())
def test_mqm_keeps_what_it_kept_with_value_iteration(p):
    import qmanip.kernels as k

    now = qm.prune(p, qm.mqm_bounds(p, stop="tolerance", tol=1e-12)).keep
    saved = k.mpi_evals
    k.mpi_evals = lambda A: 0
    try:
        before = qm.prune(p, qm.mqm_bounds(p, stop="tolerance", tol=1e-12)).keep
    finally:
        k.mpi_evals = saved
    assert np.array_equal(now, before)


def test_the_sources_do_not_depend_on_the_thread_count():
    import numba

    from qmanip import domains
    from qmanip import kernels

    p = domains.make("random", S=3000, seed=2)
    m = kernels.source_model(p.next_state, p.prob, p.source_rewards, p.terminal)
    nch = kernels.chunks_for(p.S, p.A, p.K)
    assert nch > 1
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = kernels.pm_iterate(m, p.gamma, 1e-10, 10**6, nch)
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        two = kernels.pm_iterate(m, p.gamma, 1e-10, 10**6, nch)
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(one[0], two[0])
    assert one[1] == two[1] and np.array_equal(one[2], two[2])


@pytest.mark.parametrize("gamma", [0.9, 0.98, 0.99, 0.995])
def test_the_extrapolating_evaluation_never_costs_more_full_sweeps_than_value_iteration(gamma):
    """Near a discount of 1 the evaluation's Aitken shift (on up to
    :data:`qmanip.kernels.EXTRAPOLATE_MAX_GAMMA`, its rate capped at
    :data:`~qmanip.kernels.EXTRAPOLATE_RATE`) must not stall modified policy iteration: it takes
    at most value iteration's full sweeps, and the two agree within their proven errors. Where
    the shift is on it is what makes the evaluation fast here: at 0.99, 11 full sweeps against
    178-1,857 for value iteration (0.9-0.99), and 103 at 0.995 where it is off."""
    from qmanip import domains
    from qmanip import kernels

    p = domains.make("random", S=1500, gamma=gamma, seed=4)
    m = kernels.source_model(p.next_state, p.prob, p.source_rewards, p.terminal)
    tol = 1e-8
    q_mpi, n_mpi, r_mpi = kernels.pm_iterate(m, gamma, tol, 10**6, 1)
    q_vi, n_vi, r_vi = kernels.pm_iterate(m, gamma, tol, 10**6, 1, evals=0)
    assert n_mpi <= n_vi
    if gamma <= kernels.EXTRAPOLATE_MAX_GAMMA:
        assert n_mpi <= 20, n_mpi
    assert max(r_mpi.max(), r_vi.max()) <= tol
    err = gamma * (r_mpi + r_vi) / (1 - gamma) + 1e-9 * (1 + np.abs(q_vi).max())
    live = ~p.terminal
    for c in range(q_vi.shape[0]):
        assert np.abs(q_mpi[c] - q_vi[c])[live].max() <= err[c]


def test_a_tolerance_below_the_rounding_floor_stops_there_with_an_honest_error():
    """tol = 1e-14 on values near 1-100 is below what float64 sums reach: modified policy
    iteration stops at the floor (:data:`qmanip.kernels.FLOOR_STALLS`) instead of running to the
    sweep cap (before, 32 of 300 such problems did), and its residual still proves the error."""
    from qmanip import kernels

    for seed in range(60):
        rng = np.random.default_rng(seed)
        S, A, K = (int(rng.integers(1, n)) for n in (8, 5, 4))
        g = float(rng.choice([0.5, 0.9, 0.95, 0.99]))
        p = make_problem(rng, S, A, K, 2, g, int(rng.integers(0, S)), deterministic=bool(rng.integers(0, 2)))
        m = kernels.source_model(p.next_state, p.prob, p.source_rewards, p.terminal)
        q, sweeps, res = kernels.pm_iterate(m, g, 1e-14, 10**5, 1)
        assert sweeps < 5000, (seed, sweeps)
        live = ~p.terminal
        for i, R in enumerate(p.source_rewards):
            for c, r in ((2 * i, R), (2 * i + 1, -R)):
                err = g * res[c] / (1 - g) + 1e-12 * (1 + np.abs(q[c]).max())
                assert np.abs(q[c] - brute_vi(p, r))[live].max() <= err, (seed, c)


def test_near_one_discounts_are_solved_exactly_by_policy_iteration_within_the_proven_error():
    """Above :data:`qmanip.kernels.EXTRAPOLATE_MAX_GAMMA`, at most
    :data:`~qmanip.kernels.DENSE_EVAL_STATES` states, the sources' policies are evaluated by a
    dense solve: a few full sweeps (before, the 10^6-round cap) and, against exact rational
    policy iteration, within the error the last full sweep's residual proves, at any discount."""
    from brute import exact_policy_iteration

    from qmanip import kernels
    from qmanip.solve.solvers import rounding_allowance

    for seed in range(24):
        rng = np.random.default_rng(seed)
        S, A, K = int(rng.integers(1, 6)), int(rng.integers(1, 4)), int(rng.integers(1, 4))
        g = [0.995, 0.999, 1 - 1e-6, 1 - 1e-9, 1 - 1e-12][seed % 5]
        p = make_problem(rng, S, A, K, 1, g, int(rng.integers(0, S)), deterministic=bool(rng.integers(0, 2)),
                         signed=["signed", "positive", "negative"][seed % 3])
        m = kernels.source_model(p.next_state, p.prob, p.source_rewards, p.terminal)
        q, sweeps, res = kernels.pm_iterate(m, g, 1e-10, 10**6, 1)
        assert sweeps <= 2 * S * A + 2, (seed, sweeps)
        live = np.flatnonzero(~p.terminal)
        R = p.source_rewards[0]
        for c, r in ((0, R), (1, -R)):
            V = exact_policy_iteration(p, r)[0]
            scale = float(np.abs(r).max()) / (1 - g)
            err = g * res[c] / (1 - g) + rounding_allowance(float(np.abs(r).max()) / (1 - g), K, g)
            got = q[c].max(axis=1)
            worst = max(abs(float(V[s]) - got[s]) for s in live) if live.size else 0.0
            assert worst <= err + 1e-15 * scale, (seed, c, worst, err)
            assert worst <= 1e-4 * scale  # 10^6 value-iteration sweeps at 1 - 1e-12 leave ~1
