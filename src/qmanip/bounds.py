"""Q-M and M-Q-M bounds on the target Q*, with proven soundness margins.

Both iterate over the lite model only (reachable slots, no probabilities). With
``B(s,a,k) = R(s,a,k) + gamma V(s'_k)`` and ``V(s) = max_a Q(s, a)`` (0 at terminals):

- **Q-M** (paper, "Q-M Bellman Operators"): ``UB <- max_k B_UB``, ``LB <- min_k B_LB``.
  A gamma-contraction with a unique fixed point that bounds Q*; stopped at change ``eps``
  the iterate is within ``gamma eps / (1 - gamma)`` of it, and is widened by that.
- **M-Q-M** (paper, "M-Q-M Bellman Operators"): ``UB <- min(UB, max_k B_UB)``,
  ``LB <- max(LB, min_k B_LB)`` from a *valid* start; every iterate is a valid bound, so
  only the start's own error (from the source value iterations) is added as a margin.

Noisy combinations ``f + N, N in [low, high]`` back up ``R + high`` for UB and ``R + low``
for LB (paper, "Noisy Combination Function").
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, replace

import numpy as np

from . import _kernels
from ._defaults import BOUND_METHODS
from .combine import Linear, Noisy
from .errors import ApproximateBoundsWarning
from .operators import mqm_start, nonlinear_start, qm_start
from .problem import Problem
from .solve import DEFAULT_TOL, Variants, _stage, _variants, rounding_allowance, source_variants

__all__ = ["Bounds", "qm_bounds", "mqm_bounds", "compute_bounds", "initial_bounds", "noise_shifts",
           "reward_range", "range_start", "reward_range_start", "METHODS"]

#: ``iqm`` and ``imqm`` are the interval versions (need ``intervals=``; see :mod:`qmanip.intervals`).
METHODS = BOUND_METHODS


@dataclass(frozen=True, eq=False)
class Bounds:
    """Upper and lower bounds of the target Q*.

    ``ub``, ``lb``: float64 ``(S, A)``, already widened by ``margin``. ``iterations``: sweeps
    run; ``residual``: sup-norm change of the last sweep; ``margin``: total widening applied
    (proven error of the computation plus a float-rounding allowance); ``sound``: whether
    ``lb <= Q* <= ub`` is proven (False for the approximate nonlinear initialisation);
    ``seconds``: wall time including the source value iterations.
    """

    ub: np.ndarray
    lb: np.ndarray
    method: str
    iterations: int
    residual: float
    margin: float
    sound: bool
    seconds: float

    @property
    def gap(self) -> np.ndarray:
        return self.ub - self.lb


def _lite(problem: Problem, lite_model, allow_unknown: bool = False) -> np.ndarray:
    if lite_model is None:
        return problem.lite_model
    m = np.ascontiguousarray(lite_model)
    if m.shape != problem.next_state.shape or m.dtype != np.bool_:
        raise ValueError(f"lite_model: expected bool array of shape {problem.next_state.shape}, got {m.dtype} {m.shape}")
    empty = ~m.any(axis=2) & ~problem.terminal[:, None]
    if empty.any() and not allow_unknown:
        s, a = np.argwhere(empty)[0]
        raise ValueError(f"lite_model[{s}, {a}]: no reachable successor for a non-terminal state-action")
    return m


def _start(problem: Problem, start, field: str = "start") -> tuple[np.ndarray, np.ndarray]:
    try:
        ub0, lb0 = start
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{field}: expected a pair (ub0, lb0)") from exc
    shape = (problem.S, problem.A)
    out = []
    for name, x in (("ub0", ub0), ("lb0", lb0)):
        x = np.asarray(x, dtype=np.float64)
        if x.shape != shape:
            x = np.broadcast_to(x, shape)
        x = np.ascontiguousarray(x)  # the kernels copy their start; no copy needed here
        if not np.isfinite(x.max() + x.min()):
            raise ValueError(f"{field}.{name}: contains non-finite values")
        out.append(x)
    return out[0], out[1]


def reward_range(rewards: np.ndarray, where: np.ndarray | None = None) -> tuple[float, float]:
    """``(min, max)`` of ``rewards`` (of the entries where ``where`` is True, read in place:
    ``rewards[where]`` would copy a 10^6-state problem's 648 MB target reward); ``(inf, -inf)``
    when there are none."""
    r = np.asarray(rewards, dtype=np.float64)
    if r.size == 0 or (where is not None and not where.any()):
        return np.inf, -np.inf
    w = True if where is None else where
    return float(r.min(where=w, initial=np.inf)), float(r.max(where=w, initial=-np.inf))


#: Q-M's reward-range start (:func:`qmanip.operators.qm_start`).
range_start = qm_start


def reward_range_start(rewards: np.ndarray, gamma: float, high: float = 0.0, low: float = 0.0,
                       where: np.ndarray | None = None) -> tuple[float, float]:
    """:func:`range_start` over the range of ``rewards`` (:func:`reward_range`, ``where`` as
    there); no rewards count as ``[0, 0]``."""
    lo, hi = reward_range(rewards, where)
    if lo > hi:
        lo = hi = 0.0
    return range_start(lo, hi, gamma, high, low)


def noise_shifts(problem: Problem) -> tuple[float, float]:
    """``(high, low)`` added to the reward in the UB and LB backups (0, 0 without noise)."""
    c = problem.combination
    return (c.high, c.low) if isinstance(c, Noisy) else (0.0, 0.0)


def _noise_horizons(problem: Problem, noise_horizon: str) -> tuple[float, float, bool]:
    """Multipliers ``(h_high, h_low)`` of ``high`` and ``low`` in the start, and soundness."""
    g = problem.gamma
    if noise_horizon == "episode":  # the paper's (1 - gamma^T) / (1 - gamma)
        h = (1 - g ** problem.max_steps) / (1 - g)
        return h, h, False
    if noise_horizon == "infinite":
        # Q* includes the first reward and then up to 1/(1-gamma) discounted steps: the
        # extreme noise contribution is h * N with h in [1, 1/(1-gamma)].
        high, low = noise_shifts(problem)
        return (1 / (1 - g) if high > 0 else 1.0), (1 / (1 - g) if low < 0 else 1.0), True
    raise ValueError(f"noise_horizon: expected 'infinite' or 'episode', got {noise_horizon!r}")


def initial_bounds(problem: Problem, variants: Variants | None = None, *, tol: float = DEFAULT_TOL,
                   noise_horizon: str = "infinite", progress=None) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """M-Q-M start from the sources' Q-variants (paper, "Initializing the Bounds").

    Linear ``sum_i c_i R_i``: ``UB0 = sum_i c_i X_i`` and
    ``LB0 = max_i [c_i X_i + sum_{j != i} c_j Y_j]`` with ``X = Q*, Y = Q^mu`` where
    ``c >= 0`` and ``X = Q^mu, Y = Q*`` where ``c < 0`` (``c Q*_R = |c| Q^mu_{-R}``, Lemma 1).
    Monotone nonlinear ``f``: ``UB0 = f(Q*_{|R_1|}, ...)``, ``LB0 = -UB0``. That start is
    approximate (``sound=False``), and its margin is the float-rounding allowance only: it
    carries no error from the source value iterations, since it is not a proven bound anyway.
    Noisy: shifted by ``high * h`` and ``low * h``.

    Returns ``(ub0, lb0, margin, sound)``; ``margin`` (already applied) bounds the error
    of the start that comes from the source value iterations (``progress`` as
    :func:`qmanip.solve.source_variants`).
    """
    comb = problem.combination
    base = comb.base if isinstance(comb, Noisy) else comb
    linear = isinstance(base, Linear)
    if variants is None:
        variants = source_variants(problem, tol=tol, absolute=not linear, progress=progress)
    n = problem.n_sources
    if variants.q_star.shape != (n, problem.S, problem.A):
        raise ValueError(f"variants: expected Q arrays of shape {(n, problem.S, problem.A)}, got {variants.q_star.shape}")
    if linear:
        c = np.asarray(base.weights, dtype=np.float64)
        ub0, lb0 = mqm_start(c, variants.q_star, variants.q_mu)
        err = np.maximum(variants.error_star, variants.error_mu)
        margin = float((np.abs(c) * err).sum())
        sound = True
    else:
        if variants.q_abs is None:
            raise ValueError("variants: a nonlinear combination needs Q*_|R_i| (source_variants(..., absolute=True))")
        ub0, lb0 = nonlinear_start(base, variants.q_abs)
        margin = 0.0
        sound = False
    high, low = noise_shifts(problem)
    h_hi, h_lo, noise_sound = _noise_horizons(problem, noise_horizon)
    ub0 = ub0 + high * h_hi
    lb0 = lb0 + low * h_lo
    sound = sound and (noise_sound or not isinstance(comb, Noisy))
    margin += rounding_allowance(max(np.abs(ub0).max(), np.abs(lb0).max()), n, problem.gamma)
    ub0 = ub0 + margin
    lb0 = lb0 - margin
    ub0[problem.terminal] = 0.0
    lb0[problem.terminal] = 0.0
    return ub0, lb0, margin, sound


def _iterate(problem, lite, ub0, lb0, monotone, tol, max_sweeps, trace, intervals=None, progress=None):
    stage = ("interval " if intervals is not None else "") + ("M-Q-M" if monotone else "Q-M")
    high, low = noise_shifts(problem)
    S, A, K = problem.next_state.shape
    nchunks = _kernels.chunks_for(S, A, K)
    if intervals is not None:
        arrays = _kernels.interval_arrays(problem.next_state, intervals.lo, intervals.hi, intervals.miss_hi,
                                          problem.target_reward, problem.terminal)
        params = _kernels.BoundParams(problem.gamma, float(high), float(low), bool(monotone), float(intervals.r_lo),
                                      float(intervals.r_hi))
        ub, lb, sweeps, change = _kernels.interval_iterate(arrays, params, ub0, lb0, float(tol), int(max_sweeps),
                                                           nchunks, _stage(progress, stage))
        return ub, lb, int(sweeps), float(change), np.zeros(0)
    tr = np.zeros(max_sweeps if trace else 0)
    model = _kernels.lite_model(problem.next_state, lite, problem.target_reward, problem.terminal)
    params = _kernels.BoundParams(problem.gamma, float(high), float(low), bool(monotone))
    ub, lb, sweeps, change = _kernels.bound_iterate(model, params, ub0, lb0, float(tol), int(max_sweeps), nchunks,
                                                    tr, _stage(progress, stage))
    return ub, lb, int(sweeps), float(change), tr[:sweeps]


def _widen(problem: Problem, ub: np.ndarray, lb: np.ndarray, error: float, intervals) -> float:
    """Widen ``ub``/``lb`` in place by ``error`` plus the float-rounding allowance of the
    backups (terminal rows stay exactly 0); returns the total widening."""
    terms = 2 if intervals is None else problem.K + 1  # max/min backups vs. interval sums
    scale = max(ub.max(), -ub.min(), lb.max(), -lb.min())
    margin = error + rounding_allowance(scale, terms, problem.gamma)
    live = (~problem.terminal)[:, None]
    ub += margin * live
    lb -= margin * live
    return float(margin)


def _check(tol, max_sweeps):
    tol = float(tol)
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol: expected a finite number > 0, got {tol!r}")
    if int(max_sweeps) < 1:
        raise ValueError(f"max_sweeps: expected an integer >= 1, got {max_sweeps!r}")
    return tol, int(max_sweeps)


#: Fewest Q-M sweeps between two checks of whether the pruning decisions have settled (:func:`_room`).
SETTLE_EVERY = 8

#: Fewest slots (``S * A * K``) for which ``stop="decisions"`` checks the decisions at all: below
#: it a sweep costs microseconds and a check more than the sweeps it can save (the paper's
#: domains: 0.09 against 0.17 ms for Q-M, 0.5 against 0.9 ms for M-Q-M), so the iteration runs
#: to ``tol`` exactly as with ``stop="tolerance"``.
SETTLE_MIN_SLOTS = 1 << 16


def _settles(problem: Problem, stop: str) -> bool:
    """Whether ``stop`` asks for the decisions check and the problem is large enough for it."""
    if stop not in ("decisions", "tolerance"):
        raise ValueError(f"stop: expected 'decisions' or 'tolerance', got {stop!r}")
    return stop == "decisions" and problem.next_state.size >= SETTLE_MIN_SLOTS


def _room(problem: Problem, ub: np.ndarray, lb: np.ndarray, slack: float, delta: float,
          meet_tol: float) -> float | None:
    """``None`` when no finer computation can prune a pair these bounds keep and the bounds do
    not meet on the greedy policy's states; else the slack under which this check could pass
    (0.0 when the bounds meet exactly: a zero-shot claim needs full precision).

    ``ub``, ``lb``: the bounds as returned (widened); a pair is pruned when ``G = max_a' lb(s, a')
    - ub(s, a) > delta``; ``slack`` bounds how much a finer computation's ``G`` can exceed this
    one's. Settled when every kept pair has ``G + slack <= delta`` and the bounds do not meet
    within ``meet_tol`` (at least the tolerance :func:`qmanip.pruning.zero_shot` would give these
    bounds, so that no zero-shot claim rests on a coarse margin; ``meet_tol`` is taken to shrink
    with ``slack``)."""
    live = ~problem.terminal
    if not live.any():
        return None
    gap = (lb.max(axis=1, keepdims=True) - ub)[live]
    open_ = (gap <= delta) & (gap + slack > delta)
    if open_.any():
        return float((delta - gap[open_]).min())
    scale = max(1.0, float(np.abs(ub).max()), float(np.abs(lb).max()))
    widest = _greedy_gaps(problem, ub, lb)[0].max(initial=0.0) - 1e-9 * scale
    if widest > meet_tol:
        return None
    return max(0.0, widest * slack / meet_tol) if meet_tol > 0 else 0.0


def _greedy_gaps(problem: Problem, ub: np.ndarray, lb: np.ndarray, keep: np.ndarray | None = None,
                 lite_model: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(gaps, policy)``: ``policy(s) = argmax_a lb(s, a)`` over kept actions and
    ``max_a ub(s, a) - lb(s, policy(s))`` at every live state reachable from the start under
    ``policy`` through the lite model (default the problem's)."""
    lbk = lb if keep is None else np.where(keep, lb, -np.inf)
    policy = np.argmax(lbk, axis=1).astype(np.int64)
    lite = problem.lite_model if lite_model is None else lite_model
    seen = _kernels.reachable_states(problem.next_state, lite, problem.terminal, problem.initial > 0, policy)
    live = seen & ~problem.terminal
    gap = ub.max(axis=1) - lb[np.arange(problem.S), policy]
    return gap[live], policy


