"""qmanip's own numba cache: :func:`njit` is ``numba.njit`` whose ``cache=True`` gives the
dispatcher a cache of qmanip's (set on that dispatcher only, as numba's ``enable_caching``
does; nothing of numba is patched, and other numba code in the process is untouched).

It differs from numba's ``FunctionCache`` in three ways:

- **Saves hold a lock.** numba saves an overload by reading the function's index (``.nbi``),
  choosing the first free data-file number, writing the index, then the data (``.nbc``). Two
  processes compiling at once (pytest-xdist workers, loky workers on a fresh install) can choose
  the same number for different signatures, or one can lose the other's entry: a later process
  then loads one signature's machine code for another, and crashes (numba issues #4807 and
  #10128). :class:`_Index` holds an exclusive ``flock`` on ``<index>.lock`` while it rereads the
  index, writes the data and only then the index. Loads need no lock: each file is replaced
  atomically. Without ``fcntl`` (Windows) numba's own save runs.
- **A loaded kernel keeps its threading-layer start.** A ``parallel=True`` function records in
  its compile result's ``reload_init`` that loading it must first start numba's threading layer;
  a caller compiled with it inherits the record through the callee's code library. numba's load
  gives the library no record, so a caller compiled in a process that had loaded its parallel
  callee was saved without it, and a later process that loaded that caller and called it before
  any other parallel code crashed (numba issue #8578). :class:`_Impl` puts the record back on
  the loaded library, so such callers are saved with it.
- **Freshness is the kernels' sources, all of them.** numba stamps an index with its own
  file's time and size only, so a change to an inline helper in another file (``sampling.py``'s,
  say) left its callers' stale machine code in use. Every qmanip index is stamped with a hash of
  the text of every file in :data:`KERNEL_SOURCES` (and numba's version, as numba does): any
  change to any of them recompiles every kernel. ``tests/test_jitcache.py`` checks that the
  list holds every qmanip file with compiled code.
"""

from __future__ import annotations

import hashlib
import os
import pickle
from pathlib import Path

import numba
from numba.core import caching

try:
    import fcntl
except ImportError:  # pragma: no cover - not on Linux or macOS
    fcntl = None

__all__ = ["njit", "KERNEL_SOURCES", "sources_stamp"]

#: The files, relative to the package, whose text a compiled kernel may depend on.
KERNEL_SOURCES = ("kernels/ball.py", "kernels/bounds.py", "kernels/evaluation.py", "kernels/expectation.py", "kernels/intervals.py",
                  "kernels/jitcache.py", "kernels/loops.py", "kernels/prefetch.py", "kernels/reachability.py",
                  "kernels/records.py", "kernels/sampling.py", "kernels/sources.py", "kernels/sweeps.py", "bounds/practice.py",
                  "learning/evaluation.py", "learning/greedy.py", "learning/loop.py", "learning/sqb.py")

_STAMP: str | None = None


def sources_stamp() -> str:
    """The SHA-256 of :data:`KERNEL_SOURCES`' text, in order (computed once per process)."""
    global _STAMP
    if _STAMP is None:
        root = Path(__file__).resolve().parent.parent   # the qmanip package
        h = hashlib.sha256()
        for name in KERNEL_SOURCES:
            h.update(name.encode() + b"\0" + (root / name).read_bytes() + b"\0")
        _STAMP = h.hexdigest()
    return _STAMP


class _Index(caching.IndexDataCacheFile):
    """numba's index and data files, saved under an exclusive lock (module docstring). An index
    that cannot be read back (written by another layout of qmanip, whose pickled types no longer
    import, or damaged) counts as empty, as a stale one does: the kernel is compiled again."""

    def _load_index(self):
        try:
            return super()._load_index()
        except (ImportError, AttributeError, EOFError, ValueError, TypeError, pickle.UnpicklingError):
            return {}

    def save(self, key, data):
        if fcntl is None:  # pragma: no cover
            return super().save(key, data)
        try:
            fd = os.open(self._index_path + ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        except OSError:
            return super().save(key, data)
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


class _Impl(caching.CompileResultCacheImpl):
    """numba's load of a compile result, with the result's ``reload_init`` put back on its code
    library (module docstring)."""

    def rebuild(self, target_context, payload):
        cres = super().rebuild(target_context, payload)
        if cres.reload_init:
            cres.library._reload_init.update(cres.reload_init)
        return cres


class _Cache(caching.FunctionCache):
    """A function's cache in numba's cache folder, with qmanip's index, load and stamp."""

    _impl_class = _Impl

    def __init__(self, py_func):
        super().__init__(py_func)
        self._cache_file = _Index(cache_path=self._cache_path, filename_base=self._impl.filename_base,
                                  source_stamp=("qmanip", sources_stamp()))


def njit(*args, **options):
    """``numba.njit`` (same arguments); ``cache=True`` caches with :class:`_Cache`, on this
    dispatcher only."""
    cache = options.pop("cache", False)

    def wrap(func):
        dispatcher = numba.njit(**options)(func)
        if cache:
            dispatcher._cache = _Cache(dispatcher.py_func)
        return dispatcher

    if args and callable(args[0]) and len(args) == 1 and not options:
        return wrap(args[0])
    if args:
        raise TypeError("qmanip.kernels.jitcache.njit: pass options by keyword")
    return wrap
