import numpy as np
import pytest
from hypothesis import given, strategies as st

import qmanip as qm
from brute import make_problem


@given(st.integers(1, 6), st.integers(1, 5), st.integers(0, 2**31), st.floats(0, 1))
def test_action_mask_rule(S, A, seed, delta):
    rng = np.random.default_rng(seed)
    lb = rng.normal(size=(S, A))
    ub = lb + rng.random((S, A))
    keep = qm.action_mask(ub, lb, delta)
    brute = np.array([[not any(lb[s, b] - ub[s, a] > delta for b in range(A)) for a in range(A)]
                      for s in range(S)])
    np.testing.assert_array_equal(keep, brute)
    assert keep.any(axis=1).all()


def test_mask_keeps_an_action_when_unsound_bounds_cross():
    ub = np.array([[0.0, 1.0]])
    lb = np.array([[5.0, 6.0]])
    keep = qm.action_mask(ub, lb)
    assert keep.tolist() == [[False, True]]


def test_delta_prunes_less_and_statistics():
    p = make_problem(np.random.default_rng(2), 7, 4, 1, 2, 0.9, 1, deterministic=True)
    b = qm.mqm_bounds(p)
    tight = qm.prune(p, b)
    loose = qm.prune(p, b, delta=1e6)
    assert (loose.keep >= tight.keep).all() and loose.pruned_fraction == 0.0
    live = ~p.terminal
    assert tight.total == live.sum() * p.A and tight.kept == tight.keep[live].sum()
    assert tight.zero_shot
    with pytest.raises(ValueError, match="delta"):
        qm.action_mask(b.ub, b.lb, -1)


def test_pruning_marks_the_states_it_decided():
    p = qm.domains.make("dollar-euro", sbf=2, seed=0)
    pr = qm.prune(p, qm.mqm_bounds(p))
    one = pr.keep.sum(axis=1) == 1
    np.testing.assert_array_equal(pr.decided, one | p.terminal)
    assert (~pr.decided).any() and pr.decided.any()
    assert pr.keep[np.arange(p.S), pr.policy].all()   # the policy takes a kept action everywhere


def test_the_prune_rule_at_its_edges():
    """``action_mask`` exactly: a tie (``ub`` equal to the best ``lb``) is kept, the default threshold
    is 0, and mismatched or one-dimensional tables are refused with both shapes."""
    ub = np.array([[1.0, 2.0, 0.5]])
    lb = np.array([[0.0, 1.0, 0.0]])
    np.testing.assert_array_equal(qm.action_mask(ub, lb), [[True, True, False]])    # 1.0 == best lb: kept
    np.testing.assert_array_equal(qm.action_mask(ub, lb, 0.6), [[True, True, True]])
    for a, b in ((ub, lb[:, :2]), (ub[0], lb[0])):
        with pytest.raises(ValueError, match=r"^ub, lb: expected equal \(S, A\) shapes, got "):
            qm.action_mask(a, b)


def test_the_claim_states_its_numbers_exactly():
    """``zero_shot_epsilon`` is the largest gap along the greedy policy over ``1 - c`` (``c`` the
    rows' contraction: gamma times the largest row mass); ``value_scale`` is Q-M's noisy
    reward-range start's width over the read slots; ``delta`` is kept."""
    from qmanip.bounds.start import reward_range_start
    from qmanip.bounds.pruning import greedy_gaps

    from brute import documented_contraction

    p = make_problem(np.random.default_rng(5), 6, 3, 2, 2, 0.8, 1)
    noisy = p.replace(combination=qm.Noisy(qm.Linear([1.0, 1.0]), -0.2, 0.3))
    b = qm.mqm_bounds(noisy, tol=1e-3)
    pr = qm.prune(noisy, b, 0.01)
    gaps, _ = greedy_gaps(noisy, b.ub, b.lb, pr.keep)
    c = documented_contraction(noisy)
    assert c > noisy.gamma
    assert pr.zero_shot_epsilon == max(float(gaps.max(initial=0.0)), 0.0) / (1 - c)
    u, lo = reward_range_start(noisy.target_reward, c, 0.3, -0.2, where=noisy.read_slots())
    assert pr.value_scale == float(u - lo)
    assert pr.delta == 0.01


def test_m_q_m_start_refuses_tables_of_other_shapes():
    from qmanip.bounds.operators import mqm_start

    q = np.zeros((2, 4, 3))
    for qs, qmu in ((q, np.zeros((2, 4, 2))), (np.zeros((3, 4, 3)), np.zeros((3, 4, 3)))):
        with pytest.raises(ValueError, match=r"^q_star, q_mu: expected 2 tables of one shape, got "):
            mqm_start([1.0, 2.0], qs, qmu)
