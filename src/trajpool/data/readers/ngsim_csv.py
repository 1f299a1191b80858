"""The combined NGSIM CSV export (one file, every location and period) → one TrackTable (SI).

Header row (names matched case-insensitively), the 18 trajectory columns plus O_Zone, D_Zone,
Int_ID, Section_ID, Direction, Movement, Location; only the columns trajpool uses are parsed.

Recordings: rows are split by ``Location`` and, within a location, by the recording epoch
``Global_Time − 100 ms · Frame_ID`` (constant within one recording; back-to-back periods such as
US-101 07:50/08:05 have no time gap but restart their frame numbers, so their epochs differ by
~15 min) and by gaps in ``Global_Time`` of more than ``GAP_MS`` (1 minute). Every location is kept;
lane roles (and so the *merge* class) exist only for us-101 and i-80. A recording is named like the
text files, ``us101-0750-0805``, from its local start/end time rounded to 5 minutes.

NGSIM → SI and the metres-as-feet check are shared with the text reader (``_ngsim.py``);
``NgsimCsvReader`` is registered as ``ngsim_csv`` in ``trajpool.data.readers``.
"""

from __future__ import annotations

import datetime as _dt
import logging
from dataclasses import dataclass
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

from trajpool.data.readers._ngsim import NGSIM_SOURCE_FRAME, NUMBER_RE, table_from_ngsim, warn_if_metres
from trajpool.data.readers.base import GZIP_MAGIC, head_bytes, read_bytes
from trajpool.data.tracks import RecordingInfo, TrackTable, lane_roles_for, normalise_location
from trajpool.errors import InputError

log = logging.getLogger(__name__)

GAP_MS = 60_000  # a gap (in epoch or in Global_Time) longer than this starts a new recording
FRAME_MS = 100  # NGSIM: 10 Hz
NUMERIC = ("Vehicle_ID", "Frame_ID", "Global_Time", "Local_X", "Local_Y", "v_Length", "v_Width",
           "v_Class", "v_Vel", "v_Acc", "Lane_ID")
TIME_ZONES = {"us101": "America/Los_Angeles", "i80": "America/Los_Angeles",
              "lankershim": "America/Los_Angeles", "peachtree": "America/New_York"}


def _header(path: Path, data: bytes) -> list[str]:
    first = data.split(b"\n", 1)[0].rstrip(b"\r").decode("utf-8", errors="replace")
    return [h.strip().strip('"') for h in first.split(",")]


def _resolve(path: Path, header: list[str]) -> dict[str, str]:
    """Canonical name → the header's spelling; InputError naming a missing required column."""
    by_lower = {h.lower(): h for h in header}
    out = {}
    for name in NUMERIC + ("Location",):
        actual = by_lower.get(name.lower())
        if actual is None and name != "Location":
            raise InputError(path, f"header has no {name} column (found: {', '.join(header)})", line=1)
        if actual is not None:
            out[name] = actual
    return out


def _locate(path: Path, data: bytes, header: list[str], names: dict[str, str]) -> InputError:
    """Find the first bad row/field after pyarrow refused the file (vectorised, error path only)."""
    lines = pacsv.read_csv(
        pa.BufferReader(data),
        read_options=pacsv.ReadOptions(column_names=["line"], block_size=1 << 22),
        parse_options=pacsv.ParseOptions(delimiter="\x01", quote_char=False, ignore_empty_lines=False),
        convert_options=pacsv.ConvertOptions(column_types={"line": pa.string()}),
    ).column("line").combine_chunks()
    counts = (pc.count_substring(lines, ",").to_numpy(zero_copy_only=False) + 1)
    nonempty = pc.greater(pc.binary_length(pc.ascii_trim_whitespace(lines)), 0).to_numpy(zero_copy_only=False)
    bad = np.flatnonzero(nonempty & (counts != len(header)))
    if len(bad):
        i = int(bad[0])
        if i == len(lines) - 1 and not data.endswith(b"\n"):
            return InputError(path, f"truncated last line: {counts[i]} of {len(header)} fields and no "
                                    "newline at the end (was the file cut off?)", line=i + 1)
        return InputError(path, f"expected {len(header)} comma-separated fields (as in the header), "
                                f"found {counts[i]}", line=i + 1, column=min(int(counts[i]), len(header)) + 1)
    table = pacsv.read_csv(pa.BufferReader(data), convert_options=pacsv.ConvertOptions(
        include_columns=[names[n] for n in NUMERIC],
        column_types={names[n]: pa.string() for n in NUMERIC}, strings_can_be_null=True, null_values=[""]))
    # data rows are lines 2… in file order once empty lines (which pyarrow skips) are accounted for
    line_of_row = np.flatnonzero(nonempty)[1:] + 1
    for name in NUMERIC:
        col = table.column(names[name]).combine_chunks()
        ok = pc.fill_null(pc.match_substring_regex(col, NUMBER_RE), True).to_numpy(zero_copy_only=False)
        where = np.flatnonzero(~ok)
        if len(where):
            k = int(where[0])
            return InputError(path, f"{name} is {col[k].as_py()!r}, expected a number",
                              line=int(line_of_row[k]), column=header.index(names[name]) + 1)
    return InputError(path, "cannot parse as the NGSIM CSV export")


