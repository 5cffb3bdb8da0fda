"""The edges of what validation accepts (issue #35, docs/TOLERANCES.md): rows that sum to 1 only
within ROW_SUM_TOL or within a few ulps, discounts next to 1, one-sign rewards far from 0, and
user Q-variants at terminal rows. Every check is against an exact rational oracle on the stored
problem (brute.exact_policy_iteration), so no float reference can hide a miss."""

from __future__ import annotations

import warnings
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import qmanip as qm
from qmanip.model.problem import ROW_SUM_TOL
from qmanip.solve.solvers import QVariants

from brute import documented_contraction, documented_row_sum_error, exact_policy_iteration


def _one_state(rows, gamma, rewards):
    """One live state with self-loop actions: ``rows[a]`` the probabilities of its slots (every slot a
    self-loop) and ``rewards[a]`` the reward of each."""
    rows = np.asarray(rows, dtype=np.float64)
    A, K = rows.shape
    R = np.broadcast_to(np.asarray(rewards, dtype=np.float64)[:, None], (A, K))[None, None].copy()
    return qm.Problem(next_state=np.zeros((1, A, K), np.int64), prob=rows[None], source_rewards=R,
                      terminal=np.array([False]), initial=np.array([1.0]), gamma=gamma)


def _exact_q(p):
    """Exact Q* (Fractions, ``[s][a]``) and V* of the stored problem's target reward."""
    V, Q, evaluate = exact_policy_iteration(p, p.target_reward)
    return V, Q, evaluate


def _contains(p, b, Q):
    """``lb <= Q* <= ub`` at every live pair, compared exactly."""
    for s in np.flatnonzero(~p.terminal):
        for a in range(p.A):
            assert Fraction(float(b.lb[s, a])) <= Q[s][a] <= Fraction(float(b.ub[s, a])), (s, a, b.lb[s, a], b.ub[s, a])


def test_a_row_just_inside_the_row_sum_tolerance_is_the_same_mdp_everywhere():
    """Issue #35's first reproducer: action 1's row sums to 1 - 9e-10 and pays 5e-7 more. On the rows
    as given, action 0 is optimal, and the bounds said action 1 (pruning 0, a false zero-shot claim,
    crossed M-Q-M bounds). The row is normalised at construction: every part of qmanip solves the
    same rows, and the bounds contain their exact Q*."""
    p = _one_state([[1.0, 0.0], [1 - 9e-10, 0.0]], 0.999, [1.0, 1.0 + 5e-7])
    assert p.prob[0, 1, 0] == 1.0 and p.row_sum_error == 0.0 and p.contraction == p.gamma
    V, Q, evaluate = _exact_q(p)
    opt = qm.value_iteration(p)
    for a in range(2):
        assert abs(Fraction(float(opt.q[0, a])) - Q[0][a]) <= Fraction(opt.error)
    for method in ("qm", "mqm"):
        b = qm.compute_bounds(p, method)
        assert b.sound and (b.lb <= b.ub).all()
        _contains(p, b, Q)
        pr = qm.prune(p, b)
        assert pr.keep[0, 1]                       # the optimal action of the stored rows
        if pr.zero_shot:
            loss = V[0] - evaluate([int(pr.policy[0])])[0]
            assert loss <= Fraction(pr.zero_shot_epsilon)
    # the README's own check
    b = qm.mqm_bounds(p)
    assert (b.lb <= opt.q + opt.error).all() and (opt.q - opt.error <= b.ub).all()


def test_a_row_above_one_next_to_gamma_one_is_normalised_and_bounded():
    """Issue #35's second reproducer: a row of mass 1 + 9e-10 at gamma 1 - 1e-10 has gamma * mass > 1
    (no finite Q* for the rows as given). Normalised, the problem is a proper MDP and the bounds
    contain its exact Q*."""
    p = _one_state([[1 + 9e-10, 0.0], [0.5, 0.5 + 9e-10]], 1 - 1e-10, [1.0, 0.5])
    assert p.contraction < 1 and p.row_sum_error == documented_row_sum_error(p) <= 2 * np.finfo(float).eps
    _, Q, _ = _exact_q(p)
    b = qm.qm_bounds(p)
    assert b.sound
    _contains(p, b, Q)


