"""Q-M and M-Q-M bounds on the target Q*, with proven soundness margins: the public front.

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

The operators themselves are :mod:`qmanip.bounds.operators`; :mod:`qmanip.bounds.iteration` runs them to a
tolerance and :mod:`qmanip.bounds.settle` until no pruning decision can change (``stop=``).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from qmanip._defaults import BOUND_METHODS
from qmanip.bounds.iteration import Bounds, SweepRun, check_stop, mqm_from, qm_to_tolerance, sweep_model
from qmanip.bounds.operators import qm_start
from qmanip.bounds.preferences import check_solved, preference_start
from qmanip.bounds.settle import SETTLE_MIN_SLOTS, first_source_tol, settle_mqm, settle_qm, settles
from qmanip.bounds.shift import (
    ball_model, check_pair, check_support, check_sweep, dynamics_shift, shift_array, unlisted_intervals,
    unlisted_rewards, variant_widening
)
from qmanip.bounds.start import (
    covers, initial_bounds, lite_of, noise_free, noise_shifts, qm_start_tables, reward_range, reward_range_start,
    target_abs_max, user_start, warn_unsound
)
from qmanip.errors import ProblemError
from qmanip.model.combine import Linear
from qmanip.model.problem import Problem
from qmanip.solve.solvers import DEFAULT_TOL, QVariants, _stage, _variants, check_variants, source_variants

__all__ = ["Bounds", "qm_bounds", "mqm_bounds", "compute_bounds", "finite", "initial_bounds", "noise_shifts",
           "reward_range", "reward_range_start", "BOUND_METHODS", "SETTLE_MIN_SLOTS"]

#: ``iqm`` and ``imqm`` are the interval versions (need ``intervals=``; see :mod:`qmanip.bounds.intervals`).



def qm_bounds(problem: Problem, *, start=None, tol: float = DEFAULT_TOL, max_sweeps: int = 1_000_000,
              lite_model: np.ndarray | None = None, allow_unknown: bool = False, intervals=None,
              progress=None, stop: str = "auto", delta: float = 0.0) -> Bounds:
    """Q-M bounds: the unique fixed point of the Q-M operators, widened by its proven error.

    ``start`` ``(ub0, lb0)`` may be anything finite (default :func:`reward_range_start` of the
    target reward over reachable slots, noise included, which bounds Q* for rewards of either
    sign). Sound for every combination, since Q-M reads only the target reward. A custom
    ``lite_model`` (bool ``(S, A, K)``) replaces ``prob > 0``; with ``allow_unknown`` a pair
    with no known successor keeps its start bounds (so a user ``start`` there makes the result
    ``sound=False``: qmanip cannot check it). A lite model that lacks a slot of positive
    probability, or an interval model that does not contain the problem's own rows, proves
    nothing about this problem: the result is then ``sound=False``
    (:func:`~qmanip.bounds.start.covers`). ``progress(stage, sweeps, change)``, if
    given, is called every few sweeps; the bounds are the same with or without it.

    ``stop="decisions"`` stops as soon as no pruning decision at threshold ``delta`` can change
    (:mod:`qmanip.bounds.settle`); the kept set is never larger than ``stop="tolerance"``'s, which
    iterates until a sweep changes the bounds by ``<= tol``. A state whose bounds may meet (exact
    ties, zero-shot) never settles early. ``stop="auto"`` (default) is ``"decisions"`` for problems
    of at least :data:`~qmanip.bounds.settle.SETTLE_MIN_SLOTS` slots and ``"tolerance"`` below.
    """
    t0 = time.perf_counter()
    tol, max_sweeps = check_stop(tol, max_sweeps)
    settle = settles(problem, stop)
    lite = lite_of(problem, lite_model, allow_unknown)
    ub0, lb0, sound = qm_start_tables(problem, start, lite)
    sound = sound and covers(problem, lite, intervals)
    model, run = sweep_model(problem, lite, intervals), SweepRun(tol, max_sweeps, t0, progress=progress)
    if settle:
        return finite(settle_qm(model, ub0, lb0, sound=sound, run=run, delta=delta))
    return finite(qm_to_tolerance(model, ub0, lb0, sound=sound, run=run))


def mqm_bounds(problem: Problem, *, start=None, variants: QVariants | None = None, tol: float = DEFAULT_TOL,
               max_sweeps: int = 1_000_000, noise_horizon: str = "infinite",
               lite_model: np.ndarray | None = None, allow_unknown: bool = False,
               trace: bool = False, intervals=None, progress=None, stop: str = "auto",
               delta: float = 0.0, shift=None, source_problem: Problem | None = None,
               support: str | None = None, sweep: str = "support", solved=None) -> Bounds:
    """M-Q-M bounds from a valid start (default: :func:`initial_bounds`).

    A user ``start`` ``(ub0, lb0)`` must itself bound Q*; it is taken as sound (a start with
    ``lb0 > ub0`` at a non-terminal pair is refused; terminal rows are read as 0). User
    ``variants`` are checked first (:func:`~qmanip.solve.check_variants`: shapes, finite values,
    errors ``>= 0``, ``Q^mu <= Q*``; values at terminal states are read as 0, with a warning).
    ``noise_horizon="episode"`` uses the paper's ``(1 - gamma^T)/(1 - gamma)`` noise
    factor, which does not bound the infinite-horizon Q* (``sound=False``).
    ``lite_model``/``allow_unknown``/``intervals`` as :func:`qm_bounds` (interval M-Q-M is
    method ``"imqm"``). With ``trace=True`` the result's ``trace`` holds the change of every
    sweep (any ``stop``: tracing changes no result).
    ``progress(stage, sweeps, change)``, if given, is called every few sweeps of the source
    value iterations and of M-Q-M; the bounds are the same with or without it.

    ``stop`` as :func:`qm_bounds`; ``"decisions"`` applies to linear combinations, no interval
    model and the computed start: the sources are solved to 1e-6 of the reward scale first
    (:data:`qmanip.bounds.settle.FIRST_SOURCE_RELATIVE`) and are refined only while a pruning decision
    at threshold ``delta`` could still change (:mod:`qmanip.bounds.settle`). Otherwise the start and M-Q-M are iterated to ``tol``.

    **A change of dynamics** (:mod:`qmanip.bounds.shift`): with ``source_problem`` (the model the
    sources were solved in; same states, actions, source rewards and discount) the variants are
    solved there and the start is widened by the proven effect of a shift ``shift`` (L1, a number
    or ``(S, A)``; default :func:`~qmanip.bounds.shift.dynamics_shift` of the two models) on them; with
    ``shift`` alone, ``problem``'s own dynamics are the sources' and the bounds hold for every
    target whose rows lie within ``shift`` of ``problem``'s *and* whose successors are in
    ``support``: ``"listed"`` (the default: only the successors ``problem``'s lite model lists,
    ``lite_model=`` a superset if more are possible) or ``"any"`` (any state; a transition
    ``problem`` does not list pays within the range of those it lists), with ``problem``'s
    terminal states. M-Q-M then runs from that start intersected with Q-M's reward-range start,
    with ``sweep="support"`` on the target's lite model (with ``"any"``, on the interval model of
    :func:`~qmanip.bounds.shift.unlisted_intervals`), or with ``sweep="ball"`` on the L1-ball
    backup (:mod:`qmanip.kernels.ball`): the best and worst rows within the shift of the sources'
    rows (``problem``'s with ``shift=`` alone, ``source_problem``'s otherwise), on the target's
    successors and the sources'; it reads the sources' probabilities, never the target's, and
    proves far more on stochastic maps. Linear combinations only; ``Bounds.shift``, ``Bounds.shift_margin``,
    ``Bounds.shift_support`` and ``Bounds.shift_sweep`` record it.

    **Solved preferences** (multi-objective problems, :mod:`qmanip.bounds.preferences`): with
    ``solved`` (a :class:`~qmanip.bounds.preferences.Solved`, from
    :func:`~qmanip.bounds.preferences.solve_preferences`) of preferences already solved on these
    dynamics, the start is also bounded above by every conic decomposition of the target's weights
    over the solved preferences and the objectives (``Q*_w`` is sublinear in ``w``) and below by
    every solved policy's value ``w . psi`` (generalised policy improvement); ``Bounds.provenance``
    says which gave each bound. A linear combination without noise, and the tolerance stop.
    """
    t0 = time.perf_counter()
    tol, max_sweeps = check_stop(tol, max_sweeps)
    if source_problem is not None and not isinstance(source_problem, Problem):
        raise ValueError(f"source_problem: expected a qmanip.Problem, got {type(source_problem).__name__}")
    if variants is not None:  # checked against the model they were solved in, before any work
        variants = check_variants(problem if source_problem is None else source_problem, variants)
    if support is not None and (shift is None or source_problem is not None):
        raise ValueError("support: goes with shift= alone (with source_problem= the target is given, and its own "
                         "successors are the support)")
    run = SweepRun(tol, max_sweeps, t0, trace=trace, progress=progress)
    if solved is not None:
        if shift is not None or source_problem is not None or start is not None or intervals is not None:
            raise ValueError("solved: preferences solved on these dynamics start M-Q-M themselves; they do not take "
                             "shift=, source_problem=, start= or intervals=")
        return finite(_mqm_solved(problem, check_solved(problem, solved), variants, run=run,
                                  lite=lite_of(problem, lite_model, allow_unknown)))
    if shift is not None or source_problem is not None:
        if start is not None or intervals is not None or allow_unknown:
            raise ValueError("shift: a change of dynamics works from the sources' variants on a known support; "
                             "it does not take start=, intervals= or allow_unknown=True")
        return finite(_mqm_shifted(problem, source_problem, shift, variants, run=run, noise_horizon=noise_horizon,
                                   lite=lite_of(problem, lite_model), support=check_support(support or "listed"),
                                   sweep=check_sweep(sweep)))
    base = noise_free(problem)
    if (settles(problem, stop) and start is None and variants is None and intervals is None
            and isinstance(base, Linear)):
        lite = lite_of(problem, lite_model, allow_unknown)
        first = first_source_tol(target_abs_max(problem, problem.read_slots()), tol)
        out = settle_mqm(sweep_model(problem, lite), _source_stages(problem, noise_horizon, progress), first,
                         run=run, delta=delta)
        if not out.sound:
            warn_unsound(problem, stacklevel=3)
        return finite(out if covers(problem, lite) else replace(out, sound=False))
    if intervals is not None:
        intervals.validate(problem)
        lite = None  # the interval sweeps read the intervals, whose support is hi > 0
    else:
        lite = lite_of(problem, lite_model, allow_unknown)
    if start is not None:
        ub0, lb0 = user_start(problem, start)
        margin0, sound = 0.0, True
    else:
        ub0, lb0, margin0, sound = initial_bounds(problem, variants, tol=tol, noise_horizon=noise_horizon,
                                                  progress=progress)
        if not sound:
            warn_unsound(problem, stacklevel=3)
    sound = sound and covers(problem, lite, intervals)
    return finite(mqm_from(sweep_model(problem, lite, intervals), ub0, lb0, margin0=margin0, sound=sound, run=run))


def _source_stages(problem: Problem, noise_horizon: str, progress):
    """``start_at(tol_s)`` for :func:`~qmanip.bounds.settle.settle_mqm`: M-Q-M's start
    (:func:`initial_bounds`) from ``problem``'s sources solved to ``tol_s``, each call continuing
    the last one's solve in its own tables."""
    var = None

    def start_at(tol_s: float):
        nonlocal var
        var = _variants(problem, problem.source_rewards, tol_s, 1_000_000,
                        _stage(progress, f"{problem.n_sources} sources: Q* and Q^mu"), var, consume=True)
        return initial_bounds(problem, var, tol=tol_s, noise_horizon=noise_horizon)

    return start_at


