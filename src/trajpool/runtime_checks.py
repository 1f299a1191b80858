"""Checks made before work starts, so that a long job fails in its first second, not after hours.

- ``check_output_dir(path, need_bytes)``: the run / dataset folder can be created and written, and
  its file system has room for what will be written there (free space vs. an estimate);
- ``checkpoint_bytes(model)``, ``estimated_dataset_bytes(inputs)``: those estimates for a run
  checkpoint (weights + Adam moments) and for a prepared dataset.

Whether a checkpoint's recorded feature settings fit its model is checked where runs are opened
(``trajpool.train.run.check_features``).
"""

from __future__ import annotations

import errno
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from trajpool.errors import TrajpoolError

SAFETY = 2.0  # free space wanted: this many times the estimate (a temp file beside the old one)
MIN_FREE_BYTES = 16 * 2**20  # and never less than 16 MiB (logs, metrics, config)


def _existing_parent(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def free_bytes(path: str | Path) -> int:
    """Free bytes for an unprivileged user on the file system that holds (or will hold) ``path``."""
    return int(shutil.disk_usage(_existing_parent(Path(path))).free)


def check_output_dir(path: str | Path, need_bytes: int = 0) -> None:
    """Raise ``TrajpoolError`` unless ``path`` (created if missing) is a writable folder with room
    for ``need_bytes`` × ``SAFETY`` (at least ``MIN_FREE_BYTES``). Creates the folder; writes and
    removes one small probe file (the only reliable writability test: permissions, read-only mounts,
    quotas and ACLs all show up as an error there)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise TrajpoolError(f"{path}: exists and is not a folder; choose another output folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".trajpool-write-test.", dir=path)
        try:
            os.write(fd, b"x" * 4096)
            os.fsync(fd)
        finally:
            os.close(fd)
            os.unlink(probe)
    except OSError as exc:
        what = {errno.EACCES: "permission denied", errno.EPERM: "permission denied",
                errno.EROFS: "read-only file system", errno.ENOSPC: "no space left on the device",
                errno.EDQUOT: "disk quota exceeded"}.get(exc.errno or 0, exc.strerror or str(exc))
        raise TrajpoolError(f"{path}: cannot write to the output folder ({what}); nothing was started") from None
    want = max(int(need_bytes * SAFETY), MIN_FREE_BYTES)
    free = free_bytes(path)
    if free < want:
        raise TrajpoolError(f"{path}: only {free / 2**20:.1f} MiB free, but about {want / 2**20:.1f} MiB are needed "
                            f"(checkpoints of ~{need_bytes / 2**20:.1f} MiB, written beside the previous one); "
                            "free some space or choose another output folder; nothing was started")


def checkpoint_bytes(model: Any) -> int:
    """Size estimate of one run checkpoint of ``model``: weights + two Adam moments + 1 MiB of the rest."""
    n = sum(p.numel() * p.element_size() for p in model.parameters())
    b = sum(b.numel() * b.element_size() for b in model.buffers())
    return 3 * n + b + 2**20


def estimated_dataset_bytes(inputs: list[Path]) -> int:
    """Rough size of the dataset ``prepare`` writes from ``inputs``: ~1.7× an NGSIM text file (measured:
    455 MiB of text → 762 MiB), so 2× the inputs, 8× for gzip (text compresses ~4×); folders summed."""
    total = 0
    for p in inputs:
        files = [f for f in Path(p).rglob("*") if f.is_file()] if Path(p).is_dir() else [Path(p)]
        for f in files:
            size = f.stat().st_size
            total += size * (8 if f.name.endswith(".gz") else 2)
    return total
