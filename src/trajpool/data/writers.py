"""Writers: trajpool data out in the formats the readers read (``trajpool.data.readers``).

- ``write_ngsim_text``: the 18 NGSIM columns as a text file (NGSIM units), what the simulator
  (``trajpool.sim``) writes and test fixtures use; read back by ``readers.ngsim_text``.
- ``write_deo_mat``: a prepared dataset (``data/dataset.py``) as Deo & Trivedi's ``TrainSet.mat``,
  ``ValSet.mat``, ``TestSet.mat`` (``trajpool export-mat``); the format, its layouts and what the
  round trip keeps are described in ``readers.deo_mat``, whose constants this writer uses.

Both write atomically (``trajpool.io.atomic_path``). The readers only read.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from trajpool.constants import FT
from trajpool.data.readers._ngsim import INTEGER_COLUMNS, NGSIM_COLUMNS, NGSIM_PERIODS
from trajpool.data.readers.deo_mat import LAYOUT_COLUMNS, NUM_GRID, SPLIT_FILES
from trajpool.errors import InputError
from trajpool.io import atomic_path

log = logging.getLogger(__name__)


# ---- NGSIM text ---------------------------------------------------------------------------------

def write_ngsim_text(path: str | Path, columns: dict[str, np.ndarray]) -> None:
    """Write the 18 NGSIM columns (NGSIM units: feet, ft/s, ft/s², ms) as a text file, atomically.

    Integer columns are written as integers, the others rounded to 3 decimals (pyarrow's
    columnar writer: ~0.5 M rows/s, where a per-row Python formatter is 10× slower).
    """
    missing = [c for c in NGSIM_COLUMNS if c not in columns]
    if missing:
        raise ValueError(f"write_ngsim_text: missing column(s) {missing}")
    n = len(columns["Vehicle_ID"])
    arrays = []
    for name in NGSIM_COLUMNS:
        col = np.asarray(columns[name])
        if col.shape != (n,):
            raise ValueError(f"write_ngsim_text: column {name} has shape {col.shape}, expected ({n},)")
        if name in INTEGER_COLUMNS:
            arrays.append(pa.array(np.rint(col).astype(np.int64)))
        else:
            arrays.append(pa.array(np.round(col.astype(np.float64), 3)))
    table = pa.table(arrays, names=list(NGSIM_COLUMNS))
    options = pacsv.WriteOptions(include_header=False, delimiter=" ", quoting_style="none")
    with atomic_path(path) as tmp:
        pacsv.write_csv(table, tmp, options)


# ---- Deo .mat -----------------------------------------------------------------------------------

def _deo_ids(names: list[str]) -> list[int]:
    """Dataset id per recording: Deo's 1–6 when the names are the six NGSIM periods, else 1…n."""
    known = {f"{loc}-{period}": i + 1 for i, (loc, period) in enumerate(NGSIM_PERIODS)}
    ids = [known[n] for n in names if n in known]
    if len(ids) == len(names) and len(set(ids)) == len(ids):
        return ids
    return list(range(1, len(names) + 1))


