import numpy as np
import pytest
from hypothesis import given, strategies as st

import qmanip as qm

R = np.random.default_rng(0).normal(size=(3, 4, 2, 2))


@given(st.lists(st.floats(-5, 5, allow_nan=False), min_size=1, max_size=4), st.floats(0.1, 4),
       st.floats(-1, 0), st.floats(0, 1))
def test_json_round_trip(w, p, lo, hi):
    for c in (qm.Linear(w), qm.Power(np.abs(w), p), qm.Noisy(qm.Linear(w), lo, hi),
              qm.Noisy(qm.Power(np.abs(w), p), lo, hi)):
        assert qm.combination_from_spec(c.to_json()) == c
        assert qm.combination_from_spec(c.to_dict()) == c


def test_values():
    np.testing.assert_allclose(qm.Linear([1, -2, 0.5])(R), R[0] - 2 * R[1] + 0.5 * R[2])
    np.testing.assert_allclose(qm.Power([1, 1, 1], 3)(R), R.sum(0) ** 3)
    np.testing.assert_allclose(qm.Noisy(qm.Linear([1, 1, 1]), -1, 1)(R), R.sum(0))
    np.testing.assert_allclose(qm.Monotone(lambda r: np.exp(r).sum(0))(R), np.exp(R).sum(0))
    x = np.linspace(-2, 2, 41)
    y = qm.Power([1], 2)(x[None])
    assert (np.diff(y) > 0).all(), "power combination must be increasing"


def test_errors():
    with pytest.raises(qm.ProblemError, match="2 weights for 3"):
        qm.Linear([1, 1])(R)
    with pytest.raises(qm.ProblemError, match=r"weights\[1\]: power combinations need weights >= 0"):
        qm.Power([1, -1], 3)
    with pytest.raises(qm.ProblemError, match="exponent"):
        qm.Power([1], 0)
    with pytest.raises(qm.ProblemError, match="low"):
        qm.Noisy(qm.Linear([1]), 1, 0)
    with pytest.raises(qm.ProblemError, match="kind"):
        qm.combination_from_spec({"kind": "cubic"})
    with pytest.raises(qm.ProblemError, match="weights: missing"):
        qm.combination_from_spec({"kind": "linear"})
    with pytest.raises(qm.ProblemError, match=r"weights\[0\]"):
        qm.Linear([np.nan])
    with pytest.raises(qm.ProblemError, match="cannot be serialised"):
        qm.Monotone(np.sum).to_json()
