"""Every soundness claim on every valid input: bounds contain Q*, no optimal action is pruned,
a zero-shot policy is optimal; for Q-M, M-Q-M, interval, noisy and practice paths, on the
awkward problems of ``brute.problems`` (one-sign rewards, probability-0 terminal rows,
unreachable states, A = 1, K = 1, gamma near 0 and 1). Plus the holes a review found, each
with the input that exposed it."""

import warnings

import numpy as np

import qmanip.kernels.loops
import pytest
from hypothesis import given, settings, strategies as st

import qmanip as qm
from qmanip import domains
from qmanip.bounds.intervals import IntervalModel
from qmanip.bounds.practice import Estimate, practice_bounds
from brute import brute_vi, exact_policy_iteration, linear_solve, optimal_actions, problems

TOL = 1e-9


def _claims(p, b, Q, opt_tol=1e-8):
    """The three claims, against the exact Q* ``Q`` (an action within ``opt_tol`` of the best counts
    as optimal)."""
    live = ~p.terminal
    assert (b.ub[live] >= Q[live] - TOL).all(), f"ub below Q* by {(Q - b.ub)[live].max()}"
    assert (b.lb[live] <= Q[live] + TOL).all(), f"lb above Q* by {(b.lb - Q)[live].max()}"
    pr = qm.prune(p, b)
    assert pr.keep[optimal_actions(Q, opt_tol) & live[:, None]].all(), "an optimal action was pruned"
    if pr.zero_shot:
        V = np.where(p.terminal, 0.0, Q.max(axis=1))
        got = linear_solve(p, p.target_reward, pr.policy)
        reach = qm.kernels.reachable_states(p.next_state, p.lite_model, p.terminal, p.initial > 0, pr.policy)
        gap = (V - got.max(axis=1, initial=-np.inf, where=np.eye(p.A, dtype=bool)[pr.policy]))[reach & live]
        assert (gap <= pr.zero_shot_epsilon + TOL).all(), "a zero-shot policy is worse than its stated epsilon"
        assert pr.zero_shot_epsilon <= 1e-6 * pr.value_scale or pr.value_scale == 0
    return pr


def _linear(draw, n):
    return qm.Linear(draw(st.lists(st.floats(-2, 2, allow_nan=False).map(lambda x: round(x, 3)),
                                   min_size=n, max_size=n)))


@pytest.mark.parametrize("method", ["qm", "mqm"])
@given(p=problems(combination=_linear))
def test_bounds_are_sound_on_awkward_problems(method, p):
    _claims(p, qm.compute_bounds(p, method), brute_vi(p, p.target_reward))


@pytest.mark.parametrize("method", ["iqm", "imqm"])
@given(p=problems(combination=_linear), width=st.sampled_from([0.0, 0.05, 0.3]))
def test_interval_bounds_are_sound_on_awkward_problems(method, p, width):
    b = qm.compute_bounds(p, method, intervals=IntervalModel.widened(p, width))
    _claims(p, b, brute_vi(p, p.target_reward))


def _noisy(draw, n):
    return qm.Noisy(_linear(draw, n), draw(st.floats(-0.5, 0.0)), draw(st.floats(0.0, 0.5)))


@pytest.mark.parametrize("method", ["qm", "mqm"])
@given(p=problems(combination=_noisy), seed=st.integers(0, 2**31))
def test_noisy_bounds_are_sound_for_every_noise(method, p, seed):
    c = p.combination
    b = qm.compute_bounds(p, method)
    rng = np.random.default_rng(seed)
    extreme = np.where(rng.random(p.next_state.shape) < 0.5, c.low, c.high)  # worst cases sit at the ends
    for N in (rng.uniform(c.low, c.high, size=p.next_state.shape), extreme, np.full(p.next_state.shape, c.high),
              np.full(p.next_state.shape, c.low)):
        Q = brute_vi(p, p.target_reward + N)
        live = ~p.terminal
        assert (b.ub[live] >= Q[live] - TOL).all() and (b.lb[live] <= Q[live] + TOL).all()
        assert qm.prune(p, b).keep[optimal_actions(Q, 1e-8) & live[:, None]].all()


def _estimate(p, counts_per_slot: int) -> Estimate:
    """What a practice run would memorise with ``counts_per_slot`` visits of every true slot:
    the exact Q-variants, the true lite model and rewards."""
    var = qm.source_variants(p)
    counts = np.broadcast_to((p.prob > 0) * counts_per_slot, (p.n_sources,) + p.prob.shape).astype(np.int64)
    return Estimate(variants=var, counts=counts, observed=counts > 0, lite_model=p.lite_model,
                    rewards=np.where(p.lite_model, p.source_rewards, 0.0), steps=0)


@pytest.mark.parametrize("visits", [0, 100])
@given(p=problems(combination=_linear))
def test_practice_bounds_are_sound_with_exact_estimates_or_none(visits, p):
    # 100 visits: the estimates are exact; 0: every pair is untried and starts wide
    est = _estimate(p, visits)
    b, pr = practice_bounds(p, est, delta=0.0)
    Q = brute_vi(p, p.target_reward)
    live = ~p.terminal
    assert (b.ub[live] >= Q[live] - TOL).all() and (b.lb[live] <= Q[live] + TOL).all()
    assert not b.sound and not pr.zero_shot, "practice-mode bounds are estimates: never called proven"


@given(p=problems(combination=_linear))
def test_interval_practice_wide_start_is_sound(p):
    # no counts at all: every pair gets [0, 1] on its support, so the bounds come from the wide start
    b, _ = practice_bounds(p, _estimate(p, 0), intervals=True)
    Q = brute_vi(p, p.target_reward)
    live = ~p.terminal
    assert (b.ub[live] >= Q[live] - TOL).all() and (b.lb[live] <= Q[live] + TOL).all()


