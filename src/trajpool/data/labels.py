"""Maneuver labels (docs/reference.md §3): lateral keep/left/right, longitudinal constant/slowing/speeding, the
evaluation class keep/merge/left/right, and the lane-change events of a track table.

Everything here is vectorised over rows. A *track* is a run of consecutive rows of one
(recording, vehicle) whose frames go up by exactly 1; a frame jump (a long gap that cleaning split)
starts a new track, so no label or event ever looks across a gap.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from trajpool.constants import FUT_FRAMES, RAW_RATE_HZ
from trajpool.data.tracks import MERGE_FROM_ROLES, RecordingInfo, TrackTable

LAT_KEEP, LAT_LEFT, LAT_RIGHT = 0, 1, 2
LON_CONSTANT, LON_SLOWING, LON_SPEEDING = 0, 1, 2
CLS_KEEP, CLS_MERGE, CLS_LEFT, CLS_RIGHT = 0, 1, 2, 3
DEO_WINDOW = 40  # Deo & Trivedi's lateral rule looks 4 s (40 frames) back and ahead
SPEED_AVG_FRAMES = 5  # speeds are averaged over 0.5 s at both ends of the horizon (NGSIM v_Vel is noisy)
LON_RULES = ("auto", "acceleration", "speed")  # PrepareConfig.lon_rule


@dataclass(frozen=True)
class TrackIndex:
    """Per-row and per-track structure of a table sorted by (recording, vehicle, frame).

    ``track`` (N,) int64 track id of each row; ``start`` / ``length`` (T,) first row and row count of
    each track; ``row_start`` / ``row_end`` (N,) first and last row of the row's track.
    """

    track: np.ndarray
    start: np.ndarray
    length: np.ndarray
    row_start: np.ndarray
    row_end: np.ndarray


def track_index(recording: np.ndarray, vehicle: np.ndarray, frame: np.ndarray) -> TrackIndex:
    """Split sorted rows into tracks: a new track wherever recording or vehicle changes or frame ≠ prev+1."""
    n = len(frame)
    new = np.ones(n, dtype=bool)
    if n > 1:
        new[1:] = (recording[1:] != recording[:-1]) | (vehicle[1:] != vehicle[:-1]) | (frame[1:] != frame[:-1] + 1)
    start = np.flatnonzero(new).astype(np.int64)
    length = np.diff(np.append(start, n)).astype(np.int64)
    track = (np.cumsum(new) - 1).astype(np.int64)
    return TrackIndex(track=track, start=start, length=length, row_start=start[track],
                      row_end=(start + length - 1)[track])


def _change_rows(lane: np.ndarray, idx: TrackIndex) -> np.ndarray:
    """Rows i whose lane differs from row i-1 of the same track (the first frame in the new lane)."""
    if len(lane) < 2:
        return np.zeros(0, dtype=np.int64)
    cand = np.flatnonzero(lane[1:] != lane[:-1]) + 1
    return cand[idx.track[cand] == idx.track[cand - 1]].astype(np.int64)


def lane_changes(table: TrackTable, idx: TrackIndex | None = None) -> dict[str, np.ndarray]:
    """Lane-change events of the table (within tracks only), one entry per event.

    Keys: recording, vehicle, frame (first frame in the new lane), from_lane, to_lane,
    direction (-1 left = lane id goes down, +1 right). ``idx``: the table's ``track_index``, when
    the caller has it already.
    """
    if idx is None:
        idx = track_index(table.recording, table.vehicle, table.frame)
    rows = _change_rows(table.lane, idx)
    from_lane = table.lane[rows - 1]
    to_lane = table.lane[rows]
    return {"recording": table.recording[rows], "vehicle": table.vehicle[rows], "frame": table.frame[rows],
            "from_lane": from_lane, "to_lane": to_lane,
            "direction": np.sign(to_lane.astype(np.int64) - from_lane).astype(np.int8)}


def merge_lane_mask(lane: np.ndarray, recording: np.ndarray, recordings: list[RecordingInfo]) -> np.ndarray:
    """True where ``lane`` of ``recording`` has an on-ramp/auxiliary role (never without lane roles)."""
    out = np.zeros(len(lane), dtype=bool)
    for r, info in enumerate(recordings):
        if not info.lane_roles:
            continue
        merge_lanes = [k for k, role in info.lane_roles.items() if role in MERGE_FROM_ROLES]
        if merge_lanes:
            sel = recording == r
            out[sel] = np.isin(lane[sel], merge_lanes)
    return out


def lateral_labels(lane: np.ndarray, idx: TrackIndex, rule: str = "paper",
                   horizon: int = FUT_FRAMES) -> tuple[np.ndarray, np.ndarray]:
    """Lateral label per row (0 keep, 1 left, 2 right) and the lane the labelled change starts from.

    ``paper``: the direction of the first lane change in (t, t+horizon] (within the track).
    ``deo``: Deo & Trivedi's rule: with lanes at lb = max(t-40, start) and ub = min(t+40, end),
    right if lane(ub) > lane(t) or lane(t) > lane(lb), else left if lane(ub) < lane(t) or
    lane(t) < lane(lb), else keep; its from-lane is lane(t) for a change ahead, lane(lb) for one behind.
    """
    n = len(lane)
    lane64 = lane.astype(np.int64)
    rows = np.arange(n, dtype=np.int64)
    row_end = idx.row_end
    lat = np.zeros(n, dtype=np.int8)
    if rule == "paper":
        changes = _change_rows(lane, idx)
        from_lane = lane64.copy()
        if len(changes) == 0:
            return lat, from_lane
        nxt = np.searchsorted(changes, rows, side="right")  # first change row > t
        has = nxt < len(changes)
        ev = changes[np.minimum(nxt, len(changes) - 1)]
        has &= ev <= np.minimum(rows + horizon, row_end)
        d = lane64[ev] - lane64[ev - 1]
        lat[has & (d < 0)] = LAT_LEFT
        lat[has & (d > 0)] = LAT_RIGHT
        from_lane = np.where(has, lane64[ev - 1], lane64)
        return lat, from_lane
    if rule == "deo":
        lb = lane64[np.maximum(rows - DEO_WINDOW, idx.row_start)]
        ub = lane64[np.minimum(rows + DEO_WINDOW, row_end)]
        right = (ub > lane64) | (lane64 > lb)
        left = ~right & ((ub < lane64) | (lane64 < lb))
        lat[right] = LAT_RIGHT
        lat[left] = LAT_LEFT
        from_lane = np.where(ub < lane64, lane64, lb)
        return lat, from_lane
    raise ValueError(f"unknown lat_label {rule!r}; valid: paper, deo")


def longitudinal_labels(speed: np.ndarray, idx: TrackIndex, threshold: float = 0.2,
                        horizon: int = FUT_FRAMES, rate_hz: float = RAW_RATE_HZ) -> tuple[np.ndarray, np.ndarray]:
    """The *speed* rule: longitudinal label per row (0 constant, 1 slowing, 2 speeding) and the mean
    future acceleration (m/s²) from a difference of smoothed speeds (for inputs without a usable
    acceleration column; ``acceleration_labels`` is the paper's rule).

    Mean acceleration over the available horizon h = min(horizon, frames to the track end) is the
    speed difference over h frames divided by h/rate: exactly the mean of a ∂v/∂t. To damp the noise of
    NGSIM's v_Vel the speed at each end is a mean over w = min(5, h) frames (t−w+1…t and t+h−w+1…t+h),
    the same w at both ends so a constant acceleration is recovered exactly. Rows with no future get
    0 (constant).
    """
    n = len(speed)
    rows = np.arange(n, dtype=np.int64)
    csum = np.concatenate(([0.0], np.cumsum(speed, dtype=np.float64)))

    def window_mean(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:  # mean of speed[lo..hi], inclusive
        return (csum[hi + 1] - csum[lo]) / (hi - lo + 1)

    end = np.minimum(rows + horizon, idx.row_end)
    h = end - rows
    w = np.clip(np.minimum(h, rows - idx.row_start + 1), 1, SPEED_AVG_FRAMES)  # same length at both ends
    v0 = window_mean(np.maximum(rows - w + 1, idx.row_start), rows)
    v1 = window_mean(np.maximum(end - w + 1, rows), end)
    acc = np.where(h > 0, (v1 - v0) / np.maximum(h, 1) * rate_hz, 0.0)
    return _lon_codes(acc, threshold), acc


def acceleration_labels(accel: np.ndarray, idx: TrackIndex, threshold: float = 0.2,
                        horizon: int = FUT_FRAMES) -> tuple[np.ndarray, np.ndarray]:
    """The paper's rule (and its reference code's): label per row and the mean of the recorded
    acceleration (NGSIM v_Acc, m/s²) over the future rows (t, t+h], h = min(horizon, frames to the
    track end), against ±``threshold``. Rows with no future get 0 (constant)."""
    n = len(accel)
    rows = np.arange(n, dtype=np.int64)
    csum = np.concatenate(([0.0], np.cumsum(accel, dtype=np.float64)))
    end = np.minimum(rows + horizon, idx.row_end)
    h = end - rows
    acc = np.where(h > 0, (csum[end + 1] - csum[rows + 1]) / np.maximum(h, 1), 0.0)
    return _lon_codes(acc, threshold), acc


def _lon_codes(acc: np.ndarray, threshold: float) -> np.ndarray:
    lon = np.full(len(acc), LON_CONSTANT, dtype=np.int8)
    lon[acc > threshold] = LON_SPEEDING
    lon[acc < -threshold] = LON_SLOWING
    return lon


def usable_acceleration(accel: np.ndarray, recording: np.ndarray, n_recordings: int,
                        recorded: Sequence[bool] | None = None) -> np.ndarray:
    """(R,) bool: is recording r's acceleration column usable for the paper's rule?

    Usable = every value finite and at least one value non-zero, and not marked as derived by its
    reader (``recorded[r]`` False: e.g. a Deo-layout file, whose accel is a difference of speeds).
    Where a format has no acceleration the track table holds zeros (a dict without ``accel`` given
    to ``predict``), so an all-zero column means "not recorded" and would label every sample
    *constant*. A recording without rows counts as not usable.
    """
    rec = recording.astype(np.int64)
    size = max(n_recordings, int(rec.max()) + 1 if len(rec) else 0)
    finite = np.bincount(rec, weights=~np.isfinite(accel), minlength=size) == 0
    nonzero = np.bincount(rec, weights=np.isfinite(accel) & (accel != 0), minlength=size) > 0
    usable = finite & nonzero
    if recorded is not None:
        usable[: len(recorded)] &= np.asarray(recorded, dtype=bool)
    return usable


def resolve_lon_rules(rule: str, accel: np.ndarray, recording: np.ndarray, n_recordings: int,
                      recorded: Sequence[bool] | None = None) -> list[str]:
    """The rule used per recording: ``rule`` itself, or for "auto" "acceleration" where the
    recording's acceleration column is usable (``usable_acceleration``), else "speed"."""
    if rule not in LON_RULES:
        raise ValueError(f"unknown lon_rule {rule!r}; valid: {', '.join(LON_RULES)}")
    if rule != "auto":
        return [rule] * n_recordings
    usable = usable_acceleration(accel, recording, n_recordings, recorded)[:n_recordings]
    return ["acceleration" if u else "speed" for u in usable]