def test_a_discount_that_the_rows_rounding_leaves_no_room_is_refused():
    """gamma times a row's mass must stay below 1 with room: a discount within the rows' own
    rounding of 1 is refused, naming gamma, before any work."""
    rows = [[0.1, 0.2, 0.7]]                       # sums to 1 in float64, not exactly
    _one_state(rows, 1 - 1e-12, [1.0])
    with pytest.raises(qm.ProblemError, match=r"^gamma: 0.9999999999999999 with rows that sum to 1 only within"):
        _one_state(rows, 1 - 1e-16, [1.0])
    assert _one_state([[1.0]], 1 - 1e-16, [1.0]).contraction == 1 - 1e-16   # exact rows: gamma itself


def test_the_row_sum_error_is_the_documented_bound_and_holds_exactly():
    """``row_sum_error`` is docs/TOLERANCES.md's ``d + (m - 1) eps (1 + d)`` (written out in
    brute.documented_row_sum_error), ``contraction`` is gamma times ``1 + row_sum_error`` rounded up,
    and the bound holds in exact arithmetic on random rows of up to 40 slots."""
    rng = np.random.default_rng(3)
    for K in (1, 2, 3, 7, 40):
        prob = rng.dirichlet(np.ones(K) * 0.3, size=(5, 3))
        prob[0, 0] = 0.0
        prob[0, 0, 0] = 1.0
        p = qm.Problem(next_state=rng.integers(0, 5, size=(5, 3, K)), prob=prob,
                       source_rewards=rng.normal(size=(1, 5, 3, K)), terminal=np.zeros(5, bool),
                       initial=np.eye(5)[0], gamma=0.9)
        assert p.row_sum_error == documented_row_sum_error(p)
        assert p.contraction == documented_contraction(p)
        exact = max(abs(sum(Fraction(float(x)) for x in row) - 1) for row in p.prob.reshape(-1, K))
        assert exact <= Fraction(p.row_sum_error)
        if K == 1:   # one slot: the float sum is the row itself, so the bound is exact
            assert Fraction(p.row_sum_error) == exact


@pytest.mark.parametrize("off", [1e-12, 9.9e-10, -9.9e-10])
def test_normalising_keeps_the_support_and_the_callers_array(off):
    prob = np.array([[[0.25, 0.75 + off, 0.0]]])
    given = prob.copy()
    p = qm.Problem(next_state=np.zeros((1, 1, 3), np.int64), prob=prob, source_rewards=np.ones((1, 1, 1, 3)),
                   terminal=np.array([False]), initial=np.array([1.0]), gamma=0.9)
    assert np.array_equal(prob, given) and not p.prob.flags.writeable
    assert np.array_equal(p.lite_model, prob > 0)
    assert abs(p.prob.sum() - 1.0) <= 2 * np.finfo(float).eps
    near = np.array([[[0.25, 0.75 + 2e-16, 0.0]]])   # within rounding: kept bit for bit
    q = qm.Problem(next_state=np.zeros((1, 1, 3), np.int64), prob=near, source_rewards=np.ones((1, 1, 1, 3)),
                   terminal=np.array([False]), initial=np.array([1.0]), gamma=0.9)
    assert np.array_equal(q.prob, near)


def test_a_start_distribution_within_the_tolerance_is_normalised():
    init = np.array([0.5, 0.5 - 9e-10])
    p = qm.Problem(next_state=np.zeros((2, 1, 1), np.int64), prob=np.ones((2, 1, 1)), source_rewards=np.ones((1, 2, 1, 1)),
                   terminal=np.zeros(2, bool), initial=init, gamma=0.9)
    assert p.initial.sum() == 1.0 and p.initial[0] > 0.5
    assert init[1] == 0.5 - 9e-10


# ---- the property test: every edge of the tolerances against the exact oracle ----------------
#: Discounts of the edge problems: up to 1 - 1e-6 (the rational oracle stays fast there).
_GAMMAS = [0.5, 0.9, 0.99, 0.999, 1 - 1e-6]


def _nudge(row: np.ndarray, ulps: int, k: int) -> np.ndarray:
    """``row`` with slot ``k`` moved by ``ulps`` units in its last place (up or down)."""
    out = row.copy()
    for _ in range(abs(ulps)):
        out[k] = np.nextafter(out[k], np.inf if ulps > 0 else 0.0)
    return out


