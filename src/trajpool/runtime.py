"""Runtime settings of a process: intra-op threads that follow the free cores (``CpuShare``,
``available_cpus``), the CPU settings the trainer and the benchmarks make once at start-up
(``configure_cpu``, ``keep_freed_memory``) and bfloat16 ``autocast``.

Threads. torch's OpenMP workers wait for each other at the end of every parallel region. When
another busy process holds one of the cores, every region waits for the worker that was preempted,
so a training step on 2 threads beside a second process ran 10× slower, not 2× (measured in
``benchmarks/bench_contention.py``). One thread per process loses nothing to that wait.
``CpuShare.poll()``, called once per training or evaluation step, looks at most every ``interval_s``
at how much CPU the *other* processes used since its last look (Linux ``/proc/stat`` minus this
process's own ``/proc/self/stat``) and sets torch's thread count to the cores they left free, at least
one and at most ``max_threads``. Two trajpool processes on one machine thus settle on their share;
alone, a process keeps all its threads. Elsewhere (no ``/proc``) it keeps ``max_threads``.

torch is imported where it is used, not at import: ``available_cpus`` serves torch-free stages
(``prepare``'s neighbour search), which would otherwise pay torch's start-up.
"""

from __future__ import annotations

import ctypes
import logging
import os
import platform
import time
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import torch

log = logging.getLogger(__name__)

PROC_STAT = Path("/proc/stat")
SELF_STAT = Path("/proc/self/stat")
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
KEEP_FREED_BYTES = 1 << 30
KEEP_MEMORY_ENV = "TRAJPOOL_KEEP_MEMORY"  # "0": leave malloc as it is (memory freed goes back at once)


# --- threads -----------------------------------------------------------------------------------------

def _set_torch_threads(n: int) -> None:
    import torch  # here, not at import: ``available_cpus`` serves torch-free stages (prepare)

    torch.set_num_threads(n)


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity mask, e.g. a container's or ``taskset``'s)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _machine_busy_ticks() -> tuple[int, int] | None:
    """(busy, total) clock ticks of all CPUs since boot, from the first line of /proc/stat."""
    try:
        fields = PROC_STAT.read_text().split("\n", 1)[0].split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu":
        return None
    ticks = [int(v) for v in fields[1:]]
    idle = ticks[3] + (ticks[4] if len(ticks) > 4 else 0)  # idle + iowait
    total = sum(ticks[:8])  # user nice system idle iowait irq softirq steal (guest is inside user)
    return total - idle, total


def _own_ticks() -> int | None:
    """Clock ticks this process (all its threads) has run: utime + stime of /proc/self/stat."""
    try:
        text = SELF_STAT.read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()  # after "pid (comm) "
    return int(fields[11]) + int(fields[12])


class CpuShare:
    """Keeps torch's intra-op thread count at the cores that other processes leave free."""

    def __init__(self, max_threads: int | None = None, interval_s: float = 2.0, enabled: bool = True) -> None:
        self.max_threads = max(1, max_threads or available_cpus())
        self.interval_s = interval_s
        self.cpus = os.cpu_count() or 1
        self.enabled = enabled and _machine_busy_ticks() is not None and _own_ticks() is not None
        self.threads = self.max_threads
        self.changes = 0
        self._last: tuple[float, int, int, int] | None = None
        _set_torch_threads(self.threads)
        if self.enabled:
            self._last = self._sample()

    def _sample(self) -> tuple[float, int, int, int]:
        busy, total = _machine_busy_ticks() or (0, 0)
        return time.monotonic(), busy, total, _own_ticks() or 0

    def others_cores(self, now: tuple[float, int, int, int]) -> float:
        """Cores the other processes kept busy between the last sample and ``now``."""
        assert self._last is not None
        _, busy0, total0, own0 = self._last
        _, busy1, total1, own1 = now
        span = (total1 - total0) / self.cpus  # ticks per CPU in the interval
        if span <= 0:
            return 0.0
        return max(0.0, (busy1 - busy0) - (own1 - own0)) / span

    def poll(self) -> int:
        """Adjust the thread count when ``interval_s`` has passed; returns the count in use."""
        if not self.enabled or self._last is None or time.monotonic() - self._last[0] < self.interval_s:
            return self.threads
        now = self._sample()
        free = self.cpus - self.others_cores(now)
        self._last = now
        want = int(min(self.max_threads, max(1, round(free - 0.25))))  # a quarter-core of others' load counts
        if want != self.threads:
            _set_torch_threads(want)
            self.threads = want
            self.changes += 1
        return self.threads


# --- CPU settings made once at start-up --------------------------------------------------------------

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
    import torch  # here, not at import: ``available_cpus`` serves torch-free stages (prepare)

    if flush_denormal:
        torch.set_flush_denormal(True)
    if keep_memory:
        keep_freed_memory()
    if num_threads is not None:
        torch.set_num_threads(num_threads)


# --- mixed precision ---------------------------------------------------------------------------------

def autocast(device: torch.device, amp: bool) -> AbstractContextManager[Any]:
    """bfloat16 autocast on CUDA when ``amp``; a no-op elsewhere."""
    if amp and device.type == "cuda":
        import torch  # here, not at import: ``available_cpus`` serves torch-free stages (prepare)

        return torch.autocast(device_type="cuda", dtype=torch.bfloat16)
    return nullcontext()
