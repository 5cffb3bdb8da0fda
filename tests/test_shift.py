"""Transfer across a change of dynamics (qmanip.shift): bounds from sources solved in other dynamics
contain the target's Q*, prune no optimal action and claim zero-shot only when it holds, on random
pairs (P_s, P_t) with the awkward cases (support gained and lost, terminal flags switched, one-sign
rewards, probability-0 terminal rows, gamma near 1); each check fails once the widening is dropped."""

import json
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import qmanip as qm
import qmanip.bounds.front
from qmanip.bounds.shift import dynamics_shift, variant_widening
from brute import brute_vi, l1_shift, make_problem, problems, shifted_problem
from test_soundness import _claims, _linear


@st.composite
def pairs(draw, same_support=False):
    """``(source, target)``: a random source problem and the same problem under shifted dynamics."""
    src = draw(problems(combination=_linear))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    mix = draw(st.sampled_from([0.0, 1e-3, 0.05, 0.3, 1.0]))
    tgt = shifted_problem(rng, src, mix, extra=draw(st.integers(0, 2)), flip=draw(st.integers(0, 2)),
                          same_support=same_support)
    return src, tgt


def _check_pair(src, tgt, **kw):
    b = qm.mqm_bounds(tgt, stop="tolerance", **kw)
    _claims(tgt, b, brute_vi(tgt, tgt.target_reward))
    return b


@given(pair=pairs(), sweep=st.sampled_from(["support", "ball"]))
def test_bounds_from_another_model_are_sound(pair, sweep):
    src, tgt = pair
    b = _check_pair(src, tgt, source_problem=src, sweep=sweep)
    assert b.shift == pytest.approx(float(dynamics_shift(src, tgt)[~tgt.terminal].max(initial=0.0)))
    assert b.shift_sweep == sweep and b.shift_support == "measured"


@given(pair=pairs(same_support=True), slack=st.sampled_from([1.0, 1.5]))
def test_a_stated_shift_bounds_every_target_within_it(pair, slack):
    """``mqm_bounds(P_s, shift=eps)``: sound for a target on P_s's support within eps (global and per pair;
    eps the outcome distance: two slots to one next state with different rewards are two outcomes)."""
    src, tgt = pair
    eps = dynamics_shift(src, tgt)
    b = qm.mqm_bounds(src, shift=float(eps.max()) * slack, stop="tolerance")
    _claims(tgt, b, brute_vi(tgt, tgt.target_reward))
    per_pair = qm.mqm_bounds(src, shift=eps * slack, stop="tolerance")
    _claims(tgt, per_pair, brute_vi(tgt, tgt.target_reward))
    for shift in (float(eps.max()) * slack, eps * slack):   # the L1-ball sweep around src's rows
        _claims(tgt, qm.mqm_bounds(src, shift=shift, stop="tolerance", sweep="ball"), brute_vi(tgt, tgt.target_reward))
    live = ~src.terminal
    slack_of_stop = 1e-7 * (1 + np.abs(b.ub).max())  # both stop at tol: their iterates may differ by that
    assert (per_pair.gap[live] <= b.gap[live] + slack_of_stop).all()  # a per-pair shift is never looser


@settings(max_examples=60, deadline=None)
@given(pair=pairs())
def test_never_looser_than_no_sources(pair):
    src, tgt = pair
    b = qm.mqm_bounds(tgt, source_problem=src, stop="tolerance")
    q = qm.qm_bounds(tgt, stop="tolerance")
    live = ~tgt.terminal
    assert (b.ub[live] <= q.ub[live] + 1e-9 * (1 + abs(q.ub[live]))).all()
    assert (b.lb[live] >= q.lb[live] - 1e-9 * (1 + abs(q.lb[live]))).all()


@settings(max_examples=60, deadline=None)
@given(p=problems(combination=_linear))
def test_no_shift_is_m_q_m(p):
    """eps -> 0: the widening vanishes, and the bounds are M-Q-M's (intersected with Q-M's start)."""
    d_star, d_mu = variant_widening(p, qm.source_variants(p), 0.0)
    assert d_star.max() < 1e-9 and d_mu.max() < 1e-9
    b = qm.mqm_bounds(p, shift=0.0, stop="tolerance")
    m = qm.mqm_bounds(p, stop="tolerance")
    live = ~p.terminal
    scale = 1 + np.abs(m.ub).max()
    assert (b.ub[live] <= m.ub[live] + 1e-8 * scale).all() and (b.lb[live] >= m.lb[live] - 1e-8 * scale).all()
    assert b.shift == 0.0 and b.shift_margin < 1e-9


