"""A prepared dataset: cleaned tracks stored once, small per-sample records, CSR neighbours.

``open_dataset`` memory-maps a dataset folder (written by ``data/prepare.py``); ``Dataset.from_tracks``
builds the same in memory (for prediction on a track file). A dataset made by other data versions
is refused by ``require_current`` with the ``rebuild_command`` that makes it again.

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
    lane_map.npz              the lane map (``data/lanes.py``): made from the training split's vehicles
                              (those with no validation or test sample), over any map file given
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import shlex
import time
from functools import cached_property
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from trajpool import __version__
from trajpool.constants import CLASS_NAMES, LAT_NAMES
from trajpool.data import labels as lab
from trajpool.data.build import TRACK_DTYPES, PrepareConfig, build_arrays
from trajpool.data.lanes import LaneMap, map_key
from trajpool.data.splits import SPLIT_NAMES, split_code
from trajpool.data.tracks import RecordingInfo, TrackTable
from trajpool.errors import InputError, TrajpoolError
from trajpool.versions import DATA_VERSIONS, describe_stale, stale_keys

log = logging.getLogger(__name__)

FORMAT = "trajpool-dataset"
FORMAT_VERSION = 1
GROUPS = ("tracks", "track_index", "samples", "neighbours", "lane_changes")
LANE_MAP_FILE = "lane_map.npz"


class Dataset:
    """A prepared dataset (memory-mapped from disk, or in memory from ``from_tracks``)."""

    def __init__(self, meta: dict[str, Any], arrays: dict[str, dict[str, np.ndarray]], path: Path | None = None,
                 lane_map: LaneMap | None = None):
        self.meta = meta
        self._lane_map = lane_map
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
    def lane_map(self) -> LaneMap:
        """The dataset's lane map: the one it was made with (``lane_map.npz``, or given to ``from_tracks``),
        else — an in-memory dataset given none — the map of its own training vehicles."""
        if self._lane_map is not None:
            return self._lane_map
        if self.path is not None:
            path = self.path / LANE_MAP_FILE
            if not path.exists():
                raise InputError(path, f"the dataset has no lane map (made by older code); prepare it again: "
                                       f"{rebuild_command(self.meta, self.path)}")
            return LaneMap.load(path)
        return training_lane_map(self, "the dataset's own training vehicles")

    @cached_property
    def lane_context(self) -> np.ndarray:
        """(rows, ``lanes.CONTEXT_DIM``) float32: every row's lane context from ``lane_map``, computed
        once per dataset and shared by its assemblers. Each row's depends on that row and the map only."""
        tr = self.tracks
        return self.lane_map.context(self.row_roads(self.lane_map), np.asarray(tr["lane"]), np.asarray(tr["x"]),
                                     np.asarray(tr["y"]))

    def row_roads(self, lane_map: LaneMap) -> np.ndarray:
        """(rows,) the map's road code of each row's recording; ``TrajpoolError`` naming the recordings
        whose road the map does not cover."""
        codes = lane_map.road_codes([map_key(r) for r in self.recordings])
        missing = [r.name for r, c in zip(self.recordings, codes) if c < 0]
        if missing:
            raise TrajpoolError(f"the lane map ({lane_map.source or 'given'}) covers {', '.join(lane_map.roads)}, "
                                f"not the road of recording(s) {', '.join(missing)}: give the recordings' location "
                                "(--location) if it is one of those, or a lane map of their road (trajpool map)")
        return codes[np.asarray(self.tracks["recording"], dtype=np.int64)] if len(codes) else \
            np.zeros(len(self.tracks["recording"]), np.int64)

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
                    samples: Any = "all", lane_map: LaneMap | None = None) -> "Dataset":
        """The dataset of a cleaned track table, in memory.

        ``samples``: "all" (every row with 3 s of history and a future point, i.e. ≥ 2 frames of
        future, as ``prepare``), "history"
        (every row with 3 s of history), or an (n, 2) array of (vehicle, frame) — (n, 3) with the
        recording first when there are several — whose rows need the history but no future.
        ``lane_map``: the map its lane context is read from (``predict``: the run's); none given, the
        map of its own training vehicles (``lane_map``).
        """
        config = config or PrepareConfig()
        arrays = build_arrays(table, config, samples)
        info = arrays.pop("_info")
        meta = dataset_meta(config, table.recordings, inputs=[], cleaning=None, leaky=bool(info["leaky"]),
                            lon_rules=info["lon_rules"].tolist(),
                            speed=(info["speed_sources"].tolist(), info["speed_jitter"].tolist()))
        ds = cls(meta, arrays, lane_map=lane_map)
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
        cols = {c: np.asarray(self.tracks[c]) for c in TRACK_DTYPES}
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
            now = input_record(path) if path.exists() else None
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