@st.composite
def edge_problems(draw):
    """Tiny problems whose non-terminal rows sit at the edges validation accepts: scaled to a mass
    of ``1 + t ROW_SUM_TOL`` (``t`` up to +-0.99), nudged by a few ulps, or as drawn; one-sign
    rewards far from 0 (the rows' missing mass then costs most), terminal rows of probability 0 or
    self-loops, and discounts up to 1 - 1e-6."""
    S = draw(st.integers(1, 4))
    A = draw(st.integers(1, 3))
    K = draw(st.integers(1, 3))
    n = draw(st.integers(1, 2))
    gamma = draw(st.sampled_from(_GAMMAS))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    det = draw(st.booleans())
    nxt = rng.integers(0, S, size=(S, A, K))
    if det:
        prob = np.zeros((S, A, K))
        prob[np.arange(S)[:, None], np.arange(A)[None, :], rng.integers(0, K, size=(S, A))] = 1.0
    else:
        prob = rng.dirichlet(np.ones(K), size=(S, A))
    edge = draw(st.sampled_from(["tolerance", "ulps", "mixed", "as drawn"]))
    for s in range(S):
        for a in range(A):
            kind = edge if edge != "mixed" else ("tolerance", "ulps", "as drawn")[int(rng.integers(3))]
            if kind == "tolerance":
                prob[s, a] *= 1.0 + float(rng.uniform(-0.99, 0.99)) * ROW_SUM_TOL
            elif kind == "ulps":
                k = int(np.argmax(prob[s, a]))
                prob[s, a] = _nudge(prob[s, a], int(rng.integers(-4, 5)), k)
    n_term = draw(st.integers(0, S - 1))
    term = np.zeros(S, bool)
    term[rng.permutation(S)[:n_term]] = True
    if draw(st.booleans()):
        prob[term] = 0.0
    sign = draw(st.sampled_from(["positive", "negative", "signed"]))
    base = {"positive": 1.0, "negative": -1.0, "signed": 0.0}[sign]
    rew = base + rng.uniform(-1.0, 1.0, size=(n, S, A, K)) * (1e-6 if draw(st.booleans()) else 0.5)
    weights = [float(w) for w in rng.choice([-1.0, 0.5, 1.0, 2.0], size=n)]
    init = np.zeros(S)
    init[rng.choice(np.flatnonzero(~term))] = 1.0
    return qm.Problem(next_state=nxt, prob=prob, source_rewards=rew, terminal=term, initial=init, gamma=gamma,
                      combination=qm.Linear(weights), max_steps=50, name="edge")


@pytest.mark.parametrize("method", ["qm", "mqm", "iqm exact", "imqm widened"])
@given(p=edge_problems())
def test_bounds_pruning_and_claims_hold_exactly_at_the_edges_of_the_tolerances(method, p):
    """At the edges of every tolerance validation accepts: the bounds contain the stored problem's
    exact Q*, no optimal action is pruned, and a zero-shot claim's policy is within its epsilon.
    The interval methods run on the exact model (``lo = hi = p``, whose sums may exceed 1 by
    ulps: no distribution inside) and on intervals widened by 0.05."""
    V, Q, evaluate = _exact_q(p)
    method, _, kind = method.partition(" ")
    kw = {}
    if kind:
        kw["intervals"] = qm.bounds.intervals.IntervalModel.exact(p) if kind == "exact" else \
            qm.bounds.intervals.IntervalModel.widened(p, 0.05)
    # 20,000 sweeps converge below gamma 0.999; at 1 - 1e-6 they are a cut, whose proven widening the
    # containment checks too
    b = qm.compute_bounds(p, method, stop="tolerance", max_sweeps=20_000, **kw)
    assert b.sound and np.isfinite(b.ub).all() and np.isfinite(b.lb).all()
    _contains(p, b, Q)
    pr = qm.prune(p, b)
    for s in np.flatnonzero(~p.terminal):
        best = max(Q[s])
        for a in range(p.A):
            if Q[s][a] == best:
                assert pr.keep[s, a], (s, a)
    if pr.zero_shot:
        Vpi = evaluate([int(a) for a in pr.policy])
        start = np.flatnonzero(p.initial > 0)
        assert max(V[s] - Vpi[s] for s in start) <= Fraction(pr.zero_shot_epsilon)
    opt = qm.value_iteration(p, max_sweeps=20_000)
    for s in np.flatnonzero(~p.terminal):
        for a in range(p.A):
            assert abs(Fraction(float(opt.q[s, a])) - Q[s][a]) <= Fraction(opt.error)


