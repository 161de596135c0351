"""The C allocator of a process that runs many loops one after another (a sweep's worker).

A run's loop writes its rows into a few large blocks (a ten-second ``rig_ch4`` run: about
6 MB, the sink's block and the parts' logs), which are freed when the run has been judged.
glibc's ``malloc`` serves a block at least as large as its mmap threshold with a fresh
``mmap`` and unmaps it when it is freed; the threshold starts at 128 kB and rises only to
the size of a freed block, which the next block of the same size still reaches.  So every
point of a sweep asked the kernel for its blocks anew and faulted them in page by page
while its loop ran: about 1,300 page faults (5.3 MB), 1.5-2 ms of a 17-ms loop, measured
as a loop 10-14 % slower in a sweep's worker than in a process whose allocator happened to
have raised the threshold earlier.

``keep_freed_memory`` sets the thresholds once: blocks below ``MMAP_THRESHOLD`` (32 MB,
glibc's largest) come from the heap, and up to ``TRIM_THRESHOLD`` of freed memory at its
top stays mapped for the next point, so a point's blocks reuse the last one's pages.  A
worker then holds at most that much memory it is not using.  Longer runs' blocks (above
32 MB: runs of about two minutes at 1 kHz) are still mapped per run; their loops are long
enough for the faults to be a small share.

Only for processes of the package's own (the local pool's workers and its fork server): a
library user's process keeps its allocator as it is, and so does a Dask worker (Dask sets
``MALLOC_TRIM_THRESHOLD_`` low on purpose, so that freed memory goes back to the system and
its memory limits see it).  Any
other C library (musl, macOS, Windows) has no ``mallopt``: nothing is done.  The setting
changes where memory comes from, never a value computed in it.
"""

from __future__ import annotations

import ctypes
import sys

#: allocations below this many bytes come from the heap, not a fresh mmap (glibc's maximum)
MMAP_THRESHOLD = 32 << 20
#: freed memory at the heap's top kept mapped, up to this many bytes
TRIM_THRESHOLD = 128 << 20

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # (glibc's malloc.h)
_done = False


def keep_freed_memory() -> bool:
    """Set glibc's mmap and trim thresholds for this process (and the children it forks
    afterwards); True if they are set (now or before), False where the C library has no
    ``mallopt``."""
    global _done
    if _done:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    _done = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
    return _done


__all__ = ["keep_freed_memory", "MMAP_THRESHOLD", "TRIM_THRESHOLD"]