def greedy_bounds_meet(problem: Problem, ub: np.ndarray, lb: np.ndarray, tol: float, keep: np.ndarray | None = None,
                       lite_model: np.ndarray | None = None) -> tuple[bool, np.ndarray]:
    """``(meet, policy)``: ``policy(s) = argmax_a lb(s, a)`` over kept actions, and whether
    ``max_a ub(s, a) - lb(s, policy(s)) <= tol`` at every live state reachable from the start
    under ``policy`` through the lite model (default the problem's)."""
    gaps, policy = _greedy_gaps(problem, ub, lb, keep, lite_model)
    return bool((gaps <= tol).all()), policy


def _first_source_tol(problem: Problem, tol: float) -> float:
    """The sources' first, coarse tolerance: 1% of the target reward's scale (at least ``tol``)."""
    r = problem.target_reward
    scale = max(float(r.max()), -float(r.min()), 1e-300) if r.size else 1.0
    return max(scale * 1e-2, tol)


def _next_source_tol(tol_s: float, slack: float, room: float, tol: float) -> float:
    """The next source tolerance: the slack shrinks with it (linearly), aimed at half the room of
    the nearest undecided pair, by a factor between 3 and 1000; ``tol`` once within 100x of it."""
    if room <= 0.0 or slack <= 0.0:  # the bounds meet, or a pair sits on the threshold: full precision
        return tol
    nxt = tol_s * min(max(0.5 * room / slack, 1e-3), 1 / 3)
    return tol if nxt <= 100 * tol else nxt


