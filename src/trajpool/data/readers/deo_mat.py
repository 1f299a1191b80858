"""Deo-format ``.mat`` files (``TrainSet.mat``, ``ValSet.mat``, ``TestSet.mat``) → one TrackTable.

The exchange format of Deo & Trivedi's CS-LSTM code (docs/reference.md §2), all in FEET at 10 Hz:

- ``traj``: one row per sample, ``[datasetId, vehicleId, frameId, localX, localY, laneId,
  latManeuver, lonManeuver, 39 grid neighbour ids]`` (47 columns, ``layout="deo"``), or the Pooling
  Toolbox variant with ``v_Acc, v_Vel`` inserted after laneId (49 columns, ``layout="toolbox"``).
  Grid id k (0-based) is cell col·13 + row (col 0 left lane, 1 same, 2 right; 0 = empty cell).
- ``tracks``: cell array [datasetId][vehicleId] of 3×N ``[frame; x; y]`` (4×N with ``v_Vel``).

Reading builds the track table from ``tracks`` (the full tracks) and takes, per row:
- lane: the ``traj`` row of the same (dataset, vehicle, frame); rows without one (the first 3 s of
  each track are never samples) take the nearest known lane of the same track (previous, else next),
  and tracks with no ``traj`` row at all the lane whose median x in that dataset is closest
  (causality, docs/reference.md §4: a lane is an input at t only through the grid cell of the ego and its
  neighbours at t; a row at t that has 3 s of history but no ``traj`` row before it in its track
  takes the *next* known lane, and a track without any the median x of the whole recording — the
  two places where a Deo file's lane at t can depend on later frames);
- speed: ``v_Vel`` when present, else the backward difference of y (ft/s → m/s): the speed at a
  row uses that row and the one before only, since speed is a model input at t (docs/reference.md §4; a
  track's first row takes the forward difference to its second, a row that precedes every
  sample's t); accel: ``v_Acc`` of the ``traj`` row when present, else (central) differences of
  speed — accel only feeds the labels, which may look ahead; ``extra["accel_recorded"]`` says
  whether the file had ``v_Acc`` (the toolbox layout), which ``lon_rule="auto"`` needs. A derived
  speed is clipped at 0 and a derived accel into cleaning's valid range (±``MAX_ACCEL``): NGSIM's
  positions are noisy, a difference of two of them 0.1 s apart is metres per second of noise, and
  the rows (whose positions are fine) must not be dropped as "negative speed" or "absurd accel".
  Such a speed then jitters, and ``prepare``'s ``speed_source=auto`` replaces it by a causal fit of
  the positions (``data/speeds.py``);
- length/width/class: not in the format: ``DEFAULT_LENGTH_FT`` × ``DEFAULT_WIDTH_FT`` (15 ft × 6 ft),
  class 2 (auto), recorded in ``RecordingInfo.extra["defaults"]``.
Dataset ids 1–6 are Deo's order (us101 0750, 0805, 0820, i80 1600, 1700, 1715) → names, locations and
lane roles. Each vehicle's split (the file whose ``traj`` holds its samples) is kept in
``extra["deo_split"]`` = {"train"|"val"|"test": [[lo, hi], …]}: vehicle v of the recording is in split s
iff lo ≤ v ≤ hi for one of s's inclusive ranges (Deo's split is 3 ranges per dataset).
The three files of one set are read together (``read_many``) so a dataset id stays one recording.

Files written by ``write_deo_mat`` (the export of a prepared dataset, in ``trajpool.data.writers``;
it takes the layout constants from here) also carry ``trajpool_meta`` (JSON: recording names,
locations, lane roles) and ``trajpool_lane`` (per-track lanes), which the reference code ignores and
which make the round trip exact; reading them is here. MATLAB v7.3 (HDF5) files need h5py (not a
trajpool dependency). ``DeoMatReader`` is registered as ``deo_mat`` in ``trajpool.data.readers``.
"""

from __future__ import annotations

