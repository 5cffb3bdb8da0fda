"""Iterating the Q-M and M-Q-M operators to a tolerance, with proven soundness margins.

This module runs the operators of :mod:`qmanip.bounds.operators` to a fixed tolerance and widens the
result by its proven error; :mod:`qmanip.bounds.settle` schedules the same iterations until no pruning
decision can change, and :mod:`qmanip.bounds` is the public front of both.

A :class:`~qmanip.Problem` becomes a :class:`SweepModel` once, at the front (:func:`sweep_model`):
the target's kernel record, the constants of one backup, and the two allowances that size the
margins (the float-rounding terms of one backup and the row-sum allowance), computed there beside
the record they size. Below that line the sweeps read the record, never the Problem; how long
they run travels as a :class:`SweepRun`.

The margins (the operators themselves are described in :mod:`qmanip.bounds`): Q-M stopped at
change ``eps`` is within ``gamma eps / (1 - gamma)`` of its unique fixed point and is widened by
that; every M-Q-M iterate from a valid start is a valid bound, so only the start's own error (from
the source value iterations) is added. Both add a float-rounding allowance.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from qmanip import kernels
from qmanip.bounds.start import lite_reward_model, noise_shifts, target_abs_max
from qmanip.model.problem import Problem
from qmanip.solve.solvers import _stage, rounding_allowance

__all__ = ["Bounds", "SweepModel", "SweepRun", "sweep_model", "iterate", "rounding_terms", "row_sum_allowance",
           "widen", "check_stop", "qm_to_tolerance", "qm_result", "mqm_from"]


@dataclass(frozen=True, eq=False)
class Bounds:
    """Upper and lower bounds of the target Q*.

    ``ub``, ``lb``: float64 ``(S, A)``, already widened by ``margin``. ``iterations``: sweeps
    run; ``residual``: sup-norm change of the last sweep; ``margin``: total widening applied
    (proven error of the computation plus a float-rounding allowance); ``sound``: whether
    ``lb <= Q* <= ub`` is proven (False for the approximate nonlinear initialisation);
    ``seconds``: wall time including the source value iterations. After a change of dynamics
    (``mqm_bounds(..., shift=)``), ``shift`` is the largest L1 shift allowed for,
    ``shift_margin`` the largest widening of the start it caused (per pair, on top of ``margin``),
    and ``shift_support`` the successors the target was allowed: ``"listed"`` (the problem's lite
    model: the target moves probability only among the successors it lists), ``"any"`` (to any
    state) or ``"measured"`` (the target itself was given: its own support), and ``shift_sweep``
    how M-Q-M swept it (``"support"`` or ``"ball"``); otherwise ``None``, 0, ``None`` and ``None``. ``trace``: with ``mqm_bounds(..., trace=True)``, the sup-norm change
    of every M-Q-M sweep run, float64 ``(iterations,)`` (every stage's, in order, when the sources
    were refined in stages); otherwise ``None``. ``provenance``: with ``mqm_bounds(..., solved=)``,
    where each start bound came from (:func:`~qmanip.bounds.preferences.preference_start`:
    ``ub_from``/``decompositions`` and ``lb_from``, -1 where M-Q-M's start from the sources was
    tighter, and ``swept``, bool ``(S, A)``, where the sweeps tightened a bound beyond its start);
    otherwise ``None``.
    """

    ub: np.ndarray
    lb: np.ndarray
    method: str
    iterations: int
    residual: float
    margin: float
    sound: bool
    seconds: float
    shift: float | None = None
    shift_margin: float = 0.0
    trace: np.ndarray | None = None
    shift_support: str | None = None
    shift_sweep: str | None = None
    provenance: dict | None = None

    @property
    def gap(self) -> np.ndarray:
        return self.ub - self.lb

    def __iter__(self):
        """``b, changes = mqm_bounds(..., trace=True)``, the tuple it returned before 0.2: a
        deprecation shim (the trace is ``b.trace`` now)."""
        from qmanip._deprecate import warn_once

        warn_once("Bounds.__iter__", "mqm_bounds(..., trace=True) returns Bounds; read the changes from "
                  "its .trace instead of unpacking a pair")
        return iter((self, self.trace))


@dataclass(frozen=True, eq=False)
class SweepRun:
    """How long the sweeps run: until a sweep changes the bounds by at most ``tol``, or after
    ``max_sweeps``; with ``trace``, the change of every sweep is kept; ``progress(stage, sweeps,
    change)``, if given, is called every few sweeps; ``t0``: the ``time.perf_counter()`` the
    result's ``seconds`` count from (the call at the front)."""

    tol: float
    max_sweeps: int
    t0: float
    trace: bool = False
    progress: Callable | None = None


