"""The on-disk dataset: cleaned tracks stored once, small per-sample records, CSR neighbours.

``prepare`` = read_tracks → clean → tracks / labels / neighbours / splits → ``.npy`` arrays and
``meta.json`` in a temporary folder, renamed at the end (a failed run leaves nothing half-written and
never replaces a good dataset). ``open_dataset`` memory-maps the arrays. ``Dataset.from_tracks``
builds the same in memory (for prediction on a track file).

Layout of a dataset folder (every array one ``.npy``, no pickles)::

    meta.json                 format, version, versions (``versions.DATA_VERSIONS``), config, options
                              (format, location, strict of ``prepare``), inputs, recordings, lon_rule,
                              cleaning report, counts (``Dataset.summary``)
    tracks/<column>.npy       per cleaned row (N,): recording vehicle frame x y speed accel lane
                              length width vclass (SI, float32 for speed…width) + heading (rad) + track
    track_index/{start,length}.npy   per track (T,): first row, row count (frames consecutive)
    samples/<name>.npy        per sample (S,) — every row with 3 s of history in its track and at
                              least one future point (2 frames): row (of t), lat lon cls split (int8), fut_frames,
                              lon_accel (m/s²), nbr_grid_end, nbr_dist_start; nbr_offsets (S+1,)
    neighbours/{row,cell,dist}.npy   CSR entries (see ``neighbours.py``)
    lane_changes/<key>.npy    the lane-change events of ``labels.lane_changes``
"""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import math
import os
import shlex
import time
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Iterable, Literal, Sequence

import numpy as np

from trajpool import __version__
from trajpool.constants import CLASS_NAMES, D_LAT, D_LON, DOWNSAMPLE, FUT_FRAMES, HIST_FRAMES, LAT_NAMES, RAW_RATE_HZ
from trajpool.data import labels as lab
from trajpool.data.lanes import lane_context
from trajpool.data.neighbours import find_neighbours
from trajpool.data.speeds import resolve_speed_sources, row_speeds, speed_jitter
from trajpool.data.splits import SPLIT_NAMES, assign_splits, split_code
from trajpool.data.tracks import RecordingInfo, TrackTable
from trajpool.errors import InputError, TrajpoolError
from trajpool.io import atomic_dir
from trajpool.progress import Progress
from trajpool.versions import DATA_VERSIONS, describe_stale, stale_keys

log = logging.getLogger(__name__)

FORMAT = "trajpool-dataset"
FORMAT_VERSION = 1
GROUPS = ("tracks", "track_index", "samples", "neighbours", "lane_changes")
_TRACK_DTYPES = {"recording": np.int32, "vehicle": np.int64, "frame": np.int64, "x": np.float64,
                 "y": np.float64, "speed": np.float32, "accel": np.float32, "lane": np.int16,
                 "length": np.float32, "width": np.float32, "vclass": np.int8}


SplitMethod = Literal["vehicle", "random_vehicle", "random_sample", "highd", "test"]  # data/splits.py's SPLITS


@dataclass(frozen=True)
class PrepareConfig:
    """How samples are made from a track table (SPEC §3). Distances in metres."""

    lat_label: Literal["paper", "deo"] = "paper"  # first change in (t, t+5 s] | Deo's ±4 s rule
    lon_threshold: float = 0.2  # m/s², |mean future acceleration| above it → speeding / slowing
    # "acceleration": mean recorded accel over (t, t+5 s] (the paper's rule); "speed": difference of
    # smoothed speeds; "auto": acceleration for each recording whose accel column is usable, else speed
    lon_rule: Literal["auto", "acceleration", "speed"] = "auto"
    d_lat: float = D_LAT  # m, distance neighbourhood |Δx| (1.5 lane widths of 12 ft)
    d_lon: float = D_LON  # m, distance neighbourhood |Δy| (90 ft, the grid's half-length)
    split: SplitMethod = "vehicle"  # highd: PiP's; test: all
    split_seed: int = 0
    heading_window: int = 10  # frames back: the heading at t is the direction of the displacement t−10 → t
    heading_min_speed: float = 0.5  # m/s; slower than this the heading is held from the last moving frame
    max_gap: int = 3  # frames; cleaning interpolates gaps up to this, longer ones split the track
    # "recorded": the speed column as read; "positions": a causal fit of the positions (data/speeds.py);
    # "auto": positions for each recording whose recorded speed jitters like differenced noise
    speed_source: Literal["auto", "recorded", "positions"] = "auto"

    @classmethod
    def from_json(cls, d: dict[str, Any] | None) -> "PrepareConfig":
        """The config recorded in a dataset's ``meta.json``, also by older versions: the centred
        ``heading_half_window`` k (heading versions < 2) becomes ``heading_window`` = 2k (the same
        10-frame span by default); keys this version does not know are ignored (logged)."""
        d = dict(d or {})
        if "heading_half_window" in d:
            k = d.pop("heading_half_window")
            d.setdefault("heading_window", 2 * int(k))
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            log.info("dataset config: ignoring unknown key(s) %s (written by another trajpool version)",
                     ", ".join(unknown))
        return cls(**{k: v for k, v in d.items() if k in names})

    def overrides(self) -> list[str]:
        """``key=value`` for each field that differs from the default (what ``prepare`` needs to make it again)."""
        default = PrepareConfig()
        return [f"{f.name}={getattr(self, f.name)}" for f in dataclasses.fields(self)
                if getattr(self, f.name) != getattr(default, f.name)]