@given(p=problems())
def test_linear_policy_evaluation_error_is_proven(p):
    pol = np.random.default_rng(p.S).integers(0, p.A, size=p.S)
    sol = qm.evaluate_policy(p, pol, method="linear")
    exact = linear_solve(p, p.target_reward, pol)
    live = ~p.terminal
    assert np.abs(sol.q - exact)[live].max() <= sol.error + 1e-12
    assert sol.error < 1e-6 * max(1.0, np.abs(exact).max())


# ---- the holes a review found -------------------------------------------------------------
def _negative_chain():
    """3 states, rewards all negative: 0 -> 1 -> 2 (terminal); the start is 0."""
    T = np.zeros((3, 2, 3))
    T[0, 0, 1] = 1
    T[0, 1, 0] = 1
    T[1, :, 2] = 1
    T[2, :, 2] = 1
    R = np.full((1, 3, 2, 3), -0.5)
    R[0, 0, 1] = -0.95
    return qm.Problem.from_dense(T, R, gamma=0.9, terminal=np.array([False, False, True]))


def test_reward_range_starts_bound_q_star_for_one_sign_rewards():
    p = _negative_chain()
    Q = brute_vi(p, p.target_reward)
    u, l = qm.bounds.reward_range_start(p.target_reward[p.lite_model], p.gamma)
    assert u >= Q[~p.terminal].max() and l <= Q[~p.terminal].min()
    assert u == pytest.approx(-0.5)  # R_max / (1 - gamma) = -5 would sit below Q* = -0.95


@given(st.integers(0, 2**31), st.sampled_from(["none", "some", "all"]))
@settings(max_examples=50, deadline=None)
def test_reward_range_start_where_equals_the_copied_entries(seed, mask):
    rng = np.random.default_rng(seed)
    r = rng.normal(size=(5, 3, 4)) * 10.0 ** rng.integers(-3, 4)
    where = {"none": np.zeros(r.shape, bool), "all": np.ones(r.shape, bool),
             "some": rng.random(r.shape) < 0.3}[mask]
    g, high, low = float(rng.uniform(0.01, 0.99)), float(rng.uniform(0, 1)), float(-rng.uniform(0, 1))
    assert qm.bounds.reward_range_start(r, g, high, low, where=where) == qm.bounds.reward_range_start(r[where], g, high, low)


def test_practice_wide_start_with_negative_rewards_prunes_no_optimal_action():
    p = _negative_chain()
    Q = brute_vi(p, p.target_reward)
    for intervals in (False, True):
        b, pr = practice_bounds(p, _estimate(p, 0), delta=0.0, intervals=intervals)
        assert (b.ub[:2] >= Q[:2] - TOL).all() and (b.lb[:2] <= Q[:2] + TOL).all()
        assert pr.keep[optimal_actions(Q)].all() and not pr.zero_shot


def test_qm_with_unknown_pairs_keeps_a_sound_start_or_says_unsound():
    p = _negative_chain()
    lite = np.array(p.lite_model)
    lite[0] = False  # state 0: no known successor
    b = qm.qm_bounds(p, lite_model=lite, allow_unknown=True)
    Q = brute_vi(p, p.target_reward)
    assert b.sound and (b.ub[0] >= Q[0] - TOL).all() and (b.lb[0] <= Q[0] + TOL).all()
    assert qm.prune(p, b).keep[optimal_actions(Q)].all()
    user = qm.qm_bounds(p, lite_model=lite, allow_unknown=True, start=(np.zeros((3, 2)), np.zeros((3, 2))))
    assert not user.sound


