"""Raw-file readers: every source format becomes the one ``TrackTable`` of docs/reference.md §2 (SI units).

Where things live:

- ``base.py``: the ``Reader`` interface, the ``READERS`` registry, ``head_bytes``/``read_bytes``;
- one module per format (``deo_mat``, ``highd``, ``ngsim_csv``, ``ngsim_text``), each defining its
  reader class; ``_ngsim.py``: what the two NGSIM readers share (columns, periods, SI conversion);
- this module: the registry's entries (one line per reader, below) and ``read_tracks`` /
  ``iter_track_units`` (format detection, folders, sorting).

Readers only read: writers (Deo ``.mat`` export, NGSIM text) are in ``trajpool.data.writers``, the
split methods (the highD split included) in ``trajpool.data.splits``, samples in ``data/build.py``.
Adding a format is one module plus one ``READERS.register`` line here.
"""

from __future__ import annotations

import logging
from functools import partial
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np
import pyarrow as pa

from trajpool.data.readers.base import GZIP_MAGIC, READERS, Reader, head_bytes, read_bytes
from trajpool.data.readers.deo_mat import DeoMatReader
from trajpool.data.readers.highd import HighDReader
from trajpool.data.readers.ngsim_csv import NgsimCsvReader
from trajpool.data.readers.ngsim_text import NgsimTextReader
from trajpool.data.tracks import TrackTable
from trajpool.errors import InputError

# Formats are sniffed in name order; the sniffs are disjoint (MAT header, CSV header names, numbers).
READERS.register("deo_mat", DeoMatReader())
READERS.register("highd", HighDReader())
READERS.register("ngsim_csv", NgsimCsvReader())
READERS.register("ngsim_text", NgsimTextReader())

log = logging.getLogger(__name__)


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
    and NumPy, which cleaning and ``build_arrays`` use next, cannot reuse them, so they add to prepare's peak."""
    try:
        pa.default_memory_pool().release_unused()
    except AttributeError:  # pragma: no cover - older pyarrow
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
            groups = [partial(many, files, location)]
        else:
            groups = [partial(reader.read, f, location) for f in files]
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


__all__ = ["GZIP_MAGIC", "READERS", "Reader", "DeoMatReader", "HighDReader", "NgsimCsvReader", "NgsimTextReader",
           "detect_format", "head_bytes", "is_sorted", "iter_track_units", "read_bytes", "read_tracks"]
