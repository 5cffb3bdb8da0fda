"""Practice mode (paper, appendix "Learning with Q-variant in Practice").

Each source is learned by interaction with its own reward: one stream of transitions
trains both ``Q*_i`` (Q-learning on ``R_i``) and ``Q^mu_i = -Q*_{-R_i}`` (Q-learning on
``-R_i``, Lemma 1), the behaviour policy alternating per episode between the epsilon-greedy
policies of the two tables. Every observed slot ``(s, a, s')`` is memorised with its count.
The estimated lite model is the union of the slots any source observed (the paper: every
transition must have been experienced by at least one source), and, as the paper assumes
for Q-M, the source reward functions are available there, so every ``R_i`` of a kept slot
is known. M-Q-M then runs on the estimates, and pruning uses a user ``delta`` (the
estimates carry no proven error).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from qmanip._deprecate import renamed
from qmanip.bounds.front import Bounds, initial_bounds, mqm_bounds, noise_shifts, reward_range, reward_range_start
from qmanip.bounds.operators import qm_start
from qmanip.bounds.pruning import Pruning, prune
from qmanip.kernels.jitcache import njit  # numba.njit with qmanip's own cache (safe for processes compiling at once)
from qmanip.kernels.sampling import after_step, cumulative, rng_states, sample_slot, uniform
from qmanip.model.combine import Linear
from qmanip.model.problem import Problem
from qmanip.solve.solvers import QVariants

__all__ = ["Estimate", "estimate", "practice_bounds", "shifted_intervals"]


@njit(cache=True)
def _learn_source(model, init_cum, settings, rng, absolute):
    """One source learned by interaction (module docstring): ``model = (next_state, cum, reward,
    terminal)``, ``settings = (gamma, power, eps_decay, eps_min, steps, horizon)``. With
    ``absolute``, the same stream also trains ``Q*_|R|`` (off-policy Q-learning on ``|R|``), which
    the nonlinear initialisation needs; otherwise that table stays 0."""
    next_state, cum, reward, terminal = model
    gamma, power, eps_decay, eps_min, steps, horizon = settings
    S, A, K = next_state.shape
    qmax = np.zeros((S, A))
    qneg = np.zeros((S, A))
    qabs = np.zeros((S, A))
    seen = np.zeros((S, A, K), dtype=np.int64)
    stream = rng.copy()
    eps = 1.0
    s = sample_slot(init_cum, uniform(stream))
    t_ep = 0
    ep = 0
    for _ in range(steps):
        if uniform(stream) < eps:
            a = int(uniform(stream) * A)
        else:
            tab = qmax if ep % 2 == 0 else qneg
            a = 0
            for b in range(1, A):
                if tab[s, b] > tab[s, a]:
                    a = b
        k = sample_slot(cum[s, a], uniform(stream))
        s2 = next_state[s, a, k]
        r = reward[s, a, k]
        seen[s, a, k] += 1
        n = 0
        for j in range(K):
            n += seen[s, a, j]
        alpha = 1.0 / n ** power  # per-pair step size 1/n^power (Robbins-Monro for 0.5 < power <= 1)
        vmax = 0.0
        vneg = 0.0
        vabs = 0.0
        if not terminal[s2]:
            vmax = qmax[s2].max()
            vneg = qneg[s2].max()
            if absolute:
                vabs = qabs[s2].max()
        qmax[s, a] += alpha * (r + gamma * vmax - qmax[s, a])
        qneg[s, a] += alpha * (-r + gamma * vneg - qneg[s, a])
        if absolute:
            qabs[s, a] += alpha * (abs(r) + gamma * vabs - qabs[s, a])
        s, t_ep, eps, ended = after_step(s2, terminal[s2], t_ep, (horizon, eps_min, eps_decay), eps, init_cum, stream)
        ep += ended
    return qmax, -qneg, qabs, seen


@dataclass(frozen=True, eq=False)
class Estimate:
    """What the sources learned: ``variants`` (estimated Q*_i, Q^mu_i, and Q*_|R_i| when the
    combination is nonlinear; zero stated error),
    ``counts`` int ``(n, S, A, K)`` of each source's transitions per slot, ``observed`` their
    ``> 0``, ``lite_model`` bool ``(S, A, K)`` (seen by some source), ``rewards``
    ``(n, S, A, K)`` on those slots (0 elsewhere), ``steps`` environment steps of all sources."""

    variants: QVariants
    counts: np.ndarray
    observed: np.ndarray
    lite_model: np.ndarray
    rewards: np.ndarray
    steps: int


def estimate(problem: Problem, steps: int = 20000, *, seed: int = 0, power: float = 0.7, eps_decay: float = 0.997,
             eps_min: float = 0.05, horizon: int | None = None) -> Estimate:
    """Learn every source for ``steps`` environment steps (see module docstring).

    Q-learning uses the per-pair step size ``1 / n(s, a)^power``. For a nonlinear combination the
    same transitions also train each ``Q*_|R_i|`` (the paper's nonlinear initialisation,
    ``UB0 = f(Q*_|R_1|, ...)``, which is approximate even with exact tables).
    """
    if steps < 1:
        raise ValueError(f"steps: expected an integer >= 1, got {steps!r}")
    horizon = problem.max_steps if horizon is None else horizon
    cum = cumulative(problem.prob)
    init_cum = cumulative(problem.initial[None])[0]
    comb = problem.combination
    absolute = not isinstance(getattr(comb, "base", comb), Linear)
    stars, mus, abss, seen = [], [], [], []
    for i in range(problem.n_sources):
        model = (problem.next_state, cum, problem.source_rewards[i], problem.terminal)
        settings = (float(problem.gamma), float(power), float(eps_decay), float(eps_min), int(steps), int(horizon))
        qs, qm_, qa, obs = _learn_source(model, init_cum, settings, rng_states([seed], stream=100 + i)[0], absolute)
        stars.append(qs)
        mus.append(qm_)
        abss.append(qa)
        seen.append(obs)
    counts = np.stack(seen)
    observed = counts > 0
    lite = observed.any(axis=0)
    rewards = np.where(lite, problem.source_rewards, 0.0)  # the reward functions, read where observed
    n = problem.n_sources
    var = QVariants(q_star=np.stack(stars), q_mu=np.stack(mus), error_star=np.zeros(n), error_mu=np.zeros(n),
                   q_abs=np.stack(abss) if absolute else None)
    return Estimate(variants=var, counts=counts, observed=observed, lite_model=lite, rewards=rewards,
                    steps=int(steps) * n)


@renamed(confidence="failure_prob")
def practice_bounds(problem: Problem, est: Estimate, delta: float = 0.01, min_visits: int = 20,
                    tol: float = 1e-10, intervals: bool = False, failure_prob: float = 0.05,
                    shift=None) -> tuple[Bounds, Pruning]:
    """M-Q-M on the estimates and pruning with ``delta``: ``(bounds, pruning)``.

    The bounds use only the memorised rewards, the estimated lite model and the estimated
    Q-variants; they are not proven sound (``sound=False``). A pair that some source tried
    fewer than ``min_visits`` times starts with wide bounds, so its untrained estimate cannot
    cause pruning (wider starts only ever prune less).

    With ``intervals=True`` the sources' pooled transition counts become probability
    intervals on the problem's lite model (the support, taken as given as in the paper's
    evaluation) that hold together with probability ``>= 1 - failure_prob``
    (:func:`~qmanip.bounds.intervals.count_intervals`: Clopper-Pearson with a union bound), and
    interval M-Q-M runs from the reward-range start (:func:`~qmanip.bounds.operators.qm_start`, over the
    rewards the intervals can reach, unseen transitions' included) without the estimated Q-variants: the bounds then hold with probability
    ``>= 1 - failure_prob``, and pruning uses ``delta = 0``.

    ``shift`` (with ``intervals=True``; an L1 distance, a number or ``(S, A)``): the target acts
    in dynamics whose rows lie within ``shift`` of the sources' true rows, on the same
    successors. Each interval then widens by ``shift / 2`` on both sides (an L1 move of ``eps``
    moves any one probability by at most ``eps / 2``), so the bounds hold for every such target
    with probability ``>= 1 - failure_prob`` (``docs/SHIFT.md``).
    """
    if shift is not None and not intervals:
        raise ValueError("shift: practice mode composes a shift with count intervals only (intervals=True, "
                         "method 'imqm-practice'); the estimated Q-variants carry no proven error to widen")
    guess = problem.replace(source_rewards=est.rewards)
    if intervals:
        from qmanip.bounds.intervals import count_intervals

        # the support (lite model) and the reward functions are given; the probabilities are not
        iv = count_intervals(problem, est.counts.sum(axis=0), failure_prob, support=problem.lite_model)
        if shift is not None:
            iv = shifted_intervals(problem, iv, shift)
        b = mqm_bounds(problem, start=_wide_start(problem, iv), intervals=iv, tol=tol)
        b = replace(b, method="imqm-practice", sound=False)
        return b, prune(problem, b, 0.0)
    ub0, lb0, _, _ = initial_bounds(guess, est.variants)
    # pairs some source barely tried: their estimates are untrained, so start them wide
    visits = est.counts.sum(axis=3).min(axis=0)
    unknown = ((visits < min_visits) | ~est.lite_model.any(axis=2)) & ~problem.terminal[:, None]
    high, low = noise_shifts(problem)
    ub0[unknown], lb0[unknown] = reward_range_start(guess.target_reward, problem.contraction, high, low,
                                                    where=problem.read_slots(est.lite_model))
    b = mqm_bounds(guess, start=(ub0, lb0), lite_model=est.lite_model, allow_unknown=True, tol=tol)
    b = replace(b, method="mqm-practice", sound=False)
    return b, prune(guess, b, delta, lite_model=est.lite_model)


def shifted_intervals(problem: Problem, iv, shift):
    """``iv`` widened to every row within ``shift`` (L1, a number or ``(S, A)``) of a row inside it,
    on the same slots: ``[lo - eps/2, hi + eps/2]`` clipped to ``[0, 1]`` where ``hi > 0``."""
    from qmanip.bounds.intervals import IntervalModel
    from qmanip.bounds.shift import shift_array

    half = 0.5 * shift_array(shift, problem.S, problem.A)[:, :, None]
    on = iv.hi > 0
    lo = np.where(on, np.maximum(iv.lo - half, 0.0), 0.0)
    hi = np.where(on, np.minimum(iv.hi + half, 1.0), 0.0)
    return IntervalModel(lo, hi, iv.miss_hi, iv.r_lo, iv.r_hi, name=f"{iv.name}, shifted").validate(problem)


def _wide_start(problem: Problem, iv) -> tuple[np.ndarray, np.ndarray]:
    """The reward-range start (:func:`~qmanip.bounds.reward_range_start`) over the rewards the
    intervals can reach, unseen transitions' ``[r_lo, r_hi]`` included."""
    lo, hi = reward_range(problem.target_reward, where=problem.read_slots(iv.hi > 0))
    high, low = noise_shifts(problem)
    u, l = qm_start(min(lo, iv.r_lo), max(hi, iv.r_hi), problem.contraction, high, low)
    shape = (problem.S, problem.A)
    return np.full(shape, u), np.full(shape, l)
