"""Brute-force references for the tests: dense arrays, plain NumPy, no qmanip kernels.

Random problems are drawn by hypothesis strategies; each reference works on the dense
``(S, A, S)`` transition matrix rebuilt here from the slots.
"""

from __future__ import annotations

import gymnasium
import numpy as np
from hypothesis import strategies as st

from qmanip import Problem

#: Discounts of the strategies: near 0 and near 1 included.
GAMMAS = [0.01, 0.5, 0.7, 0.9, 0.95, 0.99]
#: Reward signs: both, all positive, all negative (one-sign rewards break naive R/(1-gamma) bounds).
SIGNS = ("signed", "positive", "negative")


def make_problem(rng: np.random.Generator, S: int, A: int, K: int, n: int, gamma: float, n_term: int,
                 deterministic: bool = False, signed: bool | str = True, combination=None, repeats: bool = True,
                 terminal_rows: str = "self"):
    """A random Problem in slot form, with possibly repeated successors and zero slots.

    ``signed``: True (normal rewards), False or ``"positive"`` (in [0, 1)), ``"negative"`` (in
    (-1, 0]); ``terminal_rows``: ``"self"`` (a self-loop of probability 1) or ``"zero"`` (no
    probability at all, which a terminal row may have). States need not be reachable."""
    nxt = rng.integers(0, S, size=(S, A, K)) if repeats else \
        np.stack([[rng.permutation(S)[:K] for _ in range(A)] for _ in range(S)])
    if deterministic:
        prob = np.zeros((S, A, K))
        prob[np.arange(S)[:, None], np.arange(A)[None, :], rng.integers(0, K, size=(S, A))] = 1.0
    else:
        prob = rng.dirichlet(np.ones(K), size=(S, A))
        zero = rng.random((S, A, K)) < 0.3
        zero[..., 0] &= ~zero.all(axis=2)  # keep one slot alive
        prob = np.where(zero, 0.0, prob)
        prob /= prob.sum(axis=2, keepdims=True)
    sign = "signed" if signed is True else "positive" if signed is False else signed
    rew = {"signed": lambda: rng.normal(size=(n, S, A, K)), "positive": lambda: rng.random(size=(n, S, A, K)),
           "negative": lambda: -rng.random(size=(n, S, A, K))}[sign]()
    term = np.zeros(S, bool)
    term[rng.permutation(S)[:n_term]] = True
    if terminal_rows == "zero":
        prob[term] = 0.0
    init = np.zeros(S)
    starts = np.flatnonzero(~term)
    init[rng.choice(starts)] = 1.0
    return Problem(next_state=nxt, prob=prob, source_rewards=rew, terminal=term, initial=init, gamma=gamma,
                   combination=combination, max_steps=50, name="hyp")


@st.composite
def problems(draw, deterministic=None, signed=True, max_states=7, combination=None, sources=None):
    """Random problems with the awkward cases: 1 action or 1 successor, one-sign rewards (with
    ``signed=True``: any of :data:`SIGNS`), terminal rows of probability 0 or self-loops, states
    the start never reaches, gamma near 0 and near 1."""
    S = draw(st.integers(2, max_states))
    A = draw(st.integers(1, 4))
    K = draw(st.integers(1, S))
    n = sources if sources is not None else draw(st.integers(1, 3))
    gamma = draw(st.sampled_from(GAMMAS))
    n_term = draw(st.integers(0, S - 1))
    det = draw(st.booleans()) if deterministic is None else deterministic
    seed = draw(st.integers(0, 2**32 - 1))
    comb = combination(draw, n) if callable(combination) else combination
    sign = draw(st.sampled_from(SIGNS)) if signed is True else signed
    rows = draw(st.sampled_from(["self", "zero"]))
    return make_problem(np.random.default_rng(seed), S, A, K, n, gamma, n_term, det, sign, comb, terminal_rows=rows)


