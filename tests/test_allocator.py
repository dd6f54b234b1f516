"""The glibc heap settings of zerograsp_env.allocator."""

import ctypes.util
import sys

import pytest

from zerograsp_env.allocator import keep_freed_memory, release_freed_memory
from zerograsp_env.evaluation.benchmark import resident_memory_mb

glibc = pytest.mark.skipif(not sys.platform.startswith("linux") or ctypes.util.find_library("c") is None,
                           reason="glibc's mallopt / malloc_trim exist on Linux only")


@glibc
def test_freed_heap_is_kept_until_released():
    assert keep_freed_memory()  # freed blocks stay in the heap now
    blocks = [bytearray(100_000) for _ in range(1500)]  # 150 MB of heap blocks, touched
    for b in blocks:
        b[::4096] = b"\x01" * len(b[::4096])
    del blocks, b
    kept = resident_memory_mb()
    assert release_freed_memory()
    assert resident_memory_mb() < kept - 100  # most of the 150 MB goes back to the system