@given(pair=pairs())
def test_dynamics_shift_is_the_l1_distance(pair):
    src, tgt = pair
    eps = dynamics_shift(src, tgt)
    dense = l1_shift(src, tgt)
    assert (eps >= dense - 1e-12).all()  # outcomes split next states by reward: never smaller
    assert (eps <= 2.0).all()
    # rewards that depend on (s, a, s') only: exactly the next-state distance
    table = np.random.default_rng(0).normal(size=(src.n_sources, src.S, src.A, src.S))
    s_idx, a_idx = np.ogrid[:src.S, :src.A]

    def rewards_of(p):
        return table[:, s_idx[..., None], a_idx[..., None], p.next_state]
    s2, t2 = src.replace(source_rewards=rewards_of(src)), tgt.replace(source_rewards=rewards_of(tgt))
    np.testing.assert_allclose(dynamics_shift(s2, t2), l1_shift(s2, t2), atol=1e-12)
    # rewards of the next state alone: many pairs share an outcome, whose two models' masses must
    # still meet and cancel (sorting on part of the outcome would keep them apart)
    of_state = np.random.default_rng(1).normal(size=(src.n_sources, src.S))
    s3, t3 = (x.replace(source_rewards=of_state[:, x.next_state]) for x in (src, tgt))
    np.testing.assert_allclose(dynamics_shift(s3, t3), l1_shift(s3, t3), atol=1e-12)
    np.testing.assert_allclose(dynamics_shift(s3, s3), 0.0, atol=1e-12)  # to rounding: repeated slots merge


@settings(max_examples=60, deadline=None)
@given(pair=pairs())
def test_the_widening_is_its_twin(pair):
    """Every source's ``D_star`` and ``D_mu`` equal the dense twin's least fixed point (twins.py),
    from above by at most the stop's and the rounding allowance's share."""
    import twins

    from dataclasses import replace

    src, tgt = pair
    solved = qm.source_variants(src, tol=1e-12)
    eps = dynamics_shift(src, tgt)
    tol = 1e-12
    g = tgt.gamma
    # the variants as solved (errors near 0), and with errors large enough for their terms to show
    for v in (solved, replace(solved, error_star=solved.error_star + 0.05, error_mu=solved.error_mu + 0.03)):
        d_star, d_mu = variant_widening(tgt, v, eps, src, tol=tol)
        for i in range(tgt.n_sources):
            for got, q, err, pick in ((d_star[i], v.q_star[i], v.error_star[i], np.max),
                                      (d_mu[i], v.q_mu[i], v.error_mu[i], np.min)):
                want = twins.variant_widening(tgt, src, i, q, float(err), eps, pick)
                scale = max(1.0, float(np.abs(want).max()))
                assert (got >= want - 1e-9 * scale).all()
                assert (got <= want + g * tol / (1 - g) + 1e-9 * scale).all()


def test_a_stated_shift_onto_a_wider_lite_model_keeps_the_start_sound():
    """Only the lite model knows the slot of reward 20 (probability 0 in the file); a stated shift
    of 0.5 allows a target that moves a quarter of the mass there. Its Q* is above anything the
    file's own support gives, so the start's clamp must be read on the lite model too."""
    nxt = np.array([[[0, 1]], [[1, 1]]])
    p = qm.Problem(next_state=nxt, prob=np.array([[[1.0, 0.0]], [[0.0, 0.0]]]),
                   source_rewards=np.array([[[[1.0, 20.0]], [[0.0, 0.0]]]]), terminal=[False, True],
                   initial=[1.0, 0.0], gamma=0.9)
    wide = np.array([[[True, True]], [[False, False]]])
    target = p.replace(prob=np.array([[[0.75, 0.25]], [[0.0, 0.0]]]))
    truth = brute_vi(target, target.target_reward)[0, 0]  # (0.75 + 0.25 * 20) / (1 - 0.75 * 0.9)
    assert truth == pytest.approx(5.75 / 0.325) and truth > 1 / (1 - 0.9)
    b = qm.mqm_bounds(p, shift=0.5, lite_model=wide, stop="tolerance")
    assert b.lb[0, 0] <= truth <= b.ub[0, 0]


def test_variants_of_another_shape_are_refused_by_name():
    from dataclasses import replace

    src, tgt = _pair(1)
    v = qm.source_variants(src)
    n, S, A = v.q_star.shape
    for name in ("q_star", "q_mu"):
        bad = replace(v, **{name: getattr(v, name)[:, :, :1]})
        with pytest.raises(ValueError, match=rf"variants\.{name}: expected shape \({n}, {S}, {A}\), got \({n}, {S}, 1\)"):
            variant_widening(tgt, bad, 0.1, src)


