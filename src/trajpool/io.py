"""Files: atomic writes (nothing already written is lost or half-written), JSON lines, safe torch loads."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from trajpool.errors import CheckpointError, InputError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual permissions
    try:
        yield tmp_path
        _fsync(tmp_path)  # the data is on disk before the rename makes it the file: no torn file after a crash
        os.replace(tmp_path, path)
        _fsync(path.parent, directory=True)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def _fsync(path: Path, directory: bool = False) -> None:
    """Flush ``path`` (a file, or a folder's entries) to disk; best effort where a file system cannot."""
    try:
        fd = os.open(path, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_text_atomic(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json_atomic(path: str | Path, obj: Any) -> None:
    write_text_atomic(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


def write_format_npz(path: str | Path, arrays: dict[str, Any], fmt: str, version: int) -> Path:
    """A compressed ``.npz`` of plain arrays (no pickles) tagged with its ``format`` and ``format_version``,
    written atomically; returns the path. ``read_format_npz`` reads it back."""
    import numpy as np  # here, not at the top: the CLI imports this module and `trajpool --help` stays light

    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, format=np.array(fmt), format_version=np.array(version), **arrays)
    return path


def read_format_npz(path: str | Path, fmt: str, version: int, what: str) -> dict[str, Any]:
    """The arrays of a ``write_format_npz`` file of format ``fmt`` (``allow_pickle=False``); ``ValueError``
    naming the file and ``what`` it should be when it is unreadable, of another format or newer than
    ``version``."""
    import numpy as np  # here, not at the top: the CLI imports this module and `trajpool --help` stays light

    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the user's to fix
        raise ValueError(f"{path}: unreadable {what} file ({type(exc).__name__}: {exc})") from None
    if str(arrays.get("format", "")) != fmt:
        raise ValueError(f"{path}: not a trajpool {what} file")
    if int(arrays["format_version"]) > version:
        raise ValueError(f"{path}: {what} format {int(arrays['format_version'])} is newer than this trajpool "
                         "understands")
    return arrays


@contextmanager
def atomic_dir(path: str | Path, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; on success it replaces ``path`` (old one removed last)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists")
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            if old.exists():
                shutil.rmtree(old)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """The JSON objects of a JSON-lines file ([] when it does not exist; other JSON values skipped);
    a line that is not JSON is an InputError naming the line."""
    path = Path(path)
    if not path.exists():
        return []
    records = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            raise InputError(path, f"not a JSON object: {exc.msg}", line=lineno, column=exc.colno) from None
        if isinstance(rec, dict):
            records.append(rec)
    return records


def load_torch(path: str | Path, map_location: Any = "cpu") -> Any:
    """What ``torch.save`` wrote to ``path``, loaded with ``weights_only=True`` (tensors and plain Python
    only: a pickle that would run code is refused); CheckpointError when missing or unreadable."""
    import torch  # here, not at import: prepare and simulate, torch-free, write through this module

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for a corrupt or foreign file
        raise CheckpointError(f"{path}: cannot read checkpoint ({type(exc).__name__}: {exc})") from None
