"""qmanip's own numba cache (:mod:`qmanip.kernels.jitcache`): saves under a lock, loads that keep the
threading layer's start, a stamp over every kernel source, and nothing of numba patched."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import qmanip

ROOT = Path(qmanip.__file__).resolve().parent

WRITER = r"""
import sys, time
import qmanip.kernels.jitcache as jc
path, who, n, go = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
while time.time() < go:  # both start together, whatever their imports took
    pass
for i in range(n):
    f = jc._Index(path, "f", ("stamp", 1))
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


def test_qmanip_kernels_carry_their_own_cache_and_numba_is_untouched():
    from numba.core import caching, compiler

    saved, rebuilt = caching.IndexDataCacheFile.save, compiler.CompileResult._rebuild
    from qmanip.kernels import jitcache as _jitcache
    from qmanip import kernels
    from qmanip.bounds import practice
    from qmanip.kernels import sampling  # noqa: F401
    from qmanip.learning import evaluation, loop

    assert caching.IndexDataCacheFile.save is saved and compiler.CompileResult._rebuild == rebuilt
    for kernel in (kernels.sweep_loop, kernels._pm_loop, kernels.reachable_states, practice._learn_source,
                   loop._run_seed, evaluation.exact_return):
        assert isinstance(kernel._cache, _jitcache._Cache), kernel
        assert kernel._cache._cache_file._source_stamp == ("qmanip", _jitcache.sources_stamp())


def test_every_file_with_compiled_code_is_in_the_stamp():
    """A cached kernel's machine code may inline helpers from any of these files: each is in
    KERNEL_SOURCES, so that a change to any of them recompiles every kernel."""
    from qmanip.kernels.jitcache import KERNEL_SOURCES

    compiled = sorted(str(f.relative_to(ROOT)) for f in ROOT.rglob("*.py")
                      if any(m in f.read_text() for m in ("njit(", "@intrinsic", "prange(")))
    assert set(compiled) <= set(KERNEL_SOURCES), sorted(set(compiled) - set(KERNEL_SOURCES))
    assert all((ROOT / name).is_file() for name in KERNEL_SOURCES)


STAMP = r"""
import sys
import numpy as np
import qmanip.kernels as k
from qmanip import domains
p = domains.make("dollar-euro", sbf=2)
m = k.read_only(p.next_state, p.lite_model, p.terminal)
k.reachable_states(*m, p.initial > 0, np.zeros(p.S, np.int64))
print(sum(k.reachable_states.stats.cache_misses.values()), sum(k.reachable_states.stats.cache_hits.values()))
"""


@pytest.mark.slow  # a copy of the package and three subprocesses (CI runs it)
def test_a_change_to_another_kernel_source_recompiles_every_kernel(tmp_path):
    """numba stamps a cached kernel with its own file only; qmanip's stamp covers every file in
    KERNEL_SOURCES. In a copy of the package, a kernel cached once loads from the cache, and
    recompiles after an edit of ``sampling.py``, a file it does not live in."""
    pkg = tmp_path / "site"
    shutil.copytree(ROOT, pkg / "qmanip", ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    env = {**os.environ, "PYTHONPATH": str(pkg), "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def run():
        p = subprocess.run([sys.executable, "-c", STAMP], env=env, capture_output=True, text=True, timeout=300,
                           cwd=tmp_path)
        assert p.returncode == 0, p.stderr[-2000:]
        return [int(x) for x in p.stdout.split()]

    assert run() == [1, 0]          # compiled and saved
    assert run() == [0, 1]          # loaded
    with open(pkg / "qmanip" / "kernels" / "sampling.py", "a") as fh:
        fh.write("\n# an edit of a helper file\n")
    assert run() == [1, 0]          # stale: compiled again


KERNELS = r"""
import sys
import numpy as np
from numba import prange
if sys.argv[1] == "qmanip":
    from qmanip.kernels.jitcache import njit
else:
    from numba import njit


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
sys.argv = sys.argv[:1] + sys.argv[2:]   # kern reads its own argv[1]: which njit
import kern
f = getattr(kern, sys.argv[2])
assert f(np.arange(1000.0)).sum() == 499500.0
print(sum(kern.inner.stats.cache_hits.values()), min(len(c.reload_init) for c in f.overloads.values()))
"""


@pytest.mark.slow  # subprocesses, each compiling or loading parallel kernels (CI runs it)
def test_callers_of_a_cached_parallel_kernel_are_saved_with_the_threads_start(tmp_path):
    """numba #8578, as a cold ``pytest -n auto`` met it: one process compiles a parallel kernel
    alone; the next loads it from the cache and compiles a caller of it. With numba's own cache
    the caller is saved without the threading layer's start (a third process that loaded it and
    called it first thing segfaulted); with qmanip's, the loaded kernel keeps its start and the
    caller is saved with it, so a third process loads and runs it."""
    (tmp_path / "kern.py").write_text(KERNELS)
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}

    def call(which, name, cache):
        p = subprocess.run([sys.executable, "-c", CALLER, "x", which, name], cwd=tmp_path,
                           env={**env, "NUMBA_CACHE_DIR": str(tmp_path / cache)}, capture_output=True, text=True,
                           timeout=300)
        assert p.returncode == 0, (which, name, p.returncode, p.stderr[-2000:])
        return [int(x) for x in p.stdout.split()]

    assert call("numba", "inner", "a")[1] >= 1
    assert call("numba", "outer", "a") == [1, 0]     # the kernel from the cache; the caller saved without the start
    assert call("qmanip", "inner", "b")[1] >= 1
    assert call("qmanip", "outer", "b")[0] == 1 and call("qmanip", "outer", "b")[1] >= 1   # saved with it, loaded


PROCESS = r"""
import os, sys
from numba.core import caching, compiler
import numba
before_env = dict(os.environ)
before = (caching.IndexDataCacheFile.save, caching.FunctionCache, compiler.CompileResult._rebuild, numba.njit,
          caching.Cache._load_overload, caching.CompileResultCacheImpl.rebuild)
import qmanip as qm
p = qm.domains.make("race-track", sbf=3)
b = qm.mqm_bounds(p)
after = (caching.IndexDataCacheFile.save, caching.FunctionCache, compiler.CompileResult._rebuild, numba.njit,
         caching.Cache._load_overload, caching.CompileResultCacheImpl.rebuild)
assert dict(os.environ) == before_env, set(os.environ.items()) ^ set(before_env.items())
assert all(x is y or x == y for x, y in zip(before, after))
assert "qmanip" not in repr(caching.IndexDataCacheFile.save)
print("ok", b.sound)
"""


@pytest.mark.slow  # two cold processes compiling at once (CI runs it)
def test_importing_qmanip_changes_nothing_outside_it_even_two_processes_at_once(tmp_path):
    """Two processes import qmanip and compute bounds at once, into one empty numba cache (the case of numba #8578): both succeed, and neither sees an environment variable
    or a numba class changed."""
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "cache")
    procs = [subprocess.Popen([sys.executable, "-c", PROCESS], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=900) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outs]
    assert all(o[0].strip() == "ok True" for o in outs)