def causal_heading(x: np.ndarray, y: np.ndarray, idx: lab.TrackIndex, window: int = 10,
                   min_speed: float = 0.5, rate_hz: float = RAW_RATE_HZ) -> np.ndarray:
    """Heading (N,) float32 rad in the axes of φ (atan2(Δy, Δx); π/2 = straight along +y), from
    frames ≤ t only (SPEC §4: it is an input of Polar and Polar-Vr at t).

    The direction of the displacement from frame t−``window`` to t (clipped at the track start, so
    the first rows use a shorter span), a backward difference that averages out NGSIM's position
    noise over 1 s like the old centred ±5-frame window did. Where that displacement is below
    ``min_speed`` × its span the vehicle stands still (or the row is its track's first): the heading
    is held from its last moving row, and before its first moving row it is π/2 (straight along +y,
    the direction of travel in trajpool's axes). Nothing after t is looked at, so a vehicle that
    stands at t keeps its last heading whatever it does next.
    """
    n = len(x)
    rows = np.arange(n, dtype=np.int64)
    start = idx.row_start
    a = np.maximum(rows - window, start)
    dx, dy = x - x[a], y - y[a]
    span = (rows - a) / rate_hz
    moving = (rows > a) & (np.hypot(dx, dy) > min_speed * span)
    raw = np.arctan2(dy, dx)
    last = np.maximum.accumulate(np.where(moving, rows, -1)) if n else rows
    heading = np.where(last >= start, raw[np.maximum(last, 0)], math.pi / 2)
    return heading.astype(np.float32)


def centred_heading(x: np.ndarray, y: np.ndarray, idx: lab.TrackIndex, window: int = 10,
                    min_speed: float = 0.5, rate_hz: float = RAW_RATE_HZ) -> np.ndarray:
    """The LEAKY rule of heading version 1, kept only to test and measure its leak (never used to
    prepare): the displacement t − window/2 → t + window/2, and a vehicle standing at its track start
    takes the heading of its first moving frame — both look ahead."""
    half = window // 2
    n = len(x)
    rows = np.arange(n, dtype=np.int64)
    start, end = idx.row_start, idx.row_end
    a, b = np.maximum(rows - half, start), np.minimum(rows + half, end)
    dx, dy = x[b] - x[a], y[b] - y[a]
    moving = (np.hypot(dx, dy) > min_speed * np.maximum((b - a) / rate_hz, 1e-9)) & (b > a)
    raw = np.arctan2(dy, dx)
    last = np.maximum.accumulate(np.where(moving, rows, -1))
    nxt = np.minimum.accumulate(np.where(moving, rows, n)[::-1])[::-1]
    src = np.where(last >= start, last, np.where(nxt <= end, nxt, -1))
    return np.where(src >= 0, raw[np.maximum(src, 0)], math.pi / 2).astype(np.float32)


def _resolve_samples(table: TrackTable, idx: lab.TrackIndex, samples: Any) -> tuple[np.ndarray, bool]:
    """Rows of t for ``samples`` ("all", "history" or (vehicle, frame) / (recording, vehicle, frame) pairs)."""
    rows = np.arange(len(table), dtype=np.int64)
    has_hist = rows - idx.row_start >= HIST_FRAMES
    if isinstance(samples, str):
        if samples == "all":
            return rows[has_hist & (idx.row_end - rows >= DOWNSAMPLE)], True
        if samples == "history":
            return rows[has_hist], False
        raise ValueError(f"samples must be 'all', 'history' or an array of (vehicle, frame) pairs, got {samples!r}")
    pairs = np.asarray(samples, dtype=np.int64)
    if pairs.ndim != 2 or pairs.shape[1] not in (2, 3):
        raise ValueError(f"samples must have shape (n, 2) (vehicle, frame) or (n, 3) (recording, vehicle, frame), "
                         f"got {pairs.shape}")
    if pairs.shape[1] == 2:
        if len(table.recordings) > 1 or (len(table) and table.recording.max() > 0):
            raise ValueError("the track table has several recordings: give samples as (recording, vehicle, frame)")
        pairs = np.concatenate([np.zeros((len(pairs), 1), np.int64), pairs], axis=1)
    if len(table) == 0:
        raise TrajpoolError("the track table is empty: no samples can be selected")
    vmin, fmin = int(table.vehicle.min()), int(table.frame.min())
    b = int(table.frame.max()) - fmin + 1
    a = (int(table.vehicle.max()) - vmin + 1) * b

    def key(r: np.ndarray, v: np.ndarray, f: np.ndarray) -> np.ndarray:  # one int64 per (rec, veh, frame)
        return r.astype(np.int64) * a + (v.astype(np.int64) - vmin) * b + (f.astype(np.int64) - fmin)

    tkey = key(table.recording, table.vehicle, table.frame)
    order = np.argsort(tkey, kind="stable")
    sk = tkey[order]
    inside = (pairs[:, 1] >= vmin) & (pairs[:, 2] >= fmin) & (pairs[:, 2] < fmin + b) & (pairs[:, 0] >= 0)
    qkey = key(pairs[:, 0], pairs[:, 1], pairs[:, 2])
    pos = np.searchsorted(sk, qkey)
    pos_c = np.minimum(pos, len(sk) - 1)
    found = inside & (sk[pos_c] == qkey)
    if not found.all():
        r, v, f = pairs[np.flatnonzero(~found)[0]]
        raise TrajpoolError(f"sample (recording {r}, vehicle {v}, frame {f}) is not in the track table")
    out = order[pos_c]
    short = ~has_hist[out]
    if short.any():
        r, v, f = pairs[np.flatnonzero(short)[0]]
        raise TrajpoolError(f"sample (recording {r}, vehicle {v}, frame {f}) has less than "
                            f"{HIST_FRAMES / RAW_RATE_HZ:g} s of consecutive history")
    return out.astype(np.int64), False


