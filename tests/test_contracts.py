"""Small contracts the mutation run (``mutmut``, CONTRIBUTING.md) found unpinned: what a warning
says and where it points, the fields of a Solution, the input checks of the operators and of
policy evaluation, the proven error's formula, and the progress labels."""

import warnings

import numpy as np
import pytest

import qmanip as qm
from qmanip.bounds import operators
from qmanip.solve.solvers import DENSE_STATES, LINEAR_MAX_STATES
from qmanip.bounds.intervals import IntervalModel
from qmanip.bounds.start import user_start
from brute import dense, expected_reward, linear_solve, make_problem
import twins


def _p(seed=0, **kw):
    args = dict(S=6, A=3, K=2, n=2, gamma=0.9, n_term=1)
    args.update(kw)
    return make_problem(np.random.default_rng(seed), args["S"], args["A"], args["K"], args["n"], args["gamma"],
                        args["n_term"], combination=kw.get("combination"))


def _unsound_warnings():
    """``(why, warnings)`` of each unsound start, on both stop paths."""
    power = _p(1, combination=qm.Power([1, 1], 3))
    noisy = _p(1, combination=qm.Noisy(qm.Linear([1, 1]), -0.1, 0.1))
    for p, kw, why in ((power, {}, "the nonlinear initialisation f(Q*_|R|) is approximate"),
                       (noisy, {"noise_horizon": "episode"}, "the episode noise horizon does not bound the "
                                                            "infinite-horizon Q*")):
        for stop in ("tolerance", "decisions"):
            with warnings.catch_warnings(record=True) as got:
                warnings.simplefilter("always")
                qm.mqm_bounds(p, stop=stop, **kw)
            yield why, [w for w in got if issubclass(w.category, qm.ApproximateBoundsWarning)]


def test_unsound_starts_warn_why():
    for why, ours in _unsound_warnings():
        assert len(ours) == 1
        assert str(ours[0].message) == f"M-Q-M bounds are not proven sound: {why}; optimal actions may be pruned"


def test_unsound_start_warnings_point_at_the_caller():
    for _, ours in _unsound_warnings():
        assert ours[0].filename == __file__, f"the warning points at {ours[0].filename}, not the caller"


def test_q_mu_is_the_worst_policy_solution():
    p = _p(2)
    mu = qm.q_mu(p, p.source_rewards[0], tol=1e-12)
    star = qm.q_star(p, -p.source_rewards[0], tol=1e-12)
    np.testing.assert_array_equal(mu.q, -star.q)
    np.testing.assert_array_equal(mu.v, -star.v)
    assert mu.sweeps == star.sweeps > 0 and mu.error == star.error
    live = ~p.terminal
    np.testing.assert_allclose(mu.v[live], mu.q[live].min(axis=1), atol=1e-10)


def test_operators_take_any_numeric_tables_and_name_a_bad_shape():
    p = _p(3)
    m = operators.lite_model(p.next_state, p.lite_model, p.target_reward, p.terminal)
    bp = operators.BoundParams(p.gamma, 0.0, 0.0, False)
    ints = np.arange(p.S * p.A).reshape(p.S, p.A)
    for sweep in (operators.qm_sweep, operators.mqm_sweep):
        a = sweep(m, bp, ints, -ints)
        b = sweep(m, bp, ints.astype(float), -ints.astype(float))
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
        for bad in ((ints[:-1], ints), (ints, ints[:, :-1])):
            with pytest.raises(ValueError, match=r"ub, lb: expected shape \(6, 3\), got"):
                sweep(m, bp, *bad)
    slots = operators.slot_model(p.next_state, p.prob, p.target_reward, p.terminal)
    np.testing.assert_array_equal(operators.expectation_sweep(slots, p.gamma, ints),
                                  operators.expectation_sweep(slots, p.gamma, ints.astype(float)))
    with pytest.raises(ValueError, match=r"q: expected shape \(6, 3\)"):
        operators.expectation_sweep(slots, p.gamma, ints[:-1])
    pair = np.stack([ints, -ints])
    np.testing.assert_array_equal(operators.source_sweep(slots, p.gamma, pair),
                                  operators.source_sweep(slots, p.gamma, pair.astype(float)))
    with pytest.raises(ValueError, match=r"q: expected shape \(2, 6, 3\)"):
        operators.source_sweep(slots, p.gamma, ints)
    ub0, lb0 = operators.nonlinear_start(lambda x: x.sum(axis=0), np.stack([ints, -ints - 1.0]))
    np.testing.assert_array_equal(ub0, ints + 0.0)        # f of the non-negative parts
    np.testing.assert_array_equal(lb0, -ub0)


