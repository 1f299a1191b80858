"""``prepare``: raw files → read → clean → ``build_arrays`` → one on-disk dataset, written unit after unit
into a temporary folder and renamed at the end (a failed run leaves nothing half-written and never
replaces a good dataset; the folder's layout: ``data/dataset.py``). ``write_dataset`` writes one
cleaned table the same way."""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import os
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from trajpool.constants import HIST_FRAMES, RAW_RATE_HZ
from trajpool.data.build import PrepareConfig, build_arrays, sample_splits
from trajpool.data.cleaning import clean
from trajpool.data.dataset import (
    GROUPS,
    LANE_MAP_FILE,
    Dataset,
    dataset_meta,
    input_record,
    open_arrays,
    training_lane_map,
)
from trajpool.data.lanes import LaneMap, map_key
from trajpool.data.readers import iter_track_units
from trajpool.data.tracks import LOCATION_LANE_ROLES, RecordingInfo, TrackTable
from trajpool.errors import InputError, TrajpoolError
from trajpool.io import atomic_dir
from trajpool.progress import Progress
from trajpool.runtime_checks import check_output_dir, estimated_dataset_bytes

log = logging.getLogger(__name__)

# samples in one optimizer step at TrainConfig's default batch_size: a training split smaller than this
# (at stride 1) cannot train a model with the default settings. (train/config.py imports torch and prepare
# stays torch-free, so the number is repeated here; tests/test_prepare_checks.py keeps the two equal.)
DEFAULT_BATCH = 128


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
        meta = dataset_meta(config, recordings, [input_record(Path(p)) for p in inputs], _merge_reports(reports),
                            leaky=leaky, lon_rules=lon_rules, options=options, speed=(speed_sources, speed_jitters))
        meta["arrays"] = specs
        ds = open_arrays(tmp, meta)
        meta["lane_map"] = write_lane_map(ds, tmp, config, out_dir.name)
        if ds.num_samples == 0:
            log.warning("no samples: no track has %g s of history and a future point", HIST_FRAMES / RAW_RATE_HZ)
        meta["counts"] = ds.summary()
        for line in split_warnings(meta["counts"]["samples"], config.split) if ds.num_samples else ():
            log.warning("%s: %s", out_dir, line)
        n_rows = int(len(ds.tracks["frame"]))
        del ds
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    log.info("wrote %s: %d rows, %d samples", out_dir, n_rows, sum(meta["counts"]["samples"].values()))
    return out_dir


def split_warnings(samples: Mapping[str, int], split: str, batch: int = DEFAULT_BATCH) -> list[str]:
    """What stops the dataset's splits from training and evaluating a model, one line each: an empty
    split, a training split smaller than one ``batch`` (at stride 1). A ``split=test`` dataset is only
    evaluated on, so only an empty test split counts there."""
    counts = f"train {samples['train']:,} / val {samples['val']:,} / test {samples['test']:,} samples"
    lines = []
    if split != "test" and samples["train"] < batch:
        lines.append(f"the training split has {samples['train']:,} samples ({counts}), fewer than one batch of "
                     f"{batch}: too small to train on; prepare longer or more recordings, or another split= "
                     "(split=random_vehicle puts 72/10/18 % of the vehicles in train/val/test whatever their ids)")
    if split != "test" and samples["val"] == 0:
        lines.append(f"the validation split is empty ({counts}): training would have no validation loss to "
                     "choose best.pt or stop early by")
    if samples["test"] == 0:
        lines.append(f"the test split is empty ({counts}): nothing to evaluate on")
    return lines


def too_small_to_train(dataset: Dataset, batch: int, stride: int) -> str | None:
    """Why ``dataset`` cannot train a model at ``batch`` samples a step: its training split holds fewer
    samples than one batch at stride 1 (a property of the dataset, which no smaller stride mends);
    None when it can (a stride that thins it below one batch is the training loop's to say)."""
    n = len(dataset.split_indices("train"))
    if n >= batch:
        return None
    return (f"{dataset.path}: the training split has {n:,} samples ({len(dataset.split_indices('train', stride)):,} "
            f"at stride {stride}), fewer than one batch of {batch} (batch_size): too small to train on; prepare the "
            "dataset from longer or more recordings, or with another split= (split=random_vehicle puts 72 % of the "
            "vehicles in train whatever their ids; trajpool inspect shows the splits)")


def write_lane_map(ds: Dataset, folder: Path, config: PrepareConfig, name: str) -> dict[str, Any]:
    """The dataset's lane map (``dataset.training_lane_map`` over ``config.lane_map``) into ``folder``; its
    record for meta.json. A recording whose road it leaves unmapped is said in one line."""
    given = LaneMap.load(config.lane_map) if config.lane_map else None
    lane_map = training_lane_map(ds, f"the training vehicles of {name}", given)
    lane_map.save(folder / LANE_MAP_FILE)
    unmapped = sorted({map_key(r) for r in ds.recordings} - set(lane_map.roads[c] for c in np.unique(
        lane_map.road[lane_map.present])))
    if unmapped:
        log.warning("lane map: no lane of %s has the support of %d vehicles (no training vehicles there?): models "
                    "with the lane context cannot read it; give a map of that road (prepare lane_map=FILE)",
                    ", ".join(unmapped), lane_map.min_vehicles)
    return {"digest": lane_map.digest, "source": lane_map.source, "roads": list(lane_map.roads),
            **({"given": str(Path(config.lane_map).resolve())} if config.lane_map else {})}


def _assign_splits_on_disk(folder: Path, specs: dict[str, Any], n_recordings: int, config: PrepareConfig) -> bool:
    """Rewrite the split of every sample over the whole dataset (a random split must see all the
    samples, not one unit's); returns whether the split is leaky."""
    ds = open_arrays(folder, {"arrays": specs})
    split, leaky = sample_splits(np.asarray(ds.tracks["recording"]), np.asarray(ds.tracks["vehicle"]),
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
    files = [Path(p) for p in ([paths] if isinstance(paths, (str, os.PathLike)) else paths)]
    for p in files:
        if not p.exists():
            raise InputError(p, "file does not exist")
    # an unwritable or full output location fails now, not after reading and labelling everything
    check_output_dir(Path(out_dir).absolute().parent, estimated_dataset_bytes(files))
    max_gap = config.max_gap if config else PrepareConfig().max_gap

    def cleaned(table: TrackTable) -> tuple[TrackTable, Any]:
        for info in table.recordings:
            if info.lane_roles is None:  # the location as the reader named it, so that two lines never disagree
                log.info("recording %s: location %s has no known lane roles, so no merge class (known: %s; give "
                         "--location)", info.name, info.location or "unknown", ", ".join(sorted(LOCATION_LANE_ROLES)))
        return clean(table, max_gap=max_gap, strict=strict)

    # a lazy map: only the unit being written is alive (the raw table is freed once cleaned)
    return write_units(map(cleaned, iter_track_units(files, fmt=fmt, location=location)), out_dir, config,
                       inputs=files, options={"format": fmt, "location": location, "strict": strict})
