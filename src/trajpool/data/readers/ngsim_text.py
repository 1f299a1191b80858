"""NGSIM trajectory text files: 18 whitespace-separated numeric columns, feet, 10 Hz (docs/reference.md §2).

This module holds the reader (``read_ngsim_text``; ``NgsimTextReader`` is registered as ``ngsim_text``
in ``trajpool.data.readers``) and the name → recording/location rules. The column list
(``NGSIM_COLUMNS``) and the periods are defined in ``_ngsim.py`` (shared with the CSV and Deo
readers) and importable from here; the writer, ``write_ngsim_text``, is in ``trajpool.data.writers``.

Reader: plain or gzip (by content), LF or CRLF, single blanks or runs of blanks/tabs. Recording
name and location come from the file name (``recording_from_name``), a JSON sidecar
(``<file>.json`` / ``<stem>.json`` with "location" and "lane_roles") or ``location=``; errors name
the file, the line and the field (``InputError.column`` is the 1-based field number).
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

from trajpool.constants import FT, LANE_ROLES
from trajpool.data.readers._ngsim import (
    NGSIM_COLUMNS,
    NGSIM_PERIODS,
    NGSIM_SOURCE_FRAME,
    NUMBER_RE,
    table_from_ngsim,
    warn_if_metres,
    warn_if_metres_sampled,
)
from trajpool.data.readers.base import GZIP_MAGIC, head_bytes, read_bytes
from trajpool.data.tracks import RecordingInfo, TrackTable, lane_roles_for, normalise_location
from trajpool.errors import InputError

log = logging.getLogger(__name__)

# The fast path is pyarrow's multi-threaded CSV parser with a single-space delimiter (what
# write_ngsim_text and the simulator produce: ~0.7 CPU-s for 1.3 M rows). Files padded with
# runs of blanks or tabs (the original NGSIM releases) fail it and take the whitespace-splitting
# path (one string per line, split, cast: ~3 CPU-s for 1.5 M padded rows), which also gives the exact line
# and field of any error. Nothing loops over lines in Python.
#
# ``read_ngsim_text`` of a plain (not gzip) file streams it from disk into the parser (no copy of
# the file in memory) and converts the parsed columns chunk by chunk straight into the track
# table's SI columns, freeing each parsed column once used: on the 1.3 M-row scene this halves the
# reader's peak memory, and the fresh pages it no longer touches were most of its system time.
# Everything else (gzip, padded files, any error) takes ``parse_ngsim_text``, the same checks.

NUM_COLUMNS = len(NGSIM_COLUMNS)
_COL = {name: i for i, name in enumerate(NGSIM_COLUMNS)}

_PERIOD_LOCATION = {period: loc for loc, period in NGSIM_PERIODS}
_LOC_RE = re.compile(r"(?<![a-z0-9])(us[-_ ]?101|i[-_ ]?80)(?!\d)")
_TIME_RE = re.compile(r"(?<!\d)(\d{4})\s*(am|pm)?\s*[-_]\s*(\d{4})\s*(am|pm)?(?!\d)")


def _to24(hhmm: str, suffix: str | None) -> str:
    h, m = int(hhmm[:2]), hhmm[2:]
    if suffix == "pm" and h < 12:
        h += 12
    if suffix == "am" and h == 12:
        h = 0
    return f"{h:02d}{m}"


def file_stem(path: Path) -> str:
    """File name without .gz and the format suffix: 'us101-0750-0805.txt.gz' → 'us101-0750-0805'."""
    name = path.name
    for suffix in (".gz", ".txt", ".csv", ".mat", ".dat"):
        if name.lower().endswith(suffix):
            name = name[: -len(suffix)]
    return name


def recording_from_name(path: Path) -> tuple[str, str | None]:
    """(recording name, location or None) from a file name.

    Knows the original names (``trajectories-0750am-0805am.txt``, ``trajectories-0400-0415.txt``)
    and renamed mirrors (``us101-0750-0805.txt``, ``i80-1600-1615.txt``) of the six periods; a
    name with ``us101``/``i80`` in it gives that location whatever its times. ``…-0400pm-0415pm``
    without a location is Peachtree's naming, not I-80's: unknown.
    """
    stem = file_stem(path)
    low = stem.lower()
    m_loc = _LOC_RE.search(low)
    location = normalise_location(m_loc.group(1)) if m_loc else None
    m_t = _TIME_RE.search(low)
    if m_t is None:
        return stem, location
    start, end = _to24(m_t.group(1), m_t.group(2)), _to24(m_t.group(3), m_t.group(4))
    period = f"{start}-{end}"
    if period not in _PERIOD_LOCATION and m_t.group(2) is None and m_t.group(4) is None:
        # I-80's original files are named in 12 h time without am/pm: 0400-0415 is 16:00-16:15.
        pm = f"{_to24(m_t.group(1), 'pm')}-{_to24(m_t.group(3), 'pm')}"
        if pm in _PERIOD_LOCATION and location in (None, _PERIOD_LOCATION[pm]):
            period = pm
    if location is None and any(w in low for w in ("lankershim", "peachtree")):
        return stem, "lankershim" if "lankershim" in low else "peachtree"
    if location is None:
        location = _PERIOD_LOCATION.get(period)
        # Peachtree's originals are "trajectories-0400pm-0415pm": a pm period alone is not I-80
        # (whose originals carry no am/pm), so it stays unknown rather than wrongly I-80.
        if location == "i80" and (m_t.group(2) or m_t.group(4)):
            location = None
    if location is None:
        return stem, None
    return f"{location}-{period}", location


def _sidecar(path: Path) -> tuple[Path, dict] | None:
    """The simulator's JSON sidecar next to ``path`` (``<file>.json`` or ``<stem>.json``), if any."""
    candidates = [path.with_name(path.name + ".json")]
    if path.name.endswith(".gz"):
        candidates.append(path.with_name(path.name[:-3] + ".json"))
    candidates.append(path.with_name(file_stem(path) + ".json"))
    for c in candidates:
        if c.is_file():
            try:
                data = json.loads(c.read_text())
            except (OSError, ValueError) as exc:
                raise InputError(c, f"unreadable JSON sidecar ({exc})") from None
            if not isinstance(data, dict):
                raise InputError(c, "JSON sidecar must be an object with 'location' and 'lane_roles'")
            return c, data
    return None


