"""Realism summary of a recording (simulated or real NGSIM): is the traffic NGSIM-like?

Per recording: mean speed per minute, lane changes and merges per lane (counted with the same
labeller the dataset uses, ``trajpool.data.labels.lane_changes``), lane occupancy, and percentiles
of speed, longitudinal acceleration and lateral speed. All SI (m, m/s, m/s²) plus mph for speeds.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trajpool.data.labels import lane_changes, track_index
from trajpool.data.tracks import MERGE_FROM_ROLES, TrackTable
from trajpool.sim.scenes import MPH

PERCENTILES = (1, 5, 25, 50, 75, 95, 99)


def _pct(values: np.ndarray) -> dict[str, float]:
    if len(values) == 0:
        return {}
    q = np.percentile(values, PERCENTILES)
    return {f"p{p}": round(float(v), 3) for p, v in zip(PERCENTILES, q)}


def lateral_speed(table: TrackTable) -> np.ndarray:
    """Lateral speed (m/s) between consecutive frames of each track, (N - tracks,)."""
    idx = track_index(table.recording, table.vehicle, table.frame)
    if len(table) < 2:
        return np.zeros(0)
    same = idx.track[1:] == idx.track[:-1]
    rate = np.array([r.frame_rate for r in table.recordings] or [10.0])[table.recording[1:]]
    return ((table.x[1:] - table.x[:-1]) * rate)[same]


def summarise_recording(table: TrackTable, r: int) -> dict[str, Any]:
    """The realism summary of recording ``r`` of ``table`` (a JSON-ready dict)."""
    t = table.take(table.recording == r)
    info = table.recordings[r]
    rate = info.frame_rate
    roles = info.lane_roles or {}
    minute = ((t.frame - t.frame.min()) // int(round(60 * rate))).astype(np.int64) if len(t) else t.frame
    n_min = int(minute.max()) + 1 if len(t) else 0
    speed_sum = np.bincount(minute, weights=t.speed, minlength=n_min)
    rows_per_min = np.bincount(minute, minlength=n_min)
    per_minute = (speed_sum / np.maximum(rows_per_min, 1)).round(3)
    duration_min = (t.frame.max() - t.frame.min() + 1) / rate / 60.0 if len(t) else 0.0

    ev = lane_changes(t)
    lanes = sorted(set(np.unique(t.lane).tolist()) | set(roles))
    merge_from = np.isin(ev["from_lane"], [k for k, v in roles.items() if v in MERGE_FROM_ROLES])
    left, right = ev["direction"] < 0, ev["direction"] > 0
    per_lane = {}
    occupancy = np.bincount(t.lane.astype(np.int64), minlength=max(lanes, default=0) + 1)
    for k in lanes:
        frm = ev["from_lane"] == k
        per_lane[str(k)] = {"role": roles.get(k), "row_share": round(float(occupancy[k] / max(len(t), 1)), 4),
                            "left_from": int((frm & left).sum()), "right_from": int((frm & right).sum()),
                            "merges_from": int((frm & left & merge_from).sum())}
    n_left, n_right, n_merge = int(left.sum()), int(right.sum()), int((left & merge_from).sum())
    per15 = 15.0 / duration_min if duration_min > 0 else float("nan")
    vlat = lateral_speed(t)
    return {
        "recording": info.name, "location": info.location, "duration_min": round(float(duration_min), 2),
        "vehicles": int(len(np.unique(t.vehicle))), "rows": int(len(t)),
        "mean_speed_mps": round(float(t.speed.mean()), 3) if len(t) else None,
        "mean_speed_mph": round(float(t.speed.mean() / MPH), 2) if len(t) else None,
        "speed_per_minute_mps": per_minute.tolist(),
        "speed_per_minute_mph": (per_minute / MPH).round(2).tolist(),
        "lane_changes": {"left": n_left, "right": n_right, "merges": n_merge,
                         "total_per_15min": round(float((n_left + n_right) * per15), 1)},
        "lanes": per_lane,
        "speed_mps": _pct(t.speed),
        "accel_mps2": _pct(t.accel),
        "lateral_speed_abs_mps": _pct(np.abs(vlat)),
    }


def summarise(table: TrackTable) -> list[dict[str, Any]]:
    """One summary per recording of ``table``."""
    return [summarise_recording(table, r) for r in range(len(table.recordings))]


def format_summary(s: dict[str, Any]) -> str:
    """A human-readable block for one recording's summary."""
    lc = s["lane_changes"]
    lines = [
        f"{s['recording']} ({s['location'] or 'unknown location'}): {s['duration_min']} min, "
        f"{s['vehicles']} vehicles, {s['rows']} rows",
        f"  mean speed {s['mean_speed_mph']} mph ({s['mean_speed_mps']} m/s); per minute (mph): "
        + " ".join(f"{v:.1f}" for v in s["speed_per_minute_mph"]),
        f"  lane changes: {lc['left']} left, {lc['right']} right, {lc['merges']} merges "
        f"({lc['total_per_15min']} per 15 min)",
        "  lane  role       rows%   left  right  merges",
    ]
    for k, v in s["lanes"].items():
        lines.append(f"  {k:>4}  {str(v['role'] or '-'):<9} {100 * v['row_share']:6.1f} {v['left_from']:6d} "
                     f"{v['right_from']:6d} {v['merges_from']:7d}")
    for key, label in (("speed_mps", "speed m/s"), ("accel_mps2", "accel m/s2"),
                       ("lateral_speed_abs_mps", "|lateral speed| m/s")):
        lines.append(f"  {label:<20}" + " ".join(f"{p}={v:g}" for p, v in s[key].items()))
    return "\n".join(lines)