def dataset_meta(config: PrepareConfig, recordings: list[RecordingInfo], inputs: list[dict[str, Any]],
                 cleaning: Any, leaky: bool, lon_rules: Sequence[str],
                 speed: tuple[Sequence[str], Sequence[float]], options: dict[str, Any] | None = None
                 ) -> dict[str, Any]:
    """A dataset's ``meta.json`` record of how it was made (its ``arrays`` and ``counts`` are added by the writer)."""
    sources, jitter = speed  # per recording (build_arrays' speed_sources and speed_jitter)
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "trajpool_version": __version__,
            "versions": dict(DATA_VERSIONS), "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "config": dataclasses.asdict(config), "options": dict(options or {}), "inputs": inputs,
            "recordings": [r.to_json() for r in recordings],
            "lon_rule": _lon_rule_meta(config.lon_rule, list(lon_rules), recordings),
            "speed_source": _speed_meta(config.speed_source, list(sources), list(jitter), recordings),
            "cleaning": _jsonable(cleaning), "leaky": leaky}


def input_record(path: Path) -> dict[str, Any]:
    """Path, size (bytes) and modification time of an input file (a folder: its files summed, newest)."""
    def stamp(t: float) -> str:
        return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))

    if path.is_dir():
        files = [f.stat() for f in sorted(path.rglob("*")) if f.is_file()]
        return {"path": str(path.resolve()), "files": len(files), "size": sum(f.st_size for f in files),
                "mtime": stamp(max((f.st_mtime for f in files), default=path.stat().st_mtime))}
    st = path.stat()
    return {"path": str(path.resolve()), "size": st.st_size, "mtime": stamp(st.st_mtime)}



def training_lane_map(ds: Dataset, source: str, given: LaneMap | None = None) -> LaneMap:
    """The lane map of ``ds``: ``given``'s roads, and each other road of its recordings mapped from the
    rows of its training vehicles — those with a training sample and no validation or test sample, so
    that no evaluated vehicle's rows (its future among them) shape the map. A leaky split (random
    samples) has hardly any: there the rows of the training samples are used, and it says so."""
    tr, s = ds.tracks, ds.samples
    roads = list(dict.fromkeys(map_key(r) for r in ds.recordings))
    road_of_rec = np.array([roads.index(map_key(r)) for r in ds.recordings] or [0], dtype=np.int64)
    rec, veh = np.asarray(tr["recording"], dtype=np.int64), np.asarray(tr["vehicle"], dtype=np.int64)
    key = vehicle_keys(rec, veh)
    sample_key, split = key[np.asarray(s["row"])], np.asarray(s["split"])
    evaluated = np.unique(sample_key[split != split_code("train")])
    trained = np.unique(sample_key[split == split_code("train")])
    rows = np.isin(key, np.setdiff1d(trained, evaluated))
    if not rows.any() and len(trained):
        log.warning("lane map of %s: every training vehicle also has evaluated samples (a leaky split): the map "
                    "is made from the rows of the training samples", ds.path or "the dataset")
        rows = np.zeros(len(key), bool)
        rows[np.asarray(s["row"])[split == split_code("train")]] = True
    own = LaneMap.from_rows(roads, road_of_rec[rec[rows]], np.asarray(tr["lane"])[rows], np.asarray(tr["x"])[rows],
                            np.asarray(tr["y"])[rows], key[rows], source)
    return own if given is None else given.merged(own)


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
    return open_arrays(path, meta)


def open_arrays(path: Path, meta: dict[str, Any]) -> Dataset:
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
