"""The reference variant (the authors' code), the protocol switches and the raw-curve metrics."""

import json

import numpy as np
import pandas as pd
import pytest
from brute import brute_vi, dense, make_problem

import qmanip as qm
from qmanip import domains
from qmanip.cli import main
from qmanip.fidelity.labels import DEPARTURES, fidelity
from qmanip.fidelity.protocol import REFERENCE, protocol
from qmanip.learning import loop, sqb
from qmanip.learning.methods import _authors_gpi_start
from qmanip.learning.metrics import area_deficit, deficit_ratio
from qmanip.learning.stats import mean_ci, median_ci


def _slot(p, s, a, s2):
    k = np.flatnonzero((p.next_state[s, a] == s2) & (p.prob[s, a] > 0))
    assert k.size == 1, f"no unique slot {s},{a}->{s2}"
    return k[0]


def test_dollar_euro_reference_has_two_problems():
    t = domains.task("dollar-euro", fidelity="reference")
    assert not t.consistent and t.problem.gamma == 0.99 and t.learner.gamma == 0.939
    L = domains.layout("dollar-euro")
    left, down, right = 2, 1, 3
    p, lr = t.problem, t.learner
    # the learner is paid on entering: 1.2 at (4, 4), -0.0001 in an ordinary cell
    assert lr.target_reward[31, down, _slot(lr, 31, down, 40)] == pytest.approx(1.2)
    assert lr.target_reward[20, right, _slot(lr, 20, right, 21)] == pytest.approx(-1e-4)
    # the bounds' sources pay the living reward except on the seven intended moves into the
    # terminals and one slip into (4, 4), as the authors' data file (with their code's overrides)
    paying = np.argwhere((p.source_rewards != -1e-4).any(axis=0) & p.lite_model)
    assert len(paying) == 8
    np.testing.assert_allclose(p.source_rewards[:, 1, left, _slot(p, 1, left, 0)], [1, 0])
    np.testing.assert_allclose(p.source_rewards[:, L.state(4, 5), left, _slot(p, 41, left, 40)], [0.6, 0.6])
    np.testing.assert_allclose(p.source_rewards[:, L.state(3, 4), left, _slot(p, 31, left, 40)], [0.65, 0.65])
    np.testing.assert_array_equal(p.next_state, lr.next_state)
    np.testing.assert_array_equal(p.prob, lr.prob)
    # an SBF draw keeps the two problems on the same dynamics
    t2 = domains.task("dollar-euro", sbf=3, seed=4, fidelity="reference")
    np.testing.assert_array_equal(t2.problem.prob, t2.learner.prob)
    np.testing.assert_array_equal(t2.problem.next_state, t2.learner.next_state)


def test_bound_gamma_alone_prunes_every_optimal_action_in_ten_states():
    # reference-code.md: "At 0.939 that pruning removes every optimal action in about 10 states per run at SBF 1"
    for seed in range(3):
        t = domains.task("dollar-euro", sbf=1, seed=seed, fidelity="paper+gamma")
        keep = qm.prune(t.problem, qm.mqm_bounds(t.problem)).keep
        Q = brute_vi(t.learner, t.learner.target_reward)
        opt = Q >= Q.max(axis=1, keepdims=True) - 1e-9
        lost = ~(keep & opt).any(axis=1) & ~t.learner.terminal
        assert lost.sum() == 10