def _sidecar_roles(path: Path, roles: object) -> dict[int, str]:
    if not isinstance(roles, dict):
        raise InputError(path, "'lane_roles' must be an object {lane id: role}")
    out: dict[int, str] = {}
    for k, v in roles.items():
        try:
            lane = int(k)
        except (TypeError, ValueError):
            raise InputError(path, f"'lane_roles' key {k!r} is not a lane id (an integer)") from None
        if v not in LANE_ROLES:
            raise InputError(path, f"lane {lane} has role {v!r}; expected one of {', '.join(LANE_ROLES)}")
        out[lane] = v
    return out


def recording_info(path: Path, location: str | None, fmt: str) -> RecordingInfo:
    """Name, location and lane roles of a one-recording file: explicit ``location`` > sidecar > name."""
    name, loc = recording_from_name(path)
    extra: dict = {"format": fmt, "source_frame": NGSIM_SOURCE_FRAME.to_json()}
    roles = None
    side = _sidecar(path)
    if side is not None:
        side_path, data = side
        extra["sidecar"] = side_path.name
        if data.get("location") is not None:
            loc = normalise_location(str(data["location"]))
        if data.get("lane_roles") is not None:
            roles = _sidecar_roles(side_path, data["lane_roles"])
        for key in ("recording", "name"):
            if isinstance(data.get(key), str) and data[key]:
                name = data[key]
                break
    if location is not None:
        loc = normalise_location(location)
        roles = None
    if roles is None:
        roles = lane_roles_for(loc)
    if roles is None:
        log.info("%s: location %s has no known lane roles: its samples get no 'merge' class "
                 "(give --location us101/i80 or a JSON sidecar)", path.name, loc or "unknown")
    return RecordingInfo(name=name, source=str(path), location=loc, lane_roles=roles,
                         frame_rate=10.0, extra=extra)


# ---- parsing -----------------------------------------------------------------------------------

def _read_single_space(data: bytes) -> dict[str, np.ndarray] | None:
    """The 18 float64 columns via pyarrow with a ' ' delimiter; None when the file does not fit that."""
    names = [f"c{i}" for i in range(NUM_COLUMNS)]
    try:
        table = pacsv.read_csv(
            pa.BufferReader(data),
            read_options=pacsv.ReadOptions(column_names=names, block_size=1 << 22),
            parse_options=pacsv.ParseOptions(delimiter=" ", quote_char=False),
            # no null spellings: "N/A", "NA", "null" are not numbers (the whitespace path names them)
            convert_options=pacsv.ConvertOptions(column_types={n: pa.float64() for n in names},
                                                 null_values=[], strings_can_be_null=False),
        )
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        return None
    if table.num_rows == 0:
        return None
    return {name: _float64_column(table.column(i)) for i, name in enumerate(NGSIM_COLUMNS)}


