import numpy as np
import pytest
from hypothesis import given, strategies as st

import qmanip as qm
from qmanip import domains
from brute import brute_vi, optimal_actions, problems

PAPER = ["dollar-euro", "frozen-lake", "race-track", "autogen-linear", "autogen-cubic"]
SIZES = {"dollar-euro": (45, 4), "frozen-lake": (36, 4), "race-track": (49, 7), "autogen-linear": (60, 9),
         "autogen-cubic": (60, 9)}


def _slot(p, s, a, s2):
    k = np.flatnonzero((p.next_state[s, a] == s2) & (p.prob[s, a] > 0))
    assert k.size == 1, f"no unique slot {s},{a}->{s2}"
    return k[0]


@pytest.mark.parametrize("name", PAPER)
def test_shapes_terminals_start(name):
    p = domains.make(name)
    assert (p.S, p.A) == SIZES[name]
    assert p.initial.sum() == 1.0 and p.initial[~p.terminal].sum() == 1.0
    n_term = {"dollar-euro": 3, "frozen-lake": 5, "race-track": 16, "autogen-linear": 3, "autogen-cubic": 3}[name]
    assert p.terminal.sum() == n_term


def test_dollar_euro_rewards_and_dynamics():
    p = domains.make("dollar-euro")
    L = domains.layout("dollar-euro")
    assert p.gamma == 0.939 and p.max_steps == 30 and L.start == (0, 4) and p.initial[4] == 1
    assert set(np.flatnonzero(p.terminal)) == {0, 8, 40}
    left, right, down = 2, 3, 1
    np.testing.assert_allclose(p.source_rewards[:, 1, left, _slot(p, 1, left, 0)], [1, 0])
    np.testing.assert_allclose(p.source_rewards[:, 7, right, _slot(p, 7, right, 8)], [0, 1])
    np.testing.assert_allclose(p.source_rewards[:, 31, down, _slot(p, 31, down, 40)], [0.6, 0.6])
    np.testing.assert_allclose(p.source_rewards[:, 20, right, _slot(p, 20, right, 21)], [-1e-4, -1e-4])
    assert p.prob[20, right, _slot(p, 20, right, 21)] == pytest.approx(0.7)
    assert p.prob[20, right, _slot(p, 20, right, 11)] == pytest.approx(0.1)
    # a corner: up and left stay put, merged into one successor
    assert p.prob[9 * 4, left, _slot(p, 36, left, 36)] == pytest.approx(0.8)  # left 0.7 + down 0.1 (off-grid)


def test_frozen_lake_rewards_and_gymnasium_dynamics():
    p = domains.make("frozen-lake")
    assert set(np.flatnonzero(p.terminal)) == {5, 23, 28, 29, 31}
    right = 2
    np.testing.assert_allclose(p.source_rewards[:, 4, right, _slot(p, 4, right, 5)], [1, -1])  # hole in H
    np.testing.assert_allclose(p.source_rewards[:, 22, right, _slot(p, 22, right, 23)], [-1, 1])  # other hole
    np.testing.assert_allclose(p.source_rewards[:, 30, right, _slot(p, 30, right, 31)], [0.5, 0.5])  # goal
    np.testing.assert_allclose(p.source_rewards[:, 7, right, _slot(p, 7, right, 8)], [-0.01, -0.01])
    assert p.prob[7, right, _slot(p, 7, right, 8)] == pytest.approx(0.79)
    assert p.prob[7, right, _slot(p, 7, right, 13)] == pytest.approx(0.105)  # down, perpendicular


def test_race_track_rewards_and_moves():
    p = domains.make("race-track")
    L = domains.layout("race-track")
    start = L.state(6, 0)
    assert p.initial[start] == 1 and p.gamma == 0.88
    assert set(np.flatnonzero(p.terminal)) == {L.state(r, c) for r, c in L.terminals}
    stay, up2, right1, left1 = 0, 2, 3, 5
    np.testing.assert_allclose(p.source_rewards[:, start, stay, _slot(p, start, stay, start)], [0.2, -4, 3])
    s = L.state(6, 3)
    np.testing.assert_allclose(p.source_rewards[:, s, right1, _slot(p, s, right1, L.state(6, 4))], [-0.5, -0.3, 0])
    s = L.state(1, 1)
    np.testing.assert_allclose(p.source_rewards[:, s, left1, _slot(p, s, left1, L.state(1, 0))], [0.2, 2, 0])
    # up 2 from (5, 0) passes (4, 0), a wall: the crash ends there
    s = L.state(5, 0)
    assert p.prob[s, up2, _slot(p, s, up2, L.state(4, 0))] == pytest.approx(0.88)
    # no wrap-around: right 2 from (1, 5) is clipped at (1, 6)
    s = L.state(1, 5)
    assert p.prob[s, 4, _slot(p, s, 4, L.state(1, 6))] == pytest.approx(0.88)