def test_race_track_reference_jumps_and_wraps():
    L = domains.layout("race-track")
    paper, ref = domains.make("race-track"), domains.make("race-track", fidelity="reference")
    up2, right1, right2 = 2, 3, 4
    s = L.state(4, 2)  # up 2 passes the wall (3, 2)
    assert paper.prob[s, up2, _slot(paper, s, up2, L.state(3, 2))] == pytest.approx(0.88)
    assert ref.prob[s, up2, _slot(ref, s, up2, L.state(2, 2))] == pytest.approx(0.88)
    s = L.state(5, 6)  # right 2 off the right edge lands in the next row
    assert ref.prob[s, right2, _slot(ref, s, right2, L.state(6, 1))] == pytest.approx(0.88)
    assert paper.prob[s, right1, _slot(paper, s, right1, s)] > 0  # clipped, stays
    start = L.state(6, 0)
    np.testing.assert_allclose(ref.source_rewards[:, start, 0, _slot(ref, start, 0, start)], [3, 0.2, -4])
    net = ref.target_reward
    assert net[L.state(1, 1), 5, _slot(ref, L.state(1, 1), 5, L.state(1, 0))] == pytest.approx(2.0)
    assert net[L.state(5, 3), 0, _slot(ref, L.state(5, 3), 0, L.state(5, 3))] == pytest.approx(-0.1)


def test_autogen_reference_terminals_and_single_paying_pairs():
    for name, payoffs in (("autogen-linear", {(1, -1.1), (-1.1, 1), (0.6, 0.6)}),):
        for seed in range(3):
            p = domains.make(name, seed=seed, fidelity="reference")
            assert set(np.flatnonzero(p.terminal)) == {20, 35, 42}
            paying = np.argwhere((p.source_rewards != -0.001).any(axis=0))
            assert len(paying) == 3
            assert {tuple(np.round(p.source_rewards[:, s, a, k], 6)) for s, a, k in paying} == payoffs
            into = [p.next_state[s, a, k] for s, a, k in paying]
            assert sorted(into) == [20, 35, 42]
    assert domains.make("autogen-cubic", fidelity="reference").gamma == 0.99


def test_frozen_lake_reference_goal_and_single_mdp():
    p = domains.make("frozen-lake", fidelity="reference")
    assert p.target_reward[30, 2, _slot(p, 30, 2, 31)] == pytest.approx(1.2)
    a = domains.task("frozen-lake", sbf=2, seed=1, fidelity="reference")
    b = domains.task("frozen-lake", sbf=2, seed=7, fidelity="reference")
    np.testing.assert_array_equal(a.problem.prob, b.problem.prob)
    c = domains.task("frozen-lake", sbf=2, seed=7)
    assert not np.array_equal(c.problem.prob, domains.task("frozen-lake", sbf=2, seed=1).problem.prob)


def test_reference_sbf_is_per_state_top_k_in_argsort_order():
    base = domains.make("dollar-euro")
    p = domains.apply_sbf(base, 3, 5, mode="reference")
    k = np.random.default_rng(5).integers(1, 4, size=base.S)
    T, Tb = dense(p), dense(base)
    for s in np.flatnonzero(~base.terminal):
        for a in range(base.A):
            kept = set(np.argsort(Tb[s, a])[-k[s]:]) & set(np.flatnonzero(Tb[s, a] > 0))
            assert set(np.flatnonzero(T[s, a] > 0)) == kept
            np.testing.assert_allclose(T[s, a, sorted(kept)], Tb[s, a, sorted(kept)] / Tb[s, a, sorted(kept)].sum())


def test_fidelity_labels_and_errors():
    f = fidelity("reference")
    v, p = f.domain, f.protocol
    assert f.label == "reference" and fidelity(f) is f
    assert v.sbf == "reference" and p.evaluation == "sampled" and not p.train_cap
    _, v, p = fidelity("paper+gamma+evaluation")
    assert v.gamma == "reference" and v.rewards == "paper" and p.evaluation == "sampled" and p.td_max == "kept"
    assert set(DEPARTURES) >= {"sbf", "rewards", "gamma", "single-mdp", "evaluation", "epsilon", "td-max", "gpi", "sqb"}
    with pytest.raises(ValueError, match="unknown departure 'colour'"):
        fidelity("paper+colour")
    with pytest.raises(ValueError, match="protocol.td_max"):
        protocol("paper").__class__(td_max="some")
    # the authors' ties: their M-Q-M learner at random everywhere, the baselines by lowest index but
    # in Dollar-Euro's training
    assert REFERENCE.random_ties("race-track", masked=True) == (True, True)
    assert REFERENCE.random_ties("race-track", masked=False) == (False, False)
    assert REFERENCE.random_ties("dollar-euro", masked=False) == (True, False)
    assert protocol("paper").random_ties("dollar-euro", masked=True) == (False, False)
    assert protocol("paper+ties").ties == "reference" and protocol("paper+terminal").terminal == "initial"
    with pytest.raises(ValueError, match="combination"):
        domains.task("dollar-euro", fidelity="reference", combination={"kind": "linear", "weights": [1, -1]})


