"""Combination functions: the known map from source rewards to the target reward.

A combination ``f`` takes the stacked source rewards, shape ``(n, ...)``, and returns
the target reward, shape ``(...)`` (paper, Eq. "combination": R = f(R_1, ..., R_n)).

Serialisable kinds round-trip through JSON (the ``combination`` field of a Problem file):

- ``{"kind": "linear", "weights": [1, 1]}``                       -> :class:`Linear`
- ``{"kind": "power", "weights": [1, 1], "exponent": 3}``          -> :class:`Power`
- ``{"kind": "noisy", "base": {...}, "low": -0.05, "high": 0.05}`` -> :class:`Noisy`

:class:`Monotone` wraps any user callable and cannot be written to a file.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from qmanip.errors import ProblemError

__all__ = [
    "Combination",
    "Linear",
    "Power",
    "Monotone",
    "Noisy",
    "combination_from_spec",
]


#: The longest combination JSON text, its deepest nesting and its most weights.
MAX_SPEC_CHARS = 1 << 16
MAX_SPEC_DEPTH = 8
MAX_WEIGHTS = 4096


def _number(value: Any, field: str) -> float:
    """A real number (int or float, NumPy's included), never a bool or a string."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ProblemError(f"{field}: expected a number, got {value!r:.60} ({type(value).__name__})")
    return float(value)


def _weights(values: Any, field: str) -> tuple[float, ...]:
    if isinstance(values, np.ndarray):
        if values.dtype.kind not in "iuf":
            raise ProblemError(f"{field}: weights must be numbers, got an array of dtype {values.dtype}")
        values = values.tolist()
    if not isinstance(values, (list, tuple)):
        raise ProblemError(f"{field}: weights must be a list of numbers, got {values!r:.60}")
    if len(values) > MAX_WEIGHTS:
        raise ProblemError(f"{field}: {len(values):,} weights; at most {MAX_WEIGHTS:,}")
    w = np.array([_number(x, f"{field}[{i}]") for i, x in enumerate(values)], dtype=np.float64)
    if w.ndim != 1 or w.size == 0:
        raise ProblemError(f"{field}: weights must be a non-empty list, got {values!r}")
    bad = np.flatnonzero(~np.isfinite(w))
    if bad.size:
        raise ProblemError(f"{field}[{bad[0]}]: weight is {w[bad[0]]}, expected a finite number")
    return tuple(float(x) for x in w)


class Combination:
    """Base class. Subclasses define ``__call__``, ``n_sources`` and (if serialisable) ``to_dict``."""

    n_sources: int | None = None
    serialisable: bool = True

    def __call__(self, rewards: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def to_dict(self) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    def check_sources(self, n: int, field: str = "combination") -> None:
        """Raise :class:`ProblemError` when this combination does not fit ``n`` sources."""
        if self.n_sources is not None and self.n_sources != n:
            raise ProblemError(
                f"{field}: {self.n_sources} weights for {n} source rewards; "
                f"give exactly one weight per source"
            )

    def _stack(self, rewards: np.ndarray) -> np.ndarray:
        r = np.asarray(rewards, dtype=np.float64)
        if r.ndim == 0:
            raise ValueError("rewards: expected an array of shape (n, ...), got a scalar")
        self.check_sources(r.shape[0], "rewards")
        return r


@dataclass(frozen=True)
class Linear(Combination):
    """``f(R) = sum_i w_i R_i`` with any real weights (signed weights allowed)."""

    weights: tuple[float, ...]

    def __init__(self, weights):
        object.__setattr__(self, "weights", _weights(weights, "combination.weights"))

    @property
    def n_sources(self) -> int:  # type: ignore[override]
        return len(self.weights)

    def __call__(self, rewards):
        """``w_1 R_1 + w_2 R_2 + ...`` summed left to right, each product rounded: the order the
        bound kernels use when they read the sources' rewards instead of this array
        (:func:`qmanip.kernels.lite_model` with ``weights``), so both give the same bits (a BLAS
        ``tensordot`` fuses products and sums, differing in the last bit in a quarter of entries)."""
        r = self._stack(rewards)
        out = np.multiply(self.weights[0], r[0], dtype=np.float64)
        flat, rows = out.reshape(-1), r.reshape(r.shape[0], -1)
        step = 1 << 16  # each product rounded in a block-sized scratch array, not a second out
        for lo in range(0, flat.size, step):
            block, term = flat[lo:lo + step], np.empty(min(step, flat.size - lo))
            for w, ri in zip(self.weights[1:], rows[1:]):
                np.multiply(w, ri[lo:lo + step], out=term)
                block += term
        return out

    def to_dict(self):
        return {"kind": "linear", "weights": list(self.weights)}


def signed_power(x: np.ndarray, exponent: float) -> np.ndarray:
    """``sign(x) |x|^p``: equals ``x^p`` for odd integer ``p`` and is increasing for every ``p > 0``."""
    return np.sign(x) * np.abs(x) ** exponent


@dataclass(frozen=True)
class Power(Combination):
    """``f(R) = (sum_i w_i R_i)^p`` with ``w_i >= 0`` and ``p > 0``: the serialisable monotone case.

    The power is taken sign-preserving (:func:`signed_power`) so that ``f`` is monotone
    increasing in every source for any ``p > 0``; for odd integer ``p`` (the paper's cubic
    target) this is exactly ``(sum_i w_i R_i)^p``.
    """

    weights: tuple[float, ...]
    exponent: float

    def __init__(self, weights, exponent):
        w = _weights(weights, "combination.weights")
        neg = [i for i, x in enumerate(w) if x < 0]
        if neg:
            raise ProblemError(
                f"combination.weights[{neg[0]}]: power combinations need weights >= 0, got {w[neg[0]]}"
            )
        p = _number(exponent, "combination.exponent")
        if not (math.isfinite(p) and p > 0):
            raise ProblemError(f"combination.exponent: expected a finite number > 0, got {exponent!r}")
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "exponent", p)

    @property
    def n_sources(self) -> int:  # type: ignore[override]
        return len(self.weights)

    def __call__(self, rewards):
        r = self._stack(rewards)
        return signed_power(np.tensordot(np.asarray(self.weights), r, axes=(0, 0)), self.exponent)

    def to_dict(self):
        return {"kind": "power", "weights": list(self.weights), "exponent": self.exponent}


class Monotone(Combination):
    """Any user callable ``f(rewards) -> target`` that is increasing in every source.

    ``f`` receives the stacked rewards, shape ``(n, ...)``, and must return shape ``(...)``.
    Monotonicity is the caller's promise (the paper's nonlinear initialisation needs it);
    it is not checked. Not serialisable: a Problem holding one cannot be saved.
    """

    serialisable = False

    def __init__(self, f: Callable[[np.ndarray], np.ndarray], n_sources: int | None = None):
        if not callable(f):
            raise ProblemError(f"combination: Monotone needs a callable, got {f!r}")
        self.f = f
        self.n_sources = n_sources

    def __call__(self, rewards):
        r = self._stack(rewards)
        out = np.asarray(self.f(r), dtype=np.float64)
        if out.shape != r.shape[1:]:
            raise ValueError(f"combination: f returned shape {out.shape}, expected {r.shape[1:]}")
        return out

    def to_dict(self):
        raise ProblemError("combination: a Monotone(f) combination holds code and cannot be serialised")

    def __repr__(self):
        return f"Monotone({getattr(self.f, '__name__', repr(self.f))})"


@dataclass(frozen=True)
class Noisy(Combination):
    """``R = base(R_1..R_n) + N`` with an unknown noise ``N(s, a, s')`` in ``[low, high]``.

    Calling it gives the noise-free ``base`` reward; bounds use ``low`` and ``high``
    (paper, "Noisy Combination Function").
    """

    base: Combination
    low: float
    high: float

    def __init__(self, base, low, high):
        base = combination_from_spec(base, _inner=True)
        if isinstance(base, Noisy):
            raise ProblemError("combination.base: a noisy combination cannot wrap another noisy one")
        lo, hi = _number(low, "combination.low"), _number(high, "combination.high")
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ProblemError(f"combination.low/high: expected finite numbers, got {low!r}, {high!r}")
        if lo > hi:
            raise ProblemError(f"combination.low: {lo} is above combination.high: {hi}")
        object.__setattr__(self, "base", base)
        object.__setattr__(self, "low", lo)
        object.__setattr__(self, "high", hi)

    @property
    def n_sources(self):  # type: ignore[override]
        return self.base.n_sources

    @property
    def serialisable(self):  # type: ignore[override]
        return self.base.serialisable

    def __call__(self, rewards):
        return self.base(rewards)

    def to_dict(self):
        return {"kind": "noisy", "base": self.base.to_dict(), "low": self.low, "high": self.high}


def _check_text(spec: str | bytes) -> None:
    """Length and nesting limits on a JSON spec, checked before it is parsed (a spec nested 100,000
    deep would otherwise end in a RecursionError)."""
    if len(spec) > MAX_SPEC_CHARS:
        raise ProblemError(f"combination: {len(spec):,} characters of JSON; at most {MAX_SPEC_CHARS:,}")
    text = spec.decode("utf-8", "replace") if isinstance(spec, bytes) else spec
    depth = deepest = 0
    in_str = esc = False
    for ch in text:  # at most MAX_SPEC_CHARS characters
        if in_str:
            esc, in_str = (False, True) if esc else (ch == "\\", ch != '"')
        elif ch == '"':
            in_str = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
            if deepest > MAX_SPEC_DEPTH:
                raise ProblemError(f"combination: JSON nested more than {MAX_SPEC_DEPTH} deep")
        elif ch in "]}":
            depth -= 1


def combination_from_spec(spec: Combination | dict | str, _inner: bool = False) -> Combination:
    """Build a combination from an object, a dict or a JSON string (see module docstring)."""
    if isinstance(spec, Combination):
        return spec
    if isinstance(spec, np.ndarray) and spec.ndim == 0:
        spec = spec.item()
    if isinstance(spec, (str, bytes)):
        _check_text(spec)
        try:
            spec = json.loads(spec)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ProblemError(f"combination: {spec!r:.60} is not valid JSON ({exc.msg if hasattr(exc, 'msg') else exc}); "
                               f"expected a Combination, a JSON object such as "
                               f"'{{\"kind\": \"linear\", \"weights\": [1, 1]}}', or 'sum'") from exc
    if not isinstance(spec, dict):
        raise ProblemError(f"combination: expected a JSON object, got {type(spec).__name__}")
    kind = spec.get("kind")
    if _inner and kind == "noisy":  # refused before it is built: a deep chain would recurse
        raise ProblemError("combination.base: a noisy combination cannot wrap another noisy one")
    try:
        if kind == "linear":
            return Linear(spec["weights"])
        if kind == "power":
            return Power(spec["weights"], spec["exponent"])
        if kind == "noisy":
            return Noisy(spec["base"], spec["low"], spec["high"])
    except KeyError as exc:
        raise ProblemError(f"combination.{exc.args[0]}: missing for kind {kind!r}") from exc
    raise ProblemError(f"combination.kind: unknown kind {kind!r}; expected 'linear', 'power' or 'noisy'")
