"""One batched epsilon-greedy tabular Q-learning loop (numba), many seeds at once.

Every seed ``b`` has its own MDP arrays (the paper draws a new MDP per run), its own
random stream (:func:`qmanip.kernels.sampling.rng_states`), and runs on its own thread slot, so a
seed's curve is the same alone or in any batch, on any number of threads. Per step:
epsilon-greedy over the kept actions, a successor drawn from the true dynamics, the TD
target's max over kept actions (or, with ``td_all``, over every action), an optional clip of
the updated value into ``[L, U]`` (static, or SQB's bounds recomputed from the empirical
model every ``refresh`` steps). A TD target into a terminal state is the reward alone, or,
with ``terminal_init``, the reward plus gamma times the max of the terminal's Q row, which no
update touches and so keeps its start value (the authors' code). Epsilon decays once per
episode; episodes end at a terminal state or, with ``train_cap``, after ``horizon`` steps.
Greedy ties go to the lowest action index, or uniformly at random among the tied kept
actions: in training with ``ties_train``, in evaluation with ``ties_eval``. Every
``eval_every`` steps the greedy policy's undiscounted return over ``horizon`` steps is
evaluated exactly by finite-horizon dynamic programming (only when the greedy policy, or with
``ties_eval`` the Q table, has changed since the last evaluation; with ``ties_eval`` the
policy that draws uniformly among tied greedy actions), or as the mean of ``mc_rollouts``
sampled episodes (the authors' protocol: 30).

The loop reads three records, built and checked by :func:`batch`, :func:`starts` and
:func:`schedule`:

- :class:`Mdp` with a leading batch axis: the MDPs, each array with a leading axis of length
  ``B`` (one MDP per seed) or 1 (one MDP for every seed: no per-seed copies of the
  ``(S, A, K)`` arrays);
- :class:`Starts`: what each method hands the loop (kept actions, initial Q, GPI values,
  clipping bounds), leading axis ``B`` or 1 likewise;
- :class:`Schedule`: the scalars (discount, learning rate, exploration, budget, evaluation).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import prange

from qmanip.kernels.jitcache import njit  # numba.njit with qmanip's own cache (safe for processes compiling at once)
from qmanip.kernels.records import read_only
from qmanip.kernels.sampling import after_step, sample_slot, uniform

__all__ = ["CLIP_NONE", "CLIP_STATIC", "CLIP_SQB", "CLIP_SQB_REFERENCE", "Mdp", "Starts", "Schedule", "Greedy", "Sqb",
           "batch", "starts", "schedule", "run_batch", "exact_return", "sqb_refresh", "sqb_reference_bounds"]

#: Clipping of the updated Q value: none; into fixed bounds (``mqm-clip``); into SQB's bounds
#: from the current estimate, recomputed at every refresh; the authors' SQB.
CLIP_NONE, CLIP_STATIC, CLIP_SQB, CLIP_SQB_REFERENCE = 0, 1, 2, 3


class Mdp(NamedTuple):
    """One MDP as the loop reads it: ``next_state, prob, cum, reward`` ``(S, A, K)``, ``terminal``,
    ``init`` and ``init_cum`` ``(S,)`` (``cum``: :func:`qmanip.kernels.sampling.cumulative`). Stacked for a
    batch (:func:`batch`), every array gains a leading axis: the number of seeds, or 1 (shared)."""

    next_state: np.ndarray
    prob: np.ndarray
    cum: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray
    init: np.ndarray
    init_cum: np.ndarray


class Starts(NamedTuple):
    """Per-seed set-ups: ``kept`` ``(B', S, A)`` kept action indices first, ``n_kept`` ``(B', S)``,
    ``q0``, ``gpi``, ``clip_lo``, ``clip_hi`` ``(B', S, A)``."""

    kept: np.ndarray
    n_kept: np.ndarray
    q0: np.ndarray
    gpi: np.ndarray
    clip_lo: np.ndarray
    clip_hi: np.ndarray


class Schedule(NamedTuple):
    """The loop's scalars. ``use_gpi``: act greedily on ``max(Q, gpi)``; ``clip_mode``: one of
    ``CLIP_*``; ``refresh``: steps between SQB refreshes (``refresh_after``: none before that
    step; ``clip_gate``: the authors' SQB clips only when the TD error exceeds it;
    ``sqb_beta``: their soft backup's inverse temperature); ``horizon``: evaluation horizon and,
    with ``train_cap``, episode cap; ``mc_rollouts``: 0 for exact evaluation, else sampled
    episodes per evaluation; ``td_all``: the TD max over every action; ``ties_train``,
    ``ties_eval``: greedy ties at random in training, in evaluation; ``terminal_init``: TD
    targets bootstrap on the terminal states' untouched Q rows."""

    gamma: float
    alpha: float
    eps_decay: float
    eps_min: float
    steps: int
    eval_every: int
    horizon: int
    mc_rollouts: int
    use_gpi: bool
    clip_mode: int
    refresh: int
    refresh_after: int
    clip_gate: float
    sqb_beta: float
    train_cap: bool
    td_all: bool
    ties_train: bool
    ties_eval: bool
    terminal_init: bool


def _stack(xs) -> np.ndarray:
    """One array with a leading batch axis (1 for a single shared entry), C-contiguous."""
    return np.ascontiguousarray(np.stack(xs)) if len(xs) > 1 else np.ascontiguousarray(xs[0][None])


def batch(next_state, prob, cum, reward, terminal, init, init_cum) -> Mdp:
    """The stacked :class:`Mdp` of a batch from per-MDP lists of arrays (one entry: shared by
    every seed), every field read-only: a stacked copy and a view of a Problem's (read-only)
    arrays then have one numba type, so :func:`run_batch` compiles once, not twice (about 20 s
    on a fresh install)."""
    b = Mdp(*read_only(*(_stack(x) for x in (next_state, prob, cum, reward, terminal, init, init_cum))))
    n, S, A, K = b.next_state.shape
    for name in ("prob", "cum", "reward"):
        if getattr(b, name).shape != (n, S, A, K) or getattr(b, name).dtype != np.float64:
            raise ValueError(f"{name}: expected float64 {(n, S, A, K)}, got {getattr(b, name).dtype} "
                             f"{getattr(b, name).shape}")
    for name, dtype in (("terminal", np.bool_), ("init", np.float64), ("init_cum", np.float64)):
        if getattr(b, name).shape != (n, S) or getattr(b, name).dtype != dtype:
            raise ValueError(f"{name}: expected {np.dtype(dtype).name} {(n, S)}, got {getattr(b, name).dtype} "
                             f"{getattr(b, name).shape}")
    return b


def starts(keep, q0, gpi, clip_lo, clip_hi) -> Starts:
    """A :class:`Starts` from per-seed lists: ``keep`` bool ``(S, A)`` masks become kept action
    indices (kept first, in index order) and their counts."""
    mask = _stack(keep)
    order = np.argsort(~mask, axis=2, kind="stable").astype(np.int64)
    st = Starts(order, mask.sum(axis=2).astype(np.int64), *(_stack(x) for x in (q0, gpi, clip_lo, clip_hi)))
    for name in ("q0", "gpi", "clip_lo", "clip_hi"):
        if getattr(st, name).shape != mask.shape:
            raise ValueError(f"{name}: expected shape {mask.shape}, got {getattr(st, name).shape}")
    return st


def schedule(*, gamma, alpha, eps_decay, eps_min, steps, eval_every, horizon, mc_rollouts=0, use_gpi=False,
             clip_mode=CLIP_NONE, refresh=100, refresh_after=0, clip_gate=None, sqb_beta=5.0, train_cap=True,
             td_all=False, ties_train=False, ties_eval=False, terminal_init=False) -> Schedule:
    """A :class:`Schedule` with every scalar cast to the type the loop reads (``clip_gate``
    None: no gate)."""
    return Schedule(float(gamma), float(alpha), float(eps_decay), float(eps_min), int(steps), int(eval_every),
                    int(horizon), int(mc_rollouts), bool(use_gpi), int(clip_mode), int(refresh), int(refresh_after),
                    -np.inf if clip_gate is None else float(clip_gate), float(sqb_beta), bool(train_cap),
                    bool(td_all), bool(ties_train), bool(ties_eval), bool(terminal_init))


# ---- helpers ---------------------------------------------------------------------------
class Greedy(NamedTuple):
    """How one seed reads its greedy actions: ``kept`` ``(S, A)`` kept action indices first,
    ``n_kept`` ``(S,)``, and ``gpi`` ``(S, A)`` values acted on beside Q when ``use_gpi``."""

    kept: np.ndarray
    n_kept: np.ndarray
    gpi: np.ndarray
    use_gpi: bool


class Sqb(NamedTuple):
    """One seed's clipping state: the bounds ``lo``, ``hi`` ``(S, A)`` updates are clipped into, and
    SQB's empirical model, transition ``counts`` ``(S, A, K)`` and the last reward of each pair
    ``rewards`` ``(S, A)`` (``(1, 1, 1)`` and ``(1, 1)`` when unused)."""

    counts: np.ndarray
    rewards: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


@njit(inline="always")
def _value(q, gr, s, a, use_gpi):
    return max(q[s, a], gr.gpi[s, a]) if use_gpi else q[s, a]


@njit(inline="always")
def _greedy(q, gr, s, use_gpi):
    """The kept action of largest ``q`` (or ``max(q, gpi)``) at ``s``, the first on ties."""
    kept = gr.kept[s]
    best = kept[0]
    bv = _value(q, gr, s, best, use_gpi)
    for i in range(1, gr.n_kept[s]):
        a = kept[i]
        v = _value(q, gr, s, a, use_gpi)
        if v > bv:
            bv = v
            best = a
    return best


@njit(inline="always")
def _greedy_random(q, gr, s, rng):
    """:func:`_greedy` with ties broken uniformly at random (draws only on a tie)."""
    use = gr.use_gpi
    best = _greedy(q, gr, s, use)
    bv = _value(q, gr, s, best, use)
    kept = gr.kept[s]
    ties = 0
    for i in range(gr.n_kept[s]):
        if _value(q, gr, s, kept[i], use) == bv:
            ties += 1
    if ties == 1:
        return best
    pick = int(uniform(rng) * ties)
    for i in range(gr.n_kept[s]):
        a = kept[i]
        if _value(q, gr, s, a, use) == bv:
            if pick == 0:
                return a
            pick -= 1
    return best


@njit(inline="always")
def _act_greedy(q, gr, s, policy_s, random_ties, rng):
    """The greedy action: the cached ``policy_s``, or a fresh draw among ties."""
    if random_ties:
        return _greedy_random(q, gr, s, rng)
    return policy_s


@njit(cache=True)
def exact_return(mdp, policy, horizon, v0, v1):
    """Undiscounted expected return of ``policy`` ``(S,)`` over ``horizon`` steps from ``mdp.init``
    (finite-horizon DP); ``v0``, ``v1`` ``(S,)`` are work tables."""
    S = mdp.next_state.shape[0]
    acts = np.empty((S, 1), dtype=np.int64)
    n = np.ones(S, dtype=np.int64)
    for s in range(S):
        acts[s, 0] = policy[s]
    return _mixed_return(mdp, acts, n, horizon, v0, v1)


@njit(cache=True)
def _tied_return(mdp, q, gr, horizon, v0, v1):
    """Undiscounted expected return over ``horizon`` steps of the greedy policy that draws
    uniformly among the kept actions tied at the greedy value (DP)."""
    S, A = q.shape
    acts = np.empty((S, A), dtype=np.int64)
    n = np.zeros(S, dtype=np.int64)
    for s in range(S):
        bv = _value(q, gr, s, _greedy(q, gr, s, gr.use_gpi), gr.use_gpi)
        for i in range(gr.n_kept[s]):
            a = gr.kept[s, i]
            if _value(q, gr, s, a, gr.use_gpi) == bv:
                acts[s, n[s]] = a
                n[s] += 1
    return _mixed_return(mdp, acts, n, horizon, v0, v1)


@njit(cache=True)
def _mixed_return(mdp, acts, n, horizon, v0, v1):
    """Undiscounted expected return over ``horizon`` steps of the policy that takes each of the
    ``n[s]`` actions ``acts[s, :n[s]]`` with probability ``1 / n[s]`` (DP)."""
    S = mdp.next_state.shape[0]
    K = mdp.next_state.shape[2]
    m = acts.shape[1]
    # the policy's rows, gathered once: (S, m K) successor, weighted probability and reward
    js = np.zeros((S, m * K), dtype=np.int64)
    ps = np.zeros((S, m * K))
    rs = np.zeros((S, m * K))
    for s in range(S):
        v0[s] = 0.0
        if mdp.terminal[s]:
            continue
        w = 1.0 / n[s]
        for i in range(n[s]):
            a = acts[s, i]
            for k in range(K):
                p = w * mdp.prob[s, a, k]
                js[s, i * K + k] = mdp.next_state[s, a, k]
                ps[s, i * K + k] = p
                rs[s, i * K + k] = p * mdp.reward[s, a, k]
    for _ in range(horizon):
        for s in range(S):
            if mdp.terminal[s]:
                v1[s] = 0.0
                continue
            acc = 0.0
            for c in range(n[s] * K):
                p = ps[s, c]
                if p != 0.0:
                    acc += rs[s, c] + p * v0[js[s, c]]
            v1[s] = acc
        for s in range(S):
            v0[s] = v1[s]
    total = 0.0
    for s in range(S):
        total += mdp.init[s] * v0[s]
    return total


@njit(cache=True)
def _mc_return(mdp, policy, q, gr, sc, rng):
    """Mean undiscounted return of ``sc.mc_rollouts`` greedy episodes of at most ``sc.horizon`` steps
    (ties at random with ``sc.ties_eval``), drawn from the evaluation stream ``rng``."""
    total = 0.0
    rollouts = sc.mc_rollouts
    for _ in range(rollouts):
        s = sample_slot(mdp.init_cum, uniform(rng))
        ret = 0.0
        for _t in range(sc.horizon):
            a = _act_greedy(q, gr, s, policy[s], sc.ties_eval, rng)
            k = sample_slot(mdp.cum[s, a], uniform(rng))
            ret += mdp.reward[s, a, k]
            s = mdp.next_state[s, a, k]
            if mdp.terminal[s]:
                break
        total += ret
    return total / rollouts


@njit(cache=True)
def sqb_refresh(mdp, sqb, q, gamma):
    """SQB's bounds (Adamczyk et al. 2024, hard-max case) from the Bellman residual of ``q``
    on the empirical model ``counts`` ``(S, A, K)`` (transition counts, or true probabilities),
    in place: the previous bounds are replaced, never intersected.

    The empirical model is completed so that it is an MDP: a pair never tried keeps residual
    0 (any model whose reward makes its backup equal ``q`` there), as does a terminal state.
    With ``T q`` the backup and ``delta = T q - q`` over all pairs, every ``Q*`` of that model
    satisfies ``T q + gamma min(delta) / (1 - gamma) <= Q* <= T q + gamma max(delta) / (1 - gamma)``;
    tried pairs get these bounds, the others ``(-inf, inf)`` (in ``sqb.lo``, ``sqb.hi``).
    """
    next_state, reward, terminal, counts, lo, hi = mdp.next_state, mdp.reward, mdp.terminal, sqb.counts, sqb.lo, sqb.hi
    S, A, K = next_state.shape
    dmin = 0.0
    dmax = 0.0
    backup = np.full((S, A), np.nan)
    for s in range(S):
        if terminal[s]:
            continue
        for a in range(A):
            n = 0.0
            for k in range(K):
                n += counts[s, a, k]
            if n == 0:
                continue
            acc = 0.0
            for k in range(K):
                c = counts[s, a, k]
                if c != 0.0:
                    j = next_state[s, a, k]
                    v = 0.0
                    if not terminal[j]:
                        v = q[j, 0]
                        for b in range(1, A):
                            if q[j, b] > v:
                                v = q[j, b]
                    acc += c * (reward[s, a, k] + gamma * v)
            t = acc / n
            backup[s, a] = t
            d = t - q[s, a]
            if d < dmin:
                dmin = d
            if d > dmax:
                dmax = d
    for s in range(S):
        for a in range(A):
            t = backup[s, a]
            if t == t:  # tried
                lo[s, a] = t + gamma * dmin / (1.0 - gamma)
                hi[s, a] = t + gamma * dmax / (1.0 - gamma)
            else:
                lo[s, a] = -np.inf
                hi[s, a] = np.inf


@njit(cache=True)
def sqb_reference_bounds(mdp, sqb, q, gamma, beta):
    """The authors' SQB bounds, in place (replaced at every call), as their code computes them.

    ``rtab`` ``(S, A)``: the last reward seen on each pair (0 if never tried); ``counts``
    ``(S, A, K)``. With ``pi`` the softmax of ``beta q`` and ``qc = q - (max q + min q) / 2``, their
    soft backup reads ``Qj(s', a') = log(pi(a'|s') sum_{s,a} P(s'|s,a) exp(beta qc(s,a)) + 1e-12) / beta``
    (the successor's index where the textbook backup has the predecessor's); then
    ``delta = rtab + gamma Qj - q`` (0 at terminal states), ``L = q + delta + gamma min(delta) / (1 - gamma)``
    and ``U = q + delta + gamma max(delta) / (1 - gamma)``, clipped to ``[min rtab, max rtab] / (1 - gamma)``
    (``rtab`` is ``sqb.rewards``, ``counts`` ``sqb.counts``; the bounds go into ``sqb.lo``, ``sqb.hi``).
    """
    next_state, terminal, counts, rtab, lo, hi = mdp.next_state, mdp.terminal, sqb.counts, sqb.rewards, sqb.lo, sqb.hi
    S, A, K = next_state.shape
    qmax = q.max()
    qmin = q.min()
    base = 0.5 * (qmax + qmin)
    into = np.zeros(S)
    for s in range(S):
        for a in range(A):
            n = 0.0
            for k in range(K):
                n += counts[s, a, k]
            if n == 0.0:
                continue
            w = np.exp(beta * (q[s, a] - base)) / n
            for k in range(K):
                c = counts[s, a, k]
                if c != 0.0:
                    into[next_state[s, a, k]] += c * w
    delta = np.zeros((S, A))
    for s in range(S):
        if terminal[s]:
            continue
        m = q[s].max()
        z = 0.0
        for a in range(A):
            z += np.exp(beta * (q[s, a] - m))
        for a in range(A):
            pi = np.exp(beta * (q[s, a] - m)) / z
            qj = np.log(pi * into[s] + 1e-12) / beta
            delta[s, a] = rtab[s, a] + gamma * qj - q[s, a]
    dmin = delta.min()
    dmax = delta.max()
    rlo = rtab.min() / (1.0 - gamma)
    rhi = rtab.max() / (1.0 - gamma)
    for s in range(S):
        for a in range(A):
            lo[s, a] = max(q[s, a] + delta[s, a] + gamma * dmin / (1.0 - gamma), rlo)
            hi[s, a] = min(q[s, a] + delta[s, a] + gamma * dmax / (1.0 - gamma), rhi)


# ---- the loop --------------------------------------------------------------------------
@njit(cache=True)
def _refresh_and_clip(step, r, td, new, mdp, q, sqb, sc):
    """SQB's bookkeeping for one update ``step = (t, s, a, k)`` (model counts, refreshes) and the
    clipped value."""
    t, s, a, k = step
    lo, hi = sqb.lo, sqb.hi
    if sc.clip_mode == CLIP_SQB or sc.clip_mode == CLIP_SQB_REFERENCE:
        sqb.counts[s, a, k] += 1.0
        sqb.rewards[s, a] = r
        if (t + 1) % sc.refresh == 0 and t + 1 > sc.refresh_after:
            if sc.clip_mode == CLIP_SQB:
                sqb_refresh(mdp, sqb, q, sc.gamma)
            else:
                sqb_reference_bounds(mdp, sqb, q, sc.gamma, sc.sqb_beta)
    if sc.clip_mode == CLIP_SQB_REFERENCE and not (lo[s, a] > -np.inf and hi[s, a] < np.inf and td > sc.clip_gate):
        return new
    if new < lo[s, a]:
        new = lo[s, a]
    if new > hi[s, a]:
        new = hi[s, a]
    return new


@njit(cache=True)
def _run_seed(mdp, gr, q, sqb, sc, rng, eval_rng, curve):
    """One seed's training run: updates ``q`` (and ``sqb``) in place, writes the evaluations into
    ``curve``; returns ``(episodes, evaluations computed)``."""
    S, A, K = mdp.next_state.shape
    ns = mdp.next_state
    cm = mdp.cum
    rw = mdp.reward
    term = mdp.terminal
    gamma = sc.gamma
    if not sc.terminal_init:
        for s in range(S):
            if term[s]:
                for a in range(A):
                    q[s, a] = 0.0
    policy = np.empty(S, dtype=np.int64)
    for s in range(S):
        policy[s] = _greedy(q, gr, s, gr.use_gpi)
    v0 = np.empty(S)
    v1 = np.empty(S)
    last = 0.0
    dirty = True
    computed = 0
    eps = 1.0
    cap = sc.horizon if sc.train_cap else 0
    s = sample_slot(mdp.init_cum, uniform(rng))
    t_ep = 0
    n_ep = 0
    e = 0
    for t in range(sc.steps + 1):
        if t % sc.eval_every == 0:
            if sc.mc_rollouts > 0:
                last = _mc_return(mdp, policy, q, gr, sc, eval_rng)
                computed += 1
            elif dirty:
                if sc.ties_eval:
                    last = _tied_return(mdp, q, gr, sc.horizon, v0, v1)
                else:
                    last = exact_return(mdp, policy, sc.horizon, v0, v1)
                computed += 1
                dirty = False
            curve[e] = last
            e += 1
        if t == sc.steps:
            break
        # act
        if uniform(rng) < eps:
            a = gr.kept[s, int(uniform(rng) * gr.n_kept[s])]
        else:
            a = _act_greedy(q, gr, s, policy[s], sc.ties_train, rng)
        k = sample_slot(cm[s, a], uniform(rng))
        s2 = ns[s, a, k]
        r = rw[s, a, k]
        # learn
        target = r
        if not term[s2]:
            if sc.td_all:
                target += gamma * q[s2].max()
            else:
                target += gamma * q[s2, _greedy(q, gr, s2, False)]
        elif sc.terminal_init:  # the terminal's row keeps its start value (never updated)
            target += gamma * q[s2].max()
        new = q[s, a] + sc.alpha * (target - q[s, a])
        if sc.clip_mode != CLIP_NONE:
            new = _refresh_and_clip((t, s, a, k), r, target - q[s, a], new, mdp, q, sqb, sc)
        if sc.ties_eval and new != q[s, a]:
            dirty = True  # the tied set may have changed
        q[s, a] = new
        ga = _greedy(q, gr, s, gr.use_gpi)
        if ga != policy[s]:
            policy[s] = ga
            dirty = True
        s, t_ep, eps, ended = after_step(s2, term[s2], t_ep, (cap, sc.eps_min, sc.eps_decay), eps, mdp.init_cum, rng)
        n_ep += ended
    return n_ep, computed


@njit(parallel=True, cache=True)
def run_batch(bt, su, sc, rng, eval_rng):
    """Run ``B = rng.shape[0]`` seeds of the stacked :class:`Mdp` ``bt`` from :class:`Starts` ``su`` with
    :class:`Schedule` ``sc``; ``rng``, ``eval_rng`` ``(B, 4)`` uint64 (learning and evaluation
    streams). Returns ``(curves (B, E), q (B, S, A), episodes (B,), evaluations_computed (B,))``
    with evaluations at steps ``0, eval_every, 2 eval_every, ... <= steps``.
    """
    B = rng.shape[0]
    S, A, K = bt.next_state.shape[1:]
    curves = np.zeros((B, sc.steps // sc.eval_every + 1))
    q_out = np.empty((B, S, A))
    episodes = np.zeros(B, dtype=np.int64)
    computed = np.zeros(B, dtype=np.int64)
    for b in prange(B):
        m = np.int64(b) if bt.next_state.shape[0] > 1 else np.int64(0)   # the MDP of seed b
        u = np.int64(b) if su.kept.shape[0] > 1 else np.int64(0)         # its set-up
        mdp = Mdp(bt.next_state[m], bt.prob[m], bt.cum[m], bt.reward[m], bt.terminal[m], bt.init[m],
                  bt.init_cum[m])
        q = su.q0[u].copy()
        gr = Greedy(su.kept[u], su.n_kept[u], su.gpi[u], sc.use_gpi)
        sqb = sc.clip_mode == CLIP_SQB or sc.clip_mode == CLIP_SQB_REFERENCE
        model = Sqb(np.zeros((S, A, K) if sqb else (1, 1, 1)), np.zeros((S, A) if sqb else (1, 1)),
                    su.clip_lo[u].copy(), su.clip_hi[u].copy())
        n_ep, n_eval = _run_seed(mdp, gr, q, model, sc, rng[b].copy(), eval_rng[b].copy(), curves[b])
        q_out[b] = q
        episodes[b] = n_ep
        computed[b] = n_eval
    return curves, q_out, episodes, computed
