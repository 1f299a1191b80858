"""Raw-file readers: every source format becomes the one ``TrackTable`` of SPEC §2 (SI units).

Each reader is a small object registered in ``READERS`` with

- ``name``: the format name (``--format`` of ``prepare``),
- ``sniff(path) -> bool``: does the file's *content* (first bytes) look like this format,
- ``read(path, location) -> TrackTable``: one file, SI units, unsorted is fine,
- optional ``expand_dir(folder) -> list[Path]``: the files of a folder this reader reads,
- optional ``read_many(paths, location) -> TrackTable``: read several files as one unit (Deo's
  TrainSet/ValSet/TestSet.mat share recordings, so they are merged rather than concatenated).

A reader module registers itself on import; adding a format is one module plus one name in
``READER_MODULES`` below. Readers never build samples (that is ``data/store.py``).
"""

from __future__ import annotations

import gzip
import importlib
import logging
from pathlib import Path
from typing import Callable, Iterable, Iterator, Protocol, runtime_checkable

import numpy as np

from trajpool.data.tracks import TrackTable
from trajpool.errors import InputError
from trajpool.registry import Registry

log = logging.getLogger(__name__)

GZIP_MAGIC = b"\x1f\x8b"


@runtime_checkable
class Reader(Protocol):
    name: str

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


def is_sorted(table: TrackTable) -> bool:
    """True when rows are already in (recording, vehicle, frame) order (one vectorised pass)."""
    if len(table) < 2:
        return True
    dr = np.diff(table.recording)
    dv = np.diff(table.vehicle)
    df = np.diff(table.frame)
    return bool(np.all((dr > 0) | ((dr == 0) & ((dv > 0) | ((dv == 0) & (df >= 0))))))


def detect_format(path: Path) -> str:
    """Name of the first registered reader whose ``sniff`` accepts ``path``; InputError otherwise."""
    for name in READERS:
        if READERS.get(name).sniff(path):
            return name
    raise InputError(path, f"unknown file format; known formats: {', '.join(READERS.names())} "
                           "(override with --format)")


def _expand(path: Path, fmt: str | None) -> list[tuple[Path, str]]:
    """A file → [(file, format)]; a folder → the files each reader (or the given one) claims."""
    if not path.exists():
        raise InputError(path, "file or folder not found")
    if path.is_file():
        return [(path, fmt or detect_format(path))]
    names = [fmt] if fmt else READERS.names()
    found: list[tuple[Path, str]] = []
    claimed: set[Path] = set()
    for name in names:
        reader = READERS.get(name)
        expand = getattr(reader, "expand_dir", None)
        if expand is None:
            continue
        for f in expand(path):
            if f not in claimed:
                claimed.add(f)
                found.append((f, name))
    if not found:
        raise InputError(path, f"no readable files in this folder; known formats: "
                               f"{', '.join(READERS.names())}")
    return found


def _release_arrow_memory() -> None:
    """Hand pyarrow's freed parse buffers back to the OS: its allocator keeps them (~4× the file size)
    and NumPy, which cleaning and the store use next, cannot reuse them, so they add to prepare's peak."""
    try:
        import pyarrow as pa

        pa.default_memory_pool().release_unused()
    except (ImportError, AttributeError):  # pragma: no cover - older pyarrow
        pass


def iter_track_units(paths: str | Path | Iterable[str | Path], fmt: str | None = None,
                     location: str | None = None) -> Iterator[TrackTable]:
    """The inputs as a sequence of track tables, one per unit a reader reads on its own (a file, or
    the files a ``read_many`` reader needs together), each sorted by (recording, vehicle, frame).

    A recording never spans two units, so ``prepare`` builds each unit's samples and neighbours
    separately and holds only one unit in memory. The formats are checked before the first is read.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    if fmt is not None and fmt not in READERS:
        raise InputError(fmt, f"unknown format {fmt!r}; known formats: {', '.join(READERS.names())}")
    items: list[tuple[Path, str]] = []
    for p in paths:
        items.extend(_expand(Path(p), fmt))
    if not items:
        raise InputError("(no paths)", "nothing to read")
    by_format: dict[str, list[Path]] = {}
    for f, name in items:
        by_format.setdefault(name, []).append(f)
    for name, files in by_format.items():
        reader = READERS.get(name)
        many = getattr(reader, "read_many", None)
        groups: list[Callable[[], TrackTable]]
        if many is not None:
            groups = [lambda files=files: many(files, location)]
        else:
            groups = [lambda f=f: reader.read(f, location) for f in files]
        for read_group in groups:
            yield _read_sorted(read_group)  # no local name keeps a unit alive while the next is read


def _read_sorted(read_group: Callable[[], TrackTable]) -> TrackTable:
    table = read_group()
    _release_arrow_memory()
    if not is_sorted(table):
        table = table.sort()
    log.debug("read %d rows, %d recordings", len(table), len(table.recordings))
    return table


def read_tracks(paths: str | Path | Iterable[str | Path], fmt: str | None = None,
                location: str | None = None) -> TrackTable:
    """Read files and folders into one track table sorted by (recording, vehicle, frame).

    ``fmt`` forces a reader (else detected from each file's content); ``location`` (e.g. "us101")
    overrides the location and lane roles every reader would infer. Not cleaned: see ``clean``.
    """
    tables = list(iter_track_units(paths, fmt, location))
    table = tables[0] if len(tables) == 1 else TrackTable.concat(tables)
    if not is_sorted(table):
        table = table.sort()
    return table


# Reader modules, imported for their registration side effect (each ends with READERS.register).
# Formats are sniffed in name order; the sniffs are disjoint (MAT header, CSV header names, numbers).
READER_MODULES: tuple[str, ...] = ("deo_mat", "highd", "ngsim_csv", "ngsim_text")

for _module in READER_MODULES:
    importlib.import_module(f"{__name__}.{_module}")
