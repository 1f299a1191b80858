"""CPU runtime settings the trainer and the benchmarks call once at start-up."""

from __future__ import annotations

import ctypes
import logging
import os
import platform

import torch

log = logging.getLogger(__name__)
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
KEEP_FREED_BYTES = 1 << 30
KEEP_MEMORY_ENV = "TRAJPOOL_KEEP_MEMORY"  # "0": leave malloc as it is (memory freed goes back at once)


def keep_freed_memory(limit_bytes: int = KEEP_FREED_BYTES) -> bool:
    """Have glibc's malloc keep freed blocks of up to ``limit_bytes`` for the next allocation instead
    of giving them back to the kernel; True where it was set (glibc), False elsewhere or where
    ``TRAJPOOL_KEEP_MEMORY=0`` (no change).

    Why: a training step allocates tens of MB of activations and gradients (the encoder's gates
    alone are 21 MB at batch 128) and frees them at its end. By default glibc serves blocks that
    large with fresh ``mmap``s and unmaps them when freed, so every step touches its buffers for the
    first time again: ~4,500 page faults a step at batch 128 (``benchmarks/bench_models.py``), each
    a kernel entry that zeroes a page. With these two settings the faults fall to zero after the
    first steps; the price is that memory freed by the process is kept (up to ``limit_bytes`` at the
    top of the heap) rather than returned, which a training process reuses at its next step anyway
    (peak RSS 1.52 → 1.64 GB for csp at batch 1024, measured)."""
    if os.environ.get(KEEP_MEMORY_ENV, "1") == "0":
        return False
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL(None)
        ok = libc.mallopt(M_MMAP_THRESHOLD, int(limit_bytes)) == 1
        ok = libc.mallopt(M_TRIM_THRESHOLD, int(limit_bytes)) == 1 and ok
    except (OSError, AttributeError):
        return False
    if not ok:
        log.info("mallopt refused the thresholds (%d bytes); freed memory is returned as before", limit_bytes)
    return ok


def configure_cpu(num_threads: int | None = None, flush_denormal: bool = True, keep_memory: bool = True) -> None:
    """Flush denormal floats to zero (LSTM backward on CPU otherwise hits slow denormal arithmetic,
    a large hidden cost in the reference code), keep freed memory for reuse (``keep_freed_memory``)
    and optionally set the intra-op thread count.

    Measured here (benchmarks/bench_models.py, csp, 150 training steps on synthetic data): flushing
    neither helped nor hurt (±2 %), so it stays on as the safe default. On a machine whose cores
    are shared with other busy processes, ``num_threads=1`` was 3–10× faster than 2 threads (the
    OpenMP workers wait for each other); use more threads only on otherwise idle cores."""
    if flush_denormal:
        torch.set_flush_denormal(True)
    if keep_memory:
        keep_freed_memory()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