def dense(p: Problem):
    """``T`` ``(S, A, S)`` and expected reward per (s, a) function ``r(R) -> (S, A)``."""
    S, A, K = p.next_state.shape
    T = np.zeros((S, A, S))
    s_idx = np.broadcast_to(np.arange(S)[:, None, None], (S, A, K))
    a_idx = np.broadcast_to(np.arange(A)[None, :, None], (S, A, K))
    np.add.at(T, (s_idx, a_idx, p.next_state), p.prob)
    T[p.terminal] = 0.0
    return T


def expected_reward(p: Problem, R: np.ndarray) -> np.ndarray:
    r = (p.prob * R).sum(axis=2)
    r[p.terminal] = 0.0
    return r


def brute_vi(p: Problem, R: np.ndarray, mode: str = "max", tol: float = 1e-14, max_iter: int = 200_000):
    """Dense value iteration: Q* (``mode="max"``) or Q^mu (``"min"``) of slot reward ``R``, until a
    backup changes Q by less than ``tol``. Every :data:`JUMP_EVERY` backups the iterate may jump to
    the exact values of its greedy policy (a dense solve of ``(I - gamma P_pi) V = r_pi``, once per
    policy), kept only where that backs up closer to its own backup: near gamma = 1 plain backups shrink the
    error only gamma-fold. The stopping test is the plain backup's either way (or the rounding
    floor, :data:`FLOOR_ULPS`)."""
    T = dense(p)
    r = expected_reward(p, R)
    agg = np.max if mode == "max" else np.min
    pick = np.argmax if mode == "max" else np.argmin

    def backup(Q):
        V = agg(Q, axis=1)
        V[p.terminal] = 0.0
        Qn = r + p.gamma * T @ V
        Qn[p.terminal] = 0.0
        return Qn

    Q = np.zeros_like(r)
    jumped = None
    for it in range(max_iter):
        Qn = backup(Q)
        change = np.abs(Qn - Q).max()
        if change < tol or change <= FLOOR_ULPS * EPS * np.abs(Qn).max():
            return Qn
        if it % JUMP_EVERY == JUMP_EVERY - 1:
            policy = pick(Qn, axis=1)
            if jumped is None or not np.array_equal(policy, jumped):  # once per policy
                jumped = policy
                J = _policy_q(p, T, r, policy)
                if J is not None and np.abs(backup(J) - J).max() < np.abs(backup(Qn) - Qn).max():
                    Qn = J
        Q = Qn
    return Q


#: How often :func:`brute_vi` tries a jump to its greedy policy's exact values.
JUMP_EVERY = 16

#: :func:`brute_vi` also stops once a backup moves Q by at most this many units in the last place
#: of its largest entry: a jump's values need not be an exact floating-point fixed point, and
#: from there backups can cycle at the rounding level above an absolute ``tol`` of 1e-14.
FLOOR_ULPS = 8

EPS = float(np.finfo(np.float64).eps)


def _policy_q(p: Problem, T: np.ndarray, r: np.ndarray, policy: np.ndarray):
    """Q of the deterministic ``policy`` ``(S,)`` by a dense solve (terminal rows 0); ``None`` where
    the system is singular or the solve not finite."""
    S = p.S
    P = T[np.arange(S), policy]
    M = np.eye(S) - p.gamma * P
    b = r[np.arange(S), policy]
    M[p.terminal] = np.eye(S)[p.terminal]
    b = np.where(p.terminal, 0.0, b)
    try:
        V = np.linalg.solve(M, b)
    except np.linalg.LinAlgError:
        return None
    Q = r + p.gamma * T @ V
    Q[p.terminal] = 0.0
    return Q if np.isfinite(Q).all() else None


def linear_solve(p: Problem, R: np.ndarray, policy: np.ndarray):
    """Q^pi by solving ``(I - gamma P_pi) V = R_pi`` densely."""
    T = dense(p)
    r = expected_reward(p, R)
    S = p.S
    P = T[np.arange(S), policy]
    V = np.linalg.solve(np.eye(S) - p.gamma * P, r[np.arange(S), policy])
    V[p.terminal] = 0.0
    Q = r + p.gamma * T @ V
    Q[p.terminal] = 0.0
    return Q


