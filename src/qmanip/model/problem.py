"""The reward-adaptation Problem: padded sparse transitions, source rewards, combination.

A Problem is the data model and the on-disk interchange format (``.npz``). With ``S``
states, ``A`` actions, at most ``K`` successors per state-action and ``n`` sources:

==================  ====================  ==================================================
field               dtype, shape          meaning
==================  ====================  ==================================================
``next_state``      int64 ``(S, A, K)``   successor indices (int32 kept as given); padded slots any valid index
``prob``            float64 ``(S, A, K)`` probabilities; 0 in padded slots; rows sum to 1
``source_rewards``  float64 ``(n,S,A,K)`` ``R_i(s, a, s')`` per slot
``terminal``        bool ``(S,)``         absorbing states: value 0, never updated
``initial``         float64 ``(S,)``      start-state distribution, on non-terminal states only
``gamma``           float in (0, 1)       discount
``combination``     JSON / Combination    ``{"kind": "linear", "weights": [1, 1]}`` ...; ``"sum"`` or None: the sum
``max_steps``       int >= 1              episode cap (learning, evaluation, noise margin)
``name``            str                   for reports
==================  ====================  ==================================================

The *lite model* is ``prob > 0`` over slots: which successors are reachable, without
their probabilities. Bounds only read the lite model and the rewards.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import zipfile
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from qmanip._atomic import atomic_write
from qmanip.model.combine import Combination, Linear, combination_from_spec
from qmanip.errors import ProblemError

__all__ = ["Problem", "ROW_SUM_TOL"]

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

_FIELDS = (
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
    i = _first_bad(arr, lambda b: ~np.isfinite(b))
    if i is not None:
        raise ProblemError(f"{name}{_at(i)}: {arr[i]} is not finite")


def _scalar(value: Any, name: str) -> Any:
    if isinstance(value, np.ndarray):
        if value.ndim != 0:
            raise ProblemError(f"{name}: expected a scalar, got an array of shape {value.shape}")
        value = value.item()
    return value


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


#: Bytes read from an archive member at a time (the only transient copy while loading).
_READ_CHUNK = 1 << 22
#: The longest ``name`` and ``combination`` strings a file may hold (characters).
MAX_TEXT = 1 << 16


def not_regular(path: Path) -> None:
    """Raise :class:`ProblemError` saying what ``path`` is when it is not a regular file (it is then
    never opened: a FIFO would block, a device never ends)."""
    import stat

    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise ProblemError(f"{path}: no such file") from None
    except OSError as exc:
        raise ProblemError(f"{path}: cannot be read ({exc.strerror or exc})") from exc
    if stat.S_ISREG(mode):
        return
    kind = ("a directory" if stat.S_ISDIR(mode) else "a FIFO (named pipe)" if stat.S_ISFIFO(mode) else
            "a character device" if stat.S_ISCHR(mode) else "a block device" if stat.S_ISBLK(mode) else
            "a socket" if stat.S_ISSOCK(mode) else "not a regular file")
    raise ProblemError(f"{path}: is {kind}, not a Problem file (.npz)")


def _member_header(zf: zipfile.ZipFile, info: zipfile.ZipInfo, name: str, source: str):
    """``(shape, fortran, dtype)`` of one ``.npy`` member from its header alone (nothing allocated):
    no pickles, and a size that agrees with the member's."""
    with zf.open(info) as fh:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
        else:
            raise ProblemError(f"{name}: unsupported .npy version {version} in {source}")
        offset = fh.tell()
    if dtype.hasobject:
        raise ProblemError(f"{name}: holds a pickled object; refused")
    count = math.prod(shape)
    expect = count * dtype.itemsize
    if expect != info.file_size - offset:
        raise ProblemError(f"{name}: header says shape {shape} {dtype} ({expect} bytes) but the member holds "
                           f"{info.file_size - offset} bytes in {source}")
    return shape, fortran, dtype