# ---- user Q-variants ---------------------------------------------------------------------
def _terminal_switch():
    """Issue #35's smallest case: state 0 is terminal in the sources' model and live in the target,
    where both actions loop at -1 (gamma 0.9: Q* = -10); the user's variants hold +100 there."""
    ns = np.zeros((2, 2, 1), np.int64)
    ns[1] = 1
    R = np.zeros((1, 2, 2, 1))
    R[0, 0] = -1.0
    kw = dict(next_state=ns, prob=np.ones((2, 2, 1)), source_rewards=R, gamma=0.9)
    target = qm.Problem(terminal=np.array([False, True]), initial=np.array([1.0, 0.0]), **kw)
    source = qm.Problem(terminal=np.array([True, False]), initial=np.array([0.0, 1.0]), **kw)
    q = np.array([[[100.0, 100.0], [0.0, 0.0]]])
    return target, source, QVariants(q_star=q, q_mu=q.copy(), error_star=np.zeros(1), error_mu=np.zeros(1))


def test_user_variants_at_the_sources_terminal_rows_are_read_as_zero():
    target, source, var = _terminal_switch()
    with pytest.warns(qm.errors.TerminalValuesWarning, match=r"^variants.q_star\[0, 0, 0\] is 100.0 at a terminal"):
        b = qm.mqm_bounds(target, source_problem=source, variants=var)
    assert b.sound
    assert (b.lb[0] <= -10).all() and (b.ub[0] >= -10).all()
    assert var.q_star[0, 0, 0] == 100.0            # the caller's tables are not written


def test_the_widening_covers_what_user_variants_hold_at_terminal_rows():
    """The lower-level path, without mqm_bounds' check: variant_widening's D is the distance from
    the tables as supplied, so the start built from them still contains Q*."""
    from qmanip.bounds.start import initial_bounds
    from qmanip.bounds.shift import dynamics_shift, variant_widening

    target, source, var = _terminal_switch()
    wd = variant_widening(target, var, dynamics_shift(source, target), source)
    ub0, lb0, _, sound = initial_bounds(target, var, widening=wd)
    assert sound and (lb0[0] <= -10).all() and (ub0[0] >= -10).all()


def test_user_variants_are_checked_before_any_work():
    p = qm.domains.make("dollar-euro")
    var = qm.source_variants(p)
    good = dict(q_star=var.q_star, q_mu=var.q_mu, error_star=var.error_star, error_mu=var.error_mu)
    n, S, A = var.q_star.shape
    bad_q = var.q_star.copy()
    bad_q[1, 3, 2] = np.nan
    crossed = var.q_mu.copy()
    live = int(np.flatnonzero(~p.terminal)[0])
    crossed[0, live, 1] = var.q_star[0, live, 1] + 1.0
    cases = [
        (dict(q_star=var.q_star[:, :5]), rf"^variants.q_star: expected numbers of shape \({n}, {S}, {A}\)"),
        (dict(q_star=bad_q), r"^variants.q_star\[1, 3, 2\]: nan is not finite"),
        (dict(error_mu=np.array([0.0, -1e-9])), r"^variants.error_mu\[1\]: -1e-09 is not a finite error >= 0"),
        (dict(error_star=np.zeros(3)), rf"^variants.error_star: expected shape \({n},\), got \(3,\)"),
        (dict(q_mu=crossed), rf"^variants: q_mu\[0, {live}, 1\] = .* exceeds q_star\[0, {live}, 1\]"),
    ]
    for change, says in cases:
        with pytest.raises(ValueError, match=says):
            qm.mqm_bounds(p, variants=QVariants(**{**good, **change}))
    with pytest.raises(ValueError, match=r"^variants: expected a qmanip.solve.QVariants, got tuple"):
        qm.mqm_bounds(p, variants=(var.q_star, var.q_mu))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        b = qm.mqm_bounds(p, variants=var)          # the solver's own variants pass silently
    assert b.sound


# ---- models that cannot prove anything about this problem ----------------------------------
def test_a_lite_model_missing_a_successor_is_not_proven_sound():
    """A lite model without a slot of positive probability bounds another MDP: sound=False. A pair it
    knows nothing of (allow_unknown) keeps its start, sized over the problem's own slots too."""
    from brute import make_problem

    p = make_problem(np.random.default_rng(4), S=6, A=2, K=3, n=1, gamma=0.9, n_term=1)
    s, a, k = map(int, np.argwhere(p.read_slots() & (p.read_slots().sum(axis=2) > 1)[:, :, None])[0])
    lite = np.array(p.lite_model)
    lite[s, a, k] = False
    for method in ("qm", "mqm"):
        assert qm.compute_bounds(p, method, lite_model=p.lite_model.copy()).sound
        assert not qm.compute_bounds(p, method, lite_model=lite).sound
    empty = np.array(p.lite_model)
    empty[s, a] = False
    b = qm.qm_bounds(p, lite_model=empty, allow_unknown=True)
    _, Q, _ = _exact_q(p)
    assert b.sound
    _contains(p, b, Q)