def test_zero_shot_needs_sound_bounds():
    # autogen-cubic's approximate start: the bounds may meet on a suboptimal policy
    met, claimed = 0, 0
    for sbf, seed in ((3, 7), (3, 8), (5, 7)):
        p = domains.make("autogen-cubic", sbf=sbf, seed=seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", qm.ApproximateBoundsWarning)
            b = qm.mqm_bounds(p)
        pr = qm.prune(p, b)
        met += pr.bounds_meet
        claimed += pr.zero_shot
    assert met >= 1 and claimed == 0
    r = qm.learn("autogen-cubic", "mqm", seeds=[7, 8], sbf=3, steps=40)
    assert not r.zero_shot.any() and r.zero_shot_unproven.any()


def test_no_start_on_a_terminal_state():
    p = _negative_chain()
    with pytest.raises(qm.ProblemError, match=r"initial\[2\]: probability 0.5 on a terminal state"):
        p.replace(initial=np.array([0.5, 0.0, 0.5]))


def test_parallel_sweeps_equal_serial_ones_bit_for_bit(monkeypatch):
    from qmanip import kernels

    p = domains.make("random", S=3000, A=4, K=5, seed=3)
    serial = [qm.value_iteration(p).q, qm.mqm_bounds(p).ub, qm.qm_bounds(p).lb,
              qm.mqm_bounds(p, intervals=IntervalModel.widened(p, 0.05)).ub]
    monkeypatch.setattr(qmanip.kernels.loops, "PARALLEL_SLOTS", 1)   # every sweep in 8 x threads chunks
    assert kernels.chunks_for(p.S, p.A, p.K) > 1
    parallel = [qm.value_iteration(p).q, qm.mqm_bounds(p).ub, qm.qm_bounds(p).lb,
                qm.mqm_bounds(p, intervals=IntervalModel.widened(p, 0.05)).ub]
    for a, b in zip(serial, parallel):
        np.testing.assert_array_equal(a, b)


def test_the_loop_never_takes_nor_reads_a_pruned_action():
    p = domains.make("dollar-euro", sbf=2, seed=1)
    keep = qm.prune(p, qm.mqm_bounds(p)).keep
    from qmanip.learning import loop
    from qmanip.learning.train import _batch
    from qmanip.kernels.sampling import rng_states

    def run(pruned_value):
        q0 = np.where(keep, 0.0, pruned_value)
        su = loop.starts([keep], [q0], [np.full(keep.shape, -np.inf)], [np.full(keep.shape, -np.inf)],
                         [np.full(keep.shape, np.inf)])
        sc = loop.schedule(gamma=p.gamma, alpha=0.1, eps_decay=0.999, eps_min=0.01, steps=5000, eval_every=100,
                           horizon=30)
        return loop.run_batch(_batch([p], [p.target_reward]), su, sc, rng_states([0]), rng_states([0], 1))
    a, b = run(0.0), run(1e6)
    live = ~keep & ~p.terminal[:, None]
    assert (b[1][0][live] == 1e6).all(), "a pruned action was taken (its value changed)"
    np.testing.assert_array_equal(a[1][0][keep], b[1][0][keep])  # never read either
    np.testing.assert_array_equal(a[0], b[0])


@pytest.mark.parametrize("method", ["qm", "mqm"])
@given(p=problems(combination=_linear), delta=st.sampled_from([0.0, 0.01, 0.5]))
def test_stopping_on_settled_decisions_keeps_what_full_precision_keeps(method, p, delta):
    """stop="decisions" ends early only when no prune decision can change: same kept set and
    zero-shot verdict as iterating to the tolerance, and still sound (checked on every size:
    the size threshold is lifted)."""
    early = qm.compute_bounds(p, method, delta=delta, stop="decisions")
    full = qm.compute_bounds(p, method, delta=delta, stop="tolerance")
    a, b = qm.prune(p, early, delta), qm.prune(p, full, delta)
    np.testing.assert_array_equal(a.keep, b.keep)
    assert a.zero_shot == b.zero_shot
    _claims(p, early, brute_vi(p, p.target_reward))


def test_the_threshold_reaches_the_scheduler():
    """The scheduler settles the decisions at the caller's ``delta``, not at 0. Q-M on the race
    track: at delta 1000 every action is kept after a few checks, at 0 it iterates on. M-Q-M, with
    delta between a pair's coarse and fine gap: the coarse bounds of delta 0 keep that pair, full
    precision prunes it, and the run at that delta does what full precision does."""
    from qmanip.bounds.pruning import prune_gaps
    from brute import make_problem

    p = domains.make("race-track")
    wide, fine = qm.qm_bounds(p, stop="decisions", delta=1e3), qm.qm_bounds(p, stop="decisions")
    assert wide.iterations < fine.iterations / 4
    assert qm.prune(p, wide, 1e3).keep.all()

    p = make_problem(np.random.default_rng(1), 30, 4, 3, 2, 0.95, 2, combination=qm.Linear([1.0, -0.5]))
    full, coarse = qm.mqm_bounds(p, stop="tolerance"), qm.mqm_bounds(p, stop="decisions")
    g_full, g_coarse = prune_gaps(full.ub, full.lb), prune_gaps(coarse.ub, coarse.lb)
    pruned = ~p.terminal[:, None] & (g_full > 0)
    i = np.unravel_index(np.argmax(np.where(pruned, g_full - g_coarse, -np.inf)), g_full.shape)
    assert g_full[i] - g_coarse[i] > 1e-6 and g_coarse[i] > 0
    delta = float(g_full[i] + g_coarse[i]) / 2
    assert qm.prune(p, coarse, delta).keep[i] and not qm.prune(p, full, delta).keep[i]
    at = qm.mqm_bounds(p, stop="decisions", delta=delta)
    np.testing.assert_array_equal(qm.prune(p, at, delta).keep, qm.prune(p, full, delta).keep)

@pytest.mark.parametrize("method", ["qm", "mqm"])
@pytest.mark.parametrize("name,kw", [("grid", {"n": 24, "spacing": 6}), ("random", {"S": 400, "A": 4, "K": 3})])
def test_stopping_on_settled_decisions_saves_sweeps_on_larger_problems(method, name, kw):
    p = domains.make(name, seed=3, **kw)
    early = qm.compute_bounds(p, method, stop="decisions")
    full = qm.compute_bounds(p, method, stop="tolerance")
    np.testing.assert_array_equal(qm.prune(p, early).keep, qm.prune(p, full).keep)
    if method == "qm":  # (M-Q-M's own sweeps may be more from its coarser start)
        assert early.iterations <= full.iterations
    if method == "qm" and name == "random":  # wide bounds, nothing to prune: settles within a few sweeps
        assert early.iterations < full.iterations / 2
    if method == "mqm":  # the sources stop at a coarse tolerance: a wider proven margin
        assert early.margin > full.margin
    _claims(p, early, brute_vi(p, p.target_reward))


@pytest.mark.parametrize("method", ["qm", "mqm"])
def test_small_problems_iterate_to_tol_with_either_stop(method):
    """Below SETTLE_MIN_SLOTS stop="auto" skips the decisions check: the same bounds bit for bit as
    stop="tolerance"; stop="decisions" checks at any size (a coarser margin)."""
    p = domains.make("random", S=400, A=4, K=3, seed=3)
    assert p.next_state.size < qm.bounds.SETTLE_MIN_SLOTS
    a, b = qm.compute_bounds(p, method), qm.compute_bounds(p, method, stop="tolerance")
    np.testing.assert_array_equal(a.ub, b.ub)
    np.testing.assert_array_equal(a.lb, b.lb)
    assert (a.iterations, a.margin) == (b.iterations, b.margin)
    assert qm.compute_bounds(p, method, stop="decisions").margin > b.margin


def test_stop_must_be_named():
    p = domains.make("random", S=10, A=2, K=2, seed=0)
    with pytest.raises(ValueError, match="stop"):
        qm.qm_bounds(p, stop="early")


# ---- zero-shot claims where they can go wrong: near ties, near-deterministic dynamics ----------
@st.composite
def boundary_problems(draw):
    """Problems near the decision boundary: near-deterministic dynamics (a second successor of
    tiny probability, so the bounds almost meet) and an action that copies another's successors
    with its rewards shifted by a tiny ``eps`` (so the best actions nearly tie, or tie exactly)."""
    from brute import make_problem

    S = draw(st.integers(2, 6))
    A = draw(st.integers(2, 4))
    n = draw(st.integers(1, 2))
    gamma = draw(st.sampled_from([0.5, 0.9, 0.99]))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    base = make_problem(rng, S, 1, 1, n, gamma, draw(st.integers(0, S - 1)), deterministic=True,
                        signed=draw(st.sampled_from(["signed", "positive", "negative"])))
    small = draw(st.sampled_from([0.0, 1e-12, 1e-9, 1e-6, 1e-3]))
    # (a gap far below 1e-9 cannot be told from a tie by the brute-force reference, whose own error
    # reaches 1e-12 at gamma 0.99; the bounds do prune such an action, and rightly)
    eps = draw(st.sampled_from([0.0, 1e-9, 1e-6]))
    nxt = np.zeros((S, A, 2), np.int64)
    prob = np.zeros((S, A, 2))
    rew = np.zeros((n, S, A, 2))
    nxt[:, :, 0] = rng.integers(0, S, size=(S, A))
    nxt[:, :, 1] = rng.integers(0, S, size=(S, A))
    prob[:, :, 0], prob[:, :, 1] = 1.0 - small, small
    rew[...] = rng.normal(size=rew.shape)
    nxt[:, 1], prob[:, 1], rew[:, :, 1] = nxt[:, 0], prob[:, 0], rew[:, :, 0] + eps   # action 1: action 0 plus eps
    prob[prob == 0.0] = 0.0
    weights = draw(st.lists(st.sampled_from([1.0, 0.5, -1.0]), min_size=n, max_size=n))
    return qm.Problem(nxt, prob, rew, base.terminal, base.initial, gamma, combination=qm.Linear(weights),
                      max_steps=50, name="boundary")


@pytest.mark.parametrize("method", ["qm", "mqm"])
@given(p=boundary_problems(), tol=st.sampled_from([1e-10, 1e-6, 1e-3]),
       stop=st.sampled_from(["auto", "decisions", "tolerance"]))
def test_zero_shot_claims_near_the_decision_boundary_hold_their_stated_tolerance(method, p, tol, stop):
    Q = brute_vi(p, p.target_reward)
    b = qm.compute_bounds(p, method, tol=tol, stop=stop)
    # every claim against the exact V* and the tolerance the Pruning states; the near ties are real
    # (eps down to 1e-9, so planted gaps of at least 5e-10), so only actions within 1e-10 of the best
    # count as optimal: above the reference's own error (about 3e-12 at gamma 0.99 and |Q| near 150),
    # below every planted gap (a relative 1e-11 |Q| once counted a 1.5e-9 gap as a tie)
    _claims(p, b, Q, opt_tol=1e-10)


@pytest.mark.parametrize("method", ["qm", "mqm", "iqm", "imqm"])
@given(p=problems(combination=_linear), garbage=st.sampled_from([1e13, -1e13, 1e100, -3e150]),
       stop=st.sampled_from(["decisions", "tolerance"]))
def test_rewards_on_slots_no_backup_reads_change_nothing(method, p, garbage, stop):
    """Padded (probability-0) slots and terminal rows carry rewards no backup reads: garbage there
    changes no bound, margin, sweep count or decision (it once widened the rounding allowance)."""
    unread = ~p.read_slots()
    if not unread.any():
        return
    q = p.replace(source_rewards=np.where(unread, garbage, p.source_rewards))
    results = []
    for x in (p, q):
        kw = {"intervals": IntervalModel.widened(x, 0.05)} if method.startswith("i") else {}
        b = qm.compute_bounds(x, method, stop=stop, **kw)
        pr = qm.prune(x, b)
        sol = qm.value_iteration(x)
        results.append((b, pr, sol))
    (b1, p1, s1), (b2, p2, s2) = results
    assert np.array_equal(b1.ub, b2.ub) and np.array_equal(b1.lb, b2.lb)
    assert (b1.margin, b1.iterations, b1.residual) == (b2.margin, b2.iterations, b2.residual)
    assert np.array_equal(p1.keep, p2.keep) and np.array_equal(p1.policy, p2.policy)
    assert (p1.zero_shot, p1.bounds_meet, p1.zero_shot_epsilon, p1.value_scale) == \
        (p2.zero_shot, p2.bounds_meet, p2.zero_shot_epsilon, p2.value_scale)
    assert s1.error == s2.error and np.array_equal(s1.q, s2.q)


#: Discounts up to 1 - 1e-12, where a claim needs the exact reference below.
_NEAR_ONE = [0.5, 0.9, 0.99, 0.999, 1 - 1e-6, 1 - 1e-9, 1 - 1e-12]


@st.composite
def claim_cases(draw):
    """The campaign's kinds of claim: awkward problems (or near-boundary ones) at discounts up to
    ``1 - 1e-12``, with a loose ``tol`` (up to 1) or a ``max_sweeps`` cut of 1 to 5."""
    p = draw(st.one_of(problems(max_states=5, combination=_linear), boundary_problems()))
    p = p.replace(gamma=draw(st.sampled_from(_NEAR_ONE)))
    tol = draw(st.sampled_from([1e-10, 1e-6, 1e-3, 0.1, 1.0]))
    sweeps = draw(st.sampled_from([1, 2, 3, 4, 5, 10_000]))   # 10^4: converged below gamma 0.999, a cut above
    return p, tol, sweeps


@pytest.mark.parametrize("method", ["qm", "mqm"])
@given(case=claim_cases())
def test_every_zero_shot_claim_holds_its_epsilon_against_the_exact_values(method, case):
    """A claim names epsilon, and the policy it names is within epsilon of V* (exact rational policy
    iteration, so gamma near 1 is checked too); a loose claim is never made."""
    from fractions import Fraction

    p, tol, sweeps = case
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", qm.ApproximateBoundsWarning)
        b = qm.compute_bounds(p, method, tol=tol, max_sweeps=sweeps, stop="tolerance")
    pr = qm.prune(p, b)
    assert np.isfinite(pr.zero_shot_epsilon) and pr.value_scale >= 0
    if pr.zero_shot:
        assert b.sound and pr.bounds_meet
        assert pr.zero_shot_epsilon <= 1e-6 * pr.value_scale or pr.value_scale == 0
    if not pr.bounds_meet:
        return
    reach = qm.kernels.reachable_states(p.next_state, p.lite_model, p.terminal, p.initial > 0, pr.policy)
    live = np.flatnonzero(reach & ~p.terminal)
    if p.gamma <= 0.99:  # float64 references are exact enough here (their error is far below any epsilon)
        Q = brute_vi(p, p.target_reward)
        V = np.where(p.terminal, 0.0, Q.max(axis=1))
        Vpi = linear_solve(p, p.target_reward, pr.policy)[np.arange(p.S), pr.policy]
        loss = float(max(V[s] - Vpi[s] for s in live)) - 1e-12 * max(1.0, float(np.abs(Q).max()))
    else:                # exact rational policy iteration
        V, _, evaluate = exact_policy_iteration(p, p.target_reward)
        Vpi = evaluate([int(a) for a in pr.policy])
        loss = max(float(V[s] - Vpi[s]) for s in live)
    # the stated epsilon holds whenever the bounds are sound, claimed or not
    if b.sound:
        assert loss <= pr.zero_shot_epsilon * (1 + 1e-9) + 1e-300, (loss, pr.zero_shot_epsilon)
    if pr.zero_shot:
        assert Fraction(loss) <= Fraction(pr.value_scale) * Fraction(1e-6) * 2


#: The settling schedule on fixed problems, ``(domain, delta, method) -> (sweeps, margin, kept)``,
#: from tests/golden/settle_schedule.json, which ``python tools/settle_golden.py`` regenerates (its
#: docstring says when). The kept sets are full precision's (checked above on random problems); the
#: sweeps and margins are the schedule's own. History: the M-Q-M rows changed three times, kept sets
#: unchanged, in #23 (the sources' solver became modified policy iteration, its evaluation began to
#: extrapolate the constant error mode, the first source tolerance fell from 1e-2 to 1e-6 of the
#: reward scale); the interval rows' margins grew by 2e-13 to 2e-12 when the interval backup became
#: the LP dual (4 K + 10 rounding terms); every margin grew in #35, when the bounds began to carry the
#: rows' own rounding (docs/TOLERANCES.md).
def _golden():
    import json
    from pathlib import Path

    rows = json.loads((Path(__file__).parent / "golden" / "settle_schedule.json").read_text())["cases"]
    return {(r["domain"], r["delta"], r["method"]): (r["sweeps"], r["margin"], r["kept"]) for r in rows}


SCHEDULE = _golden()
_SCHEDULE_PROBLEMS = {"grid": (dict(n=24, spacing=6), 3), "random": (dict(S=400, A=4, K=3), 3),
                      "dollar-euro": (dict(sbf=3), 5)}


@pytest.mark.parametrize("case", sorted(SCHEDULE))
def test_the_settling_schedule_on_fixed_problems(case):
    name, delta, method = case
    kw, seed = _SCHEDULE_PROBLEMS[name]
    p = domains.make(name, seed=seed, **kw)
    extra = {"intervals": IntervalModel.widened(p, 0.05)} if method == "iqm" else {}
    b = qm.compute_bounds(p, method, stop="decisions", delta=delta, **extra)
    sweeps, margin, kept = SCHEDULE[case]
    assert (b.iterations, qm.prune(p, b, delta).kept) == (sweeps, kept)
    assert b.margin == pytest.approx(margin, rel=1e-9, abs=0)


def test_the_golden_schedules_problems_are_the_scripts():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent.parent / "tools"))
    import settle_golden

    assert settle_golden.PROBLEMS == _SCHEDULE_PROBLEMS and sorted(settle_golden.CASES) == sorted(SCHEDULE)