def _loop_problem():
    """Two states, two actions, no terminal reachable: only a cap can end an episode."""
    nxt = np.zeros((3, 2, 1), np.int64)
    nxt[0, :, 0] = [1, 0]
    nxt[1, :, 0] = [0, 1]
    nxt[2] = 2
    prob = np.ones((3, 2, 1))
    rew = np.zeros((1, 3, 2, 1))
    rew[0, 0, 0] = 1.0
    return qm.Problem(nxt, prob, rew, np.array([False, False, True]), np.array([1.0, 0, 0]), 0.9, max_steps=10)


def test_without_a_training_cap_episodes_end_only_at_terminal_states():
    p = _loop_problem()
    capped = qm.learn(p, "ql", seeds=2, steps=1000, eval_every=500)
    stream = qm.learn(p, "ql", seeds=2, steps=1000, eval_every=500, protocol="paper+epsilon")
    assert (capped.episodes == 100).all() and (stream.episodes == 0).all()


def test_td_max_over_all_actions_reads_pruned_actions():
    p = domains.make("dollar-euro", sbf=1, seed=0)
    kept = qm.learn(p, "mqm", seeds=1, steps=3000, q_init=5.0)
    every = qm.learn(p, "mqm", seeds=1, steps=3000, q_init=5.0, protocol="paper+td-max")
    keep = qm.prune(p, qm.mqm_bounds(p)).keep & ~p.terminal[:, None]
    # the pruned actions' untouched 5.0 leak into the TD targets of the kept ones
    assert (every.q[0][keep] > kept.q[0][keep] + 0.5).any() and (every.q[0][keep] >= kept.q[0][keep] - 1e-9).all()


def test_sampled_evaluation_and_random_ties_are_reproducible_in_any_batch():
    kw = dict(sbf=2, steps=2400, fidelity="reference")
    one = qm.learn("dollar-euro", "mqm", seeds=[4], **kw)
    many = qm.learn("dollar-euro", "mqm", seeds=[2, 3, 4], **kw)
    np.testing.assert_array_equal(one.returns[0], many.returns[2])
    first = qm.learn("dollar-euro", "mqm", seeds=[4], protocol="reference", sbf=2, steps=2400,
                     fidelity="paper")
    assert not np.array_equal(first.returns[0], one.returns[0])


def test_authors_gpi_start_is_its_fixed_point():
    p = make_problem(np.random.default_rng(3), 6, 3, 3, 2, 0.9, 1)
    q = _authors_gpi_start(p)
    var = qm.source_variants(p)
    r = (p.prob * p.target_reward).sum(axis=2)
    T = dense(p)
    for src in var.q_star:
        g = np.argmax(src, axis=1)
    tables = []
    for src in var.q_star:
        g = np.argmax(src, axis=1)
        x = src.copy()
        for _ in range(3000):
            v = np.where(p.terminal, 0.0, x.max(axis=1))
            x[np.arange(p.S), g] = np.where(p.terminal, 0.0, r[np.arange(p.S), g] + p.gamma * T[np.arange(p.S), g] @ v)
        tables.append(x)
    np.testing.assert_allclose(q, np.max(tables, axis=0), atol=1e-9)


