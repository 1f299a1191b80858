"""The lane map, an artefact like an HD map, and the lane context read from it (docs/reference.md §10).

Why: every representation is relative to the ego at t, so a model cannot see where in its lane the
ego is, nor whether there is a lane to change into — the two things a driver's lane change depends on
most. No data set of this field ships lane geometry in the same form (NGSIM has lane ids and x, highD
lane markings, Deo's .mat lane ids only), but all have a lane id per row, so the geometry is estimated
from rows: the centre of lane l in a longitudinal bin of ``BIN_M`` metres is the median lateral
position of the rows in that lane and bin (recorded vehicles drive near lane centres; the few in the
middle of a change shift a median little).

A ``LaneMap`` is made once, before any evaluation, from rows that are never evaluated (a dataset's
training split; for an evaluation-only set a map file of the same road, or a disjoint part of it:
``data/prepare.py``), and a lane counts as present in a bin only with ``MIN_VEHICLES`` distinct
vehicles and ``MIN_ROWS`` rows there, support that one vehicle cannot reach alone. It is stored with
the dataset (``lane_map.npz``) and with every run trained on it, identified by its ``digest``; training,
evaluation and ``predict`` read the same map, and the context of a row at t depends on that row and the
map only, never on any other row.

The map is keyed by road: a location whose coordinates are one fixed frame in every recording (the
NGSIM study areas and the simulated scenes: ``tracks.LOCATION_LANE_ROLES``) shares one map across its
recordings; any other recording is a road of its own (``map_key``).

``LaneMap.context`` gives, per row, its offset from its lane's centre (m, positive to the right; 0
where the map has no centre for its lane and bin), the lanes to its left and to its right (among the
lanes present in its bin, capped at ``MAX_LANES``), and the same for the bins ahead with whether its
own lane goes on (``COLUMNS``). Lane ids follow docs/reference.md §1: lane 1 is the leftmost, ids grow
to the right; y grows in the direction of travel.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from trajpool.data.tracks import LOCATION_LANE_ROLES, RecordingInfo, normalise_location
from trajpool.errors import InputError
from trajpool.io import atomic_path

AHEAD_BINS = 2  # bins along the road ahead whose lanes are described too
COLUMNS = ("offset", "left", "right") + tuple(f"{c}_ahead{k}" for k in range(1, AHEAD_BINS + 1)
                                              for c in ("own", "left", "right"))
CONTEXT_DIM = len(COLUMNS)
MAX_LANES = 2  # lanes beyond the adjacent two do not change what a driver can do next
BIN_M = 50.0  # m, longitudinal bin of the lane-centre estimate
MIN_ROWS = 20  # rows of a lane in a bin for it to count as present there (2 s of one vehicle)
MIN_VEHICLES = 3  # distinct vehicles too: no single vehicle makes a lane
FORMAT = "trajpool-lane-map"
FORMAT_VERSION = 1


def map_key(info: RecordingInfo) -> str:
    """The road a recording drives on: its location where that is one fixed frame across recordings
    (the NGSIM study areas, the simulated scenes), else the recording itself."""
    location = normalise_location(info.location)
    return location if location in LOCATION_LANE_ROLES else f"recording:{info.name}"


def _keys(road: np.ndarray, ybin: np.ndarray, lane: np.ndarray) -> np.ndarray:
    """One int64 per (road, bin, lane), ordered as the tuple (bins and lanes shifted ≥ 0)."""
    road, ybin, lane = road.astype(np.int64), ybin.astype(np.int64), lane.astype(np.int64)
    return (road << 40) | ((ybin + (1 << 23)) << 16) | (lane + (1 << 15))


def _bins(y: np.ndarray, bin_m: float) -> np.ndarray:
    return np.floor(np.asarray(y, dtype=np.float64) / bin_m).astype(np.int64)


def lane_centres(key: np.ndarray, x: np.ndarray, vehicle: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(unique keys sorted, median x of each key, rows of each key, distinct vehicles of each key)."""
    order = np.lexsort((np.asarray(x), key))
    k_sorted, x_sorted = key[order], np.asarray(x, dtype=np.float64)[order]
    starts = np.flatnonzero(np.r_[True, k_sorted[1:] != k_sorted[:-1]]) if len(key) else np.zeros(0, np.int64)
    counts = np.diff(np.r_[starts, len(k_sorted)])
    lo, hi = starts + (counts - 1) // 2, starts + counts // 2  # the median's two middle rows
    uniq = k_sorted[starts]
    if vehicle is None:
        vehicles = np.ones_like(counts)
    else:  # distinct (key, vehicle) pairs per key
        pairs = np.unique(np.stack((key, np.asarray(vehicle, dtype=np.int64)), axis=1), axis=0)
        vehicles = np.diff(np.r_[np.searchsorted(pairs[:, 0], uniq), len(pairs)]) if len(pairs) else counts
    return uniq, 0.5 * (x_sorted[lo] + x_sorted[hi]), counts, vehicles