def _read_columns(path: Path, data: bytes | None, head: bytes) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
    """NGSIM-named float64 columns (NGSIM units) and the Location strings (or None).

    ``data``: the decompressed content of a gzip file, or None to memory-map the plain file (the
    combined export is ~1.5 GB: no copy into Python bytes unless an error must be located).
    """
    header = _header(path, head)
    names = _resolve(path, header)
    types = {names[n]: pa.float64() for n in NUMERIC}
    if "Location" in names:
        types[names["Location"]] = pa.string()
    try:
        # only an empty field is missing: "N/A", "NA", "null" in a numeric column are errors
        source = pa.BufferReader(data) if data is not None else pa.memory_map(str(path))
        table = pacsv.read_csv(source, convert_options=pacsv.ConvertOptions(
            include_columns=list(types), column_types=types, null_values=[""]))
    except pa.ArrowInvalid:
        raise _locate(path, data if data is not None else read_bytes(path), header, names) from None
    cols = {n: table.column(names[n]).to_numpy() for n in NUMERIC}
    for n in ("Vehicle_ID", "Frame_ID", "Global_Time"):
        bad = np.flatnonzero(~np.isfinite(cols[n]))
        if len(bad):
            raise InputError(path, f"{n} is empty or not finite (every row needs it)",
                             line=int(bad[0]) + 2, column=header.index(names[n]) + 1)
        # keys must be exact integers that fit int64 (|v| < 2**53, exact in float64)
        bad = np.flatnonzero((cols[n] != np.rint(cols[n])) | (np.abs(cols[n]) >= 2.0**53))
        if len(bad):
            raise InputError(path, f"{n} is {cols[n][bad[0]]!r}, expected an integer",
                             line=int(bad[0]) + 2, column=header.index(names[n]) + 1)
    loc = None
    if "Location" in names:
        loc = pc.fill_null(table.column(names["Location"]), "").combine_chunks()
    return cols, loc


def _split_recordings(loc_code: np.ndarray, epoch: np.ndarray, gtime: np.ndarray) -> np.ndarray:
    """Recording id per row: by location, then epoch gaps, then Global_Time gaps (> GAP_MS)."""
    n = len(loc_code)
    order = np.lexsort((epoch, loc_code))
    new = np.ones(n, bool)
    new[1:] = (np.diff(loc_code[order]) != 0) | (np.diff(epoch[order]) > GAP_MS)
    cluster = np.empty(n, np.int64)
    cluster[order] = np.cumsum(new) - 1
    order = np.lexsort((gtime, cluster))
    new = np.ones(n, bool)
    new[1:] = (np.diff(cluster[order]) != 0) | (np.diff(gtime[order]) > GAP_MS)
    rec = np.empty(n, np.int64)
    rec[order] = np.cumsum(new) - 1
    return rec


