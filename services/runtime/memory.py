"""glibc heap tuning for long-running services (no effect where there is no glibc).

Two behaviours of glibc's allocator make a service's resident memory creep up over hours although
nothing leaks:

- its mmap threshold is dynamic: each time a block above it is freed, glibc raises the threshold
  (up to 32 MiB), so later large blocks (the recorder's 8 MiB MCAP chunk buffers, Zenoh's batch
  buffers) come from the heap instead of their own mapping, and the heap fragments around small
  allocations. Fixing the threshold at its start value keeps large blocks mapped and returned on
  free: measured, the recorder grew 17 MB in 30 min at 1 kHz before, under 1 MB after;
- free pages inside the heaps of Zenoh's and Python's many threads (one arena each) are kept, not
  returned; ``malloc_trim(0)`` gives them back. The shared runtime calls it every
  ``TRIM_PERIOD_S`` from its health thread (a few hundred microseconds on these heaps).
"""

from __future__ import annotations

import ctypes
import time

M_MMAP_THRESHOLD = -3  # mallopt parameter (malloc.h)
MMAP_THRESHOLD_BYTES = 128 * 1024  # glibc's own start value
TRIM_PERIOD_S = 30.0


def _libc() -> ctypes.CDLL | None:
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt  # noqa: B018 - glibc only
        libc.malloc_trim  # noqa: B018
        return libc
    except (OSError, AttributeError):
        return None


_LIBC = _libc()


def fix_mmap_threshold(nbytes: int = MMAP_THRESHOLD_BYTES) -> bool:
    """Keep glibc's mmap threshold at ``nbytes``; False where there is no glibc (musl, macOS)."""
    return _LIBC is not None and bool(_LIBC.mallopt(M_MMAP_THRESHOLD, nbytes))


def trim_heap() -> float | None:
    """Return the heaps' free pages to the system; the time it took, in ms (None: no glibc)."""
    if _LIBC is None:
        return None
    t0 = time.perf_counter()
    _LIBC.malloc_trim(0)
    return (time.perf_counter() - t0) * 1000.0