def _mdp(p):
    """``p`` as one seed's :class:`~qmanip.learning.loop.Mdp`."""
    from qmanip.kernels.sampling import cumulative

    return loop.Mdp(p.next_state, p.prob, cumulative(p.prob), np.ascontiguousarray(p.target_reward), p.terminal,
                    p.initial, cumulative(p.initial))


def test_authors_sqb_bounds_follow_their_formula():
    p = make_problem(np.random.default_rng(8), 5, 2, 3, 1, 0.9, 1)
    rng = np.random.default_rng(1)
    counts = rng.integers(0, 3, size=p.next_state.shape).astype(float) * (p.prob > 0)
    rtab = rng.normal(size=(p.S, p.A))
    q = rng.normal(size=(p.S, p.A))
    lo, hi = np.empty((p.S, p.A)), np.empty((p.S, p.A))
    sqb.sqb_reference_bounds(_mdp(p), sqb.Sqb(counts, rtab, lo, hi), q, p.gamma, 5.0)
    # their formula, written over the dense model
    S, A, beta, g = p.S, p.A, 5.0, p.gamma
    D = np.zeros((S, A, S))
    for s in range(S):
        for a in range(A):
            for k in range(p.K):
                D[s, a, p.next_state[s, a, k]] += counts[s, a, k]
    n = D.sum(axis=2, keepdims=True)
    P = np.divide(D, n, out=np.zeros_like(D), where=n > 0)
    qc = q - (q.max() + q.min()) / 2
    pi = np.exp(beta * q) / np.exp(beta * q).sum(axis=1, keepdims=True)
    into = np.einsum("sap,sa->p", P, np.exp(beta * qc))
    qj = np.log(pi * into[:, None] + 1e-12) / beta
    delta = np.where(p.terminal[:, None], 0.0, rtab + g * qj - q)
    L = np.maximum(q + delta + g * delta.min() / (1 - g), rtab.min() / (1 - g))
    U = np.minimum(q + delta + g * delta.max() / (1 - g), rtab.max() / (1 - g))
    np.testing.assert_allclose(lo, L, atol=1e-12)
    np.testing.assert_allclose(hi, U, atol=1e-12)


def test_paper_sqb_bounds_are_replaced_and_valid_for_the_completed_model():
    p = make_problem(np.random.default_rng(2), 6, 2, 2, 1, 0.9, 1)
    Q = brute_vi(p, p.target_reward)
    lo, hi = np.full((p.S, p.A), -np.inf), np.full((p.S, p.A), np.inf)
    sqb.sqb_refresh(_mdp(p), sqb.Sqb(np.array(p.prob), np.zeros((p.S, p.A)), lo, hi), Q, p.gamma)
    first = lo.copy()
    live = ~p.terminal
    np.testing.assert_allclose(lo[live], Q[live], atol=1e-9)  # from Q* itself the bounds are tight
    rough = Q + np.random.default_rng(0).normal(scale=3, size=Q.shape)
    sqb.sqb_refresh(_mdp(p), sqb.Sqb(np.array(p.prob), np.zeros((p.S, p.A)), lo, hi), rough, p.gamma)
    assert (lo[live] <= Q[live] + 1e-9).all() and (hi[live] >= Q[live] - 1e-9).all()
    assert (lo[live] < first[live] - 1).any(), "a refresh replaces the bounds, it does not keep the tighter"
    # untried pairs get no bounds
    counts = np.array(p.prob)
    counts[0] = 0
    sqb.sqb_refresh(_mdp(p), sqb.Sqb(counts, np.zeros((p.S, p.A)), lo, hi), Q, p.gamma)
    assert np.isinf(lo[0]).all() and np.isinf(hi[0]).all()