def _float64_column(column: pa.ChunkedArray) -> np.ndarray:
    """One float64 array from the chunks' data buffers. (pyarrow's own ``to_numpy`` imports pandas,
    0.5 s, and was 3× slower here; the columns cannot hold nulls: no null spellings are allowed.)"""
    out = np.empty(len(column), dtype=np.float64)
    pos = 0
    for chunk in column.chunks:
        n = len(chunk)
        if chunk.null_count:  # pragma: no cover - excluded by the convert options
            out[pos:pos + n] = chunk.to_numpy(zero_copy_only=False)
        else:
            out[pos:pos + n] = np.frombuffer(chunk.buffers()[1], dtype=np.float64, count=n, offset=chunk.offset * 8)
        pos += n
    return out


def _lines(path: Path, data: bytes) -> tuple[pa.ChunkedArray, np.ndarray]:
    """Trimmed non-empty lines and their 1-based line numbers."""
    try:
        table = pacsv.read_csv(
            pa.BufferReader(data),
            read_options=pacsv.ReadOptions(column_names=["line"], block_size=1 << 24),
            parse_options=pacsv.ParseOptions(delimiter="\x01", quote_char=False, ignore_empty_lines=False),
            convert_options=pacsv.ConvertOptions(column_types={"line": pa.string()}),
        )
    except pa.ArrowInvalid as exc:
        raise _locate_text_problem(path, data, exc) from None
    lines = pc.ascii_trim_whitespace(table.column("line"))  # chunked: no copy into one buffer
    keep = pc.greater(pc.binary_length(lines), 0).to_numpy(zero_copy_only=False)
    numbers = np.flatnonzero(keep)
    if len(numbers) and numbers[-1] - numbers[0] + 1 == len(numbers):
        # blank lines only before/after the data (the usual trailing newline): a zero-copy slice
        return lines.slice(int(numbers[0]), len(numbers)), numbers + 1
    return lines.filter(pa.array(keep)), numbers + 1


def _locate_text_problem(path: Path, data: bytes, exc: Exception) -> InputError:
    """Only when pyarrow cannot even split lines (binary junk, bad UTF-8): find the line in Python."""
    for i, raw in enumerate(data.split(b"\n"), start=1):
        try:
            raw.decode("utf-8")
        except UnicodeDecodeError as e:
            return InputError(path, "not UTF-8 text (is this a binary file?)", line=i, column=e.start + 1)
        if b"\x01" in raw:
            return InputError(path, "unexpected control character", line=i, column=raw.index(b"\x01") + 1)
    return InputError(path, f"cannot read as text ({exc})")


