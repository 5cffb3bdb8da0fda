"""The solvers' contracts, exactly: policy evaluation on both of its paths against the dense linear
solve, the policy and reward checks, greedy policies over kept actions, and value iteration
continued from a start. Written against the survivors of a mutation run (CONTRIBUTING.md)."""

import numpy as np
import pytest

import qmanip as qm
from qmanip.solve import solvers as solve
from brute import brute_vi, linear_solve, make_problem


@pytest.fixture
def p():
    return make_problem(np.random.default_rng(3), 9, 3, 3, 2, 0.9, 2)


@pytest.mark.parametrize("method", ["linear", "iterative"])
def test_policy_evaluation_on_both_paths_matches_the_dense_solve(p, method):
    rng = np.random.default_rng(0)
    pol = rng.integers(0, p.A, size=p.S)
    want = linear_solve(p, p.target_reward, pol)
    sol = qm.evaluate_policy(p, pol, method=method)
    live = ~p.terminal
    assert np.abs(sol.q - want)[live].max() <= sol.error
    assert sol.error < 1e-8
    np.testing.assert_allclose(sol.v, np.where(p.terminal, 0.0, want[np.arange(p.S), pol]), atol=1e-8)
    assert (sol.v[p.terminal] == 0).all() and sol.v.shape == (p.S,)
    # a stochastic policy: v is the weighted sum of q
    w = rng.random((p.S, p.A))
    w /= w.sum(axis=1, keepdims=True)
    s2 = qm.evaluate_policy(p, w, method=method)
    np.testing.assert_allclose(s2.v, np.where(p.terminal, 0.0, (w * s2.q).sum(axis=1)), atol=1e-9)
    assert (s2.sweeps == 0) == (method == "linear")


def test_policy_evaluation_picks_its_method_by_size(p, monkeypatch):
    monkeypatch.setattr(solve, "DENSE_STATES", p.S)
    assert qm.evaluate_policy(p, np.zeros(p.S, int)).sweeps == 0           # S == DENSE_STATES: linear
    monkeypatch.setattr(solve, "DENSE_STATES", p.S - 1)
    assert qm.evaluate_policy(p, np.zeros(p.S, int)).sweeps > 0            # above it: iterative
    monkeypatch.setattr(solve, "LINEAR_MAX_STATES", p.S)
    qm.evaluate_policy(p, np.zeros(p.S, int), method="linear")             # S == the cap: allowed
    monkeypatch.setattr(solve, "LINEAR_MAX_STATES", p.S - 1)
    with pytest.raises(ValueError, match=rf"method: 'linear' builds a dense 9 x 9 system \({8 * 81 / 1e9:.3g} GB\); "
                                         rf"it is allowed up to 8 states, use 'iterative'"):
        qm.evaluate_policy(p, np.zeros(p.S, int), method="linear")


@pytest.mark.parametrize("policy, says", [
    (np.zeros(9), r"policy: expected action indices in 0\.\.2, shape \(9,\)"),          # floats, not indices
    (np.full(9, 3), r"policy: expected action indices in 0\.\.2"),
    (np.full(9, -1), r"policy: expected action indices in 0\.\.2"),
    (np.full((9, 3), 0.5), r"policy: each row of an \(S, A\) policy must be a probability distribution"),
    (np.where(np.eye(9, 3) > 0, 1.0, -0.0) - np.eye(9, 3) * 2, r"policy: each row"),
    (np.zeros((9, 2)), r"policy: expected shape \(9,\) or \(9, 3\), got \(9, 2\)"),
])
def test_policy_checks(p, policy, says):
    with pytest.raises(ValueError, match=says):
        qm.evaluate_policy(p, policy)


def test_reward_checks_and_conversions(p):
    r = np.ones((p.S, p.A), dtype=int)         # an (S, A) integer reward is broadcast over the slots
    a = qm.evaluate_policy(p, np.zeros(p.S, int), reward=r)
    b = qm.evaluate_policy(p, np.zeros(p.S, int), reward=np.ones(p.next_state.shape))
    np.testing.assert_array_equal(a.q, b.q)
    for bad in (np.full(p.next_state.shape, np.nan), np.full(p.next_state.shape, np.inf)):
        with pytest.raises(ValueError, match="^reward: contains non-finite values$"):
            qm.value_iteration(p, bad)
    huge = np.full(p.next_state.shape, 1e308)   # finite, though max + min overflows: the check must not
    assert solve._reward(p, huge).max() == 1e308
    with pytest.raises(ValueError, match=r"reward: expected shape \(9, 3, 3\) or \(9, 3\), got \(9,\)"):
        qm.value_iteration(p, np.ones(9))


def test_greedy_policy_over_kept_actions():
    q = np.array([[1, 3, 2], [5, 5, 0], [0, 1, 2]])          # integers are accepted
    assert solve.greedy_policy(q).tolist() == [1, 0, 2]     # the lowest index on ties
    keep = np.array([[True, False, True], [False, True, True], [True, True, False]])
    assert solve.greedy_policy(q, keep).tolist() == [2, 1, 1]
    neg = -np.abs(q) - 1.0
    keep2 = np.array([[False, False, True]] * 3)
    assert solve.greedy_policy(neg, keep2).tolist() == [2, 2, 2]   # a pruned action never wins, however high


def test_value_iteration_continues_from_a_start(p):
    cold = qm.value_iteration(p, tol=1e-12)
    warm = qm.value_iteration(p, tol=1e-12, q0=cold.q.tolist())   # a list is accepted
    assert warm.sweeps < cold.sweeps and np.abs(warm.q - cold.q).max() <= cold.error + warm.error
    np.testing.assert_allclose(cold.q, brute_vi(p, p.target_reward), atol=cold.error + 1e-12)
    one = qm.value_iteration(p, max_sweeps=1)
    assert one.sweeps == 1


def test_policy_evaluation_states_its_error_exactly(p):
    """Both paths' proven errors, term by term, read over the slots a backup reads only: a huge reward
    on a terminal row changes nothing (rewards below 1 make the rounding term's floor of 1 show)."""
    from qmanip import kernels

    small = p.replace(source_rewards=0.1 * p.source_rewards)
    r = small.target_reward.copy()
    term = int(np.flatnonzero(p.terminal)[0])
    r[term] = 1e6                                 # never read: the state is terminal
    pol = np.zeros(p.S, int)
    w = np.zeros((p.S, p.A))
    w[:, 0] = 1.0
    from brute import documented_contraction

    S, A, K = p.next_state.shape
    g = p.gamma
    c = documented_contraction(p)  # T_pi's Lipschitz constant: gamma times the largest row mass
    model = kernels.slot_model(p.next_state, p.prob, r, p.terminal)
    lin = qm.evaluate_policy(small, pol, r, method="linear")
    _, _, _, rho = kernels.expect_iterate(model, g, lin.q, 0.0, 1, kernels.chunks_for(S, A, K), policy=w)
    read = np.abs(r[small.read_slots()]).max()
    scale = max(np.abs(lin.q).max(), read)
    assert scale < 1
    assert lin.error == rho / (1 - c) + (K + 2) * 4 * np.finfo(float).eps * 1.0 / (1 - c)
    it = qm.evaluate_policy(small, pol, r, method="iterative")
    _, _, sweeps, change = kernels.expect_iterate(model, g, np.zeros((S, A)), solve.DEFAULT_TOL, 1_000_000,
                                                   kernels.chunks_for(S, A, K), policy=w)
    assert it.sweeps == sweeps
    assert it.error == c * change / (1 - c) + solve.rounding_allowance(read / (1 - c), K, c)
