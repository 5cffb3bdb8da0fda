"""Validation of a Problem's fields: every rule written once, applied to whole arrays on
construction (:class:`~qmanip.model.problem.Problem`) and to the blocks of a file as they stream
in (:mod:`qmanip.model.npz`), so a hostile file fails at its first bad block. Also the rows'
normalisation and the proven bounds of what their rounding leaves (docs/TOLERANCES.md), and the
scale check that keeps every value, margin and tolerance finite in float64.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from qmanip.errors import ProblemError
from qmanip.model.combine import Combination, Linear

__all__ = ["ROW_SUM_TOL", "VALUE_LIMIT", "MAX_STEPS", "FIELDS", "ELEMENT_RULES", "check_elements", "off_rows",
           "normalised_rows", "row_contraction"]

#: Non-terminal probability rows and the start distribution must sum to 1 within this.
ROW_SUM_TOL = 1e-9
#: float64's machine epsilon, ``2**-52``.
EPS = float(np.finfo(np.float64).eps)
#: ``combination=`` spellings of the plain sum of the sources (besides None and a JSON spec).
SUM_SPELLINGS = ("sum", "linear")
#: The largest episode cap (it is stored as int64).
MAX_STEPS = 2**62
#: The largest ``|R| / (1 - gamma)^2`` a problem may reach (rewards, weights and noise together):
#: values, margins and tolerances (each at most that) then stay finite in float64 (max ~1.8e308).
VALUE_LIMIT = 1e300

#: The fields of a Problem, in the order of its constructor.
FIELDS = (
    "next_state",
    "prob",
    "source_rewards",
    "terminal",
    "initial",
    "gamma",
    "combination",
    "max_steps",
    "name",
)


def _first(mask: np.ndarray) -> str:
    """Index of the first True entry of ``mask``, formatted as ``[i, j, ...]``."""
    return _at(_first_bad(mask, lambda b: b))


def _array(value: Any, name: str, kinds: str, dtype, ndim: int) -> np.ndarray:
    if isinstance(value, np.ndarray):
        arr = value
    else:
        try:
            arr = np.asarray(value)
        except (ValueError, TypeError) as exc:
            raise ProblemError(f"{name}: cannot be read as an array ({exc})") from exc
    if arr.dtype.kind not in kinds:
        raise ProblemError(f"{name}: dtype {arr.dtype} is not allowed (expected {np.dtype(dtype).name})")
    if arr.ndim != ndim:
        raise ProblemError(f"{name}: expected {ndim} dimensions, got shape {arr.shape}")
    out = np.asarray(arr, dtype=dtype)
    out = out.view()
    out.flags.writeable = False
    return out


#: Elements per block when a check scans a large array (the check's bool temporaries stay this small).
CHECK_BLOCK = 1 << 22


def _first_bad(arr: np.ndarray, bad) -> tuple[int, ...] | None:
    """Index of the first entry (C order) where ``bad(block)`` is True, or None. A C-contiguous
    array is scanned in blocks of :data:`CHECK_BLOCK` entries, so no temporary of ``arr``'s size
    is made; another is checked whole."""
    if arr.flags.c_contiguous:
        flat = arr.reshape(-1)
        blocks = ((i, flat[i:i + CHECK_BLOCK]) for i in range(0, flat.size, CHECK_BLOCK))
    else:
        blocks = ((0, arr),)
    for start, block in blocks:
        hits = np.flatnonzero(bad(block))
        if hits.size:
            return tuple(int(i) for i in np.unravel_index(start + int(hits[0]), arr.shape))
    return None


def _at(index: tuple[int, ...]) -> str:
    return "[" + ", ".join(str(i) for i in index) + "]"


def _finite(arr: np.ndarray, name: str) -> None:
    """Refuse the first entry of ``arr`` that is not finite, naming it as ``name[index]``."""
    i = _first_bad(arr, lambda b: ~np.isfinite(b))
    if i is not None:
        raise ProblemError(f"{name}{_at(i)}: {float(arr[i])!r} is not finite")


def _scalar(value: Any, name: str) -> Any:
    if isinstance(value, np.ndarray):
        if value.ndim != 0:
            raise ProblemError(f"{name}: expected a scalar, got an array of shape {value.shape}")
        value = value.item()
    return value


# ---- the rules, each written once: applied to whole arrays here and to streamed blocks in npz.py
def _bad_index(block: np.ndarray, S: int) -> np.ndarray:
    return (block < 0) | (block >= S)


def _bad_probability(block: np.ndarray, S: int) -> np.ndarray:
    return ~(np.isfinite(block) & (block >= 0))


def _bad_number(block: np.ndarray, S: int) -> np.ndarray:
    return ~np.isfinite(block)


#: Per-element rules of the array fields: ``field -> (bad(block, S) -> bool mask, what(value, S))``,
#: ``what`` ending the message that names the first bad entry.
ELEMENT_RULES = {
    "next_state": (_bad_index, lambda v, S: f"{int(v)} is out of range 0..{S - 1}"),
    "prob": (_bad_probability, lambda v, S: f"{float(v)!r} is not a finite probability >= 0"),
    "initial": (_bad_probability, lambda v, S: f"{float(v)!r} is not a finite probability >= 0"),
    "source_rewards": (_bad_number, lambda v, S: f"{float(v)!r} is not finite"),
}


def element_error(name: str, index: tuple[int, ...], value, S: int, where: str = "") -> ProblemError:
    """The error for entry ``index`` of field ``name`` that breaks its rule (``where``: `` in FILE``)."""
    return ProblemError(f"{name}{_at(index)}: {ELEMENT_RULES[name][1](value, S)}{where}")


def check_elements(name: str, arr: np.ndarray, S: int) -> None:
    """Refuse the first entry of the whole array ``arr`` (field ``name``) that breaks its rule,
    scanned in blocks (:func:`_first_bad`)."""
    bad = ELEMENT_RULES[name][0]
    i = _first_bad(arr, lambda b: bad(b, S))
    if i is not None:
        raise element_error(name, i, arr[i], S)


def off_rows(sums: np.ndarray, live: np.ndarray) -> np.ndarray:
    """Flat indices of the rows whose sums ``sums`` lie further than :data:`ROW_SUM_TOL` from 1
    where ``live`` (a non-terminal state's rows; any shape, flattened alike)."""
    return np.flatnonzero((np.abs(sums - 1.0) > ROW_SUM_TOL) & live)


def row_error(s: int, a: int, total: float, where: str = "") -> ProblemError:
    """The error for probability row ``(s, a)`` summing to ``total``."""
    return ProblemError(f"prob[{s}, {a}]: row sums to {float(total)!r}, expected 1 (non-terminal state){where}")


def start_error(total: float, where: str = "") -> ProblemError:
    """The error for a start distribution summing to ``total``."""
    return ProblemError(f"initial: sums to {float(total)!r}, expected 1{where}")


def _value_bound(comb: Combination, mags: np.ndarray, gamma: float) -> tuple[float, str]:
    """``(V, field)``: a bound on every value, margin and tolerance the bounds compute, from the
    sources' ``max |R_i|`` ``mags`` (``B / (1 - gamma)^2`` with ``B`` the target's per-step ``|R|``;
    for a power also the nonlinear start ``(sum_i w_i |R_i| / (1 - gamma))^p``), and the field to
    name when it is too large. Computed in logs, so it is inf, not an overflow, when too large; nan
    for user code (:class:`~qmanip.model.combine.Monotone`), which cannot be bounded ahead."""
    from qmanip.model.combine import Noisy, Power

    noise = 0.0
    if isinstance(comb, Noisy):
        noise, comb = max(abs(comb.low), abs(comb.high)), comb.base
    h = -2.0 * math.log1p(-gamma)  # log of 1 / (1 - gamma)^2

    def exp(x):
        return math.inf if x > 709.0 else math.exp(x)

    def dot(w, m):  # inf, not an overflow warning, when too large
        with np.errstate(over="ignore", invalid="ignore"):
            return float(np.asarray(w, dtype=np.float64) @ m)
    if isinstance(comb, Linear):
        w = np.abs(np.asarray(comb.weights, dtype=np.float64))
        base = dot(w, mags)
        field = "combination.weights" if w.max(initial=0.0) > mags.max(initial=0.0) else "source_rewards"
    elif isinstance(comb, Power):
        inner = dot(comb.weights, mags)
        p = comb.exponent
        if inner == 0.0:
            base = 0.0
        else:  # V >= (inner / (1 - gamma))^p and inner^p / (1 - gamma)^2: compare in logs
            log_v = max(p * (math.log(inner) + h / 2), p * math.log(inner) + h)
            base = exp(log_v - h)
        field = "combination.exponent" if inner / (1 - gamma) ** 2 <= VALUE_LIMIT else "source_rewards"
    else:
        return math.nan, "combination"
    if noise > base:
        field = "combination.low/high"
    return exp(math.log(base + noise) + h) if base + noise > 0 else 0.0, field


def normalised_rows(rows: np.ndarray, sums: np.ndarray, skip: np.ndarray) -> tuple[np.ndarray, float]:
    """``(rows, row_sum_error)``: distributions along the last axis as every part of qmanip reads
    them, and a proven bound of ``|sum - 1|`` in exact arithmetic over the rows not ``skip``-ped
    (``sums``, ``skip``: the float sums and a bool mask, of ``rows.shape[:-1]``).

    A row whose float64 sum lies further than ``(K + 1) eps`` from 1 (beyond what rounding the
    entries gives; validation accepts up to :data:`ROW_SUM_TOL`) is divided by that sum, in a copy:
    the caller's array is never written; so is a row with an entry above 1 (then every entry lies
    in ``[0, 1]``). The rest are kept bit for bit. The bound is ``d + (m - 1) eps (1 + d)``: ``d``
    the largest ``|sum - 1|`` of the stored rows' float sums (exact: Sterbenz), ``m`` the most
    positive entries of a row, ``(m - 1) eps`` twice the textbook bound ``gamma_{m-1}`` of an
    ``m``-term float sum's error in any order (adding a 0 is exact). It is 0 when every row is one
    entry of exactly 1 (deterministic dynamics, a deterministic policy)."""
    K = rows.shape[-1]
    dev = np.abs(sums - 1.0)
    dev[skip] = 0.0
    far = dev > (K + 1) * EPS
    if _first_bad(rows, lambda b: b > 1.0) is not None:
        far |= (rows > 1.0).any(axis=-1) & ~skip
    if far.any():
        rows = np.array(rows)
        part = rows[far]
        part /= sums[far][:, None]
        rows[far] = part
        dev[far] = np.abs(part.sum(axis=-1) - 1.0)
        rows.flags.writeable = False
    worst = float(dev.max(initial=0.0))
    slots = np.count_nonzero(rows, axis=-1)
    slots[skip] = 0
    m = int(slots.max(initial=0))
    return rows, worst + max(m - 1, 0) * EPS * (1.0 + worst)


def _normalised_start(init: np.ndarray) -> np.ndarray:
    """``init`` divided by its sum when that float64 sum lies further than ``(S + 1) eps`` from 1
    (in a copy), else ``init`` itself."""
    total = float(init.sum())
    if abs(total - 1.0) <= (init.size + 1) * EPS:
        return init
    out = init / total
    out.flags.writeable = False
    return out


def row_contraction(gamma: float, row_error: float) -> float:
    """A proven upper bound of ``gamma * max_(s, a) sum_k prob[s, a, k]`` (exact arithmetic): the
    Lipschitz constant of the stored rows' Bellman operators. ``gamma`` itself when the rows sum to
    exactly 1. A problem is refused unless it leaves at least half of ``1 - gamma``, so that
    ``1 / (1 - contraction) <= 2 / (1 - gamma)`` and the values stay finite (:data:`VALUE_LIMIT`)."""
    if row_error == 0.0:
        return gamma
    c = float(np.nextafter(gamma * (1.0 + row_error), np.inf))
    if not 1.0 - c >= 0.5 * (1.0 - gamma):
        raise ProblemError(f"gamma: {gamma!r} with rows that sum to 1 only within {row_error:.3g} (the float64 "
                           f"rounding of the probabilities) makes gamma times a row's mass up to {c!r}, leaving less "
                           f"than half of 1 - gamma: no finite Q* is proven; use a gamma of at most "
                           f"{1.0 - 4.0 * row_error:.17g}")
    return c


def _check_scale(rew: np.ndarray, prob: np.ndarray, term: np.ndarray, gamma: float, comb: Combination) -> None:
    """Refuse rewards, noise bounds, exponents and gamma whose values, margins or tolerances would
    not be finite in float64 (:func:`_value_bound` above :data:`VALUE_LIMIT`). The cheap maxima over
    every slot come first; only when they are too large are the read slots (positive probability,
    non-terminal) measured, so rewards no backup reads never refuse a problem."""
    mags = np.array([max(float(r.max()), -float(r.min())) for r in rew])
    if not _value_bound(comb, mags, gamma)[0] > VALUE_LIMIT:
        return
    read = (prob > 0) & ~term[:, None, None]
    mags = np.array([max(float(r.max(where=read, initial=0.0)), -float(r.min(where=read, initial=0.0))) for r in rew])
    v, field = _value_bound(comb, mags, gamma)
    if v > VALUE_LIMIT:
        raise ProblemError(f"{field}: with source rewards up to {mags.max():.3g} in magnitude and gamma {gamma!r}, "
                           f"{comb!r} gives values, margins or tolerances of {v:.3g}, beyond the {VALUE_LIMIT:g} "
                           f"that float64 bounds can hold; rescale the rewards or the weights, or lower gamma")
