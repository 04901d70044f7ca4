"""The CPU's cycle counter, readable inside numba kernels: what splits one kernel call's time
among its parts (a Python timer costs ~0.3 us a read, a kernel's part can take 2 us).

`cycle_count()` is llvm.readcyclecounter (rdtsc on x86-64: a constant-rate counter, so it
counts wall time at a fixed frequency, ~20 cycles a read); 0 on a target without one.
`cycles_per_second()` measures the rate against time.perf_counter.
"""

from __future__ import annotations

import time

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from mrmap.protocol.kernel_cache import njit


@intrinsic
def _read_cycle_counter(typingctx):
    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(64), [])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.readcyclecounter")
        return builder.call(fn, [])
    return types.int64(), codegen


@njit(cache=True, inline="always")
def cycle_count():
    """The cycle counter now [cycles] (int64)."""
    return _read_cycle_counter()


def cycles_per_second(duration_s: float = 0.02) -> float:
    """The counter's rate [cycles/s], measured over ~duration_s of wall time (0.0 if the
    counter does not run)."""
    c0, t0 = cycle_count(), time.perf_counter()
    while time.perf_counter() - t0 < duration_s:
        pass
    c1, t1 = cycle_count(), time.perf_counter()
    return max(0.0, (c1 - c0) / (t1 - t0))
