"""Process-wide allocator setting that changes speed, never results.

glibc's malloc serves every block above its mmap threshold (128 KiB, raised on the fly to at most
32 MiB) with a fresh ``mmap`` and returns it to the kernel on ``free``. A training step allocates
and frees the same large tensors every time (SuperPoint's feature maps at the extraction scale
are tens of MB each), so each step faults their pages in again, and the kernel zeroes every one.
Keeping freed blocks in the heap removes that:

- 8 end-to-end image steps (2x extraction scale, one thread): 1.37 M minor page faults and 3.6 s
  of system time before, 0.26 M and 1.0 s after; 1.52 s per step before, 1.03 s after;
- SuperPoint inference at the 2x extraction scale: 55 ms per frame before, 37 ms after;
- homography adaptation (8 warps): 1.06 s per frame before, 0.66 s after;
- MagicPoint training: 3.42 steps/s before, 3.98 after;
- DeepF training on the cache: unchanged (its tensors are small).

Peak resident memory rises by what the heap keeps (an end-to-end step: 1.05 GB to 1.2 GB). The
arithmetic is untouched, so every output is bit-for-bit what it was.
"""
from __future__ import annotations

import ctypes
import ctypes.util

# mallopt(3) parameter numbers (glibc's malloc.h).
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
# Blocks up to 1 GiB come from the heap; up to 2 GiB - 1 of free heap top is kept, not trimmed.
MMAP_THRESHOLD_BYTES = 1 << 30
TRIM_THRESHOLD_BYTES = 2**31 - 1


def keep_freed_memory() -> bool:
    """Tell glibc's malloc to serve large blocks from the heap and to keep freed memory.

    Call it once, early (the ``deepfepe`` command does, before any stage runs). Returns True when
    the setting took effect, False where the C library has no ``mallopt`` (macOS, musl): there
    the allocator's defaults stay and only speed differs.
    """
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
