"""A cache hint for the sweeps' random reads: ``prefetch(table, i)`` asks the processor to bring
the cache line of ``table[i, 0, ...]`` into its caches, ``prefetch_row(table, i, j)`` that of
``table[i, j, 0, ...]``, and neither does anything else (LLVM's ``llvm.prefetch``: read, keep in
all cache levels; never faults, changes no value).

Every sweep gathers ``V(s')`` for each slot from a table of all states, a read that misses the
caches on large problems with scattered successors. Out-of-order execution overlaps only the
few of those misses that fit in its window; a sweep that asks for the successors of a state a
few dozen slots ahead keeps many more of them in flight. The sources' full sweep on 10^6
random states (A = K = 9) took 0.21-0.23 s with the hint against 0.56 s without, bit for bit
the same (benchmarks/RESULTS.md).
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


def _codegen(context, builder, signature, args):
    # llvm.prefetch of the element the leading integer indices name (the rest 0)
    arrty = signature.args[0]
    arr = context.make_array(arrty)(context, builder, args[0])
    lead = [context.cast(builder, v, t, types.intp) for v, t in zip(args[1:], signature.args[1:])]
    zero = context.get_constant(types.intp, 0)
    ptr = cgutils.get_item_pointer(context, builder, arrty, arr, lead + [zero] * (arrty.ndim - len(lead)),
                                   wraparound=False)
    i8p = ir.IntType(8).as_pointer()
    i32 = ir.IntType(32)
    fn = builder.module.declare_intrinsic("llvm.prefetch", [i8p], ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]))
    # read (0), keep in every level (3), data cache (1)
    builder.call(fn, [builder.bitcast(ptr, i8p), ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])
    return context.get_dummy_value()


@intrinsic
def prefetch(typingctx, table, i):
    """Hint ``table[i, 0, ...]`` (``table`` an array, ``i`` an integer) into the caches."""
    if not isinstance(table, types.Array) or not isinstance(i, types.Integer):
        return None
    return types.void(table, i), _codegen


@intrinsic
def prefetch_row(typingctx, table, i, j):
    """Hint ``table[i, j, 0, ...]`` (``table`` an array of 2 or more dimensions) into the caches."""
    if not (isinstance(table, types.Array) and table.ndim >= 2 and isinstance(i, types.Integer)
            and isinstance(j, types.Integer)):
        return None
    return types.void(table, i, j), _codegen