def _hhmm(ms: float, location: str | None) -> str:
    """Local clock time of epoch milliseconds, rounded to 5 minutes, as HHMM."""
    tz: _dt.tzinfo = _dt.timezone.utc
    try:
        tz = ZoneInfo(TIME_ZONES.get(location or "", "UTC"))
    except Exception:  # noqa: BLE001 - no tz database: UTC names are still unique
        pass
    t = _dt.datetime.fromtimestamp(ms / 1000.0, tz)
    minutes = int(round((t.hour * 60 + t.minute + t.second / 60) / 5.0) * 5) % (24 * 60)
    return f"{minutes // 60:02d}{minutes % 60:02d}"


def read_ngsim_csv(path: str | Path, location: str | None = None) -> TrackTable:
    """The combined NGSIM CSV (plain or gzip) → TrackTable with one recording per location/period."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    with open(path, "rb") as f:
        gz = f.read(2) == GZIP_MAGIC
    data = read_bytes(path) if gz else None
    head = data[: 1 << 16] if data is not None else head_bytes(path, 1 << 16)
    if not head or head.isspace():
        raise InputError(path, "empty file: expected a header row and NGSIM rows")
    cols, loc_strings = _read_columns(path, data, head)
    n = len(cols["Frame_ID"])
    if n == 0:
        raise InputError(path, "no data rows after the header", line=2)
    warn_if_metres(path, cols)
    if loc_strings is None:
        loc_names, loc_code = [location or ""], np.zeros(n, np.int64)
    else:
        enc = pc.dictionary_encode(loc_strings)
        loc_names = [str(s) for s in enc.dictionary.to_pylist()]
        loc_code = enc.indices.to_numpy(zero_copy_only=False).astype(np.int64)
    gtime = cols["Global_Time"]
    epoch = gtime - FRAME_MS * cols["Frame_ID"]
    rec = _split_recordings(loc_code, epoch, gtime)
    n_rec = int(rec.max()) + 1 if n else 0
    first = np.full(n_rec, np.inf)
    last = np.full(n_rec, -np.inf)
    np.minimum.at(first, rec, gtime)
    np.maximum.at(last, rec, gtime)
    rec_loc = np.zeros(n_rec, np.int64)
    rec_loc[rec] = loc_code
    recordings: list[RecordingInfo] = []
    used: set[str] = set()
    for r in range(n_rec):  # one iteration per recording (a handful)
        raw_loc = loc_names[rec_loc[r]]
        loc = normalise_location(location) if location else normalise_location(raw_loc)
        name = f"{loc or 'unknown'}-{_hhmm(first[r], loc)}-{_hhmm(last[r], loc)}"
        base, k = name, 2
        while name in used:
            name, k = f"{base}-{k}", k + 1
        used.add(name)
        roles = lane_roles_for(loc)
        if roles is None:
            log.info("%s: recording %s (location %s) has no known lane roles: no 'merge' class",
                     path.name, name, raw_loc or "unknown")
        recordings.append(RecordingInfo(
            name=name, source=str(path), location=loc, lane_roles=roles, frame_rate=10.0,
            extra={"format": "ngsim_csv", "csv_location": raw_loc,
                   "global_time_ms": [int(first[r]), int(last[r])], "source_frame": NGSIM_SOURCE_FRAME.to_json()}))
    log.debug("%s: %d rows → %d recordings", path.name, n, n_rec)
    return TrackTable.from_columns(table_from_ngsim(cols, rec), recordings)


def _looks_like_ngsim_csv(head: bytes) -> bool:
    first = head.split(b"\n", 1)[0].lower()
    return b"," in first and b"vehicle_id" in first and b"local_x" in first and b"frame_id" in first


@dataclass(frozen=True)
class NgsimCsvReader:
    name: str = "ngsim_csv"

    def sniff(self, path: Path) -> bool:
        return _looks_like_ngsim_csv(head_bytes(path))

    def read(self, path: Path, location: str | None) -> TrackTable:
        return read_ngsim_csv(path, location)

    def expand_dir(self, folder: Path) -> list[Path]:
        files = sorted(p for p in folder.iterdir() if p.is_file()
                       and p.name.lower().endswith((".csv", ".csv.gz")))
        return [p for p in files if self.sniff(p)]

