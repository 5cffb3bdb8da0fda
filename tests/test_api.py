"""The public API cannot be misused positionally, and its old spellings keep working for one
release with a warning (#36)."""

import inspect
import warnings

import numpy as np
import pytest

import qmanip as qm
import qmanip._deprecate as deprecate
from qmanip import domains


@pytest.fixture
def fresh_warnings(monkeypatch):
    monkeypatch.setattr(deprecate, "_WARNED", set())


@pytest.mark.parametrize("func, first", [(domains.make, 1), (domains.task, 1), (qm.mqm_bounds, 1),
                                         (qm.qm_bounds, 1), (qm.learn, 2)])
def test_everything_after_the_first_arguments_is_keyword_only(func, first):
    params = list(inspect.signature(func).parameters.values())
    positional = [p.name for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    assert len(positional) == first, positional


def test_make_and_task_take_their_old_positional_order_with_one_warning(fresh_warnings):
    want = domains.make("race-track", sbf=3, seed=2, fidelity="reference")
    with pytest.warns(DeprecationWarning, match=r"make\(\): pass sbf, seed, sbf_mode, variant by keyword"):
        old = domains.make("race-track", 3, 2, None, "reference")
    assert np.array_equal(old.prob, want.prob) and np.array_equal(old.next_state, want.next_state)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        domains.make("race-track", 3, 2)    # once per process
    with pytest.warns(DeprecationWarning, match=r"task\(\): pass sbf, seed, variant by keyword"):
        t = domains.task("race-track", 3, 2, "reference")   # task's old order: variant before sbf_mode
    assert np.array_equal(t.problem.prob, want.prob)
    with pytest.raises(TypeError, match="multiple values for argument 'sbf'"):
        domains.make("race-track", 3, sbf=3)


def test_learn_takes_its_old_positional_seeds_with_one_warning(fresh_warnings):
    want = qm.learn("dollar-euro", "ql", seeds=[3], sbf=2, steps=60)
    with pytest.warns(DeprecationWarning, match=r"learn\(\): pass seeds by keyword"):
        old = qm.learn("dollar-euro", "ql", [3], sbf=2, steps=60)
    assert np.array_equal(old.returns, want.returns)


@pytest.mark.parametrize("stop", ["tolerance", "decisions"])
def test_mqm_bounds_returns_bounds_and_a_trace_changes_nothing(stop):
    """A trace is a field, on either stop: asking for it neither changes the bounds nor turns the
    early stop off."""
    p = domains.make("random", S=300, A=4, K=3, seed=1)
    plain = qm.mqm_bounds(p, stop=stop)
    traced = qm.mqm_bounds(p, stop=stop, trace=True)
    assert isinstance(traced, qm.Bounds) and plain.trace is None
    assert np.array_equal(plain.ub, traced.ub) and np.array_equal(plain.lb, traced.lb)
    assert (plain.iterations, plain.margin) == (traced.iterations, traced.margin)
    assert traced.trace.dtype == np.float64 and traced.trace[-1] == traced.residual
    if stop == "tolerance":
        assert len(traced.trace) == traced.iterations
    else:  # every stage's sweeps, the last stage's count in iterations
        assert len(traced.trace) >= traced.iterations


def test_the_starts_helpers_keep_their_old_module_for_one_release_with_one_warning(fresh_warnings):
    """``qmanip.bounds.iteration`` held the start's helpers before 0.2 (#36 moved them to
    ``qmanip.bounds.start``): the old spelling is the same function, with one warning."""
    from qmanip.bounds import iteration, start

    with pytest.warns(DeprecationWarning, match=r"iteration\.initial_bounds is now qmanip\.bounds\.start"):
        assert iteration.initial_bounds is start.initial_bounds
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert iteration.initial_bounds is start.initial_bounds   # once per process
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        iteration.nothing


def test_below_the_front_the_sweeps_read_records_not_problems():
    """A Problem meets the sweeps at the public front only: the functions that iterate, widen and
    settle the bounds take a SweepModel (#36)."""
    from qmanip.bounds import iteration, settle

    for f in (iteration.iterate, iteration.widen, iteration.qm_to_tolerance, iteration.qm_result,
              iteration.mqm_from, settle.room, settle.settle_qm, settle.settle_mqm):
        hints = inspect.signature(f).parameters
        assert "problem" not in hints and list(hints)[0] == "model", f.__name__


def test_a_staged_trace_holds_every_stages_sweeps_in_order():
    """With the sources refined in stages (stop="decisions"), the trace is every stage's M-Q-M
    changes in order: longer than the last stage's sweeps, and ending with them."""
    from brute import make_problem

    p = make_problem(np.random.default_rng(5), S=40, A=3, K=3, n=2, gamma=0.995, n_term=2)
    traced = qm.mqm_bounds(p, stop="decisions", trace=True)
    assert len(traced.trace) > traced.iterations >= 1
    assert traced.trace[-1] == traced.residual