def _mqm_solved(problem: Problem, solved, variants: QVariants | None, *, run: SweepRun, lite: np.ndarray) -> Bounds:
    """M-Q-M from the sources' start intersected with the solved preferences' (see :func:`mqm_bounds`)."""
    base = noise_free(problem)
    if not isinstance(base, Linear) or base is not problem.combination:
        raise ValueError("solved: preferences bound a linear combination without noise (the target w . r)")
    if variants is None:
        variants = source_variants(problem, tol=run.tol, progress=run.progress)
    ub0, lb0, margin0, sound = initial_bounds(problem, variants, tol=run.tol)
    pu, pl, pm, prov = preference_start(problem, variants, solved)
    ub_pref, lb_pref = pu < ub0, pl > lb0
    np.minimum(ub0, pu, out=ub0)
    np.maximum(lb0, pl, out=lb0)
    start_ub, start_lb = ub0.copy(), lb0.copy()
    sound = sound and covers(problem, lite)
    out = mqm_from(sweep_model(problem, lite), ub0, lb0, margin0=max(margin0, pm), sound=sound, run=run)
    # where the start came from, and where the sweeps tightened it (before widening by the rounding)
    live = ~problem.terminal[:, None]
    swept = live & ((out.ub < start_ub) | (out.lb > start_lb))
    provenance = {"ub_from": np.where(ub_pref, prov["ub_from"], -1), "decompositions": prov["decompositions"],
                  "lb_from": np.where(lb_pref, prov["lb_from"], -1), "swept": swept}
    return replace(out, provenance=provenance)