def _splits(recording: np.ndarray, vehicle: np.ndarray, rows: np.ndarray, n_recordings: int,
            config: PrepareConfig) -> tuple[np.ndarray, bool]:
    """Split codes of the samples at ``rows`` of a table (its per-row recording and vehicle columns)."""
    n_rec = max(n_recordings, int(recording.max()) + 1 if len(recording) else 0)
    max_id = np.full(n_rec, np.iinfo(np.int64).min, dtype=np.int64)
    if len(recording):
        # the largest id of each run of one recording (a sorted table has one run per recording),
        # then per recording: ``np.maximum.at`` over every row was 50 ms on 1.3 M rows
        rec = recording.astype(np.int64, copy=False)
        starts = np.flatnonzero(np.concatenate(([True], rec[1:] != rec[:-1])))
        np.maximum.at(max_id, rec[starts], np.maximum.reduceat(np.asarray(vehicle), starts))
    return assign_splits(recording[rows], vehicle[rows], config.split, config.split_seed, max_vehicle_id=max_id,
                         pool=(recording, vehicle))


def build_arrays(table: TrackTable, config: PrepareConfig | None = None,
                 samples: Any = "all") -> dict[str, dict[str, np.ndarray]]:
    """All dataset arrays of a cleaned, sorted track table, grouped as on disk (see module doc)."""
    config = config or PrepareConfig()
    t0 = time.perf_counter()
    for info in table.recordings:
        if abs(info.frame_rate - RAW_RATE_HZ) > 1e-6:
            raise TrajpoolError(f"recording {info.name} is at {info.frame_rate:g} Hz; samples need {RAW_RATE_HZ:g} Hz "
                                "frames (resample it when reading)")
    if len(table) > 1:
        rec, veh, fr = table.recording, table.vehicle, table.frame
        bad = (rec[1:] < rec[:-1]) | ((rec[1:] == rec[:-1])
                                      & ((veh[1:] < veh[:-1]) | ((veh[1:] == veh[:-1]) & (fr[1:] <= fr[:-1]))))
        if bad.any():
            table = table.sort()
            fr = table.frame
            dup = ((table.recording[1:] == table.recording[:-1]) & (table.vehicle[1:] == table.vehicle[:-1])
                   & (fr[1:] == fr[:-1]))
            if dup.any():
                i = int(np.flatnonzero(dup)[0])
                raise TrajpoolError(f"duplicate row: vehicle {table.vehicle[i]} frame {fr[i]} appears twice "
                                    "(clean the table first)")
    from concurrent.futures import ThreadPoolExecutor

    idx = lab.track_index(table.recording, table.vehicle, table.frame)
    rows, with_future = _resolve_samples(table, idx, samples)
    candidate = np.arange(len(table), dtype=np.int64) - idx.row_start >= HIST_FRAMES
    jitter = speed_jitter(table.speed, idx, table.recording, len(table.recordings))
    speed_sources = resolve_speed_sources(config.speed_source, jitter)
    speed = row_speeds(table.speed, table.y, idx, table.recording, speed_sources)  # the model's input
    # The neighbours take most of the time; their serial steps leave a core idle, so they run in
    # the background while this thread labels (numpy releases the GIL in its array loops).
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="trajpool-build") as pool:
        neighbours = pool.submit(find_neighbours, table.recording, table.frame, table.x, table.y, table.lane,
                                 candidate, rows, config.d_lat, config.d_lon)
        heading = causal_heading(table.x, table.y, idx, config.heading_window, config.heading_min_speed)
        lat_all, from_lane = lab.lateral_labels(table.lane, idx, config.lat_label)
        recorded = [r.extra.get("accel_recorded", True) is not False for r in table.recordings]
        lon_rules = lab.resolve_lon_rules(config.lon_rule, table.accel, table.recording, len(table.recordings),
                                          recorded)
        lon_all, acc_all = lab.longitudinal_by_rule(lon_rules, speed, table.accel, table.recording, idx,
                                                    config.lon_threshold)
        cls_all = lab.evaluation_class(lat_all, from_lane, table.recording, table.recordings)
        del from_lane
        per_sample = {"row": rows, "lat": lat_all[rows], "lon": lon_all[rows], "cls": cls_all[rows]}
        del lat_all, lon_all, cls_all
        per_sample["split"], leaky = _splits(table.recording, table.vehicle, rows, len(table.recordings), config)
        per_sample["fut_frames"] = np.minimum(idx.row_end[rows] - rows, FUT_FRAMES).astype(np.int16)
        per_sample["lon_accel"] = acc_all[rows].astype(np.float32)
        del acc_all
        changes = lab.lane_changes(table, idx)
        tracks = {**{c: getattr(table, c).astype(d, copy=False) for c, d in _TRACK_DTYPES.items()},
                  "speed": speed.astype(np.float32, copy=False), "heading": heading,
                  "track": idx.track.astype(np.int32 if len(idx.start) < 2**31 else np.int64)}
        nb = neighbours.result()
    row_dtype = np.int32 if len(table) < 2**31 else np.int64
    arrays = {
        "tracks": tracks,
        "track_index": {"start": idx.start, "length": idx.length},
        "samples": {**per_sample, "nbr_offsets": nb["offsets"], "nbr_grid_end": nb["grid_end"],
                    "nbr_dist_start": nb["dist_start"]},
        "neighbours": {"row": nb["row"].astype(row_dtype, copy=False), "cell": nb["cell"], "dist": nb["dist"]},
        "lane_changes": changes,
    }
    arrays["_info"] = {"leaky": np.array(leaky), "with_future": np.array(with_future),
                       "lon_rules": np.array(lon_rules, dtype=str), "speed_sources": np.array(speed_sources, dtype=str),
                       "speed_jitter": jitter}
    log.debug("build_arrays: %d rows, %d samples in %.2f s", len(table), len(rows), time.perf_counter() - t0)
    return arrays