import io
import json
import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from trajpool.constants import FT, GRID_COLS, GRID_ROWS, RAW_RATE_HZ
from trajpool.data.cleaning import MAX_ACCEL
from trajpool.data.readers._ngsim import NGSIM_PERIODS, NGSIM_SOURCE_FRAME
from trajpool.data.readers.base import head_bytes, read_bytes
from trajpool.data.tracks import RecordingInfo, TrackTable, lane_roles_for, normalise_location
from trajpool.errors import InputError

log = logging.getLogger(__name__)

DEFAULT_LENGTH_FT = 15.0
DEFAULT_WIDTH_FT = 6.0
DEFAULT_VCLASS = 2
NUM_GRID = GRID_ROWS * GRID_COLS  # 39
LAYOUT_COLUMNS = {"deo": 8 + NUM_GRID, "toolbox": 10 + NUM_GRID}  # 47, 49
SPLIT_FILES = {"train": "TrainSet.mat", "val": "ValSet.mat", "test": "TestSet.mat"}
_MAT_MAGIC = (b"MATLAB 5.0 MAT-file", b"MATLAB 7.3 MAT-file")
# NGSIM's feet, axes and 10 Hz frames, under the names of the traj columns
SOURCE_FRAME = replace(NGSIM_SOURCE_FRAME, names=("localX", "localY", "frameId"))


def _split_of(path: Path) -> str | None:
    low = path.name.lower()
    for split, key in (("train", "train"), ("val", "val"), ("test", "test")):
        if key in low:
            return split
    return None


# ---- loading one file ---------------------------------------------------------------------------

def _loadmat(path: Path) -> dict[str, Any]:
    import scipy.io  # here, not at import: ~0.2 s, and only .mat files need it (prepare imports every reader)

    if not path.exists():
        raise InputError(path, "file not found")
    if head_bytes(path, 128).startswith(b"MATLAB 7.3"):
        return _load_v73(path)
    data = read_bytes(path)  # gunzipped when it starts with the gzip magic
    if not data:
        raise InputError(path, "empty file: expected a MATLAB .mat file with 'traj' and 'tracks'")
    try:
        return scipy.io.loadmat(io.BytesIO(data))
    except NotImplementedError:  # scipy: "Please use HDF reader for matlab v7.3 files"
        return _load_v73(path)
    except Exception as exc:  # noqa: BLE001 - scipy raises many types (zlib, struct, EOF…) for a corrupt file
        raise InputError(path, f"not a readable MATLAB .mat file ({type(exc).__name__}: {exc})") from None


def _load_v73(path: Path) -> dict[str, Any]:
    """MATLAB v7.3 files are HDF5: readable with h5py when it is installed."""
    try:
        import h5py  # an optional dependency
    except ImportError:
        raise InputError(path, "MATLAB v7.3 (HDF5) .mat file: reading it needs h5py, which is not "
                               "installed (pip install h5py), or re-save it in MATLAB with save(..., '-v7')") from None
    out: dict[str, Any] = {}
    with h5py.File(path, "r") as f:  # pragma: no cover - h5py is not installed in the test env
        if "traj" in f:
            out["traj"] = np.asarray(f["traj"]).T
        if "tracks" in f:
            refs = np.asarray(f["tracks"]).T  # MATLAB stores column-major: transpose back
            cells = np.empty(refs.shape, dtype=object)
            for idx, ref in np.ndenumerate(refs):
                arr = np.asarray(f[ref])
                cells[idx] = arr.T if arr.ndim == 2 and arr.size > 2 else np.zeros((0, 0))
            out["tracks"] = cells
    return out


def _meta(path: Path, m: dict[str, Any]) -> dict[str, Any]:
    raw = m.get("trajpool_meta")
    if raw is None:
        return {}
    try:
        text = raw if isinstance(raw, str) else str(np.asarray(raw).ravel()[0])
        return json.loads(text)
    except (ValueError, IndexError) as exc:
        raise InputError(path, f"unreadable trajpool_meta ({exc})") from None


