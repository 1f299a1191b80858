"""The reader interface, the ``READERS`` registry and the byte-level helpers every reader uses.

A reader is a small object with

- ``name``: the format name (``--format`` of ``prepare``),
- ``sniff(path) -> bool``: does the file's *content* (first bytes) look like this format,
- ``read(path, location) -> TrackTable``: one file, SI units, unsorted is fine,
- optional ``expand_dir(folder) -> list[Path]``: the files of a folder this reader reads,
- optional ``read_many(paths, location) -> TrackTable``: read several files as one unit (Deo's
  TrainSet/ValSet/TestSet.mat share recordings, so they are merged rather than concatenated).

The readers are registered in one place, ``trajpool.data.readers`` (its ``__init__``); reader
modules import from here, never from the package, so there is no import cycle.
"""

from __future__ import annotations

import gzip
from pathlib import Path
from typing import Protocol, runtime_checkable

from trajpool.data.tracks import TrackTable
from trajpool.errors import InputError
from trajpool.registry import Registry

GZIP_MAGIC = b"\x1f\x8b"


@runtime_checkable
class Reader(Protocol):
    @property
    def name(self) -> str: ...  # read-only: the readers are frozen dataclasses

    def sniff(self, path: Path) -> bool: ...

    def read(self, path: Path, location: str | None) -> TrackTable: ...


READERS: Registry[Reader] = Registry("reader")


def head_bytes(path: Path, n: int = 4096) -> bytes:
    """The first ``n`` bytes of the (decompressed, if gzip) content; b"" when unreadable."""
    try:
        with open(path, "rb") as f:
            raw = f.read(n)
            if raw.startswith(GZIP_MAGIC):
                f.seek(0)
                with gzip.open(f) as g:
                    return g.read(n)
            return raw
    except (OSError, EOFError):
        return b""


def read_bytes(path: Path) -> bytes:
    """The whole content, gunzipped when it starts with the gzip magic (not by file name)."""
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror or exc}") from None
    if raw.startswith(GZIP_MAGIC):
        try:
            return gzip.decompress(raw)
        except (OSError, EOFError) as exc:
            raise InputError(path, f"corrupt or truncated gzip file ({exc})") from None
    return raw