class Dataset:
    """A prepared dataset (memory-mapped from disk, or in memory from ``from_tracks``)."""

    def __init__(self, meta: dict[str, Any], arrays: dict[str, dict[str, np.ndarray]], path: Path | None = None):
        self.meta = meta
        self.path = path
        self.tracks: dict[str, np.ndarray] = arrays["tracks"]
        self.track_index: dict[str, np.ndarray] = arrays["track_index"]
        self.samples: dict[str, np.ndarray] = arrays["samples"]
        self.neighbours: dict[str, np.ndarray] = arrays["neighbours"]
        self.lane_change_events: dict[str, np.ndarray] = arrays["lane_changes"]
        self.recordings = [RecordingInfo.from_json(r) for r in meta.get("recordings", [])]
        self.config = PrepareConfig.from_json(meta.get("config"))

    # --- the agreed API -------------------------------------------------------------------------
    @cached_property
    def lane_context(self) -> np.ndarray:
        """(rows, ``lanes.CONTEXT_DIM``) float32: every row's lane context (``data/lanes.py``), computed
        once per dataset (a sort of all rows, about a second per million) and shared by its assemblers."""
        tr = self.tracks
        return lane_context(np.asarray(tr["recording"]), np.asarray(tr["lane"]), np.asarray(tr["x"]),
                            np.asarray(tr["y"]))

    @property
    def num_samples(self) -> int:
        return int(len(self.samples["row"]))

    @property
    def labels(self) -> dict[str, np.ndarray]:
        """Per-sample labels: lat (0 keep,1 left,2 right), lon (0 constant,1 slowing,2 speeding),
        cls (0 keep,1 merge,2 left,3 right), split (0 train,1 val,2 test)."""
        return {k: self.samples[k] for k in ("lat", "lon", "cls", "split")}

    def split_indices(self, split: str, stride: int = 1) -> np.ndarray:
        """Sample indices (int64, ascending) of ``split``; with ``stride`` > 1 only frames t ≡ 0 mod stride."""
        if stride < 1:
            raise ValueError(f"stride must be ≥ 1, got {stride}")
        sel = np.asarray(self.samples["split"]) == split_code(split)
        if stride > 1:
            sel &= np.asarray(self.tracks["frame"])[self.samples["row"]] % stride == 0
        return np.flatnonzero(sel).astype(np.int64)

    @classmethod
    def from_tracks(cls, table: TrackTable, config: PrepareConfig | None = None,
                    samples: Any = "all") -> "Dataset":
        """The dataset of a cleaned track table, in memory.

        ``samples``: "all" (every row with 3 s of history and a future point, i.e. ≥ 2 frames of
        future, as ``prepare``), "history"
        (every row with 3 s of history), or an (n, 2) array of (vehicle, frame) — (n, 3) with the
        recording first when there are several — whose rows need the history but no future.
        """
        config = config or PrepareConfig()
        arrays = build_arrays(table, config, samples)
        info = arrays.pop("_info")
        meta = _meta(config, table.recordings, inputs=[], cleaning=None, leaky=bool(info["leaky"]),
                     lon_rules=info["lon_rules"].tolist(),
                     speed=(info["speed_sources"].tolist(), info["speed_jitter"].tolist()))
        ds = cls(meta, arrays)
        ds.meta["counts"] = ds.summary()
        return ds

    # --- helpers for other stages ---------------------------------------------------------------
    def sample_keys(self, indices: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """(recording, vehicle, frame) of samples ``indices`` (all by default)."""
        rows = self.samples["row"] if indices is None else np.asarray(self.samples["row"])[np.asarray(indices)]
        return {k: np.asarray(self.tracks[k])[rows] for k in ("recording", "vehicle", "frame")}

    def neighbour_range(self, neighbourhood: str) -> tuple[np.ndarray, np.ndarray]:
        """Per sample [lo, hi) into ``self.neighbours`` for "grid" or "distance"."""
        if neighbourhood == "grid":
            return self.samples["nbr_offsets"][:-1], self.samples["nbr_grid_end"]
        if neighbourhood == "distance":
            return self.samples["nbr_dist_start"], self.samples["nbr_offsets"][1:]
        raise ValueError(f"unknown neighbourhood {neighbourhood!r}; valid: grid, distance")

    def to_track_table(self) -> TrackTable:
        """The cleaned rows as a ``TrackTable`` (float64 columns again)."""
        cols = {c: np.asarray(self.tracks[c]) for c in _TRACK_DTYPES}
        return TrackTable.from_columns(cols, self.recordings)

    def summary(self) -> dict[str, Any]:
        """The ``trajpool inspect`` object (counts over all splits; lane changes over cleaned tracks)."""
        s = self.samples
        split = np.bincount(np.asarray(s["split"], dtype=np.int64), minlength=3)
        cls_ = np.bincount(np.asarray(s["cls"], dtype=np.int64), minlength=4)
        lon = np.bincount(np.asarray(s["lon"], dtype=np.int64), minlength=3)
        lat = np.bincount(np.asarray(s["lat"], dtype=np.int64), minlength=3)
        direction = np.asarray(self.lane_change_events["direction"])
        grid_lo, grid_hi = self.neighbour_range("grid")
        dist_lo, dist_hi = self.neighbour_range("distance")
        n = max(self.num_samples, 1)
        return {
            "recordings": len(self.recordings),
            "vehicles": int(len(self.track_index["start"])),
            "rows": int(len(self.tracks["frame"])),
            "samples": {name: int(split[i]) for i, name in enumerate(SPLIT_NAMES)},
            "classes": {name: int(cls_[i]) for i, name in enumerate(CLASS_NAMES)},
            "lon": {"constant": int(lon[0]), "speeding": int(lon[2]), "slowing": int(lon[1])},
            "lane_changes": {"left": int((direction < 0).sum()), "right": int((direction > 0).sum())},
            "lat": {name: int(lat[i]) for i, name in enumerate(LAT_NAMES)},
            "neighbours_per_sample": {"grid": float(np.sum(np.asarray(grid_hi) - grid_lo) / n),
                                      "distance": float(np.sum(np.asarray(dist_hi) - dist_lo) / n)},
            "split_method": self.config.split,
            "leaky": bool(self.meta.get("leaky", False)),
            "unique_vehicles": self._unique_vehicles(),
            "events": self.events(),
            "lon_rule": self.lon_rule(),
            "speed_source": self.speed_source(),
        }

    def _unique_vehicles(self) -> int:
        start = np.asarray(self.track_index["start"])
        if len(start) == 0:
            return 0
        rec = np.asarray(self.tracks["recording"])[start]
        veh = np.asarray(self.tracks["vehicle"])[start]
        return int(len(np.unique(vehicle_keys(rec, veh))))

    def events(self) -> dict[str, dict[str, int]]:
        """Per split, the number of distinct vehicles (recording, vehicle) with at least one sample of
        each lane-change class: {"train"|"val"|"test": {"left", "right", "merge"}} (how many lane
        changes a split can score, which sample counts hide: one change gives up to 50 samples)."""
        s = self.samples
        rows = np.asarray(s["row"])
        cls_ = np.asarray(s["cls"], dtype=np.int64)
        sel = cls_ != lab.CLS_KEEP
        key = vehicle_keys(np.asarray(self.tracks["recording"])[rows[sel]],
                            np.asarray(self.tracks["vehicle"])[rows[sel]])
        group = np.asarray(s["split"], dtype=np.int64)[sel] * 4 + cls_[sel]  # (split, class)
        order = np.lexsort((key, group))
        g, k = group[order], key[order]
        first = np.ones(len(g), dtype=bool)
        first[1:] = (g[1:] != g[:-1]) | (k[1:] != k[:-1])
        counts = np.bincount(g[first], minlength=len(SPLIT_NAMES) * 4).reshape(len(SPLIT_NAMES), 4)
        cols = {"left": lab.CLS_LEFT, "right": lab.CLS_RIGHT, "merge": lab.CLS_MERGE}
        return {name: {c: int(counts[i, code]) for c, code in cols.items()} for i, name in enumerate(SPLIT_NAMES)}

    def lon_rule(self) -> dict[str, Any]:
        """The longitudinal label rule: as configured, as used overall ("acceleration", "speed" or
        "mixed") and per recording. Datasets made before ``lon_rule`` existed used the speed rule."""
        rec = self.meta.get("lon_rule")
        if isinstance(rec, dict):
            return rec
        return _lon_rule_meta(None, ["speed"] * len(self.recordings), self.recordings)

    def speed_source(self) -> dict[str, Any]:
        """Where the speed column came from (``data/speeds.py``): as configured, as used overall
        ("recorded", "positions" or "mixed") and per recording with its jitter (m/s)."""
        rec = self.meta.get("speed_source")
        if isinstance(rec, dict):
            return rec
        return _speed_meta(None, ["recorded"] * len(self.recordings), [float("nan")] * len(self.recordings),
                           self.recordings)

    def stale_versions(self) -> list[str]:
        """Names of ``versions.DATA_VERSIONS`` whose value this dataset did not record (all of them for a
        dataset made before versioning): its labels, headings or layout are not what this code makes."""
        return stale_keys(self.meta.get("versions"), DATA_VERSIONS)

    def changed_inputs(self) -> list[str]:
        """The recorded input files that are gone or differ in size or modification time from when this
        dataset was made: it no longer shows what they hold (e.g. a scene simulated again)."""
        changed = []
        for rec in self.meta.get("inputs", []):
            if not isinstance(rec, dict) or "path" not in rec:
                continue
            path = Path(rec["path"])
            now = _input_record(path) if path.exists() else None
            if now is None or now["size"] != rec.get("size") or now["mtime"] != rec.get("mtime"):
                changed.append(str(path))
        return changed

    def rebuild_command(self) -> str:
        """The one ``trajpool prepare`` command that makes this dataset again with the current code."""
        return rebuild_command(self.meta, self.path)


def vehicle_keys(recording: np.ndarray, vehicle: np.ndarray) -> np.ndarray:
    """One int64 per (recording, vehicle) pair, (recording << 32) + vehicle: the same for a vehicle in
    any subset of samples (evaluations pair and bootstrap by it)."""
    rec = np.asarray(recording).astype(np.int64)
    return (rec << 32) + (np.asarray(vehicle).astype(np.int64) & 0xFFFFFFFF)


def _lon_rule_meta(requested: str | None, rules: Sequence[str], recordings: Sequence[RecordingInfo]) -> dict[str, Any]:
    """meta.json's ``lon_rule``: {"requested", "used", "recordings": [{"name", "rule"}, ...]}."""
    used = sorted(set(rules))
    return {"requested": requested, "used": used[0] if len(used) == 1 else ("mixed" if used else None),
            "recordings": [{"name": r.name, "rule": rule} for r, rule in zip(recordings, rules)]}


def _speed_meta(requested: str | None, sources: Sequence[str], jitter: Sequence[float],
                recordings: Sequence[RecordingInfo]) -> dict[str, Any]:
    """meta.json's ``speed_source``: {"requested", "used", "recordings": [{"name", "source", "jitter"}, ...]}."""
    used = sorted(set(sources))
    return {"requested": requested, "used": used[0] if len(used) == 1 else ("mixed" if used else None),
            "recordings": [{"name": r.name, "source": src, "jitter": round(float(j), 4) if math.isfinite(j) else None}
                           for r, src, j in zip(recordings, sources, jitter)]}


def rebuild_command(meta: dict[str, Any], path: str | Path | None) -> str:
    """``trajpool prepare <inputs> --out <path> [--format F] [--location L] [--strict] [key=value ...]``
    from a dataset's ``meta.json``: its recorded inputs and options, and each config field that
    differs from the default. ``prepare`` replaces an existing dataset folder (atomically)."""
    inputs = [str(i["path"]) for i in meta.get("inputs", []) if isinstance(i, dict) and "path" in i]
    words = ["trajpool", "prepare", *(inputs or ["<INPUT FILES>"]), "--out",
             str(Path(path).absolute()) if path else "<DATASET>"]
    options = meta.get("options") or {}
    for key in ("format", "location"):
        if options.get(key):
            words += [f"--{key}", str(options[key])]
    if options.get("strict"):
        words.append("--strict")
    words += PrepareConfig.from_json(meta.get("config")).overrides()
    return " ".join(shlex.quote(w) if not w.startswith("<") else w for w in words)


def require_current(dataset: Dataset) -> None:
    """Raise ``TrajpoolError`` unless ``dataset`` was made by the current data versions; the message
    says which versions changed and gives the one command that rebuilds it."""
    if not dataset.stale_versions():
        return
    where = dataset.path or "(in memory)"
    raise TrajpoolError(f"dataset {where} was made by other data versions "
                        f"({describe_stale(dataset.meta.get('versions'), DATA_VERSIONS)}): its rows, labels, "
                        f"headings or layout are not what this trajpool makes; rebuild it with: "
                        f"{dataset.rebuild_command()}")


def _jsonable(obj: Any) -> Any:
    if obj is None or isinstance(obj, (str, int, float, bool)):
        return obj
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _jsonable(dataclasses.asdict(obj))
    if hasattr(obj, "to_json"):
        return _jsonable(obj.to_json())
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    return str(obj)


def _meta(config: PrepareConfig, recordings: list[RecordingInfo], inputs: list[dict[str, Any]],
          cleaning: Any, leaky: bool, lon_rules: Sequence[str],
          speed: tuple[Sequence[str], Sequence[float]], options: dict[str, Any] | None = None) -> dict[str, Any]:
    sources, jitter = speed  # per recording (build_arrays' speed_sources and speed_jitter)
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "trajpool_version": __version__,
            "versions": dict(DATA_VERSIONS), "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "config": dataclasses.asdict(config), "options": dict(options or {}), "inputs": inputs,
            "recordings": [r.to_json() for r in recordings],
            "lon_rule": _lon_rule_meta(config.lon_rule, list(lon_rules), recordings),
            "speed_source": _speed_meta(config.speed_source, list(sources), list(jitter), recordings),
            "cleaning": _jsonable(cleaning), "leaky": leaky}