@pytest.mark.parametrize("name", ["autogen-linear", "autogen-cubic"])
def test_autogen_rewards(name):
    p = domains.make(name, seed=3)
    ends = np.flatnonzero(p.terminal)
    top = p.next_state[:, :, 0]
    live = ~p.terminal
    pays = set()
    for t in ends:
        hit = (top == t) & live[:, None]
        if hit.any():
            pays.add(tuple(p.source_rewards[:, hit, 0][:, 0]))
    assert pays <= {(1.0, -1.0), (-1.0, 1.0), (0.6, 0.6)} and pays
    rest = p.source_rewards[:, live][:, ~np.isin(top[live], ends)]
    assert (rest[..., 0] == -0.001).all()
    assert (p.prob[live][:, :, 0] == 0.9).all()


@pytest.mark.parametrize("name", PAPER + ["random"])
@pytest.mark.parametrize("sbf", [1, 2, 3, 5])
def test_sbf_support_sizes_and_top_successor(name, sbf):
    base = domains.make(name, seed=7)
    if sbf > domains.max_sbf(name, base):
        with pytest.raises(ValueError, match=f"sbf: {sbf} is above {name}'s largest"):
            domains.make(name, sbf=sbf, seed=7)
        return
    p = domains.make(name, sbf=sbf, seed=7)
    live = ~p.terminal
    size = (p.prob > 0).sum(axis=2)[live]
    assert size.min() >= 1 and size.max() <= sbf
    if sbf == 1:
        assert (p.prob[live].max(axis=2) == 1.0).all()
    top = np.take_along_axis(base.next_state, base.prob.argmax(axis=2)[..., None], 2)[..., 0]
    assert (p.next_state[:, :, 0] == top)[live].all(), "the most probable successor must be kept"
    # kept successors are base successors with renormalised probabilities
    for s, a in zip(*np.nonzero(live[:, None] & np.ones(p.A, bool))):
        kept = p.prob[s, a] > 0
        succ = base.next_state[s, a][base.prob[s, a] > 0]
        if np.unique(succ).size < succ.size:
            continue  # the random domain may list one successor in two slots
        b = dict(zip(base.next_state[s, a][base.prob[s, a] > 0], base.prob[s, a][base.prob[s, a] > 0]))
        ratio = np.array([p.prob[s, a, k] / b[j] for k, j in enumerate(p.next_state[s, a]) if kept[k]])
        np.testing.assert_allclose(ratio, ratio[0])
    same = domains.make(name, sbf=sbf, seed=7)
    np.testing.assert_array_equal(same.prob, p.prob)
    np.testing.assert_array_equal(same.next_state, p.next_state)
    if sbf > 1 or name.startswith("autogen") or name == "random":
        other = domains.make(name, sbf=sbf, seed=8)
        assert not (np.array_equal(other.prob, p.prob) and np.array_equal(other.next_state, p.next_state))


def test_sbf_top_mode_keeps_most_probable_per_state():
    base = domains.make("autogen-linear", seed=1)
    p = domains.apply_sbf(base, 3, seed=2, mode="top")
    live = ~p.terminal
    size = (p.prob > 0).sum(axis=2)
    assert (size[live] == size[live][:, :1]).all(), "one k per state"
    with pytest.raises(ValueError, match="sbf_mode"):
        domains.apply_sbf(base, 3, mode="best")
    with pytest.raises(ValueError, match="sbf"):
        domains.apply_sbf(base, 0)


@given(problems(), st.integers(1, 4), st.integers(0, 2**31))
def test_sbf_on_random_problems(p, sbf, seed):
    q = domains.apply_sbf(p, sbf, seed)
    live = ~p.terminal
    assert ((q.prob > 0).sum(2)[live] <= sbf).all()
    assert np.allclose(q.prob.sum(2)[live], 1)


