"""The one track table every reader returns (docs/reference.md §2): one row per vehicle per frame, SI units.

Readers return a ``TrackTable`` and never build samples. ``clean`` (in ``data/cleaning.py``) makes
frames consecutive per track and reports what it fixed; ``data/build.py`` builds samples from it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

# Lane roles of the two NGSIM freeways (docs/reference.md §2). Lane 1 is the median (leftmost) lane.
US101_LANE_ROLES: dict[int, str] = {1: "mainline", 2: "mainline", 3: "mainline", 4: "mainline",
                                    5: "mainline", 6: "auxiliary", 7: "onramp", 8: "offramp"}
I80_LANE_ROLES: dict[int, str] = {1: "hov", 2: "mainline", 3: "mainline", 4: "mainline",
                                  5: "mainline", 6: "mainline", 7: "onramp"}
LOCATION_LANE_ROLES: dict[str, dict[int, str]] = {"us101": US101_LANE_ROLES, "i80": I80_LANE_ROLES}

# Roles from which a left lane change counts as a *merge* (docs/reference.md §3).
MERGE_FROM_ROLES = ("onramp", "auxiliary")

COLUMNS: dict[str, type] = {
    "recording": np.int32,  # index into TrackTable.recordings
    "vehicle": np.int64,  # vehicle id as in the source
    "frame": np.int64,  # frame number at the recording's native rate
    "x": np.float64,  # lateral position, m (grows to the right of travel, away from the median)
    "y": np.float64,  # longitudinal position, m (direction of travel)
    "speed": np.float64,  # m/s
    "accel": np.float64,  # m/s²
    "lane": np.int16,  # lane id, 1 = median lane
    "length": np.float64,  # vehicle length, m
    "width": np.float64,  # vehicle width, m
    "vclass": np.int8,  # 1 motorcycle, 2 auto, 3 truck
}


def normalise_location(name: str | None) -> str | None:
    """'US-101', 'us101', 'us_101' → 'us101'; 'I-80' → 'i80'; anything else lower-cased as is."""
    if name is None:
        return None
    key = "".join(ch for ch in name.lower() if ch.isalnum())
    return key or None


def lane_roles_for(location: str | None) -> dict[int, str] | None:
    return LOCATION_LANE_ROLES.get(normalise_location(location) or "")


@dataclass
class RecordingInfo:
    """Per-recording metadata. ``lane_roles`` is None when the location is unknown (no merge class)."""

    name: str  # e.g. "us101-0750-0805"
    source: str  # the raw file it came from
    location: str | None = None  # "us101", "i80", … (normalised), None if unknown
    lane_roles: dict[int, str] | None = None  # lane id → one of constants.LANE_ROLES
    frame_rate: float = 10.0  # Hz of the frames in the table (after any resampling)
    extra: dict[str, Any] = field(default_factory=dict)  # source-specific facts (sidecar, resampling, …)

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "source": self.source, "location": self.location,
                "lane_roles": None if self.lane_roles is None else {str(k): v for k, v in self.lane_roles.items()},
                "frame_rate": self.frame_rate, "extra": self.extra}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "RecordingInfo":
        roles = d.get("lane_roles")
        return cls(name=d["name"], source=d["source"], location=d.get("location"),
                   lane_roles=None if roles is None else {int(k): v for k, v in roles.items()},
                   frame_rate=float(d.get("frame_rate", 10.0)), extra=dict(d.get("extra", {})))


@dataclass
class TrackTable:
    """Columns of equal length (see ``COLUMNS``), sorted by (recording, vehicle, frame)."""

    recording: np.ndarray
    vehicle: np.ndarray
    frame: np.ndarray
    x: np.ndarray
    y: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    lane: np.ndarray
    length: np.ndarray
    width: np.ndarray
    vclass: np.ndarray
    recordings: list[RecordingInfo] = field(default_factory=list)

    def __post_init__(self) -> None:
        n = len(self.frame)
        for name, dtype in COLUMNS.items():
            col = np.asarray(getattr(self, name))
            if col.shape != (n,):
                raise ValueError(f"track table column {name} has shape {col.shape}, expected ({n},)")
            setattr(self, name, col.astype(dtype, copy=False))

    def __len__(self) -> int:
        return len(self.frame)

    @classmethod
    def from_columns(cls, columns: dict[str, np.ndarray], recordings: list[RecordingInfo]) -> "TrackTable":
        missing = [c for c in COLUMNS if c not in columns]
        if missing:
            raise ValueError(f"track table is missing column(s) {missing}")
        return cls(**{c: columns[c] for c in COLUMNS}, recordings=recordings)

    def columns(self) -> dict[str, np.ndarray]:
        return {c: getattr(self, c) for c in COLUMNS}

    def take(self, index: np.ndarray) -> "TrackTable":
        """Rows ``index`` (an int array or bool mask), same recordings."""
        return TrackTable(**{c: getattr(self, c)[index] for c in COLUMNS}, recordings=self.recordings)

    def sort(self) -> "TrackTable":
        order = np.lexsort((self.frame, self.vehicle, self.recording))
        return self.take(order)

    @staticmethod
    def concat(tables: list["TrackTable"]) -> "TrackTable":
        """Concatenate tables, renumbering recordings so each keeps its own metadata."""
        recordings: list[RecordingInfo] = []
        cols: dict[str, list[np.ndarray]] = {c: [] for c in COLUMNS}
        for t in tables:
            for c in COLUMNS:
                v = getattr(t, c)
                cols[c].append(v + len(recordings) if c == "recording" else v)
            recordings.extend(t.recordings)
        return TrackTable(**{c: np.concatenate(v) if v else np.zeros(0, COLUMNS[c]) for c, v in cols.items()},
                          recordings=recordings)