def _input_record(path: Path) -> dict[str, Any]:
    """Path, size (bytes) and modification time of an input file (a folder: its files summed, newest)."""
    def stamp(t: float) -> str:
        return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))

    if path.is_dir():
        files = [f.stat() for f in sorted(path.rglob("*")) if f.is_file()]
        return {"path": str(path.resolve()), "files": len(files), "size": sum(f.st_size for f in files),
                "mtime": stamp(max((f.st_mtime for f in files), default=path.stat().st_mtime))}
    st = path.stat()
    return {"path": str(path.resolve()), "size": st.st_size, "mtime": stamp(st.st_mtime)}


def _merge_reports(reports: list[Any]) -> Any:
    """One cleaning report for several units: counts summed (None when no unit was cleaned)."""
    reports = [r for r in reports if r is not None]
    if not reports:
        return None
    if len(reports) == 1:
        return reports[0]
    total = dataclasses.replace(reports[0], dropped=dict(reports[0].dropped))
    for r in reports[1:]:
        for f in dataclasses.fields(r):
            if f.name == "dropped":
                for k, v in r.dropped.items():
                    total.dropped[k] = total.dropped.get(k, 0) + v
            else:
                setattr(total, f.name, getattr(total, f.name) + getattr(r, f.name))
    return total


