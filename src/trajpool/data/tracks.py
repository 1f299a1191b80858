"""The one track table every reader returns (docs/reference.md §2): one row per vehicle per frame, SI units.

Readers return a ``TrackTable`` and never build samples. ``clean`` (in ``data/cleaning.py``) makes
frames consecutive per track and reports what it fixed; ``data/build.py`` builds samples from it.
Each recording's ``SourceFrame`` (in ``RecordingInfo.extra``) records how its reader's rows map back
to the source's coordinates, units and frame numbers (predictions are given there).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np
import numpy.typing as npt

from trajpool.constants import FT, RAW_RATE_HZ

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


TRAJPOOL_AXES = "x lateral (right of travel), y longitudinal (direction of travel)"
LENGTH_UNITS: dict[str, float] = {"m": 1.0, "ft": 1.0 / FT}  # source units per metre


@dataclass(frozen=True)
class SourceFrame:
    """How a recording's rows map back to its source's coordinates, units and frame numbers.

    The readers turn every source into trajpool's frame (docs/reference.md §1) and record this inverse
    (``RecordingInfo.extra["source_frame"]``) so predictions can be given where the user's data live:
    source (X, Y) = ``scale`` · R · (x, y) + ``offset`` (R a rotation or flip with entries 0/±1, the
    offset in source units), source frame = ``frame_step`` · frame + ``frame_offset``. A covariance
    maps as (scale · R) Σ (scale · R)ᵀ. The rows themselves are never changed by it.
    """

    units: str = "m"  # the source's length unit: "m" or "ft"
    rotation: tuple[tuple[float, float], tuple[float, float]] = ((1.0, 0.0), (0.0, 1.0))
    offset: tuple[float, float] = (0.0, 0.0)  # source units
    frame_step: float = 1.0  # source frames per 10 Hz frame (2.5 for highD's 25 Hz)
    frame_offset: float = 0.0
    names: tuple[str, str, str] = ("x", "y", "frame")  # the source's names of X, Y and the frame number
    axes: str = TRAJPOOL_AXES
    point: str = "front-bumper centre"

    def __post_init__(self) -> None:
        if self.units not in LENGTH_UNITS:
            raise ValueError(f"source units {self.units!r}: expected one of {', '.join(LENGTH_UNITS)}")

    @property
    def scale(self) -> float:
        return LENGTH_UNITS[self.units]

    @property
    def matrix(self) -> np.ndarray:
        """(2, 2) source units per metre along each trajpool axis: scale · R."""
        return self.scale * np.asarray(self.rotation, dtype=np.float64)

    @property
    def frame_rate(self) -> float:
        """Hz of the source's frame numbers."""
        return RAW_RATE_HZ * self.frame_step

    def positions(self, xy: npt.ArrayLike) -> np.ndarray:
        """(..., 2) trajpool positions (m) → source coordinates."""
        return np.asarray(xy, np.float64) @ self.matrix.T + np.asarray(self.offset)

    def displacements(self, dxy: npt.ArrayLike) -> np.ndarray:
        """(..., 2) trajpool displacements (m) → source axes and units (no offset)."""
        return np.asarray(dxy, np.float64) @ self.matrix.T

    def covariances(self, cov: npt.ArrayLike) -> np.ndarray:
        """(..., 2, 2) trajpool covariances (m²) → source axes and units²."""
        a = self.matrix
        return a @ np.asarray(cov, np.float64) @ a.T

    def frames(self, frame: npt.ArrayLike) -> np.ndarray:
        """10 Hz frames → source frame numbers (float: a 10 Hz frame may fall between two source frames)."""
        return self.frame_step * np.asarray(frame, np.float64) + self.frame_offset

    def on_grid(self, frame: npt.ArrayLike) -> np.ndarray:
        """The latest 10 Hz frame at or before each ``frame`` whose time is a whole source frame (every
        frame for NGSIM; every 2nd for highD's 25 Hz: a prediction at source frame 2.5 k has no number)."""
        q = Fraction(self.frame_step).limit_denominator(1000).denominator
        frame = np.asarray(frame, np.int64)
        return frame - np.mod(frame, q)

    def from_frames(self, source_frame: npt.ArrayLike) -> np.ndarray:
        """Source frame numbers → the latest 10 Hz frame on the grid (``on_grid``) at or before each."""
        k = np.floor((np.asarray(source_frame, np.float64) - self.frame_offset) / self.frame_step + 1e-9)
        return self.on_grid(k.astype(np.int64))

    def to_json(self) -> dict[str, Any]:
        return {"units": self.units, "rotation": [list(r) for r in self.rotation], "offset": list(self.offset),
                "frame_step": self.frame_step, "frame_offset": self.frame_offset, "names": list(self.names),
                "axes": self.axes, "point": self.point}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "SourceFrame":
        rot, names = d.get("rotation", ((1.0, 0.0), (0.0, 1.0))), d.get("names", ("x", "y", "frame"))
        return cls(units=d.get("units", "m"), rotation=(_pair(rot[0]), _pair(rot[1])),
                   offset=_pair(d.get("offset", (0.0, 0.0))), frame_step=float(d.get("frame_step", 1.0)),
                   frame_offset=float(d.get("frame_offset", 0.0)), names=(str(names[0]), str(names[1]), str(names[2])),
                   axes=str(d.get("axes", TRAJPOOL_AXES)), point=str(d.get("point", "front-bumper centre")))


def _pair(v: Any) -> tuple[float, float]:
    return float(v[0]), float(v[1])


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

    def source_frame(self) -> SourceFrame:
        """The map back to the source's coordinates, units and frames its reader recorded (trajpool's own
        frame where none was: an older dataset's recordings)."""
        d = self.extra.get("source_frame")
        return SourceFrame.from_json(d) if isinstance(d, dict) else SourceFrame()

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
