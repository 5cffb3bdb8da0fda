"""numba's on-disk cache, made safe for processes that compile the same function at once, and
for callers of parallel kernels compiled after those kernels came from the cache.

numba saves a compiled overload by reading the function's index (``.nbi``), choosing the first
free data-file number, writing the index, then the data (``.nbc``). Two processes compiling at
once (pytest-xdist workers, loky workers on a fresh install) can choose the same number for
different signatures, or one can lose the other's index entry: a later process then loads one
signature's machine code for another, and crashes (numba issues #4807 and #10128).

:func:`install` replaces ``numba.core.caching.IndexDataCacheFile.save`` with one that holds an
exclusive ``flock`` on ``<index>.lock`` while it rereads the index, writes the data and only then
the index, so an index never names a file that is not yet written. Loads need no lock: each
file is replaced atomically. Where ``fcntl`` is missing (Windows) or the lock file cannot be
created, numba's own save runs.

A second defect made a fresh process segfault in ``pm_iterate`` on a cache that a cold
``pytest -n auto`` had written (numba issue #8578; 2 of 418 tests crashed so in a warm run). A ``parallel=True`` function records, in its compile result's
``reload_init``, that loading it from the cache must first start numba's threading layer, and a
caller compiled with it inherits the record through the callee's code library. But a callee
loaded *from the cache* gets a library without the record, so a caller compiled in a process
that had loaded its parallel callee (one test worker loading what the other saved) was saved
without it; a later process that loaded that caller and called it before any other parallel
code ran entered the parallel scheduler with no threads started, and crashed. :func:`install`
also wraps ``CompileResult._rebuild`` (a cache load): machine code that calls the parallel
scheduler starts the threading layer before it loads, whatever its entry recorded (entries that
earlier versions saved load safely), and the loaded library gets its ``reload_init`` back, so
callers compiled against it are saved with it. qmanip's modules with cached kernels import this
first.
"""

from __future__ import annotations

import os

from numba.core import caching, compiler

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


_numba_rebuild = compiler.CompileResult._rebuild.__func__


#: Symbols of numba's threading layer that parallel machine code calls (``parfor_lowering``).
_SCHEDULER = (b"do_scheduling_signed", b"do_scheduling_unsigned")


def _calls_scheduler(libdata) -> bool:
    try:
        code = libdata[2][0]
    except (IndexError, TypeError):
        return False
    return isinstance(code, bytes) and any(name in code for name in _SCHEDULER)


def _rebuild(cls, target_context, libdata, *args, **kwargs):
    """numba's ``CompileResult._rebuild`` (a cache load). Code that calls the parallel scheduler
    starts the threading layer first; the library keeps the result's ``reload_init`` (that
    start), for the callers that link it."""
    if _calls_scheduler(libdata):
        from numba.np.ufunc.parallel import _launch_threads

        _launch_threads()
    cres = _numba_rebuild(cls, target_context, libdata, *args, **kwargs)
    if cres.reload_init:
        cres.library._reload_init.update(cres.reload_init)
    return cres


def _install_reload() -> bool:
    cr = compiler.CompileResult
    if getattr(cr._rebuild, "__func__", None) is _rebuild:
        return True
    if not hasattr(cr, "reload_init"):
        return False
    cr._rebuild = classmethod(_rebuild)
    return True


def install() -> bool:
    """Put the locked save and the loaded libraries' ``reload_init`` in place (once); False where
    the save cannot be (no ``fcntl``, or a numba whose cache class lacks the methods it uses)."""
    _install_reload()
    cls = caching.IndexDataCacheFile
    if cls.save is _save:
        return True
    if fcntl is None or not all(hasattr(cls, n) for n in ("_load_index", "_save_index", "_save_data", "_data_name",
                                                          "_load_data")):
        return False
    cls.save = _save
    return True


install()
