import numba
import numpy as np
import pytest
from brute import brute_vi, linear_solve, make_problem, problems
from hypothesis import given, settings, strategies as st

import qmanip as qm
from qmanip import domains
from qmanip.bounds.practice import estimate, practice_bounds
from qmanip.learning import hyperparameters, loop, setup, sqb
from qmanip.learning.methods import successor_features
from qmanip.learning.metrics import normalised_score, steps_to_threshold


def _covering(seed, S=5, A=2, K=2, det=False):
    """A small problem whose every non-terminal state can start an episode."""
    p = make_problem(np.random.default_rng(seed), S, A, K, 2, 0.8, 1, deterministic=det)
    init = (~p.terminal).astype(float)
    return p.replace(initial=init / init.sum(), max_steps=10)


@pytest.mark.slow
@pytest.mark.parametrize("det", [True, False])
def test_loop_converges_to_value_iteration(det):
    for seed in range(3):
        p = _covering(seed, det=det)
        Q = brute_vi(p, p.target_reward)
        r = qm.learn(p, "ql", seeds=[seed], steps=300_000, eval_every=100_000, eps_min=1.0, eps_decay=1.0,
                     alpha=0.02 if not det else 0.2)
        err = np.abs(r.q[0] - Q)[~p.terminal].max()
        assert err < (0.02 if det else 0.25) * max(1.0, np.abs(Q).max()), err


@given(problems())
@settings(max_examples=200)
def test_kept_actions_keep_the_optimal_value(p):
    from brute import dense

    keep = qm.prune(p, qm.mqm_bounds(p)).keep
    r = (p.prob * p.target_reward).sum(2)
    T = dense(p)
    # value iteration of the restricted MDP (max over kept actions only), run to convergence
    Q = np.zeros((p.S, p.A))
    for _ in range(200_000):
        V = np.where(keep, Q, -np.inf).max(1)
        V[p.terminal] = 0
        Q, before = np.where(p.terminal[:, None], 0, r + p.gamma * T @ V), Q
        if np.abs(Q - before).max() <= 1e-13:
            break
    else:
        raise AssertionError("the restricted value iteration did not converge")
    full = brute_vi(p, p.target_reward).max(1)
    assert np.allclose(np.where(keep, Q, -np.inf).max(1)[~p.terminal], full[~p.terminal], atol=1e-9)


def test_same_seed_same_curve_alone_or_in_a_batch_and_any_threads():
    kw = dict(sbf=2, steps=3000)
    alone = qm.learn("dollar-euro", "mqm", seeds=[3], **kw)
    batch = qm.learn("dollar-euro", "mqm", seeds=[1, 2, 3, 4, 5], **kw)
    np.testing.assert_array_equal(alone.returns[0], batch.returns[2])
    np.testing.assert_array_equal(alone.q[0], batch.q[2])
    n = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        single = qm.learn("dollar-euro", "mqm", seeds=[1, 2, 3, 4, 5], **kw)
    finally:
        numba.set_num_threads(n)
    np.testing.assert_array_equal(single.returns, batch.returns)
    other = qm.learn("dollar-euro", "mqm", seeds=[4], **kw)
    assert not np.array_equal(other.returns[0], alone.returns[0])


@pytest.mark.slow
def test_exact_evaluation_agrees_with_monte_carlo():
    p = domains.make("frozen-lake", sbf=2, seed=1)
    n = 4000
    kw = dict(steps=2400, eval_every=400)
    exact = qm.learn(p, "ql", seeds=[0, 1], **kw)
    mc = qm.learn(p, "ql", seeds=[0, 1], mc_rollouts=n, **kw)
    np.testing.assert_array_equal(exact.q, mc.q)  # evaluation draws from its own stream
    r = p.target_reward[p.lite_model]
    span = p.max_steps * (r.max() - r.min())
    half = span * np.sqrt(np.log(2 / 1e-6) / (2 * n))  # Hoeffding, 1e-6 per point
    assert (np.abs(exact.returns - mc.returns) <= half).all()
    assert np.abs(exact.returns - mc.returns).max() > 0


def test_gpi_start_is_max_of_exact_source_policy_evaluations():
    p = domains.make("race-track", sbf=3, seed=2)
    st_ = setup(p, "gpi", hyperparameters("race-track"))
    evals = []
    for R in p.source_rewards:
        pol = np.argmax(brute_vi(p, R), axis=1)
        evals.append(linear_solve(p, p.target_reward, pol))
    np.testing.assert_allclose(st_.q0, np.max(evals, axis=0), atol=1e-8)


def test_successor_features_equal_the_linear_solve():
    p = _covering(4, S=5, A=2, K=2)
    pol = np.array([0, 1, 0, 1, 0])
    exact = successor_features(p, pol)
    for i, R in enumerate(p.source_rewards):
        np.testing.assert_allclose(exact[i], linear_solve(p, R, pol), atol=1e-9)


def test_sfql_requires_a_linear_combination():
    with pytest.raises(ValueError, match="sfql"):
        qm.learn("autogen-cubic", "sfql", seeds=[0], steps=10)