def write_deo_mat(dataset: Any, out_dir: str | Path, layout: str = "deo", compress: bool = True) -> list[Path]:
    """Write a prepared dataset as ``TrainSet.mat``, ``ValSet.mat``, ``TestSet.mat`` (feet, 10 Hz).

    ``traj`` holds the split's samples with Deo's labels (lat 1 keep, 2 left, 3 right; lon in "deo"
    1 normal, 2 braking; in "toolbox" 1 constant, 2 slowing, 3 speeding) and the dataset's grid
    neighbours; ``tracks`` holds the tracks of the split's vehicles *and* of their grid neighbours
    (so the reference loader finds every neighbour). ``compress``: zlib, as MATLAB's default -v7
    files (about half the write time at NGSIM scale). Returns the paths written.
    """
    import scipy.io  # here, not at import: ~0.2 s, and simulate imports this module for the NGSIM text writer

    if layout not in LAYOUT_COLUMNS:
        raise InputError(layout, f"unknown layout {layout!r}; expected one of {', '.join(LAYOUT_COLUMNS)}")
    out_dir = Path(out_dir)
    tracks = {k: np.asarray(v) for k, v in dataset.tracks.items()}
    recs = dataset.recordings
    ids = np.asarray(_deo_ids([r.name for r in recs]), dtype=np.int64)
    rec_json = [dict(r.to_json(), dataset_id=int(i)) for r, i in zip(recs, ids)]
    for entry in rec_json:
        entry.pop("extra", None)
    meta = json.dumps({"trajpool": "deo_mat export", "layout": layout, "recordings": rec_json})
    samples = dataset.samples
    lo, hi = dataset.neighbour_range("grid")
    lo, hi = np.asarray(lo, np.int64), np.asarray(hi, np.int64)
    nb_row = np.asarray(dataset.neighbours["row"], np.int64)
    nb_cell = np.asarray(dataset.neighbours["cell"], np.int64)
    row = np.asarray(samples["row"], np.int64)
    split = np.asarray(samples["split"], np.int64)
    ds_of_row = ids[np.asarray(tracks["recording"], np.int64)]
    veh_of_row = np.asarray(tracks["vehicle"], np.int64)
    # rows grouped per (dataset, vehicle): the tracks cells
    gorder = np.lexsort((tracks["frame"], veh_of_row, ds_of_row))
    gkey = (ds_of_row[gorder] << 32) | veh_of_row[gorder]
    gstart = np.flatnonzero(np.append(True, gkey[1:] != gkey[:-1]))
    gend = np.append(gstart[1:], len(gorder))
    n_ds, n_veh = int(ids.max(initial=0)), int(veh_of_row.max(initial=0))
    written = []
    for code, file_name in enumerate(SPLIT_FILES.values()):
        sidx = np.flatnonzero(split == code)
        counts = hi[sidx] - lo[sidx]
        ent = np.repeat(lo[sidx], counts) + (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts))
        ent_sample = np.repeat(np.arange(len(sidx)), counts)
        grid = np.zeros((len(sidx), NUM_GRID))
        valid = nb_cell[ent] >= 0
        grid[ent_sample[valid], nb_cell[ent][valid]] = veh_of_row[nb_row[ent][valid]]
        r = row[sidx]
        lat = np.asarray(samples["lat"], np.int64)[sidx] + 1
        lon_tp = np.asarray(samples["lon"], np.int64)[sidx]
        lon = lon_tp + 1 if layout == "toolbox" else np.where(lon_tp == 1, 2, 1)
        head = [ds_of_row[r], veh_of_row[r], tracks["frame"][r], tracks["x"][r] / FT, tracks["y"][r] / FT,
                tracks["lane"][r]]
        if layout == "toolbox":
            head += [tracks["accel"][r] / FT, tracks["speed"][r] / FT]
        traj = np.column_stack([np.asarray(c, np.float64) for c in head + [lat, lon]] + [grid])
        # vehicles whose tracks this file needs: its egos and their grid neighbours
        need_rows = np.concatenate([r, nb_row[ent][valid]])
        need = np.unique((ds_of_row[need_rows] << 32) | veh_of_row[need_rows])
        pick = np.flatnonzero(np.isin(gkey[gstart], need))
        cells = np.empty((n_ds, n_veh), dtype=object)
        lanes = np.empty((n_ds, n_veh), dtype=object)
        cells.fill(np.zeros((0, 0)))
        lanes.fill(np.zeros((0, 0)))
        for g in pick:  # one iteration per track
            rr = gorder[gstart[g]:gend[g]]
            d, v = int(ds_of_row[rr[0]]), int(veh_of_row[rr[0]])
            parts = [tracks["frame"][rr], tracks["x"][rr] / FT, tracks["y"][rr] / FT]
            if layout == "toolbox":
                parts.append(tracks["speed"][rr] / FT)
            cells[d - 1, v - 1] = np.vstack([np.asarray(p, np.float64) for p in parts])
            lanes[d - 1, v - 1] = np.asarray(tracks["lane"][rr], np.float64)[None, :]
        path = out_dir / file_name
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                scipy.io.savemat(fh, {"traj": traj, "tracks": cells, "trajpool_lane": lanes,
                                      "trajpool_meta": meta}, do_compression=compress)
        log.info("wrote %s: %d samples, %d tracks (%s layout)", path, len(sidx), len(pick), layout)
        written.append(path)
    return written