def qm_bounds(problem: Problem, *, start=None, tol: float = DEFAULT_TOL, max_sweeps: int = 1_000_000,
              lite_model: np.ndarray | None = None, allow_unknown: bool = False, intervals=None,
              progress=None, stop: str = "decisions", delta: float = 0.0) -> Bounds:
    """Q-M bounds: the unique fixed point of the Q-M operators, widened by its proven error.

    ``start`` ``(ub0, lb0)`` may be anything finite (default :func:`reward_range_start` of the
    target reward over reachable slots, noise included, which bounds Q* for rewards of either
    sign). Sound for every combination, since Q-M reads only the target reward. A custom
    ``lite_model`` (bool ``(S, A, K)``) replaces ``prob > 0``; with ``allow_unknown`` a pair
    with no known successor keeps its start bounds (so a user ``start`` there makes the result
    ``sound=False``: qmanip cannot check it). ``progress(stage, sweeps, change)``, if
    given, is called every few sweeps; the bounds are the same with or without it.

    ``stop="decisions"`` (default) also stops as soon as no pruning decision at threshold
    ``delta`` can change: with ``m`` the iterate's proven distance to the fixed point, every
    pair is then either pruned by the widened bounds or has ``max lb - ub + 2m <= delta``, so
    the fixed point, and any run to a finer ``tol``, keeps it too (the kept set is never larger
    than ``stop="tolerance"``'s, which iterates until the change is ``<= tol``). A state whose
    bounds meet (exact ties, zero-shot) never settles early. Problems of fewer than
    :data:`SETTLE_MIN_SLOTS` slots iterate to ``tol`` either way.
    """
    t0 = time.perf_counter()
    tol, max_sweeps = _check(tol, max_sweeps)
    settle = _settles(problem, stop)
    lite = _lite(problem, lite_model, allow_unknown)
    g = problem.gamma
    high, low = noise_shifts(problem)
    unknown = bool((~lite.any(axis=2) & ~problem.terminal[:, None]).any())
    sound = True
    if start is None:
        u, l = reward_range_start(problem.target_reward, g, high, low, where=lite)
        ub0, lb0 = np.full((problem.S, problem.A), u), np.full((problem.S, problem.A), l)
    else:
        ub0, lb0 = _start(problem, start)
        sound = not unknown  # a pair without successors keeps the user's start: not checked
    step = SETTLE_EVERY if settle else max_sweeps
    sweeps = 0
    last_ratio = None
    while True:
        ub, lb, n, change, _ = _iterate(problem, lite, ub0, lb0, False, tol, min(step, max_sweeps - sweeps), False,
                                        intervals, progress)
        del ub0, lb0  # the next stage starts from ub, lb: no third and fourth (S, A) table during the check
        sweeps += n
        if change <= tol or sweeps >= max_sweeps:
            break
        # the fixed point F is within m of this iterate; a finer run's widened G is at most
        # G(F) <= G(iterate) + 2m, and ours, widened by m, is G(iterate) - 2m: slack 4m
        m = g * change / (1 - g)
        terms = 2 if intervals is None else problem.K + 1
        rnd = rounding_allowance(max(ub.max(), -ub.min(), lb.max(), -lb.min()), terms, g)
        # zero_shot's tolerance for the result is 4 margin + 2 m, margin about m + rnd: 8 (m + rnd) covers it
        slack = 4 * (m + rnd)
        room = _room(problem, ub + m + rnd, lb - m - rnd, slack, delta, 2 * slack)
        if room is None:
            break
        # the slack shrinks about gamma-fold a sweep: check again once it may be below the room.
        # Never again when the bounds meet, or when the room shrank about as fast as the slack
        # since the last check (room / slack not growing: a pair converging onto the threshold,
        # a tie no precision decides): then iterate to tol, as stop="tolerance" would
        ratio = room / slack
        if room <= 0.0 or (last_ratio is not None and ratio < 1.2 * last_ratio):
            step = max_sweeps
        else:
            step = max(SETTLE_EVERY, int(np.ceil(np.log(ratio) / np.log(g))))
        last_ratio = ratio
        ub0, lb0 = ub, lb
    margin = _widen(problem, ub, lb, g * change / (1 - g), intervals)
    return Bounds(ub=ub, lb=lb, method="qm" if intervals is None else "iqm", iterations=sweeps, residual=change,
                  margin=margin, sound=sound, seconds=time.perf_counter() - t0)


