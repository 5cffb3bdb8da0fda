"""Every operator against its dense twin (``twins.py``), on the awkward problems of
``brute.problems`` (one-sign rewards, probability-0 terminal rows, unreachable states, A = 1,
K = 1, gamma near 0 and 1): each sweep from arbitrary iterates, each start, each fixed point the
drivers reach, and the kept sets and zero-shot decisions that follow, to 1e-12 relative."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, strategies as st

import qmanip as qm
from qmanip import kernels
from qmanip.bounds import operators
from qmanip.bounds.intervals import IntervalModel
from brute import dense, expected_reward, problems
import twins

REL = 1e-12


def _close(got, want, what):
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    scale = max(1.0, float(np.abs(want).max(initial=0.0)))
    err = float(np.abs(got - want).max(initial=0.0))
    assert err <= REL * scale, f"{what}: differs from its twin by {err:.3g} (scale {scale:.3g})"


def _linear(draw, n):
    return qm.Linear(draw(st.lists(st.floats(-2, 2, allow_nan=False).map(lambda x: round(x, 3)), min_size=n,
                                   max_size=n)))


def _noisy(draw, n):
    return qm.Noisy(_linear(draw, n), draw(st.floats(-0.5, 0.0)), draw(st.floats(0.0, 0.5)))


def _iterates(p, seed, scale=5.0):
    rng = np.random.default_rng(seed)
    return rng.normal(scale=scale, size=(p.S, p.A)), rng.normal(scale=scale, size=(p.S, p.A))


def _lite(p):
    return kernels.lite_model(p.next_state, p.lite_model, p.target_reward, p.terminal)


def _params(p, monotone=False):
    high, low = qm.bounds.noise_shifts(p)
    return kernels.BoundParams(p.gamma, float(high), float(low), monotone)


@given(p=problems(), seed=st.integers(0, 2**31), weighted=st.booleans())
def test_expectation_sweep_is_the_bellman_backup(p, seed, weighted):
    q, _ = _iterates(p, seed)
    pol = None
    if weighted:
        pol = np.random.default_rng(seed + 1).dirichlet(np.ones(p.A), size=p.S)
    m = kernels.slot_model(p.next_state, p.prob, p.target_reward, p.terminal)
    want = twins.bellman(dense(p), expected_reward(p, p.target_reward), p.gamma, p.terminal, q, pol)
    _close(operators.expectation_sweep(m, p.gamma, q, pol), want, "expectation sweep")


@given(p=problems(), seed=st.integers(0, 2**31))
def test_source_sweep_backs_up_the_reward_and_its_negation(p, seed):
    a, b = _iterates(p, seed)
    R = p.source_rewards[0]
    m = kernels.slot_model(p.next_state, p.prob, np.ascontiguousarray(R), p.terminal)
    want = twins.source_pair(dense(p), expected_reward(p, R), p.gamma, p.terminal, np.stack([a, b]))
    _close(operators.source_sweep(m, p.gamma, np.stack([a, b])), want, "source sweep")


def _tied(rng, shape):
    """Random values with ties (rounded), so that first-of-largest choices are exercised."""
    return np.round(rng.normal(scale=2.0, size=shape), 0)


@pytest.mark.parametrize("nchunks", [1, 3])
@given(p=problems(), seed=st.integers(0, 2**31))
def test_the_sources_full_sweep_adopts_the_greedy_actions_and_their_slots(nchunks, p, seed):
    # the modified policy iteration's full sweep: the twin's backup, the first action of largest
    # new Q per channel with that action's slots copied where it changed, the count of changes,
    # and the residual of gamma V
    rng = np.random.default_rng(seed)
    # every other state's action 1 repeats action 0, so the new Q ties there
    ns, pr, R = (np.array(x) for x in (p.next_state, p.prob, p.source_rewards[0]))
    for x in (ns, pr, R):
        x[::2, 1:2] = x[::2, :1]
    p = replace(p, next_state=ns, prob=pr, source_rewards=np.stack([R] * p.n_sources))
    m = kernels.slot_model(p.next_state, p.prob, R, p.terminal)
    q = _tied(rng, (2, p.S, p.A))
    cur = kernels.ValueTables(q.copy(), np.zeros((p.S, 2)))
    kernels._pm_values(m, p.gamma, cur)
    want_v = np.where(p.terminal[:, None], 0.0, p.gamma * q.max(axis=2).T)
    assert np.array_equal(cur.v, want_v)
    split = kernels.ValueTables(q.copy(), np.full((p.S, 2), np.nan))
    kernels._pm_values(m, p.gamma, split, 3)
    assert np.array_equal(split.v, want_v)
    nxt = kernels.ValueTables(np.empty_like(q), np.empty((p.S, 2)))
    work = kernels.eval_work(p.S, p.K, p.next_state.dtype)
    old = rng.integers(0, p.A, (2, p.S))
    work.policy[:] = old
    for c in range(2):
        work.next_state[c], work.prob[c], work.reward[c] = (x[np.arange(p.S), old[c]] for x in (p.next_state, p.prob, R))
    out = kernels._pm_sweep(m, p.gamma, nchunks, cur, nxt, work, True)
    want = twins.source_pair(dense(p), expected_reward(p, R), p.gamma, p.terminal, q)
    _close(nxt.q, want, "source sweep")
    best = nxt.q.argmax(axis=2)  # the first of the largest
    assert np.array_equal(work.policy, best)
    assert out[4] == (best != old).sum()
    for c in range(2):
        for x, full in ((work.next_state, p.next_state), (work.prob, p.prob), (work.reward, R)):
            assert np.array_equal(x[c], full[np.arange(p.S), best[c]])
    assert np.array_equal(out[2:4], np.abs(nxt.v - cur.v).max(axis=0))
    plain = kernels._pm_sweep(m, p.gamma, nchunks, cur, kernels.ValueTables(np.empty_like(q), np.empty((p.S, 2))),
                               kernels.eval_work(0, p.K, p.next_state.dtype), False)
    assert plain[4] == 0 and np.array_equal(plain[:4], out[:4])


@pytest.mark.parametrize("nchunks", [1, 3])
@given(p=problems(), seed=st.integers(0, 2**31))
def test_the_sources_evaluation_sweep_backs_up_the_greedy_policies(nchunks, p, seed):
    rng = np.random.default_rng(seed)
    R = np.ascontiguousarray(p.source_rewards[-1])
    m = kernels.slot_model(p.next_state, p.prob, R, p.terminal)
    work = kernels.eval_work(p.S, p.K, p.next_state.dtype)
    q = _tied(rng, (2, p.S, p.A))
    assert kernels._pm_greedy(nchunks, m, q, work) == 2 * p.S  # every entry was -1
    assert np.array_equal(work.policy, q.argmax(axis=2))
    v_in = rng.normal(size=(2, p.S))
    v_out = np.full((2, p.S), np.nan)
    moved, total = np.empty(2), np.empty(2)
    kernels._pm_eval_sweep(nchunks, p.terminal, work, p.gamma, v_in, v_out, moved, total)
    T, r = dense(p), expected_reward(p, R)
    for c, sign in ((0, 1.0), (1, -1.0)):
        want = twins.policy_values(T, sign * r, p.gamma, p.terminal, work.policy[c], v_in[c])
        _close(v_out[c], want, f"evaluation sweep, channel {c}")
        live = ~p.terminal
        assert moved[c] == np.abs(v_out[c] - v_in[c])[live].max(initial=0.0)
        want_total = 0.0
        for d in (v_out[c] - v_in[c])[live]:  # in state order (one block: these problems are small)
            want_total += d
        assert total[c] == want_total
    assert kernels._pm_greedy(nchunks, m, q, work) == 0  # already greedy: nothing changes


@pytest.mark.parametrize("monotone", [False, True])
@given(p=problems(combination=_noisy), seed=st.integers(0, 2**31))
def test_qm_and_mqm_sweeps(monotone, p, seed):
    ub, lb = _iterates(p, seed)
    high, low = qm.bounds.noise_shifts(p)
    sweep = operators.mqm_sweep if monotone else operators.qm_sweep
    got = sweep(_lite(p), _params(p), ub, lb)
    want = twins.qm(p.next_state, p.lite_model, p.target_reward, p.gamma, p.terminal, ub, lb, high, low, monotone)
    _close(got[0], want[0], "UB sweep")
    _close(got[1], want[1], "LB sweep")


@given(p=problems(combination=_noisy), seed=st.integers(0, 2**31))
def test_a_linear_target_read_from_the_sources_is_the_materialised_one_bit_for_bit(p, seed):
    """The bound sweeps read a linear target of one or two sources as ``w_1 R_1 + w_2 R_2`` from
    the sources' arrays (no ``(S, A, K)`` target): the same bits as sweeping the materialised
    target, which :class:`~qmanip.model.combine.Linear` sums left to right; the drivers and prune never
    materialise it. Three sources or more read the materialised target."""
    w = np.asarray(p.combination.base.weights)
    R = p.source_rewards
    want = w[0] * R[0]
    for i in range(1, len(w)):
        want = want + w[i] * R[i]
    fresh = p.replace()
    np.testing.assert_array_equal(p.target_reward, want)
    if len(w) > 2:  # three sources or more: the sweeps read the materialised target
        with pytest.raises(ValueError, match=r"^weights: expected float64 \(-1,\), got float64 \(3,\)$"):
            kernels.lite_model(p.next_state, p.lite_model, R, p.terminal, weights=w)
        assert qm.bounds.start.lite_reward_model(fresh, p.lite_model).rewards.shape[0] == 1
        return
    ub, lb = _iterates(p, seed)
    through = kernels.lite_model(p.next_state, p.lite_model, R, p.terminal, weights=w)
    for sweep in (operators.qm_sweep, operators.mqm_sweep):
        got, ref = sweep(through, _params(p), ub, lb), sweep(_lite(p), _params(p), ub, lb)
        np.testing.assert_array_equal(got[0], ref[0])
        np.testing.assert_array_equal(got[1], ref[1])
    qm.compute_bounds(fresh, "mqm", stop="decisions")
    assert qm.prune(fresh, qm.compute_bounds(fresh, "qm", stop="decisions")).keep.shape == (p.S, p.A)
    assert "target_reward" not in fresh.__dict__
    assert qm.bounds.start.lite_reward_model(fresh, p.lite_model).rewards.shape[0] == len(w)


@pytest.mark.parametrize("where", ["read", "none", "one"])
@given(p=problems(combination=_noisy))
def test_the_target_range_in_blocks_is_the_whole_arrays(where, p):
    from qmanip.bounds import start as iteration

    mask = {"read": p.read_slots().copy(), "none": np.zeros(p.next_state.shape, bool),
            "one": np.zeros(p.next_state.shape, bool)}[where]
    if where == "one":
        mask.flat[0] = True
    fresh = p.replace()
    saved, iteration.TARGET_BLOCK_SLOTS = iteration.TARGET_BLOCK_SLOTS, 1   # a block per state
    try:
        got = iteration.target_range(fresh, mask), iteration.target_abs_max(fresh, mask)
    finally:
        iteration.TARGET_BLOCK_SLOTS = saved
    assert "target_reward" not in fresh.__dict__
    want = qm.bounds.reward_range(p.target_reward, mask)
    assert got[0] == want and got[1] == qm.solve.solvers._abs_max(p.target_reward, mask)
    assert iteration.target_range(p, mask) == want  # materialised: read from the array


@pytest.mark.parametrize("monotone", [False, True])
@given(p=problems(combination=_noisy), seed=st.integers(0, 2**31), width=st.sampled_from([0.0, 0.05, 0.3, 1.0]),
       counts=st.booleans())
def test_interval_sweeps(monotone, p, seed, width, counts):
    ub, lb = _iterates(p, seed)
    if counts:  # unseen mass and reward bounds of unseen transitions
        c = np.random.default_rng(seed).integers(0, 4, size=p.next_state.shape) * (p.prob > 0)
        iv = qm.bounds.intervals.count_intervals(p, c, 0.1)
    else:
        iv = IntervalModel.widened(p, width)
    high, low = qm.bounds.noise_shifts(p)
    arrays = kernels.interval_arrays(p.next_state, iv.lo, iv.hi, iv.miss_hi, p.target_reward, p.terminal)
    params = kernels.BoundParams(p.gamma, float(high), float(low), monotone, float(iv.r_lo), float(iv.r_hi))
    sweep = operators.interval_mqm_sweep if monotone else operators.interval_qm_sweep
    got = sweep(arrays, params, ub, lb)
    want = twins.interval(p, iv, p.gamma, ub, lb, high, low, monotone)
    _close(got[0], want[0], "interval UB sweep")
    _close(got[1], want[1], "interval LB sweep")


@given(p=problems(combination=_noisy))
def test_qm_start_is_the_reward_range_start(p):
    high, low = qm.bounds.noise_shifts(p)
    got = qm.bounds.reward_range_start(p.target_reward, p.gamma, high, low, where=p.lite_model)
    want = twins.qm_start(p.target_reward, p.lite_model, p.gamma, high, low)
    _close(got, want, "Q-M start")


@given(p=problems(combination=_linear))
def test_mqm_start_is_the_lemma(p):
    var = qm.source_variants(p)
    c = p.combination.weights
    got = operators.mqm_start(c, var.q_star, var.q_mu)
    want = twins.mqm_start(c, var.q_star, var.q_mu)
    _close(got[0], want[0], "M-Q-M UB start")
    _close(got[1], want[1], "M-Q-M LB start")
    # and the start initial_bounds returns is that, widened by its margin, terminal rows 0
    ub0, lb0, margin, _ = qm.initial_bounds(p)
    live = ~p.terminal
    _close(ub0[live] - margin, want[0][live], "initial_bounds UB")
    _close(lb0[live] + margin, want[1][live], "initial_bounds LB")


def _raw(b, p):
    """The iterate the driver stopped at, before its widening."""
    live = (~p.terminal)[:, None]
    return b.ub - b.margin * live, b.lb + b.margin * live


@pytest.mark.parametrize("method", ["qm", "mqm"])
@given(p=problems(combination=_linear))
def test_fixed_points_kept_sets_and_zero_shot_equal_the_twins(method, p):
    b = qm.compute_bounds(p, method, tol=1e-14, stop="tolerance")
    reach, R, term, g = p.lite_model, p.target_reward, p.terminal, p.gamma
    if method == "qm":
        start = twins.qm_start(R, reach, g)
        start = (np.full((p.S, p.A), start[0]), np.full((p.S, p.A), start[1]))
    else:
        var = qm.source_variants(p, tol=1e-14)
        start = twins.mqm_start(p.combination.weights, var.q_star, var.q_mu)
    fp = twins.fixed_point(lambda u, l: twins.qm(p.next_state, reach, R, g, term, u, l, monotone=method == "mqm"),
                           start)
    ub, lb = _raw(b, p)
    scale = max(1.0, float(np.abs(fp[0]).max()), float(np.abs(fp[1]).max()))
    slack = 2 * g * b.residual / (1 - g) + (b.margin if method == "mqm" else 0.0) + REL * scale
    for got, want, what in ((ub, fp[0], "UB"), (lb, fp[1], "LB")):
        err = float(np.abs(got - want).max())
        assert err <= slack, f"{method} {what} fixed point differs from the twin's by {err:.3g} (> {slack:.3g})"
    # the twin's fixed point, widened as qmanip widens: the same decisions, away from exact ties
    live = (~term)[:, None]
    tu, tl = fp[0] + b.margin * live, fp[1] - b.margin * live
    pr = qm.prune(p, b)
    clear = twins.decision_margin(tu, tl) > 4 * slack + 1e-9 * scale
    clear[term] = False
    np.testing.assert_array_equal(pr.keep[clear], twins.keep(tu, tl)[clear])
    # the zero-shot rule: the same tolerance, and the same claim unless the widest gap sits on it
    tol = twins.zero_shot_tolerance(b.margin, b.residual, g, b.ub, b.lb)
    assert pr.zero_shot_tol == pytest.approx(tol, rel=1e-12, abs=1e-300)
    claim, policy, widest = twins.zero_shot(p, b.ub, b.lb, pr.keep, tol)
    if abs(widest - tol) > 1e-9 * scale:
        small = pr.zero_shot_epsilon <= 1e-6 * pr.value_scale or pr.value_scale == 0
        assert pr.bounds_meet == claim and pr.zero_shot == (claim and b.sound and small)
    if claim:
        np.testing.assert_array_equal(pr.policy[~term], policy[~term])
    # the public rule and epsilon, called on their own, say what prune said
    meet, zs_policy, zs_tol = qm.zero_shot(p, b, pr.keep)
    assert (meet, zs_tol) == (pr.bounds_meet, pr.zero_shot_tol)
    np.testing.assert_array_equal(zs_policy, pr.policy)
    assert qm.bounds.pruning.claim_epsilon(p, b, pr.keep) == pr.zero_shot_epsilon


@given(p=problems(combination=_linear), seed=st.integers(0, 2**31))
def test_the_drivers_iterate_the_sweeps(p, seed):
    """k sweeps of the driver equal k applications of the twin, for k = 1..4."""
    ub0, lb0 = _iterates(p, seed)
    ub0[p.terminal] = lb0[p.terminal] = 0.0
    for k in range(1, 5):
        b = qm.qm_bounds(p, start=(ub0, lb0), max_sweeps=k, tol=1e-300, stop="tolerance")
        x = (ub0, lb0)
        for _ in range(k):
            x = twins.qm(p.next_state, p.lite_model, p.target_reward, p.gamma, p.terminal, *x)
        got = _raw(b, p)   # the driver's iterate, its widening taken back off
        _close(got[0], x[0], f"{k} Q-M sweeps (UB)")
        _close(got[1], x[1], f"{k} Q-M sweeps (LB)")


@given(p=problems(max_states=4), seed=st.integers(0, 2**31), delta=st.sampled_from([0.01, 0.05, 0.5]),
       mode=st.sampled_from(["open", "support", "known"]))
def test_count_intervals_are_the_exact_binomial_intervals(p, seed, delta, mode):
    rng = np.random.default_rng(seed)
    counts = rng.integers(0, 5, size=p.next_state.shape) * (p.prob > 0) * (rng.random(p.next_state.shape[:2]) < 0.8)[..., None]
    kw, twin_kw = {}, {}
    if mode == "support":
        kw["support"] = twin_kw["support"] = p.lite_model
    if mode == "known":
        kw["known"] = twin_kw["known"] = rng.random(p.next_state.shape) < 0.7
    iv = qm.bounds.intervals.count_intervals(p, counts, delta, **kw)
    lo, hi, miss = twins.count_intervals(counts, delta, **twin_kw)
    np.testing.assert_allclose(iv.lo, lo, atol=1e-9)
    np.testing.assert_allclose(iv.hi, hi, atol=1e-9)
    np.testing.assert_allclose(iv.miss_hi, miss, atol=1e-9)
    # the unseen transitions' rewards default to the range over the known slots
    seen = (p.lite_model if mode == "support" else (counts > 0) & kw.get("known", True))
    r = p.target_reward[seen]
    assert (iv.r_lo, iv.r_hi) == ((float(r.min()), float(r.max())) if r.size else (0.0, 0.0))


@given(p=problems(), seed=st.integers(0, 2**31))
def test_support_and_exact_interval_models(p, seed):
    sup = IntervalModel.support(p)
    np.testing.assert_array_equal(sup.lo, np.zeros(p.next_state.shape))
    np.testing.assert_array_equal(sup.hi, p.lite_model.astype(float))
    np.testing.assert_array_equal(sup.miss_hi, np.zeros(p.next_state.shape[:2]))
    ex = IntervalModel.exact(p)
    live_rows = np.where(p.terminal[:, None, None], 0.0, p.prob)  # terminal rows, never read, hold 0
    np.testing.assert_array_equal(ex.lo, live_rows)
    np.testing.assert_array_equal(ex.hi, live_rows)
    assert sup.contains(np.asarray(p.prob)).all() and ex.contains(live_rows).all()
    moved = np.array(live_rows)
    s, a = np.unravel_index(int(np.argmax(moved.max(axis=2))), moved.shape[:2])
    moved[s, a] = np.roll(moved[s, a], 1)
    inside = ex.contains(moved)
    assert inside[s, a] == bool(np.allclose(moved[s, a], live_rows[s, a]))
    assert ex.contains(moved, tol=1.0).all()


def test_the_evaluation_sweeps_sums_are_blocked_in_order_and_the_same_on_any_threads():
    """Over several :data:`~qmanip.kernels.SUM_BLOCK` blocks: ``total`` is each block's sum in
    state order, the blocks added in order, and serial and parallel sweeps give the same bits."""
    S = 2 * kernels.SUM_BLOCK + 1234
    p = qm.domains.make("random", S=S, A=3, K=4, seed=3)
    m = kernels.slot_model(p.next_state, p.prob, np.ascontiguousarray(p.source_rewards[0]), p.terminal)
    work = kernels.eval_work(S, p.K, p.next_state.dtype)
    rng = np.random.default_rng(0)
    kernels._pm_greedy(1, m, rng.normal(size=(2, S, p.A)), work)
    v_in = rng.normal(size=(2, S))
    got = []
    for nchunks in (1, 4):
        v_out, moved, total = np.full((2, S), np.nan), np.empty(2), np.empty(2)
        kernels._pm_eval_sweep(nchunks, p.terminal, work, p.gamma, v_in, v_out, moved, total)
        got.append((v_out, moved, total))
    for a, b in zip(*got):
        assert np.array_equal(a, b)
    v_out, moved, total = got[0]
    for c in range(2):
        want = 0.0
        for b in range(0, S, kernels.SUM_BLOCK):
            part = 0.0
            for d in (v_out[c] - v_in[c])[b:b + kernels.SUM_BLOCK][~p.terminal[b:b + kernels.SUM_BLOCK]]:
                part += d
            want += part
        assert total[c] == want
        assert moved[c] == np.abs(v_out[c] - v_in[c])[~p.terminal].max()


@pytest.mark.parametrize("all_actions", [False, True])
@given(p=problems(), seed=st.integers(0, 2**31))
def test_reachable_states_are_the_closure_of_the_start(all_actions, p, seed):
    """The breadth-first search with its cache hints against a plain closure: the start (any
    mass, terminal states included), then every successor of a reached live state through a
    reachable slot of the policy's action (of every action with ``-1``)."""
    rng = np.random.default_rng(seed)
    policy = np.full(p.S, -1, np.int64) if all_actions else rng.integers(0, p.A, p.S).astype(np.int64)
    start = rng.random(p.S) < 0.3 if seed % 2 else p.initial > 0
    got = kernels.reachable_states(*kernels.read_only(p.next_state, p.lite_model, p.terminal), start, policy)
    want = start.copy()
    frontier = list(np.flatnonzero(start))
    while frontier:
        s = frontier.pop()
        if p.terminal[s]:
            continue
        for a in (range(p.A) if policy[s] < 0 else [policy[s]]):
            for k in range(p.K):
                j = p.next_state[s, a, k]
                if p.lite_model[s, a, k] and not want[j]:
                    want[j] = True
                    frontier.append(j)
    assert np.array_equal(got, want)


def test_reachable_states_over_many_queue_hints():
    """A chain longer than the hints' lead (``REACH_AHEAD``): every state, in both orders."""
    S = 10 * kernels.REACH_AHEAD
    nxt = np.zeros((S, 2, 1), np.int32)
    nxt[:, 0, 0] = np.minimum(np.arange(S) + 1, S - 1)
    nxt[:, 1, 0] = np.maximum(np.arange(S) - 1, 0)
    reach = np.ones((S, 2, 1), bool)
    term = np.zeros(S, bool)
    for start_at, action, want in ((0, 0, S), (S - 1, 1, S), (S // 2, 0, S - S // 2)):
        start = np.zeros(S, bool)
        start[start_at] = True
        got = kernels.reachable_states(nxt, reach, term, start, np.full(S, action, np.int64))
        assert got.sum() == want