def _spy(monkeypatch, module, name):
    """Record ``(args, kwargs, result)`` of every call of ``module.name``, arrays copied (a later
    stage continues in the tables an earlier one returned)."""
    calls, real = [], getattr(module, name)

    def copied(x):
        return tuple(copied(y) for y in x) if isinstance(x, tuple) else np.copy(x) if isinstance(x, np.ndarray) else x

    def spy(*args, **kwargs):
        seen = copied(args)
        out = real(*args, **kwargs)
        calls.append((seen, kwargs, copied(out)))
        return out
    monkeypatch.setattr(module, name, spy)
    return calls


#: Problems for the replayed Q-M schedule: the schedule table's, two domains with their defaults,
#: and the random problem with rewards of minus its magnitudes ("negative": the bounds' largest
#: magnitude is the lower bound's) and 0.01 times that ("small-negative": rooms below 1), for the
#: rule's other branches.
_REPLAY = sorted(c for c in SCHEDULE if c[2] != "mqm") + [("dollar-euro", 0.0, "qm"), ("frozen-lake", 0.0, "qm"),
                                                          ("negative", 0.0, "qm"), ("small-negative", 0.0, "qm"),
                                                          ("small-negative", 0.0, "iqm")]


def _replay_problem(name):
    from dataclasses import replace

    if name in _SCHEDULE_PROBLEMS:
        kw, seed = _SCHEDULE_PROBLEMS[name]
        return domains.make(name, seed=seed, **kw)
    if name not in ("negative", "small-negative"):
        return domains.make(name)
    kw, seed = _SCHEDULE_PROBLEMS["random"]
    p = domains.make("random", seed=seed, **kw)
    return replace(p, source_rewards=-(0.01 if name == "small-negative" else 1.0) * np.abs(p.source_rewards))


