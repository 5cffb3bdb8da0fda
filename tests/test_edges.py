"""Edges the mutation run at 1c66ccb found no test for (DEVELOPERS.md, "Mutation testing"): a
user's lite model reaching prune's reachability and scale, the dispatcher's default and its
interval methods, a reward with one infinite end, terminal values, an interval model whose unseen
mass is exactly 1."""

import numpy as np
import pytest

import qmanip as qm
from qmanip.bounds.intervals import IntervalModel
from qmanip.bounds.pruning import value_scale


def _hidden_state_problem():
    """State 0 loops on itself (deterministic, so its bounds meet); its second slot, of probability
    0, leads to state 1, whose stochastic action leaves its bounds apart, and its reward is 20:
    only a lite model that marks that slot reaches state 1."""
    nxt = np.array([[[0, 1]], [[1, 2]], [[2, 2]]])
    prob = np.array([[[1.0, 0.0]], [[0.5, 0.5]], [[1.0, 0.0]]])
    rew = np.array([[[[1.0, 20.0]], [[3.0, -2.0]], [[0.0, 0.0]]]])
    p = qm.Problem(next_state=nxt, prob=prob, source_rewards=rew, terminal=[False, False, True],
                   initial=[1.0, 0.0, 0.0], gamma=0.9)
    wide = p.lite_model.copy()
    wide[0, 0, 1] = True
    return p, wide


def test_prune_reads_reachability_and_the_value_scale_through_the_given_lite_model():
    p, wide = _hidden_state_problem()
    b = qm.qm_bounds(p, stop="tolerance")          # bounds of the file's own support
    narrow, through = qm.prune(p, b), qm.prune(p, b, lite_model=wide)
    assert narrow.bounds_meet and narrow.zero_shot    # state 1 is never reached: the bounds meet
    assert not through.bounds_meet and not through.zero_shot  # through the lite model it is, and they do not
    assert through.zero_shot_epsilon > narrow.zero_shot_epsilon
    assert through.value_scale == value_scale(p, wide) > value_scale(p) == narrow.value_scale


def test_compute_bounds_is_m_q_m_by_default_and_the_interval_methods_ask_for_intervals():
    p, _ = _hidden_state_problem()
    np.testing.assert_array_equal(qm.compute_bounds(p).ub, qm.mqm_bounds(p).ub)
    for method in ("iqm", "imqm"):
        with pytest.raises(ValueError, match=rf"^method: '{method}' needs intervals= \(an IntervalModel\)$"):
            qm.compute_bounds(p, method)


@pytest.mark.parametrize("end", [np.inf, -np.inf, np.nan])
def test_a_reward_with_one_non_finite_entry_is_refused(end):
    p, _ = _hidden_state_problem()
    r = np.array(p.target_reward)
    r[1, 0, 1] = end
    with pytest.raises(ValueError, match="^reward: contains non-finite values$"):
        qm.value_iteration(p, r)


def test_value_iteration_gives_state_values_zero_at_terminals():
    p, _ = _hidden_state_problem()
    sol = qm.value_iteration(p)
    assert sol.v[2] == 0.0 and p.terminal[2]
    np.testing.assert_array_equal(sol.v[:2], sol.q[:2].max(axis=1))


def test_an_unseen_mass_of_exactly_one_is_in_range():
    p, _ = _hidden_state_problem()
    lo, hi = np.zeros(p.next_state.shape), np.ones(p.next_state.shape)
    IntervalModel(lo, hi, np.ones((p.S, p.A))).validate(p)
    miss = np.ones((p.S, p.A))
    miss[1, 0] = 1.0 + 1e-12  # the entry out of range is named, not the first one at 1
    with pytest.raises(qm.ProblemError, match=r"^intervals\.miss_hi\[1, 0\]: not in \[0, 1\]$"):
        IntervalModel(lo, hi, miss).validate(p)


def _random(seed=0):
    return qm.domains.make("random", S=40, A=3, K=3, seed=seed)


