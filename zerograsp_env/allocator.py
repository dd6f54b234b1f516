"""The process's C heap (glibc): keep big freed blocks for reuse, or hand free memory back.

Two deliberate settings instead of glibc's defaults, both no-ops where there is no glibc:

* :func:`keep_freed_memory` (the ``zerograsp`` policy sets it): blocks up to 32 MB come from
  the heap and up to 256 MB of freed heap is kept, so the network's large temporary tensors do
  not page-fault in again on every decision (about 17 000 faults, 15 % of a decision on 2
  cores).
* :func:`release_freed_memory` (the envs call it at every reset, after the previous scene's
  model and renderer are gone): ``malloc_trim(0)`` hands the free heap back to the system, so
  resident memory tracks what is in use over long runs instead of the fragmented peak (80
  resets of ``ZeroGraspPick-v0`` stay within +-6 MB; without it RSS sits about 185 MB higher).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

__all__ = ["keep_freed_memory", "release_freed_memory"]

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # malloc.h


@functools.cache
def _libc():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallopt, libc.malloc_trim  # glibc only
    except (OSError, AttributeError):
        return None
    return libc


def keep_freed_memory(mmap_threshold_bytes: int = 32 << 20, trim_threshold_bytes: int = 256 << 20) -> bool:
    """Serve blocks up to ``mmap_threshold_bytes`` (glibc's maximum, 32 MB) from the heap and
    keep up to ``trim_threshold_bytes`` of freed heap. Returns False where glibc is missing or
    refuses a value (nothing changes then)."""
    libc = _libc()
    if libc is None:
        return False
    return bool(libc.mallopt(_M_MMAP_THRESHOLD, int(mmap_threshold_bytes))) and bool(
        libc.mallopt(_M_TRIM_THRESHOLD, int(trim_threshold_bytes)))


def release_freed_memory() -> bool:
    """Return the free heap to the system (``malloc_trim(0)``); True if memory was released."""
    libc = _libc()
    return bool(libc.malloc_trim(0)) if libc is not None else False
