"""Every number the documentation promises, stated here as a literal: a test that read the constant
under test would pass when the constant was loosened (#36). Each line names where it is documented."""

import numpy as np

import qmanip as qm


def test_the_documented_tolerances_are_what_the_code_uses():
    from qmanip.bounds import intervals, pruning, settle
    from qmanip.domains import authors
    from qmanip.experiments import store
    from qmanip.model import validation

    assert pruning.ZERO_SHOT_RELATIVE == 1e-6          # README "Solve, bound, prune"; docs/TOLERANCES.md section 7
    assert validation.ROW_SUM_TOL == 1e-9             # DESIGN section 2; docs/TOLERANCES.md section 1
    assert intervals.SUM_TOL == 1e-9                  # docs/TOLERANCES.md section 6
    assert validation.VALUE_LIMIT == 1e300            # docs/TOLERANCES.md section 5
    assert settle.SETTLE_MIN_SLOTS == 2 ** 16         # README "Stopping when the decisions settle"
    assert settle.FIRST_SOURCE_RELATIVE == 1e-6       # README: "solves the sources to 1e-6 of the reward scale"
    assert authors.MAX_TEXT_BYTES == 64 << 20         # issue #35: the published loader's cap
    assert store.MAX_MANIFEST_BYTES == 16 << 20


def test_the_rounding_allowance_is_the_documented_formula():
    """``2 (terms + 2) eps max(scale, 1) / (1 - gamma)`` (solve.rounding_allowance's docstring), and
    a lite backup counts 2 terms, an interval backup ``4 K + 10`` (iteration.rounding_terms)."""
    from qmanip.bounds.iteration import rounding_terms
    from qmanip.solve.solvers import rounding_allowance

    eps = np.finfo(float).eps
    assert rounding_allowance(3.0, 5, 0.5) == 2 * 7 * eps * 3.0 / 0.5
    assert rounding_allowance(0.25, 2, 0.9) == 2 * 4 * eps * 1.0 / (1 - 0.9)
    p = qm.domains.make("race-track", sbf=3)
    assert rounding_terms(p, None) == 2
    assert rounding_terms(p, qm.bounds.intervals.IntervalModel.widened(p, 0.05)) == 4 * p.K + 10


def test_a_zero_shot_claim_is_made_only_within_one_millionth_of_the_value_range():
    """README: the claim needs epsilon at most 1e-6 of ``pr.value_scale``. On a deterministic domain
    whose bounds meet, widening the bounds until epsilon is just above 1e-6 of the scale withdraws the
    claim, and just below keeps it."""
    from dataclasses import replace

    p = qm.domains.make("dollar-euro", sbf=1)
    b = qm.mqm_bounds(p)
    pr = qm.prune(p, b)
    assert pr.zero_shot
    live = (~p.terminal)[:, None]
    for factor, claimed in ((0.5, True), (2.0, False)):
        widen = factor * 1e-6 * pr.value_scale * (1 - p.contraction)   # a gap of that much, over 1 - c
        wide = replace(b, ub=b.ub + widen * live, lb=b.lb, margin=b.margin + widen)
        assert qm.prune(p, wide).zero_shot is claimed, factor


def test_the_default_tolerance_is_1e_10():
    """README / --help: sweeps stop when a sweep changes the values by at most 1e-10."""
    from qmanip._defaults import DEFAULT_TOL

    assert DEFAULT_TOL == 1e-10