def test_perturbed_moves_each_live_pair_by_the_stated_distance_toward_a_random_distribution():
    from qmanip.bounds.shift import SHIFT_MAX, perturbed

    p = make_problem(np.random.default_rng(3), S=6, A=3, K=2, n=2, gamma=0.9, n_term=1)
    toward = make_problem(np.random.default_rng(4), S=6, A=3, K=3, n=2, gamma=0.9, n_term=1)
    toward = toward.replace(terminal=p.terminal, initial=p.initial)
    t = perturbed(p, 0.3, rng=7, toward=toward)
    assert t.K == p.K + toward.K and t.name == f"{p.name} (shift 0.3)"
    np.testing.assert_array_equal(t.next_state, np.concatenate([p.next_state, toward.next_state], axis=2))
    np.testing.assert_array_equal(t.source_rewards, np.concatenate([p.source_rewards, toward.source_rewards], axis=3))
    live = ~p.terminal
    np.testing.assert_array_equal(t.prob[..., :p.K], (1 - 0.15) * p.prob)   # (1 - shift/2) P
    moved = t.prob[..., p.K:]                                                # shift/2 Q
    np.testing.assert_allclose(moved.sum(axis=2)[live], 0.15, rtol=1e-12)
    assert not moved[p.terminal].any() and not moved[toward.prob == 0].any()  # only onto toward's successors
    q = moved[live].reshape(-1, toward.K)
    assert len({tuple(np.round(r, 12)) for r in q}) == len(q)               # one Dirichlet draw per pair
    assert (dynamics_shift(p, t)[live] <= 0.3 + 1e-12).all()
    # seeded, and the problem's own successors by default
    np.testing.assert_array_equal(perturbed(p, 0.3, rng=7, toward=toward).prob, t.prob)
    assert not np.array_equal(perturbed(p, 0.3, rng=8, toward=toward).prob, t.prob)
    np.testing.assert_array_equal(perturbed(p, 0.2, rng=0).next_state[..., p.K:], p.next_state)
    for ok in (0.0, SHIFT_MAX):
        perturbed(p, ok, rng=0)
    for bad in (-0.1, SHIFT_MAX + 0.1, np.nan, np.inf):
        with pytest.raises(ValueError, match=rf"shift: expected an L1 distance in \[0, 2.0\], got {bad!r}"):
            perturbed(p, bad, rng=0)
    s0 = int(np.flatnonzero(live)[1])  # a live state of p that toward makes terminal, with no probability
    gone = toward.replace(terminal=toward.terminal | (np.arange(6) == s0),
                          prob=np.where((np.arange(6) == s0)[:, None, None], 0.0, toward.prob))
    with pytest.raises(qm.ProblemError, match=rf"toward: pair \({s0}, 0\) has no successor to move probability to"):
        perturbed(p, 0.3, rng=0, toward=gone)


def test_the_checks_fail_without_the_widening(monkeypatch):
    """The property tests above can fail: with the widening dropped, pairs that a reasonable shift
    separates give a bound that excludes Q* or prunes an optimal action."""
    def none(*args, **kw):
        d_star, d_mu = real(*args, **kw)
        return 0 * d_star, 0 * d_mu
    real = qmanip.bounds.front.variant_widening
    monkeypatch.setattr(qmanip.bounds.front, "variant_widening", none)
    failed = 0
    for seed in range(20):
        rng = np.random.default_rng(seed)
        src = make_problem(rng, 5, 3, 3, 2, 0.9, 1, signed=True, combination=qm.Linear([1.0, -0.5]))
        tgt = shifted_problem(rng, src, 0.3, extra=1, flip=seed % 2)
        try:
            _check_pair(src, tgt, source_problem=src)
        except AssertionError:
            failed += 1
    assert failed >= 10