def _read_whitespace(path: Path, data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """(N, 18) float64 and line numbers, any whitespace; InputError at the exact line/field."""
    lines, numbers = _lines(path, data)
    if len(lines) == 0:
        raise InputError(path, "empty file: expected NGSIM rows of 18 numeric columns")
    tokens = pc.ascii_split_whitespace(lines)
    counts = pc.list_value_length(tokens).to_numpy(zero_copy_only=False)
    bad = np.flatnonzero(counts != NUM_COLUMNS)
    if len(bad):
        i = int(bad[0])
        found = int(counts[i])
        if i == len(lines) - 1 and not data.rstrip(b" \t").endswith(b"\n") and found < NUM_COLUMNS:
            raise InputError(path, f"truncated last line: {found} of {NUM_COLUMNS} fields and no newline "
                                   "at the end (was the file cut off?)", line=int(numbers[i]))
        raise InputError(path, f"expected {NUM_COLUMNS} whitespace-separated fields, found {found}",
                         line=int(numbers[i]), column=min(found, NUM_COLUMNS) + 1)
    flat = pc.list_flatten(tokens)
    try:
        values = pc.cast(flat, pa.float64()).to_numpy(zero_copy_only=False)
    except pa.ArrowInvalid:
        ok = pc.match_substring_regex(flat, NUMBER_RE).to_numpy(zero_copy_only=False)
        where = np.flatnonzero(~ok)
        if len(where) == 0:  # pragma: no cover - arrow and the regex disagree
            raise InputError(path, "a field is not a number") from None
        k = int(where[0])
        row, col = divmod(k, NUM_COLUMNS)
        raise InputError(path, f"field {col + 1} ({NGSIM_COLUMNS[col]}) is {flat[k].as_py()!r}, "
                               "expected a number", line=int(numbers[row]), column=col + 1) from None
    return values.reshape(-1, NUM_COLUMNS), numbers


def parse_ngsim_text(path: str | Path, data: bytes | None = None) -> dict[str, np.ndarray]:
    """The 18 raw float64 columns of an NGSIM text file (``NGSIM_COLUMNS``), NGSIM units (ft, ft/s, ms)."""
    path = Path(path)
    if data is None:
        data = read_bytes(path)
    if not data or data.isspace():
        raise InputError(path, "empty file: expected NGSIM rows of 18 numeric columns")
    tail = data[data.rfind(b"\n") + 1:]
    if tail and tail.isspace():  # blanks after the last newline and no newline: cut in the padding
        raise InputError(path, "truncated last line: only blanks and no newline at the end (was the file "
                               "cut off?)", line=data.count(b"\n") + 1)
    columns = _read_single_space(data)
    if columns is None:
        values, _ = _read_whitespace(path, data)
        columns = {name: values[:, i] for i, name in enumerate(NGSIM_COLUMNS)}
    _check_integral(path, data, columns)
    return columns


def _check_integral(path: Path, data: bytes, columns: dict[str, np.ndarray]) -> None:
    """Vehicle_ID and Frame_ID key every row: they must be finite integers (|v| < 2**53, exact in
    float64, so the int64 cast cannot overflow)."""
    for name in ("Vehicle_ID", "Frame_ID"):
        col = columns[name]
        with np.errstate(invalid="ignore"):
            bad = np.flatnonzero(~np.isfinite(col) | (col != np.rint(col)) | (np.abs(col) >= 2.0**53))
        if len(bad):
            _, numbers = _lines(path, data)
            raise InputError(path, f"{name} is {col[bad[0]]!r}, expected an integer",
                             line=int(numbers[bad[0]]), column=_COL[name] + 1)


def read_ngsim_text(path: str | Path, location: str | None = None) -> TrackTable:
    """One NGSIM trajectory text file (plain or gzip, LF or CRLF) → a one-recording TrackTable (SI)."""
    path = Path(path)
    columns = _read_streamed(path)
    if columns is None:
        raw = parse_ngsim_text(path)
        warn_if_metres(path, raw)
        columns = table_from_ngsim(raw)
        del raw
    info = recording_info(path, location, "ngsim_text")
    log.debug("%s: %d rows → recording %s (%s)", path.name, len(columns["frame"]), info.name, info.location)
    return TrackTable.from_columns(columns, [info])


# ---- the streamed fast path of read_ngsim_text ---------------------------------------------------

_EDGE_BYTES = 1 << 16  # how much of each end of a file the checks before streaming look at


def _streamable(path: Path) -> bool:
    """True when ``parse_ngsim_text``'s checks before parsing pass on ``path``'s first and last
    64 KiB alone: a plain (not gzip) file that is not blank and does not end in a blank line
    without a newline. False (undecided included) sends the file down ``parse_ngsim_text``."""
    try:
        with open(path, "rb") as f:
            head = f.read(_EDGE_BYTES)
            size = f.seek(0, 2)
            if not head or head.startswith(GZIP_MAGIC) or head.isspace():
                return False  # empty, gzip, or blank for 64 KiB: parse_ngsim_text decides
            if size <= len(head):
                end = head
            else:
                f.seek(max(size - _EDGE_BYTES, 0))
                end = f.read()
    except OSError:
        return False
    nl = end.rfind(b"\n")
    if nl < 0 and len(end) < size:
        return False  # a last line longer than 64 KiB
    tail = end[nl + 1:]
    return not (tail and tail.isspace())


# NGSIM column → (track table column, how): "ft" times FT into float64; a dtype: cast (the keys,
# checked to be integers first); "lane"/"vclass": table_from_ngsim's guarded casts.
_STREAMED: dict[str, tuple[str, Any]] = {  # NGSIM column → (track column, "ft" | "lane" | "vclass" | dtype)
    "Vehicle_ID": ("vehicle", np.int64), "Frame_ID": ("frame", np.int64), "Local_X": ("x", "ft"),
    "Local_Y": ("y", "ft"), "v_Vel": ("speed", "ft"), "v_Acc": ("accel", "ft"), "Lane_ID": ("lane", "lane"),
    "v_Length": ("length", "ft"), "v_Width": ("width", "ft"), "v_Class": ("vclass", "vclass"),
}
_METRES_COLUMNS = ("v_Length", "Local_X", "Local_Y", "Lane_ID", "Frame_ID")  # what warn_if_metres samples


def _read_streamed(path: Path) -> dict[str, np.ndarray] | None:
    """``table_from_ngsim(parse_ngsim_text(path))`` with the same checks and warning, element for
    element the same arrays, for a single-space plain file; None when the file needs
    ``parse_ngsim_text`` (not streamable, or pyarrow's single-space parse fails)."""
    if not _streamable(path):
        return None
    names = [f"c{i}" for i in range(NUM_COLUMNS)]
    try:
        with pa.OSFile(str(path)) as source:  # not a path string: no decompression by file name
            table = pacsv.read_csv(
                source,
                read_options=pacsv.ReadOptions(column_names=names, block_size=1 << 22),
                parse_options=pacsv.ParseOptions(delimiter=" ", quote_char=False),
                # every column parsed as in _read_single_space, so the same files are refused
                convert_options=pacsv.ConvertOptions(column_types={n: pa.float64() for n in names},
                                                     null_values=[], strings_can_be_null=False),
            )
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, OSError):
        return None
    n = table.num_rows
    if n == 0:
        return None
    parsed: list[pa.ChunkedArray | None] = list(table.columns)
    del table
    for i, name in enumerate(NGSIM_COLUMNS):  # the columns no track column needs go first
        if name not in _STREAMED:
            parsed[i] = None
    _release_arrow_memory()
    out: dict[str, np.ndarray] = {"recording": np.zeros(n, np.int32)}
    sampled: dict[str, np.ndarray] = {}
    for name, (column, how) in _STREAMED.items():  # the keys first: their check may refuse the file
        i = _COL[name]
        col = parsed[i]
        if col is None:  # only the columns no track column needs were dropped
            raise AssertionError(f"column {name} dropped before it was converted")
        chunks, parsed[i] = col.chunks, None
        del col
        dest = np.empty(n, dtype=np.float64 if how == "ft" else {"lane": np.int16, "vclass": np.int8}.get(how, how))
        every7 = []
        pos = 0
        for chunk in chunks:
            m = len(chunk)
            v = _chunk_values(chunk)
            part = dest[pos:pos + m]
            if column in ("vehicle", "frame"):
                with np.errstate(invalid="ignore"):
                    bad = np.flatnonzero(~np.isfinite(v) | (v != np.rint(v)) | (np.abs(v) >= 2.0**53))
                if len(bad):
                    raise _not_an_integer(path, name, v[bad[0]], pos + int(bad[0]))
                part[...] = v
            elif how == "ft":
                np.multiply(v, FT, out=part)
            elif how == "lane":
                part[...] = np.where(np.isfinite(v) & (np.abs(v) < 30000), v, 0)
            else:
                part[...] = np.where(np.isfinite(v) & (np.abs(v) < 100), v, 0)
            if name in _METRES_COLUMNS:
                every7.append(v[(-pos) % 7::7])
            pos += m
        del chunks, chunk, v, part
        _release_arrow_memory()
        out[column] = dest
        if name in _METRES_COLUMNS:
            sampled[name] = np.concatenate(every7)
    warn_if_metres_sampled(path, sampled)
    return out


