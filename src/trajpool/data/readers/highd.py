"""highD recordings (ika, RWTH Aachen; https://www.highd-dataset.com) into the one track table.

A recording is three CSV files with a common number NN: ``NN_tracks.csv`` (one row per vehicle per
frame, 25 Hz), ``NN_tracksMeta.csv`` (one row per vehicle) and ``NN_recordingMeta.csv`` (one row).
Image coordinates, already metres: X to the right, Y downward; ``x, y`` is the upper-left corner of
the bounding box, whose ``width`` is the vehicle's length along the road and ``height`` its width.
``drivingDirection`` 1 = upper half driving left (−X), 2 = lower half driving right (+X).

What the track table gets (docs/reference.md §1–§2):
- each driving direction is its own recording ``highd-NN-dir1`` / ``highd-NN-dir2`` (never neighbours
  of each other), turned so travel is along +y and x grows to the right of travel, away from the
  median. This is a rotation (by 0° or 180° after swapping the axes), never a mirror, so left stays left:
    dir 2: y = X_front = x + width,            x = Y_centre − m   (m = the lower half's first marking)
    dir 1: y = X_ref − X_front = X_ref − x,    x = m − Y_centre   (m = the upper half's last marking)
  with Y_centre = y + height/2 and X_ref = the section's right end (max of x + width, rounded up to 1 m)
  so y ≥ 0. Positions are the front-bumper centre, as NGSIM.
- lanes renumbered from the lane markings: lane 1 is the lane next to the median marking, counting
  outward; a centre beyond the outer marking gets the outer lane.
- speed = |(xVelocity, yVelocity)|; accel = xAcceleration signed along travel; vclass Car 2, Truck 3.
- 25 Hz → 10 Hz by interpolation on a 0.1 s grid common to the recording: 10 Hz frame k is the time
  k/10 s, i.e. source frame k·rate/10 (2.5k at 25 Hz). Position, speed and acceleration are linear
  between the two source frames around it; lane and size are the previous source frame's (at 25 Hz
  every 10 Hz frame is a source frame or exactly half-way between two). Source gaps of more than
  ``MAX_INTERP_GAP`` frames are not bridged (cleaning then sees a gap).
  Causality (docs/reference.md §4): a 10 Hz row half-way between two source frames uses the later one, 0.02 s
  after its time — a sub-frame look-ahead the resampling cannot avoid without a lag; and X_ref
  (a per-recording constant) is the max over all rows, so a later row can move the origin of y
  by whole metres (relative positions are unchanged up to float64 rounding).
- lane roles from the data (``lane_roles_from_data``): every lane mainline, except that the outermost
  lane is an on-ramp (off-ramp) only when the traffic in it shows one.
- the way back, per direction, in ``extra["source_frame"]`` (``source_frame``: the rotation/flip, the
  offset and the frame step above), so a prediction can be given in highD's axes and 25 Hz frames.

``HighDReader`` is registered as ``highd`` in ``trajpool.data.readers``. The split used by the most
quoted highD results (``split=highd``) is ``highd_split`` in ``trajpool.data.splits``.
"""

from __future__ import annotations

import csv
import gzip
import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

from trajpool.data.tracks import RecordingInfo, SourceFrame, TrackTable, lane_roles_for, normalise_location
from trajpool.errors import InputError

log = logging.getLogger(__name__)

READER_NAME = "highd"

TARGET_HZ = 10.0  # docs/reference.md §1: raw frames at 10 Hz
MAX_INTERP_GAP = 3  # source frames (0.12 s at 25 Hz) bridged by interpolation
VCLASS = {"car": 2, "truck": 3, "bus": 3, "motorcycle": 1}