@dataclass(frozen=True, eq=False)
class SweepModel:
    """The target as the bound sweeps read it, built once from a Problem by :func:`sweep_model`.

    ``arrays``: the kernel record (:class:`~qmanip.kernels.LiteModel` on a lite model,
    :class:`~qmanip.kernels.IntervalArrays` on an interval model, or a model's own record, such as
    an L1 ball's :class:`~qmanip.kernels.BallArrays`); ``gamma``; ``high``, ``low``: the noise
    shifts of the UB and LB backups; ``r_lo``, ``r_hi``: the range of the rewards an interval
    model's unseen mass may pay (0 on a lite model); ``terminal`` bool ``(S,)``; ``shape``
    ``(S, A, K)``: the problem's slots (they size the state chunks); ``interval``: whether the
    sweeps are interval sweeps (methods ``iqm``/``imqm``); ``stage``: the progress label's prefix.
    The margins' sizes: ``terms``, the rounding terms of one backup (:func:`rounding_terms`);
    ``rows``, what the lite backups may miss of rows that do not sum to exactly 1
    (:func:`row_sum_allowance`).
    ``reach``: ``(next_state, lite, terminal)`` of the problem's own lite model and ``start``
    bool ``(S,)``, the states of positive start mass: where the greedy policy's gaps are read
    (:func:`~qmanip.bounds.pruning.policy_gaps`)."""

    arrays: object
    gamma: float
    high: float
    low: float
    r_lo: float
    r_hi: float
    terminal: np.ndarray
    shape: tuple[int, int, int]
    interval: bool
    stage: str
    terms: int
    rows: float
    reach: tuple
    start: np.ndarray

    def params(self, monotone: bool) -> kernels.BoundParams:
        """The kernels' :class:`~qmanip.kernels.BoundParams` of an M-Q-M (``monotone``) or Q-M sweep."""
        if self.interval:
            return kernels.BoundParams(self.gamma, self.high, self.low, bool(monotone), self.r_lo, self.r_hi)
        return kernels.BoundParams(self.gamma, self.high, self.low, bool(monotone))


def sweep_model(problem: Problem, lite: np.ndarray | None, intervals=None) -> SweepModel:
    """``problem``'s :class:`SweepModel` over the lite model ``lite`` (bool ``(S, A, K)``), or over
    ``intervals`` (an :class:`~qmanip.bounds.intervals.IntervalModel`, or a model with its own
    ``arrays(problem)``, such as :class:`~qmanip.bounds.shift.BallModel`)."""
    high, low = noise_shifts(problem)
    if intervals is not None:
        arrays = intervals.arrays(problem) if hasattr(intervals, "arrays") else \
            kernels.interval_arrays(problem.next_state, intervals.lo, intervals.hi, intervals.miss_hi,
                                    problem.target_reward, problem.terminal)
        r_lo, r_hi = float(intervals.r_lo), float(intervals.r_hi)
        stage = f"{getattr(intervals, 'stage', 'interval')} "
    else:
        arrays = lite_reward_model(problem, lite)
        r_lo = r_hi = 0.0
        stage = ""
    return SweepModel(
        arrays=arrays, gamma=problem.gamma, high=float(high), low=float(low), r_lo=r_lo, r_hi=r_hi,
        terminal=problem.terminal, shape=problem.next_state.shape, interval=intervals is not None, stage=stage,
        terms=rounding_terms(problem, intervals), rows=row_sum_allowance(problem, intervals),
        reach=kernels.read_only(problem.next_state, problem.lite_model, problem.terminal),
        start=problem.initial > 0)


def iterate(model: SweepModel, ub0, lb0, monotone: bool, run: SweepRun):
    """``(ub, lb, sweeps, last change, trace)``: Q-M (M-Q-M when ``monotone``) sweeps of ``model``
    from ``(ub0, lb0)`` until a sweep changes the bounds by at most ``run.tol``, unwidened."""
    stage = model.stage + ("M-Q-M" if monotone else "Q-M")
    tr = np.zeros(run.max_sweeps if run.trace else 0)
    ub, lb, sweeps, change = kernels.bound_iterate(model.arrays, model.params(monotone), ub0, lb0, float(run.tol),
                                                    int(run.max_sweeps), kernels.chunks_for(*model.shape), tr,
                                                    progress=_stage(run.progress, stage))
    return ub, lb, int(sweeps), float(change), tr[:sweeps]


def rounding_terms(problem: Problem, intervals) -> int:
    """The terms of one backup for :func:`~qmanip.solve.rounding_allowance`: 2 for a Q-M or
    M-Q-M backup (a max or min of two), ``4 K + 10`` for an interval backup: the lower ends'
    sum of ``K + 1`` products, the LP dual's chosen candidate (``kernels.interval_mass``:
    ``K + 3`` roundings of a value at most 3 times the scale) and the final addition, which
    with the allowance's own 2 make ``4 (K + 3)``; an L1-ball backup (a model with its own slots,
    ``intervals.K`` of them: the centre's sum, the moved mass's and the missing mass's) is priced
    the same over its slots."""
    if intervals is None:
        return 2
    return 4 * int(getattr(intervals, "K", problem.K)) + 10