def _cells(path: Path, m: dict[str, Any], name: str) -> np.ndarray | None:
    c = m.get(name)
    if c is None:
        return None
    c = np.asarray(c)
    if c.dtype != object or c.ndim != 2:
        raise InputError(path, f"'{name}' must be a 2-D cell array [datasetId, vehicleId], "
                               f"got {c.dtype}{list(c.shape)}")
    return c


def _load(path: Path) -> dict[str, Any]:
    """Raw rows (feet) of one file: tracks rows, traj rows, layout, split, trajpool meta."""
    m = _loadmat(path)
    if "traj" not in m:
        raise InputError(path, "no 'traj' variable: not a Deo-format .mat file "
                               f"(variables: {', '.join(k for k in m if not k.startswith('__'))})")
    traj = np.asarray(m["traj"], dtype=np.float64)
    if traj.ndim != 2 or (traj.size and traj.shape[1] not in LAYOUT_COLUMNS.values()):
        raise InputError(path, f"'traj' has {traj.shape[-1] if traj.ndim == 2 else traj.shape} columns; "
                               f"expected 47 (Deo) or 49 (Pooling Toolbox, with v_Acc, v_Vel after laneId)")
    layout = "toolbox" if traj.size and traj.shape[1] == LAYOUT_COLUMNS["toolbox"] else "deo"
    if traj.size == 0:
        traj = np.zeros((0, LAYOUT_COLUMNS["deo"]))
    if traj.size and not np.all(np.isfinite(traj[:, :3])):
        raise InputError(path, "'traj' has non-finite dataset/vehicle/frame ids",
                         line=int(np.flatnonzero(~np.all(np.isfinite(traj[:, :3]), axis=1))[0]) + 1)
    tracks = _cells(path, m, "tracks")
    lanes = _cells(path, m, "trajpool_lane")
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("ds", "veh", "frame", "x", "y", "vel", "lane")}

    def add(**cols: np.ndarray) -> None:
        for k, v in cols.items():
            parts[k].append(v)

    has_vel = None
    if tracks is None:
        log.info("%s: no 'tracks' cell array; using the traj rows as the tracks", path.name)
        has_vel = layout == "toolbox"
        add(ds=traj[:, 0], veh=traj[:, 1], frame=traj[:, 2], x=traj[:, 3], y=traj[:, 4],
            vel=traj[:, 7] if has_vel else np.full(len(traj), np.nan), lane=np.full(len(traj), np.nan))
    else:
        for (d, v), cell in np.ndenumerate(tracks):  # one iteration per vehicle, not per row
            a = np.asarray(cell, dtype=np.float64)
            if a.size == 0:
                continue
            if a.ndim != 2 or a.shape[0] not in (3, 4):
                raise InputError(path, f"tracks{{{d + 1},{v + 1}}} is {list(a.shape)}; expected 3×N "
                                       "[frame; x; y] or 4×N [frame; x; y; v_Vel]")
            if has_vel is None:
                has_vel = a.shape[0] == 4
            n = a.shape[1]
            lane = np.full(n, np.nan)
            if lanes is not None and d < lanes.shape[0] and v < lanes.shape[1]:
                la = np.asarray(lanes[d, v], dtype=np.float64).ravel()
                if la.size == n:
                    lane = la
            add(ds=np.full(n, d + 1.0), veh=np.full(n, v + 1.0), frame=a[0], x=a[1], y=a[2],
                vel=a[3] if a.shape[0] == 4 else np.full(n, np.nan), lane=lane)
    rows = {k: np.concatenate(v) if v else np.zeros(0) for k, v in parts.items()}
    if not np.all(np.isfinite(rows["frame"])):
        raise InputError(path, "'tracks' has non-finite frame numbers")
    return {"path": path, "rows": rows, "traj": traj, "layout": layout, "split": _split_of(path),
            "meta": _meta(path, m), "has_vel": bool(has_vel)}


# ---- building the table -------------------------------------------------------------------------