def test_intervals_that_miss_the_problems_rows_are_not_proven_sound():
    from brute import make_problem

    p = make_problem(np.random.default_rng(5), S=6, A=2, K=3, n=1, gamma=0.9, n_term=1)
    ex = qm.bounds.intervals.IntervalModel.exact(p)
    assert qm.qm_bounds(p, intervals=ex).sound
    s, a = map(int, np.argwhere((p.prob > 0).sum(axis=2) > 1)[0])
    lo, hi = ex.lo.copy(), ex.hi.copy()
    k = int(np.argmax(p.prob[s, a]))
    lo[s, a, k] = hi[s, a, k] = np.nextafter(p.prob[s, a, k], 0.0)   # one ulp below the row
    off = qm.bounds.intervals.IntervalModel(lo, hi, ex.miss_hi.copy())
    assert not qm.qm_bounds(p, intervals=off).sound
    assert not qm.mqm_bounds(p, intervals=off).sound


def test_a_stochastic_policy_within_the_tolerance_is_normalised_and_its_error_holds():
    from brute import make_problem

    p = make_problem(np.random.default_rng(6), S=5, A=3, K=2, n=1, gamma=0.99, n_term=1)
    w = np.full((p.S, p.A), 1 / 3)
    w[:, 0] += 9e-10                               # rows of mass 1 + 9e-10: normalised
    for method in ("linear", "iterative"):
        sol = qm.evaluate_policy(p, w, method=method)
        exact = _exact_policy_q(p, w / w.sum(axis=1, keepdims=True))
        for s in np.flatnonzero(~p.terminal):
            for a in range(p.A):
                assert abs(Fraction(float(sol.q[s, a])) - exact[s][a]) <= Fraction(sol.error)


def _exact_policy_q(p, w):
    """Exact Q^pi of the stochastic policy ``w`` (rational Gaussian elimination on ``S`` states)."""
    S, A, K = p.next_state.shape
    g = Fraction(p.gamma)
    W = [[Fraction(float(x)) for x in row] for row in w]
    T = [[{} for _ in range(A)] for _ in range(S)]
    r = [[Fraction(0)] * A for _ in range(S)]
    R = p.target_reward
    for s in range(S):
        if p.terminal[s]:
            continue
        for a in range(A):
            for k in range(K):
                pk = Fraction(float(p.prob[s, a, k]))
                if pk:
                    s2 = int(p.next_state[s, a, k])
                    T[s][a][s2] = T[s][a].get(s2, Fraction(0)) + pk
                    r[s][a] += pk * Fraction(float(R[s, a, k]))
    M = [[Fraction(int(i == j)) for j in range(S)] + [Fraction(0)] for i in range(S)]
    for s in range(S):
        if p.terminal[s]:
            continue
        for a in range(A):
            for s2, pk in T[s][a].items():
                M[s][s2] -= g * W[s][a] * pk
            M[s][S] += W[s][a] * r[s][a]
    for c in range(S):
        piv = next(i for i in range(c, S) if M[i][c] != 0)
        M[c], M[piv] = M[piv], M[c]
        for i in range(S):
            if i != c and M[i][c] != 0:
                f = M[i][c] / M[c][c]
                M[i] = [x - f * y for x, y in zip(M[i], M[c])]
    V = [M[i][S] / M[i][i] for i in range(S)]
    return [[Fraction(0) if p.terminal[s] else r[s][a] + g * sum(pk * V[s2] for s2, pk in T[s][a].items())
             for a in range(A)] for s in range(S)]


# ---- the documented formulas, stated (a loosened or dropped term fails them) -------------------
def _stochastic(seed=7, **kw):
    from brute import make_problem

    args = dict(S=6, A=3, K=3, n=2, gamma=0.9, n_term=1)
    args.update(kw)
    return make_problem(np.random.default_rng(seed), args["S"], args["A"], args["K"], args["n"], args["gamma"],
                        args["n_term"], combination=kw.get("combination"))


def _with_row_error(p, d):
    """``p`` pretending its rows sum to 1 only within ``d``: what the margins are computed from, made
    large enough for a term's sign or a dropped operand to show."""
    from dataclasses import replace

    q = replace(p)
    object.__setattr__(q, "row_sum_error", d)
    object.__setattr__(q, "contraction", float(np.nextafter(p.gamma * (1 + d), np.inf)))
    return q