def longitudinal_by_rule(rules: list[str], speed: np.ndarray, accel: np.ndarray, recording: np.ndarray,
                         idx: TrackIndex, threshold: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """Label and mean future acceleration per row, each recording by its rule (``resolve_lon_rules``)."""
    by_acc = np.array([r == "acceleration" for r in rules] + [False], dtype=bool)
    use_acc = by_acc[np.minimum(recording.astype(np.int64), len(rules))]
    acc = np.zeros(len(speed))
    if use_acc.any():
        acc = np.where(use_acc, acceleration_labels(accel, idx, threshold)[1], acc)
    if not use_acc.all():
        acc = np.where(use_acc, acc, longitudinal_labels(speed, idx, threshold)[1])
    return _lon_codes(acc, threshold), acc


def evaluation_class(lat: np.ndarray, from_lane: np.ndarray, recording: np.ndarray,
                     recordings: list[RecordingInfo]) -> np.ndarray:
    """0 keep, 1 merge (a left change from an on-ramp/auxiliary lane), 2 left, 3 right."""
    cls = np.full(len(lat), CLS_KEEP, dtype=np.int8)
    cls[lat == LAT_RIGHT] = CLS_RIGHT
    left = lat == LAT_LEFT
    cls[left] = CLS_LEFT
    merge = left & merge_lane_mask(from_lane, recording, recordings)
    cls[merge] = CLS_MERGE
    return cls
