"""Reading a Problem file (``.npz``, no pickles) that may be hostile: every member's header first
(shapes and dtypes against each other, the total size against the memory left), then the data a
chunk at a time, each chunk checked by the rules of :mod:`qmanip.model.validation` as it arrives.
"""

from __future__ import annotations

import math
import os
import zipfile
from pathlib import Path

import numpy as np

from qmanip.errors import ProblemError
from qmanip.model.validation import ELEMENT_RULES, FIELDS, ROW_SUM_TOL, element_error, off_rows, row_error, start_error

__all__ = ["read_npz", "not_regular", "MAX_TEXT"]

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
    """The per-element rules of one member (:data:`~qmanip.model.validation.ELEMENT_RULES`), run on
    each chunk as it is read (``__call__(block, start, source)``, ``block`` the chunk's whole
    elements, ``start`` the flat index of its first), so that a hostile file fails at its first bad
    chunk, and the sums of the probability rows and of the start distribution (which need
    ``terminal``, read before): the same rules and messages as construction's, naming the file."""

    def __init__(self, name: str, shape: tuple, fortran: bool, S: int, terminal: np.ndarray | None):
        self.name, self.shape, self.fortran, self.S, self.terminal = name, shape, fortran, S, terminal
        self.total = 0.0
        self.row = np.zeros(0)  # a probability row split across chunks

    def __call__(self, block: np.ndarray, start: int, source: str) -> None:
        name = self.name
        if name in ELEMENT_RULES:
            bad = np.flatnonzero(ELEMENT_RULES[name][0](block, self.S))
            if bad.size:
                at = np.unravel_index(start + int(bad[0]), self.shape, order="F" if self.fortran else "C")
                raise element_error(name, tuple(int(j) for j in at), block[bad[0]], self.S, f" in {source}")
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
            off = off_rows(rows, ~self.terminal[states])
            if off.size:
                r = first // K + int(off[0])
                raise row_error(r // A, r % A, rows[off[0]], f" in {source}")
        self.row = data[n * K:].copy()

    def finish(self, source: str) -> None:
        if self.name == "initial" and abs(self.total - 1.0) > ROW_SUM_TOL:
            raise start_error(self.total, f" in {source}")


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


def read_npz(fh, source: str) -> dict[str, np.ndarray]:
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
            for name in FIELDS:
                if name not in members:
                    raise ProblemError(f"{name}: missing from {source}")
            headers = {name: _member_header(zf, members[name], name, source) for name in FIELDS}
            _check_headers(headers, source)
            total = sum(math.prod(s) * d.itemsize for s, _, d in headers.values())
            require(total, f"{source}: its arrays", error=MemoryError)
            S = headers["next_state"][0][0]
            small = [n for n in FIELDS if n not in ("next_state", "prob", "source_rewards", "initial")]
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
