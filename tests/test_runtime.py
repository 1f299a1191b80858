"""trajpool/runtime.py: the thread count follows the cores other processes leave free (fake /proc files);
glibc keeps freed memory for the next allocation (no page faults per step)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest
import torch

from trajpool import runtime


class FakeProc:
    """/proc/stat and /proc/self/stat of a machine with ``cpus`` CPUs, advanced by hand."""

    def __init__(self, tmp_path, monkeypatch, cpus: int = 2) -> None:
        self.stat, self.own = tmp_path / "stat", tmp_path / "self_stat"
        self.busy = self.idle = self.mine = 0
        self.now = 100.0
        self.cpus = cpus
        monkeypatch.setattr(runtime, "PROC_STAT", self.stat)
        monkeypatch.setattr(runtime, "SELF_STAT", self.own)
        monkeypatch.setattr(runtime.time, "monotonic", lambda: self.now)
        monkeypatch.setattr(runtime.os, "cpu_count", lambda: cpus)
        self.write()

    def write(self) -> None:
        # user nice system idle iowait irq softirq steal guest guest_nice
        self.stat.write_text(f"cpu  {self.busy} 0 0 {self.idle} 0 0 0 0 0 0\ncpu0 0 0 0 0\n")
        fields = ["S"] + ["0"] * 10 + [str(self.mine), "0"] + ["0"] * 30
        self.own.write_text("1234 (python (x)) " + " ".join(fields) + "\n")

    def advance(self, seconds: float, own_cores: float, other_cores: float) -> None:
        """``seconds`` pass with this process on ``own_cores`` and the others on ``other_cores``."""
        ticks = int(100 * seconds)  # 100 ticks per second per CPU
        self.mine += int(ticks * own_cores)
        self.busy += int(ticks * (own_cores + other_cores))
        self.idle += int(ticks * (self.cpus - own_cores - other_cores))
        self.now += seconds
        self.write()


@pytest.fixture
def restore_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def test_threads_follow_the_free_cores(tmp_path, monkeypatch, restore_threads) -> None:
    proc = FakeProc(tmp_path, monkeypatch)
    share = runtime.CpuShare(max_threads=2, interval_s=2.0)
    assert share.enabled and share.threads == 2 and torch.get_num_threads() == 2
    proc.advance(2.5, own_cores=2.0, other_cores=0.0)  # alone: keeps both
    assert share.poll() == 2
    proc.advance(2.5, own_cores=1.0, other_cores=1.0)  # a second busy process: one core left
    assert share.poll() == 1 and torch.get_num_threads() == 1
    proc.advance(1.0, own_cores=1.0, other_cores=0.0)  # before interval_s: no new look
    assert share.poll() == 1
    proc.advance(2.0, own_cores=1.0, other_cores=0.05)  # the other one finished
    assert share.poll() == 2 and share.changes == 2
    proc.advance(2.5, own_cores=1.4, other_cores=0.6)  # more than a quarter core of others: share it
    assert share.poll() == 1


def test_others_are_measured_without_this_process(tmp_path, monkeypatch, restore_threads) -> None:
    proc = FakeProc(tmp_path, monkeypatch, cpus=4)
    share = runtime.CpuShare(max_threads=4, interval_s=1.0)
    proc.advance(3.0, own_cores=2.0, other_cores=1.5)
    assert share.others_cores(share._sample()) == pytest.approx(1.5, abs=0.02)
    assert share.poll() == 2  # 4 − 1.5 − a quarter → 2


def test_without_proc_it_keeps_its_threads(tmp_path, monkeypatch, restore_threads) -> None:
    monkeypatch.setattr(runtime, "PROC_STAT", tmp_path / "missing")
    share = runtime.CpuShare(max_threads=1)
    assert not share.enabled and share.poll() == 1 and torch.get_num_threads() == 1
    assert not runtime.CpuShare(max_threads=1, enabled=False).enabled


def test_available_cpus_is_the_affinity_mask() -> None:
    if hasattr(os, "sched_getaffinity"):
        assert runtime.available_cpus() == len(os.sched_getaffinity(0))
    assert runtime.available_cpus() >= 1


def test_real_proc_files_parse_on_linux(restore_threads) -> None:
    if not runtime.PROC_STAT.exists():
        pytest.skip("no /proc")
    busy, total = runtime._machine_busy_ticks()
    assert 0 <= busy <= total and runtime._own_ticks() >= 0

FAULTS = """
import resource, sys, torch
import trajpool.models  # as in training and evaluation, whose imports have grown the heap before the setting
if sys.argv[1] == "keep":
    from trajpool.runtime import keep_freed_memory
    assert keep_freed_memory()
torch.empty(1).fill_(0)
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
before = faults()
for _ in range(8):  # a 64 MB buffer allocated, written and freed, as a training step's activations are
    torch.empty(16 * 1024 * 1024).fill_(1.0)
print(faults() - before)
"""


def _faults(mode: str) -> int:
    env = {k: v for k, v in os.environ.items() if k != runtime.KEEP_MEMORY_ENV}
    out = subprocess.run([sys.executable, "-c", FAULTS, mode], capture_output=True, text=True, check=True, env=env)
    return int(out.stdout.split()[-1])


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_kept_memory_is_not_faulted_in_again():
    """By default each of the 8 buffers is a fresh mapping, faulted in page by page (4 KB pages, or
    2 MB ones where transparent huge pages are always on); kept, only the first one is."""
    default, kept = _faults("default"), _faults("keep")
    assert default > 0 and kept * 4 < default


def test_elsewhere_or_when_asked_nothing_is_changed(monkeypatch):
    monkeypatch.setenv(runtime.KEEP_MEMORY_ENV, "0")
    assert runtime.keep_freed_memory() is False
    monkeypatch.delenv(runtime.KEEP_MEMORY_ENV)
    monkeypatch.setattr(runtime.platform, "libc_ver", lambda: ("", ""))
    assert runtime.keep_freed_memory() is False
    monkeypatch.setattr(runtime.platform, "system", lambda: "Darwin")
    assert runtime.keep_freed_memory() is False
