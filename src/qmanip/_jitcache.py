"""numba's on-disk cache, made safe for processes that compile the same function at once.

numba saves a compiled overload by reading the function's index (``.nbi``), choosing the first
free data-file number, writing the index, then the data (``.nbc``). Two processes compiling at
once (pytest-xdist workers, loky workers on a fresh install) can choose the same number for
different signatures, or one can lose the other's index entry: a later process then loads one
signature's machine code for another, and crashes (numba issues #4807 and #10128). On a fresh
clone, ``pytest -n auto`` left such a cache here: the next run segfaulted in ``pm_iterate``.

:func:`install` replaces ``numba.core.caching.IndexDataCacheFile.save`` with one that holds an
exclusive ``flock`` on ``<index>.lock`` while it rereads the index, writes the data and only then
the index, so an index never names a file that is not yet written. Loads need no lock: each
file is replaced atomically. Where ``fcntl`` is missing (Windows) or the lock file cannot be
created, numba's own save runs. qmanip's modules with cached kernels import this first.
"""

from __future__ import annotations

import os

from numba.core import caching

try:
    import fcntl
except ImportError:  # pragma: no cover - not on Linux or macOS
    fcntl = None

_numba_save = caching.IndexDataCacheFile.save


def _save(self, key, data):
    try:
        fd = os.open(self._index_path + ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:
        return _numba_save(self, key, data)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        overloads = self._load_index()
        name = overloads.get(key)
        if name is None:
            taken = set(overloads.values())
            i = 1
            while self._data_name(i) in taken:
                i += 1
            name = self._data_name(i)
        self._save_data(name, data)
        if overloads.get(key) != name:
            overloads[key] = name
            self._save_index(overloads)
    finally:
        os.close(fd)  # closing the descriptor releases the lock


def install() -> bool:
    """Put the locked save in place (once); False where it cannot be (no ``fcntl``, or a numba
    whose cache class lacks the methods it uses)."""
    cls = caching.IndexDataCacheFile
    if cls.save is _save:
        return True
    if fcntl is None or not all(hasattr(cls, n) for n in ("_load_index", "_save_index", "_save_data", "_data_name",
                                                          "_load_data")):
        return False
    cls.save = _save
    return True


install()
