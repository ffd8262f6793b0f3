"""The C library's malloc for the CLIs' long runs: keep freed memory instead of handing it back.

glibc's malloc serves large blocks with ``mmap`` and gives them back to the kernel when they are
freed, and trims the heap top the same way. A PyTorch CPU training step allocates and frees its
activations and gradients every step, so with those defaults every step maps hundreds of MB of
fresh pages again, one minor page fault per 4 KiB page: measured on this project's 2-core VM, an
SC-Depth step at 64x224, batch 4, took ~100,000 faults (~410 MB) a step, and about 1,000-3,000
with freed memory kept (BENCHMARKS.md). Keeping it changes no number the code computes, only where
the memory comes from; the process keeps what it has freed, and without ``mmap`` its heap can
fragment a little (a 6-step run at 64x224 peaked at 1277 MB resident against 1238 MB, measured in
a review).

This is a process-wide setting, so the library (``augundo``) never makes it; the training CLIs do
(SC-Depth's ``train --malloc keep``, the default), and the benchmarks measure both. DeepVO's
``train`` does not: its 30-step runs at 64x224 (``--width 0.25``) were not faster with it (11.3 and
17.6 s against 9.6 and 9.7 s, two alternating pairs of processes).
"""
from __future__ import annotations

import ctypes
import ctypes.util

try:
    import resource
except ImportError:  # pragma: no cover - Windows
    resource = None

__all__ = ["keep_freed_memory", "use_malloc", "page_faults", "MALLOC_CHOICES", "MALLOC_HELP"]

MALLOC_CHOICES = ("keep", "default")
MALLOC_HELP = ("keep: the process keeps the memory it frees instead of handing it back to the kernel (glibc; "
               "no page faults to map it again every step, the same numbers; integrations/memory.py); "
               "default: the C library's own behaviour")

_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4  # glibc's mallopt parameters (malloc.h)


def keep_freed_memory() -> bool:
    """Serve every allocation from the heap and trim it only when over 2 GiB is free at its top
    (glibc ``mallopt(M_MMAP_MAX, 0)`` and ``mallopt(M_TRIM_THRESHOLD, 2**31 - 1)``), for the rest of
    the process: it cannot be undone.

    Returns True when both settings took; False where the C library is not glibc (macOS, musl,
    Windows: nothing changed) or glibc refused one of them.
    """
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))


def use_malloc(setting: str) -> bool:
    """A training CLI's ``--malloc``: ``"keep"`` calls :func:`keep_freed_memory` (True if it took),
    ``"default"`` leaves the C library as it is (False)."""
    if setting not in MALLOC_CHOICES:
        raise ValueError(f"--malloc must be one of {MALLOC_CHOICES}, got {setting!r}")
    return setting == "keep" and keep_freed_memory()


def page_faults() -> int:
    """Minor page faults of this process so far (fresh pages the kernel mapped for it); 0 without
    ``resource`` (Windows). Differences around a call count that call's faults (the benchmarks)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt if resource else 0