@pytest.mark.parametrize("case", _REPLAY)
def test_the_q_m_schedule_is_its_rule_replayed(case, monkeypatch):
    # settle_qm's rule (its module docstring), replayed from what each check saw: the room is read on
    # the bounds widened by the proven margin m + rnd (m = gamma change / (1 - gamma), rnd the
    # rounding allowance of the bounds' largest magnitude over 2 terms, 4 K + 10 for intervals), with a
    # slack of 4 (m + rnd); the next check comes once the slack may have shrunk below the room, after
    # ceil(log(room / slack) / log(gamma)) sweeps and at least SETTLE_EVERY, and never again when the
    # bounds may meet (room 0) or the room shrank about as fast as the slack
    from qmanip.bounds import settle
    from qmanip.solve.solvers import rounding_allowance

    from brute import documented_row_sum_allowance

    name, delta, method = case
    p = _replay_problem(name)
    extra = {"intervals": IntervalModel.widened(p, 0.05)} if method == "iqm" else {}
    # the rows' own rounding, priced at the largest reward a backup reads (docs/TOLERANCES.md)
    r_abs = float(np.abs(p.target_reward[p.read_slots()]).max())
    if extra:
        r_abs = max(r_abs, abs(extra["intervals"].r_lo), abs(extra["intervals"].r_hi))
    rows = documented_row_sum_allowance(p, r_abs)
    iterates, rooms = _spy(monkeypatch, settle, "iterate"), _spy(monkeypatch, settle, "room")
    budget, tol = 50_000, 1e-10
    b = qm.compute_bounds(p, method, stop="decisions", delta=delta, max_sweeps=budget, tol=tol, **extra)
    g, terms = p.gamma, (2 if method == "qm" else 4 * p.K + 10)
    sweeps, step, last, seen = 0, settle.SETTLE_EVERY, None, []
    for i, (args, _, (ub, lb, n, change, _)) in enumerate(iterates):
        assert args[4].max_sweeps == min(step, budget - sweeps)   # iterate(model, ub0, lb0, monotone, run)
        sweeps += n
        if change <= tol or sweeps >= budget:
            break
        m = g * change / (1 - g)
        rnd = rounding_allowance(max(ub.max(), -ub.min(), lb.max(), -lb.min()), terms, g) + rows
        args, kw_room, r = rooms[i]
        assert np.array_equal(args[1], ub + m + rnd) and np.array_equal(args[2], lb - m - rnd)
        assert (kw_room["slack"], kw_room["margin"], kw_room["residual"], kw_room["delta"]) == \
            (4 * (m + rnd), m + rnd, change, delta)
        seen.append(r)
        if r is None:
            break
        ratio = r / (4 * (m + rnd))
        if r <= 0.0 or (last is not None and ratio < 1.2 * last):
            step = budget
        else:
            step = max(settle.SETTLE_EVERY, int(np.ceil(np.log(ratio) / np.log(g))))
        last = ratio
    assert i == len(iterates) - 1 and len(rooms) == len(seen) and b.iterations == sweeps
    assert seen, "no check was made: the case tests nothing"