@dataclass(frozen=True)
class LaneMap:
    """Per (road, y bin, lane): the lane centre (median x, m), its support in rows and distinct
    vehicles; ``present`` lanes have ``min_vehicles`` and ``min_rows`` of it. ``source`` says which
    rows it was made from."""

    roads: tuple[str, ...]  # ``map_key`` of each road code
    road: np.ndarray  # (L,) int64 road code of each entry
    ybin: np.ndarray  # (L,) int64
    lane: np.ndarray  # (L,) int64
    centre: np.ndarray  # (L,) float64 m
    rows: np.ndarray  # (L,) int64
    vehicles: np.ndarray  # (L,) int64
    source: str = ""
    bin_m: float = BIN_M
    min_rows: int = MIN_ROWS
    min_vehicles: int = MIN_VEHICLES

    # --- making one -----------------------------------------------------------------------------
    @classmethod
    def from_rows(cls, roads: Sequence[str], road: np.ndarray, lane: np.ndarray, x: np.ndarray, y: np.ndarray,
                  vehicle: np.ndarray, source: str, bin_m: float = BIN_M, min_rows: int = MIN_ROWS,
                  min_vehicles: int = MIN_VEHICLES) -> "LaneMap":
        """The map of the rows given (``road`` (N,) codes into ``roads``; every row is support;
        ``vehicle`` (N,) int64 keys unique across the rows' recordings, e.g. recording << 32 | vehicle)."""
        road = np.asarray(road, dtype=np.int64)
        ybin, lane = _bins(y, bin_m), np.asarray(lane, dtype=np.int64)
        keys, centre, rows, vehicles = lane_centres(_keys(road, ybin, lane), x, vehicle)
        return cls(tuple(roads), *_unpack(keys), centre, rows, vehicles, source, bin_m, min_rows, min_vehicles)

    # --- reading it -----------------------------------------------------------------------------
    @property
    def keys(self) -> np.ndarray:
        return _keys(self.road, self.ybin, self.lane)

    @property
    def present(self) -> np.ndarray:
        """(L,) bool: lanes with the support that no single vehicle reaches."""
        return (self.rows >= self.min_rows) & (self.vehicles >= self.min_vehicles)

    def road_codes(self, road_names: Sequence[str]) -> np.ndarray:
        """The map's code of each road name (−1 for a road the map does not know)."""
        index = {name: i for i, name in enumerate(self.roads)}
        return np.array([index.get(name, -1) for name in road_names], dtype=np.int64)

    def context(self, road: np.ndarray, lane: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(N, CONTEXT_DIM) float32 lane context of rows (``road`` (N,): the map's road codes; module
        docstring). Each row's context depends on that row and the map alone."""
        n = len(x)
        out = np.zeros((n, CONTEXT_DIM), dtype=np.float32)
        if n == 0:
            return out
        road, lane = np.asarray(road, dtype=np.int64), np.asarray(lane, dtype=np.int64)
        if (road < 0).any():
            raise ValueError("lane context of a road the map does not know")
        ybin = _bins(y, self.bin_m)
        row_key = _keys(road, ybin, lane)
        keys = self.keys
        if len(keys):
            pos = np.minimum(np.searchsorted(keys, row_key), len(keys) - 1)
            known = keys[pos] == row_key
            out[:, 0] = np.where(known, np.asarray(x, dtype=np.float64) - self.centre[pos], 0.0)
        present = keys[self.present]
        left, right, own, _ = _lanes_in_bin(present, road, ybin, lane, row_key)
        out[:, 1], out[:, 2] = np.minimum(left, MAX_LANES), np.minimum(right, MAX_LANES)
        for k in range(1, AHEAD_BINS + 1):
            l_k, r_k, own_k, n_k = _lanes_in_bin(present, road, ybin + k, lane)
            beyond = n_k == 0  # past the mapped section: the road is taken to go on as it is
            col = 3 * k
            out[:, col] = np.where(beyond, own, own_k)
            out[:, col + 1] = np.minimum(np.where(beyond, left, l_k), MAX_LANES)
            out[:, col + 2] = np.minimum(np.where(beyond, right, r_k), MAX_LANES)
        return out

    def summary(self) -> dict[str, Any]:
        """Per road: the bins mapped, the lanes present and their centres' range (``trajpool map``)."""
        out: dict[str, Any] = {"digest": self.digest, "source": self.source, "bin_m": self.bin_m,
                               "min_rows": self.min_rows, "min_vehicles": self.min_vehicles, "roads": {}}
        present = self.present
        for code, name in enumerate(self.roads):
            sel = (self.road == code) & present
            lanes = {int(lane): [float(self.centre[sel & (self.lane == lane)].min()),
                                 float(self.centre[sel & (self.lane == lane)].max())]
                     for lane in np.unique(self.lane[sel])}
            out["roads"][name] = {"bins": int(len(np.unique(self.ybin[sel]))),
                                  "y_m": [float(self.ybin[sel].min() * self.bin_m),
                                          float((self.ybin[sel].max() + 1) * self.bin_m)] if sel.any() else None,
                                  "lanes": lanes, "entries": int(sel.sum()),
                                  "entries_below_support": int(((self.road == code) & ~present).sum())}
        return out

    # --- on disk --------------------------------------------------------------------------------
    def _arrays(self) -> dict[str, np.ndarray]:
        return {"road": self.road, "ybin": self.ybin, "lane": self.lane, "centre": self.centre, "rows": self.rows,
                "vehicles": self.vehicles}

    def _meta(self) -> dict[str, Any]:
        return {"format": FORMAT, "format_version": FORMAT_VERSION, "roads": list(self.roads), "source": self.source,
                "bin_m": self.bin_m, "min_rows": self.min_rows, "min_vehicles": self.min_vehicles}

    @property
    def digest(self) -> str:
        """sha256 of what the context depends on (the arrays and the settings, not ``source``)."""
        h = hashlib.sha256()
        meta = {k: v for k, v in self._meta().items() if k != "source"}
        h.update(json.dumps(meta, sort_keys=True).encode())
        for name, a in self._arrays().items():
            h.update(name.encode())
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()[:16]

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        np.savez(buf, meta=np.array(json.dumps(self._meta())), **self._arrays())  # type: ignore[arg-type]
        return buf.getvalue()

    def save(self, path: str | Path) -> Path:
        """Write the map (``.npz``) atomically."""
        path = Path(path)
        with atomic_path(path) as tmp:
            tmp.write_bytes(self.to_bytes())
        return path

    @classmethod
    def load(cls, path: str | Path) -> "LaneMap":
        """A map written by ``save``; ``InputError`` naming the file for anything else."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                arrays = {k: np.asarray(z[k]) for k in ("road", "ybin", "lane", "centre", "rows", "vehicles")}
        except (OSError, ValueError, KeyError) as exc:
            raise InputError(path, f"not a trajpool lane map ({exc}); make one with `trajpool map`") from None
        if meta.get("format") != FORMAT or int(meta.get("format_version", 0)) > FORMAT_VERSION:
            raise InputError(path, f"not a trajpool lane map of format ≤ {FORMAT_VERSION} (format "
                                   f"{meta.get('format')!r} {meta.get('format_version')!r})")
        return cls(tuple(meta["roads"]), arrays["road"].astype(np.int64), arrays["ybin"].astype(np.int64),
                   arrays["lane"].astype(np.int64), arrays["centre"].astype(np.float64),
                   arrays["rows"].astype(np.int64), arrays["vehicles"].astype(np.int64), str(meta.get("source", "")),
                   float(meta["bin_m"]), int(meta["min_rows"]), int(meta["min_vehicles"]))

    def merged(self, other: "LaneMap") -> "LaneMap":
        """This map with the roads of ``other`` that it lacks (a road both have keeps this map's entries)."""
        if (other.bin_m, other.min_rows, other.min_vehicles) != (self.bin_m, self.min_rows, self.min_vehicles):
            raise ValueError("lane maps of other settings cannot be merged")
        new = [r for r in other.roads if r not in self.roads]
        roads = self.roads + tuple(new)
        take = np.isin(other.road, [other.roads.index(r) for r in new])
        remap = np.array([roads.index(r) for r in other.roads], dtype=np.int64)
        parts = [np.concatenate((getattr(self, f), getattr(other, f)[take] if f != "road" else remap[other.road[take]]))
                 for f in ("road", "ybin", "lane", "centre", "rows", "vehicles")]
        order = np.argsort(_keys(parts[0], parts[1], parts[2]), kind="stable")
        road, ybin, lane, centre, rows, vehicles = (p[order] for p in parts)
        return LaneMap(roads, road, ybin, lane, centre, rows, vehicles, f"{self.source}; {other.source}",
                       self.bin_m, self.min_rows, self.min_vehicles)


def map_from_tables(table: Any, source: str) -> LaneMap:
    """The map of every row of a cleaned track table (``trajpool map --tracks``): its caller vouches that
    none of them is evaluated."""
    roads = list(dict.fromkeys(map_key(r) for r in table.recordings))
    code = np.array([roads.index(map_key(r)) for r in table.recordings] or [0], dtype=np.int64)
    rec = np.asarray(table.recording, dtype=np.int64)
    vehicle = (rec << 32) + (np.asarray(table.vehicle, dtype=np.int64) & 0xFFFFFFFF)
    return LaneMap.from_rows(roads, code[rec], table.lane, table.x, table.y, vehicle, source)


def _unpack(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(road, ybin, lane) of sorted ``_keys``."""
    road = keys >> 40
    ybin = ((keys >> 16) & ((1 << 24) - 1)) - (1 << 23)
    lane = (keys & ((1 << 16) - 1)) - (1 << 15)
    return road.astype(np.int64), ybin.astype(np.int64), lane.astype(np.int64)


def _lanes_in_bin(present: np.ndarray, road: np.ndarray, ybin: np.ndarray, lane: np.ndarray,
                  key: np.ndarray | None = None):
    """Per row, among the lanes present in bin ``ybin``: (lanes left of ``lane``, lanes right of it,
    whether ``lane`` itself is present, lanes in the bin). ``key``: the rows' (road, ybin, lane) keys
    when the caller has them."""
    first = np.full_like(lane, -(1 << 15))  # below every lane id: the bin's first key
    lo, hi = np.searchsorted(present, _keys(road, ybin, first)), np.searchsorted(present, _keys(road, ybin + 1, first))
    key = _keys(road, ybin, lane) if key is None else key
    own = np.searchsorted(present, key)  # the first present lane with an id ≥ the row's
    own_present = ((own < len(present)) & (present[np.minimum(own, len(present) - 1)] == key) if len(present)
                   else np.zeros(len(key), dtype=bool))
    return own - lo, hi - own - own_present, own_present, hi - lo
