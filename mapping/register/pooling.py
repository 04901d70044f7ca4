"""Stage 3 of RegisterScan: coarse level l from level l-1's bit masks by 2x2 pooling (a
coarse cell is occupied if any of its fine cells is, else free if any is). Why: the coarse end
cell of a beam is exactly the parent of its fine end cell, so one raster serves every level
and each level stays a consistent map at its own resolution."""

from __future__ import annotations

import llvmlite.binding as llvm_binding
import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from mrmap.protocol.kernel_cache import njit

from .masks import _EVEN, _HELPER, _KERNEL, _ONE

# BMI2's pext (bit gather) for the 2x2 pooling, when numba compiles for this very CPU and it
# has one; else the shift/mask fold
_USE_PEXT = numba.config.CPU_NAME is None and \
    llvm_binding.get_host_cpu_features().get("bmi2", False)


@njit(**_HELPER)
def _pairs_or(x):
    """Bit k of the result = bit 2k | bit 2k+1 of x (k < 32): 2x2 pooling along a row."""
    x = (x | (x >> np.uint64(1))) & np.uint64(0x5555555555555555)
    x = (x | (x >> np.uint64(1))) & np.uint64(0x3333333333333333)
    x = (x | (x >> np.uint64(2))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    x = (x | (x >> np.uint64(4))) & np.uint64(0x00FF00FF00FF00FF)
    x = (x | (x >> np.uint64(8))) & np.uint64(0x0000FFFF0000FFFF)
    x = (x | (x >> np.uint64(16))) & np.uint64(0x00000000FFFFFFFF)
    return x


@njit(**_KERNEL)
def _pool_fold(fsrc, osrc, sext, sstride, sh, fdst, odst, dext, dstride, tmp):
    """2x2 pooling of the bit masks and their row extents, the portable version of
    _pool_pext: a coarse cell is occupied if any of its four fine cells is, else free if any
    is (occupied wins: free bits under occupied ones do not count). Two steps per row pair
    so that the heavy one runs over contiguous slices and vectorises: OR the rows and fold
    each word's bit pairs into tmp, then join two folded words into one coarse word (2.2x
    faster than doing both per coarse word)."""
    to = tmp[0]
    tf = tmp[1]
    for r in range(sh // 2):
        a0 = min(sext[2 * r, 0], sext[2 * r + 1, 0])
        a1 = max(sext[2 * r, 1], sext[2 * r + 1, 1])
        if a1 < a0:
            continue
        ca = (a0 >> 6) >> 1
        cb = ((a1 >> 6) >> 1) + 1
        nq = 2 * (cb - ca)  # fine words 2 ca .. 2 cb - 1 (the last may be the spare one)
        top = 2 * r * sstride + 2 * ca
        bot = top + sstride
        ot = osrc[top: top + nq]
        ob = osrc[bot: bot + nq]
        ft = fsrc[top: top + nq]
        fb = fsrc[bot: bot + nq]
        for q in range(nq):
            to[q] = _pairs_or(ot[q] | ob[q])
            tf[q] = _pairs_or((ft[q] & ~ot[q]) | (fb[q] & ~ob[q]))
        out_o = odst[r * dstride + ca: r * dstride + cb]
        out_f = fdst[r * dstride + ca: r * dstride + cb]
        for c in range(cb - ca):
            occ = to[2 * c] | (to[2 * c + 1] << np.uint64(32))
            out_o[c] = occ
            out_f[c] = (tf[2 * c] | (tf[2 * c + 1] << np.uint64(32))) & ~occ
        dext[r, 0] = a0 >> 1
        dext[r, 1] = a1 >> 1


@intrinsic
def _pext(typingctx, x, mask):
    """BMI2 parallel bit extract: the bits of x under mask, packed into the low bits."""
    sig = types.uint64(types.uint64, types.uint64)

    def codegen(context, builder, signature, args):
        i64 = ir.IntType(64)
        fn = builder.module.declare_intrinsic("llvm.x86.bmi.pext.64",
                                              fnty=ir.FunctionType(i64, [i64, i64]))
        return builder.call(fn, args)

    return sig, codegen


@njit(**_KERNEL)
def _pool_pext(fsrc, osrc, sext, sstride, sh, fdst, odst, dext, dstride, tmp):
    """_pool_fold with pext: per coarse word, OR the two rows' fine words, OR each bit pair
    and gather the even bits (~4x fewer operations than the fold)."""
    for r in range(sh // 2):
        a0 = min(sext[2 * r, 0], sext[2 * r + 1, 0])
        a1 = max(sext[2 * r, 1], sext[2 * r + 1, 1])
        if a1 < a0:
            continue
        ca = (a0 >> 6) >> 1
        cb = ((a1 >> 6) >> 1) + 1
        top = 2 * r * sstride
        bot = top + sstride
        out = r * dstride
        for c in range(ca, cb):
            q = 2 * c
            ot0 = osrc[top + q]
            ob0 = osrc[bot + q]
            ot1 = osrc[top + q + 1]
            ob1 = osrc[bot + q + 1]
            o0 = ot0 | ob0
            o1 = ot1 | ob1
            f0 = (fsrc[top + q] & ~ot0) | (fsrc[bot + q] & ~ob0)
            f1 = (fsrc[top + q + 1] & ~ot1) | (fsrc[bot + q + 1] & ~ob1)
            occ = _pext(o0 | (o0 >> _ONE), _EVEN) | \
                (_pext(o1 | (o1 >> _ONE), _EVEN) << np.uint64(32))
            free = _pext(f0 | (f0 >> _ONE), _EVEN) | \
                (_pext(f1 | (f1 >> _ONE), _EVEN) << np.uint64(32))
            odst[out + c] = occ
            fdst[out + c] = free & ~occ
        dext[r, 0] = a0 >> 1
        dext[r, 1] = a1 >> 1


_pool = _pool_pext if _USE_PEXT else _pool_fold
