"""The compiled code: sweeps over the padded ``(S, A, K)`` arrays (numba), behind typed records.

The arrays a sweep reads are grouped into one record, checked once at the Python boundary
(:func:`slot_model`, :func:`lite_model`, :func:`interval_arrays`):

- :class:`SlotModel` ``(next_state, prob, reward, terminal)``: expectation backups (value
  iteration, policy evaluation, Q* and Q^mu together);
- :class:`LiteModel` ``(next_state, reach, rewards, weights, terminal)``: the Q-M / M-Q-M
  backups, which read only which slots are reachable, and the reward ``w_1 R_1 + w_2 R_2`` of
  a linear target of two sources from their own arrays (no ``(S, A, K)`` target array);
- :class:`IntervalArrays` ``(next_state, lo, hi, miss, reward, terminal)``: interval Q-M / M-Q-M;
- :class:`BoundParams` ``(gamma, ub_shift, lb_shift, monotone, r_lo, r_hi)``: the scalars of
  a bound sweep (noise shifts, M-Q-M's clamp, the rewards of unseen transitions);
- :class:`Stop` ``(tol, max_sweeps, nchunks)``: when a loop stops and how a sweep is split.

An iterate is a record too: :class:`ValueTables` ``(q, v)`` or :class:`BoundTables`
``(ub, lb, v)``, ``v`` holding gamma times the state values. Every sweep is synchronous (Jacobi):
it reads one record and writes its spare, so states are independent and the result does not
depend on the number of threads. Each backup comes as a serial row function (``_*_rows``), a
parallel wrapper that splits the states into chunks (``_*_par``) and one sweep (``_*_sweep``).
The Python entry points are the loops (``*_iterate``) and the single sweeps (``expect_sweep``,
``bound_sweep``, ``interval_sweep``, ``pm_sweep``: what :mod:`qmanip.bounds.operators` exposes and
the tests compare with dense twins), so a sweep under test is the sweep the loops run.

One loop runs the synchronous sweeps of every family: :func:`~qmanip.kernels.sweeps.sweep_loop`,
which numba specialises by the records' types (Q-M / M-Q-M on a :class:`LiteModel`, the interval
versions on :class:`IntervalArrays`, value iteration and policy evaluation with
:class:`ExpectParams`). A sweep passed to the loop as an argument would be simpler to read, but
numba caches no function that takes another compiled function (its cache key holds the
dispatcher's identity: a cache miss in every process, half a second on every first call), so the
family is chosen by type instead. The sources' modified policy iteration (:mod:`.sources`) keeps
its own loop: it interleaves evaluation sweeps and an extrapolation no other family has.

Every sweep's slot loop also hints the value-table rows of the successors
:data:`PREFETCH_SLOTS` slots ahead into the caches (:mod:`qmanip.kernels.prefetch`): a hint, so the
same bits, and on scattered successors the loads' misses overlap (10^6 random states, the
sources' full sweep: 0.21-0.23 s against 0.56 s). The sources' kernels index the model's arrays
directly instead of taking per-state row views, whose reference counts both threads contend
for when a view is passed to a call.

Work tables: for large problems the entry points allocate them with NumPy and pass them to
the compiled loops: NumPy advises transparent huge pages for arrays of 4 MB and more on
Linux, so the randomly gathered value tables cost fewer TLB misses than tables allocated
inside numba (``python benchmarks/scale.py`` at 10^6 states: M-Q-M sweep 0.31 s before,
0.24-0.26 s after). Small problems allocate inside numba (``_*_alloc_loop``), which keeps
the per-call dispatch short.
"""

import importlib as _importlib

