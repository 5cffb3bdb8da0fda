"""Transfer across a change of dynamics: M-Q-M starts widened by a proven simulation-lemma bound.

Beyond the paper (its future work: "handling different domain dynamics"). The sources' Q-variants
come from dynamics ``P_s`` (a source :class:`Problem`); the target acts in ``P_t``, of which the
bounds read only the one-step reachability (the target's lite model) and a *shift*
``eps(s, a) >= ||P_t(.|s,a) - P_s(.|s,a)||_1``, the L1 distance of the distributions of outcomes
(next state with its source rewards; the next-state distance when rewards depend on
``(s, a, s')`` only). The proof is in ``docs/SHIFT.md``; in short, for
each source variant ``X`` (``Q*`` or ``Q^mu`` of ``R_i``) ``|X under P_t - X under P_s| <= D``,
``D`` the least fixed point of

    D(s,a) = e(s,a) + gamma max_{s' in supp_t(s,a)} W(s'),
    W(s')  = max_a' D(s',a') (s' live in the target), |V_s(s')| (terminal in the target only),
             0 (terminal in both),
    e(s,a) = min( eps(s,a)/2 span_U g,  max(max_t g - X_s(s,a), X_s(s,a) - min_t g) ),

with ``g = R_i + gamma V_s(s')`` per outcome (``V_s`` the variant's own value, 0 at the source's
terminals), ``span_U`` over both problems' outcomes of ``(s, a)`` and ``max_t``/``min_t`` over the
target's (the variants' own errors add small terms). The second term needs no ``eps``: it is what the target's support alone
proves, so a large shift gives a start no worse than that. With one global ``eps`` and rewards
that depend on ``(s, a)`` only, ``D <= gamma eps span(V_s) / (2 (1 - gamma))``.

:func:`dynamics_shift` measures ``eps(s, a)`` from two known models; :func:`variant_widening`
computes ``D`` for every source variant; :func:`qmanip.mqm_bounds` (``shift=``,
``source_problem=``) widens its start with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qmanip import kernels
from qmanip.errors import ProblemError
from qmanip.model.problem import Problem
from qmanip.solve.solvers import DEFAULT_TOL, QVariants, rounding_allowance

__all__ = ["dynamics_shift", "check_pair", "shift_array", "variant_widening", "perturbed", "SHIFT_MAX", "SUPPORTS",
           "check_support", "unlisted_rewards", "unlisted_intervals", "BallModel", "ball_model", "SWEEPS",
           "check_sweep"]

#: The L1 distance of two distributions is at most 2; a larger shift says nothing more.
SHIFT_MAX = 2.0

#: The successors a target may use under a stated shift (``mqm_bounds(p, shift=EPS, support=)``):
#: ``"listed"``, the problem's lite model (``lite_model=`` widens it to any superset of the slots,
#: listing a possible successor as a slot of probability 0); ``"any"``, every state, a transition
#: the problem does not list paying each source within the range that source pays on the slots
#: the problem lists, 0 included (:func:`unlisted_rewards`).
SUPPORTS = ("listed", "any")


#: How M-Q-M sweeps a shifted target: ``"support"``, the lite-model backup (the target's
#: successors only, no probabilities); ``"ball"``, the L1-ball backup around the sources' rows
#: (every target row within the shift of them), which reads the sources' probabilities, never the
#: target's, and proves far more on stochastic maps.
SWEEPS = ("support", "ball")


def check_sweep(sweep) -> str:
    """``sweep`` if it is one of :data:`SWEEPS` (``ValueError`` naming it otherwise)."""
    if sweep not in SWEEPS:
        raise ValueError(f"sweep: expected one of {', '.join(map(repr, SWEEPS))}, got {sweep!r}")
    return sweep


def check_support(support) -> str:
    """``support`` if it is one of :data:`SUPPORTS` (``ValueError`` naming it otherwise)."""
    if support not in SUPPORTS:
        raise ValueError(f"support: expected one of {', '.join(map(repr, SUPPORTS))}, got {support!r}")
    return support


@dataclass(frozen=True, eq=False)
class BallModel:
    """Every target row within L1 ``radius`` ``(S, A)`` of the centre rows ``prob`` ``(S, A, K)``
    over the slots ``next_state`` (their target rewards ``reward``), moving mass only among the
    slots ``reach`` (bool ``(S, A, K)``) or, where ``unseen``, also to states the slots do not list,
    a transition there paying a target reward in ``[r_lo, r_hi]``. A centre row's missing mass (a
    row of the sources' model that is terminal where the target's is live) may go anywhere on the
    support. M-Q-M runs on it with the L1-ball backup (:mod:`qmanip.kernels.ball`)."""

    next_state: np.ndarray
    prob: np.ndarray
    reach: np.ndarray
    radius: np.ndarray
    unseen: np.ndarray
    reward: np.ndarray
    r_lo: float = 0.0
    r_hi: float = 0.0
    stage = "L1-ball"

    @property
    def K(self) -> int:
        return self.next_state.shape[2]

    def arrays(self, problem: Problem):
        """The kernel record of this model (``problem`` gives the terminal states)."""
        return kernels.ball_arrays(self.next_state, self.prob, self.reach, self.radius, self.unseen, self.reward,
                                   problem.terminal)


def ball_model(problem: Problem, eps: np.ndarray, lite: np.ndarray, support: str,
               source: Problem | None = None) -> BallModel:
    """The :class:`BallModel` of ``mqm_bounds(problem, shift=eps, support=, sweep="ball")``: the
    sources' model's live rows as the centres (``problem``'s own with ``shift=`` alone, where
    ``lite`` is the listed support and ``support="any"`` allows unseen states, their rewards as
    :func:`unlisted_rewards`), each pair's radius ``eps``. With ``source`` (the target
    ``problem`` given, ``eps`` measured between the two), the slots are both models' side by side:
    the target's (its support ``lite``) and the source's, each with its own target reward, the
    centre the source's row; every target row within ``eps`` of it lies on those slots."""
    live = ~problem.terminal
    if source is None:
        # the centre rows' own slots stay in the support whatever lite says: a target near a row can
        # keep mass where the row has it
        reach = problem.read_slots(lite) | problem.read_slots()
        prob = np.where(live[:, None, None] & reach, problem.prob, 0.0)
        next_state, reward = problem.next_state, problem.target_reward
    else:
        src_live = source.read_slots() & live[:, None, None]
        reach = np.concatenate([problem.read_slots(lite), src_live], axis=2)
        prob = np.concatenate([np.zeros(problem.next_state.shape), np.where(src_live, source.prob, 0.0)], axis=2)
        next_state = np.concatenate([problem.next_state, source.next_state.astype(problem.next_state.dtype)], axis=2)
        reward = np.concatenate([problem.target_reward, problem.combination(source.source_rewards)], axis=2)
    radius = np.where(live[:, None], eps, 0.0)
    unseen = np.zeros((problem.S, problem.A), bool)
    r_lo = r_hi = 0.0
    if support == "any":
        unseen[live] = True
        _, _, r_lo, r_hi = unlisted_rewards(problem, lite)
    c = np.ascontiguousarray
    return BallModel(c(next_state), c(prob), c(reach), c(radius), unseen, c(reward, dtype=np.float64), r_lo, r_hi)


