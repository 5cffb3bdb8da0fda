"""The convex coverage set (#39): it covers every preference within eps, each vector is a real
policy's value, qmanip's optimistic linear support needs fewer solves than plain OLS, and on
deep-sea-treasure it is the published front's upper surface."""

import json
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import qmanip as qm
from brute import brute_vi, problems
from qmanip.bounds.ccs import _corners_by_subsets, ccs, corner_weights


def _v_star(p, w):
    """``V*_w`` at the start distribution, by a dense value iteration."""
    t = p.with_weights(w)
    q = brute_vi(t, t.target_reward)
    return float(p.initial @ np.where(p.terminal, 0.0, q.max(axis=1)))


def _check_cover(p, c, rng, n=25):
    """Every vector is its policy's value, and the set covers random preferences within eps."""
    scale = max(1.0, float(np.abs(c.vectors).max()))
    for v, pi in zip(c.vectors, c.policies):
        psi = np.stack([qm.evaluate_policy(p, pi, p.source_rewards[i]).q for i in range(p.n_sources)])
        at = np.take_along_axis(psi, pi[None, :, None], axis=2)[..., 0]
        assert np.allclose(np.where(p.terminal, 0.0, at) @ p.initial, v, rtol=0, atol=1e-8 * scale)
    for w in list(rng.dirichlet(np.ones(p.n_sources), size=n)) + list(np.eye(p.n_sources)):
        assert c.value(w) >= _v_star(p, w) - c.eps - 1e-8 * scale, w


@settings(max_examples=min(40, settings.default.max_examples))   # two coverage sets, 50 dense solves each
@given(p=st.integers(2, 3).flatmap(lambda d: problems(sources=d, max_states=6)), seed=st.integers(0, 2**32 - 1))
def test_the_ccs_covers_every_preference_within_eps_by_either_method(p, seed):
    rng = np.random.default_rng(seed)
    for method in ("qmanip", "ols"):
        c = ccs(p, eps=1e-6, method=method)
        assert c.complete and c.method == method
        _check_cover(p, c, rng)


def test_the_corners_of_qhull_are_those_of_the_enumeration():
    rng = np.random.default_rng(0)
    for d in (2, 3, 4):
        for k in (1, 2, 3, 7):
            V = rng.normal(size=(k, d))
            a, b = corner_weights(V), _corners_by_subsets(V)
            assert a.shape == b.shape and np.allclose(a, b, atol=1e-9), (d, k)


mo = pytest.importorskip("mo_gymnasium")


@pytest.mark.parametrize("env_id, fewer", [("deep-sea-treasure-v0", 9), ("resource-gathering-v0", 3),
                                           ("breakable-bottles-v0", 1), ("fishwood-v0", 1)])
def test_qmanip_needs_fewer_solves_than_ols_for_the_same_set(env_id, fewer):
    p = qm.from_mo_gymnasium(env_id, gamma=0.95)
    ours, plain = ccs(p), ccs(p, method="ols")
    assert plain.work["solves"] - ours.work["solves"] >= fewer
    # the same coverage: each covers the other's vectors within eps
    for a, b in ((ours, plain), (plain, ours)):
        for w in b.weights:
            assert a.value(w) >= b.value(w) - a.eps - 1e-9
    assert ours.work["skipped_by_bound"] + ours.work["zero_shot"] > 0


def _best_margin(V, k):
    """``max_w min_{j != k} w . (v_k - v_j)`` over the simplex (a linear program): > 0 exactly when
    ``v_k`` is the upper surface alone somewhere."""
    from scipy.optimize import linprog

    others = np.delete(V, k, axis=0)
    if not len(others):
        return np.inf
    d = V.shape[1]
    # variables (w, t): maximise t, t <= w . (v_k - v_j), sum w = 1, w >= 0
    A = np.hstack([others - V[k], np.ones((len(others), 1))])
    r = linprog(np.r_[np.zeros(d), -1.0], A_ub=A, b_ub=np.zeros(len(others)),
                A_eq=np.r_[np.ones(d), 0.0][None], b_eq=[1.0], bounds=[(0, None)] * d + [(None, None)])
    return -r.fun