def mqm_bounds(problem: Problem, *, start=None, variants: Variants | None = None, tol: float = DEFAULT_TOL,
               max_sweeps: int = 1_000_000, noise_horizon: str = "infinite",
               lite_model: np.ndarray | None = None, allow_unknown: bool = False,
               trace: bool = False, intervals=None, progress=None, stop: str = "decisions",
               delta: float = 0.0) -> Bounds | tuple[Bounds, np.ndarray]:
    """M-Q-M bounds from a valid start (default: :func:`initial_bounds`).

    A user ``start`` ``(ub0, lb0)`` must itself bound Q*; it is taken as sound.
    ``noise_horizon="episode"`` uses the paper's ``(1 - gamma^T)/(1 - gamma)`` noise
    factor, which does not bound the infinite-horizon Q* (``sound=False``).
    ``lite_model``/``allow_unknown``/``intervals`` as :func:`qm_bounds` (interval M-Q-M is
    method ``"imqm"``). With ``trace=True`` also returns the change of every sweep.
    ``progress(stage, sweeps, change)``, if given, is called every few sweeps of the source
    value iterations and of M-Q-M; the bounds are the same with or without it.

    ``stop="decisions"`` (default; linear combinations, no interval model, computed start)
    runs the sources' value iterations to a coarse tolerance first and refines them only while a
    pruning decision at threshold ``delta`` could still change: M-Q-M from a start ``D`` away
    from the finest one ends within ``D`` of its result (its operator is monotone and
    non-expansive, and a stage counts only when M-Q-M has reached an exact fixed point), so a
    pair kept with room ``2D`` is kept at full precision too. The kept set is never larger than
    ``stop="tolerance"``'s; a state whose bounds meet (ties, zero-shot) never settles early.
    Problems of fewer than :data:`SETTLE_MIN_SLOTS` slots iterate to ``tol`` either way.
    """
    t0 = time.perf_counter()
    tol, max_sweeps = _check(tol, max_sweeps)
    base = problem.combination.base if isinstance(problem.combination, Noisy) else problem.combination
    if (_settles(problem, stop) and start is None and variants is None and intervals is None and not trace
            and isinstance(base, Linear)):
        return _staged_mqm(problem, tol, max_sweeps, noise_horizon, lite_model, allow_unknown, progress, delta, t0)
    if intervals is not None:
        intervals.validate(problem)
        lite = intervals.hi > 0
    else:
        lite = _lite(problem, lite_model, allow_unknown)
    if start is not None:
        ub0, lb0 = _start(problem, start)
        margin0, sound = 0.0, True
    else:
        ub0, lb0, margin0, sound = initial_bounds(problem, variants, tol=tol, noise_horizon=noise_horizon,
                                                  progress=progress)
        if not sound:
            _warn_unsound(problem)
    out, tr = _mqm_from(problem, lite, ub0, lb0, margin0, sound, tol, max_sweeps, trace, intervals, progress, t0)
    return (out, tr) if trace else out


