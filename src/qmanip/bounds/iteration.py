"""Iterating the Q-M and M-Q-M operators to a tolerance, with proven soundness margins.

This module runs the operators of :mod:`qmanip.bounds.operators` to a fixed tolerance and widens the
result by its proven error; :mod:`qmanip.bounds.settle` schedules the same iterations until no pruning
decision can change, and :mod:`qmanip.bounds` is the public front of both.

The margins (the operators themselves are described in :mod:`qmanip.bounds`): Q-M stopped at
change ``eps`` is within ``gamma eps / (1 - gamma)`` of its unique fixed point and is widened by
that; every M-Q-M iterate from a valid start is a valid bound, so only the start's own error (from
the source value iterations) is added. Both add a float-rounding allowance.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np

from qmanip import kernels
from qmanip.bounds.operators import mqm_start, nonlinear_start, qm_start
from qmanip.errors import ApproximateBoundsWarning
from qmanip.model.combine import Linear, Noisy
from qmanip.model.problem import VALUE_LIMIT, Problem
from qmanip.solve.solvers import DEFAULT_TOL, QVariants, _stage, rounding_allowance, source_variants

__all__ = ["Bounds", "initial_bounds", "noise_shifts", "reward_range", "reward_range_start",
           "qm_start_tables", "qm_to_tolerance", "mqm_from", "warn_unsound", "user_start", "row_sum_allowance",
           "covers"]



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
    were refined in stages); otherwise ``None``.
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


def lite_of(problem: Problem, lite_model, allow_unknown: bool = False) -> np.ndarray:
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


def covers(problem: Problem, lite: np.ndarray | None, intervals=None) -> bool:
    """Whether the bounds over ``lite`` (or ``intervals``) can be proven for ``problem``'s own rows:
    a lite model must hold every slot of positive probability of each non-terminal pair it knows
    anything of (a lite backup's max over fewer successors bounds nothing; a pair it knows nothing
    of keeps its start, under ``allow_unknown``), and an interval model must contain every
    live row (each slot inside its interval, or outside every interval's support, ``hi == 0``,
    with that mass within the unseen mass ``miss_hi``). A user's model that fails makes the
    result ``sound=False``."""
    if intervals is not None:
        live = ~problem.terminal
        p = problem.prob
        outside = (intervals.hi == 0.0) & (p > 0)
        inside = ((p >= intervals.lo) & (p <= intervals.hi)) | outside
        unseen = np.where(outside, p, 0.0).sum(axis=2)
        ok = inside.all(axis=2) & (unseen <= intervals.miss_hi)
        return bool(ok[live].all())
    if lite is None or lite is problem.lite_model:
        return True
    # a pair with no known successor (allow_unknown) keeps its start, which qm_start_tables sizes
    # over the problem's own slots too
    missing = problem.read_slots() & ~lite & lite.any(axis=2)[:, :, None]
    return not bool(missing.any())


def user_start(problem: Problem, start, field: str = "start", *, bound: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """A user's start ``(ub0, lb0)``, each broadcast to ``(S, A)`` float64 and checked before any
    work: finite and small enough for float64's room; with ``bound`` (a start taken as a proven
    bound of Q*, M-Q-M's) also ``lb0 <= ub0`` at every non-terminal pair. Terminal rows are read
    as 0 whatever the start holds there."""
    try:
        ub0, lb0 = start
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{field}: expected a pair (ub0, lb0)") from exc
    shape = (problem.S, problem.A)
    out = []
    for name, x in (("ub0", ub0), ("lb0", lb0)):
        x = np.asarray(x, dtype=np.float64)
        if x.shape != shape:
            try:
                x = np.broadcast_to(x, shape)
            except ValueError:
                raise ValueError(f"{field}.{name}: shape {x.shape} does not broadcast to (S, A) = {shape}") from None
        x = np.ascontiguousarray(x)  # the kernels copy their start; no copy needed here
        with np.errstate(invalid="ignore"):
            hi, lo = float(x.max()), float(x.min())
        if not (np.isfinite(hi) and np.isfinite(lo)):
            bad = np.argwhere(~np.isfinite(x))[0]
            raise ValueError(f"{field}.{name}[{bad[0]}, {bad[1]}]: {float(x[tuple(bad)])!r} is not finite")
        if max(hi, -lo) > VALUE_LIMIT * (1 - problem.gamma):
            raise ValueError(f"{field}.{name}: values up to {max(hi, -lo):.3g} leave no room in float64 for the "
                             f"backups and margins (at most {VALUE_LIMIT * (1 - problem.gamma):.3g} at gamma "
                             f"{problem.gamma!r})")
        out.append(x)
    ub0, lb0 = out
    if not bound:
        return ub0, lb0
    crossed = (lb0 > ub0) & ~problem.terminal[:, None]
    if crossed.any():
        s, a = map(int, np.argwhere(crossed)[0])
        raise ValueError(f"{field}: lb0[{s}, {a}] = {float(lb0[s, a])!r} is above ub0[{s}, {a}] = {float(ub0[s, a])!r}; a start "
                         f"must hold lb0 <= Q* <= ub0")
    return ub0, lb0


def reward_range(rewards: np.ndarray, where: np.ndarray | None = None) -> tuple[float, float]:
    """``(min, max)`` of ``rewards`` (of the entries where ``where`` is True, read in place:
    ``rewards[where]`` would copy a 10^6-state problem's 648 MB target reward); ``(inf, -inf)``
    when there are none."""
    r = np.asarray(rewards, dtype=np.float64)
    if r.size == 0 or (where is not None and not where.any()):
        return np.inf, -np.inf
    w = True if where is None else where
    return float(r.min(where=w, initial=np.inf)), float(r.max(where=w, initial=-np.inf))


def reward_range_start(rewards: np.ndarray, gamma: float, high: float = 0.0, low: float = 0.0,
                       where: np.ndarray | None = None) -> tuple[float, float]:
    """:func:`~qmanip.bounds.operators.qm_start` over the range of ``rewards`` (:func:`reward_range`, ``where`` as
    there); no rewards count as ``[0, 0]``."""
    return _start_over(*reward_range(rewards, where), gamma, high, low)


def _start_over(lo: float, hi: float, gamma: float, high: float, low: float) -> tuple[float, float]:
    """:func:`~qmanip.bounds.operators.qm_start` of the reward range ``[lo, hi]``; an empty one (``lo > hi``) counts as ``[0, 0]``."""
    if lo > hi:
        lo = hi = 0.0
    return qm_start(lo, hi, gamma, high, low)


def noise_free(problem: Problem):
    """``problem``'s combination without its noise: a :class:`Noisy` one's ``base``, any other as it is."""
    c = problem.combination
    return c.base if isinstance(c, Noisy) else c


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
        # Q* includes the first reward and then up to c/(1-c) more discounted steps (c the stored
        # rows' contraction, gamma when they sum to 1): the extreme noise contribution is h * N
        # with h in [1, 1/(1-c)].
        high, low = noise_shifts(problem)
        c = problem.contraction
        return (1 / (1 - c) if high > 0 else 1.0), (1 / (1 - c) if low < 0 else 1.0), True
    raise ValueError(f"noise_horizon: expected 'infinite' or 'episode', got {noise_horizon!r}")


def initial_bounds(problem: Problem, variants: QVariants | None = None, *, tol: float = DEFAULT_TOL,
                   noise_horizon: str = "infinite", progress=None,
                   widening: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """M-Q-M start from the sources' Q-variants (paper, "Initializing the Bounds").

    Linear ``sum_i c_i R_i``: ``UB0 = sum_i c_i X_i`` and
    ``LB0 = max_i [c_i X_i + sum_{j != i} c_j Y_j]`` with ``X = Q*, Y = Q^mu`` where
    ``c >= 0`` and ``X = Q^mu, Y = Q*`` where ``c < 0`` (``c Q*_R = |c| Q^mu_{-R}``, Lemma 1).
    Monotone nonlinear ``f``: ``UB0 = f(Q*_{|R_1|}, ...)``, ``LB0 = -UB0``. That start is
    approximate (``sound=False``), and its margin is the float-rounding allowance only: it
    carries no error from the source value iterations, since it is not a proven bound anyway.
    Noisy: shifted by ``high * h`` and ``low * h``.

    ``widening`` ``(D_star, D_mu)`` ``(n, S, A)`` (linear only): each source's ``Q*`` lies within
    ``D_star`` of ``variants.q_star`` and its ``Q^mu`` within ``D_mu`` of ``variants.q_mu`` (a change of
    dynamics, :func:`qmanip.bounds.shift.variant_widening`); UB0 is built from the upper ends and each
    LB0 term from the lower ends.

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
        if widening is None:
            ub0, lb0 = mqm_start(c, variants.q_star, variants.q_mu)
        else:  # q + sign(c) D gives each term's upper end, q - sign(c) D its lower end
            sign = np.where(c < 0, -1.0, 1.0)[:, None, None]
            d_star, d_mu = widening
            ub0 = mqm_start(c, variants.q_star + sign * d_star, variants.q_mu + sign * d_mu)[0]
            lb0 = mqm_start(c, variants.q_star - sign * d_star, variants.q_mu - sign * d_mu)[1]
        err = np.maximum(variants.error_star, variants.error_mu)
        margin = float((np.abs(c) * err).sum())
        sound = True
    else:
        if widening is not None:
            raise ValueError("shift: a change of dynamics needs a linear combination (the nonlinear start is not "
                             "a proven bound to widen)")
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


def lite_reward_model(problem: Problem, lite: np.ndarray) -> kernels.LiteModel:
    """The :class:`~qmanip.kernels.LiteModel` of ``problem``'s target over ``lite``. A linear
    target (noisy or not) of one or two sources is read from the source rewards and the weights,
    never materialised as an ``(S, A, K)`` array (at 10^6 states that array is 0.28x the
    problem's; the sweep streams one more array and took 6% longer at 10^6 random states, the
    same on the 10^6-cell grid); its value per slot is :attr:`Problem.target_reward`'s, bit for
    bit. Any other target, or one already materialised, reads that array."""
    base = noise_free(problem)
    if isinstance(base, Linear) and len(base.weights) <= 2 and "target_reward" not in problem.__dict__:
        return kernels.lite_model(problem.next_state, lite, problem.source_rewards, problem.terminal,
                                   weights=np.asarray(base.weights, dtype=np.float64))
    return kernels.lite_model(problem.next_state, lite, problem.target_reward, problem.terminal)


def target_range(problem: Problem, where: np.ndarray) -> tuple[float, float]:
    """``(min, max)`` of the target reward over the slots ``where`` (bool ``(S, A, K)``), as
    :func:`reward_range` of :attr:`Problem.target_reward` but, for a linear target not yet
    materialised, in blocks of states: no ``(S, A, K)`` array (a block's values are the whole
    array's, bit for bit)."""
    base = noise_free(problem)
    if not isinstance(base, Linear) or "target_reward" in problem.__dict__:
        return reward_range(problem.target_reward, where)
    lo, hi = np.inf, -np.inf
    step = max(1, TARGET_BLOCK_SLOTS // max(1, problem.A * problem.K))
    for first in range(0, problem.S, step):
        block = slice(first, first + step)
        b_lo, b_hi = reward_range(base(problem.source_rewards[:, block]), where[block])
        lo, hi = min(lo, b_lo), max(hi, b_hi)
    return lo, hi


def target_abs_max(problem: Problem, where: np.ndarray) -> float:
    """``max |target reward|`` over the slots ``where`` (0 if none), from :func:`target_range`."""
    lo, hi = target_range(problem, where)
    return 0.0 if lo > hi else max(hi, -lo, 0.0)


def target_range_start(problem: Problem, where: np.ndarray) -> tuple[float, float]:
    """Q-M's reward-range start :func:`reward_range_start` of the target reward over ``where``,
    noise included, read through :func:`target_range`."""
    high, low = noise_shifts(problem)
    return _start_over(*target_range(problem, where), problem.contraction, high, low)


#: Slots per block of :func:`target_range`.
TARGET_BLOCK_SLOTS = 1 << 20


def iterate(problem, lite, ub0, lb0, monotone, *, tol, max_sweeps, trace=False, intervals=None, progress=None):
    """``(ub, lb, sweeps, last change, trace)``: Q-M (M-Q-M when ``monotone``) sweeps from
    ``(ub0, lb0)`` until a sweep changes the bounds by at most ``tol``, unwidened."""
    stage = (f"{getattr(intervals, 'stage', 'interval')} " if intervals is not None else "") + \
        ("M-Q-M" if monotone else "Q-M")
    high, low = noise_shifts(problem)
    S, A, K = problem.next_state.shape
    nchunks = kernels.chunks_for(S, A, K)
    tr = np.zeros(max_sweeps if trace else 0)
    if intervals is not None:  # an IntervalModel, or a model that builds its own kernel arrays (an L1 ball)
        arrays = intervals.arrays(problem) if hasattr(intervals, "arrays") else \
            kernels.interval_arrays(problem.next_state, intervals.lo, intervals.hi, intervals.miss_hi,
                                    problem.target_reward, problem.terminal)
        params = kernels.BoundParams(problem.gamma, float(high), float(low), bool(monotone), float(intervals.r_lo),
                                      float(intervals.r_hi))
        ub, lb, sweeps, change = kernels.bound_iterate(arrays, params, ub0, lb0, float(tol), int(max_sweeps),
                                                        nchunks, tr, progress=_stage(progress, stage))
        return ub, lb, int(sweeps), float(change), tr[:sweeps]
    model = lite_reward_model(problem, lite)
    params = kernels.BoundParams(problem.gamma, float(high), float(low), bool(monotone))
    ub, lb, sweeps, change = kernels.bound_iterate(model, params, ub0, lb0, float(tol), int(max_sweeps), nchunks,
                                                    tr, progress=_stage(progress, stage))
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
    (R + N) / (1 - c)`` (``R`` the largest ``|target reward|`` the rows read, ``N`` the noise bound,
    ``c`` :attr:`Problem.contraction`; an interval model's unseen rewards ``r_lo``, ``r_hi`` count
    in ``R``, since the dual's slopes are the items' values). Through the gamma-contraction of the
    lite operators that is at most ``d M / (1 - gamma)`` in the bounds; doubled for the rounding
    of this very sum. 0 (no pass over the rewards) when ``d`` is 0."""
    d = problem.row_sum_error
    if d == 0.0:
        return 0.0
    r = target_abs_max(problem, problem.read_slots())
    if intervals is not None:
        r = max(r, abs(float(intervals.r_lo)), abs(float(intervals.r_hi)))
    high, low = noise_shifts(problem)
    r += max(abs(high), abs(low))
    return 2.0 * d * r / ((1.0 - problem.contraction) * (1.0 - problem.gamma))


def widen(problem: Problem, ub: np.ndarray, lb: np.ndarray, error: float, intervals,
          rows: float | None = None) -> float:
    """Widen ``ub``/``lb`` in place by ``error`` plus the float-rounding allowance of the
    backups and :func:`row_sum_allowance` (``rows``, computed when None); terminal rows stay
    exactly 0. Returns the total widening."""
    terms = rounding_terms(problem, intervals)
    scale = max(ub.max(), -ub.min(), lb.max(), -lb.min())
    rows = row_sum_allowance(problem, intervals) if rows is None else rows
    margin = error + rounding_allowance(scale, terms, problem.gamma) + rows
    live = (~problem.terminal)[:, None]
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


def qm_start_tables(problem: Problem, start, lite: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(ub0, lb0, sound)``: Q-M's start, the user's ``start`` or the reward-range start of the
    target reward over ``lite``'s slots (noise included). A user start is unchecked where a pair
    has no known successor (it keeps its start there), so the result is then not proven sound."""
    if start is None:  # over the lite model's slots and the problem's own (a pair lite knows nothing of)
        where = problem.read_slots(lite) if lite is problem.lite_model else problem.read_slots(lite) | problem.read_slots()
        u, l = target_range_start(problem, where)
        return np.full((problem.S, problem.A), u), np.full((problem.S, problem.A), l), True
    unknown = bool((~lite.any(axis=2) & ~problem.terminal[:, None]).any())
    ub0, lb0 = user_start(problem, start, bound=False)
    return ub0, lb0, not unknown


def qm_to_tolerance(problem: Problem, lite, ub0, lb0, *, sound: bool, tol: float, max_sweeps: int, intervals=None,
                    progress=None, t0: float) -> Bounds:
    """Q-M from ``(ub0, lb0)`` until a sweep changes the bounds by at most ``tol``, widened by the
    iterate's proven distance to the fixed point, ``gamma change / (1 - gamma)``, and rounding."""
    ub, lb, sweeps, change, _ = iterate(problem, lite, ub0, lb0, False, tol=tol, max_sweeps=max_sweeps,
                                        intervals=intervals, progress=progress)
    return qm_result(problem, ub, lb, sweeps=sweeps, change=change, sound=sound, intervals=intervals, t0=t0)


def qm_result(problem: Problem, ub, lb, *, sweeps: int, change: float, sound: bool, intervals, t0: float,
              rows: float | None = None) -> Bounds:
    """The :class:`Bounds` of a Q-M iterate ``(ub, lb)`` (widened in place; ``rows`` as :func:`widen`)."""
    g = problem.gamma
    margin = widen(problem, ub, lb, g * change / (1 - g), intervals, rows)
    return Bounds(ub=ub, lb=lb, method="qm" if intervals is None else "iqm", iterations=sweeps, residual=change,
                  margin=margin, sound=sound, seconds=time.perf_counter() - t0)


def mqm_from(problem, lite, ub0, lb0, *, margin0, sound, tol, max_sweeps, trace=False, intervals=None, progress=None,
             t0):
    """M-Q-M iterated from ``(ub0, lb0)``, whose own error is ``margin0``, widened by the rounding
    allowance: a :class:`Bounds` (with the change of every sweep in ``trace`` when asked)."""
    ub, lb, sweeps, change, tr = iterate(problem, lite, ub0, lb0, True, tol=tol, max_sweeps=max_sweeps, trace=trace,
                                         intervals=intervals, progress=progress)
    rounding = widen(problem, ub, lb, 0.0, intervals)
    return Bounds(ub=ub, lb=lb, method="mqm" if intervals is None else "imqm", iterations=sweeps, residual=change,
                  margin=float(margin0 + rounding), sound=sound, seconds=time.perf_counter() - t0,
                  trace=tr.copy() if trace else None)


def warn_unsound(problem: Problem, stacklevel: int = 4) -> None:
    """Warn that M-Q-M's start is not proven (``stacklevel`` 4: the caller of ``mqm_bounds``)."""
    why = ("the nonlinear initialisation f(Q*_|R|) is approximate"
           if not isinstance(noise_free(problem), Linear)
           else "the episode noise horizon does not bound the infinite-horizon Q*")
    warnings.warn(f"M-Q-M bounds are not proven sound: {why}; optimal actions may be pruned",
                  ApproximateBoundsWarning, stacklevel=stacklevel)