def optimal_actions(Q: np.ndarray, tol: float = 1e-10) -> np.ndarray:
    return Q >= Q.max(axis=1, keepdims=True) - tol


class ToyText(gymnasium.Env):
    """The least a toy-text environment offers ``from_gymnasium``: ``P[s][a] = [(p, s', r,
    terminated), ...]`` (taken as given, malformed or not), Discrete spaces and
    ``initial_state_distrib`` (default: state 0)."""

    def __init__(self, P, S: int, A: int, initial=None):
        self.observation_space = gymnasium.spaces.Discrete(S)
        self.action_space = gymnasium.spaces.Discrete(A)
        self.P = P
        self.initial_state_distrib = np.eye(1, S, 0)[0] if initial is None else np.asarray(initial, dtype=float)


def toy_text_model(S: int, A: int, entries) -> dict:
    """A toy-text ``P`` on ``S`` states whose last state is absorbing and terminal;
    ``entries(s, a)`` gives the ``[(p, s', r, terminated), ...]`` of every other pair."""
    return {s: {a: [(1.0, s, 0.0, True)] if s == S - 1 else entries(s, a) for a in range(A)} for s in range(S)}


def exact_policy_iteration(p: Problem, R: np.ndarray):
    """``(V*, Q*, evaluate)`` in exact rational arithmetic (``fractions``), by policy iteration on
    the slots, with ``evaluate(pi)`` the exact ``V^pi`` of a policy (lists of ``Fraction``, terminal
    states 0): a reference that stays exact at any gamma, even ``1 - 1e-12``, where float64 value
    iteration does not converge. Only for tiny problems (S <= 7)."""
    from fractions import Fraction

    S, A, K = p.next_state.shape
    g = Fraction(p.gamma)
    T = [[{} for _ in range(A)] for _ in range(S)]
    r = [[Fraction(0)] * A for _ in range(S)]
    for s in range(S):
        if p.terminal[s]:
            continue
        for a in range(A):
            for k in range(K):
                w = Fraction(float(p.prob[s, a, k]))
                if w:
                    s2 = int(p.next_state[s, a, k])
                    T[s][a][s2] = T[s][a].get(s2, Fraction(0)) + w
                    r[s][a] += w * Fraction(float(R[s, a, k]))

    def evaluate(pi):  # (I - g P_pi) V = r_pi by Gaussian elimination; terminal rows V = 0
        M = [[Fraction(int(i == j)) for j in range(S)] + [Fraction(0)] for i in range(S)]
        for s in range(S):
            if not p.terminal[s]:
                for s2, w in T[s][pi[s]].items():
                    M[s][s2] -= g * w
                M[s][S] = r[s][pi[s]]
        for c in range(S):
            piv = next(i for i in range(c, S) if M[i][c] != 0)
            M[c], M[piv] = M[piv], M[c]
            for i in range(S):
                if i != c and M[i][c] != 0:
                    f = M[i][c] / M[c][c]
                    M[i] = [x - f * y for x, y in zip(M[i], M[c])]
        return [M[i][S] / M[i][i] for i in range(S)]

    def q_of(V):
        return [[r[s][a] + g * sum(w * V[s2] for s2, w in T[s][a].items()) for a in range(A)] for s in range(S)]

    pi = [0] * S
    while True:
        V = evaluate(pi)
        Q = q_of(V)
        better = [max(range(A), key=lambda a: (Q[s][a], a == pi[s])) for s in range(S)]
        if all(Q[s][better[s]] <= Q[s][pi[s]] for s in range(S)):
            return V, Q, evaluate
        pi = better