def unlisted_rewards(problem: Problem, lite: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """What a transition ``problem`` does not list may pay under ``support="any"``: each source
    ``i`` within ``[lo_i, hi_i]``, its range over ``lite``'s read slots with 0 included, so the
    (noise-free) linear target within ``[sum_i min(w_i lo_i, w_i hi_i), sum_i max(w_i lo_i, w_i hi_i)]``.
    Returns ``(lo (n,), hi (n,), target_lo, target_hi)``."""
    from qmanip.bounds.start import noise_free

    live = problem.read_slots(lite)
    lo = np.array([float(r.min(where=live, initial=0.0)) for r in problem.source_rewards])
    hi = np.array([float(r.max(where=live, initial=0.0)) for r in problem.source_rewards])
    w = np.asarray(noise_free(problem).weights, dtype=np.float64)
    t_lo = float(np.minimum(w * lo, w * hi).sum())
    t_hi = float(np.maximum(w * lo, w * hi).sum())
    return lo, hi, t_lo, t_hi


def unlisted_intervals(problem: Problem, eps: np.ndarray, lite: np.ndarray):
    """The interval model of every target within ``eps`` (L1, ``(S, A)``) of ``problem``'s rows
    that may move mass to states ``problem`` does not list: each listed slot of ``lite`` anywhere in
    ``[0, 1]``, and at most ``eps / 2`` of the mass (what an L1 move of ``eps`` takes off the listed
    successors) on unlisted ones, whose target reward lies in :func:`unlisted_rewards`' range."""
    from qmanip.bounds.intervals import IntervalModel

    _, _, r_lo, r_hi = unlisted_rewards(problem, lite)
    miss = np.minimum(0.5 * eps, 1.0)
    miss[problem.terminal] = 0.0
    return IntervalModel(np.zeros(lite.shape), lite.astype(np.float64), np.ascontiguousarray(miss), r_lo, r_hi,
                         name="listed or unlisted").validate(problem)


def check_pair(source: Problem, target: Problem) -> None:
    """Refuse a source problem that does not fit the target: the same states, actions, number
    of source rewards and discount (the next-state slots ``K`` may differ)."""
    for name, s, t in (("S (states)", source.S, target.S), ("A (actions)", source.A, target.A),
                       ("n_sources", source.n_sources, target.n_sources), ("gamma", source.gamma, target.gamma)):
        if s != t:
            raise ProblemError(f"source_problem: {name} is {s!r}, the target's is {t!r}; a dynamics shift needs "
                               f"the same states, actions, source rewards and discount")


def shift_array(shift, S: int, A: int) -> np.ndarray:
    """``shift`` (a number or an ``(S, A)`` array of L1 distances) as float64 ``(S, A)``, clipped to
    :data:`SHIFT_MAX`; a negative, non-finite or misshapen shift is refused."""
    eps = np.asarray(shift, dtype=np.float64)
    if eps.shape not in ((), (S, A)):
        raise ValueError(f"shift: expected a number or an array of shape (S, A) = {(S, A)}, got shape {eps.shape}")
    if not np.isfinite(eps).all() or (eps < 0).any():
        bad = eps if eps.ndim == 0 else eps[~(np.isfinite(eps) & (eps >= 0))][0]
        raise ValueError(f"shift: expected L1 distances >= 0 (finite), got {float(bad)!r}")
    return np.minimum(np.broadcast_to(eps, (S, A)), SHIFT_MAX)


def _outcomes(p: Problem, live: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ``live`` slots of ``p`` as outcome rows ``(pair, next state, R_1, ..., R_n)`` float64
    ``(m, n + 2)`` (exact: indices below 2^53), and their flat slot indices."""
    idx = np.flatnonzero(live)
    rows = np.empty((idx.size, p.n_sources + 2))
    rows[:, 0] = idx // p.K
    rows[:, 1] = p.next_state.ravel()[idx]
    rows[:, 2:] = p.source_rewards.reshape(p.n_sources, -1)[:, idx].T
    return rows, idx


def dynamics_shift(source: Problem, target: Problem) -> np.ndarray:
    """``eps(s, a)``, float64 ``(S, A)``: the L1 distance of the two models' distributions of
    outcomes of ``(s, a)``, an outcome being a next state with its source rewards (so the
    next-state distance ``||P_t(.|s,a) - P_s(.|s,a)||_1`` when the rewards depend on ``(s, a, s')``
    only; repeated slots and different ``K`` are merged). 0 at the target's terminal states (never
    read); :data:`SHIFT_MAX` where only the source is terminal."""
    check_pair(source, target)
    S, A = target.S, target.A
    rt, it = _outcomes(target, target.read_slots())
    rs, is_ = _outcomes(source, source.read_slots())
    rows = np.concatenate([rt, rs])
    w = np.concatenate([target.prob.ravel()[it], -source.prob.ravel()[is_]])
    eps = np.zeros(S * A)
    if rows.size:
        order = np.lexsort(rows.T[::-1])
        rows, w = rows[order], w[order]
        starts = np.flatnonzero(np.r_[True, (rows[1:] != rows[:-1]).any(axis=1)])
        diff = np.abs(np.add.reduceat(w, starts))
        np.add.at(eps, rows[starts, 0].astype(np.int64), diff)
    eps = eps.reshape(S, A)
    eps[source.terminal & ~target.terminal] = SHIFT_MAX
    eps[target.terminal] = 0.0
    return np.minimum(eps, SHIFT_MAX)


def _abs_extreme(*extremes: np.ndarray) -> np.ndarray:
    """The largest finite ``|x|`` of the given ``(S, A)`` extremes, per pair (``+-inf`` marks a pair
    with no slot in that model and is skipped; 0 when none is finite)."""
    out = np.zeros(extremes[0].shape)
    for x in extremes:
        np.maximum(out, np.where(np.isfinite(x), np.abs(x), 0.0), out=out)
    return out


def _masked_extremes(g: np.ndarray, live: np.ndarray):
    return g.max(axis=2, where=live, initial=-np.inf), g.min(axis=2, where=live, initial=np.inf)


def _least_fixed_point(target: Problem, live_t: np.ndarray, reward: np.ndarray, tol: float) -> np.ndarray:
    """An upper bound of the least ``D >= 0`` with ``D(s,a) = max_k [reward(s,a,k) + c max_a' D(s'_k, a')]``
    over ``live_t`` (0 at the target's terminals; ``c`` the target's :attr:`~qmanip.Problem.contraction`,
    which bounds gamma times a row's mass): M-Q-M's upper backup iterated from
    ``max(reward) / (1 - c)``, which every iterate stays above the fixed point from."""
    g = target.contraction  # the discounted mass of a target row: gamma when the rows sum to 1
    top = float(reward.max(where=live_t, initial=0.0))
    ub0 = np.full((target.S, target.A), top / (1 - g))
    ub0[target.terminal] = 0.0
    model = kernels.lite_model(target.next_state, np.ascontiguousarray(live_t), reward, target.terminal)
    params = kernels.BoundParams(g, 0.0, 0.0, True)
    S, A, K = target.next_state.shape
    d, _, _, _ = kernels.bound_iterate(model, params, ub0, np.zeros_like(ub0), float(tol), 1_000_000,
                                        kernels.chunks_for(S, A, K), np.zeros(0))
    d = np.maximum(d, 0.0) + rounding_allowance(top / (1 - g), 2, g)
    d[target.terminal] = 0.0
    return d


def variant_widening(target: Problem, variants: QVariants, shift, source: Problem | None = None, *,
                     lite_model: np.ndarray | None = None, tol: float = DEFAULT_TOL,
                     support: str = "listed") -> tuple[np.ndarray, np.ndarray]:
    """``(D_star, D_mu)``, each ``(n, S, A)``: proven bounds of how far each source's ``Q*`` and
    ``Q^mu`` under any target dynamics with the target's support (``lite_model``, default the
    target's ``prob > 0``) and within ``shift`` (L1, a number or ``(S, A)``) of ``source``'s
    dynamics lie from ``variants`` (solved on ``source``; default ``target`` itself, that is, the
    target's file gives the sources' model and its support), the variants' own errors included.
    The sources' values are 0 at the sources' terminal states; where ``variants`` hold something
    else there, ``D`` covers the distance from what they hold.

    ``support="any"``: the target may also move mass to states it does not list, a transition
    there paying source ``i`` a reward within ``R_i``'s range over the listed slots (and the
    target's terminal states are ``target``'s): every outcome value then lies within
    ``[lo_i + gamma min(V, 0), hi_i + gamma max(V, 0)]`` (:func:`unlisted_rewards`), and ``D = e + c max e / (1 - c)``
    (the fixed point with every state a successor; ``docs/SHIFT.md``).
    """
    check_support(support)
    source = target if source is None else source
    check_pair(source, target)
    n, S, A = target.n_sources, target.S, target.A
    for name in ("q_star", "q_mu"):
        if getattr(variants, name).shape != (n, S, A):
            raise ValueError(f"variants.{name}: expected shape {(n, S, A)}, got {getattr(variants, name).shape}")
    eps = shift_array(shift, S, A)
    g = target.gamma
    rows = target.row_sum_error + source.row_sum_error
    lite = target.lite_model if lite_model is None else lite_model
    live_t = target.read_slots(lite)
    live_s = source.read_slots()
    t_only = target.terminal & ~source.terminal
    into_t = target.terminal[target.next_state]  # (S, A, K_t): successor terminal in the target
    if support == "any":
        r_lo, r_hi, _, _ = unlisted_rewards(target, lite)
    out = []
    for q_all, err_all, pick in ((variants.q_star, variants.error_star, np.max),
                                 (variants.q_mu, variants.error_mu, np.min)):
        d_all = np.empty((n, S, A))
        for i in range(n):
            q = np.where(source.terminal[:, None], 0.0, q_all[i])
            v = pick(q, axis=1)
            eta = float(err_all[i])
            gt = target.source_rewards[i] + g * v[target.next_state]
            gs = source.source_rewards[i] + g * v[source.next_state]
            t_hi, t_lo = _masked_extremes(gt, live_t)
            s_hi, s_lo = _masked_extremes(gs, live_s)
            if support == "any":  # an unlisted successor: any state, a reward in the listed range
                far_hi = float(r_hi[i]) + g * max(float(v.max(initial=0.0)), 0.0)
                far_lo = float(r_lo[i]) + g * min(float(v.min(initial=0.0)), 0.0)
                t_hi, t_lo = np.maximum(t_hi, far_hi), np.minimum(t_lo, far_lo)
            # the variants' error eta moves q and V by at most eta: hence the eta terms
            support_only = np.maximum(t_hi - q, q - t_lo) + (1 + g) * eta
            span = np.maximum(t_hi, s_hi) - np.minimum(t_lo, s_lo)
            with np.errstate(invalid="ignore"):
                near = eps * (0.5 * span + g * eta)
            near[source.terminal[:, None] | ~live_s.any(axis=2)] = np.inf  # no source row to compare with
            e = np.minimum(near, support_only)
            if rows:  # rows that sum to 1 only within d move E g by up to d max |g| (docs/SHIFT.md)
                e += rows * (_abs_extreme(t_hi, t_lo, s_hi, s_lo) + g * eta)
            e[target.terminal] = 0.0
            boundary = np.where(t_only, np.abs(v) + eta, 0.0)
            if support == "any":  # every state a successor: D = e + c M, M = max D = max e / (1 - c)
                c = target.contraction
                top = float(e.max(initial=0.0))
                d_all[i] = e + c * top / (1 - c) + rounding_allowance(top / (1 - c), 3, c)
                d_all[i][target.terminal] = 0.0
            else:
                reward = e[:, :, None] + g * np.where(into_t, boundary[target.next_state], 0.0)
                d_all[i] = _least_fixed_point(target, live_t, np.ascontiguousarray(reward), tol)
            # D is the distance from the variant read as 0 at the sources' terminal rows; where the
            # supplied tables hold something else there, that distance grows by what they hold
            d_all[i] += np.where(source.terminal[:, None] & ~target.terminal[:, None], np.abs(q_all[i]), 0.0)
        out.append(d_all)
    return out[0], out[1]


def perturbed(problem: Problem, shift: float, rng: np.random.Generator | int, toward: Problem | None = None) -> Problem:
    """A target for transfer experiments: each live pair's distribution moved by at most ``shift``
    (L1) towards a random one over ``toward``'s successors of that pair (default ``problem``'s):
    ``(1 - shift/2) P + shift/2 Q``, ``Q`` Dirichlet(1) on those slots. Both slot sets are kept side
    by side (``K + K_toward`` slots, each with its own rewards), so the support may grow; terminals,
    start, discount and combination are ``problem``'s. ``toward`` (the same states, actions, sources
    and discount; a domain's base dynamics, say) must give a successor to every live pair."""
    rng = np.random.default_rng(rng)
    shift = float(shift)
    if not (np.isfinite(shift) and 0.0 <= shift <= SHIFT_MAX):
        raise ValueError(f"shift: expected an L1 distance in [0, {SHIFT_MAX}], got {shift!r}")
    toward = problem if toward is None else toward
    check_pair(toward, problem)
    live = ~problem.terminal
    room = toward.prob > 0
    if (~room.any(axis=2) & live[:, None]).any():
        s, a = np.argwhere(~room.any(axis=2) & live[:, None])[0]
        raise ProblemError(f"toward: pair ({s}, {a}) has no successor to move probability to")
    q = rng.dirichlet(np.ones(toward.K), size=(problem.S, problem.A)) * room
    q /= np.where(q.sum(axis=2, keepdims=True) > 0, q.sum(axis=2, keepdims=True), 1.0)
    m = shift / 2
    prob = np.concatenate([(1 - m) * problem.prob, m * q * live[:, None, None]], axis=2)
    return problem.replace(next_state=np.concatenate([problem.next_state, toward.next_state], axis=2), prob=prob,
                           source_rewards=np.concatenate([problem.source_rewards, toward.source_rewards], axis=3),
                           name=f"{problem.name} (shift {shift:g})")
