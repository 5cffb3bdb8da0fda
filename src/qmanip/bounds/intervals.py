"""Interval lite models: per-successor probability intervals ``[p_lo, p_hi]``, and the interval
Q-M / M-Q-M operators that use them (beyond the paper; issue "interval lite models").

The support-only lite model is the special case ``[0, 1]`` on every reachable slot (and the
operators then equal the paper's exactly); the exact model is ``p_lo = p_hi = p`` (and both
bounds converge to Q*, zero-shot on stochastic MDPs). In between, the upper backup is the
largest expected backed-up value over all distributions inside the intervals, the lower
backup the smallest. That is the small LP of interval value iteration: start from ``p_lo``,
then give the remaining mass to the successors in order of their value, best first for the
upper bound, worst first for the lower (the classic greedy solution). The kernels solve it by
its dual at every candidate threshold, which needs no sort (``qmanip.kernels.intervals.interval_mass``).

An interval model may also give each state-action an *unseen* mass ``[0, miss_hi]``: the
probability of successors never observed (count-based intervals). Its backed-up value is
bounded by the extremes ``r_hi + gamma max V_UB`` and ``r_lo + gamma min V_LB``, where
``[r_lo, r_hi]`` bounds the rewards of unseen transitions (by default the range of the
memorised ones: an assumption the caller states).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from qmanip._defaults import DEFAULT_FAILURE_PROB, DEFAULT_WIDTH
from qmanip._deprecate import renamed
from qmanip.errors import ProblemError
from qmanip.model.problem import Problem

__all__ = ["IntervalModel", "count_intervals", "SUM_TOL", "DEFAULT_WIDTH", "DEFAULT_FAILURE_PROB"]

#: Tolerance of ``sum p_lo <= 1 <= sum p_hi`` (float rounding of user-built intervals).
SUM_TOL = 1e-9



@dataclass(frozen=True, eq=False)
class IntervalModel:
    """Per-slot probability intervals ``lo <= p <= hi``, float64 ``(S, A, K)``.

    ``miss_hi`` ``(S, A)``: upper bound of the mass on successors outside the slots (0 for
    models of a known support). ``r_lo``, ``r_hi``: reward bounds of those unseen transitions.
    Validated against ``problem``: ``0 <= lo <= hi <= 1`` and, on every non-terminal pair,
    ``sum lo <= 1 <= sum hi + miss_hi``.
    """

    lo: np.ndarray
    hi: np.ndarray
    miss_hi: np.ndarray
    r_lo: float = 0.0
    r_hi: float = 0.0
    name: str = "intervals"

    def validate(self, problem: Problem) -> "IntervalModel":
        shape = problem.next_state.shape
        for field in ("lo", "hi"):
            a = getattr(self, field)
            if not isinstance(a, np.ndarray) or a.shape != shape or a.dtype != np.float64:
                raise ProblemError(f"intervals.{field}: expected float64 array of shape {shape}")
            bad = ~np.isfinite(a)
            if bad.any():
                raise ProblemError(f"intervals.{field}{_idx(bad)}: not finite")
        if self.miss_hi.shape != shape[:2]:
            raise ProblemError(f"intervals.miss_hi: expected shape {shape[:2]}, got {self.miss_hi.shape}")
        checks = [(self.lo < 0, "lo", "below 0"), (self.hi > 1, "hi", "above 1"), (self.lo > self.hi, "lo", "above hi")]
        for bad, field, what in checks:
            if bad.any():
                raise ProblemError(f"intervals.{field}{_idx(bad)}: {what}")
        if ((self.miss_hi < 0) | (self.miss_hi > 1)).any():
            raise ProblemError(f"intervals.miss_hi{_idx((self.miss_hi < 0) | (self.miss_hi > 1))}: not in [0, 1]")
        live = ~problem.terminal[:, None]
        slo = self.lo.sum(axis=2)
        shi = self.hi.sum(axis=2) + self.miss_hi
        bad = (slo > 1 + SUM_TOL) & live
        if bad.any():
            raise ProblemError(f"intervals.lo{_idx(bad)}: sums to {float(slo[_first(bad)]):.6g} > 1")
        bad = (shi < 1 - SUM_TOL) & live
        if bad.any():
            raise ProblemError(f"intervals.hi{_idx(bad)}: sums to {float(shi[_first(bad)]):.6g} < 1")
        if not (math.isfinite(self.r_lo) and math.isfinite(self.r_hi) and self.r_lo <= self.r_hi):
            raise ProblemError(f"intervals.r_lo/r_hi: expected finite r_lo <= r_hi, got {self.r_lo}, {self.r_hi}")
        return self

    def contains(self, prob: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """Bool ``(S, A)``: every slot's probability lies inside its interval."""
        return ((prob >= self.lo - tol) & (prob <= self.hi + tol)).all(axis=2)

    # ---- constructors ------------------------------------------------------------------
    @classmethod
    def support(cls, problem: Problem, lite_model: np.ndarray | None = None) -> "IntervalModel":
        """``[0, 1]`` on reachable slots: the paper's lite model."""
        m = problem.lite_model if lite_model is None else lite_model
        return cls(np.zeros(m.shape), m.astype(np.float64), np.zeros(m.shape[:2]), name="support").validate(problem)

    @classmethod
    def exact(cls, problem: Problem) -> "IntervalModel":
        """``p_lo = p_hi = p``: the full model (terminal rows, never read, hold 0)."""
        p = _live_rows(problem)
        return cls(p, p.copy(), np.zeros(p.shape[:2]), name="exact").validate(problem)

    @classmethod
    def widened(cls, problem: Problem, width: float) -> "IntervalModel":
        """``[p - width, p + width]`` clipped to ``[0, 1]`` on reachable slots (0 elsewhere):
        the exact probabilities rounded outward to a precision ``width``."""
        width = float(width)
        if not (math.isfinite(width) and width >= 0):
            raise ValueError(f"width: expected a finite number >= 0, got {width!r}")
        p = _live_rows(problem)
        reach = p > 0
        lo = np.where(reach, np.maximum(p - width, 0.0), 0.0)
        hi = np.where(reach, np.minimum(p + width, 1.0), 0.0)
        return cls(lo, hi, np.zeros(p.shape[:2]), name=f"width {width:g}").validate(problem)