def _check_headers(h: dict, source: str) -> None:
    """The members' shapes and dtypes agree with each other (the checks of :class:`Problem` that
    need no data), before a single array is read."""
    kinds = {"next_state": "iu", "prob": "fiu", "source_rewards": "fiu", "terminal": "biu", "initial": "fiu",
             "gamma": "fiu", "max_steps": "fiu", "name": "U", "combination": "U"}
    for name, (shape, _, dtype) in h.items():
        if dtype.kind not in kinds[name]:
            raise ProblemError(f"{name}: dtype {dtype} is not allowed in {source}")
    ns = h["next_state"][0]
    if len(ns) != 3:
        raise ProblemError(f"next_state: expected 3 dimensions, got shape {ns}")
    expect = {"prob": ns, "terminal": ns[:1], "initial": ns[:1]}
    for name, shape in expect.items():
        if h[name][0] != shape:
            raise ProblemError(f"{name}: shape {h[name][0]} differs from the {shape} that next_state's {ns} needs")
    rew = h["source_rewards"][0]
    if len(rew) != 4 or rew[1:] != ns or rew[0] < 1:
        raise ProblemError(f"source_rewards: expected shape (n >= 1, {ns[0]}, {ns[1]}, {ns[2]}), got {rew}")
    for name in ("gamma", "max_steps", "name", "combination"):
        if h[name][0] != ():
            raise ProblemError(f"{name}: expected a 0-d array, got shape {h[name][0]}")
    for name in ("name", "combination"):
        if h[name][2].itemsize > 4 * MAX_TEXT:
            raise ProblemError(f"{name}: a string of {h[name][2].itemsize // 4:,} characters; at most {MAX_TEXT:,}")


