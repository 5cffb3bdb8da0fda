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
                                           ("breakable-bottles-v0", 3), ("fishwood-v0", 1)])
def test_qmanip_needs_fewer_solves_than_ols_for_the_same_set(env_id, fewer):
    p = qm.from_mo_gymnasium(env_id, gamma=0.95)
    ours, plain = ccs(p), ccs(p, method="ols")
    assert plain.work["solves"] - ours.work["solves"] >= fewer
    # the same coverage: each covers the other's vectors within eps
    for a, b in ((ours, plain), (plain, ours)):
        for w in b.weights:
            assert a.value(w) >= b.value(w) - a.eps - 1e-9
    assert ours.work["skipped_by_bound"] + ours.work["zero_shot"] > 0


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
    assert set(df.method) == {"qmanip", "ols"} and df.domain.nunique() == 7
    both = df.pivot(index="domain", columns="method", values="solves")
    assert (both.qmanip <= both.ols).all() and (both.qmanip < both.ols).sum() >= 6
    assert main(["report", str(store), "--no-progress"]) == 0
    text = (store / "REPORT.md").read_text()
    assert "## mo (paper)" in text and "| deep-sea-treasure-v0 | 0.99 | 63 | 2 | 10 (complete) | 2 + 10 | 19 |" in text