def test_the_row_sum_allowance_is_the_documented_formula():
    """``2 d r / ((1 - c) (1 - gamma))``, ``r`` the largest ``|target reward|`` on the rows' slots plus
    the noise bound; with intervals, their unseen rewards' bounds count in ``r`` too."""
    from qmanip.bounds.intervals import IntervalModel
    from qmanip.bounds.iteration import row_sum_allowance

    base = _with_row_error(_stochastic(), 1e-6)
    read = float(np.abs(base.target_reward[base.read_slots()]).max())
    d, c, g = 1e-6, base.contraction, base.gamma

    def want(r):
        return 2 * d * r / ((1 - c) * (1 - g))
    assert row_sum_allowance(base) == pytest.approx(want(read), rel=1e-12)
    noisy = _with_row_error(base.replace(combination=qm.Noisy(qm.Linear([1, 1]), -0.7, 0.2)), 1e-6)
    assert row_sum_allowance(noisy) == pytest.approx(want(read + 0.7), rel=1e-12)
    iv = IntervalModel.widened(base, 0.05)
    for r_lo, r_hi, r in ((-50.0, 1.0, 50.0), (-1.0, 60.0, 60.0), (-0.0, 0.0, read)):
        model = IntervalModel(iv.lo, iv.hi, iv.miss_hi, r_lo, r_hi)
        assert row_sum_allowance(base, model) == pytest.approx(want(r), rel=1e-12), (r_lo, r_hi)
    assert row_sum_allowance(qm.domains.make("dollar-euro", sbf=1)) == 0.0   # deterministic rows: no pass, no term


@pytest.mark.parametrize("stop", ["tolerance", "decisions"])
def test_interval_margins_price_the_rows_at_the_unseen_rewards_bounds(stop):
    """Q-M over intervals whose unseen rewards reach 80: the margin carries the rows' allowance at
    80, on both stop paths (the settling check too)."""
    from qmanip.bounds.intervals import IntervalModel
    from qmanip.bounds.iteration import row_sum_allowance
    from qmanip.solve.solvers import rounding_allowance

    p = _with_row_error(_stochastic(), 1e-7)
    iv = IntervalModel.widened(p, 0.05)
    iv = IntervalModel(iv.lo, iv.hi, iv.miss_hi, -80.0, 2.0)
    b = qm.qm_bounds(p, intervals=iv, stop=stop, tol=1e-10)
    live = ~p.terminal
    inner_ub, inner_lb = b.ub[live] - b.margin, b.lb[live] + b.margin
    scale = max(inner_ub.max(), -inner_ub.min(), inner_lb.max(), -inner_lb.min())
    g = p.gamma
    rows = row_sum_allowance(p, iv)
    assert rows == pytest.approx(2 * 1e-7 * 80 / ((1 - p.contraction) * (1 - g)), rel=1e-12)
    want = g * b.residual / (1 - g) + rounding_allowance(scale, 4 * p.K + 10, g) + rows
    assert b.margin == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize("extreme", ["ub max", "ub min", "lb max", "lb min"])
def test_the_rounding_allowance_reads_the_largest_magnitude_of_either_bound(extreme):
    """widen's scale is ``max(ub.max, -ub.min, lb.max, -lb.min)``: each of the four, made the
    largest in turn, sets the allowance."""
    from dataclasses import replace

    from qmanip.bounds.iteration import sweep_model, widen
    from qmanip.solve.solvers import rounding_allowance

    p = _stochastic()
    ub, lb = np.full((p.S, p.A), 1.0), np.full((p.S, p.A), -1.0)
    which = {"ub max": (ub, 0, 500.0), "ub min": (ub, 1, -600.0), "lb max": (lb, 2, 700.0), "lb min": (lb, 3, -800.0)}
    table, s, value = which[extreme]
    table[s, 0] = value
    m = widen(replace(sweep_model(p, p.lite_model), rows=0.0), ub.copy(), lb.copy(), 0.0)
    assert m == rounding_allowance(abs(value), 2, p.gamma)


def test_a_user_start_names_the_entry_it_refuses():
    p = _stochastic()
    ub0 = np.zeros((p.S, p.A))
    ub0[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"^start.ub0\[1, 2\]: nan is not finite$"):
        qm.mqm_bounds(p, start=(ub0, 0.0))