@given(problems(), st.integers(0, 2**31))
def test_sqb_bounds_from_the_true_model_contain_q_star(p, seed):
    Q = brute_vi(p, p.target_reward)
    q = np.random.default_rng(seed).normal(scale=3, size=(p.S, p.A))
    q[p.terminal] = 0
    lo = np.full((p.S, p.A), -np.inf)
    hi = np.full((p.S, p.A), np.inf)
    from qmanip.kernels.sampling import cumulative

    mdp = loop.Mdp(p.next_state, p.prob, cumulative(p.prob), np.ascontiguousarray(p.target_reward), p.terminal,
                   p.initial, cumulative(p.initial))
    sqb.sqb_refresh(mdp, sqb.Sqb(np.array(p.prob), np.zeros((p.S, p.A)), lo, hi), q, p.gamma)
    live = ~p.terminal
    assert (lo[live] <= Q[live] + 1e-9).all() and (hi[live] >= Q[live] - 1e-9).all()


def test_mqm_clip_never_leaves_the_bounds():
    r = qm.learn("dollar-euro", "mqm-clip", seeds=range(4), sbf=3, steps=4000)
    for i, seed in enumerate(range(4)):
        p = domains.make("dollar-euro", sbf=3, seed=seed)
        b = qm.mqm_bounds(p)
        assert (r.q[i] <= b.ub + 1e-12).all() and (r.q[i] >= b.lb - 1e-12).all()


def test_practice_successors_are_a_subset_and_bounds_match_with_enough_steps():
    p = _covering(5, S=6, A=3, K=1, det=True)
    est = estimate(p, 100_000, seed=0, eps_min=1.0)
    assert not (est.lite_model & ~(p.prob > 0)).any(), "estimated successors outside the true support"
    assert est.steps == 100_000 * p.n_sources
    b, pr = practice_bounds(p, est, delta=0.0)
    exact = qm.mqm_bounds(p)
    live = ~p.terminal
    assert np.abs(b.ub - exact.ub)[live].max() < 1e-3 and np.abs(b.lb - exact.lb)[live].max() < 1e-3
    few = estimate(p, 5, seed=0)
    assert few.lite_model.sum() < est.lite_model.sum()


@pytest.mark.slow
def test_mqm_beats_ql_on_dollar_euro_sbf2():
    mqm = qm.learn("dollar-euro", "mqm", seeds=range(10), sbf=2)
    ql = qm.learn("dollar-euro", "ql", seeds=range(10), sbf=2)
    assert mqm.steps_to_threshold.mean() < ql.steps_to_threshold.mean()
    assert mqm.pruned_fraction.mean() > 0


@pytest.mark.parametrize("method", qm.LEARN_METHODS)
def test_every_method_runs_and_reports(method):
    r = qm.learn("dollar-euro", method, seeds=range(2), sbf=2, steps=600)
    assert r.returns.shape == (2, 600 // 12 + 1) and np.isfinite(r.returns).all()
    t = r.curve_table()
    assert set(t) == {"method", "seed", "step", "return", "score"} and len(t["step"]) == r.returns.size
    s = r.summary()
    assert s["method"] == method and 0 <= s["pruned_fraction"] <= 1


def test_steps_to_threshold_definition():
    score = np.array([[0, 1, 1, 1], [1, 0, 1, 1], [1, 1, 1, 0.5], [1, 1, 1, 1]])
    stt, cens = steps_to_threshold(score, np.array([0, 10, 20, 30]), 40)
    assert stt.tolist() == [10, 20, 40, 0] and cens.tolist() == [False, False, True, False]
    s = normalised_score(np.array([[0.0, 5.0]]), np.array([5.0]), np.array([0.0]))
    assert s.tolist() == [[0.0, 1.0]]


def test_bad_arguments():
    with pytest.raises(ValueError, match="method"):
        qm.learn("dollar-euro", "dqn", seeds=[0])
    with pytest.raises(ValueError, match="seeds"):
        qm.learn("dollar-euro", "ql", seeds=[])
    with pytest.raises(ValueError, match="hyperparameters: unknown option 'lr'"):
        qm.learn("dollar-euro", "ql", seeds=[0], lr=0.1)
    with pytest.raises(ValueError, match="alpha"):
        qm.learn("dollar-euro", "ql", seeds=[0], alpha=0)


@pytest.mark.parametrize("combination", [qm.Power([1.0, 0.5], 3), qm.Monotone(lambda r: np.tanh(r[0]) + r[1], 2)])
def test_practice_learns_the_absolute_tables_a_nonlinear_combination_needs(combination):
    """Power and user-monotone targets once failed in practice mode ("needs Q*_|R_i|"): the same
    transitions now train each Q*_|R_i|, which with enough steps matches the exact table, and the
    bounds then equal the exact nonlinear M-Q-M's."""
    import warnings

    p = _covering(5, S=6, A=3, K=1, det=True).replace(combination=combination)
    est = estimate(p, 100_000, seed=0, eps_min=1.0)
    exact = qm.source_variants(p, absolute=True)
    live = ~p.terminal
    assert np.abs(est.variants.q_abs - exact.q_abs)[:, live].max() < 1e-3
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", qm.ApproximateBoundsWarning)
        b, pr = practice_bounds(p, est, delta=0.0)
        ref = qm.mqm_bounds(p, stop="tolerance")
    assert b.method == "mqm-practice" and not b.sound and not pr.zero_shot
    assert np.abs(b.ub - ref.ub)[live].max() < 1e-2 and np.abs(b.lb - ref.lb)[live].max() < 1e-2
    assert linear_sources_untouched(p)


def linear_sources_untouched(p):
    """A linear problem's estimate carries no absolute tables (nothing learned it does not need)."""
    lin = p.replace(combination=None)
    return estimate(lin, 100, seed=0).variants.q_abs is None
