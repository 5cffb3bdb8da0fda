"""numba's cache under processes that save at once (:mod:`qmanip._jitcache`)."""

import subprocess
import sys

import pytest

WRITER = r"""
import sys, time
from numba.core import caching
import qmanip._jitcache as jc
assert jc.install()
path, who, n, go = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
while time.time() < go:  # both start together, whatever their imports took
    pass
for i in range(n):
    f = caching.IndexDataCacheFile(path, "f", ("stamp", 1))
    f.save((who, i), (who, i))
"""


@pytest.mark.slow  # subprocesses (CI runs it)
def test_processes_saving_at_once_lose_no_entry_and_share_no_file(tmp_path):
    """Two processes save 300 overloads each into one index at once: every entry survives and
    loads its own data. numba's own save (read the index, pick a free number, write the index,
    then the data) loses entries here, or gives two signatures one file."""
    from numba.core import caching

    pytest.importorskip("fcntl")
    import time

    n = 300
    go = str(time.time() + 3.0)
    procs = [subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path), who, str(n), go]) for who in ("a", "b")]
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    f = caching.IndexDataCacheFile(str(tmp_path), "f", ("stamp", 1))
    index = f._load_index()
    assert len(index) == 2 * n and len(set(index.values())) == 2 * n
    for key in index:
        assert f.load(key) == key


def test_the_locked_save_is_in_place_once_qmanip_kernels_load():
    from numba.core import caching

    import qmanip._kernels  # noqa: F401
    from qmanip import _jitcache

    pytest.importorskip("fcntl")
    assert caching.IndexDataCacheFile.save is _jitcache._save


KERNELS = r"""
import numpy as np
from numba import njit, prange


@njit(cache=True, parallel=True)
def inner(x):
    s = np.zeros(4)
    for i in prange(4):
        s[i] = x[i::4].sum()
    return s


@njit(cache=True)
def outer(x):
    return inner(x)
"""

CALLER = r"""
import sys
import numpy as np
if sys.argv[2] == "qmanip":
    import qmanip._jitcache
import kern
f = getattr(kern, sys.argv[1])
assert f(np.arange(1000.0)).sum() == 499500.0
print(sum(kern.inner.stats.cache_hits.values()), min(len(c.reload_init) for c in f.overloads.values()))
"""


@pytest.mark.slow  # five subprocesses, each compiling or loading parallel kernels (CI runs it)
def test_callers_of_a_cached_parallel_kernel_load_and_run(tmp_path):
    """numba #8578, as a cold ``pytest -n auto`` met it: one process compiles a parallel kernel
    alone; the next loads it from the cache and compiles a caller of it; a third loads the caller
    and calls it first thing. Saved by numba's own code, the caller lacks the threading layer's
    start and the third process segfaulted (exit -11): qmanip's load starts the threads for it,
    and a caller that qmanip's load compiled is saved with the start, so plain numba runs it."""
    import glob
    import os

    (tmp_path / "kern.py").write_text(KERNELS)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(tmp_path)}

    def call(name, load):
        p = subprocess.run([sys.executable, "-c", CALLER, name, load], cwd=tmp_path, env=env, capture_output=True,
                           text=True, timeout=300)
        assert p.returncode == 0, (name, load, p.returncode, p.stderr[-2000:])
        return [int(x) for x in p.stdout.split()]

    assert call("inner", "numba")[1] >= 1
    assert call("outer", "numba") == [1, 0]  # the kernel from the cache; the caller saved without the start
    assert call("outer", "qmanip") == [0, 0]  # an entry saved so (loaded whole): it runs all the same
    for f in glob.glob(str(tmp_path / "cache" / "**" / "*outer*"), recursive=True):
        os.remove(f)
    assert call("outer", "qmanip") == [1, 1]  # compiled again against the cached kernel: saved with it
    assert call("outer", "numba") == [0, 1]  # which plain numba loads and runs
