"""The layout shared by RegisterScan's stages: kernel status codes, the info[] slots the
kernels report through, the bit-mask constants and row stride, the numba options."""

from __future__ import annotations

import numpy as np

from mrmap.protocol.kernel_cache import njit

# status codes of the raster kernel
_OK = 0
_MISSING_TILES = 1
_GROW = 2
_OUT_OF_RANGE = 3  # the scan reaches cells beyond _MAX_CELL: refused, nothing written

# info[] slots written by the kernels
_I_I0, _I_J0, _I_W, _I_H, _I_NCROSS, _I_NMISS, _I_NEED_MASK = range(7)
_I_NEED_CROSS = 16
_I_COUNT = 7  # set to 1 to have the kernels count the cells changed (statistics)
_I_TOUCHED = 8  # 8 + level: cells changed at that level in the last scan (if counted)
_INFO_SIZE = 24
# numba options of every kernel: no ZeroDivisionError checks (they block vectorising), no
# reference counting (nothing allocates; NRT's atomics on every array handed to a
# helper outweighed the work), no GIL (the center's intake decodes meanwhile)
_KERNEL = dict(cache=True, error_model="numpy", _nrt=False, nogil=True)
# their per-cell / per-row helpers: inlined by LLVM (alwaysinline) where they are linked in,
# not by numba's IR inlining (inline="always"), which cost minutes of compile time on 2
# busy cores for the same machine code (docs/results.md, cold start)
_HELPER = dict(_KERNEL, forceinline=True)
_EMPTY = np.iinfo(np.int64).max // 4  # extents[row, 0] of a row nothing was written to
# rows of ScanRaster.beam: per beam of the layout, then per scan
_B_COS, _B_SIN, _B_INV_CHORD, _B_EX, _B_EY, _B_LEN, _B_CUT = range(7)
_ONE = np.uint64(1)
_EVEN = np.uint64(0x5555555555555555)
_CLOSED_FORM_STEPS = 1 << 14  # longest Bresenham walk traced in closed form (_floor_exact)
_FLOOR_EPS = 2.0 ** -20
_ALL = np.uint64(0xFFFFFFFFFFFFFFFF)
# the farthest fine cell a scan may reach, per axis: cell and bbox arithmetic stays far from
# int64 overflow (a pose of 1e300 m segfaulted the kernel) and tile indices fit the codec's
_MAX_CELL = float(1 << 31)
# the largest bounding box of one scan [fine cells] the scratch masks grow to (~32 MiB a
# mask level): beyond it the scan is refused instead of exhausting memory
_MAX_MASK_CELLS = 1 << 28


@njit(**_HELPER)
def _row_words(lw):
    """Words per bit-mask row of lw cells (one spare: a field read may touch the next)."""
    return (lw + 63) // 64 + 1