def test_a_pair_the_lite_model_knows_nothing_of_starts_over_the_problems_own_rewards():
    """The unknown pair's successors pay 50, more than any slot the lite model keeps: its start (and
    so its bounds) must reach that, or they miss Q*."""
    p = _stochastic()
    s = int(np.flatnonzero(~p.terminal)[0])
    rew = np.array(p.source_rewards)
    rew[:, s, 0] = 25.0       # two sources of 25: a target of 50 on every slot of (s, 0)
    p = p.replace(source_rewards=rew)
    lite = np.array(p.lite_model)
    lite[s, 0] = False
    b = qm.qm_bounds(p, lite_model=lite, allow_unknown=True, stop="tolerance")
    _, Q, _ = _exact_q(p)
    assert b.sound
    _contains(p, b, Q)


def test_covers_counts_unseen_mass_and_reads_live_rows_only():
    """An interval model may leave a successor out of every interval (``hi == 0``) as long as its
    mass is within the unseen mass: covered, and not covered once that mass exceeds it. Intervals
    at terminal rows, never read, may hold anything."""
    from qmanip.bounds.intervals import IntervalModel
    from qmanip.bounds.start import covers

    p = _stochastic()
    ex = IntervalModel.exact(p)
    s, a = map(int, np.argwhere(((p.prob > 0).sum(axis=2) > 1) & ~p.terminal[:, None])[0])
    k = int(np.flatnonzero(p.prob[s, a] > 0)[0])
    lo, hi, miss = ex.lo.copy(), ex.hi.copy(), ex.miss_hi.copy()
    lo[s, a, k] = hi[s, a, k] = 0.0
    miss[s, a] = p.prob[s, a, k]
    assert covers(p, None, IntervalModel(lo, hi, miss))
    miss[s, a] = np.nextafter(p.prob[s, a, k], 0.0)
    assert not covers(p, None, IntervalModel(lo, hi, miss))
    t = int(np.flatnonzero(p.terminal)[0])
    lo, hi = ex.lo.copy(), ex.hi.copy()
    lo[t], hi[t] = 0.25, 0.5                      # a terminal row's intervals: never read
    assert covers(p, None, IntervalModel(lo, hi, ex.miss_hi.copy()))


def test_checked_variants_zero_the_terminal_rows_of_every_table():
    from qmanip.solve.solvers import check_variants

    p = _stochastic(combination=qm.Power([1, 1], 3))
    var = qm.source_variants(p, absolute=True)
    t = int(np.flatnonzero(p.terminal)[0])
    dirty = {name: np.array(getattr(var, name)) for name in ("q_star", "q_mu", "q_abs")}
    for q in dirty.values():
        q[:, t] = 3.0
    from dataclasses import replace

    with pytest.warns(qm.TerminalValuesWarning, match=rf"^variants.q_star\[0, {t}, 0\] is 3.0"):
        out = check_variants(p, replace(var, **dirty))
    for name in dirty:
        got = getattr(out, name)
        assert (got[:, t] == 0).all() and np.array_equal(np.delete(got, t, axis=1), np.delete(dirty[name], t, axis=1))
    bad = dirty["q_abs"].copy()
    bad[0, 0, 0] = np.inf
    with pytest.raises(ValueError, match=r"^variants.q_abs\[0, 0, 0\]: inf is not finite"):
        check_variants(p, replace(var, q_abs=bad))
    with pytest.raises(ValueError, match=r"^variants.q_abs: expected numbers of shape"):
        check_variants(p, replace(var, q_abs=dirty["q_abs"][:, :2]))


def test_q_mu_may_exceed_q_star_by_their_two_errors_together():
    from dataclasses import replace

    from qmanip.solve.solvers import check_variants

    p = _stochastic()
    var = qm.source_variants(p)
    s = int(np.flatnonzero(~p.terminal)[0])
    q_mu = np.array(var.q_mu)
    q_mu[0, s, 0] = var.q_star[0, s, 0] + 0.25      # within error_star + error_mu = 0.1 + 0.2
    ok = replace(var, q_mu=q_mu, error_star=np.full(p.n_sources, 0.1), error_mu=np.full(p.n_sources, 0.2))
    check_variants(p, ok)
    with pytest.raises(ValueError, match="exceeds q_star"):
        check_variants(p, replace(ok, error_mu=np.full(p.n_sources, 0.1)))