def _key(ds: np.ndarray, veh: np.ndarray, frame: np.ndarray) -> np.ndarray:
    return (ds.astype(np.int64) << 44) | (veh.astype(np.int64) << 24) | frame.astype(np.int64)


def _fill_along_tracks(values: np.ndarray, start: np.ndarray) -> np.ndarray:
    """NaNs take the previous known value of the same track, else the next one (vectorised)."""
    n = len(values)
    idx = np.arange(n)
    track_start = np.maximum.accumulate(np.where(start, idx, 0))
    track_end = np.empty(n, np.int64)
    end = np.append(start[1:], True)
    track_end[::-1] = np.minimum.accumulate(np.where(end, idx, n)[::-1])
    known = ~np.isnan(values)
    prev = np.maximum.accumulate(np.where(known, idx, -1))
    nxt = np.minimum.accumulate(np.where(known, idx, n)[::-1])[::-1]
    out = values.copy()
    use_prev = ~known & (prev >= track_start)
    out[use_prev] = values[prev[use_prev]]
    use_next = ~known & ~use_prev & (nxt <= track_end)
    out[use_next] = values[nxt[use_next]]
    return out


def _differences(v: np.ndarray, frame: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(forward, backward) d v / dt per row within its track (NaN where that neighbour row is in
    another track), 10 Hz frames."""
    n = len(v)
    fwd = np.full(n, np.nan)
    if n > 1:
        same = ~start[1:]
        with np.errstate(over="ignore", invalid="ignore"):  # corrupt inputs: inf, which cleaning drops
            d = (v[1:] - v[:-1]) / np.maximum(frame[1:] - frame[:-1], 1) * RAW_RATE_HZ
        fwd[:-1] = np.where(same, d, np.nan)
    bwd = np.full(n, np.nan)
    bwd[1:] = fwd[:-1]
    return fwd, bwd


def _derivative(v: np.ndarray, frame: np.ndarray, start: np.ndarray) -> np.ndarray:
    """d v / dt per row (central where both neighbours are in the track), 10 Hz frames; 0 alone."""
    fwd, bwd = _differences(v, frame, start)
    with np.errstate(over="ignore", invalid="ignore"):
        out = np.where(np.isnan(fwd), bwd, np.where(np.isnan(bwd), fwd, 0.5 * (fwd + bwd)))
    return np.nan_to_num(out, nan=0.0, posinf=np.inf, neginf=-np.inf)


def _backward_derivative(v: np.ndarray, frame: np.ndarray, start: np.ndarray) -> np.ndarray:
    """d v / dt per row from the row before in the track (causal: a model input at t uses frames ≤ t);
    a track's first row takes the forward difference to its second; 0 for a one-row track."""
    fwd, bwd = _differences(v, frame, start)
    return np.nan_to_num(np.where(np.isnan(bwd), fwd, bwd), nan=0.0, posinf=np.inf, neginf=-np.inf)


def _nearest_lane(x: np.ndarray, lane: np.ndarray, ds: np.ndarray) -> np.ndarray:
    """Lanes still unknown: the lane whose median x (in the same dataset) is closest."""
    out = lane.copy()
    for d in np.unique(ds[np.isnan(lane)]):  # a handful of datasets × lanes
        in_ds = ds == d
        known = in_ds & ~np.isnan(lane)
        if not known.any():
            continue
        ids = np.unique(lane[known])
        centres = np.array([np.median(x[known & (lane == k)]) for k in ids])
        todo = in_ds & np.isnan(lane)
        out[todo] = ids[np.argmin(np.abs(x[todo, None] - centres[None, :]), axis=1)]
    return out


def _ranges(veh: np.ndarray, split: np.ndarray) -> dict[str, list[list[int]]]:
    """Run-length ranges of vehicle ids per split (veh sorted, unique)."""
    out: dict[str, list[list[int]]] = {}
    if len(veh) == 0:
        return out
    new = np.ones(len(veh), bool)
    new[1:] = split[1:] != split[:-1]
    starts = np.flatnonzero(new)
    ends = np.append(starts[1:], len(veh)) - 1
    names = ("train", "val", "test")
    for s, e in zip(starts, ends):
        out.setdefault(names[split[s]], []).append([int(veh[s]), int(veh[e])])
    return out


def _build(loaded: list[dict[str, Any]], location: str | None) -> TrackTable:
    rows = {k: np.concatenate([f["rows"][k] for f in loaded]) for k in loaded[0]["rows"]}
    order = np.lexsort((rows["frame"], rows["veh"], rows["ds"]))
    rows = {k: v[order] for k, v in rows.items()}
    # the same track in several files (a neighbour's track is in every file that needs it): once
    k = _key(rows["ds"], rows["veh"], rows["frame"])
    copy = np.zeros(len(k), bool)
    copy[1:] = (k[1:] == k[:-1]) & (rows["x"][1:] == rows["x"][:-1]) & (rows["y"][1:] == rows["y"][:-1])
    if copy.any():
        rows = {name: v[~copy] for name, v in rows.items()}
    ds, veh, frame = rows["ds"].astype(np.int64), rows["veh"].astype(np.int64), rows["frame"].astype(np.int64)
    n = len(frame)
    start = np.ones(n, bool)
    start[1:] = (ds[1:] != ds[:-1]) | (veh[1:] != veh[:-1])
    layouts = {f["layout"] for f in loaded}
    # traj rows of every file, with their split code (0 train, 1 val, 2 test, -1 unknown)
    codes = {"train": 0, "val": 1, "test": 2}
    traj = np.concatenate([f["traj"][:, :8] for f in loaded])
    tsplit = np.concatenate([np.full(len(f["traj"]), codes.get(f["split"] or "", -1)) for f in loaded])
    toolbox = np.concatenate([np.full(len(f["traj"]), f["layout"] == "toolbox") for f in loaded])
    tkey = _key(traj[:, 0], traj[:, 1], traj[:, 2])
    torder = np.argsort(tkey, kind="stable")
    tkey_sorted = tkey[torder]
    rkey = _key(ds, veh, frame)
    pos = np.clip(np.searchsorted(tkey_sorted, rkey), 0, max(len(tkey_sorted) - 1, 0))
    matched = (tkey_sorted[pos] == rkey) if len(tkey_sorted) else np.zeros(n, bool)
    tr = torder[pos]
    lane = rows["lane"].copy()
    need = np.isnan(lane) & matched
    lane[need] = traj[tr[need], 5]
    lane = _nearest_lane(rows["x"], _fill_along_tracks(lane, start), ds)
    if np.isnan(lane).any():
        log.warning("%d rows of Deo tracks have no lane (no traj rows in their dataset): they will be dropped",
                    int(np.isnan(lane).sum()))
    speed = rows["vel"]
    if np.isnan(speed).any():  # a difference of noisy positions: negative at rest, clipped (module docstring)
        speed = np.where(np.isnan(speed), np.maximum(_backward_derivative(rows["y"], frame, start), 0.0), speed)
    limit = 0.999 * MAX_ACCEL / FT  # ft/s²: a derived accel stays inside cleaning's valid range
    accel = np.clip(_derivative(speed, frame, start), -limit, limit)
    tb = matched & toolbox[tr]
    accel[tb] = traj[tr[tb], 6]  # v_Acc of the toolbox layout
    # recordings: one per dataset id
    ds_ids = np.unique(ds)
    rec = np.searchsorted(ds_ids, ds).astype(np.int32)
    recordings = _recordings(loaded, ds_ids, traj, tsplit, toolbox, layouts, location)
    cols = {
        "recording": rec, "vehicle": veh, "frame": frame,
        "x": rows["x"] * FT, "y": rows["y"] * FT, "speed": speed * FT, "accel": accel * FT,
        "lane": np.nan_to_num(lane, nan=0.0).astype(np.int16),
        "length": np.full(n, DEFAULT_LENGTH_FT * FT), "width": np.full(n, DEFAULT_WIDTH_FT * FT),
        "vclass": np.full(n, DEFAULT_VCLASS, np.int8),
    }
    log.debug("Deo .mat: %d rows, %d datasets from %d file(s)", n, len(ds_ids), len(loaded))
    return TrackTable.from_columns(cols, recordings)


def _recordings(loaded: list[dict[str, Any]], ds_ids: np.ndarray, traj: np.ndarray, tsplit: np.ndarray,
                toolbox: np.ndarray, layouts: set[str], location: str | None) -> list[RecordingInfo]:
    """One ``RecordingInfo`` per dataset id of ``ds_ids``: name, location and lane roles (from the files'
    JSON sidecars, else the NGSIM period of the id, else unknown; ``location`` overrides), each vehicle's
    split in the Deo files (``traj`` rows with their split codes ``tsplit``) and how accel was made."""
    meta_recs: dict[int, dict[str, Any]] = {}
    for f in loaded:
        for r in f["meta"].get("recordings", []):
            meta_recs.setdefault(int(r.get("dataset_id", 0)), r)
    recordings = []
    for d in ds_ids:  # a handful of datasets
        d = int(d)
        m = meta_recs.get(d)
        if m is not None:
            name, loc = m["name"], normalise_location(m.get("location"))
            roles = None if m.get("lane_roles") is None else {int(k): v for k, v in m["lane_roles"].items()}
        elif 1 <= d <= len(NGSIM_PERIODS):
            loc, period = NGSIM_PERIODS[d - 1]
            name, roles = f"{loc}-{period}", None
        else:
            name, loc, roles = f"deo-{d}", None, None
        if location is not None:
            loc, roles = normalise_location(location), None
        if roles is None:
            roles = lane_roles_for(loc)
        # per-vehicle split from the traj rows (the file that holds the vehicle's samples)
        sel = (traj[:, 0] == d) & (tsplit >= 0)
        v_ids, first = np.unique(traj[sel, 1].astype(np.int64), return_index=True)
        extra = {"format": "deo_mat", "layout": "/".join(sorted(layouts)), "dataset_id": d,
                 # only the toolbox layout carries v_Acc; otherwise accel is a difference of speeds,
                 # and lon_rule=auto labels with the speed rule (data/labels.py)
                 "accel_recorded": bool(np.any(toolbox[traj[:, 0] == d])),
                 "files": [f["path"].name for f in loaded], "source_frame": SOURCE_FRAME.to_json(),
                 "defaults": {"length_ft": DEFAULT_LENGTH_FT, "width_ft": DEFAULT_WIDTH_FT,
                              "vclass": DEFAULT_VCLASS,
                              "why": "vehicle size and class are not in the Deo format"}}
        if len(v_ids):
            extra["deo_split"] = _ranges(v_ids, tsplit[sel][first])
        recordings.append(RecordingInfo(name=name, source=str(loaded[0]["path"].parent / f"dataset {d}"),
                                        location=loc, lane_roles=roles, frame_rate=RAW_RATE_HZ, extra=extra))
    return recordings


def read_deo_mat(paths: Path | list[Path], location: str | None = None) -> TrackTable:
    """One or several Deo-format files (e.g. Train/Val/TestSet.mat) → one TrackTable (SI)."""
    paths = [paths] if isinstance(paths, (str, Path)) else list(paths)
    return _build([_load(Path(p)) for p in paths], location)


# ---- the reader (registered in trajpool.data.readers) ------------------------------------------

@dataclass(frozen=True)
class DeoMatReader:
    name: str = "deo_mat"

    def sniff(self, path: Path) -> bool:
        return head_bytes(path, 128).startswith(_MAT_MAGIC)

    def read(self, path: Path, location: str | None) -> TrackTable:
        return read_deo_mat([path], location)

    def read_many(self, paths: list[Path], location: str | None) -> TrackTable:
        return read_deo_mat(paths, location)

    def expand_dir(self, folder: Path) -> list[Path]:
        return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() == ".mat" and self.sniff(p))