def test_area_deficit_definition():
    curve = np.array([0.0] * 10 + [1.0] * 10)
    assert area_deficit(curve, best=1.0, floor=0.0, eval_every=4) == 40.0
    a = np.array([[0.0, 1, 1, 1]])
    b = np.array([[0.0, 0, 0, 1], [0.0, 0, 0, 1]])
    d, db, r = deficit_ratio(a, b, floor=0.0, eval_every=1, tail=0.25)
    assert (d, db, r) == (1.0, 3.0, 1 / 3)


def test_median_ci_counts_censored_seeds_as_not_reached():
    med, lo, hi = median_ci([10, 20, 30, 99], [False, False, False, True])
    assert med == 20 and 10 <= lo <= med <= hi
    med, lo, hi = median_ci([10, 99, 99], [False, True, True])
    assert med == np.inf and hi == np.inf
    m, lo, hi = mean_ci(np.array([0.0, 0.0, 0.0, 1.0]))
    assert 0.0 <= lo <= m <= hi <= 1.0


def test_cli_learn_reference_json_and_curves(tmp_path, capsys):
    out = tmp_path / "c.parquet"
    args = ["learn", "dollar-euro", "--variant", "reference", "--method", "mqm", "--sbf", "2", "--seeds", "4",
            "--steps", "1200", "--json", "--curves", str(out)]
    assert main(args) == 0
    js = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for k in ("area_ratio", "area_ratio_ci", "steps_to_threshold_ci", "bounds_match_learner", "zero_shot_unproven"):
        assert k in js
    assert js["fidelity"] == "reference" and js["bounds_match_learner"] is False
    df = pd.read_parquet(out)
    assert set(df.method) == {"mqm", "ql"} and len(df) == 2 * 4 * (1200 // 12 + 1)
    assert {"seed", "step", "return", "score"} <= set(df.columns)
    assert main(args) == 2 and "exists" in capsys.readouterr().err
    assert main(args + ["--force", "--departure", "gamma"]) == 0


def _stored_run_dynamics_rows():
    """Rows of the authors' stored Dollar-Euro runs, as reference-code.md gives them: interior
    0.84585 / 0.051383, a corner moving in 0.772563 / 0.180505 / 0.046931, off 0.884956 / 0.057522."""
    return {(2, 4, 0): {(1, 4): 0.84585, (3, 4): 0.051383, (2, 3): 0.051383, (2, 5): 0.051383},
            (0, 0 + 4, 0): {(0, 4): 0.84585, (1, 4): 0.051383, (0, 3): 0.051383, (0, 5): 0.051383},
            (4, 8, 0): {(3, 8): 0.772563, (4, 8): 0.180505, (4, 7): 0.046931},
            (4, 8, 1): {(4, 8): 0.884956, (3, 8): 0.057522, (4, 7): 0.057522}}


def test_dollar_euro_reference_dynamics_are_the_stored_runs_base():
    base = domains.make("dollar-euro", fidelity="paper+dynamics")
    T = dense(base)
    L = domains.layout("dollar-euro")
    for (r, c, a), row in _stored_run_dynamics_rows().items():
        s = L.state(r, c)
        got = {tuple(int(x) for x in L.cell(j)): T[s, a, j] for j in np.flatnonzero(T[s, a] > 0)}
        assert got.keys() == row.keys()
        for cell, p in row.items():
            assert got[cell] == pytest.approx(p, abs=1e-6)
    assert np.allclose(T[~base.terminal].sum(axis=2), 1.0)
    # the text's base is untouched
    paper = dense(domains.make("dollar-euro"))
    assert paper[L.state(2, 4), 0, L.state(1, 4)] == pytest.approx(0.7)


def _chain(q_init_terminal_reward=1.0):
    """State 0 moves into the terminal state 1 with reward 1 (one action)."""
    nxt = np.array([[[1]], [[1]]])
    rew = np.zeros((1, 2, 1, 1))
    rew[0, 0, 0, 0] = q_init_terminal_reward
    return qm.Problem(nxt, np.ones((2, 1, 1)), rew, np.array([False, True]), np.array([1.0, 0.0]), 0.8, max_steps=5)


def test_terminal_rows_keep_their_start_value_under_the_authors_protocol():
    p = _chain()
    zero = qm.learn(p, "ql", seeds=1, steps=400, q_init=-0.5)
    kept = qm.learn(p, "ql", seeds=1, steps=400, q_init=-0.5, protocol="paper+terminal")
    assert zero.q[0, 0, 0] == pytest.approx(1.0, abs=1e-9)
    assert kept.q[0, 0, 0] == pytest.approx(1.0 + 0.8 * -0.5, abs=1e-9)  # bootstraps on the untouched -0.5
    assert kept.q[0, 1, 0] == -0.5


def _flat_problem():
    """From the start, both actions reach the goal (reward 1) or a pit (0), both terminal: action 0
    with probability 0.1, action 1 with 0.9. Q-M sees only the support, so it keeps both."""
    nxt = np.array([[[1, 2], [1, 2]], [[1, 1], [1, 1]], [[2, 2], [2, 2]]])
    prob = np.array([[[0.1, 0.9], [0.9, 0.1]], [[1, 0], [1, 0]], [[1, 0], [1, 0]]])
    rew = np.zeros((1, 3, 2, 2))
    rew[0, 0, :, 0] = 1.0
    return qm.Problem(nxt, prob, rew, np.array([False, True, True]), np.array([1.0, 0, 0]), 0.9, max_steps=3)


def _at_start(p, method, protocol):
    """The first evaluation (step 0: Q flat at 0, every action tied)."""
    return qm.learn(p, method, seeds=1, steps=1, eval_every=1, protocol=protocol).returns[0, 0]


def test_exact_evaluation_with_random_ties_is_the_uniform_tie_policy():
    p = _flat_problem()
    assert qm.prune(p, qm.qm_bounds(p)).keep[0].all()
    assert _at_start(p, "qm", "paper") == pytest.approx(0.1)            # lowest index: action 0
    assert _at_start(p, "qm", "paper+ties") == pytest.approx(0.5)       # the authors' M-Q-M: both, half each
    assert _at_start(p, "ql", "paper+ties") == pytest.approx(0.1)       # their baselines: lowest index


def test_sampled_evaluation_with_random_ties_averages_the_tied_actions():
    p = _flat_problem()
    assert 0.3 < _at_start(p, "qm", "paper+evaluation+ties") < 0.7     # 30 episodes, each action half the time
    assert _at_start(p, "ql", "paper+evaluation+ties") < 0.3


def test_a_method_against_itself_on_the_same_seeds_has_an_interval_of_exactly_one():
    from qmanip.learning.compare import compare
    from qmanip.learning.metrics import deficit_ratio_ci

    r = qm.learn("dollar-euro", "ql", seeds=6, sbf=2, steps=1200)
    c = compare(r, r)
    assert c["area_ratio"] == 1.0 and c["area_ratio_ci"] == [1.0, 1.0]
    floor = float(r.v_rand.mean())
    lo, hi = deficit_ratio_ci(r.returns, r.returns, floor, 12, paired=False)
    assert hi > lo  # resampled apart, the same curves look different


def test_the_bootstrap_resamples_seeds_not_evaluations():
    from qmanip.learning.stats import mean_ci

    rng = np.random.default_rng(0)
    curves = rng.normal(size=(30, 200)) + np.linspace(0, 1, 200)   # 30 seeds, 200 evaluations
    m, lo, hi = mean_ci(curves)
    assert m.shape == lo.shape == hi.shape == (200,)
    assert (lo <= m).all() and (m <= hi).all()
    half = 1.96 / np.sqrt(30)                                         # the mean's interval over 30 seeds
    assert 0.6 * half < float(np.median(hi - lo)) / 2 < 1.4 * half