def test_the_widening_is_what_the_start_needs():
    """Deterministic: the source walks to a reward of 1; the target's move sometimes fails. The
    unwidened start would put UB below the target's Q*; the widened one contains it."""
    # states 0 -> 1 (reward 1 on entering 1, terminal); the target reaches 1 with prob 0.5, else stays at 0
    nxt = np.array([[[1, 0]], [[1, 1]]])
    src = qm.Problem(next_state=nxt, prob=np.array([[[1.0, 0.0]], [[1.0, 0.0]]]),
                     source_rewards=np.array([[[[1.0, -1.0]], [[0.0, 0.0]]]]), terminal=[False, True],
                     initial=[1.0, 0.0], gamma=0.9)
    tgt = src.replace(prob=np.array([[[0.5, 0.5]], [[1.0, 0.0]]]))
    Q = brute_vi(tgt, tgt.target_reward)  # Q(0) = 0.5 * 1 + 0.5 * (-1 + 0.9 Q(0)) -> Q(0) = 0
    b = qm.mqm_bounds(tgt, source_problem=src, stop="tolerance")
    assert b.lb[0, 0] <= Q[0, 0] <= b.ub[0, 0]
    assert qm.mqm_bounds(src, stop="tolerance").lb[0, 0] > Q[0, 0] + 0.5  # the source's own bounds exclude it
    assert b.shift == pytest.approx(1.0)


def test_a_mismatched_source_is_refused():
    rng = np.random.default_rng(1)
    p = make_problem(rng, 4, 2, 2, 2, 0.9, 1)
    tail = ", the target's is {}; a dynamics shift needs the same states, actions, source rewards and discount"
    for other, field, theirs, ours in ((p.replace(gamma=0.8), "gamma", 0.8, 0.9),
                                       (make_problem(rng, 4, 3, 2, 2, 0.9, 1), "A (actions)", 3, 2),
                                       (make_problem(rng, 4, 2, 2, 3, 0.9, 1), "n_sources", 3, 2),
                                       (make_problem(rng, 5, 2, 2, 2, 0.9, 1), "S (states)", 5, 4)):
        with pytest.raises(qm.ProblemError) as err:
            qm.mqm_bounds(p, source_problem=other)
        assert str(err.value) == f"source_problem: {field} is {theirs!r}" + tail.format(repr(ours))
    with pytest.raises(ValueError, match=r"shift: expected L1 distances >= 0 \(finite\), got -0\.1$"):
        qm.mqm_bounds(p, shift=-0.1)
    bad = np.full((4, 2), 0.1)
    bad[1, 1], bad[2, 0] = -0.5, np.nan  # the first bad entry, in C order, is named
    with pytest.raises(ValueError, match=r"got -0\.5$"):
        qm.mqm_bounds(p, shift=bad)
    bad[1, 1] = 0.2
    with pytest.raises(ValueError, match=r"got nan$"):
        qm.mqm_bounds(p, shift=bad)
    with pytest.raises(ValueError, match="shift: expected a number or an array of shape"):
        qm.mqm_bounds(p, shift=np.zeros(3))
    with pytest.raises(ValueError, match="linear combination"):
        qm.mqm_bounds(p.replace(combination=qm.Monotone(lambda r: r.max(axis=0))), shift=0.1)
    with pytest.raises(ValueError, match="does not take start="):
        qm.mqm_bounds(p, shift=0.1, start=(np.ones((4, 2)), -np.ones((4, 2))))


