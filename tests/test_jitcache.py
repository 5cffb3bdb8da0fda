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
