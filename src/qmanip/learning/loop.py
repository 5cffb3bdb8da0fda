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

Its parts live beside it: greedy selection in :mod:`.greedy`, the evaluation in
:mod:`.evaluation`, clipping and the SQB baseline in :mod:`.sqb`; the TD target is
:func:`td_target`. ``tests/learner_twin.py`` is the loop again in plain Python, compared with it
bit for bit.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import prange

from qmanip.kernels.jitcache import njit  # numba.njit with qmanip's own cache (safe for processes compiling at once)
from qmanip.kernels.records import read_only
from qmanip.kernels.sampling import after_step, sample_slot, uniform
from qmanip.learning.evaluation import exact_return, mc_return, tied_return
from qmanip.learning.greedy import Greedy, act_greedy, greedy
from qmanip.learning.sqb import CLIP_NONE, CLIP_SQB, CLIP_SQB_REFERENCE, CLIP_STATIC, Sqb, refresh_and_clip

# the clipping modes are part of the loop's interface (Schedule.clip_mode); they live with the clipping
__all__ = ["CLIP_NONE", "CLIP_STATIC", "CLIP_SQB", "CLIP_SQB_REFERENCE", "Mdp", "Starts", "Schedule", "batch", "starts",
           "schedule", "td_target", "run_batch"]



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


# ---- the loop --------------------------------------------------------------------------
@njit(inline="always")
def td_target(q, gr, r, s2, terminal, gamma, td_all, terminal_init):
    """Q-learning's TD target of a step that paid ``r`` and reached ``s2``: ``r + gamma max_a' Q(s2, a')``
    over the kept actions ``a'`` of ``gr`` (every action with ``td_all``: the authors' code), ``Q``
    acted on alone (GPI values never enter the target). Into a ``terminal`` ``s2`` it is ``r``, or
    with ``terminal_init`` ``r + gamma max Q(s2)``, the terminal's row keeping its start value (it is
    never updated: the authors' code)."""
    if not terminal:
        if td_all:
            return r + gamma * q[s2].max()
        return r + gamma * q[s2, greedy(q, gr, s2, False)]
    if terminal_init:
        return r + gamma * q[s2].max()
    return r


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
        policy[s] = greedy(q, gr, s, gr.use_gpi)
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
                last = mc_return(mdp, policy, q, gr, sc, eval_rng)
                computed += 1
            elif dirty:
                if sc.ties_eval:
                    last = tied_return(mdp, q, gr, sc.horizon, v0, v1)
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
            a = act_greedy(q, gr, s, policy[s], sc.ties_train, rng)
        k = sample_slot(cm[s, a], uniform(rng))
        s2 = ns[s, a, k]
        r = rw[s, a, k]
        # learn
        target = td_target(q, gr, r, s2, term[s2], gamma, sc.td_all, sc.terminal_init)
        new = q[s, a] + sc.alpha * (target - q[s, a])
        if sc.clip_mode != CLIP_NONE:
            new = refresh_and_clip((t, s, a, k), r, target - q[s, a], new, mdp, q, sqb, sc)
        if sc.ties_eval and new != q[s, a]:
            dirty = True  # the tied set may have changed
        q[s, a] = new
        ga = greedy(q, gr, s, gr.use_gpi)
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