def test_policy_evaluation_checks_its_policy():
    p = _p(4)
    S, A = p.S, p.A
    with pytest.raises(ValueError, match=r"policy: expected action indices in 0\.\.2, shape \(6,\)"):
        qm.evaluate_policy(p, np.full(S, A))          # A itself is out of range
    with pytest.raises(ValueError, match="action indices"):
        qm.evaluate_policy(p, np.full(S, -1))
    with pytest.raises(ValueError, match="action indices"):
        qm.evaluate_policy(p, np.zeros(S))            # floats are not indices
    w = np.full((S, A), 1.0 / A)
    ok = qm.evaluate_policy(p, w)
    np.testing.assert_array_equal(qm.evaluate_policy(p, np.ones((S, A), dtype=int) * 0 + (np.arange(A) == 0)).q,
                                  qm.evaluate_policy(p, np.zeros(S, dtype=int)).q)
    for bad in (w * 2, np.where(np.arange(A) == 0, -0.5, 0.75) * np.ones((S, 1)), np.full((S, A), np.nan)):
        with pytest.raises(ValueError, match=r"^policy: each row of an \(S, A\) policy must be a probability "
                                             r"distribution$"):
            qm.evaluate_policy(p, bad)
    zero = np.zeros((S, A))
    zero[:, 0] = 1.0
    zero[0] = [0.0, 1.0, 0.0]                         # zero weights are allowed
    qm.evaluate_policy(p, zero)
    with pytest.raises(ValueError, match=r"^policy: expected shape \(6,\) or \(6, 3\), got \(6, 2\)$"):
        qm.evaluate_policy(p, np.zeros((S, 2)))
    assert ok.sweeps == 0 and ok.v.shape == (S,)
    with pytest.raises(ValueError, match=f"allowed up to {LINEAR_MAX_STATES:,} states"):
        big = domains_random(LINEAR_MAX_STATES + 1)
        qm.evaluate_policy(big, np.zeros(big.S, dtype=int), method="linear")
    assert DENSE_STATES < LINEAR_MAX_STATES


def domains_random(S):
    from qmanip import domains

    return domains.make("random", S=S, A=1, K=1, seed=0)


def test_policy_evaluation_proves_its_error_by_the_stated_formula():
    """``error = rho / (1 - gamma) + 4 (K + 2) eps max(scale, 1) / (1 - gamma)`` with ``rho`` the
    residual of one policy backup of the solved q (linear), and ``gamma change / (1 - gamma)`` plus
    the rounding allowance for the iterative method; the values returned are the solved ones."""
    p = _p(5, gamma=0.95)
    pol = np.random.default_rng(5).integers(0, p.A, size=p.S)
    lin = qm.evaluate_policy(p, pol, method="linear")
    w = np.eye(p.A)[pol]
    T, r = dense(p), expected_reward(p, p.target_reward)
    back = twins.bellman(T, r, p.gamma, p.terminal, lin.q, w)
    rho = float(np.abs(back - lin.q).max())
    scale = max(float(np.abs(lin.q).max()), float(np.abs(p.target_reward).max()))
    eps = np.finfo(float).eps
    want = rho / (1 - p.gamma) + (p.K + 2) * 4 * eps * max(scale, 1.0) / (1 - p.gamma)
    assert lin.error == pytest.approx(want, rel=1e-6, abs=1e-18)
    exact = linear_solve(p, p.target_reward, pol)
    live = ~p.terminal
    np.testing.assert_allclose(lin.v[live], exact[live][np.arange(live.sum()), pol[live]], atol=1e-10)
    it = qm.evaluate_policy(p, pol, method="iterative", tol=1e-9)
    assert it.sweeps > 0 and np.abs(it.q - exact)[live].max() <= it.error
    assert it.error >= p.gamma * 1e-9 * 0 and it.error < 1e-7
    assert qm.evaluate_policy(p, pol).sweeps == 0          # auto: linear below DENSE_STATES