@pytest.mark.parametrize("slack, r, want", [
    (1.0, 0.0, "tol"),          # a pair on the threshold (or bounds that may meet): full precision at once
    (1.0, -1.0, "tol"),
    (0.0, 1.0, "tol"),          # no slack: full precision
    (1.0, 0.1, 0.05),           # aimed at half the room: 0.5 r / slack
    (1.0, 0.5, 0.25),
    (2.0, 0.4, 0.1),            # the room relative to the slack
    (1.0, 1.0, 1 / 3),          # at most a third of the last tolerance
    (1.0, 10.0, 1 / 3),
    (1.0, 1e-3, 1e-3),          # at least a thousandth
    (1.0, 1e-9, 1e-3),
])
def test_the_next_source_tolerance_is_aimed_at_half_the_room(slack, r, want):
    from qmanip.bounds.settle import _next_source_tol

    tol_s, tol = 1e-2, 1e-12
    got = _next_source_tol(tol_s, slack, r, tol)
    assert got == (tol if want == "tol" else pytest.approx(tol_s * want, rel=1e-15, abs=0))


def test_the_next_source_tolerance_goes_to_tol_once_within_100x_of_it():
    from qmanip.bounds.settle import _next_source_tol

    tol = 2.0**-20  # powers of two: the products below are exact
    # a room of half the slack aims at a quarter of the last tolerance: exactly 100 tol is full
    # precision, a quarter of 401 tol is not
    assert _next_source_tol(400 * tol, 1.0, 0.5, tol) == tol
    assert _next_source_tol(401 * tol, 1.0, 0.5, tol) == 100.25 * tol
    assert _next_source_tol(4 * tol, 1.0, 0.5, tol) == tol


