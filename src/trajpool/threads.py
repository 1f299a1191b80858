"""Intra-op threads that follow the cores other processes leave free (issue 16 §4).

Why: torch's OpenMP workers wait for each other at the end of every parallel region. When another
busy process holds one of the cores, every region waits for the worker that was preempted, so a
training step on 2 threads beside a second process ran 10× slower, not 2× (measured in
``benchmarks/bench_contention.py``). One thread per process loses nothing to that wait.

``CpuShare.poll()``, called once per training or evaluation step, looks at most every ``interval_s``
at how much CPU the *other* processes used since its last look (Linux ``/proc/stat`` minus this
process's own ``/proc/self/stat``) and sets torch's thread count to the cores they left free, at least
one and at most ``max_threads``. Two trajpool processes on one machine thus settle on their share;
alone, a process keeps all its threads. Elsewhere (no ``/proc``) it keeps ``max_threads``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

PROC_STAT = Path("/proc/stat")
SELF_STAT = Path("/proc/self/stat")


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