def test_weakly_dominated_vectors_are_dropped_and_the_set_is_minimal():
    from qmanip.bounds.ccs import _weakly_dominated

    # (0, 0, 1) touches the surface only at e_3, where (1, 0, 1) ties it; a copy of a vector: one goes
    V = np.array([[1.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    assert sorted(_weakly_dominated(V)[0]) in ([1, 2], [1, 3])
    assert _weakly_dominated(np.array([[1.0, 0.0], [0.0, 1.0], [0.6, 0.6]]))[0] == []
    for env_id in ("resource-gathering-v0", "breakable-bottles-v0"):
        c = ccs(qm.from_mo_gymnasium(env_id, gamma=0.95))
        scale = float(np.abs(c.vectors).max())
        assert all(_best_margin(c.vectors, k) > 1e-9 * scale for k in range(len(c.vectors))), env_id


def test_deep_sea_treasures_ccs_is_the_published_fronts_upper_surface():
    """At every preference, the CCS's value equals the upper surface of the published front within
    eps plus the float32 rounding of the environment's rewards (see test_mo)."""
    g = 0.99
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        front = np.array(mo.make("deep-sea-treasure-v0").unwrapped.pareto_front(g))
    p = qm.from_mo_gymnasium("deep-sea-treasure-v0", gamma=g)
    c = ccs(p, eps=1e-9)
    for w in np.linspace([0, 1], [1, 0], 201):
        want = float((front @ w).max())
        assert abs(c.value(w) - want) <= c.eps + 2.0 ** -24 * np.abs(front).max() + 1e-12, w
    # the CCS is the front's convex part: every CCS vector is a front point
    assert all(np.abs(front - v).max(axis=1).min() < 1e-5 for v in c.vectors)


def test_the_cli_gives_the_set_and_both_methods_work(capsys, tmp_path):
    from qmanip.cli import main

    out = tmp_path / "ccs.npz"
    assert main(["ccs", "deep-sea-treasure-v0", "--gamma", "0.95", "--json", "--out", str(out)]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["complete"] and got["objectives"] == 2 and len(got["vectors"]) == len(got["weights"]) >= 2
    assert got["work"]["solves"] < got["ols"]["work"]["solves"] and got["ols"]["vectors"] == len(got["vectors"])
    with np.load(out) as f:
        assert f["vectors"].shape == (len(got["vectors"]), 2) and f["policies"].shape[0] == len(got["vectors"])
    png = tmp_path / "ccs.png"
    assert main(["ccs", "deep-sea-treasure-v0", "--gamma", "0.95", "--no-compare", "--plot", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG" and "plain OLS" not in capsys.readouterr().out
    assert main(["ccs", "resource-gathering-v0", "--no-compare", "--plot", str(tmp_path / "rg.png")]) == 2
    assert "--plot: ccs figure: draws two objectives, got 3" in capsys.readouterr().err
    assert main(["ccs", "deep-sea-treasure-v0", "--weights", "0.5,0.5"]) == 2
    assert "--weights: the coverage set spans every preference" in capsys.readouterr().err
    from brute import make_problem

    one = make_problem(np.random.default_rng(0), S=4, A=2, K=2, n=1, gamma=0.9, n_term=1)
    with pytest.raises(ValueError, match="a coverage set needs at least 2 objectives"):
        ccs(one)
    with pytest.raises(ValueError, match="eps: expected a finite number >= 0"):
        ccs(qm.from_mo_gymnasium("fishwood-v0"), eps=-1.0)


@pytest.mark.slow
def test_the_mo_spec_runs_and_reports_the_work_side_by_side(tmp_path):
    """``qmanip reproduce mo`` (the ``mo`` extra installed) stores one coverage set per
    environment and method, and the report puts their solves side by side."""
    from qmanip.cli import main
    from qmanip.experiments import Store

    store = tmp_path / "mo"
    assert main(["reproduce", "mo", "--quick", "--out", str(store), "--workers", "1", "--no-progress"]) == 0
    df = Store(store).read("ccs")
    # --quick leaves morl-baselines' OLS out (tests/test_morl.py compares it)
    assert set(df.method) == {"qmanip", "ols"} and df.domain.nunique() == 7
    both = df.pivot(index="domain", columns="method", values="solves")
    assert (both.qmanip <= both.ols).all() and (both.qmanip < both.ols).sum() >= 6
    # --quick: two learners of the learning study, ten seeds each, paired by seed
    learn = Store(store).read("prefs")
    assert set(learn.method) == {"ql", "mqm-solved"} and learn.domain.nunique() == 4
    assert (learn.groupby(["domain", "method"]).seed.nunique() == 10).all()
    by = learn.pivot_table(index=["domain", "seed"], columns="method", values="final_score")
    assert (by["mqm-solved"] >= by.ql - 1e-9).mean() > 0.9
    assert main(["report", str(store), "--no-progress"]) == 0
    text = (store / "REPORT.md").read_text()
    assert "## mo (paper)" in text and "| deep-sea-treasure-v0 | 0.99 | 63 | 2 | 10 (complete) | 2 + 10 | 19 |" in text
    assert "### Learning a new preference" in text
    assert "| deep-sea-treasure-v0 | M-Q-M from objectives + solved (`mqm-solved`) | 10 | 0 (0 to 0) | 0 | 100% |" in text


@pytest.mark.slow
def test_fruit_trees_coverage_set_reaches_the_published_front():
    """Fruit-tree's six objectives give its upper surface more corners than OLS can examine in
    minutes, so the set never completes; by 150 corners qmanip's has found every one of the 64
    published points (within the float32 rounding of the rewards), with 6 solves, and its upper
    surface is the front's."""
    g = 0.95
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        front = np.array(mo.make("fruit-tree-v0").unwrapped.pareto_front(g))
    c = ccs(qm.from_mo_gymnasium("fruit-tree-v0", gamma=g), max_corners=150)
    assert not c.complete and c.work["solves"] == 6 and len(c.vectors) == len(front) == 64
    gap = np.abs(c.vectors[:, None, :] - front[None]).max(axis=-1)
    assert gap.min(axis=1).max() < 1e-6 and len(set(gap.argmin(axis=1))) == 64
    W = np.random.default_rng(0).dirichlet(np.ones(6), size=2000)
    assert np.abs((W @ c.vectors.T).max(axis=1) - (W @ front.T).max(axis=1)).max() < 1e-6
