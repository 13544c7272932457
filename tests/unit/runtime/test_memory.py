"""The runtime's glibc heap tuning (services/runtime/memory.py), in this process."""

from __future__ import annotations

import ctypes
import platform

import pytest

from services.runtime import memory

glibc = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc only")


@glibc
def test_the_mmap_threshold_is_fixed_so_large_blocks_stay_mapped():
    """With the threshold fixed, a block above it freed does not raise the threshold: the next one
    of that size is mapped again (its address far from the heap's), not carved from the heap."""
    assert memory.fix_mmap_threshold()
    libc = ctypes.CDLL("libc.so.6")
    libc.malloc.restype = ctypes.c_void_p
    libc.free.argtypes = [ctypes.c_void_p]
    libc.sbrk.restype = ctypes.c_void_p
    size = 4 * 1024 * 1024
    first = libc.malloc(size)
    libc.free(first)  # without the fix, glibc now raises its threshold to 4 MiB
    heap_top = libc.sbrk(0)
    second = libc.malloc(size)
    try:
        assert second is not None
        # mapped blocks live far above the brk heap; a heap block sits below its top
        assert abs(second - heap_top) > 64 * 1024 * 1024
    finally:
        libc.free(second)


@glibc
def test_trimming_the_heap_reports_how_long_it_took():
    took_ms = memory.trim_heap()
    assert took_ms is not None and 0.0 <= took_ms < 1000.0