@pytest.mark.parametrize("r, slack, last, want", [
    (0.0, 1.0, None, "never"),     # the bounds may meet: no further check
    (-0.5, 1.0, None, "never"),
    (0.5, 1.0, None, 69),          # first check: ceil(log 0.5 / log 0.99) sweeps
    (0.999, 1.0, None, 8),         # at least SETTLE_EVERY
    (0.3, 0.5, None, 51),          # the room relative to the slack: 0.6
    (0.6, 1.0, 0.5, 51),           # exactly 1.2 times the last ratio (1.2 * 0.5 == 0.6): not slower
    (0.59, 1.0, 0.5, "never"),     # below 1.2 times: the room shrank about as fast as the slack
    (0.7, 1.0, 0.5, 36),
    (0.65, 1.0, 0.6, "never"),
])
def test_the_next_q_m_check_waits_for_the_slack_to_reach_the_room(r, slack, last, want):
    from qmanip.bounds.settle import _next_check

    step, ratio = _next_check(r, slack, last, 0.99, 1000)
    assert ratio == r / slack
    assert step == (1000 if want == "never" else want)


def test_the_sources_first_tolerance_is_relative_to_the_target_reward(monkeypatch):
    # the first stage's source tolerance, as mqm_bounds hands it to the sources' solve
    from dataclasses import replace
    from qmanip.bounds import front
    from qmanip.bounds.settle import FIRST_SOURCE_RELATIVE

    p = domains.make("random", S=50, A=3, K=3, seed=1)

    def first(q, tol):
        calls = _spy(monkeypatch, front, "_variants")
        qm.mqm_bounds(q, stop="decisions", tol=tol)
        monkeypatch.undo()
        return calls[0][0][2]   # _variants(problem, rewards, tol_s, ...)

    for scale in (1e-3, 1.0, 1e3):
        q = replace(p, source_rewards=scale * p.source_rewards)
        want = float(np.abs(q.target_reward[q.read_slots()]).max()) * FIRST_SOURCE_RELATIVE
        assert first(q, 1e-300) == pytest.approx(want, rel=1e-12, abs=0)
    assert first(replace(p, source_rewards=1e-3 * p.source_rewards), 1.0) == 1.0  # never below tol
    zero = replace(p, source_rewards=0.0 * p.source_rewards)
    assert first(zero, 1e-12) == 1e-12


_REPLAY_MQM = sorted(c for c in SCHEDULE if c[2] == "mqm") + [("negative", 0.0, "mqm"), ("slow", 0.0, "mqm")]


@pytest.mark.parametrize("case", _REPLAY_MQM)
def test_the_m_q_m_schedule_is_its_rule_replayed(case, monkeypatch):
    # settle_mqm's rule, replayed from what each stage saw: the sources to FIRST_SOURCE_RELATIVE of
    # the target reward's scale first; a coarse stage's M-Q-M runs at most STAGE_MQM_SWEEPS sweeps
    # and its room is read with a slack of 4 margins only at its fixed point (a room of 0, full
    # precision next, otherwise); the next tolerance is _next_source_tol's (tested above)
    from qmanip.bounds import front, settle
    from qmanip.bounds.start import target_abs_max

    name, delta, _ = case
    if name == "slow":  # near-1 discount: a coarse stage's M-Q-M stops short of its fixed point
        from brute import make_problem

        p = make_problem(np.random.default_rng(5), S=40, A=3, K=3, n=2, gamma=0.995, n_term=2)
    else:
        p = _replay_problem(name)
    variants, stages = _spy(monkeypatch, front, "_variants"), _spy(monkeypatch, settle, "mqm_from")
    rooms = _spy(monkeypatch, settle, "room")
    budget, tol = 50_000, 1e-10
    b = qm.mqm_bounds(p, stop="decisions", delta=delta, max_sweeps=budget, tol=tol)
    tol_s, read, residuals = settle.first_source_tol(target_abs_max(p, p.read_slots()), tol), 0, []
    for i, (args, _, _) in enumerate(variants):
        assert args[2] == tol_s
        _, kw, stage = stages[i]
        final = tol_s <= tol
        assert kw["run"].max_sweeps == (budget if final else min(budget, settle.STAGE_MQM_SWEEPS))
        if final:
            break
        slack = 4 * stage.margin
        residuals.append(stage.residual)
        if stage.residual == 0.0:
            r_args, r_kw, r = rooms[read]
            read += 1
            assert np.array_equal(r_args[1], stage.ub) and np.array_equal(r_args[2], stage.lb)
            assert (r_kw["slack"], r_kw["margin"], r_kw["residual"], r_kw["delta"]) == (slack, stage.margin, 0.0, delta)
            if r is None:
                break
        else:
            r = 0.0
        tol_s = settle._next_source_tol(tol_s, slack, r, tol)
    assert i == len(variants) - 1 == len(stages) - 1 and read == len(rooms)
    assert b.margin == stages[-1][2].margin
    assert residuals, "no coarse stage: the case tests nothing"
    if name == "slow":
        assert residuals[0] > 0.0, "the coarse stage reached its fixed point: the case tests nothing"