def test_the_command_line_transfers_across_dynamics(tmp_path, capsys):
    import json

    from qmanip.cli import main
    from qmanip.bounds.shift import perturbed

    src = qm.domains.make("race-track", sbf=3, seed=0)
    tgt = perturbed(src, 0.01, rng=0)
    src.save(tmp_path / "s.npz")
    tgt.save(tmp_path / "t.npz")
    assert main(["bounds", str(tmp_path / "t.npz"), "--sources", str(tmp_path / "s.npz"), "--json",
                 "--out", str(tmp_path / "b.npz")]) == 0
    got = json.loads(capsys.readouterr().out)
    b = qm.mqm_bounds(tgt, source_problem=src)
    assert got["shift"] == pytest.approx(b.shift) and got["shift_margin"] == pytest.approx(b.shift_margin, abs=0)
    assert got["kept"] == qm.prune(tgt, b).kept
    saved = np.load(tmp_path / "b.npz")
    np.testing.assert_array_equal(saved["ub"], b.ub)
    assert float(saved["shift"]) == pytest.approx(b.shift)
    assert main(["bounds", str(tmp_path / "t.npz"), "--method", "qm", "--shift", "0.1"]) == 2
    assert "--method qm has no sources" in capsys.readouterr().err
    assert main(["bounds", str(tmp_path / "t.npz"), "--shift", "0.01"]) == 0
    assert "dynamics shift: up to 0.01" in capsys.readouterr().out
    other = qm.domains.make("dollar-euro", sbf=2, seed=0)
    other.save(tmp_path / "o.npz")
    assert main(["bounds", str(tmp_path / "t.npz"), "--sources", str(tmp_path / "o.npz")]) == 2
    assert "S (states) is 45, the target's is 49" in capsys.readouterr().err
    assert main(["learn", str(tmp_path / "t.npz"), "--sources", str(tmp_path / "s.npz"), "--seeds", "2",
                 "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["pruned_fraction"] == pytest.approx(qm.prune(tgt, b).pruned_fraction)
    assert main(["learn", "race-track", "--sbf", "3", "--shifted", "0.01", "--seeds", "2"]) == 0
    assert main(["learn", "race-track", "--sbf", "3", "--sources", str(tmp_path / "s.npz")]) == 2


def test_learning_on_shifted_targets():
    """``learn(target_shift=)``: each seed's target is its own task moved; the mqm set-up prunes what the
    shifted bounds prune, and QL meets the same targets."""
    from qmanip.learning.train import shifted_target

    r = qm.learn("race-track", "mqm", seeds=[0, 1], sbf=3, target_shift=0.02, steps=2000, eval_every=500)
    for i, seed in enumerate([0, 1]):
        src = qm.domains.make("race-track", sbf=3, seed=seed)
        tgt = shifted_target(src, 0.02, seed)
        assert r.pruned_fraction[i] == pytest.approx(qm.prune(tgt, qm.mqm_bounds(tgt, source_problem=src,
                                                                                  stop="tolerance")).pruned_fraction)
    with pytest.raises(ValueError, match="target_shift: draws the targets"):
        qm.learn("race-track", "mqm", seeds=[0], sbf=3, target_shift=0.02, source_problem=src)


def _pair(seed=0, mix=0.3):
    rng = np.random.default_rng(seed)
    src = make_problem(rng, 6, 3, 3, 2, 0.9, 1, signed=True, combination=qm.Linear([1.0, -0.5]))
    return src, shifted_problem(rng, src, mix, extra=1, flip=1)


def test_the_shift_fields_are_what_the_widening_says():
    """``shift_margin`` is the largest ``sum_i |c_i| max(D*_i, D^mu_i)`` over live pairs, ``shift`` the
    largest live eps; a coarser ``tol`` solves the sources and the fixed point less far."""
    src, tgt = _pair()
    b = qm.mqm_bounds(tgt, source_problem=src)
    eps = dynamics_shift(src, tgt)
    d_star, d_mu = variant_widening(tgt, qm.source_variants(src), eps, src)
    c = np.abs(np.asarray(tgt.combination.weights))[:, None, None]
    live = ~tgt.terminal
    assert b.shift_margin == pytest.approx(float((c * np.maximum(d_star, d_mu)).sum(axis=0)[live].max()), rel=1e-9, abs=0)
    assert b.shift_margin > 0 and b.shift == float(eps[live].max())
    coarse = qm.mqm_bounds(tgt, source_problem=src, tol=1e-3)
    assert coarse.margin > b.margin and coarse.shift_margin > b.shift_margin
    # the coarse one's sources and widening are solved to its own tol
    d_star, d_mu = variant_widening(tgt, qm.source_variants(src, tol=1e-3), eps, src, tol=1e-3)
    assert coarse.shift_margin == pytest.approx(float((c * np.maximum(d_star, d_mu)).sum(axis=0)[live].max()),
                                                rel=1e-9, abs=0)
    # and the sweeps' trace comes back when asked for
    traced = qm.mqm_bounds(tgt, source_problem=src, trace=True, stop="tolerance")
    changes = traced.trace
    assert len(changes) == traced.iterations > 0 and changes[-1] == traced.residual


def test_a_wider_lite_model_widens_the_shift_too():
    """A target known only by a support wider than ``prob > 0``: the widening is computed on that
    support (it may reach more), so it is at least the narrow one's."""
    src, tgt = _pair(1)
    wide = np.ones_like(tgt.lite_model)
    b = qm.mqm_bounds(tgt, source_problem=src, lite_model=wide)
    d_star, d_mu = variant_widening(tgt, qm.source_variants(src), dynamics_shift(src, tgt), src, lite_model=wide)
    c = np.abs(np.asarray(tgt.combination.weights))[:, None, None]
    live = ~tgt.terminal
    assert b.shift_margin == pytest.approx(float((c * np.maximum(d_star, d_mu)).sum(axis=0)[live].max()), rel=1e-9, abs=0)
    # here the wide support reaches more: every pair's widening grows, and the margin with them
    n_star, n_mu = variant_widening(tgt, qm.source_variants(src), dynamics_shift(src, tgt), src)
    assert (d_star > n_star).all() and (d_mu > n_mu).all()
    assert b.shift_margin > qm.mqm_bounds(tgt, source_problem=src).shift_margin


def test_the_start_is_cut_to_q_m_s_after_one_sweep():
    """The widened start is intersected with Q-M's reward-range start: one sweep is already inside it."""
    from qmanip.bounds.start import qm_start_tables

    src, tgt = _pair(2, mix=1.0)
    b = qm.mqm_bounds(tgt, shift=2.0, max_sweeps=1)
    u, l, _ = qm_start_tables(tgt, None, tgt.lite_model)
    live = ~tgt.terminal
    assert (b.ub[live] <= u[live] + b.margin).all() and (b.lb[live] >= l[live] - b.margin).all()


def test_a_noisy_target_is_shifted_too_and_warns_only_when_unsound():
    import warnings

    src, tgt = _pair(3)
    noisy = tgt.replace(combination=qm.Noisy(qm.Linear([1.0, -0.5]), -0.1, 0.1))
    Q = brute_vi(noisy, noisy.target_reward)
    with warnings.catch_warnings():
        warnings.simplefilter("error", qm.ApproximateBoundsWarning)
        b = qm.mqm_bounds(noisy, source_problem=src)   # sound: no warning
    live = ~noisy.terminal
    assert b.sound and (b.ub[live] >= Q[live] - 1e-9).all() and (b.lb[live] <= Q[live] + 1e-9).all()
    with pytest.warns(qm.ApproximateBoundsWarning, match="episode noise horizon"):
        e = qm.mqm_bounds(noisy, source_problem=src, noise_horizon="episode")
    assert not e.sound


def test_a_nonlinear_target_is_refused_by_name():
    src, tgt = _pair(4)
    with pytest.raises(ValueError, match=r"^shift: a change of dynamics needs a linear combination \(the nonlinear "
                                         r"start is not a proven bound to widen\)$"):
        qm.mqm_bounds(tgt.replace(combination=qm.Monotone(lambda r: r.max(axis=0))), source_problem=src)


@pytest.mark.parametrize("domain, sbf", [("dollar-euro", 2), ("race-track", 3)])
def test_a_zero_target_shift_is_the_unshifted_run_seed_for_seed(domain, sbf):
    """Issue #38: shifted learning looked its hyperparameters up under the shifted target's name
    ("dollar-euro (shift 0)") and ran the generic defaults; it must run the domain's own."""
    for method in ("ql", "mqm"):
        plain = qm.learn(domain, method, seeds=range(3), sbf=sbf)
        moved = qm.learn(domain, method, seeds=range(3), sbf=sbf, target_shift=0.0)
        assert moved.hyper == plain.hyper == qm.learning.hyperparameters(domain)
        assert moved.domain == domain
        np.testing.assert_array_equal(moved.returns, plain.returns)
        np.testing.assert_array_equal(moved.pruned_fraction, plain.pruned_fraction)


def _moved_to_an_unlisted_state():
    """Issue #38's reproducer: state 0 leads to terminal state 1 only; a target within 0.2 (L1)
    moves 0.1 of that mass to state 2, which is worth 10, so its Q*(0, 0) is 0.9."""
    T = np.zeros((3, 1, 3)); T[0, 0, 1] = 1; T[1, 0, 1] = 1; T[2, 0, 2] = 1
    R = np.zeros((1, 3, 1, 3)); R[0, 2, 0, 2] = 1.0
    kw = dict(gamma=0.9, terminal=np.array([False, True, False]), initial=np.array([1.0, 0, 0]),
              combination={"kind": "linear", "weights": [1]})
    moved = T.copy(); moved[0, 0, 1] = 0.9; moved[0, 0, 2] = 0.1
    return qm.Problem.from_dense(T, R, **kw), qm.Problem.from_dense(moved, R, **kw)


def test_a_stated_shift_names_its_support_and_any_state_is_sound():
    p, target = _moved_to_an_unlisted_state()
    q = qm.value_iteration(target).q
    assert q[0, 0] == pytest.approx(0.9)
    listed = qm.mqm_bounds(p, shift=0.2)
    assert listed.shift_support == "listed" and listed.ub[0, 0] < 0.9   # the target leaves the stated support
    b = qm.mqm_bounds(p, shift=0.2, support="any")
    assert b.shift_support == "any" and b.sound
    assert (b.lb <= q + 1e-12).all() and (q - 1e-12 <= b.ub).all()
    # listing the possible successor as a slot of probability 0 widens "listed" to it
    slot = p.replace(next_state=np.concatenate([p.next_state, np.full((3, 1, 1), 2)], axis=2),
                     prob=np.concatenate([p.prob, np.zeros((3, 1, 1))], axis=2),
                     source_rewards=np.concatenate([p.source_rewards, np.zeros((1, 3, 1, 1))], axis=3))
    lite = slot.lite_model.copy()
    lite[0, 0, 1] = True
    wide = qm.mqm_bounds(slot, shift=0.2, lite_model=lite)
    assert wide.shift_support == "listed" and wide.lb[0, 0] <= 0.9 <= wide.ub[0, 0]
    assert qm.mqm_bounds(target, source_problem=p).shift_support == "measured"
    with pytest.raises(ValueError, match="support: expected one of"):
        qm.mqm_bounds(p, shift=0.2, support="everywhere")
    with pytest.raises(ValueError, match="support: goes with shift= alone"):
        qm.mqm_bounds(target, source_problem=p, support="any")


@settings(max_examples=60, deadline=None)
@given(p=problems(combination=_linear), eps=st.sampled_from([0.0, 0.01, 0.3, 1.0, 2.0]), seed=st.integers(0, 2**31),
       sweep=st.sampled_from(["support", "ball"]))
def test_any_state_support_contains_q_star_of_targets_that_reach_unlisted_states(p, eps, seed, sweep):
    """Every target within eps (L1) of ``p`` that moves eps/2 of each live row's mass to states
    anywhere, those transitions paying each source within its listed range, has its Q* inside
    ``mqm_bounds(p, shift=eps, support="any")``."""
    rng = np.random.default_rng(seed)
    S, A, n = p.S, p.A, p.n_sources
    live = ~p.terminal
    listed = p.read_slots()
    far = rng.dirichlet(np.ones(S), size=(S, A)) * live[:, None, None]   # the moved mass, anywhere
    lo = np.array([p.source_rewards[i].min(where=listed, initial=0.0) for i in range(n)])
    hi = np.array([p.source_rewards[i].max(where=listed, initial=0.0) for i in range(n)])
    r_far = lo[:, None, None, None] + (hi - lo)[:, None, None, None] * rng.random((n, S, A, S))
    target = p.replace(next_state=np.concatenate([p.next_state, np.broadcast_to(np.arange(S), (S, A, S))], axis=2),
                       prob=np.concatenate([(1 - eps / 2) * p.prob, eps / 2 * far], axis=2),
                       source_rewards=np.concatenate([p.source_rewards, r_far], axis=3))
    q = brute_vi(target, target.target_reward)
    b = qm.mqm_bounds(p, shift=eps, support="any", stop="tolerance", sweep=sweep)
    _claims(target, b, q)


def test_the_cli_names_the_support(tmp_path, capsys):
    from qmanip.cli import main

    p, _ = _moved_to_an_unlisted_state()
    p.save(tmp_path / "p.npz")
    assert main(["bounds", str(tmp_path / "p.npz"), "--shift", "0.2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["shift_support"] == "listed"
    assert main(["bounds", str(tmp_path / "p.npz"), "--shift", "0.2", "--support", "any"]) == 0
    assert "to any state" in capsys.readouterr().out
    assert main(["bounds", str(tmp_path / "p.npz"), "--support", "any"]) == 2
    assert "--support: goes with --shift alone" in capsys.readouterr().err


@settings(max_examples=80, deadline=None)
@given(p=problems(combination=_linear), seed=st.integers(0, 2**31), monotone=st.booleans(),
       radius=st.sampled_from([0.0, 1e-3, 0.2, 1.0, 2.0]), unseen=st.booleans())
def test_the_ball_sweep_is_its_twin(p, seed, monotone, radius, unseen):
    """One L1-ball sweep equals the linear program it solves, pair by pair (tests/twins.py: SciPy's
    HiGHS on the ball intersected with the simplex, not the kernel's closed form)."""
    import twins
    from qmanip import kernels

    rng = np.random.default_rng(seed)
    S, A = p.S, p.A
    live = ~p.terminal
    ub = rng.normal(size=(S, A)) + 2.0
    lb = ub - rng.random((S, A)) * 3.0
    reach = p.read_slots() | (rng.random(p.next_state.shape) < 0.2) & live[:, None, None]
    prob = np.where(live[:, None, None], p.prob, 0.0) * reach
    prob[rng.random((S, A)) < 0.15] = 0.0   # centre rows with no mass (a source terminal where the target is live)
    rad = np.where(live[:, None], radius * rng.random((S, A)), 0.0)
    seen = np.where(live[:, None], np.full((S, A), unseen), False)
    r_lo, r_hi = -1.5, 2.5
    arrays = kernels.ball_arrays(p.next_state, np.ascontiguousarray(prob), np.ascontiguousarray(reach), rad, seen,
                                 p.target_reward, p.terminal)
    params = kernels.BoundParams(p.gamma, 0.0, 0.0, monotone, r_lo, r_hi)
    u, l = kernels.ball_sweep(arrays, params, ub, lb)
    tu, tl = twins.ball(p, prob, reach, rad, seen, r_lo, r_hi, p.gamma, ub, lb, monotone=monotone)
    if monotone:   # the public operator is the same sweep
        from qmanip.bounds import operators

        ou, ol = operators.ball_mqm_sweep(arrays, params, ub, lb)
        np.testing.assert_array_equal(ou, u)
        np.testing.assert_array_equal(ol, l)
    scale = 1 + np.abs(tu).max() + np.abs(tl).max()
    np.testing.assert_allclose(u, tu, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(l, tl, rtol=0, atol=1e-9 * scale)


def test_the_ball_sweep_proves_on_slippery_maps_what_the_support_sweep_cannot():
    """Issue #38's target: on FrozenLake's slippery maps with a moved hole the support-only sweep
    prunes nothing; the L1-ball sweep (around the old map's rows, with the measured shift) prunes at
    least half of what the oracle (the sources solved in the target) prunes, and stays sound."""
    import gymnasium

    from qmanip.gym import from_gymnasium

    def lake(desc):
        return from_gymnasium(gymnasium.make("FrozenLake-v1", desc=desc, is_slippery=True), gamma=0.95)
    old, new = lake(["SFFF", "FHFH", "FFFH", "HFFG"]), lake(["SFFF", "FHFF", "FFHH", "HFFG"])
    q = qm.value_iteration(new)
    oracle = qm.prune(new, qm.mqm_bounds(new)).pruned_fraction
    support = qm.prune(new, qm.mqm_bounds(new, source_problem=old)).pruned_fraction
    b = qm.mqm_bounds(new, source_problem=old, sweep="ball")
    _claims(new, b, q.q)
    assert support == 0.0 and qm.prune(new, b).pruned_fraction >= 0.5 * oracle > 0


@pytest.mark.slow
@pytest.mark.parametrize("domain, sbf", [("dollar-euro", 2), ("random", None)])
def test_learned_sources_in_a_shifted_target_hold_at_the_stated_rate(domain, sbf):
    """Practice mode across a change of dynamics (issue #38): the sources learned by interaction
    in their model, count intervals with failure probability 0.1 widened by the shift; over many
    seeds, the target's Q* leaves the bounds in at most the stated share of them (with room for
    the binomial spread of 60 draws)."""
    from qmanip import domains
    from qmanip.bounds.practice import estimate, practice_bounds
    from qmanip.bounds.shift import perturbed

    kw = {"sbf": sbf} if sbf else {"S": 12, "A": 3, "K": 3}
    failures, n, rate = 0, 60, 0.1
    for seed in range(n):
        src = domains.make(domain, seed=seed, **kw)
        tgt = perturbed(src, 0.1, rng=seed)
        est = estimate(src, 1500, seed=seed)
        b, _ = practice_bounds(src, est, intervals=True, failure_prob=rate, shift=0.1)
        q = qm.value_iteration(tgt)
        live = ~tgt.terminal
        ok = (b.ub[live] >= q.q[live] - q.error).all() and (b.lb[live] <= q.q[live] + q.error).all()
        failures += not ok
    assert failures <= rate * n + 3 * np.sqrt(n * rate * (1 - rate)), failures
    with pytest.raises(ValueError, match="shift: practice mode composes a shift with count intervals only"):
        practice_bounds(src, est, shift=0.1)


def test_imqm_practice_learns_a_shifted_target_from_sources_learned_in_their_own_model():
    plain = qm.learn("race-track", "imqm-practice", seeds=range(2), sbf=3)
    zero = qm.learn("race-track", "imqm-practice", seeds=range(2), sbf=3, target_shift=0.0)
    np.testing.assert_array_equal(plain.returns, zero.returns)
    moved = qm.learn("race-track", "imqm-practice", seeds=range(2), sbf=3, target_shift=0.1)
    assert (moved.pruned_fraction <= plain.pruned_fraction + 1e-12).all()   # wider intervals prune less
