"""models/runtime.py: glibc keeps freed memory for the next allocation (no page faults per step)."""

import os
import platform
import subprocess
import sys

import pytest

from trajpool.models import runtime

FAULTS = """
import resource, sys, torch
if sys.argv[1] == "keep":
    from trajpool.models.runtime import keep_freed_memory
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
