"""Inputs that must not mislead: values too large for float64, hostile files, odd paths (#21)."""

import json

import numpy as np
import pytest
from hypothesis import given, strategies as st

import qmanip as qm
from qmanip.cli import main
from qmanip.errors import ProblemError
from qmanip.intervals import IntervalModel
from qmanip.problem import VALUE_LIMIT
from brute import make_problem


def _chain(S=3, reward=1.0, gamma=0.9, combination=None, K=1):
    nxt = np.tile(np.arange(S)[:, None, None], (1, 1, K))
    prob = np.zeros((S, 1, K))
    prob[:, :, 0] = 1.0
    rew = np.full((1, S, 1, K), reward, dtype=np.float64)
    return dict(next_state=nxt, prob=prob, source_rewards=rew, terminal=np.zeros(S, bool), initial=np.eye(S)[0],
                gamma=gamma, combination=combination)


@pytest.mark.parametrize("case, field", [
    (dict(reward=1e306, gamma=0.999), "source_rewards"),
    (dict(reward=1e150, gamma=1 - 1e-15), None),   # 1e150 * 1e30 is fine
    (dict(reward=1e290, gamma=1 - 1e-15), "source_rewards"),
    (dict(reward=1.0, combination={"kind": "noisy", "base": {"kind": "linear", "weights": [1]}, "low": -1e308, "high": 1e308}),
     "combination.low/high"),
    (dict(reward=1e10, combination={"kind": "power", "weights": [1], "exponent": 31}), "combination.exponent"),
])
def test_values_beyond_float64_are_refused_naming_the_field(case, field):
    if field is None:
        p = qm.Problem(**_chain(**case))
        assert all(np.isfinite(qm.compute_bounds(p, m).ub).all() for m in ("qm", "mqm"))
        return
    with pytest.raises(ProblemError, match=field.replace(".", r"\.")):
        qm.Problem(**_chain(**case))


def test_huge_rewards_on_unread_slots_do_not_refuse_a_problem():
    kw = _chain(K=2)
    kw["source_rewards"][..., 1] = 1e306    # probability-0 slots
    p = qm.Problem(**kw)
    assert np.isfinite(qm.mqm_bounds(p).ub).all()


@st.composite
def near_the_limit(draw):
    """Awkward problems rescaled so that |R| / (1 - gamma)^2 sits just below the limit or just above it."""
    p = make_problem(np.random.default_rng(draw(st.integers(0, 2**32 - 1))), draw(st.integers(2, 5)),
                     draw(st.integers(1, 3)), draw(st.integers(1, 3)), 1, draw(st.sampled_from([0.5, 0.9, 0.999])),
                     draw(st.integers(0, 1)))
    m = float(np.abs(p.source_rewards).max()) or 1.0
    factor = draw(st.sampled_from([0.5, 0.99, 1.01, 10.0]))
    target = factor * VALUE_LIMIT * (1 - p.gamma) ** 2
    return p, target / m, draw(st.sampled_from([1, 2, 5, 1_000_000])), draw(st.sampled_from(["qm", "mqm", "iqm"]))


@given(case=near_the_limit())
def test_near_the_float64_limit_bounds_are_finite_or_the_problem_is_refused(case):
    p, scale, sweeps, method = case
    try:
        q = p.replace(source_rewards=p.source_rewards * scale)
    except ProblemError as exc:
        assert "source_rewards" in str(exc)
        return
    kw = {"intervals": IntervalModel.widened(q, 0.05)} if method == "iqm" else {}
    b = qm.compute_bounds(q, method, max_sweeps=sweeps, stop="tolerance", **kw)
    pr = qm.prune(q, b)
    assert np.isfinite(b.ub).all() and np.isfinite(b.lb).all() and np.isfinite(b.margin)
    assert np.isfinite(pr.zero_shot_tol) and np.isfinite(pr.value_scale)
    assert not pr.zero_shot or pr.zero_shot_epsilon <= 1e-6 * pr.value_scale


def test_a_user_start_too_large_is_an_error_not_sound_bounds():
    p = qm.Problem(**_chain())
    with pytest.raises(ValueError, match="start.ub0: values up to 1e.308 leave no room"):
        qm.qm_bounds(p, start=(np.full((3, 1), 1e308), np.full((3, 1), -1e308)), max_sweeps=1, stop="tolerance")


def test_json_output_is_strict_json(tmp_path, capsys):
    f = qm.Problem(**_chain()).save(tmp_path / "p.npz")
    for cmd in (["bounds", str(f), "--json"], ["solve", str(f), "--json"]):
        assert main(cmd) == 0
        json.loads(capsys.readouterr().out.strip().splitlines()[-1],
                   parse_constant=lambda c: pytest.fail(f"{c} is not JSON"))


def test_a_user_combination_whose_bounds_overflow_is_an_error_not_sound_bounds():
    """User code cannot be bounded ahead: the bounds it leads to are checked instead."""
    import warnings

    f = qm.Monotone(lambda r: np.exp(700.0 * r[0]) - 1.0, n_sources=1)
    p = qm.Problem(**_chain(reward=1.0, combination=f))
    with warnings.catch_warnings(), np.errstate(over="ignore"):
        warnings.simplefilter("ignore")
        with pytest.raises(ProblemError, match="mqm bounds: ub is not finite"):
            qm.mqm_bounds(p, stop="tolerance")
