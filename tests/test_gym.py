import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import qmanip as qm
from qmanip import domains
from qmanip.gym import ActionPruning, ProblemEnv, PrunedActionError, from_gymnasium
from brute import ToyText, toy_text_model


def direct_vi(P, S, A, gamma, iters=3000):
    """Value iteration written directly over the toy-text dict ``P[s][a] = [(p, s', r, done)]``."""
    Q = np.zeros((S, A))
    for _ in range(iters):
        V = Q.max(axis=1)
        Qn = np.array([[sum(p * (r + (0.0 if d else gamma * V[s2])) for p, s2, r, d in P[s][a])
                        for a in range(A)] for s in range(S)])
        if np.abs(Qn - Q).max() < 1e-12:
            return Qn
        Q = Qn
    return Q


ENVS = [("FrozenLake-v1", {"is_slippery": True}), ("FrozenLake-v1", {"is_slippery": False}),
        ("FrozenLake-v1", {"map_name": "8x8", "is_slippery": True, "success_rate": 0.6}),
        ("CliffWalking-v1", {}), ("CliffWalking-v1", {"is_slippery": True}), ("Taxi-v4", {})]


@pytest.mark.parametrize("env_id,kw", ENVS)
def test_from_gymnasium_matches_direct_value_iteration(env_id, kw):
    env = gymnasium.make(env_id, **kw)  # wrapped in TimeLimit and checkers
    p = from_gymnasium(env, gamma=0.9)
    u = env.unwrapped
    assert p.max_steps == (env.spec.max_episode_steps or 100)
    np.testing.assert_allclose(p.initial, u.initial_state_distrib)
    Q = direct_vi(u.P, p.S, p.A, 0.9)
    mine = qm.value_iteration(p, tol=1e-12)
    live = _reachable(u.P, u.initial_state_distrib) & ~p.terminal  # Taxi's after-drop-off states are not
    assert live.sum() > p.S // 2
    assert np.abs(mine.q[live] - Q[live]).max() < 1e-8


def _reachable(P, initial):
    seen = set(np.flatnonzero(initial > 0).tolist())
    stack = list(seen)
    while stack:
        s = stack.pop()
        for entries in P[s].values():
            for p, s2, r, done in entries:
                if p > 0 and not done and s2 not in seen:
                    seen.add(s2)
                    stack.append(s2)
    return np.isin(np.arange(len(P)), list(seen))


def test_from_gymnasium_merges_duplicates_and_weights_rewards():
    P = {0: {0: [(0.25, 1, 1.0, False), (0.25, 1, 3.0, False), (0.5, 2, 10.0, True)]},
         1: {0: [(1.0, 0, 0.0, False)]}, 2: {0: [(1.0, 2, 0.0, True)]}}
    p = from_gymnasium(ToyText(P, 3, 1), gamma=0.5)
    assert p.terminal.tolist() == [False, False, True]
    k = np.flatnonzero(p.next_state[0, 0] == 1)[0]
    assert p.prob[0, 0, k] == 0.5 and p.source_rewards[0, 0, 0, k] == 2.0


def test_from_gymnasium_errors():
    with pytest.raises(qm.ProblemError, match="toy-text model"):
        from_gymnasium(gymnasium.make("CartPole-v1"))

    bad = ToyText({0: {0: [(0.5, 1, 1.0, True), (0.5, 1, 0.0, False)]}, 1: {0: [(1.0, 0, 0.0, False)]}}, 2, 1)
    with pytest.raises(qm.ProblemError, match="entered with terminated=True"):
        from_gymnasium(bad)
    assert from_gymnasium(bad, terminal=np.array([False, False])).terminal.sum() == 0


def test_problem_env_passes_check_env_and_is_seeded():
    p = domains.make("race-track", sbf=3, seed=1)
    env = ProblemEnv(p)
    check_env(env, skip_render_check=True)

    def rollout(seed):
        e = ProblemEnv(p)
        s, _ = e.reset(seed=seed)
        rng = np.random.default_rng(0)
        out = [s]
        for _ in range(200):
            s, r, term, trunc, _ = e.step(int(rng.integers(p.A)))
            out += [s, r, term, trunc]
            if term or trunc:
                s, _ = e.reset()
                out.append(s)
        return out

    assert rollout(5) == rollout(5)
    assert rollout(5) != rollout(6)