class _StreamCheck:
    """The per-element checks of one member, run on each chunk as it is read (``__call__(block,
    start)``, ``block`` the chunk's whole elements, ``start`` the flat index of its first), so that a
    hostile file fails at its first bad chunk: ranges, finiteness, signs, and the sums of the
    probability rows and of the start distribution (which need ``terminal``, read before)."""

    def __init__(self, name: str, shape: tuple, fortran: bool, S: int, terminal: np.ndarray | None):
        self.name, self.shape, self.fortran, self.S, self.terminal = name, shape, fortran, S, terminal
        self.total = 0.0
        self.row = np.zeros(0)  # a probability row split across chunks

    def _fail(self, i: int, says: str, source: str):
        at = np.unravel_index(i, self.shape, order="F" if self.fortran else "C")
        raise ProblemError(f"{self.name}{_at(tuple(int(j) for j in at))}: {says} in {source}")

    def __call__(self, block: np.ndarray, start: int, source: str) -> None:
        name = self.name
        if name == "next_state":
            bad = np.flatnonzero((block < 0) | (block >= self.S))
            if bad.size:
                self._fail(start + int(bad[0]), f"{block[bad[0]]} is out of range 0..{self.S - 1}", source)
        elif name in ("prob", "initial", "source_rewards"):
            bad = np.flatnonzero(~np.isfinite(block) | ((block < 0) if name != "source_rewards" else False))
            if bad.size:
                self._fail(start + int(bad[0]), f"{block[bad[0]]} is not a finite"
                           + (" number" if name == "source_rewards" else " probability >= 0"), source)
            if name == "initial":
                self.total += float(block.sum())
                if self.total > 1.0 + ROW_SUM_TOL:
                    raise ProblemError(f"initial: sums to more than 1 by index {start + block.size - 1} in {source}")
            if name == "prob" and not self.fortran and self.terminal is not None:
                self._rows(block, start, source)

    def _rows(self, block: np.ndarray, start: int, source: str) -> None:
        """Every complete (s, a) row of a non-terminal state sums to 1 (C order only)."""
        K = self.shape[2]
        A = self.shape[1]
        data = np.concatenate([self.row, block]) if self.row.size else block
        first = start - self.row.size  # flat index of data[0], a row start
        n = data.size // K
        if n:
            rows = data[:n * K].reshape(n, K).sum(axis=1)
            states = (first // K + np.arange(n)) // A
            off = np.flatnonzero((np.abs(rows - 1.0) > ROW_SUM_TOL) & ~self.terminal[states])
            if off.size:
                r = first // K + int(off[0])
                raise ProblemError(f"prob[{r // A}, {r % A}]: row sums to {float(rows[off[0]])!r}, expected 1 "
                                   f"(non-terminal state) in {source}")
        self.row = data[n * K:].copy()

    def finish(self, source: str) -> None:
        if self.name == "initial" and abs(self.total - 1.0) > ROW_SUM_TOL:
            raise ProblemError(f"initial: sums to {self.total!r}, expected 1 in {source}")


def _read_body(zf: zipfile.ZipFile, info: zipfile.ZipInfo, header, name: str, source: str,
               check: _StreamCheck | None, store: bool = True) -> np.ndarray | None:
    """Read one member's data, a chunk at a time, running ``check`` on each chunk's whole elements:
    straight into its array (``store``: no copy of the whole member), or through one chunk-sized
    buffer only (``store=False``: a check that allocates nothing of the member's size)."""
    shape, fortran, dtype = header
    count = math.prod(shape)
    expect = count * dtype.itemsize
    step = max(dtype.itemsize, _READ_CHUNK // dtype.itemsize * dtype.itemsize)
    if store:
        try:
            arr = np.empty(count, dtype=dtype)
        except MemoryError as exc:
            raise MemoryError(f"{source}: {name} needs {expect:,} bytes ({shape} {dtype}); not enough memory") from exc
        raw = arr.view(np.uint8)
    else:
        arr, raw = None, np.empty(step, dtype=np.uint8)
    with zf.open(info) as fh:
        _skip_header(fh)
        done = 0
        while done < expect:
            chunk = fh.read(min(step, expect - done))
            if not chunk:
                raise ProblemError(f"{name}: truncated in {source}")
            n = len(chunk)
            at = done if store else 0
            raw[at:at + n] = np.frombuffer(chunk, dtype=np.uint8)
            if check is not None:
                lo = done // dtype.itemsize
                hi = (done + n) // dtype.itemsize
                view = (arr[lo:hi] if store else raw[:n - n % dtype.itemsize].view(dtype))
                check(view, lo, source)
            done += n
    if check is not None:
        check.finish(source)
    return None if arr is None else arr.reshape(shape, order="F" if fortran else "C")


def _skip_header(fh) -> None:
    """Move past a ``.npy`` member's magic and header (read again: a few bytes)."""
    version = np.lib.format.read_magic(fh)
    if version == (1, 0):
        np.lib.format.read_array_header_1_0(fh)
    else:
        np.lib.format.read_array_header_2_0(fh)


def _read_npz(fh, source: str) -> dict[str, np.ndarray]:
    """The fields of a ``.npz`` archive, from an open binary file: every member's header first
    (shapes and dtypes compared with each other, the total size with the memory available), then
    the small members, then the large ones with each chunk checked as it arrives. A compressed
    large member is checked whole through one chunk-sized buffer before its array is allocated, so
    a file that unpacks to far more than its size fails before it takes that memory (a stored
    member takes at most its own size on disk)."""
    from qmanip._memory import require

    fields: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(fh) as zf:
            members = {i.filename[:-4]: i for i in zf.infolist() if i.filename.endswith(".npy")}
            for name in _FIELDS:
                if name not in members:
                    raise ProblemError(f"{name}: missing from {source}")
            headers = {name: _member_header(zf, members[name], name, source) for name in _FIELDS}
            _check_headers(headers, source)
            total = sum(math.prod(s) * d.itemsize for s, _, d in headers.values())
            require(total, f"{source}: its arrays", error=MemoryError)
            S = headers["next_state"][0][0]
            small = [n for n in _FIELDS if n not in ("next_state", "prob", "source_rewards", "initial")]
            for name in small:
                fields[name] = _read_body(zf, members[name], headers[name], name, source, None)
            term = np.asarray(fields["terminal"], dtype=bool) if fields["terminal"].dtype.kind in "biu" else None
            if term is not None and term.shape != (S,):
                term = None
            big = ["initial", "prob", "next_state", "source_rewards"]

            def check(name):
                return _StreamCheck(name, headers[name][0], headers[name][1], S, term)
            # a compressed member may unpack to far more than the file: check it through one buffer first
            for name in big:
                if members[name].compress_type != zipfile.ZIP_STORED:
                    _read_body(zf, members[name], headers[name], name, source, check(name), store=False)
            for name in big:
                fields[name] = _read_body(zf, members[name], headers[name], name, source, check(name))
    except (ProblemError, MemoryError):
        raise
    except Exception as exc:  # any damage to the archive: zip, zlib, CRC, header parsing
        raise ProblemError(f"{source}: not a readable .npz Problem file ({type(exc).__name__}: {exc})") from exc
    return fields


@dataclass(frozen=True, eq=False)
class Problem:
    """A validated reward-adaptation problem (see the module docstring for the fields).

    Construction validates every field and raises :class:`ProblemError` naming the field
    and the first offending index. Arrays are stored as read-only views.

    **One MDP for every part of qmanip.** Validation accepts a non-terminal row (and the start
    distribution) summing to 1 within :data:`ROW_SUM_TOL`; a row further from 1 than its
    float64 rounding explains is divided by its sum here, so ``prob`` is what the solvers,
    the bounds, evaluation and learning all read. What rounding leaves is proven and carried:
    ``row_sum_error`` bounds ``|sum_k prob[s, a, k] - 1|`` over non-terminal rows in exact
    arithmetic (0 when every row is a single slot of probability 1), and ``contraction``
    bounds ``gamma`` times a row's mass, the Lipschitz constant of the Bellman operators of
    ``prob`` (``gamma`` itself when ``row_sum_error`` is 0). Every proven error of qmanip
    uses them (docs/TOLERANCES.md).
    """

    next_state: np.ndarray
    prob: np.ndarray
    source_rewards: np.ndarray
    terminal: np.ndarray
    initial: np.ndarray
    gamma: float
    combination: Combination = field(default=None)  # type: ignore[assignment]
    max_steps: int = 100
    name: str = "problem"
    row_sum_error: float = field(init=False, repr=False, default=0.0)
    contraction: float = field(init=False, repr=False, default=0.0)

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        raw = self.next_state
        # int32 indices are kept as given (half the memory traffic of int64); others become int64
        keep32 = isinstance(raw, np.ndarray) and raw.dtype == np.int32 and raw.ndim == 3
        ns = _array(raw, "next_state", "iu", np.int32 if keep32 else np.int64, 3)
        S, A, K = ns.shape
        if min(S, A, K) < 1:
            raise ProblemError(f"next_state: every dimension must be >= 1, got shape {ns.shape}")
        prob = _array(self.prob, "prob", "fiu", np.float64, 3)
        if prob.shape != ns.shape:
            raise ProblemError(f"prob: shape {prob.shape} differs from next_state's {ns.shape}")
        rew = _array(self.source_rewards, "source_rewards", "fiu", np.float64, 4)
        if rew.shape[0] < 1 or rew.shape[1:] != ns.shape:
            raise ProblemError(f"source_rewards: expected shape (n >= 1, {S}, {A}, {K}), got {rew.shape}")
        term = _array(self.terminal, "terminal", "biu", np.int64, 1)
        if term.shape != (S,):
            raise ProblemError(f"terminal: expected shape ({S},), got {term.shape}")
        if ((term != 0) & (term != 1)).any():
            raise ProblemError(f"terminal{_first((term != 0) & (term != 1))}: expected booleans")
        term = _array(term.astype(bool), "terminal", "b", np.bool_, 1)
        init = _array(self.initial, "initial", "fiu", np.float64, 1)
        if init.shape != (S,):
            raise ProblemError(f"initial: expected shape ({S},), got {init.shape}")

        i = _first_bad(ns, lambda b: (b < 0) | (b >= S))
        if i is not None:
            raise ProblemError(f"next_state{_at(i)}: {ns[i]} is out of range 0..{S - 1}")
        _finite(prob, "prob")
        i = _first_bad(prob, lambda b: b < 0)
        if i is not None:
            raise ProblemError(f"prob{_at(i)}: negative probability")
        sums = prob.sum(axis=2)
        off = (np.abs(sums - 1.0) > ROW_SUM_TOL) & ~term[:, None]
        if off.any():
            i = np.unravel_index(int(np.flatnonzero(off.ravel())[0]), off.shape)
            raise ProblemError(f"prob{_first(off)}: row sums to {float(sums[i])!r}, expected 1 (non-terminal state)")
        prob, row_error = normalised_rows(prob, sums, np.broadcast_to(term[:, None], sums.shape))
        del sums
        _finite(rew, "source_rewards")
        _finite(init, "initial")
        if (init < 0).any():
            raise ProblemError(f"initial{_first(init < 0)}: negative probability")
        if abs(init.sum() - 1.0) > ROW_SUM_TOL:
            raise ProblemError(f"initial: sums to {float(init.sum())!r}, expected 1")
        init = _normalised_start(init)
        if (init[term] > 0).any():
            s0 = int(np.flatnonzero(term & (init > 0))[0])
            raise ProblemError(f"initial[{s0}]: probability {float(init[s0])!r} on a terminal state; an episode "
                               f"must start in a non-terminal state")

        gamma = _scalar(self.gamma, "gamma")
        if isinstance(gamma, bool) or not isinstance(gamma, (int, float, np.integer, np.floating)):
            raise ProblemError(f"gamma: expected a number in (0, 1), got {gamma!r}")
        gamma = float(gamma)
        if not (0.0 < gamma < 1.0):
            raise ProblemError(f"gamma: {gamma!r} is not in the open interval (0, 1)")
        lipschitz = row_contraction(gamma, row_error)
        steps = _scalar(self.max_steps, "max_steps")
        if isinstance(steps, (float, np.floating)) and math.isfinite(steps) and float(steps).is_integer():
            steps = int(steps)
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or not 1 <= steps <= MAX_STEPS:
            raise ProblemError(f"max_steps: expected an integer from 1 to {MAX_STEPS}, got {steps!r}")
        name = _scalar(self.name, "name")
        if not isinstance(name, str):
            raise ProblemError(f"name: expected a string, got {type(name).__name__}")
        comb = self.combination
        if comb is None or (isinstance(comb, str) and comb.strip().lower() in SUM_SPELLINGS):
            comb = Linear([1.0] * rew.shape[0])
        else:
            comb = combination_from_spec(comb)
        comb.check_sources(rew.shape[0])
        _check_scale(rew, prob, term, gamma, comb)

        for k, v in dict(next_state=ns, prob=prob, source_rewards=rew, terminal=term, initial=init,
                         gamma=gamma, combination=comb, max_steps=int(steps), name=name).items():
            set_(k, v)
        set_("row_sum_error", row_error)
        set_("contraction", lipschitz)

    # ---- shape -------------------------------------------------------------------------
    @property
    def S(self) -> int:
        return self.next_state.shape[0]

    @property
    def A(self) -> int:
        return self.next_state.shape[1]

    @property
    def K(self) -> int:
        return self.next_state.shape[2]

    @property
    def n_sources(self) -> int:
        return self.source_rewards.shape[0]

    # ---- derived arrays ----------------------------------------------------------------
    @cached_property
    def lite_model(self) -> np.ndarray:
        """Reachable slots, bool ``(S, A, K)``: ``prob > 0`` (successor sets, no probabilities)."""
        out = self.prob > 0
        out.flags.writeable = False
        return out

    def read_slots(self, lite_model: np.ndarray | None = None) -> np.ndarray:
        """Bool ``(S, A, K)``: the slots a backup reads, ``lite_model``'s (default :attr:`lite_model`)
        at non-terminal states. Rewards elsewhere (padded slots, terminal rows) never enter a bound,
        a margin or a decision; the array is the lite model itself when no state is terminal."""
        lite = self.lite_model if lite_model is None else lite_model
        return lite if not self.terminal.any() else lite & ~self.terminal[:, None, None]

    @cached_property
    def target_reward(self) -> np.ndarray:
        """Noise-free target reward ``f(R_1..R_n)`` per slot, float64 ``(S, A, K)``."""
        out = np.ascontiguousarray(self.combination(self.source_rewards), dtype=np.float64)
        if out.shape != self.next_state.shape:
            raise ProblemError(f"combination: produced shape {out.shape}, expected {self.next_state.shape}")
        _finite(out, "combination(source_rewards)")
        out.flags.writeable = False
        return out

    def replace(self, **changes) -> "Problem":
        """A new, re-validated Problem with some fields changed."""
        return dataclasses.replace(self, **changes)

    def __repr__(self):
        return (f"Problem(name={self.name!r}, S={self.S}, A={self.A}, K={self.K}, "
                f"sources={self.n_sources}, gamma={self.gamma}, combination={self.combination!r})")

    # ---- I/O ---------------------------------------------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        """The fields as the arrays written to ``.npz`` (scalars and strings as 0-d arrays)."""
        if not self.combination.serialisable:
            raise ProblemError(f"combination: {self.combination!r} holds code and cannot be saved")
        return {
            "next_state": np.asarray(self.next_state),
            "prob": np.asarray(self.prob),
            "source_rewards": np.asarray(self.source_rewards),
            "terminal": np.asarray(self.terminal),
            "initial": np.asarray(self.initial),
            "gamma": np.array(self.gamma, dtype=np.float64),
            "combination": np.array(self.combination.to_json()),
            "max_steps": np.array(self.max_steps, dtype=np.int64),
            "name": np.array(self.name),
        }

    def save(self, path: str | os.PathLike, replace: bool = True) -> Path:
        """Write to ``path`` (``.npz``, no pickles) atomically: a reader never sees half a file.
        ``replace=False`` refuses (:class:`FileExistsError`) a ``path`` that exists by then."""
        arrays = self.to_arrays()

        def write(tmp):
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)

        return atomic_write(path, write, replace=replace)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Problem":
        """Read a file written by :meth:`save` (``allow_pickle=False``) and validate it whole."""
        path = Path(path)
        not_regular(path)
        try:
            with open(path, "rb") as fh:  # members are read straight into their arrays
                return cls._from_npz(fh, str(path))
        except OSError as exc:
            raise ProblemError(f"{path}: cannot be read ({exc.strerror or exc})") from exc

    @classmethod
    def from_npz_bytes(cls, data: bytes, source: str = "<bytes>") -> "Problem":
        """Parse the bytes of a ``.npz`` Problem file (what :meth:`load` does with a file)."""
        return cls._from_npz(io.BytesIO(data), source)

    @classmethod
    def _from_npz(cls, fh, source: str) -> "Problem":
        """From an open binary ``.npz`` file positioned at its start."""
        magic = fh.read(2)
        fh.seek(0)
        if magic != b"PK":
            raise ProblemError(f"{source}: not an .npz archive")
        fields = _read_npz(fh, source)
        for name in ("gamma", "max_steps", "name", "combination"):
            if fields[name].ndim != 0:
                raise ProblemError(f"{name}: expected a 0-d array, got shape {fields[name].shape}")
        for name in ("name", "combination"):
            if fields[name].dtype.kind != "U":
                raise ProblemError(f"{name}: expected a unicode string, got dtype {fields[name].dtype}")
        for name in ("gamma", "max_steps"):
            if fields[name].dtype.kind not in "fiu":
                raise ProblemError(f"{name}: expected a number, got dtype {fields[name].dtype}")
        fields["combination"] = str(fields["combination"])
        return cls(**fields)

    # ---- converters --------------------------------------------------------------------
    @classmethod
    def from_dense(
        cls,
        transitions: np.ndarray,
        source_rewards: np.ndarray | Sequence[np.ndarray],
        *,
        gamma: float,
        terminal: np.ndarray | None = None,
        initial: np.ndarray | None = None,
        combination: Combination | dict | str | None = None,
        max_steps: int = 100,
        name: str = "dense",
    ) -> "Problem":
        """From dense ``T[s, a, s']`` ``(S, A, S)`` and rewards ``(n, S, A, S)`` or ``(n, S, A)``.

        ``K`` becomes the largest support size; successors are stored most probable first.
        ``terminal`` defaults to none, ``initial`` to state 0, ``combination`` to the sum.
        """
        T = _array(transitions, "transitions", "fiu", np.float64, 3)
        S, A, S2 = T.shape
        if S2 != S:
            raise ProblemError(f"transitions: expected shape (S, A, S), got {T.shape}")
        R = np.asarray(source_rewards, dtype=np.float64) if not isinstance(source_rewards, np.ndarray) \
            else source_rewards
        if R.ndim == 3 and R.shape == (len(R), S, A):
            R = np.broadcast_to(R[..., None], (R.shape[0], S, A, S))
        if R.ndim != 4 or R.shape[1:] != (S, A, S):
            raise ProblemError(f"source_rewards: expected shape (n, {S}, {A}, {S}) or (n, {S}, {A}), got {R.shape}")
        _finite(T, "transitions")
        K = max(1, int((T > 0).sum(axis=2).max()))
        order = np.argsort(-T, axis=2, kind="stable")[:, :, :K]
        prob = np.take_along_axis(T, order, axis=2)
        nxt = np.where(prob > 0, order, order[:, :, :1])
        rew = np.take_along_axis(R, np.broadcast_to(order, (R.shape[0],) + order.shape), axis=3)
        rew = np.where(prob > 0, rew, 0.0)
        if terminal is None:
            terminal = np.zeros(S, dtype=bool)
        if initial is None:
            initial = np.eye(S)[0]
        return cls(next_state=nxt, prob=prob, source_rewards=rew, terminal=terminal, initial=initial,
                   gamma=gamma, combination=combination, max_steps=max_steps, name=name)

    @classmethod
    def from_mdptoolbox(
        cls,
        P: np.ndarray | Sequence[np.ndarray],
        R: Sequence[np.ndarray],
        *,
        gamma: float,
        **kwargs,
    ) -> "Problem":
        """From pymdptoolbox-style ``P`` ``(A, S, S)`` and one reward per source.

        Each source reward uses a pymdptoolbox shape: ``(S,)`` (per state), ``(S, A)``
        or ``(A, S, S)`` (per transition). Other keywords as :meth:`from_dense`.
        """
        mats = [np.asarray(p.toarray() if hasattr(p, "toarray") else p, dtype=np.float64) for p in P]
        Pa = np.stack(mats)
        if Pa.ndim != 3 or Pa.shape[1] != Pa.shape[2]:
            raise ProblemError(f"P: expected shape (A, S, S), got {Pa.shape}")
        A, S, _ = Pa.shape
        if isinstance(R, np.ndarray) and R.ndim in (1, 2) or (isinstance(R, np.ndarray) and R.shape == (A, S, S)):
            R = [R]
        rewards = []
        for i, r in enumerate(R):
            r = np.asarray(r.toarray() if hasattr(r, "toarray") else r, dtype=np.float64)
            if r.shape == (S,):
                r = np.broadcast_to(r[:, None, None], (S, A, S))
            elif r.shape == (S, A):
                r = np.broadcast_to(r[:, :, None], (S, A, S))
            elif r.shape == (A, S, S):
                r = r.transpose(1, 0, 2)
            else:
                raise ProblemError(f"R[{i}]: expected shape ({S},), ({S}, {A}) or ({A}, {S}, {S}), got {r.shape}")
            rewards.append(r)
        return cls.from_dense(Pa.transpose(1, 0, 2), np.stack(rewards), gamma=gamma, **kwargs)
