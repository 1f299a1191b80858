"""Cleaning a raw track table: impossible rows dropped, duplicates resolved, short gaps filled.

``clean(table) -> (TrackTable, CleaningReport)``, all vectorised. In order:

1. Rows with impossible values are dropped, each counted under the first reason that applies:
   ``non_finite`` (NaN/inf in x, y, speed, accel, length or width), then the ranges of
   ``VALID_RANGES``, the ONE table of what a physical column may hold: ``bad_size`` (length or width
   ≤ 0, length > ``MAX_LENGTH`` = 60 m or width > ``MAX_WIDTH`` = 10 m), ``bad_lane`` (lane < 1),
   ``negative_speed`` (speed < 0: a speed is a magnitude, and a negative one would enter Vr),
   ``absurd_speed`` (speed > ``MAX_SPEED`` = 90 m/s, ~200 mph), ``absurd_accel`` (|accel| >
   ``MAX_ACCEL`` = 50 m/s²), ``absurd_position`` (|x| or |y| > ``MAX_POSITION`` = 1000 km: a corrupt
   or overflowed field). ``strict=True`` refuses the first such row instead, with an InputError that
   names the source file, the recording, vehicle and frame, the column, the value and the valid range.
2. Duplicate (recording, vehicle, frame) rows: exact copies (every column equal) are dropped and
   counted (``exact_duplicates``). Conflicting ones (same key, different values: e.g. two vehicles
   that share an id) keep the first row in source order, are counted (``conflicting_duplicates``) and
   logged as a warning with the first example; ``strict=True`` makes them an InputError instead.
   A key is never silently doubled (docs/reference.md §3).
3. Rows sorted by (recording, vehicle, frame).
4. Gaps of at most ``max_gap`` missing frames (default 3) inside a track are filled by linear
   interpolation of x, y, speed and accel; lane, size and class are the previous row's. Longer gaps
   stay frame jumps (counted as ``long_gaps``): ``build_arrays`` starts a new track at each jump.
   One-row tracks are kept (they simply yield no samples).

Causality (docs/reference.md §4: a model input at t depends on frames ≤ t only). Every step is per row or per
key except the gap filling: a filled row r uses the rows just before and after the gap. For a
sample at t whose own row exists, every filled row ≤ t of its track lies in a gap that ends at or
before t, so it uses rows ≤ t only. The one remaining edge case: a *neighbour* whose row at t
was itself missing (a gap of ≤ ``max_gap`` frames around t) gets a position at t interpolated
towards its next recorded row, after t; a table cut at t has no row of it at t, so it is simply
not a neighbour there.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from trajpool.data.tracks import COLUMNS, TrackTable
from trajpool.errors import InputError

log = logging.getLogger(__name__)

MAX_SPEED = 90.0  # m/s
MAX_ACCEL = 50.0  # m/s²
MAX_POSITION = 1e6  # m: beyond any recorded road section (1000 km); larger values are corrupt fields
MAX_LENGTH = 60.0  # m (the longest road trains are ~55 m)
MAX_WIDTH = 10.0  # m
MAX_GAP = 3  # missing frames bridged by interpolation
_FLOAT = ("x", "y", "speed", "accel", "length", "width")
_INTERP = ("x", "y", "speed", "accel")


@dataclass(frozen=True)
class ValidRange:
    """Valid values of one column: ``low`` ≤ v ≤ ``high`` (``low`` excluded when ``open_low``).
    Below the range is ``low_reason``, above it ``high_reason`` (the names in ``CleaningReport.dropped``)."""

    column: str
    low: float
    high: float
    low_reason: str
    high_reason: str
    open_low: bool = False

    def describe(self) -> str:
        """The range as a message shows it, e.g. ``(0, 60]`` or ``[1, inf)``."""
        lo = "(" if self.open_low else "["
        hi = "]" if np.isfinite(self.high) else ")"
        return f"{lo}{self.low:g}, {self.high:g}{hi}"

    def below(self, v: np.ndarray) -> np.ndarray:
        return v <= self.low if self.open_low else v < self.low

    def above(self, v: np.ndarray) -> np.ndarray:
        return v > self.high


# The one table of valid physical values (SI), checked in this order; a row is counted under the
# first reason that applies (NaN/inf first, as ``non_finite``).
VALID_RANGES: tuple[ValidRange, ...] = (
    ValidRange("length", 0.0, MAX_LENGTH, "bad_size", "bad_size", open_low=True),
    ValidRange("width", 0.0, MAX_WIDTH, "bad_size", "bad_size", open_low=True),
    ValidRange("lane", 1, np.inf, "bad_lane", "bad_lane"),
    ValidRange("speed", 0.0, MAX_SPEED, "negative_speed", "absurd_speed"),
    ValidRange("accel", -MAX_ACCEL, MAX_ACCEL, "absurd_accel", "absurd_accel"),
    ValidRange("x", -MAX_POSITION, MAX_POSITION, "absurd_position", "absurd_position"),
    ValidRange("y", -MAX_POSITION, MAX_POSITION, "absurd_position", "absurd_position"),
)
# every reason, in the order of the report (other code and tests rely on these names)
REASONS: tuple[str, ...] = ("non_finite", *dict.fromkeys(
    r for v in VALID_RANGES for r in (v.low_reason, v.high_reason)))


@dataclass
class CleaningReport:
    """What ``clean`` changed. Counts are rows unless named otherwise."""

    rows_in: int = 0
    rows_out: int = 0
    dropped: dict[str, int] = field(default_factory=dict)  # reason → rows
    exact_duplicates: int = 0
    conflicting_duplicates: int = 0
    gaps_interpolated: int = 0  # gaps (of ≤ max_gap missing frames) filled
    rows_interpolated: int = 0  # rows added by filling them
    long_gaps: int = 0  # frame jumps left in place (``build_arrays`` splits the track there)
    tracks: int = 0  # (recording, vehicle) pairs after cleaning
    one_row_tracks: int = 0

    @property
    def rows_dropped(self) -> int:
        return sum(self.dropped.values())

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["rows_dropped"] = self.rows_dropped
        return d

    def summary(self) -> str:
        """One line for the log."""
        drops = ", ".join(f"{k} {v}" for k, v in self.dropped.items() if v) or "none"
        return (f"cleaning: {self.rows_in} rows in, {self.rows_out} out; dropped {self.rows_dropped} "
                f"({drops}); duplicates {self.exact_duplicates} exact, {self.conflicting_duplicates} "
                f"conflicting; {self.gaps_interpolated} gaps interpolated (+{self.rows_interpolated} rows), "
                f"{self.long_gaps} long gaps kept; {self.tracks} vehicles")


def _impossible(t: TrackTable) -> dict[str, np.ndarray]:
    """Boolean masks per reason (``REASONS``), each excluding the rows an earlier check already
    claimed; ``_first_violation`` says which column and value made a row fail."""
    claimed = np.zeros(len(t), bool)
    out = {r: np.zeros(len(t), bool) for r in REASONS}

    def claim(reason: str, mask: np.ndarray) -> None:
        nonlocal claimed
        if not mask.any():  # the usual case: nothing to claim, nothing changes
            return
        out[reason] |= mask & ~claimed
        claimed = claimed | mask

    finite = np.ones(len(t), bool)
    for c in _FLOAT:
        finite &= np.isfinite(getattr(t, c))
    claim("non_finite", ~finite)
    with np.errstate(invalid="ignore"):
        for rng in VALID_RANGES:
            v = getattr(t, rng.column)
            claim(rng.low_reason, rng.below(v))
            claim(rng.high_reason, rng.above(v))
    return out


def _first_violation(t: TrackTable, i: int) -> tuple[str, float, str]:
    """(column, value, valid range) of the first check row ``i`` fails (in ``_impossible``'s order)."""
    for c in _FLOAT:
        v = float(getattr(t, c)[i])
        if not np.isfinite(v):
            return c, v, "finite"
    for rng in VALID_RANGES:
        v = getattr(t, rng.column)[i : i + 1]
        if rng.below(v)[0] or rng.above(v)[0]:
            return rng.column, float(v[0]), rng.describe()
    raise AssertionError("row passes every check")  # pragma: no cover - only called for a failing row


def _refuse(t: TrackTable, bad: np.ndarray, counts: dict[str, int]) -> None:
    """strict mode: an InputError naming the first impossible row, its column, value and valid range."""
    i = int(np.flatnonzero(bad)[0])
    column, value, valid = _first_violation(t, i)
    rec = int(t.recording[i])
    info = t.recordings[rec] if 0 <= rec < len(t.recordings) else None
    source = info.source if info else "(track table)"
    name = info.name if info else str(rec)
    total = ", ".join(f"{k} {v}" for k, v in counts.items() if v)
    raise InputError(source, f"recording {name}, vehicle {t.vehicle[i]}, frame {t.frame[i]}: {column} = {value:g} "
                             f"is outside its valid range {valid} ({int(bad.sum())} such rows: {total}); "
                             "without strict mode these rows are dropped and counted")


def _is_sorted(t: TrackTable) -> bool:
    """True when the rows are in (recording, vehicle, frame) order, ties allowed: exactly when the
    stable lexsort of ``clean`` is the identity. Comparisons, not differences (no overflow)."""
    if len(t) < 2:
        return True
    rec, veh, fr = t.recording, t.vehicle, t.frame
    later = (rec[1:] > rec[:-1]) | ((rec[1:] == rec[:-1]) & ((veh[1:] > veh[:-1])
                                                             | ((veh[1:] == veh[:-1]) & (fr[1:] >= fr[:-1]))))
    return bool(later.all())


def _same_key(t: TrackTable) -> np.ndarray:
    """(N-1,) True where row i+1 has the same (recording, vehicle, frame) as row i (sorted table)."""
    return ((t.recording[1:] == t.recording[:-1]) & (t.vehicle[1:] == t.vehicle[:-1])
            & (t.frame[1:] == t.frame[:-1]))


def _dedupe(t: TrackTable, strict: bool, report: CleaningReport) -> TrackTable:
    """Keep the first row of each key (sort is stable, so 'first' is source order)."""
    if len(t) < 2:
        return t
    dup = _same_key(t)
    if not dup.any():
        return t
    # A run of equal keys: compare each duplicate with the run's first row.
    is_dup = np.concatenate([[False], dup])
    first = np.maximum.accumulate(np.where(~is_dup, np.arange(len(t)), 0))
    equal = np.ones(len(t), bool)
    for c in COLUMNS:
        col = getattr(t, c)
        ref = col[first]
        eq = col == ref
        if col.dtype.kind == "f":
            eq |= np.isnan(col) & np.isnan(ref)
        equal &= eq
    exact = is_dup & equal
    conflict = is_dup & ~equal
    report.exact_duplicates = int(exact.sum())
    report.conflicting_duplicates = int(conflict.sum())
    if conflict.any():
        i = int(np.flatnonzero(conflict)[0])
        name = t.recordings[t.recording[i]].name if t.recordings else str(t.recording[i])
        msg = (f"{report.conflicting_duplicates} rows repeat a (recording, vehicle, frame) with "
               f"different values, e.g. recording {name}, vehicle {t.vehicle[i]}, frame {t.frame[i]}")
        source = t.recordings[t.recording[i]].source if t.recordings else "(track table)"
        if strict:
            raise InputError(source, msg)
        log.warning("%s: %s; keeping the first of each", source, msg)
    return t.take(~is_dup)


def _fill_gaps(t: TrackTable, max_gap: int, report: CleaningReport) -> TrackTable:
    """Insert linearly interpolated rows into gaps of ≤ max_gap missing frames (sorted table)."""
    if len(t) < 2:
        return t
    same_track = (t.recording[1:] == t.recording[:-1]) & (t.vehicle[1:] == t.vehicle[:-1])
    step = np.diff(t.frame)
    gap = same_track & (step > 1)
    short = gap & (step <= max_gap + 1)
    report.long_gaps = int((gap & ~short).sum())
    report.gaps_interpolated = int(short.sum())
    if not short.any():
        return t
    a = np.flatnonzero(short)  # row before each short gap
    missing = step[a] - 1
    src = np.repeat(a, missing)  # (M,) the row before, per new row
    # k = 1 … missing within each gap
    k = np.arange(len(src)) - np.repeat(np.cumsum(missing) - missing, missing) + 1
    frac = k / np.repeat(step[a], missing)
    new = {}
    for c in COLUMNS:
        col = getattr(t, c)
        if c == "frame":
            new[c] = col[src] + k
        elif c in _INTERP:
            new[c] = col[src] + frac * (col[src + 1] - col[src])
        else:
            new[c] = col[src]
    report.rows_interpolated = len(src)
    cols = {c: np.concatenate([getattr(t, c), new[c].astype(COLUMNS[c])]) for c in COLUMNS}
    return TrackTable.from_columns(cols, t.recordings).sort()


def clean(table: TrackTable, *, max_gap: int = MAX_GAP, strict: bool = False) -> tuple[TrackTable, CleaningReport]:
    """Drop impossible rows, resolve duplicates, sort, fill short gaps (see the module docstring).

    ``strict``: impossible values and conflicting duplicates are an InputError instead of dropped rows."""
    report = CleaningReport(rows_in=len(table))
    masks = _impossible(table)
    report.dropped = {k: int(v.sum()) for k, v in masks.items()}
    bad = np.zeros(len(table), bool)
    for m in masks.values():
        bad |= m
    if strict and bad.any():
        _refuse(table, bad, report.dropped)
    t = table.take(~bad) if bad.any() else table
    if not _is_sorted(t):  # a sorted table (what the readers return) needs no lexsort
        t = t.take(np.lexsort((t.frame, t.vehicle, t.recording)))  # stable: duplicates keep source order
    t = _dedupe(t, strict, report)
    t = _fill_gaps(t, max_gap, report)
    report.rows_out = len(t)
    if len(t):
        starts = np.ones(len(t), bool)
        starts[1:] = (t.recording[1:] != t.recording[:-1]) | (t.vehicle[1:] != t.vehicle[:-1])
        lengths = np.diff(np.append(np.flatnonzero(starts), len(t)))
        report.tracks = int(starts.sum())
        report.one_row_tracks = int((lengths == 1).sum())
    if report.rows_dropped:
        log.info("dropped %d rows with impossible values (%s)", report.rows_dropped,
                 ", ".join(f"{k} {v}" for k, v in report.dropped.items() if v))
    return t, report