def test_problem_env_transition_frequencies_match_prob():
    p = domains.make("dollar-euro", seed=0)
    env = ProblemEnv(p, seed=0)
    counts = {}
    for _ in range(4000):
        env.reset()
        env._state = 20
        s2, *_ = env.step(3)
        counts[s2] = counts.get(s2, 0) + 1
    for k in range(p.K):
        if p.prob[20, 3, k] > 0:
            assert abs(counts.get(int(p.next_state[20, 3, k]), 0) / 4000 - p.prob[20, 3, k]) < 0.03


def test_registered_domains():
    env = gymnasium.make("qmanip.gym.registry:qmanip/DollarEuro-v0", sbf=2)
    assert env.unwrapped.problem.name == "dollar-euro" and env.unwrapped.problem.K == 2
    s, _ = env.reset(seed=0)
    assert s == 4
    for env_id in ("qmanip/RaceTrack-v0", "qmanip/FrozenLake6x6-v0", "qmanip/AutogenLinear-v0"):
        check_env(gymnasium.make(env_id, sbf=3).unwrapped, skip_render_check=True)


def test_action_pruning_masks_and_strict_mode():
    p = domains.make("dollar-euro", sbf=2, seed=0)
    pr = qm.prune(p, qm.mqm_bounds(p))
    env = ActionPruning(ProblemEnv(p), pr.keep)
    s, info = env.reset(seed=0)
    for _ in range(300):
        assert info["action_mask"].dtype == np.int8
        np.testing.assert_array_equal(env.action_masks(), pr.keep[s])
        np.testing.assert_array_equal(info["action_mask"], pr.keep[s].astype(np.int8))
        a = env.action_space.sample(mask=info["action_mask"])
        assert pr.keep[s, a]
        s, r, term, trunc, info = env.step(a)
        if term or trunc:
            s, info = env.reset()
    keep = pr.keep.copy()
    keep[4, 0] = False  # prune 'up' at the start
    strict = ActionPruning(ProblemEnv(p), keep)   # strict by default
    s, _ = strict.reset(seed=0)
    assert s == 4
    with pytest.raises(PrunedActionError, match="action 0 is pruned at state 4"):
        strict.step(0)
    strict.step(1)
    lax = ActionPruning(ProblemEnv(p), keep, strict=False)
    lax.reset(seed=0)
    lax.step(0)                                   # runs, as asked
    with pytest.raises(ValueError, match="keep"):
        ActionPruning(ProblemEnv(p), pr.keep[:3])


@pytest.mark.slow
def test_maskable_ppo_never_takes_a_pruned_action():
    sb3 = pytest.importorskip("sb3_contrib")
    p = domains.make("dollar-euro", sbf=2, seed=0)
    keep = qm.prune(p, qm.mqm_bounds(p)).keep
    assert not keep.all()
    taken = []

    class Recorded(ActionPruning):
        def step(self, action):
            taken.append((self._state, int(action)))
            return super().step(action)  # strict: a pruned action would raise

    env = Recorded(ProblemEnv(p, seed=0), keep, strict=True)
    model = sb3.MaskablePPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0, verbose=0)
    model.learn(total_timesteps=256)
    assert len(taken) >= 256
    assert all(keep[s, a] for s, a in taken)


def _ring_env(S, A=4):
    """A toy-text model on ``S`` states: action ``a`` moves ``a + 1`` steps round a ring with
    probability 0.8 and stays with 0.2 (reward 1 on leaving state 0); the last state ends."""
    def entries(s, a):
        s2 = (s + a + 1) % S
        return [(0.8, s2, float(s == 0), s2 == S - 1), (0.2, s, 0.0, False)]
    return ToyText(toy_text_model(S, A, entries), S, A)


