"""Stopping the bounds as soon as no pruning decision can change (``stop="decisions"``).

The bound operators are iterated by :mod:`qmanip.bounds.iteration`; this module only schedules them.
It reads the prune rule (:func:`qmanip.bounds.pruning.prune_gaps`) and the zero-shot tolerance
(:func:`qmanip.bounds.pruning.zero_shot_tolerance`) where :mod:`qmanip.bounds.pruning` defines them, so a
change to either rule changes the scheduler with it.

- **Q-M** checks after :data:`SETTLE_EVERY` sweeps, then again once the slack may have shrunk
  below the room of the nearest undecided pair. With ``m`` the iterate's proven distance to the
  fixed point and ``rnd`` the rounding allowance, a finer run's widened gap ``G`` is at most
  ``G(iterate) + 2 m`` and this one's, widened by ``m``, is ``G(iterate) - 2 m``: a slack of
  ``4 (m + rnd)``. When the room shrinks as fast as the slack (a pair converging onto the
  threshold, a tie no precision decides), it iterates to ``tol`` at once.
- **M-Q-M** solves the sources to :data:`FIRST_SOURCE_RELATIVE` of the reward scale first and
  refines them only while some pair is undecided: a finer start moves each bound by at most twice
  the first stage's margin, and M-Q-M is monotone and non-expansive, so ``G`` rises by at most 4
  margins.

A state where the bounds may still meet (a zero-shot claim) is never settled early: the claim
needs the tolerance of the finest result. The kept set is never larger than iterating to ``tol``.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from qmanip.bounds.iteration import (
    Bounds, initial_bounds, iterate, mqm_from, qm_result, rounding_terms, row_sum_allowance, target_abs_max,
    warn_unsound
)
from qmanip.bounds.pruning import bound_scale, greedy_gaps, prune_gaps, zero_shot_tolerance
from qmanip.model.problem import Problem
from qmanip.solve.solvers import _stage, _variants, rounding_allowance

__all__ = ["FIRST_SOURCE_RELATIVE", "SETTLE_EVERY", "SETTLE_MIN_SLOTS", "STAGE_MQM_SWEEPS", "STOPS", "settles",
           "room", "settle_qm", "settle_mqm"]

#: Fewest Q-M sweeps between two checks of whether the pruning decisions have settled.
SETTLE_EVERY = 8

#: ``stop="auto"`` checks the decisions only from this many slots (``S * A * K``) up: below it a
#: sweep costs microseconds and a check more than the sweeps it can save (the paper's domains:
#: 0.09 against 0.17 ms for Q-M, 0.5 against 0.9 ms for M-Q-M), so the iteration runs to ``tol``.
SETTLE_MIN_SLOTS = 1 << 16

#: The sources' first tolerance in :func:`settle_mqm`, relative to the target reward's scale. The
#: sources' modified policy iteration spends its time in the first rounds, while the policy
#: changes; from there each round gains orders of magnitude, so a fine first stage costs little
#: more than a coarse one, and each further stage costs a start and M-Q-M sweeps. 10^6 random
#: states (``python benchmarks/sources.py``): 1e-2 took four stages and 33.0 s, 1e-6 one and
#: 14.4 s, same kept set; 10^6-cell grid: 6.2 s and 4.2 s.
FIRST_SOURCE_RELATIVE = 1e-6

#: Most M-Q-M sweeps of a coarse stage (:func:`settle_mqm`).
STAGE_MQM_SWEEPS = 32

#: The stopping rules: ``auto`` is ``decisions`` from :data:`SETTLE_MIN_SLOTS` slots up and
#: ``tolerance`` below.
STOPS = ("auto", "decisions", "tolerance")


def settles(problem: Problem, stop: str) -> bool:
    """Whether ``stop`` asks for the decisions check on ``problem``."""
    if stop not in STOPS:
        raise ValueError(f"stop: expected one of {', '.join(STOPS)}, got {stop!r}")
    return stop == "decisions" or (stop == "auto" and problem.next_state.size >= SETTLE_MIN_SLOTS)


def room(problem: Problem, ub: np.ndarray, lb: np.ndarray, *, slack: float, delta: float, margin: float,
         residual: float) -> float | None:
    """``None`` when no finer computation can change a decision these (widened) bounds make;
    else the slack under which this check could pass (0 when a zero-shot claim is possible).

    ``slack`` bounds how much a finer computation's gap ``G`` (:func:`~qmanip.bounds.pruning.prune_gaps`)
    can exceed this one's; ``margin`` and ``residual`` are these bounds', from which the zero-shot
    tolerance of any finer result is at most :func:`~qmanip.bounds.pruning.zero_shot_tolerance`. Settled
    when every kept pair has ``G + slack <= delta`` and the bounds stay apart by more than that
    tolerance plus the slack on the greedy policy's states."""
    live = ~problem.terminal
    if not live.any():
        return None
    gap = prune_gaps(ub, lb)[live]
    open_ = (gap <= delta) & (gap + slack > delta)
    if open_.any():
        return float((delta - gap[open_]).min())
    meet_tol = zero_shot_tolerance(margin, residual, problem.gamma, bound_scale(ub, lb)) + slack
    widest = greedy_gaps(problem, ub, lb)[0].max(initial=0.0)
    if widest > meet_tol:
        return None
    return max(0.0, widest * slack / meet_tol)