@renamed(delta="failure_prob")
def count_intervals(problem: Problem, counts: np.ndarray, failure_prob: float = DEFAULT_FAILURE_PROB, rewards: np.ndarray | None = None,
                    reward_bounds: tuple[float, float] | None = None, known: np.ndarray | None = None,
                    support: np.ndarray | None = None) -> IntervalModel:
    """Intervals from transition counts ``n(s, a, k)`` ``(S, A, K)`` that hold simultaneously
    with probability at least ``1 - failure_prob``.

    For a pair tried ``n`` times, each observed slot with ``n_k`` hits gets the exact
    (Clopper-Pearson) binomial interval at level ``1 - failure_prob / M``, and the successors never
    observed share an *unseen* mass bounded by ``1 - (failure_prob / M)^(1/n)`` (the largest mass
    that is missed ``n`` times in a row with probability ``>= failure_prob / M``); ``M`` counts
    every interval over all pairs (observed slots plus one unseen mass per tried pair), so by
    the union bound all hold together with probability ``>= 1 - failure_prob``. A pair never tried
    gets unseen mass ``[0, 1]``. ``known`` (bool ``(S, A, K)``, default: observed) marks the
    slots whose reward is known; observed slots outside it join the unseen mass (their
    Clopper-Pearson upper ends are added to it). Unseen transitions' rewards are bounded by
    ``reward_bounds`` (default: the range of the target reward over known slots, from
    ``rewards`` or the problem's): an assumption the caller makes.

    With ``support`` (bool ``(S, A, K)``: a lite model known to contain every successor, as
    in the paper's setting) there is no unseen mass: every support slot, hit or not, gets its
    Clopper-Pearson interval (``[0, 1 - (failure_prob / 2M)^(1/n)]`` for a slot never hit).
    """
    from scipy import stats

    failure_prob = float(failure_prob)
    if not 0 < failure_prob < 1:
        raise ValueError(f"failure_prob: expected a number in (0, 1), got {failure_prob!r}")
    counts = np.asarray(counts)
    if counts.shape != problem.next_state.shape:
        raise ValueError(f"counts: expected shape {problem.next_state.shape}, got {counts.shape}")
    if (counts < 0).any():
        raise ValueError("counts: negative entries")
    c = counts.astype(np.float64)
    n = c.sum(axis=2)
    tried = n > 0
    if support is not None:
        support = np.asarray(support, dtype=bool)
        if (counts[~support] > 0).any():
            raise ValueError("counts: transitions counted outside the given support")
        observed = support & tried[..., None]
        seen = observed
        M = max(int(observed.sum()), 1)
    else:
        observed = counts > 0
        seen = observed if known is None else observed & known
        M = max(int(observed.sum() + tried.sum()), 1)
    alpha = failure_prob / M
    N = np.broadcast_to(n[..., None], c.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        cp_lo = np.where(observed & (c > 0), stats.beta.ppf(alpha / 2, c, N - c + 1), 0.0)
        cp_hi = np.where(observed & (c < N), stats.beta.ppf(1 - alpha / 2, c + 1, N - c), 1.0)
    cp_lo = np.nan_to_num(cp_lo, nan=0.0)
    cp_hi = np.nan_to_num(cp_hi, nan=1.0)
    lo = np.where(seen, cp_lo, 0.0)
    hi = np.where(seen, cp_hi, 0.0)
    if support is not None:
        # untried pairs: [0, 1] on their support slots
        lo = np.where(support & ~tried[..., None], 0.0, lo)
        hi = np.where(support & ~tried[..., None], 1.0, hi)
        miss = np.zeros(n.shape)
        seen = support
    else:
        unseen = np.where(tried, 1.0 - alpha ** (1.0 / np.maximum(n, 1.0)), 1.0)
        other = np.where(observed & ~seen, cp_hi, 0.0).sum(axis=2)
        miss = np.minimum(unseen + other, 1.0)
    if reward_bounds is None:
        r = (problem.target_reward if rewards is None else rewards)[seen]
        reward_bounds = (float(r.min()), float(r.max())) if r.size else (0.0, 0.0)
    return IntervalModel(lo, hi, miss, float(reward_bounds[0]), float(reward_bounds[1]),
                         name=f"counts, failure_prob {failure_prob:g}").validate(problem)


def _live_rows(problem: Problem) -> np.ndarray:
    """A copy of ``problem.prob`` with its terminal rows 0: validation reads nothing there, so a
    terminal row may hold anything, a mass above 1 included."""
    return np.where(problem.terminal[:, None, None], 0.0, problem.prob)


def _first(mask):
    return np.unravel_index(int(np.flatnonzero(mask.ravel())[0]), mask.shape)


def _idx(mask):
    return "[" + ", ".join(str(int(i)) for i in _first(mask)) + "]"
