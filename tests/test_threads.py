"""CpuShare: the thread count follows the cores other processes leave free (fake /proc files)."""

from __future__ import annotations

import os

import pytest
import torch

from trajpool import threads as T


class FakeProc:
    """/proc/stat and /proc/self/stat of a machine with ``cpus`` CPUs, advanced by hand."""

    def __init__(self, tmp_path, monkeypatch, cpus: int = 2) -> None:
        self.stat, self.own = tmp_path / "stat", tmp_path / "self_stat"
        self.busy = self.idle = self.mine = 0
        self.now = 100.0
        self.cpus = cpus
        monkeypatch.setattr(T, "PROC_STAT", self.stat)
        monkeypatch.setattr(T, "SELF_STAT", self.own)
        monkeypatch.setattr(T.time, "monotonic", lambda: self.now)
        monkeypatch.setattr(T.os, "cpu_count", lambda: cpus)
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
    share = T.CpuShare(max_threads=2, interval_s=2.0)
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
    share = T.CpuShare(max_threads=4, interval_s=1.0)
    proc.advance(3.0, own_cores=2.0, other_cores=1.5)
    assert share.others_cores(share._sample()) == pytest.approx(1.5, abs=0.02)
    assert share.poll() == 2  # 4 − 1.5 − a quarter → 2


def test_without_proc_it_keeps_its_threads(tmp_path, monkeypatch, restore_threads) -> None:
    monkeypatch.setattr(T, "PROC_STAT", tmp_path / "missing")
    share = T.CpuShare(max_threads=1)
    assert not share.enabled and share.poll() == 1 and torch.get_num_threads() == 1
    assert not T.CpuShare(max_threads=1, enabled=False).enabled


def test_available_cpus_is_the_affinity_mask() -> None:
    if hasattr(os, "sched_getaffinity"):
        assert T.available_cpus() == len(os.sched_getaffinity(0))
    assert T.available_cpus() >= 1


def test_real_proc_files_parse_on_linux(restore_threads) -> None:
    if not T.PROC_STAT.exists():
        pytest.skip("no /proc")
    busy, total = T._machine_busy_ticks()
    assert 0 <= busy <= total and T._own_ticks() >= 0
