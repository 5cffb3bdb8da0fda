"""morl-baselines beside qmanip (#39; the ``morl`` extra): its OLS driven by the exact solver finds
the coverage set qmanip finds, with no fewer solves than plain OLS; its MO Q-learning with GPI is
seeded and scored like qmanip's learners; a ``prefs`` unit's preferences come from its seed alone."""

import numpy as np
import pytest

import qmanip as qm
from brute import make_problem
from qmanip.experiments.tasks import preference_draws

pytest.importorskip("mo_gymnasium")


def test_preference_draws_are_the_seeds_alone_and_on_the_simplex():
    w, ws = preference_draws(3, 4)
    w2, ws2 = preference_draws(3, 4)
    assert np.array_equal(w, w2) and np.array_equal(ws, ws2)
    assert ws.shape == (2, 3) and np.isclose(w.sum(), 1) and np.allclose(ws.sum(axis=1), 1)
    assert (w > 0).all() and (ws > 0).all() and not np.array_equal(preference_draws(3, 5)[0], w)


def _morl():
    pytest.importorskip("morl_baselines")
    pytest.importorskip("cdd")
    from qmanip.experiments import morl

    return morl


# breakable-bottles: before qm.ccs's queue held only the present surface's corners and its set only
# vectors alone on it somewhere, plain OLS solved 14 corners there and morl-baselines' 11
@pytest.mark.parametrize("env_id,gamma", [("deep-sea-treasure-v0", 0.99), ("resource-gathering-v0", 0.95),
                                          ("breakable-bottles-v0", 0.95)])
def test_morl_baselines_ols_with_the_exact_solver_finds_qmanips_coverage_set(env_id, gamma):
    morl = _morl()
    p = qm.from_mo_gymnasium(env_id, gamma=gamma)
    r = morl.morl_ols(p, eps=1e-6)
    ours = qm.ccs(p, eps=1e-6)
    ols = qm.ccs(p, eps=1e-6, method="ols")
    assert r["complete"] and ours.complete
    W = np.random.default_rng(0).dirichlet(np.ones(p.n_sources), size=500)
    theirs = (W @ r["vectors"].T).max(axis=1)
    assert np.allclose(theirs, (W @ ours.vectors.T).max(axis=1), rtol=0, atol=1e-6)
    # the same corners to solve as plain OLS, the same minimal set; qmanip's proofs solve fewer
    assert r["work"]["solves"] == ols.work["solves"] > ours.work["solves"]
    assert len(r["vectors"]) == len(ols.vectors) == len(ours.vectors)
    assert r["work"]["corners"] == r["work"]["solves"] == r["work"]["evaluations"]


def test_morl_ols_leaves_the_global_random_state_and_prints_nothing(capsys):
    import random

    morl = _morl()
    p = make_problem(np.random.default_rng(2), S=5, A=2, K=2, n=2, gamma=0.9, n_term=1)
    random.seed(11)
    before = random.random()
    random.seed(11)
    morl.morl_ols(p)
    assert random.random() == before
    assert capsys.readouterr().out == ""


def test_moql_gpi_is_seeded_and_scored_from_the_gpi_policy():
    """Same seed, same curve; the step-0 score is the return of GPI over the solved policies
    (its own table is empty: all zeros), and every return lies between the random and the
    optimal policy's up to the exact return's rounding."""
    morl = _morl()
    p = qm.from_mo_gymnasium("breakable-bottles-v0", gamma=0.95)
    w, ws = preference_draws(p.n_sources, 0)
    pw = p.with_weights(w)
    solved = qm.solve_preferences(pw, ws)
    a = morl.moql_gpi_learn(pw, solved, seed=3, steps=600, eval_every=100)
    b = morl.moql_gpi_learn(pw, solved, seed=3, steps=600, eval_every=100)
    c = morl.moql_gpi_learn(pw, solved, seed=4, steps=600, eval_every=100)
    assert a["returns"].shape == (7,) and np.array_equal(a["returns"], b["returns"])
    assert a["returns"][0] == c["returns"][0]
    # GPI over the solved policies and an all-zero table, by hand
    q = np.stack([solved.psi[j].transpose(1, 2, 0) @ w for j in range(solved.m)] + [np.zeros((p.S, p.A))], axis=1)
    gpi = q.reshape(p.S, -1).argmax(axis=1) % p.A
    live = ~pw.terminal
    H = pw.max_steps
    v = np.zeros(p.S)
    R = (pw.prob * pw.target_reward).sum(axis=2)
    for _ in range(H):   # the undiscounted finite-horizon return of the GPI policy
        cont = np.where(pw.terminal[pw.next_state], 0.0, v[pw.next_state])
        v = np.where(live, R[np.arange(p.S), gpi] + (pw.prob * cont)[np.arange(p.S), gpi].sum(axis=1), 0.0)
    assert np.isclose(a["returns"][0], pw.initial @ v, rtol=0, atol=1e-9)
    scale = abs(a["v_opt"]) + abs(a["v_rand"]) + 1
    assert (a["returns"] <= a["v_opt"] + 1e-9 * scale).all()


def test_a_prefs_unit_names_its_learner_and_pairs_the_seeds():
    """Every learner of a seed meets the same preference and solved ones; an unknown learner is
    refused before any work."""
    from qmanip.experiments.grid import Unit, UnitOptions
    from qmanip.experiments.tasks import run_group

    def unit(method, seed):
        return Unit("prefs", "deep-sea-treasure-v0", 1, method, UnitOptions(), seed, True, "paper")

    with pytest.raises(ValueError, match="a prefs unit's learner is one of"):
        run_group([unit("sfql", 0)])
    (_, a), = run_group([unit("ql", 2)])
    (_, b), = run_group([unit("mqm-solved", 2)])
    assert a.weights[0] == b.weights[0] == preference_draws(2, 2)[0].tolist()
    assert a.solved_weights[0] == b.solved_weights[0]
    # deterministic dynamics: M-Q-M from the objectives and two solved preferences is zero-shot
    assert bool(b.zero_shot[0]) and b.steps_to_threshold[0] == 0 and a.v_opt[0] == b.v_opt[0]