def test_a_policys_contraction_is_the_problems_times_its_rows_mass():
    """An (S, A) policy of one-hot rows evaluates with the problem's contraction itself; rows that
    sum to 1 within ``e`` (rounding) with ``c (1 + e)`` rounded up; the error states both."""
    from qmanip.solve.solvers import _policy_weights

    p = _stochastic(gamma=0.99)
    onehot = np.eye(p.A)[np.zeros(p.S, int)]
    assert _policy_weights(p, onehot)[1] == p.contraction
    w = np.full((p.S, p.A), 1 / 3)
    got, c = _policy_weights(p, w)
    from brute import EPS

    live = ~p.terminal
    d = float(np.abs(w.sum(axis=1)[live] - 1).max())
    e = d + (p.A - 1) * EPS * (1 + d)
    assert c == float(np.nextafter(p.contraction * (1 + e), np.inf)) and c > p.contraction
    near = _one_state([[1.0]], 1 - 1e-16, [1.0])         # gamma next to 1, rows exact
    with pytest.raises(ValueError, match=r"^policy: rows that sum to 1 only within .* leave no proven finite Q\^pi"):
        _policy_weights(near, np.array([[1.0 - 2e-16]]))


def test_a_stochastic_policys_error_counts_its_actions_terms():
    """The linear evaluation's error is ``rho / (1 - c) + (K + A + 2) 4 eps max(scale, 1) / (1 - c)``
    for a stochastic policy, ``K + 2`` for a deterministic one."""
    from qmanip import kernels
    from qmanip.solve.solvers import _policy_weights

    from brute import EPS

    p = _stochastic(gamma=0.95)
    small = p.replace(source_rewards=0.1 * p.source_rewards)
    w = np.zeros((p.S, p.A))
    w[:, :2] = 0.5          # two actions a row: stochastic, with fewer nonzero weights than actions
    _, c = _policy_weights(small, w)
    sol = qm.evaluate_policy(small, w, method="linear")
    r = small.target_reward
    S, A, K = p.next_state.shape
    model = kernels.slot_model(small.next_state, small.prob, r, small.terminal)
    _, _, _, rho = kernels.expect_iterate(model, small.gamma, sol.q, 0.0, 1, kernels.chunks_for(S, A, K),
                                           policy=_policy_weights(small, w)[0])
    scale = max(float(np.abs(sol.q).max()), float(np.abs(r[small.read_slots()]).max()))
    assert sol.error == rho / (1 - c) + (K + A + 2) * 4 * EPS * max(scale, 1.0) / (1 - c)


@settings(max_examples=40, deadline=None)
@given(pair=st.integers(0, 2**31))
def test_the_widening_carries_the_rows_sums_as_its_twin_does(pair):
    """With row-sum errors made large (1e-4 and 2e-4), the widening equals the twin's, which adds
    ``(d_t + d_s)(max |g| + gamma eta)`` to ``e`` and takes the target's contraction as the
    fixed point's discount."""
    import twins

    from brute import make_problem, shifted_problem
    from qmanip.bounds.shift import dynamics_shift, variant_widening

    from dataclasses import replace

    rng = np.random.default_rng(pair)
    src = make_problem(rng, 5, 2, 2, 2, 0.9, 1)
    # a target with a successor the source lacks (its extremes differ) and a terminal flag switched
    # (pairs with no source row, whose extremes are infinite and skipped)
    gained = shifted_problem(rng, src, 0.2, extra=1, flip=1)
    # and one that loses a successor of every pair with two (the source's extremes are its own)
    prob = np.array(src.prob)
    for s_ in range(src.S):
        for a in range(src.A):
            live = np.flatnonzero(prob[s_, a] > 0)
            if len(live) > 1 and not src.terminal[s_]:
                prob[s_, a, live[-1]] += prob[s_, a, live[0]]
                prob[s_, a, live[0]] = 0.0
    lost = src.replace(prob=prob)
    v = qm.source_variants(src, tol=1e-12)
    v = replace(v, error_star=v.error_star + 0.05, error_mu=v.error_mu + 0.03)   # the eta terms show
    src = _with_row_error(src, 2e-4)
    for tgt in (_with_row_error(gained, 1e-4), _with_row_error(lost, 1e-4)):
        eps = dynamics_shift(src, tgt)
        d_star, d_mu = variant_widening(tgt, v, eps, src, tol=1e-13)
        for i in range(tgt.n_sources):
            for got, q, err, pick in ((d_star[i], v.q_star[i], v.error_star[i], np.max),
                                      (d_mu[i], v.q_mu[i], v.error_mu[i], np.min)):
                want = twins.variant_widening(tgt, src, i, q, float(err), eps, pick, rows=3e-4, gamma=tgt.contraction)
                scale = max(1.0, float(np.abs(want).max()))
                assert np.abs(got - want).max() <= 1e-9 * scale, np.abs(got - want).max()