def row_sum_allowance(problem: Problem, intervals=None) -> float:
    """What the lite-model backups may miss of the stored rows' backups: ``2 d M / (1 - gamma)``.

    A lite backup reads a row as a distribution: ``max_k B_k`` bounds ``sum_k p_k B_k`` when
    ``sum_k p_k = 1``. The stored rows sum to 1 within ``d`` = :attr:`Problem.row_sum_error`
    (exact arithmetic), so at Q* each backup may miss by ``d |max_k B_k|``, with ``|B_k| <= M =
    (R + N) / (1 - c)`` (``R`` the largest ``|target reward|`` the rows read, ``N`` the noise bound, ``c`` :attr:`Problem.contraction`; an interval model's unseen
    rewards ``r_lo``, ``r_hi`` count in ``R``, since the dual's slopes are the items' values).
    Through the gamma-contraction of the lite operators that is at most ``d M / (1 - gamma)`` in
    the bounds; doubled for the rounding of this very sum. 0 (no pass over the rewards) when ``d``
    is 0."""
    d = problem.row_sum_error
    if d == 0.0:
        return 0.0
    r = target_abs_max(problem, problem.read_slots())
    if intervals is not None:
        r = max(r, abs(float(intervals.r_lo)), abs(float(intervals.r_hi)))
    high, low = noise_shifts(problem)
    r += max(abs(high), abs(low))
    return 2.0 * d * r / ((1.0 - problem.contraction) * (1.0 - problem.gamma))


def widen(model: SweepModel, ub: np.ndarray, lb: np.ndarray, error: float) -> float:
    """Widen ``ub``/``lb`` in place by ``error`` plus ``model``'s float-rounding allowance of the
    backups (its ``terms``) and its row-sum allowance (``rows``); terminal rows stay exactly 0.
    Returns the total widening."""
    scale = max(ub.max(), -ub.min(), lb.max(), -lb.min())
    margin = error + rounding_allowance(scale, model.terms, model.gamma) + model.rows
    live = (~model.terminal)[:, None]
    ub += margin * live
    lb -= margin * live
    return float(margin)


def check_stop(tol, max_sweeps):
    tol = float(tol)
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol: expected a finite number > 0, got {tol!r}")
    if int(max_sweeps) < 1:
        raise ValueError(f"max_sweeps: expected an integer >= 1, got {max_sweeps!r}")
    return tol, int(max_sweeps)


def qm_to_tolerance(model: SweepModel, ub0, lb0, *, sound: bool, run: SweepRun) -> Bounds:
    """Q-M from ``(ub0, lb0)`` until a sweep changes the bounds by at most ``run.tol``, widened by the
    iterate's proven distance to the fixed point, ``gamma change / (1 - gamma)``, and rounding."""
    ub, lb, sweeps, change, _ = iterate(model, ub0, lb0, False, run)
    return qm_result(model, ub, lb, sweeps=sweeps, change=change, sound=sound, t0=run.t0)


def qm_result(model: SweepModel, ub, lb, *, sweeps: int, change: float, sound: bool, t0: float) -> Bounds:
    """The :class:`Bounds` of a Q-M iterate ``(ub, lb)`` (widened in place)."""
    g = model.gamma
    margin = widen(model, ub, lb, g * change / (1 - g))
    return Bounds(ub=ub, lb=lb, method="iqm" if model.interval else "qm", iterations=sweeps, residual=change,
                  margin=margin, sound=sound, seconds=time.perf_counter() - t0)


def mqm_from(model: SweepModel, ub0, lb0, *, margin0: float, sound: bool, run: SweepRun) -> Bounds:
    """M-Q-M iterated from ``(ub0, lb0)``, whose own error is ``margin0``, widened by the rounding
    allowance: a :class:`Bounds` (with the change of every sweep in ``trace`` when ``run.trace``)."""
    ub, lb, sweeps, change, tr = iterate(model, ub0, lb0, True, run)
    rounding = widen(model, ub, lb, 0.0)
    return Bounds(ub=ub, lb=lb, method="imqm" if model.interval else "mqm", iterations=sweeps, residual=change,
                  margin=float(margin0 + rounding), sound=sound, seconds=time.perf_counter() - run.t0,
                  trace=tr.copy() if run.trace else None)


def __getattr__(name: str):
    """The start's helpers (:mod:`qmanip.bounds.start`) were defined here before 0.2: a deprecation
    shim for one release."""
    from qmanip.bounds import start

    if name in start.__all__:
        from qmanip._deprecate import warn_once

        warn_once(f"iteration.{name}", f"qmanip.bounds.iteration.{name} is now qmanip.bounds.start.{name}")
        return getattr(start, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
