"""A cleaned track table → the arrays of a dataset: ``PrepareConfig`` (how samples are made) and
``build_arrays`` (tracks, track index, samples with their labels and splits, CSR neighbours, lane
changes; grouped as on disk, see ``data/dataset.py``)."""

from __future__ import annotations

import dataclasses
import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from trajpool.constants import D_LAT, D_LON, DOWNSAMPLE, FUT_FRAMES, HIST_FRAMES, RAW_RATE_HZ
from trajpool.data import labels as lab
from trajpool.data.heading import causal_heading
from trajpool.data.neighbours import find_neighbours
from trajpool.data.speeds import resolve_speed_sources, row_speeds, speed_jitter
from trajpool.data.splits import TEST_MAP_SHARE, assign_splits
from trajpool.data.tracks import TrackTable
from trajpool.errors import TrajpoolError

log = logging.getLogger(__name__)

TRACK_DTYPES = {"recording": np.int32, "vehicle": np.int64, "frame": np.int64, "x": np.float64,
                "y": np.float64, "speed": np.float32, "accel": np.float32, "lane": np.int16,
                "length": np.float32, "width": np.float32, "vclass": np.int8}  # the stored track columns

SplitMethod = Literal["vehicle", "random_vehicle", "random_sample", "highd", "test"]  # data/splits.py's SPLITS


@dataclass(frozen=True)
class PrepareConfig:
    """How samples are made from a track table (docs/reference.md §3). Distances in metres."""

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
    # a lane map file (``trajpool map``) for the roads it covers, e.g. an evaluation-only set's training
    # dataset's; the roads it lacks are mapped from this dataset's training rows ("": all of them)
    lane_map: str = ""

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


def sample_splits(recording: np.ndarray, vehicle: np.ndarray, rows: np.ndarray, n_recordings: int,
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
                         pool=(recording, vehicle), map_share=0.0 if config.lane_map else TEST_MAP_SHARE)


def build_arrays(table: TrackTable, config: PrepareConfig | None = None,
                 samples: Any = "all") -> dict[str, dict[str, np.ndarray]]:
    """All dataset arrays of a cleaned, sorted track table, grouped as on disk (the layout in ``data/dataset.py``)."""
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
        per_sample["split"], leaky = sample_splits(table.recording, table.vehicle, rows, len(table.recordings), config)
        per_sample["fut_frames"] = np.minimum(idx.row_end[rows] - rows, FUT_FRAMES).astype(np.int16)
        per_sample["lon_accel"] = acc_all[rows].astype(np.float32)
        del acc_all
        changes = lab.lane_changes(table, idx)
        tracks = {**{c: getattr(table, c).astype(d, copy=False) for c, d in TRACK_DTYPES.items()},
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
