"""Checks before work starts (runtime_checks): a read-only file system is named, the free-space check
is against the run checkpoint's size. Their use before training and prepare: test_train.py, test_store.py."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest

from trajpool.errors import TrajpoolError
from trajpool.runtime_checks import check_output_dir


def test_read_only_file_system_is_named(tmp_path: Path, monkeypatch):
    """What a read-only mount looks like (EROFS from the probe write), also when run as root."""
    import tempfile

    def erofs(*a, **k):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(tempfile, "mkstemp", erofs)
    with pytest.raises(TrajpoolError, match="read-only file system"):
        check_output_dir(tmp_path / "run")


def test_free_space_check_is_against_the_checkpoint_size(tmp_path: Path, monkeypatch):
    from trajpool import runtime_checks
    from trajpool.models import create_model

    need = runtime_checks.checkpoint_bytes(create_model("polar_vr"))
    n_params = sum(p.numel() for p in create_model("polar_vr").parameters())
    assert 3 * 4 * n_params < need < 3 * 4 * n_params + 2 * 2**20  # weights + 2 Adam moments (+ buffers, slack)
    monkeypatch.setattr(runtime_checks, "free_bytes", lambda path: 10 * need)
    check_output_dir(tmp_path / "a", need)  # plenty
    monkeypatch.setattr(runtime_checks, "free_bytes", lambda path: int(1.5 * need))
    if 2 * need > runtime_checks.MIN_FREE_BYTES:
        with pytest.raises(TrajpoolError, match="MiB free"):
            check_output_dir(tmp_path / "b", need)
    with pytest.raises(TrajpoolError, match="MiB free"):
        check_output_dir(tmp_path / "c", 10**12)  # a terabyte of checkpoints