# Lane-role rule for the outermost lane (see lane_roles_from_data).
ROLE_MIN_VEHICLES = 5  # fewer users of the lane than this: no evidence, mainline
ROLE_MAX_SPAN = 0.6  # the lane's occupied length (5th–95th percentile of y) below this share of the road's
ROLE_MIN_ENTER = 0.5  # share of its users that appear in it (on-ramp) / come into it from the mainline (off-ramp)
ROLE_MIN_LEAVE = 0.9  # share of its users that leave it (on-ramp) / are still in it at their end (off-ramp)

_FILE_RE = re.compile(r"^(?P<num>\d+)_(?P<kind>tracks|tracksMeta|recordingMeta)\.csv(?P<gz>\.gz)?$", re.I)
KINDS = ("tracks", "tracksMeta", "recordingMeta")

TRACKS_COLUMNS = ("frame", "id", "x", "y", "width", "height", "xVelocity", "yVelocity",
                  "xAcceleration", "yAcceleration")
TRACKS_META_COLUMNS = ("id", "class", "drivingDirection")
RECORDING_META_COLUMNS = ("id", "frameRate", "locationId", "upperLaneMarkings", "lowerLaneMarkings")
# First columns of each file, for content sniffing.
_SIGNATURES = {"tracks": ("frame", "id", "x", "y", "width", "height"),
               "tracksMeta": ("id", "width", "height", "initialframe"),
               "recordingMeta": ("id", "framerate", "locationid")}


@dataclass(frozen=True)
class RecordingFiles:
    """The three files of one highD recording."""

    number: int
    tracks: Path
    tracks_meta: Path
    recording_meta: Path


# ---------------------------------------------------------------- files, sniffing, folders


