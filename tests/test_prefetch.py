"""The sweeps' cache hint (:mod:`qmanip.kernels.prefetch`): it compiles for every table the kernels
pass it and changes no value (the kernels' own tests compare their results with dense twins
bit for bit; these pin the hint itself)."""

import subprocess
import sys

import numpy as np
import pytest
from numba import njit
from numba.core.errors import TypingError

from qmanip.kernels.prefetch import prefetch, prefetch_row


@njit(cache=False)
def _gather(table, rows, index):
    # the sum of rows[index[i], 0] (rows: table as (S, -1)), each hinted in table eight reads
    # ahead (past the end: itself)
    acc = 0.0
    n = index.shape[0]
    for i in range(n):
        prefetch(table, index[min(i + 8, n - 1)])
        acc += rows[index[i], 0]
    return acc


def _in_order(table, index):
    acc = 0.0
    for i in index:
        acc += float(table[i].flat[0])
    return acc


@pytest.mark.parametrize("shape", [(50,), (50, 2), (50, 3, 4)])
@pytest.mark.parametrize("index_dtype", [np.int32, np.int64])
def test_the_hint_compiles_for_each_table_and_changes_nothing(shape, index_dtype):
    rng = np.random.default_rng(0)
    table = rng.standard_normal(shape)
    index = rng.integers(0, shape[0], 200).astype(index_dtype)
    before = table.copy()
    want = _in_order(table, index)
    rows = table.reshape(shape[0], -1)
    assert _gather(table, rows, index) == want
    ro = table.view()
    ro.flags.writeable = False
    assert _gather(ro, rows, index) == want
    assert _gather(table[::2], rows[::2], index // 2) == _in_order(table[::2], index // 2)
    np.testing.assert_array_equal(table, before)


@njit(cache=False)
def _row_sum(table, rows, index, action):
    # the sum of rows[index[i], action[i], 0] (rows: table as (S, A, -1)) over i, each row hinted
    # in table first
    acc = 0.0
    for i in range(index.shape[0]):
        prefetch_row(table, index[i], action[i])
        acc += rows[index[i], action[i], 0]
    return acc


@pytest.mark.parametrize("shape", [(30, 4), (30, 4, 3)])
def test_the_row_hint_compiles_for_tables_of_two_dimensions_or_more(shape):
    rng = np.random.default_rng(1)
    table = rng.standard_normal(shape)
    index = rng.integers(0, shape[0], 50).astype(np.int32)
    action = rng.integers(0, shape[1], 50)
    want = 0.0
    for i, a in zip(index, action):
        want += float(table[i, a].ravel()[0])
    assert _row_sum(table, table.reshape(shape[0], shape[1], -1), index, action) == want

    @njit
    def one_d(t):
        prefetch_row(t, 0, 0)

    with pytest.raises(TypingError):
        one_d(np.zeros(3))


def test_the_hint_refuses_what_is_not_an_array_and_an_integer():
    @njit
    def bad_index(t):
        prefetch(t, 1.5)

    @njit
    def bad_table(x):
        prefetch(x, 1)

    with pytest.raises(TypingError):
        bad_index(np.zeros(3))
    with pytest.raises(TypingError):
        bad_table(2.0)


@pytest.mark.slow  # a subprocess (CI runs it)
def test_a_kernel_with_the_hint_loads_from_numbas_cache():
    """The hinted sweeps are cached like the rest: a second process compiles nothing."""
    code = ("import numpy as np, qmanip as qm\n"
            "from qmanip import kernels as K\n"
            "p = qm.domains.make('random', S=40, A=3, K=2, seed=0)\n"
            "m = K.slot_model(p.next_state, p.prob, p.source_rewards[0], p.terminal)\n"
            "K.expect_sweep(m, p.gamma, np.zeros((40, 3)))\n"
            "print(sum(len(f.stats.cache_misses) for f in (K._expect_sweep, K._expect_rows)))\n")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    assert out.stdout.strip() == "0"