def _mqm_from(problem, lite, ub0, lb0, margin0, sound, tol, max_sweeps, trace, intervals, progress, t0):
    """``(Bounds, trace)``: M-Q-M iterated from ``(ub0, lb0)``, whose own error is ``margin0``,
    widened by the rounding allowance."""
    ub, lb, sweeps, change, tr = _iterate(problem, lite, ub0, lb0, True, tol, max_sweeps, trace, intervals,
                                          progress)
    rounding = _widen(problem, ub, lb, 0.0, intervals)
    return Bounds(ub=ub, lb=lb, method="mqm" if intervals is None else "imqm", iterations=sweeps, residual=change,
                  margin=float(margin0 + rounding), sound=sound, seconds=time.perf_counter() - t0), tr


def _warn_unsound(problem: Problem, stacklevel: int = 3) -> None:
    """Warn that M-Q-M's start is not proven (``stacklevel`` 3: the caller of ``mqm_bounds``)."""
    why = ("the nonlinear initialisation f(Q*_|R|) is approximate"
           if not isinstance(getattr(problem.combination, "base", problem.combination), Linear)
           else "the episode noise horizon does not bound the infinite-horizon Q*")
    warnings.warn(f"M-Q-M bounds are not proven sound: {why}; optimal actions may be pruned",
                  ApproximateBoundsWarning, stacklevel=stacklevel)