def _is_gzip(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(2) == b"\x1f\x8b"
    except OSError:
        return False


def _open_text(path: Path):
    """Text stream of the file, gunzipped when it starts with the gzip magic (whatever its name)."""
    if _is_gzip(path):
        return gzip.open(path, "rt", newline="", encoding="utf-8", errors="replace")
    return open(path, newline="", encoding="utf-8", errors="replace")


def _arrow_source(path: Path):
    return pa.input_stream(str(path), compression="gzip" if _is_gzip(path) else None)


def _header(path: Path) -> list[str]:
    """The header row's names (stripped, BOM removed); [] for an empty or unreadable file."""
    try:
        with _open_text(path) as f:
            line = f.readline()
    except (OSError, EOFError):
        return []
    return [n.strip().lstrip("\ufeff") for n in next(csv.reader([line]), [])] if line.strip() else []


def _kind_of(path: Path) -> str | None:
    """'tracks' | 'tracksMeta' | 'recordingMeta' from the file name, else from the header, else None."""
    m = _FILE_RE.match(path.name)
    if m:
        return next(k for k in KINDS if k.lower() == m["kind"].lower())
    head = [h.lower() for h in _header(path)]
    for kind, sig in _SIGNATURES.items():
        if tuple(head[:len(sig)]) == sig:
            return kind
    return None


def sniff(path: str | Path) -> bool:
    """True for a file of a highD recording (by its NN_kind.csv name or its header row)."""
    path = Path(path)
    return path.is_file() and _kind_of(path) is not None


def recording_files(path: str | Path) -> RecordingFiles:
    """The three files of the recording ``path`` (any one of them) belongs to; InputError if one is missing."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    m = _FILE_RE.match(path.name)
    if not m:
        raise InputError(path, "a highD file must be named NN_tracks.csv, NN_tracksMeta.csv or "
                               "NN_recordingMeta.csv so its sibling files can be found")
    found: dict[str, Path] = {}
    for kind in KINDS:
        candidates = [path.parent / f"{m['num']}_{kind}.csv{gz}" for gz in ("", ".gz")]
        hit = next((c for c in candidates if c.is_file()), None)
        if hit is None:  # case-insensitive fallback (files copied through case-folding systems)
            want = {c.name.lower() for c in candidates}
            hit = next((p for p in path.parent.iterdir() if p.name.lower() in want and p.is_file()), None)
        if hit is None:
            raise InputError(candidates[0], f"missing file of highD recording {m['num']}: expected "
                                            f"{candidates[0].name} beside {path.name}")
        found[kind] = hit
    return RecordingFiles(int(m["num"]), found["tracks"], found["tracksMeta"], found["recordingMeta"])


def canonical(path: str | Path) -> Path:
    """The recording's ``NN_tracks.csv`` for any of its three files (so callers can de-duplicate)."""
    return recording_files(path).tracks


def expand_dir(folder: str | Path) -> list[Path]:
    """One entry (its ``NN_tracks.csv``) per recording in ``folder`` (or, if none, its sub-folders)."""
    folder = Path(folder)
    hits = [p for p in folder.iterdir() if _is_tracks(p)]
    if not hits:
        hits = [p for p in folder.rglob("*") if _is_tracks(p)]
    return sorted(hits, key=lambda p: (str(p.parent), _number(p)))


def _number(p: Path) -> int:
    """NN of a file named NN_kind.csv (−1 for another name; ``expand_dir`` only sorts such names)."""
    m = _FILE_RE.match(p.name)
    return int(m["num"]) if m else -1


def _is_tracks(p: Path) -> bool:
    m = _FILE_RE.match(p.name)
    return m is not None and m["kind"].lower() == "tracks" and p.is_file()


# ---------------------------------------------------------------- CSV with clear errors


def _resolve_columns(path: Path, header: list[str], wanted: tuple[str, ...]) -> dict[str, str]:
    """Map wanted names → the header's spelling (case-insensitive); InputError naming what is missing."""
    if not header:
        raise InputError(path, f"empty file: expected a header row with {', '.join(wanted)}", line=1)
    lower = {h.lower(): h for h in header}
    missing = [w for w in wanted if w.lower() not in lower]
    if missing:
        raise InputError(path, f"missing column(s) {', '.join(missing)} in the header "
                               f"(found {', '.join(header[:12])}{', …' if len(header) > 12 else ''})", line=1)
    return {w: lower[w.lower()] for w in wanted}


def _locate_bad_cell(path: Path, header: list[str], numeric: set[str]) -> InputError:
    """Scan the file (error path only) for the first row with a wrong field count or a non-number."""
    num_idx = [i for i, h in enumerate(header) if h in numeric]
    try:
        return _scan_for_bad_cell(path, header, num_idx)
    except (OSError, EOFError, csv.Error) as exc:  # a truncated gzip stream, a NUL byte, …
        return InputError(path, f"cannot read: {exc}")


def _scan_for_bad_cell(path: Path, header: list[str], num_idx: list[int]) -> InputError:
    with _open_text(path) as f:
        reader = csv.reader(f)
        next(reader, None)
        for line_no, row in enumerate(reader, start=2):
            if not row:
                continue
            if len(row) != len(header):
                return InputError(path, f"expected {len(header)} fields, got {len(row)}"
                                        f"{' (truncated line?)' if len(row) < len(header) else ''}",
                                  line=line_no, column=min(len(row), len(header)) + 1)
            for i in num_idx:
                text = row[i].strip()
                try:
                    float(text)
                except ValueError:
                    what = "an empty field" if not text else repr(text[:20])
                    return InputError(path, f"expected a number in column {header[i]!r}, got {what}",
                                      line=line_no, column=i + 1)
    return InputError(path, "could not be parsed as CSV")


def _read_csv(path: Path, wanted: tuple[str, ...], numeric: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Read ``wanted`` columns (``numeric`` ones as float64, the rest as strings) by canonical name."""
    header = _header(path)
    names = _resolve_columns(path, header, wanted)
    types = {names[w]: (pa.float64() if w in numeric else pa.string()) for w in wanted}
    try:
        table = pacsv.read_csv(_arrow_source(path), read_options=pacsv.ReadOptions(column_names=header, skip_rows=1),
                               convert_options=pacsv.ConvertOptions(
                                   include_columns=[names[w] for w in wanted], column_types=types,
                                   strings_can_be_null=False, null_values=[""]))  # "nan" is NaN, not empty
    except (pa.ArrowInvalid, pa.ArrowTypeError, OSError, EOFError) as exc:
        raise _locate_bad_cell(path, header, {names[w] for w in numeric}) from exc
    if table.num_rows == 0:
        raise InputError(path, "no data rows after the header", line=2)
    out: dict[str, np.ndarray] = {}
    for w in wanted:
        col = table.column(names[w])
        if w in numeric and col.null_count:
            row = int(np.flatnonzero(pc.is_null(col).to_numpy(zero_copy_only=False))[0])
            raise InputError(path, f"expected a number in column {names[w]!r}, got an empty field",
                             line=row + 2, column=header.index(names[w]) + 1)
        out[w] = col.to_numpy(zero_copy_only=False)
    return out


def _integers(path: Path, header_name: str, values: np.ndarray, column: int) -> np.ndarray:
    bad = ~np.isfinite(values) | (values != np.round(values))
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise InputError(path, f"expected an integer in column {header_name!r}, got {values[row]!r}",
                         line=row + 2, column=column)
    return values.astype(np.int64)


def _col_number(path: Path, name: str) -> int:
    return [h.lower() for h in _header(path)].index(name.lower()) + 1


# ---------------------------------------------------------------- the three files


def _parse_markings(path: Path, text: str, column: int) -> np.ndarray:
    try:
        vals = np.array([float(v) for v in text.replace(",", ";").split(";") if v.strip()], dtype=np.float64)
    except ValueError:
        raise InputError(path, f"expected ';'-separated numbers for the lane markings, got {text[:40]!r}",
                         line=2, column=column) from None
    if not np.isfinite(vals).all():
        raise InputError(path, f"lane markings must be finite numbers, got {text[:40]!r}", line=2, column=column)
    if len(vals) < 2:
        raise InputError(path, f"expected at least 2 lane markings (one lane), got {text[:40]!r}",
                         line=2, column=column)
    return np.sort(vals)


def read_recording_meta(path: Path) -> dict[str, Any]:
    """frameRate (Hz), locationId, speedLimit (m/s or None) and the two marking arrays (image Y, m)."""
    has_limit = "speedlimit" in {h.lower() for h in _header(path)}
    cols = _read_csv(path, RECORDING_META_COLUMNS + (("speedLimit",) if has_limit else ()), ())
    rate_text = str(cols["frameRate"][0]).strip()
    try:
        rate = float(rate_text)
    except ValueError:
        rate = float("nan")
    if not math.isfinite(rate) or rate <= 0:
        raise InputError(path, f"expected a positive frame rate, got {rate_text!r}", line=2,
                         column=_col_number(path, "frameRate"))
    limit: float | None = None
    if has_limit:
        try:
            limit = float(str(cols["speedLimit"][0]))
        except ValueError:
            limit = None
        if limit is not None and (not math.isfinite(limit) or limit < 0):
            limit = None  # highD writes -1 where there is no limit
    return {"id": str(cols["id"][0]).strip(), "frame_rate": rate, "speed_limit": limit,
            "location_id": str(cols["locationId"][0]).strip(),
            "upper": _parse_markings(path, str(cols["upperLaneMarkings"][0]), _col_number(path, "upperLaneMarkings")),
            "lower": _parse_markings(path, str(cols["lowerLaneMarkings"][0]), _col_number(path, "lowerLaneMarkings"))}


def read_tracks_meta(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ids (V,) int64 sorted, direction (V,) int8 in {1, 2}, vclass (V,) int8)."""
    cols = _read_csv(path, TRACKS_META_COLUMNS, ("id", "drivingDirection"))
    ids = _integers(path, "id", cols["id"], _col_number(path, "id"))
    direction = cols["drivingDirection"]
    bad = ~np.isin(direction, (1.0, 2.0))
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise InputError(path, f"expected drivingDirection 1 or 2, got {direction[row]!r}", line=row + 2,
                         column=_col_number(path, "drivingDirection"))
    cls_text = np.char.lower(np.char.strip(cols["class"].astype(str)))
    vclass = np.zeros(len(ids), dtype=np.int8)
    for key, code in VCLASS.items():
        vclass[cls_text == key] = code
    if (vclass == 0).any():
        row = int(np.flatnonzero(vclass == 0)[0])
        raise InputError(path, f"unknown vehicle class {cols['class'][row]!r}; expected Car or Truck",
                         line=row + 2, column=_col_number(path, "class"))
    order = np.argsort(ids, kind="stable")
    if len(ids) > 1 and (np.diff(ids[order]) == 0).any():
        dup = order[1:][np.diff(ids[order]) == 0][0]
        raise InputError(path, f"vehicle id {ids[dup]} listed twice", line=int(dup) + 2,
                         column=_col_number(path, "id"))
    return ids[order], direction[order].astype(np.int8), vclass[order]


# ---------------------------------------------------------------- geometry, lanes, resampling


def lane_from_lateral(lateral: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Lane (1 = next to the median) of lateral positions (m from the median marking, outward).

    ``offsets`` (L+1,) are the markings' distances from the median marking, ascending (offsets[0] = 0).
    """
    n_lanes = len(offsets) - 1
    return np.clip(np.searchsorted(offsets, lateral, side="right"), 1, n_lanes).astype(np.int16)


def marking_offsets(upper: np.ndarray, lower: np.ndarray) -> dict[int, np.ndarray]:
    """Per driving direction, the markings' distances from its median marking, ascending (m)."""
    return {1: upper[-1] - upper[::-1], 2: lower - lower[0]}


def to_road_frame(t: dict[str, np.ndarray], direction: np.ndarray, upper: np.ndarray,
                  lower: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """Source rows (image coordinates, box corner) → (x lateral, y longitudinal of the front-bumper
    centre, speed, accel along travel, lane, X_ref), per the module docstring; all (n,) except X_ref."""
    x, y, w, h = t["x"], t["y"], t["width"], t["height"]
    x_ref = float(np.ceil(np.nanmax(x + w))) if len(x) else 0.0
    sign = np.where(direction == 2, 1.0, -1.0)  # +1 travel along +X (dir 2), −1 along −X (dir 1)
    lon = np.where(direction == 2, x + w, x_ref - x)
    median = np.where(direction == 2, lower[0], upper[-1])
    lat = sign * (y + h / 2 - median)
    speed = np.hypot(t["xVelocity"], t["yVelocity"])
    accel = sign * t["xAcceleration"]
    lane = np.zeros(len(x), dtype=np.int16)
    for d, offsets in marking_offsets(upper, lower).items():
        sel = direction == d
        lane[sel] = lane_from_lateral(lat[sel], offsets)
    return lat, lon, speed, accel, lane, x_ref


def source_frame(direction: int, x_ref: float, meta: dict[str, Any]) -> SourceFrame:
    """The inverse of ``to_road_frame`` for one direction, and of the resampling: 10 Hz frame k is
    source frame k · rate / 10. The point is the front-bumper centre, in highD's image axes."""
    if direction == 2:  # X_front = y, Y_centre = x + m
        rotation, offset = ((0.0, 1.0), (1.0, 0.0)), (0.0, float(meta["lower"][0]))
    else:  # X_front = X_ref − y, Y_centre = m − x
        rotation, offset = ((0.0, -1.0), (-1.0, 0.0)), (float(x_ref), float(meta["upper"][-1]))
    return SourceFrame(units="m", rotation=rotation, offset=offset, frame_step=meta["frame_rate"] / TARGET_HZ,
                       names=("x", "y", "frame"),
                       axes=f"highD image axes: x to the right, y downward (m); this direction drives towards "
                            f"{'+' if direction == 2 else '-'}x",
                       point="front-bumper centre: (x + width, y + height/2) of highD's box driving right "
                             "(drivingDirection 2), (x, y + height/2) driving left (1)")


def _resample(new_group: np.ndarray, frame: np.ndarray, values: dict[str, np.ndarray],
              held: dict[str, np.ndarray], rate: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Resample rows sorted by (group, frame) from ``rate`` Hz onto the 10 Hz grid k/10 s.

    ``new_group`` (n,) bool marks each group's first row. Every source interval [f_i, f_{i+1}) of a
    group with f_{i+1} − f_i ≤ ``MAX_INTERP_GAP`` holds the new frames k with k·rate/10 in it (the last
    row of a run of such intervals holds k·rate/10 = f_i exactly), so the output is O(n) rows whatever
    the frame numbers, and no value is bridged across a longer gap. ``values`` are interpolated
    linearly, ``held`` taken from the previous source frame. Returns (k, columns), rows in input
    order. All vectorised.
    """
    n = len(frame)
    step = rate / TARGET_HZ  # source frames per 10 Hz frame (2.5 at 25 Hz)
    nxt = np.r_[frame[1:], np.nan] if n else frame
    linked = np.r_[~new_group[1:], False] if n else new_group  # the next row is the same group
    gap = np.where(linked, nxt - frame, np.inf)
    interval = linked & (gap > 0) & (gap <= MAX_INTERP_GAP)
    eps = 1e-9
    first_k = np.ceil(frame / step - eps)
    end_k = np.where(interval, np.ceil(np.where(interval, nxt, frame) / step - eps),  # k·step < f_{i+1}
                     np.where(np.abs(first_k * step - frame) < 1e-6, first_k + 1, first_k))  # a lone point
    count = np.maximum(end_k - first_k, 0).astype(np.int64)
    i = np.repeat(np.arange(n, dtype=np.int64), count)
    k = (first_k[i] + np.arange(len(i)) - np.repeat(np.cumsum(count) - count, count)).astype(np.int64)
    j = np.where(interval[i], i + 1, i)
    span = np.where(interval[i], gap[i], 1.0)
    w = np.clip((k * step - frame[i]) / span, 0.0, 1.0)
    cols = {name: v[i] + w * (v[j] - v[i]) for name, v in values.items()}
    cols.update({name: v[i] for name, v in held.items()})
    return k, cols


@dataclass(frozen=True)
class RoleEvidence:
    """What the outer lane's traffic shows (see ``lane_roles_from_data``)."""

    lane: int
    users: int
    span_share: float
    enter_share: float  # users whose first row is in the lane
    leave_share: float  # users whose last row is not in the lane


def lane_roles_from_data(vehicle: np.ndarray, y: np.ndarray, lane: np.ndarray,
                         n_lanes: int) -> tuple[dict[int, str], RoleEvidence | None]:
    """Lane roles of one direction, rows sorted by (vehicle, frame).

    Rule: all lanes are mainline. The outermost lane L (with L ≥ 2) is an *on-ramp* (an acceleration
    lane) when at least ``ROLE_MIN_VEHICLES`` vehicles use it and all of: its occupied length
    (5th–95th percentile of y of its rows) is under ``ROLE_MAX_SPAN`` of the road's (the lane exists
    over part of the section only); at least ``ROLE_MIN_ENTER`` of its users appear in it (they come
    in on it, not from the mainline); at least ``ROLE_MIN_LEAVE`` of them leave it before their track
    ends (the lane ends). The mirror image (users come from the mainline and ≥ ROLE_MIN_LEAVE are
    still in it at their end) is an *off-ramp*. Anything else is mainline, so *merge* may be empty.
    """
    roles = {k: "mainline" for k in range(1, n_lanes + 1)}
    if n_lanes < 2 or len(lane) == 0:
        return roles, None
    starts = np.flatnonzero(np.r_[True, vehicle[1:] != vehicle[:-1]])
    ends = np.r_[starts[1:], len(vehicle)] - 1
    in_outer = lane == n_lanes
    uses = np.add.reduceat(in_outer.astype(np.int64), starts) > 0
    users = int(uses.sum())
    if users == 0:
        return roles, RoleEvidence(n_lanes, 0, 0.0, 0.0, 0.0)
    p_all = np.percentile(y, [5, 95])
    p_lane = np.percentile(y[in_outer], [5, 95])
    span_share = float((p_lane[1] - p_lane[0]) / max(p_all[1] - p_all[0], 1e-9))
    enter = float(in_outer[starts][uses].mean())
    leave = float((~in_outer[ends])[uses].mean())
    ev = RoleEvidence(n_lanes, users, span_share, enter, leave)
    if users >= ROLE_MIN_VEHICLES and span_share < ROLE_MAX_SPAN:
        if enter >= ROLE_MIN_ENTER and leave >= ROLE_MIN_LEAVE:
            roles[n_lanes] = "onramp"
        elif 1 - enter >= ROLE_MIN_ENTER and 1 - leave >= ROLE_MIN_LEAVE:
            roles[n_lanes] = "offramp"
    return roles, ev


# ---------------------------------------------------------------- the reader


def read(path: str | Path, location: str | None = None) -> TrackTable:
    """Read the highD recording ``path`` belongs to (any of its three files) into a TrackTable.

    Two recordings (one per driving direction present), 10 Hz, SI. ``location`` overrides the
    location name (default ``highdN`` from locationId); lane roles come from the data unless
    ``location`` names a known lane-role table (``tracks.LOCATION_LANE_ROLES``), which then wins.
    """
    with np.errstate(invalid="ignore", over="ignore"):  # NaN/inf rows pass through to cleaning
        return _read(recording_files(path), location)


def _read(files: RecordingFiles, location: str | None) -> TrackTable:
    meta = read_recording_meta(files.recording_meta)
    ids, direction_of, vclass_of = read_tracks_meta(files.tracks_meta)
    t = _read_csv(files.tracks, TRACKS_COLUMNS, TRACKS_COLUMNS)
    tp = files.tracks
    vid = _integers(tp, "id", t["id"], _col_number(tp, "id"))
    frame = _integers(tp, "frame", t["frame"], _col_number(tp, "frame"))
    pos = np.searchsorted(ids, vid)
    unknown = (pos >= len(ids)) | (ids[np.minimum(pos, len(ids) - 1)] != vid)
    if unknown.any():
        row = int(np.flatnonzero(unknown)[0])
        raise InputError(tp, f"vehicle id {vid[row]} is not listed in {files.tracks_meta.name}",
                         line=row + 2, column=_col_number(tp, "id"))
    direction = direction_of[pos]
    order = np.lexsort((frame, vid, direction))
    dup = (np.diff(vid[order]) == 0) & (np.diff(frame[order]) == 0)
    if dup.any():
        row = int(max(order[1:][dup][0], order[:-1][dup][0]))
        raise InputError(tp, f"duplicate row for vehicle {vid[row]} at frame {frame[row]}", line=row + 2,
                         column=_col_number(tp, "frame"))
    lat, lon, speed, accel, lane, x_ref = to_road_frame(t, direction, meta["upper"], meta["lower"])
    w, h = t["width"], t["height"]
    sv, sd = vid[order], direction[order]
    new_group = np.r_[True, (sv[1:] != sv[:-1]) | (sd[1:] != sd[:-1])] if len(sv) else np.zeros(0, bool)
    k, cols = _resample(new_group, frame[order].astype(np.float64),
                        {"x": lat[order], "y": lon[order], "speed": speed[order], "accel": accel[order]},
                        {"lane": lane[order], "length": w[order], "width": h[order],
                         "direction": direction[order].astype(np.int64), "vehicle": vid[order]},
                        meta["frame_rate"])
    vclass = vclass_of[np.searchsorted(ids, cols["vehicle"])]
    loc = normalise_location(location) if location else normalise_location(f"highd-{meta['location_id']}")
    forced_roles = lane_roles_for(location) if location else None
    recordings: list[RecordingInfo] = []
    rec_col = np.zeros(len(k), dtype=np.int32)
    for d in (1, 2):
        sel = cols["direction"] == d
        if not sel.any():
            log.debug("%s: no vehicles in driving direction %d", files.tracks, d)
            continue
        n_lanes = len(meta["upper" if d == 1 else "lower"]) - 1
        roles, ev = lane_roles_from_data(cols["vehicle"][sel], cols["y"][sel], cols["lane"][sel], n_lanes)
        if forced_roles is not None:  # an explicit --location with a known lane-role table wins
            roles = dict(forced_roles)
        offsets = marking_offsets(meta["upper"], meta["lower"])[d]
        lat_d = cols["x"][sel]
        outside = float(np.mean((lat_d < 0) | (lat_d > offsets[-1])))  # centre beyond the markings
        if outside > 0.01:
            log.info("%s direction %d: %.1f %% of rows have their centre outside the lane markings "
                     "(given the nearest lane)", files.tracks.name, d, 100 * outside)
        rec_col[sel] = len(recordings)
        recordings.append(RecordingInfo(
            name=f"highd-{files.number:02d}-dir{d}", source=str(files.tracks), location=loc,
            lane_roles=roles, frame_rate=TARGET_HZ,
            extra={"dataset": "highd", "recording_id": files.number, "driving_direction": d,
                   "location_id": meta["location_id"], "speed_limit": meta.get("speed_limit"),
                   "resampled_from_hz": meta["frame_rate"],
                   "method": "linear interpolation (position, speed, accel) on a 0.1 s grid: frame k = "
                             f"time k/10 s = source frame {meta['frame_rate'] / TARGET_HZ:g}k; lane and size "
                             "from the previous source frame",
                   "lane_markings": [float(v) for v in (meta["upper"] if d == 1 else meta["lower"])],
                   "axes": ("y = x_ref - x_image (front bumper), x = median - y_centre" if d == 1 else
                            "y = x_image + width (front bumper), x = y_centre - median"),
                   "x_ref": x_ref, "n_lanes": n_lanes, "share_outside_markings": outside,
                   "source_frame": source_frame(d, x_ref, meta).to_json(),
                   "lane_role_evidence": None if ev is None else ev.__dict__}))
    table = TrackTable(recording=rec_col, vehicle=cols["vehicle"], frame=k, x=cols["x"], y=cols["y"],
                       speed=cols["speed"], accel=cols["accel"], lane=cols["lane"], length=cols["length"],
                       width=cols["width"], vclass=vclass, recordings=recordings)
    log.info("%s: highD recording %02d, %d vehicles, %d rows at %g Hz → %d rows at 10 Hz",
             files.tracks.name, files.number, len(np.unique(vid)), len(vid), meta["frame_rate"], len(table))
    return table  # already sorted: rows come out by (direction, vehicle, frame)


def read_many(paths: list[Path], location: str | None = None) -> TrackTable:
    """Read several highD files; the files of one recording (any of its three) are read once."""
    unique: list[Path] = []
    for p in paths:
        c = canonical(p)
        if c not in unique:
            unique.append(c)
    return TrackTable.concat([read(p, location) for p in unique]).sort()


@dataclass(frozen=True)
class HighDReader:
    """The reader (registered in ``trajpool.data.readers``)."""

    name: str = READER_NAME

    def sniff(self, path: Path) -> bool:
        return sniff(path)

    def read(self, path: Path, location: str | None) -> TrackTable:
        return read(path, location)

    def read_many(self, paths: list[Path], location: str | None) -> TrackTable:
        return read_many(paths, location)

    def expand_dir(self, folder: Path) -> list[Path]:
        return expand_dir(folder)
