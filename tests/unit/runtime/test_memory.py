"""The runtime's glibc heap tuning (services/runtime/memory.py), in this process."""

from __future__ import annotations

import platform
import subprocess
import sys
from pathlib import Path

import pytest

from services.runtime import memory

glibc = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc only")


_MMAP_CHECK = """
import ctypes, sys
from services.runtime import memory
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
# mapped blocks live far above the brk heap; a heap block sits below its top
print(abs(second - heap_top) > 64 * 1024 * 1024)
"""


@glibc
def test_the_mmap_threshold_is_fixed_so_large_blocks_stay_mapped():
    """With the threshold fixed, a block above it freed does not raise the threshold: the next one
    of that size is mapped again (its address far from the heap's), not carved from the heap.
    In a fresh interpreter: a long-lived one (the whole suite in one process) may hold a free heap
    chunk of that size, which glibc hands out before it looks at the threshold at all."""
    r = subprocess.run([sys.executable, "-c", _MMAP_CHECK], capture_output=True, text=True, timeout=60,
                       cwd=Path(__file__).resolve().parents[3])
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "True"


@glibc
def test_trimming_the_heap_reports_how_long_it_took():
    took_ms = memory.trim_heap()
    assert took_ms is not None and 0.0 <= took_ms < 1000.0
