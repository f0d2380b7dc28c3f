"""A software prefetch for numba kernels: ``prefetch(a, i)`` asks the CPU to bring ``a[i]``'s cache line in.

The dense step (:mod:`mapfilter._road_kernel`) visits the runs in order, and
each run reads a few short pieces of large tables at addresses no hardware
prefetcher can guess: its first entry row's codes (a new cache line per run,
the rows of the run before lying between) and the weights of its entry
tree's sources (the ends of other runs, anywhere in the belief). Each such
load waits on memory, one after the other: at 10⁶ states finding how far
every run's first entry row reaches took 4.7 ms, 110 ns per run, where the
same loop over the row pointers alone took 0.1 ms (measured). Naming those
addresses a few runs ahead lets the waits overlap.

A prefetch is a hint, never a load: it cannot fault, and the numbers a
kernel computes do not depend on it. It compiles to LLVM's
``llvm.prefetch`` (read, high locality, data cache), which LLVM drops on a
target without one. The index is neither checked nor wrapped: callers keep
it within the array.
"""

from __future__ import annotations

from typing import Any

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

_I32 = ir.IntType(32)
#: llvm.prefetch(address, rw = 0: a read, locality = 3: keep in every cache level, cache type = 1: data)
_READ, _LOCALITY, _DATA = ir.Constant(_I32, 0), ir.Constant(_I32, 3), ir.Constant(_I32, 1)


@intrinsic
def prefetch(typingctx: Any, array: Any, index: Any) -> Any:
    """Prefetch the cache line of ``array[index]`` (a 1-D array, an integer index) for reading; returns None.

    Parameters
    ----------
    array
        A 1-D numpy array (any dtype, C or any layout).
    index
        Its element's index (signed or unsigned; no wraparound, no bounds check).
    """
    if not isinstance(array, types.Array) or array.ndim != 1 or not isinstance(index, types.Integer):
        return None

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        aryty = sig.args[0]
        ary = context.make_array(aryty)(context, builder, value=args[0])
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [args[1]], wraparound=False,
                                       boundscheck=False)
        i8p = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), (i8p, _I32, _I32, _I32))
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0")
        builder.call(fn, (builder.bitcast(ptr, i8p), _READ, _LOCALITY, _DATA))
        return context.get_dummy_value()

    return types.void(array, index), codegen
