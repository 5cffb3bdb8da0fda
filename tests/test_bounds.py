import warnings

import numpy as np
import pytest
from hypothesis import given, strategies as st

import qmanip as qm
from brute import brute_vi, make_problem, optimal_actions, problems

TOL = 1e-11  # brute-force value iteration error


def _contains(b, Q):
    assert (b.ub >= Q - TOL).all(), f"ub below Q* by {(Q - b.ub).max()}"
    assert (b.lb <= Q + TOL).all(), f"lb above Q* by {(b.lb - Q).max()}"


def _linear(draw, n):
    return qm.Linear(draw(st.lists(st.floats(-2, 2, allow_nan=False).map(lambda x: round(x, 3)),
                                   min_size=n, max_size=n)))


@given(problems(combination=_linear))
def test_lemma_initial_bounds_contain_q_star_signed(p):
    Q = brute_vi(p, p.target_reward)
    ub0, lb0, margin, sound = qm.initial_bounds(p)
    assert sound and margin > 0
    assert (ub0 >= Q - TOL).all() and (lb0 <= Q + TOL).all()


@pytest.mark.parametrize("method", ["qm", "mqm"])
@given(p=problems(deterministic=True, combination=_linear))
def test_deterministic_bounds_meet_at_q_star_and_zero_shot(method, p):
    Q = brute_vi(p, p.target_reward)
    # at the default tol the bounds meet, but at gamma 0.99 on a small value range their epsilon can
    # sit just above the claim rule (1e-6 of the range): then the claim is "unproven", with epsilon
    loose = qm.prune(p, qm.compute_bounds(p, method))
    assert loose.bounds_meet and (loose.zero_shot or loose.zero_shot_epsilon > 1e-6 * loose.value_scale)
    b = qm.compute_bounds(p, method, tol=1e-13)
    # widened by margin; the iterate itself sits within gamma/(1-gamma) residual of the fixed point
    slack = 2 * b.margin + p.gamma * b.residual / (1 - p.gamma) + 1e-9
    assert np.abs(b.ub - Q).max() <= slack and np.abs(b.lb - Q).max() <= slack
    pr = qm.prune(p, b)
    assert pr.zero_shot, (pr.zero_shot_epsilon, pr.value_scale)
    assert pr.keep[optimal_actions(Q)].all()
    # the returned policy is optimal at every state it reaches
    best = Q.max(axis=1)
    assert (Q[np.arange(p.S), pr.policy] >= best - 1e-8)[~p.terminal].all()


@given(problems(deterministic=False), st.integers(0, 2**31))
def test_qm_unique_fixed_point_from_any_start(p, seed):
    rng = np.random.default_rng(seed)
    a = qm.qm_bounds(p, tol=1e-12)
    start = (rng.normal(scale=20, size=(p.S, p.A)), rng.normal(scale=20, size=(p.S, p.A)))
    b = qm.qm_bounds(p, start=start, tol=1e-12)
    # each is widened by its margin and lies within its margin of the common fixed point
    slack = 2 * (a.margin + b.margin) + 1e-13
    assert np.abs(a.ub - b.ub).max() <= slack
    assert np.abs(a.lb - b.lb).max() <= slack


@given(problems(combination=_linear))
def test_mqm_iterates_are_monotone_and_valid(p):
    Q = brute_vi(p, p.target_reward)
    ub0, lb0, _, _ = qm.initial_bounds(p)
    live = ~p.terminal
    prev_u, prev_l = ub0, lb0
    for k in range(1, 8):
        b = qm.mqm_bounds(p, start=(ub0, lb0), max_sweeps=k)
        u = b.ub.copy(); l = b.lb.copy()
        u[live] -= b.margin; l[live] += b.margin  # the raw iterate
        assert (u <= prev_u + 1e-15).all() and (l >= prev_l - 1e-15).all()
        _contains(b, Q)
        prev_u, prev_l = u, l


def _three_state():
    # paper, appendix, proof of the non-uniqueness corollary: s1 -> {s2, s3}, s2 -> {s1, s3},
    # each with probability 0.5 and reward 1; s3 terminal; gamma 0.5.
    nxt = np.array([[[1, 2]], [[0, 2]], [[2, 2]]])
    prob = np.array([[[0.5, 0.5]], [[0.5, 0.5]], [[1.0, 0.0]]])
    rew = np.ones((1, 3, 1, 2))
    rew[0, 2] = 0
    return qm.Problem(next_state=nxt, prob=prob, source_rewards=rew, terminal=np.array([0, 0, 1], bool),
                      initial=np.array([1.0, 0, 0]), gamma=0.5, name="three-state")


def test_paper_three_state_example_has_two_mqm_fixed_points():
    p = _three_state()
    Q = brute_vi(p, p.target_reward)
    np.testing.assert_allclose(Q[:2, 0], [4 / 3, 4 / 3])
    lb = np.zeros((3, 1))
    hi = qm.mqm_bounds(p, start=(np.full((3, 1), 3.0), lb), tol=1e-13)
    lo = qm.mqm_bounds(p, start=(np.full((3, 1), 1.5), lb), tol=1e-13)
    np.testing.assert_allclose(hi.ub[:2, 0], [2.0, 2.0], atol=1e-9)  # from 3: down to 2
    np.testing.assert_allclose(lo.ub[:2, 0], [1.5, 1.5], atol=1e-9)  # from 3/2: stays
    # Q-M has one fixed point whatever the start
    for s0 in (3.0, 1.5, -10.0):
        np.testing.assert_allclose(qm.qm_bounds(p, start=(np.full((3, 1), s0), lb), stop="tolerance").ub[:2, 0], [2, 2], atol=1e-8)


def test_power_bounds_warn_and_are_marked_unsound():
    p = make_problem(np.random.default_rng(1), 6, 3, 2, 2, 0.9, 1, signed=False,
                     combination=qm.Power([1, 1], 3))
    with pytest.warns(qm.ApproximateBoundsWarning):
        b = qm.mqm_bounds(p)
    assert not b.sound
    assert qm.qm_bounds(p).sound  # Q-M reads only the target reward: sound for any f


def test_episode_noise_horizon_is_flagged():
    p = make_problem(np.random.default_rng(1), 6, 3, 2, 2, 0.9, 1, combination=qm.Noisy(qm.Linear([1, 1]), -0.1, 0.1))
    with pytest.warns(qm.ApproximateBoundsWarning):
        assert not qm.mqm_bounds(p, noise_horizon="episode").sound
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert qm.mqm_bounds(p).sound


def test_bad_arguments():
    p = make_problem(np.random.default_rng(0), 4, 2, 2, 1, 0.9, 1)
    with pytest.raises(ValueError, match="method"):
        qm.compute_bounds(p, "vi")
    with pytest.raises(ValueError, match="start"):
        qm.qm_bounds(p, start=np.zeros((4, 2)))
    with pytest.raises(ValueError, match="lite_model"):
        qm.qm_bounds(p, lite_model=np.zeros(p.next_state.shape, bool))
    with pytest.raises(ValueError, match="noise_horizon"):
        qm.mqm_bounds(p, noise_horizon="forever")
