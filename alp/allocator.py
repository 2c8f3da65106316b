"""Keep large freed CPU tensors' memory for reuse (glibc ``mallopt``), instead of unmapping it.

Why: PyTorch's CPU allocator is plain ``posix_memalign``/``free``. glibc serves every block above
its mmap threshold (at most 32 MiB, a limit ``mallopt`` cannot raise) with a fresh ``mmap`` and
returns it with ``munmap`` on free, so each such tensor pays a page fault per 4 KiB page every
time it is allocated: Mask R-CNN's RoIAlign output at cpu-scale inference with torchvision's
1,000 test-time proposals (8 images x 1,000 x 64 x 7 x 7 floats, 100 MB; the cpu scale now keeps
300) costs ~65 ms to allocate and fill that way, ~10 ms from memory already faulted in
(docs/benchmarks.md). jemalloc or tcmalloc through ``LD_PRELOAD`` is
the usual remedy, but it must be set before the process starts and no pip package provides it;
glibc's own knob needs nothing installed. With ``M_MMAP_MAX = 0`` every block comes from the
heap, and a high ``M_TRIM_THRESHOLD`` keeps up to that much freed memory at the heap's top mapped
for the next allocation. What is computed does not change, only where its memory comes from.

``ALP_MALLOC=default`` leaves glibc's defaults (what alp did before, for benchmarks); on a C
library other than glibc this does nothing.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os

M_TRIM_THRESHOLD = -1  # glibc's malloc.h parameter numbers
M_MMAP_MAX = -4
TRIM_THRESHOLD_BYTES = 1 << 30  # freed memory at the heap's top kept mapped, up to 1 GiB

_state: str | None = None


def configure() -> str:
    """Apply the setting once per process; returns ``"reuse"``, ``"default"`` or ``"unsupported"``."""
    global _state
    if _state is not None:
        return _state
    raw = os.environ.get("ALP_MALLOC", "reuse")
    want = raw.lower()
    if want not in ("reuse", "default"):  # at import: a line on stderr, not an exception
        import sys
        print(f"alp: ALP_MALLOC={raw!r} ignored (glibc's settings kept); valid: reuse (alp's default) or default",
              file=sys.stderr)
        want = "default"
    if want == "default":
        _state = "default"
        return _state
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # macOS, musl without mallopt, ...
        _state = "unsupported"
        return _state
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    ok = mallopt(M_MMAP_MAX, 0) == 1 and mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1
    _state = "reuse" if ok else "unsupported"
    return _state