def _mqm_shifted(problem: Problem, source: Problem | None, shift, variants: QVariants | None, *, run: SweepRun,
                 noise_horizon: str, lite: np.ndarray, support: str = "listed", sweep: str = "support"):
    """M-Q-M for a target whose dynamics differ from the sources' (see :func:`mqm_bounds`)."""
    base = noise_free(problem)
    if not isinstance(base, Linear):
        raise ValueError("shift: a change of dynamics needs a linear combination (the nonlinear start is not a "
                         "proven bound to widen)")
    if source is not None:
        check_pair(source, problem)
    if shift is None:
        eps = dynamics_shift(source, problem)
    else:
        eps = shift_array(shift, problem.S, problem.A)
    model = problem if source is None else source
    if variants is None:
        variants = source_variants(model, tol=run.tol, progress=run.progress)
    widening = variant_widening(problem, variants, eps, model, lite_model=lite, tol=run.tol, support=support)
    ub0, lb0, margin0, sound = initial_bounds(problem, variants, tol=run.tol, noise_horizon=noise_horizon,
                                              progress=run.progress, widening=widening)
    if not sound:
        warn_unsound(problem, stacklevel=4)
    u, l, _ = qm_start_tables(problem, None, lite)  # never looser than no sources at all
    if support == "any":  # and than Q-M's start over the rewards unlisted transitions may pay
        high, low = noise_shifts(problem)
        _, _, r_lo, r_hi = unlisted_rewards(problem, lite)
        far_u, far_l = qm_start(r_lo, r_hi, problem.contraction, high, low)
        u, l = np.maximum(u, far_u), np.minimum(l, far_l)
    np.minimum(ub0, u, out=ub0)
    np.maximum(lb0, l, out=lb0)
    ub0[problem.terminal] = 0.0
    lb0[problem.terminal] = 0.0
    c = np.abs(np.asarray(base.weights, dtype=np.float64))[:, None, None]
    live = ~problem.terminal
    shift_margin = float((c * np.maximum(*widening)).sum(axis=0)[live].max(initial=0.0))
    if sweep == "support":  # a lite model given by hand must list every slot the target's rows use
        sound = sound and covers(problem, lite)
    if sweep == "ball":  # the L1 ball around the sources' rows, on the target's support (and the sources')
        ball = ball_model(problem, eps, lite, support, source)
        out = mqm_from(sweep_model(problem, None, ball), ub0, lb0, margin0=margin0, sound=sound, run=run)
    elif support == "any":  # the target may reach states problem does not list: the interval sweeps
        iv = unlisted_intervals(problem, eps, lite)
        out = mqm_from(sweep_model(problem, None, iv), ub0, lb0, margin0=margin0, sound=sound, run=run)
    else:
        out = mqm_from(sweep_model(problem, lite), ub0, lb0, margin0=margin0, sound=sound, run=run)
    live_eps = eps[live]
    return replace(out, method="mqm", shift=float(live_eps.max(initial=0.0)), shift_margin=shift_margin,
                   shift_support="measured" if source is not None else support, shift_sweep=sweep)


def finite(b: Bounds) -> Bounds:
    """``b``, or a :class:`ProblemError` when a bound or the margin is not finite (a user start or a
    user combination too large for float64: :class:`~qmanip.Problem` refuses the rest ahead)."""
    for name, x in (("ub", b.ub), ("lb", b.lb), ("margin", np.asarray(b.margin))):
        if not np.isfinite(x).all():
            raise ProblemError(f"{b.method} bounds: {name} is not finite in float64; rescale the rewards "
                               f"(or the start) so that |Q| stays well below 1e300")
    return b


def compute_bounds(problem: Problem, method: str = "mqm", **kw) -> Bounds:
    """Dispatch to :func:`qm_bounds` (``"qm"``, ``"iqm"``) or :func:`mqm_bounds` (``"mqm"``,
    ``"imqm"``); the interval methods need ``intervals=``."""
    if method in ("iqm", "imqm") and kw.get("intervals") is None:
        raise ValueError(f"method: {method!r} needs intervals= (an IntervalModel)")
    if method in ("qm", "iqm"):
        return qm_bounds(problem, **kw)
    if method in ("mqm", "imqm"):
        return mqm_bounds(problem, **kw)
    raise ValueError(f"method: expected one of {BOUND_METHODS}, got {method!r}")
