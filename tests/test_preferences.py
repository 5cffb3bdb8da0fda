"""Solved preferences as sources (#39): the sublinearity upper bound and the GPI lower bound each
hold, together they contain Q*_w and keep every optimal action, and each one is doing work."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import qmanip as qm
from brute import brute_vi, make_problem, problems
from qmanip.bounds.preferences import Solved, preference_start, solve_preferences


def _momdps():
    """Random multi-objective problems: 2 to 4 objectives, the awkward cases of ``problems``."""
    return st.integers(2, 4).flatmap(lambda d: problems(sources=d))


def _preferences(draw, d):
    """Solved preferences (1 to 4, signed or not) and a target: a random signed one, a conic
    combination of the solved ones, or one of them."""
    m = draw(st.integers(1, 4))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    signed = draw(st.booleans())
    W = rng.normal(size=(m, d)) if signed else rng.dirichlet(np.ones(d), size=m)
    kind = draw(st.sampled_from(["random", "conic", "solved"]))
    if kind == "random":
        w = rng.normal(size=d)
    elif kind == "conic":
        w = rng.random(m) @ W
    else:
        w = W[0].copy()
    return W, w, kind


def _meet(S, gamma, q):
    """How close the bounds at a solved preference come: its Q*'s error from above, its greedy
    policy's loss (at most twice that error over 1 - gamma) and features' errors from below."""
    return 4 * (S.error.max() + S.psi_error.sum()) / (1 - gamma) + 1e-9 * _scale(q)


def _exact(p, w):
    t = p.with_weights(w)
    return t, brute_vi(t, t.target_reward)


def _scale(q):
    return max(1.0, float(np.abs(q).max()))


@given(p=_momdps(), data=st.data())
def test_the_bounds_of_a_preference_from_solved_ones_contain_q_star_and_keep_its_actions(p, data):
    W, w, kind = _preferences(data.draw, p.n_sources)
    t, q = _exact(p, w)
    S = solve_preferences(p, W)
    b = qm.mqm_bounds(t, solved=S)
    live = ~p.terminal
    tol = 1e-9 * _scale(q)
    assert b.sound
    assert (b.lb[live] <= q[live] + tol).all() and (q[live] <= b.ub[live] + tol).all()
    keep = qm.prune(t, b).keep
    best = q >= q.max(axis=1, keepdims=True) - tol
    assert keep[live][best[live]].all()
    if kind == "solved":  # both terms at work: the bounds meet at a solved preference
        assert (b.ub - b.lb)[live].max(initial=0.0) <= _meet(S, p.gamma, q) + 4 * b.margin


@given(p=_momdps(), data=st.data())
def test_the_sublinearity_bound_and_the_gpi_bound_each_hold(p, data):
    W, w, kind = _preferences(data.draw, p.n_sources)
    t, q = _exact(p, w)
    S = solve_preferences(p, W)
    ub, lb, _, prov = preference_start(t, qm.source_variants(p), S)
    live = ~p.terminal
    tol = 1e-9 * _scale(q)
    assert (q[live] <= ub[live] + tol).all()
    assert (lb[live] <= q[live] + tol).all()
    if kind == "solved":
        assert (ub - lb)[live].max(initial=0.0) <= _meet(S, p.gamma, q)
    # the objectives' own decomposition (M-Q-M's UB0) is always among those tried
    assert prov["decompositions"] and (prov["ub_from"][live] >= 0).all()


def _stochastic(seed=4, d=3):
    p = make_problem(np.random.default_rng(seed), S=12, A=3, K=3, n=d, gamma=0.9, n_term=1, signed=True)
    return p


@pytest.mark.parametrize("seed", [4, 5, 6])
def test_at_a_solved_preference_both_bounds_meet_q_star_where_the_sources_alone_do_not(seed):
    """At ``w = w_j`` the decomposition ``1 * w_j`` gives ``Q*_w`` from above and ``pi_j``'s value
    gives it from below: the start meets within the proven errors. M-Q-M's start from the
    objectives alone is far from meeting on the same problem, so dropping either term fails
    here."""
    p = _stochastic(seed)
    W = np.random.default_rng(seed).normal(size=(2, p.n_sources))
    S = solve_preferences(p, W)
    t, q = _exact(p, W[1])
    ub, lb, margin, prov = preference_start(t, qm.source_variants(p), S)
    live = ~p.terminal
    meet = _meet(S, p.gamma, q)
    assert (ub - lb)[live].max() <= meet
    assert (prov["lb_from"][live] >= 0).all()   # a solved policy's value, pi_1's or one as good
    assert any(dict(dec).get("solved 1", 0) == 1.0 for dec in prov["decompositions"])
    ub0, lb0, _, _ = qm.initial_bounds(t)
    assert (ub0 - q)[live].max() > 100 * meet and (q - lb0)[live].max() > 100 * meet


def test_solved_preferences_tighten_m_q_m_on_a_stochastic_map():
    """resource-gathering (the enemy's 0.1): from two solved preferences, the midpoint's bounds are
    far tighter than from the objectives alone and prune more, and provenance names them."""
    pytest.importorskip("mo_gymnasium")
    p = qm.from_mo_gymnasium("resource-gathering-v0", gamma=0.95)
    W = np.array([[0.2, 0.5, 0.3], [0.1, 0.2, 0.7]])
    t = p.with_weights(W.mean(axis=0))
    alone, both = qm.mqm_bounds(t, stop="tolerance"), qm.mqm_bounds(t, solved=solve_preferences(p, W))
    live = ~p.terminal
    assert (both.ub - both.lb)[live].mean() < 0.5 * (alone.ub - alone.lb)[live].mean()
    assert qm.prune(t, both).pruned_fraction > qm.prune(t, alone).pruned_fraction + 0.05
    prov = both.provenance
    assert (prov["lb_from"] >= 0).any() and any("solved" in name for dec in prov["decompositions"] for name, _ in dec)


def test_solved_is_checked_before_any_work_and_refused_where_it_proves_nothing():
    p = _stochastic()
    S = solve_preferences(p, [[1.0, 0.0, 0.5]])
    t = p.with_weights([0.5, 0.5, 0.5])
    bad = Solved(weights=S.weights, q_star=S.q_star[:, :-1], error=S.error, policy=S.policy, psi=S.psi,
                 psi_error=S.psi_error)
    with pytest.raises(ValueError, match=r"solved.q_star: expected shape \(1, 12, 3\), got \(1, 11, 3\)"):
        qm.mqm_bounds(t, solved=bad)
    neg = Solved(weights=S.weights, q_star=S.q_star, error=-S.error, policy=S.policy, psi=S.psi,
                 psi_error=S.psi_error)
    with pytest.raises(ValueError, match=r"solved.error: errors must be >= 0"):
        qm.mqm_bounds(t, solved=neg)
    with pytest.raises(ValueError, match="solved: .* do not take shift="):
        qm.mqm_bounds(t, solved=S, shift=0.1)
    noisy = t.replace(combination=qm.Noisy(qm.Linear([0.5, 0.5, 0.5]), low=-0.1, high=0.1))
    with pytest.raises(ValueError, match="solved: preferences bound a linear combination without noise"):
        qm.mqm_bounds(noisy, solved=S)
    with pytest.raises(ValueError, match="weights: expected finite preferences of 3 numbers each"):
        solve_preferences(p, [[1.0, 2.0]])


@given(p=_momdps(), data=st.data())
def test_past_the_subset_budget_the_nearest_directions_still_bound_q_star(p, data):
    """With room for only a few subsets (:data:`MAX_SUBSETS`), the objectives' own decomposition
    and the solved preferences nearest to ``w`` are tried: still a proven bound."""
    from unittest import mock

    from qmanip.bounds import preferences

    W, w, _ = _preferences(data.draw, p.n_sources)
    t, q = _exact(p, w)
    with mock.patch.object(preferences, "MAX_SUBSETS", p.n_sources + 1):
        ub, lb, _, prov = preference_start(t, qm.source_variants(p), solve_preferences(p, W))
    live = ~p.terminal
    tol = 1e-9 * _scale(q)
    assert (q[live] <= ub[live] + tol).all() and (lb[live] <= q[live] + tol).all()
    assert prov["decompositions"]