def test_source_variants_continue_from_a_start_and_count_its_sweeps():
    p = _random()
    coarse = qm.source_variants(p, tol=1e-3)
    fresh = qm.source_variants(p, tol=1e-11)
    more = qm.source_variants(p, tol=1e-11, start=coarse)
    assert coarse.sweeps > 0 and more.sweeps > coarse.sweeps
    assert more.sweeps - coarse.sweeps < fresh.sweeps  # it went on from the coarse tables,
    assert not np.array_equal(more.q_star, fresh.q_star)  # so its last bits are its own
    for a, b, e in ((more.q_star, fresh.q_star, more.error_star + fresh.error_star),
                    (more.q_mu, fresh.q_mu, more.error_mu + fresh.error_mu)):
        assert (np.abs(a - b).max(axis=(1, 2)) <= e).all()
    # a start whose tables are not one block (the copy path) gives the same values
    apart = qm.solve.QVariants(q_star=coarse.q_star.copy(), q_mu=coarse.q_mu.copy(), error_star=coarse.error_star,
                              error_mu=coarse.error_mu, sweeps=coarse.sweeps)
    again = qm.source_variants(p, tol=1e-11, start=apart)
    np.testing.assert_array_equal(again.q_star, more.q_star)
    np.testing.assert_array_equal(again.q_mu, more.q_mu)
    assert again.sweeps == more.sweeps


def test_source_variants_take_their_evaluation_sweeps_and_absolute_values_as_asked():
    p = _random(1)
    mpi, vi = qm.source_variants(p), qm.source_variants(p, evals=0)
    assert vi.sweeps > mpi.sweeps  # plain value iteration needs more full sweeps
    assert mpi.q_abs is None
    absolute = qm.source_variants(p, tol=1e-3, absolute=True)
    for i, R in enumerate(p.source_rewards):
        np.testing.assert_array_equal(absolute.q_abs[i], qm.value_iteration(p, np.abs(R), tol=1e-3).q)


@pytest.mark.parametrize("low,high", [(-0.2, 0.3), (-0.3, -0.1), (0.1, 0.4)])
def test_the_noisy_start_is_shifted_by_each_end_times_its_horizon(low, high):
    """M-Q-M's start for a noisy target: the noise-free one moved by ``high h_hi`` and ``low h_lo``
    (plus the margin): ``infinite`` takes ``1 / (1 - gamma)`` for an end that can only add up
    (``high > 0``, ``low < 0``) and 1 for the other (its first step alone, an episode may end
    there); ``episode`` takes the paper's ``(1 - gamma^T) / (1 - gamma)`` for both."""
    from qmanip.bounds.start import initial_bounds

    p = _random(2)
    noisy = p.replace(combination=qm.Noisy(p.combination, low, high))
    var = qm.source_variants(p)
    g, live = p.gamma, ~p.terminal
    ub, lb, margin, _ = initial_bounds(p, var)
    horizon = {"infinite": (1 / (1 - g) if high > 0 else 1.0, 1 / (1 - g) if low < 0 else 1.0),
               "episode": ((1 - g ** p.max_steps) / (1 - g),) * 2}
    for mode, (h_hi, h_lo) in horizon.items():
        nub, nlb, nmargin, _ = initial_bounds(noisy, var, noise_horizon=mode)
        np.testing.assert_allclose((nub - nmargin)[live], (ub - margin)[live] + high * h_hi, rtol=0, atol=1e-12)
        np.testing.assert_allclose((nlb + nmargin)[live], (lb + margin)[live] + low * h_lo, rtol=0, atol=1e-12)


