"""Tile pools on transparent huge pages: `pool_empty` is np.empty for an array of at least
HUGE_POOL_BYTES, placed at a 2 MiB boundary of anonymous memory advised MADV_HUGEPAGE.

Why: RegisterScan and Hector's gather touch cells scattered over dozens of 16 KiB tiles per
scan, several 4 KiB pages each, in two pools per level; with 4 KiB pages that is hundreds of
TLB entries a scan, and under a hypervisor a TLB miss is a two-level page walk. The
kernel's THP setting here is `madvise`, so only advised memory gets huge pages, and numpy
advises only its own allocations of >= 4 MiB, whose start is not 2 MiB-aligned (about half
of such a pool ends up on huge pages, none of a smaller one). The values are those of
np.empty / np.zeros either way; only where the bytes live changes.
"""

from __future__ import annotations

import mmap

import numpy as np

HUGE_PAGE_BYTES = 2 << 20  # x86-64's transparent huge page
HUGE_POOL_BYTES = 2 << 20  # smaller arrays stay on numpy's allocator (the rest of a huge
# page would be memory held for nothing)


def pool_empty(shape: tuple[int, ...], dtype) -> np.ndarray:
    """An uninitialised C-contiguous array like np.empty(shape, dtype) (in fact zero-filled
    when on huge pages); on advised huge pages when it has at least HUGE_POOL_BYTES and the
    platform has MADV_HUGEPAGE, else numpy's own."""
    dtype = np.dtype(dtype)
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    advice = getattr(mmap, "MADV_HUGEPAGE", None)
    if nbytes < HUGE_POOL_BYTES or advice is None:
        return np.empty(shape, dtype)
    span = -(-nbytes // HUGE_PAGE_BYTES) * HUGE_PAGE_BYTES
    # private (a shared anonymous map is shmem, whose THP setting is another); one huge
    # page spare for the alignment
    memory = mmap.mmap(-1, span + HUGE_PAGE_BYTES,
                       flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    raw = np.frombuffer(memory, dtype=np.uint8)  # keeps `memory` alive as its base
    skip = -raw.ctypes.data % HUGE_PAGE_BYTES  # a multiple of the 4 KiB page size
    try:
        memory.madvise(advice, skip, span)
    except OSError:  # THP off in this kernel: still a correct array, on small pages
        pass
    return raw[skip:skip + nbytes].view(dtype).reshape(shape)