def test_progress_names_each_stage_and_passes_its_numbers():
    p = _p(6, combination=qm.Power([1, 1], 3))
    seen = []
    qm.source_variants(p, absolute=True, progress=lambda stage, n, c: seen.append((stage, n, c)))
    stages = [s for s, _, _ in seen]
    assert "source 1/2: Q* of |R|" in stages and "source 2/2: Q* of |R|" in stages
    for stage, n, c in seen:
        assert isinstance(n, int) and n >= 1 and np.isfinite(c) and c >= 0


def test_the_package_namespace_is_its_public_names_and_subpackages():
    import qmanip

    assert set(dir(qmanip)) == set(qmanip.__all__) | set(qmanip._MODULES)
    for leak in ("sys", "importlib", "annotations"):
        assert not hasattr(qmanip, leak)


def test_help_and_signature_of_learn_show_the_function():
    import inspect
    import pydoc

    import qmanip
    from qmanip.learning.train import learn

    assert inspect.signature(qmanip.learn) == inspect.signature(learn)
    text = pydoc.render_doc(qmanip.learn, renderer=pydoc.plaintext)
    assert text.index("Run ``method`` on every seed") < 1200


@pytest.mark.parametrize("method", ["qm", "iqm", "mqm", "imqm"])
@pytest.mark.parametrize("stop", ["tolerance", "decisions"])
def test_every_path_names_its_method_and_times_itself(method, stop):
    import time

    p = _p(2)
    kw = {"intervals": IntervalModel.widened(p, 0.05)} if method.startswith("i") else {}
    t0 = time.perf_counter()
    b = qm.compute_bounds(p, method, stop=stop, **kw)
    assert b.method == method
    assert 0 < b.seconds <= time.perf_counter() - t0


def test_interval_q_m_widens_by_its_own_rounding_allowance():
    """Q-M's margin is gamma change / (1 - gamma) plus the rounding allowance of its backups (2
    terms for the lite model, 4 K + 10 for the interval backups: their sums and the LP dual) plus
    the rows' own rounding priced at the largest reward a backup reads (docs/TOLERANCES.md)."""
    from qmanip.solve.solvers import rounding_allowance

    from brute import documented_row_sum_allowance

    p = _p(2)
    r_read = float(np.abs(p.target_reward[p.read_slots()]).max())
    iv = IntervalModel.widened(p, 0.05)
    for kw, terms, r_abs in (({}, 2, r_read), ({"intervals": iv}, 4 * p.K + 10, max(r_read, abs(iv.r_lo), abs(iv.r_hi)))):
        b = qm.qm_bounds(p, stop="tolerance", **kw)
        g = p.gamma
        ub, lb = b.ub, b.lb
        live = ~p.terminal
        inner_ub, inner_lb = ub[live] - b.margin, lb[live] + b.margin
        scale = max(inner_ub.max(), -inner_ub.min(), inner_lb.max(), -inner_lb.min())
        rows = documented_row_sum_allowance(p, r_abs)
        assert rows > 0
        want = g * b.residual / (1 - g) + rounding_allowance(scale, terms, g) + rows
        assert b.margin == pytest.approx(want, rel=1e-6, abs=0)


def test_q_m_starts_from_the_noisy_reward_range():
    """The reward-range start of a noisy target adds the noise bounds to each end."""
    from qmanip.bounds.start import qm_start_tables, reward_range_start

    base = _p(2)
    p = base.replace(combination=qm.Noisy(qm.Linear([1, 1]), -0.3, 0.2))
    from brute import documented_contraction

    ub0, lb0, sound = qm_start_tables(p, None, p.lite_model)
    c = documented_contraction(p)  # the start bounds the stored rows' Q*, whose discount is c
    u, l = reward_range_start(p.target_reward, c, 0.2, -0.3, where=p.read_slots())
    assert sound and (ub0 == u).all() and (lb0 == l).all()
    u0, l0 = reward_range_start(p.target_reward, c, where=p.read_slots())
    assert u > u0 and l < l0
    assert reward_range_start(np.zeros((2, 1, 1)), 0.5, where=np.zeros((2, 1, 1), bool)) == (0.0, 0.0)
    # a user start with a pair of no known successor is kept there, unproven
    lite = p.lite_model.copy()
    live = np.flatnonzero(~p.terminal)[0]
    lite[live, 0] = False
    _, _, sound = qm_start_tables(p, (np.ones((p.S, p.A)), -np.ones((p.S, p.A))), lite)
    assert not sound
    assert qm_start_tables(p, (np.ones((p.S, p.A)), -np.ones((p.S, p.A))), p.lite_model)[2]