#: every name of the kernels -> the module that defines it (each loads on first use: importing this
#: package loads neither numba nor any kernel)
_WHERE = {
    "BoundParams": "records",
    "BoundTables": "records",
    "DENSE_EVAL_STATES": "evaluation",
    "EPS": "sources",
    "EVAL_FRACTION": "sources",
    "EXTRAPOLATE_MAX_GAMMA": "sources",
    "EXTRAPOLATE_RATE": "sources",
    "EXTRAPOLATE_STALLS": "sources",
    "EvalWork": "evaluation",
    "FLOOR_STALLS": "sources",
    "FLOOR_ULPS": "sources",
    "HUGE_PAGE_BYTES": "loops",
    "IntervalArrays": "records",
    "LiteModel": "records",
    "PARALLEL_SLOTS": "loops",
    "PREFETCH_SLOTS": "loops",
    "PROGRESS_SLOTS": "loops",
    "REACH_AHEAD": "reachability",
    "SUM_BLOCK": "evaluation",
    "SlotModel": "records",
    "SourceModel": "sources",
    "Stop": "records",
    "ValueTables": "records",
    "ExpectParams": "records",
    "BallArrays": "records",
    "ball_arrays": "records",
    "ball_sweep": "ball",
    "ball_move": "ball",
    "_ball_sweep": "ball",
    "_ball_rows": "ball",
    "sweep_loop": "sweeps",
    "family_sweep": "sweeps",
    "family_values": "sweeps",
    "_BOOL": "records",
    "_F64": "records",
    "_INDEX": "records",
    "_NO_POLICY": "expectation",
    "_abs_max_v": "sources",
    "_ahead": "loops",
    "_bound_alloc_loop": "bounds",
    "_bound_par": "bounds",
    "_bound_rows": "bounds",
    "_bound_sweep": "bounds",
    "_bound_tables": "bounds",
    "_bound_values": "bounds",
    "_check": "records",
    "_check_slots": "records",
    "_chunked": "loops",
    "_expect_alloc_loop": "expectation",
    "_expect_par": "expectation",
    "_expect_rows": "expectation",
    "_expect_sweep": "expectation",
    "_expect_values": "expectation",
    "_hinge3": "intervals",
    "_interval_par": "intervals",
    "_interval_rows": "intervals",
    "_interval_sweep": "intervals",
    "_one_source": "sources",
    "_pm_adopt": "evaluation",
    "_pm_alloc_loop": "sources",
    "_pm_eval_block": "evaluation",
    "_pm_eval_par": "evaluation",
    "_pm_eval_rows": "evaluation",
    "_pm_eval_sweep": "evaluation",
    "_pm_greedy": "evaluation",
    "_pm_greedy_par": "evaluation",
    "_pm_greedy_rows": "evaluation",
    "_pm_loop": "sources",
    "_pm_par": "sources",
    "_pm_policy": "evaluation",
    "_pm_rows": "sources",
    "_pm_shift_par": "evaluation",
    "_pm_shift_rows": "evaluation",
    "_pm_solve_policy": "evaluation",
    "_pm_sweep": "sources",
    "_pm_transpose": "evaluation",
    "_pm_transpose_par": "evaluation",
    "_pm_transpose_rows": "evaluation",
    "_pm_values": "sources",
    "_pm_values_par": "sources",
    "_pm_values_rows": "sources",
    "_small": "loops",
    "_store": "bounds",
    "_zero_state": "bounds",
    "bound_iterate": "bounds",
    "bound_sweep": "bounds",
    "chunks_for": "loops",
    "eval_work": "evaluation",
    "expect_iterate": "expectation",
    "expect_sweep": "expectation",
    "greedy_mass": "intervals",
    "interval_arrays": "records",
    "interval_iterate": "intervals",
    "interval_mass": "intervals",
    "interval_sweep": "intervals",
    "lite_model": "records",
    "mass_width": "intervals",
    "mpi_evals": "sources",
    "pm_iterate": "sources",
    "pm_sweep": "sources",
    "reachable_states": "reachability",
    "read_only": "records",
    "slot_model": "records",
    "source_model": "sources",
    "stop": "records",
}

__all__ = ["BoundParams", "BoundTables", "IntervalArrays", "LiteModel", "SlotModel", "SourceModel", "Stop", "ValueTables", "bound_iterate", "bound_sweep", "chunks_for", "expect_iterate", "expect_sweep", "interval_arrays", "interval_iterate", "interval_sweep", "lite_model", "pm_iterate", "pm_sweep", "reachable_states", "read_only", "slot_model", "source_model", "stop"]


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module 'qmanip.kernels' has no attribute {name!r}")
    value = getattr(_importlib.import_module(f"qmanip.kernels.{_WHERE[name]}"), name)
    globals()[name] = value
    return value
