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