def test_user_starts_are_checked_and_broadcast():
    p = _p(2)
    ub0, lb0 = user_start(p, (5, np.full(p.A, -5)))
    assert ub0.shape == lb0.shape == (p.S, p.A) and (ub0 == 5).all() and (lb0 == -5).all()
    assert ub0.dtype == np.float64 and user_start(p, (np.ones((p.S, p.A), int), 0))[0].dtype == np.float64
    for start, says in (((np.nan, 0), r"start.ub0\[0, 0\]: nan is not finite"),
                        ((0, np.inf), r"start.lb0\[0, 0\]: inf is not finite"),
                        ((0, np.r_[0, 0, 1e-300]), r"start: lb0\[1, 2\] = 1e-300 is above ub0\[1, 2\] = 0.0; a start "
                                                   r"must hold lb0 <= Q\* <= ub0"),
                        ((np.ones(p.S + 1), 0), r"start.ub0: shape \(7,\) does not broadcast to \(S, A\) = \(6, 3\)"),
                        ((0, 1e300), "start.lb0: values up to 1e.300 leave no room"),
                        (5, r"start: expected a pair \(ub0, lb0\)")):
        with pytest.raises(ValueError, match=says):
            user_start(p, start)


def test_user_start_limits_at_their_edges():
    """The user start's float64 room, exactly: the limit itself passes, either side beyond it is
    refused with both numbers, and one infinite entry among finite ones is refused."""
    from qmanip.model.problem import VALUE_LIMIT

    p = _p(2)
    limit = VALUE_LIMIT * (1 - p.gamma)
    user_start(p, (limit, -limit))
    for start, field in (((2 * limit, 0), "ub0"), ((0, -2 * limit), "lb0")):
        with pytest.raises(ValueError) as err:
            user_start(p, start)
        assert str(err.value) == (f"start.{field}: values up to {2 * limit:.3g} leave no room in float64 for the "
                                  f"backups and margins (at most {limit:.3g} at gamma {p.gamma!r})")
    one = np.zeros((p.S, p.A))
    one[1, 1] = np.inf
    with pytest.raises(ValueError, match=r"start.ub0\[1, 1\]: inf is not finite"):
        user_start(p, (one, 0))
    # a crossed start is a bound of nothing; at a terminal state every start is read as 0
    term, live = int(np.flatnonzero(p.terminal)[0]), int(np.flatnonzero(~p.terminal)[0])
    crossed = np.zeros((p.S, p.A))
    crossed[term] = -1.0
    user_start(p, (crossed, 0))
    crossed[live, 2] = -1.0
    with pytest.raises(ValueError) as err:
        user_start(p, (crossed, 0))
    assert str(err.value) == (f"start: lb0[{live}, 2] = 0.0 is above ub0[{live}, 2] = -1.0; a start must hold "
                              f"lb0 <= Q* <= ub0")
    assert user_start(p, (crossed, 0), bound=False)[0][live, 2] == -1  # Q-M's start may be anything finite


@pytest.mark.parametrize("method", ["qm", "mqm"])
@pytest.mark.parametrize("budget", [1, 3, 9])
def test_the_settling_stop_keeps_the_sweep_budget(method, budget):
    """``stop="decisions"`` never runs more than ``max_sweeps`` bound sweeps, and stops there (the
    budget binds on this problem), with bounds that still contain Q*."""
    p = qm.domains.make("grid", n=24, spacing=6, seed=3)
    b = qm.compute_bounds(p, method, stop="decisions", max_sweeps=budget)
    assert b.iterations == budget
    q = qm.value_iteration(p)
    live = ~p.terminal
    assert (b.ub[live] >= q.q[live] - q.error).all() and (b.lb[live] <= q.q[live] + q.error).all()


@pytest.mark.parametrize("stop", ["decisions", "tolerance"])
def test_q_m_from_any_start_reaches_its_fixed_point(stop):
    """Q-M is a contraction, so any finite start gives the same bounds, a start below Q* included
    (M-Q-M's clamp would keep such a start; Q-M must not clamp)."""
    p = qm.domains.make("grid", n=24, spacing=6, seed=3)
    zero = np.zeros((p.S, p.A))
    b = qm.qm_bounds(p, start=(zero, zero), stop=stop)
    q = qm.value_iteration(p)
    live = ~p.terminal
    assert b.sound
    assert (b.ub[live] >= q.q[live] - q.error).all() and (b.lb[live] <= q.q[live] + q.error).all()