_NPY_HEADER = 128  # bytes of a version-1.0 .npy header of a 1-D array (padded to 64)


class _UnitWriter:
    """Appends the arrays of one unit after another to their ``.npy`` files in ``folder``, shifting
    every index that points into an earlier array (rows, tracks, recordings, neighbour entries) by
    what is already written; ``finish`` writes the headers. Memory: one unit's arrays."""

    _ROW_INDEX = {("samples", "row"), ("track_index", "start"), ("neighbours", "row")}
    _ENTRY_INDEX = {("samples", "nbr_offsets"), ("samples", "nbr_grid_end"), ("samples", "nbr_dist_start")}
    _RECORDING_INDEX = {("tracks", "recording"), ("lane_changes", "recording")}

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.rows = self.tracks = self.entries = self.recordings = self.units = 0
        self.dtypes: dict[tuple[str, str], np.dtype] = {}
        self.lengths: dict[tuple[str, str], int] = {}

    def add(self, arrays: dict[str, dict[str, np.ndarray]], n_recordings: int) -> None:
        for group in GROUPS:
            for name, arr in arrays[group].items():
                key = (group, name)
                arr = np.asarray(arr)
                if arr.ndim != 1:
                    raise TrajpoolError(f"{group}/{name}: expected a 1-D array, got shape {arr.shape}")
                if key in self._ROW_INDEX:
                    arr = arr + self.rows
                elif key in self._ENTRY_INDEX:
                    arr = arr + self.entries
                    if name == "nbr_offsets" and self.units:
                        arr = arr[1:]  # the shared boundary is already written
                elif key in self._RECORDING_INDEX:
                    arr = arr + self.recordings
                elif key == ("tracks", "track"):
                    arr = arr + self.tracks
                if key in self.dtypes and arr.dtype != self.dtypes[key]:
                    arr = arr.astype(np.result_type(arr.dtype, self.dtypes[key]))
                    if arr.dtype != self.dtypes[key]:
                        raise TrajpoolError(f"{group}/{name}: {self.dtypes[key]} cannot hold unit {self.units + 1}")
                self.dtypes.setdefault(key, arr.dtype)
                (self.folder / group).mkdir(exist_ok=True)
                path = self.folder / group / f"{name}.npy"
                with open(path, "ab") as f:
                    if f.tell() == 0:
                        f.write(b"\0" * _NPY_HEADER)  # the header is written by ``finish``
                    f.write(np.ascontiguousarray(arr).tobytes())
                self.lengths[key] = self.lengths.get(key, 0) + len(arr)
        self.rows += len(arrays["tracks"]["frame"])
        self.tracks += len(arrays["track_index"]["start"])
        self.entries += len(arrays["neighbours"]["row"])
        self.recordings += n_recordings
        self.units += 1
        if self.rows >= 2**31 and self.dtypes.get(("neighbours", "row")) == np.int32:
            raise TrajpoolError("more than 2^31 rows: prepare the inputs in parts")

    def finish(self) -> dict[str, dict[str, Any]]:
        """Fill in each ``.npy`` header now that the lengths are known; returns meta's ``arrays``."""
        specs: dict[str, dict[str, Any]] = {g: {} for g in GROUPS}
        for (group, name), dtype in self.dtypes.items():
            n = self.lengths[(group, name)]
            header = io.BytesIO()
            np.lib.format.write_array_header_1_0(
                header, {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False, "shape": (n,)})
            if len(header.getvalue()) != _NPY_HEADER:  # never for a 1-D array of a plain dtype
                raise TrajpoolError(f"{group}/{name}: unexpected .npy header size {len(header.getvalue())}")
            with open(self.folder / group / f"{name}.npy", "r+b") as f:
                f.write(header.getvalue())
            specs[group][name] = {"dtype": str(dtype), "shape": [n]}
        return specs