def test_the_room_is_the_nearest_undecided_pairs_distance_or_the_meeting_slack():
    # settle.room on hand-made bounds: every live state the same, two actions
    from brute import make_problem
    from qmanip.bounds.pruning import bound_scale, zero_shot_tolerance
    from qmanip.bounds.iteration import sweep_model
    from qmanip.bounds.settle import room

    p = make_problem(np.random.default_rng(9), S=6, A=2, K=2, n=2, gamma=0.9, n_term=1, signed=True)
    live = ~p.terminal
    m = sweep_model(p, p.lite_model)   # what the settling stop reads of p

    def tables(u, lo):
        ub, lb = np.zeros((p.S, p.A)), np.zeros((p.S, p.A))
        ub[live], lb[live] = u, lo
        return ub, lb

    # an undecided pair (action 0: gap 0.9 - 1.0) within the slack of the threshold 0, action 1
    # pruned (gap 0.1): the room is action 0's distance to the threshold
    ub, lb = tables([1.0, 0.8], [0.9, 0.5])
    assert room(m, ub, lb, slack=0.5, delta=0.0, margin=1e-3, residual=0.0) == -(0.9 - 1.0)
    assert room(m, ub, lb, slack=0.5, delta=0.05, margin=1e-3, residual=0.0) == 0.05 - (0.9 - 1.0)
    # the same pair beyond the slack: decided; the greedy action's bounds 0.1 apart, beyond the
    # meeting tolerance plus the slack: settled
    assert room(m, ub, lb, slack=0.05, delta=0.0, margin=1e-3, residual=0.0) is None
    # bounds that meet on the greedy states: no early stop, a room of 0
    ub, lb = tables([1.0, 0.2], [1.0, 0.1])
    assert room(m, ub, lb, slack=0.0, delta=0.0, margin=1e-3, residual=0.0) == 0.0
    # bounds 1e-3 apart there, within the meeting tolerance: the slack under which they would be
    # told apart, in proportion
    ub, lb = tables([1.0, 0.2], [1.0 - 1e-3, 0.1])
    slack, margin = 1e-4, 1e-3
    meet = zero_shot_tolerance(margin, 0.0, p.gamma, bound_scale(ub, lb)) + slack
    assert room(m, ub, lb, slack=slack, delta=0.0, margin=margin, residual=0.0) == pytest.approx(
        1e-3 * slack / meet, rel=1e-12, abs=0)
    assert room(m, ub, lb, slack=slack, delta=0.0, margin=1e-5, residual=0.0) is None
    # exactly on each comparison (values of at most 1, so the bounds' scale is 1): a pair exactly at
    # the threshold is undecided; one exactly a slack below it is decided; bounds exactly the
    # meeting tolerance apart may still meet
    ub, lb = tables([1.0, 0.25], [0.5, 0.0])
    assert room(m, ub, lb, slack=0.5, delta=0.25, margin=1e-3, residual=0.0) == 0.0
    ub, lb = tables([1.0, 0.0], [0.5, 0.0])
    assert room(m, ub, lb, slack=0.75, delta=0.25, margin=1e-3, residual=0.0) == pytest.approx(
        0.5 * 0.75 / (zero_shot_tolerance(1e-3, 0.0, p.gamma, 1.0) + 0.75), rel=1e-12, abs=0)
    slack = 0.125
    meet = zero_shot_tolerance(1e-3, 0.0, p.gamma, 1.0) + slack
    ub, lb = tables([meet, -0.4], [0.0, -0.5])
    assert room(m, ub, lb, slack=slack, delta=0.0, margin=1e-3, residual=0.0) == pytest.approx(slack, rel=1e-12, abs=0)


def test_auto_checks_the_decisions_from_exactly_settle_min_slots():
    from qmanip.bounds.settle import SETTLE_MIN_SLOTS, settles

    for S, want in ((SETTLE_MIN_SLOTS // 16, True), (SETTLE_MIN_SLOTS // 16 - 1, False)):
        p = domains.make("random", S=S, A=4, K=4, seed=0)
        assert settles(p, "auto") is want and settles(p, "decisions") and not settles(p, "tolerance")


def test_a_pair_exactly_on_the_threshold_sends_q_m_to_full_precision(monkeypatch):
    # A room of exactly 0 at a check (a pair whose widened gap equals delta to the last bit) sends
    # settle_qm to full precision at once; a ratio of 0 would ask for log(0) sweeps. Three states:
    # the start's action 0 ends the episode with reward 1 (its bounds exact), action 1 moves to a
    # state worth 0.9 there (pruned once the bounds are close); a start near the fixed point puts
    # action 1's positive gap into the first check, which does not depend on delta
    from qmanip.bounds import settle
    from qmanip.model.problem import Problem
    from qmanip.bounds.pruning import prune_gaps

    r = np.zeros((2, 3, 2, 1))
    r[0, 0, 0, 0], r[0, 1, :, 0] = 1.0, 0.1
    p = Problem(next_state=np.array([[[2], [1]], [[1], [1]], [[2], [2]]]), prob=np.ones((3, 2, 1)), source_rewards=r,
                terminal=np.array([False, False, True]), initial=np.array([1.0, 0.0, 0.0]), gamma=0.9,
                combination=qm.Linear([1.0, 1.0]), max_steps=50, name="threshold")
    fine = qm.qm_bounds(p, stop="tolerance")
    start = (fine.ub + 1e-6, fine.lb - 1e-6)
    rooms = _spy(monkeypatch, settle, "room")
    qm.qm_bounds(p, start=start, stop="decisions")
    args, _, _ = rooms[0]
    gaps = prune_gaps(args[1], args[2])[~p.terminal]
    delta = float(gaps[gaps > 0].min())
    rooms.clear()
    iterates = _spy(monkeypatch, settle, "iterate")
    b = qm.qm_bounds(p, start=start, stop="decisions", delta=delta, max_sweeps=5000)
    assert rooms[0][2] == 0.0
    assert [a[4].max_sweeps for a, _, _ in iterates] == [settle.SETTLE_EVERY, 5000 - settle.SETTLE_EVERY]
    assert b.residual <= 1e-10