def test_the_widened_start_takes_each_term_at_its_end():
    """With a change of dynamics' widening ``(D_star, D_mu)``, M-Q-M's start is the Lemma's start
    (twins.py) of ``Q + sign(c) D`` for UB and of ``Q - sign(c) D`` for LB; a nonlinear target or
    misshapen variants are refused by name."""
    import twins
    from qmanip.bounds.start import initial_bounds

    p = _random(3).replace(combination=qm.Linear([1.5, -0.5]))
    var = qm.source_variants(p)
    rng = np.random.default_rng(0)
    d_star, d_mu = rng.random(var.q_star.shape), rng.random(var.q_mu.shape)
    ub, lb, margin, sound = initial_bounds(p, var, widening=(d_star, d_mu))
    c = np.array([1.5, -0.5])
    sign = np.sign(c)[:, None, None]
    want_ub = twins.mqm_start(c, var.q_star + sign * d_star, var.q_mu + sign * d_mu)[0]
    want_lb = twins.mqm_start(c, var.q_star - sign * d_star, var.q_mu - sign * d_mu)[1]
    live = ~p.terminal
    np.testing.assert_allclose((ub - margin)[live], want_ub[live], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose((lb + margin)[live], want_lb[live], rtol=1e-12, atol=1e-12)
    cubic = p.replace(combination=qm.Power([1.0, 1.0], 3))
    with pytest.raises(ValueError, match=r"^shift: a change of dynamics needs a linear combination \(the nonlinear "
                                         r"start is not a proven bound to widen\)$"):
        initial_bounds(cubic, qm.source_variants(cubic, absolute=True), widening=(d_star, d_mu))
    n, S, A = var.q_star.shape
    bad = qm.solve.QVariants(var.q_star[:, :, :1], var.q_mu[:, :, :1], var.error_star, var.error_mu)
    with pytest.raises(ValueError, match=rf"^variants: expected Q arrays of shape \({n}, {S}, {A}\), got "
                                         rf"\({n}, {S}, 1\)$"):
        initial_bounds(p, bad)


def test_a_lite_model_is_checked_by_shape_dtype_and_reach():
    p, wide = _hidden_state_problem()
    shape = p.next_state.shape
    for bad, got in ((wide.astype(np.int64), f"int64 {shape}"), (wide[:, :, :1], f"bool {shape[:2] + (1,)}")):
        with pytest.raises(ValueError, match=rf"^lite_model: expected bool array of shape \(3, 1, 2\), got "
                                             rf"{got.replace('(', '[(]').replace(')', '[)]')}$"):
            qm.mqm_bounds(p, lite_model=bad)
    holes = wide.copy()
    holes[1] = False  # the live state 1 has no successor; the terminal state 2's row does not count
    holes[2] = False
    with pytest.raises(ValueError, match=r"^lite_model\[1, 0\]: no reachable successor for a non-terminal "
                                         r"state-action$"):
        qm.mqm_bounds(p, lite_model=holes)


def test_the_shift_path_refuses_what_it_cannot_widen_and_reads_the_given_variants():
    from dataclasses import replace

    p = _random(4)
    msg = (r"^shift: a change of dynamics works from the sources' variants on a known support; it does not take "
           r"start=, intervals= or allow_unknown=True$")
    iv = IntervalModel(np.zeros(p.next_state.shape), np.ones(p.next_state.shape), np.zeros((p.S, p.A)))
    for kw in ({"intervals": iv}, {"allow_unknown": True}):
        with pytest.raises(ValueError, match=msg):
            qm.mqm_bounds(p, shift=0.1, **kw)
    var = qm.source_variants(p)
    loose = replace(var, error_star=var.error_star + 0.1, error_mu=var.error_mu + 0.1)
    assert qm.mqm_bounds(p, shift=0.1, variants=loose).shift_margin > qm.mqm_bounds(p, shift=0.1, variants=var).shift_margin


def test_the_nonlinear_start_carries_only_rounding_and_zero_terminal_rows():
    from qmanip.bounds.start import initial_bounds

    p = _random(5).replace(combination=qm.Power([1.0, 1.0], 3))
    ub, lb, margin, sound = initial_bounds(p, qm.source_variants(p, absolute=True))
    assert not sound and 0.0 < margin < 1e-9 * max(1.0, float(np.abs(ub).max()))
    assert not ub[p.terminal].any() and not lb[p.terminal].any() and p.terminal.any()
    with pytest.raises(ValueError, match=r"^variants: a nonlinear combination needs Q\*_\|R_i\| "
                                         r"\(source_variants\(\.\.\., absolute=True\)\)$"):
        initial_bounds(p, qm.source_variants(p))


@pytest.mark.parametrize("stop", ["tolerance", "decisions"])
def test_m_q_m_reads_the_given_variants_start_trace_and_allow_unknown(stop):
    from dataclasses import replace

    p, wide = _hidden_state_problem()
    plain = qm.mqm_bounds(p, stop=stop)
    holes = wide.copy()
    holes[1] = False
    qm.mqm_bounds(p, lite_model=holes, allow_unknown=True, stop=stop)  # allowed: no error
    var = qm.source_variants(p)
    loose = replace(var, error_star=var.error_star + 0.1, error_mu=var.error_mu + 0.1)
    assert qm.mqm_bounds(p, variants=loose).margin > qm.mqm_bounds(p, variants=var).margin
    assert qm.mqm_bounds(p, start=(plain.ub + 1.0, plain.lb - 1.0)).sound
    b = qm.mqm_bounds(p, trace=True)
    assert len(b.trace) == b.iterations > 0 and qm.mqm_bounds(p).trace is None
    import qmanip._deprecate as deprecate

    deprecate._WARNED.discard("Bounds.__iter__")   # warned once per process: this test needs the first time
    with pytest.warns(DeprecationWarning, match=r"returns Bounds; read the changes from its \.trace"):
        old, changes = b   # the tuple of earlier releases, for one release
    assert old is b and changes is b.trace


def test_auto_settles_exactly_as_decisions_on_a_large_problem():
    from qmanip.bounds.settle import SETTLE_MIN_SLOTS

    p = _random(6)
    big = qm.domains.make("random", S=SETTLE_MIN_SLOTS // 9 + 1, A=3, K=3, seed=6)
    assert big.next_state.size >= SETTLE_MIN_SLOTS > p.next_state.size
    for method in (qm.qm_bounds, qm.mqm_bounds):
        np.testing.assert_array_equal(method(big).ub, method(big, stop="decisions").ub)
        np.testing.assert_array_equal(method(p).ub, method(p, stop="tolerance").ub)


def test_an_unknown_stop_is_refused_with_the_choices():
    from qmanip.bounds.settle import STOPS

    p, _ = _hidden_state_problem()
    with pytest.raises(ValueError, match=rf"^stop: expected one of {', '.join(STOPS)}, got 'early'$"):
        qm.qm_bounds(p, stop="early")


@pytest.mark.parametrize("stop", ["tolerance", "decisions"])
def test_m_q_m_sweeps_over_a_wider_lite_model(stop):
    """A lite model that marks every slot reachable loosens M-Q-M: its bounds reach the twin's
    fixed point over that wider support (``stop="tolerance"``) or, widened, contain it
    (``"decisions"``, which stops early), and lie above the file's own M-Q-M bounds by a clear amount."""
    import twins
    from brute import make_problem

    p = make_problem(np.random.default_rng(0), 12, 3, 3, 2, 0.9, 2, combination=qm.Linear([1.0, -0.5]))
    wide = np.ones(p.next_state.shape, bool)
    assert not p.lite_model.all()
    var = qm.source_variants(p, tol=1e-14)
    start = twins.mqm_start(p.combination.weights, var.q_star, var.q_mu)
    fp = twins.fixed_point(lambda u, l: twins.qm(p.next_state, wide, p.target_reward, p.gamma, p.terminal, u, l,
                                                 monotone=True), start)
    b = qm.mqm_bounds(p, lite_model=wide, stop=stop, tol=1e-14)
    live = (~p.terminal)[:, None]
    ub, lb = b.ub - b.margin * live, b.lb + b.margin * live
    if stop == "tolerance":
        np.testing.assert_allclose(ub, fp[0], rtol=0, atol=1e-11)
        np.testing.assert_allclose(lb, fp[1], rtol=0, atol=1e-11)
    else:
        assert (b.ub >= fp[0] - 1e-11).all() and (b.lb <= fp[1] + 1e-11).all()
    own = qm.mqm_bounds(p, stop=stop, tol=1e-14)
    assert (b.ub - own.ub).max() > 0.1 and (own.lb - b.lb).max() > 0.1


def test_the_reward_range_and_the_absolute_maximum_at_their_edges():
    """One entry is a range of one value; no entry (or none selected) is the empty range, and an
    absolute maximum of 0; the scale is the larger end by magnitude, over the selected entries."""
    from qmanip.bounds.start import reward_range
    from qmanip.solve.solvers import _abs_max

    assert reward_range(np.array([3.0])) == (3.0, 3.0)
    assert reward_range(np.zeros(0)) == (np.inf, -np.inf)
    assert reward_range(np.array([1.0, 2.0]), np.zeros(2, bool)) == (np.inf, -np.inf)
    r = np.array([-3.0, 1.0, -7.0])
    assert _abs_max(r) == 7.0 and _abs_max(r, np.array([True, True, False])) == 3.0
    assert _abs_max(np.array([2.0, 5.0]), np.array([True, False])) == 2.0
    assert _abs_max(np.zeros(0)) == 0.0 and _abs_max(r, np.zeros(3, bool)) == 0.0


def test_the_reward_range_start_has_no_noise_by_default():
    from qmanip.bounds.operators import qm_start

    assert qm_start(-1.0, 2.0, 0.5) == qm_start(-1.0, 2.0, 0.5, 0.0, 0.0) == (4.0, -2.0)


def _counted(seed=0):
    """A random problem and count intervals with unseen mass and reward bounds of unseen
    transitions that are not 0."""
    p = _random(seed)
    c = np.random.default_rng(seed).integers(0, 3, size=p.next_state.shape) * (p.prob > 0)
    iv = qm.bounds.intervals.count_intervals(p, c, 0.1)
    assert (iv.miss_hi > 0).any() and 0 != iv.r_lo != iv.r_hi != 0
    return p, iv


@pytest.mark.parametrize("method", ["iqm", "imqm"])
def test_interval_drivers_iterate_their_sweeps_with_the_unseen_rewards(method):
    """k sweeps of the interval drivers equal k interval sweeps of the twin, the unseen
    transitions' reward bounds included; progress names the stage; a trace holds every change."""
    import twins

    p, iv = _counted()
    ub0 = np.where(p.terminal[:, None], 0.0, 30.0 + np.arange(p.A))
    lb0 = np.where(p.terminal[:, None], 0.0, -30.0 - np.arange(p.A))
    high, low = qm.bounds.noise_shifts(p)
    x = (ub0, lb0)
    for _ in range(3):
        x = twins.interval(p, iv, p.gamma, *x, high, low, monotone=method == "imqm")
    seen = []
    kw = dict(start=(ub0, lb0), intervals=iv, max_sweeps=3, tol=1e-300, stop="tolerance",
              progress=lambda stage, n, change: seen.append(stage))
    if method == "iqm":
        b = qm.qm_bounds(p, **kw)
    else:
        b = qm.mqm_bounds(p, trace=True, **kw)
        tr = b.trace
        assert len(tr) == b.iterations == 3 and tr[-1] == b.residual and (tr > 0).all()
    live = (~p.terminal)[:, None]
    np.testing.assert_allclose(b.ub - b.margin * live, x[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(b.lb + b.margin * live, x[1], rtol=1e-12, atol=1e-12)
    assert set(seen) == {"interval M-Q-M" if method == "imqm" else "interval Q-M"}


def test_interval_m_q_m_widens_by_the_rounding_of_its_longer_sums():
    """An interval backup sums K + 1 products and evaluates the LP dual, a Q-M backup takes a
    max of 2: interval M-Q-M's margin is its start's plus the rounding allowance of 4 K + 10
    terms (iteration.rounding_terms)."""
    from qmanip.bounds.start import initial_bounds
    from qmanip.solve.solvers import rounding_allowance

    from brute import documented_row_sum_allowance

    p, iv = _counted()
    b = qm.mqm_bounds(p, intervals=iv, stop="tolerance")
    margin0 = initial_bounds(p)[2]
    live = (~p.terminal)[:, None]
    ub, lb = b.ub - (b.margin - margin0) * live, b.lb + (b.margin - margin0) * live
    scale = max(ub.max(), -ub.min(), lb.max(), -lb.min())
    # the rows' own rounding (they sum to 1 within ~K eps) is priced at the largest reward an interval
    # backup reads: the target's on the read slots and the unseen transitions' bounds
    high, low = qm.bounds.noise_shifts(p)
    r_abs = max(float(np.abs(p.target_reward[p.read_slots()]).max()), abs(iv.r_lo), abs(iv.r_hi)) + max(high, -low)
    rows = documented_row_sum_allowance(p, r_abs)
    assert rows > 0
    want = rounding_allowance(scale, 4 * p.K + 10, p.gamma) + rows
    assert b.margin - margin0 == pytest.approx(want, rel=1e-9, abs=0)


def _spy_allowance(monkeypatch, module, value):
    """Replace ``module.rounding_allowance`` by one that records its arguments and returns
    ``value``: an allowance of about 1e-15 of the scale is below what a comparison with a twin can
    see, so the tests below check what it is computed from, and that it is added."""
    seen = []
    monkeypatch.setattr(module, "rounding_allowance", lambda scale, K, g: seen.append((scale, K, g)) or value)
    return seen


def test_value_iteration_adds_the_rounding_allowance_of_its_value_scale(monkeypatch):
    import qmanip.solve.solvers as solve
    from brute import make_problem

    from brute import documented_contraction

    p = make_problem(np.random.default_rng(11), S=15, A=3, K=4, n=2, gamma=0.8, n_term=2, signed=True)
    r = 7.0 * p.target_reward  # values above 1, where the allowance's scale is not clipped
    tol = 1e-9
    seen = _spy_allowance(monkeypatch, solve, 0.5)
    sol = qm.value_iteration(p, r, tol=tol)
    read = p.read_slots()
    c = documented_contraction(p)  # the rows' contraction: a few ulps above gamma (Dirichlet rows)
    assert c > p.gamma
    assert seen == [(float(np.abs(r[read]).max()) / (1 - c), p.K, c)]
    assert 0.5 <= sol.error <= 0.5 + c * tol / (1 - c)


def test_the_dynamics_widening_adds_the_rounding_allowance_of_its_read_slots(monkeypatch):
    import qmanip.bounds.shift as shift
    from brute import make_problem

    rng = np.random.default_rng(12)
    p = make_problem(rng, S=14, A=3, K=3, n=2, gamma=0.85, n_term=2, signed=True)
    live = p.lite_model & (rng.random(p.next_state.shape) < 0.8)
    reward = rng.random(p.next_state.shape)
    reward[~live] = 50.0  # unread slots: the largest rewards, which the allowance must not read
    from brute import documented_contraction

    seen = _spy_allowance(monkeypatch, shift, 0.25)
    d = shift._least_fixed_point(p, live, reward, 1e-13)
    g = documented_contraction(p)  # D's discount is gamma times the rows' mass
    top = float(reward[live].max())
    assert seen == [(top / (1 - g), 2, g)]
    # the least fixed point D = max over live slots of reward + gamma max_a D(s'), dense, from above
    want = np.full((p.S, p.A), top / (1 - g))
    for _ in range(2000):
        v = np.where(p.terminal, 0.0, want.max(axis=1))
        nxt = np.where(live, reward + g * v[p.next_state], -np.inf).max(axis=2)
        nxt = np.where(np.isfinite(nxt), np.minimum(nxt, want), want)
        nxt[p.terminal] = 0.0
        want = nxt
    live_pairs = ~p.terminal
    assert np.abs((d - 0.25)[live_pairs] - np.maximum(want, 0.0)[live_pairs]).max() <= 1e-9
    assert (d[p.terminal] == 0.0).all()