def write_units(units: Iterable[tuple[TrackTable, Any]], out_dir: str | Path, config: PrepareConfig | None = None,
                *, inputs: Sequence[str | Path] = (), options: dict[str, Any] | None = None) -> Path:
    """Write cleaned track tables (with their cleaning reports), one unit after another, as ONE
    dataset at ``out_dir``, atomically. Each unit's samples, labels and neighbours are built on its own
    (no recording spans two units); the splits are assigned at the end over all samples, so the
    result equals ``write_dataset`` of the concatenated table. An existing dataset folder (one with a
    ``meta.json``) or an empty folder at ``out_dir`` is replaced; any other folder is refused.
    ``options``: how ``prepare`` read the inputs (format, location, strict), recorded for the rebuild command."""
    config = config or PrepareConfig()
    out_dir = Path(out_dir)
    if out_dir.exists() and not (out_dir / "meta.json").exists() and any(out_dir.iterdir()):
        raise InputError(out_dir, "exists and is not a trajpool dataset; refusing to replace it")
    recordings: list[RecordingInfo] = []
    reports: list[Any] = []
    lon_rules: list[str] = []
    speed_sources: list[str] = []
    speed_jitters: list[float] = []
    with atomic_dir(out_dir) as tmp:
        writer = _UnitWriter(tmp)
        # the number of units is known only once they are read: a count with its rate, no ETA
        progress, rows_done, samples_done = Progress(None, f"prepare {out_dir.name}", "unit"), 0, 0
        for table, report in units:
            arrays = build_arrays(table, config, "all")
            writer.add(arrays, len(table.recordings))
            lon_rules.extend(arrays["_info"]["lon_rules"].tolist())
            speed_sources.extend(arrays["_info"]["speed_sources"].tolist())
            speed_jitters.extend(arrays["_info"]["speed_jitter"].tolist())
            rows_done, samples_done = rows_done + len(table), samples_done + len(arrays["samples"]["row"])
            del arrays
            recordings.extend(table.recordings)
            reports.append(report)
            del table  # before the next unit is read
            progress.update(1, recordings=len(recordings), rows=f"{rows_done:,}", samples=f"{samples_done:,}")
        progress.close()
        if writer.units == 0:
            raise InputError(out_dir, "no input tables to write")
        specs = writer.finish()
        leaky = _assign_splits_on_disk(tmp, specs, len(recordings), config)
        meta = _meta(config, recordings, [_input_record(Path(p)) for p in inputs], _merge_reports(reports),
                     leaky=leaky, lon_rules=lon_rules, options=options, speed=(speed_sources, speed_jitters))
        meta["arrays"] = specs
        ds = _open_arrays(tmp, meta)
        if ds.num_samples == 0:
            log.warning("no samples: no track has %g s of history and a future point", HIST_FRAMES / RAW_RATE_HZ)
        meta["counts"] = ds.summary()
        n_rows = int(len(ds.tracks["frame"]))
        del ds
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    log.info("wrote %s: %d rows, %d samples", out_dir, n_rows, sum(meta["counts"]["samples"].values()))
    return out_dir