def shifted_problem(rng: np.random.Generator, p: Problem, mix: float, extra: int = 0, flip: int = 0,
                    same_support: bool = False) -> Problem:
    """``p`` under other dynamics: each row mixed ``(1 - mix) P + mix Q`` with a random ``Q`` (on
    ``extra`` new slots too, whose rewards are new draws), and ``flip`` states' terminal flags
    switched. ``same_support``: ``Q`` only on ``p``'s positive slots and no flips (the target of
    ``mqm_bounds(p, shift=...)``). A state that turns live gets ``Q`` as its row."""
    S, A, K = p.next_state.shape
    if same_support:
        extra, flip = 0, 0
    nxt = np.concatenate([p.next_state, rng.integers(0, S, size=(S, A, extra))], axis=2)
    old = np.concatenate([p.prob, np.zeros((S, A, extra))], axis=2)
    q = rng.dirichlet(np.ones(K + extra), size=(S, A)) * (rng.random((S, A, K + extra)) < 0.6)
    if same_support:
        q = q * (old > 0)
        q[(q.sum(axis=2) == 0) & (old.sum(axis=2) > 0)] = old[(q.sum(axis=2) == 0) & (old.sum(axis=2) > 0)]
    q[..., 0] += (q.sum(axis=2) == 0)  # a row with no mass gets slot 0
    q /= q.sum(axis=2, keepdims=True)
    prob = (1 - mix) * old + mix * q
    rew = np.concatenate([p.source_rewards, rng.normal(size=(p.n_sources, S, A, extra))], axis=3)
    term = p.terminal.copy()
    for s in rng.permutation(S)[:flip]:
        term[s] = not term[s]
    if term.all():
        term = p.terminal.copy()
    live_now = ~term & p.terminal
    prob[live_now] = q[live_now]
    init = np.where(term, 0.0, p.initial)
    if init.sum() == 0:
        init[np.flatnonzero(~term)[0]] = 1.0
    return Problem(next_state=nxt, prob=prob, source_rewards=rew, terminal=term, initial=init / init.sum(),
                   gamma=p.gamma, combination=p.combination, max_steps=p.max_steps, name="shifted")


def l1_shift(source: Problem, target: Problem) -> np.ndarray:
    """Dense ``||P_t(.|s,a) - P_s(.|s,a)||_1`` ``(S, A)`` over next states (rows terminal in the target: 0;
    terminal only in the source: 2)."""
    out = np.abs(dense(target) - dense(source)).sum(axis=2)
    out[source.terminal & ~target.terminal] = 2.0
    out[target.terminal] = 0.0
    return out


def documented_row_sum_error(p: Problem) -> float:
    """The bound docs/TOLERANCES.md gives for ``|sum_k prob[s, a, k] - 1|`` over non-terminal rows
    (exact arithmetic), recomputed from the stored rows: ``d + (m - 1) eps (1 + d)``, ``d`` the
    largest ``|float sum - 1|``, ``m`` the most positive slots of a non-terminal row."""
    live = ~p.terminal
    d = float(np.abs(p.prob.sum(axis=2)[live] - 1.0).max(initial=0.0))
    m = int((p.prob > 0).sum(axis=2)[live].max(initial=0))
    return d + max(m - 1, 0) * EPS * (1.0 + d)


def documented_contraction(p: Problem) -> float:
    """docs/TOLERANCES.md's bound of gamma times a row's mass: gamma when the rows sum to exactly 1,
    else ``gamma (1 + row_sum_error)`` rounded up."""
    d = documented_row_sum_error(p)
    return p.gamma if d == 0.0 else float(np.nextafter(p.gamma * (1.0 + d), np.inf))


def documented_row_sum_allowance(p: Problem, r_abs: float) -> float:
    """docs/TOLERANCES.md's widening of the lite-model bounds for rows that sum to 1 within ``d``:
    ``2 d r_abs / ((1 - c) (1 - gamma))``, ``r_abs`` the largest ``|reward| + noise`` a backup reads."""
    d = documented_row_sum_error(p)
    return 0.0 if d == 0.0 else 2.0 * d * r_abs / ((1.0 - documented_contraction(p)) * (1.0 - p.gamma))