def settle_qm(problem: Problem, lite, ub0, lb0, *, sound: bool, tol: float, max_sweeps: int, intervals=None,
              progress=None, delta: float = 0.0, t0: float) -> Bounds:
    """Q-M from ``(ub0, lb0)``, stopped once no decision at ``delta`` can change (module docstring)."""
    g = problem.gamma
    terms = rounding_terms(problem, intervals)
    rows = row_sum_allowance(problem, intervals)
    step = SETTLE_EVERY
    sweeps = 0
    last_ratio = None
    while True:
        ub, lb, n, change, _ = iterate(problem, lite, ub0, lb0, False, tol=tol, max_sweeps=min(step, max_sweeps - sweeps),
                                       intervals=intervals, progress=progress)
        del ub0, lb0  # the next stage starts from ub, lb: no third and fourth (S, A) table during the check
        sweeps += n
        if change <= tol or sweeps >= max_sweeps:
            break
        m = g * change / (1 - g)
        rnd = rounding_allowance(max(ub.max(), -ub.min(), lb.max(), -lb.min()), terms, g) + rows
        slack = 4 * (m + rnd)
        r = room(problem, ub + m + rnd, lb - m - rnd, slack=slack, delta=delta, margin=m + rnd, residual=change)
        if r is None:
            break
        step, last_ratio = _next_check(r, slack, last_ratio, g, max_sweeps)
        ub0, lb0 = ub, lb
    return qm_result(problem, ub, lb, sweeps=sweeps, change=change, sound=sound, intervals=intervals, t0=t0,
                     rows=rows)


def _next_check(r: float, slack: float, last_ratio: float | None, gamma: float,
                max_sweeps: int) -> tuple[int, float]:
    """Sweeps until :func:`settle_qm`'s next check, and this check's ``r / slack``. The slack
    shrinks about gamma-fold a sweep: check again once it may be below the room ``r`` (at least
    :data:`SETTLE_EVERY` sweeps on); never again (``max_sweeps``) when the bounds may meet
    (``r <= 0``) or when the room shrank about as fast as the slack (its ratio grew less than
    1.2-fold since ``last_ratio``)."""
    ratio = r / slack
    if r <= 0.0 or (last_ratio is not None and ratio < 1.2 * last_ratio):
        return max_sweeps, ratio
    return max(SETTLE_EVERY, int(np.ceil(np.log(ratio) / np.log(gamma)))), ratio


def _first_source_tol(problem: Problem, tol: float) -> float:
    """The sources' first tolerance: :data:`FIRST_SOURCE_RELATIVE` of the target reward's scale
    (at least ``tol``)."""
    scale = max(target_abs_max(problem, problem.read_slots()), 1e-300)
    return max(scale * FIRST_SOURCE_RELATIVE, tol)


def _next_source_tol(tol_s: float, slack: float, r: float, tol: float) -> float:
    """The next source tolerance: the slack shrinks with it (linearly), aimed at half the room of
    the nearest undecided pair, by a factor between 3 and 1000; ``tol`` once within 100x of it."""
    if r <= 0.0 or slack <= 0.0:  # the bounds may meet, or a pair sits on the threshold: full precision
        return tol
    nxt = tol_s * min(max(0.5 * r / slack, 1e-3), 1 / 3)
    return tol if nxt <= 100 * tol else nxt


def settle_mqm(problem: Problem, lite, *, tol: float, max_sweeps: int, noise_horizon: str, progress=None,
               delta: float = 0.0, t0: float, trace: bool = False) -> Bounds:
    """M-Q-M with the sources refined only while a decision at ``delta`` could change (module
    docstring); linear combinations, computed start, support lite model. ``trace``: every stage's
    M-Q-M changes, in order, in the result's ``trace``."""
    var = None
    changes = []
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
        b = mqm_from(problem, lite, ub0, lb0, margin0=margin0, sound=sound, tol=tol,
                     max_sweeps=max_sweeps if final else min(max_sweeps, STAGE_MQM_SWEEPS), progress=progress, t0=t0,
                     trace=trace)
        if trace:
            changes.append(b.trace)
        if final:
            break
        slack = 4 * b.margin
        r = room(problem, b.ub, b.lb, slack=slack, delta=delta, margin=b.margin, residual=b.residual) \
            if b.residual == 0.0 else 0.0
        if r is None:
            break
        tol_s = _next_source_tol(tol_s, slack, r, tol)
    if not sound:
        warn_unsound(problem, stacklevel=4)   # warn_unsound < settle_mqm < mqm_bounds < its caller
    return replace(b, seconds=time.perf_counter() - t0, trace=np.concatenate(changes) if trace else None)