def _assign_splits_on_disk(folder: Path, specs: dict[str, Any], n_recordings: int, config: PrepareConfig) -> bool:
    """Rewrite the split of every sample over the whole dataset (a random split must see all the
    samples, not one unit's); returns whether the split is leaky."""
    ds = _open_arrays(folder, {"arrays": specs})
    split, leaky = _splits(np.asarray(ds.tracks["recording"]), np.asarray(ds.tracks["vehicle"]),
                           np.asarray(ds.samples["row"]), n_recordings, config)
    del ds
    out = np.load(folder / "samples" / "split.npy", mmap_mode="r+", allow_pickle=False)
    out[:] = split
    out.flush()
    del out
    return bool(leaky)


def write_dataset(table: TrackTable, out_dir: str | Path, config: PrepareConfig | None = None, *,
                  cleaning: Any = None, inputs: Sequence[str | Path] = ()) -> Path:
    """Build the arrays of a cleaned table and write them to ``out_dir`` atomically."""
    return write_units([(table, cleaning)], out_dir, config, inputs=inputs)


def prepare(paths: Sequence[str | Path] | str | Path, out_dir: str | Path, *, fmt: str | None = None,
            location: str | None = None, config: PrepareConfig | None = None, strict: bool = False) -> Path:
    """Raw files → cleaned track tables → on-disk dataset at ``out_dir`` (returned).

    Streams: one input unit (a file, or the files a reader reads together) is read, cleaned,
    labelled and written before the next is read, so peak memory is that of the largest unit, not
    of the whole dataset. ``strict``: an impossible value or a conflicting duplicate is an
    InputError (see ``cleaning.clean``) instead of a dropped, counted row."""
    from trajpool.data.cleaning import clean
    from trajpool.data.readers import iter_track_units

    files = [Path(p) for p in ([paths] if isinstance(paths, (str, os.PathLike)) else paths)]
    for p in files:
        if not p.exists():
            raise InputError(p, "file does not exist")
    from trajpool.runtime_checks import check_output_dir, estimated_dataset_bytes

    # an unwritable or full output location fails now, not after reading and labelling everything
    check_output_dir(Path(out_dir).absolute().parent, estimated_dataset_bytes(files))
    max_gap = config.max_gap if config else PrepareConfig().max_gap

    def cleaned(table: TrackTable) -> tuple[TrackTable, Any]:
        for info in table.recordings:
            if info.lane_roles is None:
                log.info("recording %s: location unknown, so no lane roles and no merge class "
                         "(give --location us101 or i80)", info.name)
        return clean(table, max_gap=max_gap, strict=strict)

    # a lazy map: only the unit being written is alive (the raw table is freed once cleaned)
    return write_units(map(cleaned, iter_track_units(files, fmt=fmt, location=location)), out_dir, config,
                       inputs=files, options={"format": fmt, "location": location, "strict": strict})


def open_dataset(path: str | Path) -> Dataset:
    """Open a prepared dataset folder; arrays are memory-mapped (read-only)."""
    path = Path(path)
    meta_path = path / "meta.json"
    if not path.is_dir():
        raise InputError(path, "is not a folder (expected a dataset made by `trajpool prepare`)")
    if not meta_path.exists():
        raise InputError(path, "is not a trajpool dataset (no meta.json)")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(meta_path, f"invalid JSON: {exc.msg}", exc.lineno, exc.colno) from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise InputError(meta_path, f"is not a trajpool dataset (format {found!r})")
    if meta.get("format_version") != FORMAT_VERSION:
        raise InputError(meta_path, f"dataset format version {meta.get('format_version')} is not supported by "
                         f"trajpool {__version__} (expects {FORMAT_VERSION}); prepare it again: "
                         f"{rebuild_command(meta, path)}")
    return _open_arrays(path, meta)


def _open_arrays(path: Path, meta: dict[str, Any]) -> Dataset:
    """The arrays ``meta`` lists, memory-mapped read-only and checked against their shapes."""
    meta_path = path / "meta.json"
    arrays: dict[str, dict[str, np.ndarray]] = {}
    for group, specs in meta.get("arrays", {}).items():
        arrays[group] = {}
        for name, spec in specs.items():
            f = path / group / f"{name}.npy"
            if not f.exists():
                raise InputError(f, "missing array file: the dataset is incomplete; prepare it again")
            arr = np.load(f, mmap_mode="r", allow_pickle=False)
            if list(arr.shape) != spec["shape"] or str(arr.dtype) != spec["dtype"]:
                raise InputError(f, f"array is {arr.dtype}{list(arr.shape)}, meta.json says "
                                 f"{spec['dtype']}{spec['shape']}; prepare it again")
            arrays[group][name] = arr
    missing = [g for g in GROUPS if g not in arrays]
    if missing:
        raise InputError(meta_path, f"lists no arrays for {', '.join(missing)}; prepare it again")
    return Dataset(meta, arrays, path)
