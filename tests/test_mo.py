"""MO-Gymnasium environments as Problems (#39): each model against the environment's own step,
the published Pareto fronts against the exact solve, and the bounds of every preference."""

import warnings

import numpy as np
import pytest

import qmanip as qm
from qmanip.errors import ProblemError

mo = pytest.importorskip("mo_gymnasium", reason="the [mo] extra (mo-gymnasium) is not installed")
from qmanip.model import mo_gymnasium as mog  # noqa: E402

#: the environments small enough for the default run (four-room's 593,921 states are slow)
SMALL = ("deep-sea-treasure-v0", "deep-sea-treasure-concave-v0", "deep-sea-treasure-mirrored-v0",
         "resource-gathering-v0", "fruit-tree-v0", "breakable-bottles-v0", "fishwood-v0")
#: the environments whose step draws at random (an enemy, a dropped bottle, a catch)
RANDOM = {"resource-gathering-v0", "breakable-bottles-v0", "fishwood-v0"}


def _env(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return mo.make(env_id)


def _problem(env_id, **kw):
    return qm.from_mo_gymnasium(env_id, **kw)


def _keys(env_id, p):
    """The adapter's state key of every live state of ``p``, by re-running the enumeration's order."""
    base = _env(env_id).unwrapped
    ad = mog.ADAPTERS[type(base).__name__]
    base.reset(seed=0)
    starts = ad.starts(base) if ad.starts is not None else [(ad.get(base), 1.0)]
    keys, index = [], {}
    for key, _ in starts:
        if key not in index:
            index[key] = len(keys)
            keys.append(key)
    edges = np.concatenate([[0.0], sorted(ad.cuts(base)), [1.0]])
    i = 0
    while i < len(keys):
        for a in range(p.A):
            for _, nxt, _ in mog._outcomes(base, ad, keys[i], a, edges, env_id):
                if nxt is not None and nxt not in index:
                    index[nxt] = len(keys)
                    keys.append(nxt)
        i += 1
    return keys, index, ad, base


def _exact_ci(k: int, n: int, level: float = 1 - 1e-6) -> tuple[float, float]:
    from scipy.stats import binomtest

    ci = binomtest(k, n).proportion_ci(confidence_level=level, method="exact")
    return ci.low, ci.high


def _frequency_check(env_id, p, n: int = 400, pairs: int = 40, seed: int = 0):
    """Step the real environment (its own np_random) ``n`` times from each of ``pairs`` random
    live state-actions and from every pair with several successors, and check each successor's
    frequency against the model's probability (exact binomial interval at 1 - 1e-6), each
    successor's mean reward against the model's (exact where every draw paid the same, else
    within Hoeffding's interval at 1e-6), and that every outcome is one of the model's slots.
    Returns the failures and the number of pairs with several successors."""
    keys, index, ad, base = _keys(env_id, p)
    assert len(keys) == p.S - 1
    sink = p.S - 1
    rng = np.random.default_rng(seed)
    live = np.flatnonzero(~p.terminal)
    stochastic = [(s, a) for s in live for a in range(p.A) if (p.prob[s, a] > 0).sum() > 1]
    chosen = stochastic + [(int(s), int(a)) for s, a in zip(rng.choice(live, pairs), rng.integers(0, p.A, pairs))]
    base.reset(seed=seed)
    bad = []
    for s, a in chosen:
        slots = {int(j): k for k, j in enumerate(p.next_state[s, a]) if p.prob[s, a, k] > 0}
        paid = {j: [] for j in slots}
        for _ in range(n):
            ad.set(base, keys[s])
            _, r, terminated, _, _ = base.step(a)
            j = sink if terminated else index.get(ad.get(base))
            if j not in slots:   # an outcome the model does not list
                bad.append((s, a, j, "unlisted"))
                continue
            paid[j].append(np.asarray(r, dtype=np.float64))
        total = sum(len(v) for v in paid.values())
        for j, rs in paid.items():
            lo, hi = _exact_ci(len(rs), total)
            if not lo <= p.prob[s, a, slots[j]] <= hi:
                bad.append((s, a, j, len(rs), total, float(p.prob[s, a, slots[j]])))
            if not rs:
                continue
            rs = np.stack(rs)
            want = p.source_rewards[:, s, a, slots[j]]
            span = rs.max(axis=0) - rs.min(axis=0)
            slack = span * np.sqrt(np.log(2 / 1e-6) / (2 * len(rs)))
            if (np.abs(rs.mean(axis=0) - want) > slack + 1e-12).any():
                bad.append((s, a, j, "reward", rs.mean(axis=0).tolist(), want.tolist()))
    return bad, len(stochastic)


@pytest.mark.parametrize("env_id", SMALL)
def test_each_model_is_the_environments_own_step(env_id):
    p = _problem(env_id)
    bad, n_stochastic = _frequency_check(env_id, p)
    assert bad == []
    # several successors where the step's draw moves the agent (fishwood's draw only pays)
    assert (n_stochastic > 0) == (env_id in RANDOM - {"fishwood-v0"})
    assert p.n_sources == _env(env_id).unwrapped.reward_dim and p.terminal.sum() == 1


def test_a_wrong_outcome_probability_is_caught_by_the_frequencies(monkeypatch):
    """The frequency check can fail: an adapter that says the enemy strikes with 0.05 is refused by
    the environment's own draws (0.1)."""
    from dataclasses import replace

    monkeypatch.setitem(mog.ADAPTERS, "ResourceGathering",
                        replace(mog.ADAPTERS["ResourceGathering"], cuts=lambda env: (0.05,)))
    p = _problem("resource-gathering-v0")
    monkeypatch.undo()
    bad, n_stochastic = _frequency_check("resource-gathering-v0", p)
    assert n_stochastic > 0 and len(bad) > 0


@pytest.mark.slow
def test_four_room_is_its_step_too():
    p = _problem("four-room-v0")
    assert p.S == 593_921 and p.n_sources == 3
    bad, _ = _frequency_check("four-room-v0", p, pairs=200)
    assert bad == []


@pytest.mark.parametrize("env_id", ["deep-sea-treasure-v0", "deep-sea-treasure-concave-v0",
                                    "deep-sea-treasure-mirrored-v0", "fruit-tree-v0"])
def test_the_published_fronts_upper_surface_is_the_exact_solve(env_id):
    """V*_w at the start equals max over the published front of w . v, for random preferences,
    within the float32 rounding of the environments' rewards (the fronts are written in decimals,
    the steps return float32: deep-sea-treasure's 8.2 is 8.19999980926...)."""
    g = 0.99
    front = np.array(_env(env_id).unwrapped.pareto_front(g), dtype=np.float64)
    p = _problem(env_id, gamma=g)
    s0 = int(np.flatnonzero(p.initial)[0])
    rng = np.random.default_rng(1)
    for _ in range(25):
        w = rng.dirichlet(np.ones(p.n_sources))
        v = qm.q_star(p.with_weights(w), tol=1e-12).q[s0].max()
        want = float((front @ w).max())
        # each reward within half a float32 ulp, 2^-24 relative, of the front's decimal
        assert abs(v - want) <= 2.0 ** -24 * np.abs(front).max() * np.abs(w).sum() + 1e-12, w


def test_resource_gatherings_published_front_is_one_discount_short_and_misses_a_policy():
    """The hand-enumerated front of resource-gathering-v0 (MO-Gymnasium 1.3.2) disagrees with the
    exact solve, and the exact solve is right: (a) it discounts the n-th step's reward by gamma^n,
    where a return counts the first step's reward undiscounted (deep-sea-treasure's front, and the
    Bellman equation, use gamma^(n-1)): the diamond alone, 10 steps there and back, is worth
    gamma^9, the front says gamma^10; (b) it misses the policy that takes both resources without
    passing an enemy (18 steps: up the left of the map to the gold, back round to the diamond, home
    down the right), worth 2 gamma^17 for w = (0, 1, 1), above every point of the front."""
    g = 0.99
    front = np.array(_env("resource-gathering-v0").unwrapped.pareto_front(g))
    p = _problem("resource-gathering-v0", gamma=g)
    s0 = int(np.flatnonzero(p.initial)[0])

    def v(w):
        return qm.q_star(p.with_weights(w), tol=1e-13).q[s0].max()

    assert v([0, 0, 1]) == pytest.approx(g ** 9, rel=1e-12)
    assert (front @ np.array([0, 0, 1.0])).max() == pytest.approx(g ** 10, rel=1e-12)
    assert v([0, 1, 1]) == pytest.approx(2 * g ** 17, rel=1e-12)
    assert (front @ np.array([0, 1, 1.0])).max() < 2 * g ** 17 - 0.1


@pytest.mark.parametrize("env_id", SMALL)
def test_the_bounds_of_every_preference_contain_q_star_and_keep_its_actions(env_id):
    """M-Q-M from the objectives as sources, for random signed preferences: ``lb <= Q*_w <= ub``
    against a dense value iteration of the model, and every optimal action kept."""
    from brute import brute_vi

    p = _problem(env_id, gamma=0.95)
    rng = np.random.default_rng(2)
    for w in [rng.normal(size=p.n_sources) for _ in range(6)] + [np.eye(p.n_sources)[0]]:
        target = p.with_weights(w)
        q = brute_vi(target, target.target_reward)
        b = qm.mqm_bounds(target)
        live = ~p.terminal
        scale = max(1.0, float(np.abs(q).max()))
        assert b.sound
        assert (b.lb[live] <= q[live] + 1e-9 * scale).all() and (q[live] <= b.ub[live] + 1e-9 * scale).all()
        keep = qm.prune(target, b).keep
        best = q >= q.max(axis=1, keepdims=True) - 1e-9 * scale
        assert keep[best].all(), w


def test_with_weights_is_the_linear_preference_and_checks_its_length():
    p = _problem("deep-sea-treasure-v0")
    assert p.with_weights([0.3, 0.7]).combination == qm.Linear([0.3, 0.7])
    np.testing.assert_array_equal(p.with_weights([2, -1]).target_reward,
                                  2 * p.source_rewards[0] - p.source_rewards[1])
    with pytest.raises(ProblemError, match=r"weights: expected 2 numbers \(one per source\), got shape \(3,\)"):
        p.with_weights([1, 2, 3])
    with pytest.raises(ProblemError, match="weights: deep-sea-treasure-v0 has 2 objectives, got 3"):
        qm.from_mo_gymnasium("deep-sea-treasure-v0", weights=[1, 2, 3])


def test_an_environment_qmanip_cannot_enumerate_is_refused_by_name(monkeypatch):
    with pytest.raises(ProblemError, match=r"no adapter for MOContinuousMountainCar \(mo-mountaincarcontinuous-v0\)"):
        qm.from_mo_gymnasium("mo-mountaincarcontinuous-v0")
    with pytest.raises(ProblemError, match="breakable-bottles-v0 cannot be enumerated: unbreakable_bottles=True"):
        qm.from_mo_gymnasium("breakable-bottles-v0", unbreakable_bottles=True)
    from dataclasses import replace

    monkeypatch.setitem(mog.ADAPTERS, "ResourceGathering",
                        replace(mog.ADAPTERS["ResourceGathering"], cuts=lambda env: ()))
    with pytest.raises(ProblemError, match=r"resource-gathering-v0's step draws from np_random.random\(\) \(its "
                                           r"adapter names no cut points\)"):
        qm.from_mo_gymnasium("resource-gathering-v0")
    monkeypatch.undo()
    with pytest.raises(ProblemError, match="max_states: resource-gathering-v0 reaches more than 10 states"):
        qm.from_mo_gymnasium("resource-gathering-v0", max_states=10)


def test_the_cli_bounds_a_preference_of_an_mo_environment(capsys):
    import json

    from qmanip.cli import main

    assert main(["bounds", "deep-sea-treasure-v0", "--weights", "0.3,0.7", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["problem"] == "deep-sea-treasure-v0" and out["sound"] is True and out["states"] == 63
    assert main(["bounds", "deep-sea-treasure-v0", "--weights", "1,2,3"]) == 2
    assert "--weights: expected 2 numbers (one per source), got shape (3,)" in capsys.readouterr().err
    assert main(["bounds", "dollar-euro", "--gamma", "0.9"]) == 2
    assert "--gamma: only for an MO-Gymnasium environment" in capsys.readouterr().err


def test_the_cli_bounds_a_preference_from_solved_ones(capsys):
    import json

    from qmanip.cli import main

    args = ["bounds", "resource-gathering-v0", "--weights", "0.15,0.35,0.5", "--gamma", "0.95", "--json"]
    assert main(args) == 0
    alone = json.loads(capsys.readouterr().out)
    assert main(args + ["--solved", "0.2,0.5,0.3;0.1,0.2,0.7"]) == 0
    both = json.loads(capsys.readouterr().out)
    assert both["solved"] == [[0.2, 0.5, 0.3], [0.1, 0.2, 0.7]] and both["zero_shot"] and not alone["zero_shot"]
    assert both["pruned_fraction"] > alone["pruned_fraction"]
    assert 0 < both["start_lb_from_solved"] <= 1 and 0 < both["start_ub_from_solved"] <= 1
    assert main(args[:-1] + ["--solved", "1,2"]) == 2
    assert "--solved: weights: expected finite preferences of 3 numbers each" in capsys.readouterr().err


def test_the_cli_learns_a_preference_of_an_mo_environment(capsys):
    import json

    from qmanip.cli import main

    args = ["learn", "resource-gathering-v0", "--weights", "0.15,0.35,0.5", "--gamma", "0.95", "--seeds", "2",
            "--steps", "400", "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["domain"] == "resource-gathering-v0" and out["method"] == "mqm" and out["pruned_fraction"] > 0.4
    assert main(args + ["--solved", "0.2,0.5,0.3;0.1,0.2,0.7"]) == 0
    both = json.loads(capsys.readouterr().out)
    assert both["pruned_fraction"] > out["pruned_fraction"] + 0.1 and both["zero_shot"] == 1.0
    assert main(["learn", "dollar-euro", "--weights", "1,1"]) == 2
    assert "--weights: for a Problem file or an MO-Gymnasium environment" in capsys.readouterr().err
    assert main(["learn", "deep-sea-treasure-v0", "--weights", "1,1,1"]) == 2
    assert "--weights: expected 2 numbers (one per source)" in capsys.readouterr().err