#: Most M-Q-M sweeps of a coarse stage of ``stop="decisions"`` (see :func:`_staged_mqm`).
STAGE_MQM_SWEEPS = 32


def _staged_mqm(problem, tol, max_sweeps, noise_horizon, lite_model, allow_unknown, progress, delta, t0) -> Bounds:
    """M-Q-M with the sources refined only while a pruning decision could change (see
    :func:`mqm_bounds`, ``stop="decisions"``)."""
    lite = _lite(problem, lite_model, allow_unknown)
    var = None
    tol_s = _first_source_tol(problem, tol)
    while True:
        # continues in the previous stage's table (no second copy of the 2n Q tables)
        var = _variants(problem, problem.source_rewards, tol_s, 1_000_000,
                        _stage(progress, f"{problem.n_sources} sources: Q* and Q^mu"), var, consume=True)
        ub0, lb0, margin0, sound = initial_bounds(problem, var, tol=tol_s, noise_horizon=noise_horizon)
        # a coarse stage only asks whether the decisions have settled, which needs M-Q-M's exact
        # fixed point: a coarse start can take M-Q-M hundreds of sweeps (10^6-cell grid: 321),
        # so a stage that does not get there within STAGE_MQM_SWEEPS goes to full precision
        final = tol_s <= tol
        b, _ = _mqm_from(problem, lite, ub0, lb0, margin0, sound, tol,
                         max_sweeps if final else min(max_sweeps, STAGE_MQM_SWEEPS), False, None, progress, t0)
        if final:
            break
        # a finer start's ub is at most 2 b.margin below this one's and its lb at most that above;
        # M-Q-M is monotone and non-expansive, so G rises by at most 4 b.margin
        slack = 4 * b.margin
        room = _room(problem, b.ub, b.lb, slack, delta, 2 * slack) if b.residual == 0.0 else 0.0
        if room is None:
            break
        tol_s = _next_source_tol(tol_s, slack, room, tol)
    if not sound:
        _warn_unsound(problem, stacklevel=4)
    return replace(b, seconds=time.perf_counter() - t0)


def compute_bounds(problem: Problem, method: str = "mqm", **kw) -> Bounds:
    """Dispatch to :func:`qm_bounds` (``"qm"``, ``"iqm"``) or :func:`mqm_bounds` (``"mqm"``,
    ``"imqm"``); the interval methods need ``intervals=``."""
    if method in ("iqm", "imqm") and kw.get("intervals") is None:
        raise ValueError(f"method: {method!r} needs intervals= (an IntervalModel)")
    if method in ("qm", "iqm"):
        return qm_bounds(problem, **kw)
    if method in ("mqm", "imqm"):
        return mqm_bounds(problem, **kw)
    raise ValueError(f"method: expected one of {METHODS}, got {method!r}")