@pytest.mark.parametrize("name", PAPER)
def test_sbf1_is_zero_shot_for_mqm(name):
    p = domains.make(name, sbf=1, seed=0)
    with pytest.warns(qm.ApproximateBoundsWarning) if name == "autogen-cubic" else _nowarn():
        b = qm.mqm_bounds(p)
    pr = qm.prune(p, b)
    assert pr.bounds_meet and pr.zero_shot == b.sound  # meeting unsound bounds is not a proof
    Q = brute_vi(p, p.target_reward)
    assert pr.keep[optimal_actions(Q)].all()


@pytest.mark.parametrize("name", ["dollar-euro", "frozen-lake", "race-track", "autogen-linear"])
@pytest.mark.parametrize("sbf", [2, 3, 5])
@pytest.mark.parametrize("method", ["qm", "mqm"])
def test_larger_sbf_bounds_contain_q_star(name, sbf, method):
    sbf = min(sbf, domains.max_sbf(name))
    for seed in range(3):
        p = domains.make(name, sbf=sbf, seed=seed)
        Q = brute_vi(p, p.target_reward)
        b = qm.compute_bounds(p, method)
        assert (b.ub >= Q - 1e-11).all() and (b.lb <= Q + 1e-11).all()
        assert qm.prune(p, b).keep[optimal_actions(Q)].all()


def test_make_errors_and_names():
    assert set(PAPER) < set(domains.names())
    with pytest.raises(ValueError, match="unknown domain"):
        domains.make("pong")
    with pytest.raises(ValueError, match="overrides: unknown option 'colour'"):
        domains.make("dollar-euro", colour=3)
    with pytest.raises(ValueError, match="not a gridworld"):
        domains.layout("autogen-linear")
    p = domains.make("random", S=1000, A=3, K=4, terminals=5, sources=3, seed=1)
    assert (p.S, p.A, p.K, p.n_sources, p.terminal.sum()) == (1000, 3, 4, 3, 5)
    assert domains.make("dollar-euro", gamma=0.5).gamma == 0.5


class _nowarn:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False


def _grid_step(n, r, c, a):
    """One move of the scalable grid by hand: off the grid stays put."""
    dr, dc = [(-1, 0), (1, 0), (0, -1), (0, 1)][a]
    return min(max(r + dr, 0), n - 1) * n + min(max(c + dc, 0), n - 1)


def test_grid_world_moves_rewards_and_terminals_by_hand():
    n, sp = 9, 4
    p = domains.make("grid", n=n, spacing=sp)
    assert (p.S, p.A, p.K, p.n_sources, p.gamma) == (81, 4, 2, 2, 0.95)
    cells = [(r, c) for r in range(n) for c in range(n) if r % sp == sp // 2 and c % sp == sp // 2]
    assert sorted(np.flatnonzero(p.terminal)) == sorted(r * n + c for r, c in cells)
    kinds = {r * n + c: ((r // sp) + (c // sp)) % 3 for r, c in cells}
    pays = {0: (1.0, 0.0), 1: (0.0, 1.0), 2: (0.6, 0.6)}
    clockwise = {0: 3, 3: 1, 1: 2, 2: 0}
    for s in np.flatnonzero(~p.terminal):
        r, c = divmod(s, n)
        for a in range(4):
            for k, (a2, pr) in enumerate([(a, 0.8), (clockwise[a], 0.2)]):
                s2 = _grid_step(n, r, c, a2)
                assert p.next_state[s, a, k] == s2 and p.prob[s, a, k] == pytest.approx(pr)
                want = pays[kinds[s2]] if s2 in kinds else (-0.0001, -0.0001)
                np.testing.assert_allclose(p.source_rewards[:, s, a, k], want)
    assert p.initial[4 * n + 4] == 1.0  # the centre
    assert domains.make("grid", n=8, spacing=8).initial[4 * 8 + 5] == 1.0  # the centre is a reward cell: its right
    assert p.next_state.dtype == np.int32


def test_grid_world_bounds_prune_and_contain_q_star():
    p = domains.make("grid", n=20, spacing=5)
    Q = brute_vi(p, p.target_reward)
    b = qm.mqm_bounds(p)
    assert (b.ub >= Q - 1e-9).all() and (b.lb <= Q + 1e-9).all()
    pr = qm.prune(p, b)
    assert pr.keep[optimal_actions(Q)].all() and pr.pruned_fraction > 0.05
    with pytest.raises(ValueError, match="spacing"):
        domains.make("grid", n=5, spacing=9)