def _chunk_values(chunk: pa.Array) -> np.ndarray:
    """One parsed float64 chunk as a NumPy view (no nulls: no null spellings are allowed)."""
    if chunk.null_count:  # pragma: no cover - excluded by the convert options
        return chunk.to_numpy(zero_copy_only=False)
    return np.frombuffer(chunk.buffers()[1], dtype=np.float64, count=len(chunk), offset=chunk.offset * 8)


def _not_an_integer(path: Path, name: str, value: np.float64, row: int) -> InputError:
    """``_check_integral``'s error for data row ``row`` (0-based), its line found in the file's text."""
    _, numbers = _lines(path, read_bytes(path))
    return InputError(path, f"{name} is {value!r}, expected an integer", line=int(numbers[row]),
                      column=_COL[name] + 1)


def _release_arrow_memory() -> None:
    """Hand the parser's freed buffers back to the OS (its allocator keeps them): NumPy cannot reuse them."""
    pa.default_memory_pool().release_unused()


def _looks_like_ngsim_text(head: bytes) -> bool:
    first = next((ln for ln in head.splitlines() if ln.strip()), b"")
    tokens = first.split()
    if not 10 <= len(tokens) <= 30 or b"," in first:
        return False
    numeric = 0
    for t in tokens:
        try:
            float(t)
            numeric += 1
        except ValueError:
            pass
    return numeric >= 0.8 * len(tokens)


@dataclass(frozen=True)
class NgsimTextReader:
    name: str = "ngsim_text"

    def sniff(self, path: Path) -> bool:
        return _looks_like_ngsim_text(head_bytes(path))

    def read(self, path: Path, location: str | None) -> TrackTable:
        return read_ngsim_text(path, location)

    def expand_dir(self, folder: Path) -> list[Path]:
        files = sorted(p for p in folder.iterdir() if p.is_file()
                       and (p.name.lower().endswith((".txt", ".txt.gz"))))
        return [p for p in files if self.sniff(p)]