@pytest.mark.slow
def test_from_gymnasium_memory_follows_the_entries_not_s_squared():
    import tracemalloc

    S, A = 5000, 4  # a dense (S, A, S) table would be 800 MB
    env = _ring_env(S, A)
    tracemalloc.start()
    p = from_gymnasium(env, gamma=0.9)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 50e6, f"from_gymnasium peaked at {peak / 1e6:.0f} MB"
    assert (p.S, p.A, p.K) == (S, A, 2)
    Q = direct_vi(env.P, S, A, 0.9, iters=400)
    assert np.abs(qm.value_iteration(p, tol=1e-12).q - Q).max() < 1e-8


def test_from_gymnasium_source_rewards_are_looked_up_per_successor():
    env = gymnasium.make("FrozenLake-v1", is_slippery=True)
    S, A = env.unwrapped.observation_space.n, env.unwrapped.action_space.n
    R = np.random.default_rng(0).standard_normal((2, S, A, S))
    p = from_gymnasium(env, source_rewards=R, gamma=0.9)
    for s in range(S):
        for a in range(A):
            for k in range(p.K):
                j = p.next_state[s, a, k]
                want = R[:, s, a, j] if p.prob[s, a, k] > 0 else 0.0
                np.testing.assert_array_equal(p.source_rewards[:, s, a, k], want)
    # most probable successor first, padding repeats it with probability 0
    assert (np.diff(p.prob, axis=2) <= 0).all()


def test_from_gymnasium_rejects_a_bad_probability():
    neg = ToyText({0: {0: [(-0.5, 1, 0.0, False), (1.5, 0, 0.0, False)]}, 1: {0: [(1.0, 1, 0.0, True)]}}, 2, 1)
    with pytest.raises(qm.ProblemError, match=r"env.P\[0\]\[0\]\[0\]: probability -0.5"):
        from_gymnasium(neg)


def test_from_gymnasium_source_rewards_callable_or_slot_ordered():
    env = gymnasium.make("FrozenLake-v1", is_slippery=True)
    S, A = 16, 4
    goal = 15
    dense = np.zeros((2, S, A, S))
    dense[0, :, :, goal] = 1.0
    dense[1] = -0.01
    a = from_gymnasium(env, source_rewards=dense, gamma=0.9)
    b = from_gymnasium(env, source_rewards=lambda s, act, s2: np.stack([(s2 == goal) * 1.0, np.full(s.shape, -0.01)]),
                       gamma=0.9)
    c = from_gymnasium(env, source_rewards=a.source_rewards, gamma=0.9)
    np.testing.assert_array_equal(a.source_rewards, b.source_rewards)
    np.testing.assert_array_equal(a.source_rewards, c.source_rewards)
    with pytest.raises(qm.ProblemError, match="callable returned shape"):
        from_gymnasium(env, source_rewards=lambda s, act, s2: np.zeros(3), gamma=0.9)


def test_problem_env_vector_reward_pays_every_source_on_the_drawn_slot():
    """``reward="vector"``: MO-Gymnasium's convention: the d sources' rewards of the slot drawn
    (so ``w . r`` is the target's reward there), inside ``reward_space``, with ``reward_dim``."""
    p = domains.make("dollar-euro", sbf=2, seed=3)
    env = ProblemEnv(p, reward="vector", seed=0)
    twin = ProblemEnv(p, seed=0)
    assert env.reward_dim == p.n_sources and env.reward_space.shape == (p.n_sources,)
    w = np.asarray(p.combination.weights)
    rng = np.random.default_rng(1)
    for _ in range(300):
        a = int(rng.integers(p.A))
        s2, r, term, trunc, info = env.step(a)
        t2, rt, *_ = twin.step(a)
        assert s2 == t2 and r.shape == (p.n_sources,) and r.dtype == np.float64
        assert env.reward_space.contains(r) and np.isclose(w @ r, rt)
        if term or trunc:
            env.reset()
            twin.reset()
    with pytest.raises(ValueError, match="'target', 'vector'"):
        ProblemEnv(p, reward="vectors")
