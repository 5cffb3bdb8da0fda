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
from typing import Callable

import numpy as np

from qmanip.bounds.iteration import Bounds, SweepModel, SweepRun, iterate, mqm_from, qm_result
from qmanip.bounds.pruning import bound_scale, policy_gaps, prune_gaps, zero_shot_tolerance
from qmanip.model.problem import Problem
from qmanip.solve.solvers import rounding_allowance

__all__ = ["FIRST_SOURCE_RELATIVE", "SETTLE_EVERY", "SETTLE_MIN_SLOTS", "STAGE_MQM_SWEEPS", "STOPS", "settles",
           "room", "settle_qm", "settle_mqm", "first_source_tol"]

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


def room(model: SweepModel, ub: np.ndarray, lb: np.ndarray, *, slack: float, delta: float, margin: float,
         residual: float) -> float | None:
    """``None`` when no finer computation can change a decision these (widened) bounds make;
    else the slack under which this check could pass (0 when a zero-shot claim is possible).

    ``slack`` bounds how much a finer computation's gap ``G`` (:func:`~qmanip.bounds.pruning.prune_gaps`)
    can exceed this one's; ``margin`` and ``residual`` are these bounds', from which the zero-shot
    tolerance of any finer result is at most :func:`~qmanip.bounds.pruning.zero_shot_tolerance`. Settled
    when every kept pair has ``G + slack <= delta`` and the bounds stay apart by more than that
    tolerance plus the slack on the greedy policy's states (``model.reach``, from ``model.start``)."""
    live = ~model.terminal
    if not live.any():
        return None
    gap = prune_gaps(ub, lb)[live]
    open_ = (gap <= delta) & (gap + slack > delta)
    if open_.any():
        return float((delta - gap[open_]).min())
    meet_tol = zero_shot_tolerance(margin, residual, model.gamma, bound_scale(ub, lb)) + slack
    widest = policy_gaps(model.reach, model.start, ub, lb)[0].max(initial=0.0)
    if widest > meet_tol:
        return None
    return max(0.0, widest * slack / meet_tol)


def settle_qm(model: SweepModel, ub0, lb0, *, sound: bool, run: SweepRun, delta: float = 0.0) -> Bounds:
    """Q-M from ``(ub0, lb0)``, stopped once no decision at ``delta`` can change (module docstring)."""
    g = model.gamma
    step = SETTLE_EVERY
    sweeps = 0
    last_ratio = None
    while True:
        ub, lb, n, change, _ = iterate(model, ub0, lb0, False, replace(run, max_sweeps=min(step, run.max_sweeps - sweeps)))
        del ub0, lb0  # the next stage starts from ub, lb: no third and fourth (S, A) table during the check
        sweeps += n
        if change <= run.tol or sweeps >= run.max_sweeps:
            break
        m = g * change / (1 - g)
        rnd = rounding_allowance(max(ub.max(), -ub.min(), lb.max(), -lb.min()), model.terms, g) + model.rows
        slack = 4 * (m + rnd)
        r = room(model, ub + m + rnd, lb - m - rnd, slack=slack, delta=delta, margin=m + rnd, residual=change)
        if r is None:
            break
        step, last_ratio = _next_check(r, slack, last_ratio, g, run.max_sweeps)
        ub0, lb0 = ub, lb
    return qm_result(model, ub, lb, sweeps=sweeps, change=change, sound=sound, t0=run.t0)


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


def first_source_tol(reward_abs: float, tol: float) -> float:
    """The sources' first tolerance: :data:`FIRST_SOURCE_RELATIVE` of the target reward's scale
    ``reward_abs`` (its largest magnitude over the slots the rows read; at least ``tol``)."""
    return max(max(reward_abs, 1e-300) * FIRST_SOURCE_RELATIVE, tol)


def _next_source_tol(tol_s: float, slack: float, r: float, tol: float) -> float:
    """The next source tolerance: the slack shrinks with it (linearly), aimed at half the room of
    the nearest undecided pair, by a factor between 3 and 1000; ``tol`` once within 100x of it."""
    if r <= 0.0 or slack <= 0.0:  # the bounds may meet, or a pair sits on the threshold: full precision
        return tol
    nxt = tol_s * min(max(0.5 * r / slack, 1e-3), 1 / 3)
    return tol if nxt <= 100 * tol else nxt


def settle_mqm(model: SweepModel, start_at: Callable[[float], tuple], first_tol: float, *, run: SweepRun,
               delta: float = 0.0) -> Bounds:
    """M-Q-M with the sources refined only while a decision at ``delta`` could change (module
    docstring); linear combinations, computed start, support lite model. ``start_at(tol_s)``: the
    start ``(ub0, lb0, margin0, sound)`` from the sources solved to ``tol_s`` (each call continues
    the last one's solve; the front builds it from the Problem), from ``first_tol`` on
    (:func:`first_source_tol`). With ``run.trace``, every stage's M-Q-M changes, in order, are the
    result's ``trace``."""
    changes = []
    tol_s = first_tol
    while True:
        ub0, lb0, margin0, sound = start_at(tol_s)
        # a coarse stage only asks whether the decisions have settled, which needs M-Q-M's exact
        # fixed point: a coarse start can take M-Q-M hundreds of sweeps (10^6-cell grid: 321),
        # so a stage that does not get there within STAGE_MQM_SWEEPS goes to full precision
        final = tol_s <= run.tol
        b = mqm_from(model, ub0, lb0, margin0=margin0, sound=sound,
                     run=run if final else replace(run, max_sweeps=min(run.max_sweeps, STAGE_MQM_SWEEPS)))
        if run.trace:
            changes.append(b.trace)
        if final:
            break
        slack = 4 * b.margin
        r = room(model, b.ub, b.lb, slack=slack, delta=delta, margin=b.margin, residual=b.residual) \
            if b.residual == 0.0 else 0.0
        if r is None:
            break
        tol_s = _next_source_tol(tol_s, slack, r, run.tol)
    return replace(b, seconds=time.perf_counter() - run.t0, trace=np.concatenate(changes) if run.trace else None)
