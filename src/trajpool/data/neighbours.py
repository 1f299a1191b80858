"""Grid and distance neighbourhoods of every sample (SPEC §3), found without per-sample Python.

Candidates (rows with a full 16-point history) are sorted by one float key,
``group · span + (y − y_min)`` with group = (recording, frame); each ego's candidates are then one
``searchsorted`` window of ±max(d_lon, 90 ft) in that order. The windows are expanded into pairs in
chunks (bounded memory at NGSIM scale), filtered exactly, reduced to one vehicle per grid cell, and
written as CSR arrays. Within a sample the entries are ordered *grid only*, *both*, *distance only*
(each by cell, then Δy), so each neighbourhood is one contiguous range:
grid = [offsets[s], grid_end[s]), distance = [dist_start[s], offsets[s+1]).

Causality (SPEC §4): who is a neighbour of a sample at t, its cell and its order depend on the rows
at frame t only (positions and lanes at t; a candidate needs its 30 frames of history, which lie
before t). The sort key's offsets (the table's min y and span) come from all rows, but they only
shift the key: vehicles of one frame keep their order by y, except two whose y agree to ~1e-8 m,
which may tie differently (then the row order decides).
"""

from __future__ import annotations

import logging
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from trajpool.constants import FT, GRID_ROWS

log = logging.getLogger(__name__)

GRID_HALF_FT = 90.0  # grid kept for |Δy| < 90 ft
CELL_FT = 15.0
EGO_CELL = 1 * GRID_ROWS + GRID_ROWS // 2  # same lane, row 6 (Δy ≈ 0): never a neighbour
_EPS_FT = 1e-6  # tolerance at cell edges (inputs are given to 1e-3 ft)
_EPS_M = 1e-6
CHUNK_PAIRS = 131072  # candidate pairs expanded at a time (cache-sized chunks are ~2x faster)


def grid_cell(dx_lane: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """Grid cell col·13 + row for a lane offset (-1 left, 0 same, +1 right) and Δy (m); -1 outside.

    row = floor((Δy + 90 ft) / 15 ft + ½) (round half up), kept when |Δy| < 90 ft and |lane offset| ≤ 1.
    The ego's own cell (same lane, row 6) is reported like any other; callers exclude it.
    """
    dy_ft = np.asarray(dy, dtype=np.float64) / FT
    row = np.floor((dy_ft + GRID_HALF_FT) / CELL_FT + 0.5 + _EPS_FT).astype(np.int64)
    ok = (np.abs(dy_ft) < GRID_HALF_FT - _EPS_FT) & (np.abs(dx_lane) <= 1)
    return np.where(ok, (np.asarray(dx_lane, dtype=np.int64) + 1) * GRID_ROWS + row, -1)


def find_neighbours(recording: np.ndarray, frame: np.ndarray, x: np.ndarray, y: np.ndarray,
                    lane: np.ndarray, candidate: np.ndarray, sample_rows: np.ndarray,
                    d_lat: float, d_lon: float) -> dict[str, np.ndarray]:
    """CSR neighbour arrays of ``sample_rows`` (S,) among the rows where ``candidate`` (N,) is True.

    Positions in metres. Returns ``offsets`` (S+1,) int64, ``grid_end`` (S,) int64, ``dist_start``
    (S,) int64, and per entry ``row`` (neighbour's row at t, int32), ``cell`` (int8 grid cell or -1
    when the entry is not the grid neighbour of a cell) and ``dist`` (bool: in the distance
    neighbourhood |Δx| ≤ d_lat, |Δy| ≤ d_lon).
    """
    sample_rows = np.asarray(sample_rows, dtype=np.int64)
    n_samples = len(sample_rows)
    cand = np.flatnonzero(candidate).astype(np.int64)
    empty = {"offsets": np.zeros(n_samples + 1, np.int64), "grid_end": np.zeros(n_samples, np.int64),
             "dist_start": np.zeros(n_samples, np.int64), "row": np.zeros(0, np.int32),
             "cell": np.zeros(0, np.int8), "dist": np.zeros(0, bool)}
    if n_samples == 0 or len(cand) == 0:
        return empty
    half = max(d_lon, GRID_HALF_FT * FT) + 1e-3  # window half-length, m (margin; exact filter below)
    f0 = int(frame.min())
    n_frames = int(frame.max()) - f0 + 1
    y0 = float(np.min(y))
    span = float(np.max(y)) - y0 + 2 * half + 1.0

    def key(r: np.ndarray) -> np.ndarray:
        group = recording[r].astype(np.float64) * n_frames + (frame[r] - f0)
        return group * span + (y[r] - y0)

    ckey = key(cand)
    order = np.argsort(ckey, kind="stable")
    cand, ckey = cand[order], ckey[order]
    # Windows of every candidate, with sorted queries (fast), then looked up for the samples (every
    # sample row has a full history, so it is a candidate).
    lo_c = np.searchsorted(ckey, ckey - half, side="left")
    hi_c = np.searchsorted(ckey, ckey + half, side="right")
    where = np.full(len(frame), -1, dtype=np.int64)
    where[cand] = np.arange(len(cand))
    at = where[sample_rows]
    if (at < 0).any():
        raise ValueError("every sample row needs a full history (be a candidate)")
    lo, hi = lo_c[at], hi_c[at]
    counts = hi - lo

    cx, cy, clane = x[cand], y[cand], lane[cand].astype(np.int64)  # contiguous in window order
    ego = (x[sample_rows], y[sample_rows], lane[sample_rows].astype(np.int64), sample_rows)
    cum = np.cumsum(counts)
    bounds, s0 = [], 0
    while s0 < n_samples:
        base = cum[s0 - 1] if s0 else 0
        s1 = int(np.searchsorted(cum, base + CHUNK_PAIRS, side="right"))
        s1 = min(max(s1, s0 + 1), n_samples)
        bounds.append((s0, s1))
        s0 = s1
    # chunks are independent and numpy releases the GIL in its array loops: a thread per core
    workers = min(len(bounds), os.cpu_count() or 1)
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="trajpool-nbr") as pool:
        parts = list(pool.map(lambda b: _chunk(b[0], b[1], lo, counts, cand, cx, cy, clane, ego, d_lat, d_lon),
                              bounds))
    cat = np.concatenate([p["cat"] for p in parts])
    out_rows = np.concatenate([p["row"] for p in parts])
    cell = np.concatenate([p["cell"] for p in parts])
    n0 = np.concatenate([p["n0"] for p in parts])
    n1 = np.concatenate([p["n1"] for p in parts])
    total = np.concatenate([p["total"] for p in parts])
    offsets = np.zeros(n_samples + 1, np.int64)
    np.cumsum(total, out=offsets[1:])
    log.debug("neighbours: %d samples, %d window pairs, %d entries", n_samples, int(cum[-1]), len(out_rows))
    return {"offsets": offsets, "grid_end": offsets[:-1] + n0 + n1, "dist_start": offsets[:-1] + n0,
            "row": out_rows, "cell": cell, "dist": cat >= 1}


def _chunk(s0: int, s1: int, lo: np.ndarray, counts: np.ndarray, cand: np.ndarray, cx: np.ndarray,
           cy: np.ndarray, clane: np.ndarray, ego: tuple[np.ndarray, ...], d_lat: float,
           d_lon: float) -> dict[str, np.ndarray]:
    """Entries of samples s0…s1-1, sorted by (sample, category, cell, Δy)."""
    c = counts[s0:s1]
    total = int(c.sum())
    first = np.cumsum(c) - c
    pos = np.repeat(lo[s0:s1] - first, c) + np.arange(total, dtype=np.int64)
    sample = np.repeat(np.arange(s0, s1, dtype=np.int64), c)
    dx = cx[pos] - ego[0][sample]
    dl = clane[pos] - ego[2][sample]
    # cheap pre-filter: only adjacent lanes (grid) or laterally close vehicles (distance) survive
    sel = np.flatnonzero((np.abs(dl) <= 1) | (np.abs(dx) <= d_lat + _EPS_M))
    pos, dx, dl, sample = pos[sel], dx[sel], dl[sel], sample[sel]
    nrow = cand[pos]
    sel = np.flatnonzero(nrow != ego[3][sample])  # not the ego itself
    pos, dx, dl, sample, nrow = pos[sel], dx[sel], dl[sel], sample[sel], nrow[sel]
    dy = cy[pos] - ego[1][sample]
    in_dist = (np.abs(dx) <= d_lat + _EPS_M) & (np.abs(dy) <= d_lon + _EPS_M)
    cell = grid_cell(dl, dy)
    in_grid = (cell >= 0) & (cell != EGO_CELL)
    # One vehicle per cell: the one closest to the cell centre (ties: the first in Δy order).
    gi = np.flatnonzero(in_grid)
    gcell = cell[gi]
    off_centre = np.abs(dy[gi] / FT - (gcell % GRID_ROWS - GRID_ROWS // 2) * CELL_FT)  # ≤ 7.5 ft
    group = sample[gi] * 40 + gcell
    o = np.argsort(group + off_centre / 16.0, kind="stable")
    g_sorted = group[o]
    first_in_cell = np.ones(len(o), dtype=bool)
    first_in_cell[1:] = g_sorted[1:] != g_sorted[:-1]
    winner = np.zeros(len(sample), dtype=bool)
    winner[gi[o[first_in_cell]]] = True
    keep = winner | in_dist
    cat = np.where(winner, np.where(in_dist, 1, 0), 2)[keep]
    sample, nrow = sample[keep], nrow[keep]
    cell = np.where(winner, cell, -1)[keep]
    # entries are in Δy order within each sample already; a stable sort keeps it within (cat, cell)
    o = np.argsort((sample * 3 + cat) * 40 + (cell + 1), kind="stable")
    local = sample - s0
    n = s1 - s0
    row_dtype = np.int32 if len(cand) and cand[-1] < 2**31 else np.int64
    return {"cat": cat[o].astype(np.int8), "row": nrow[o].astype(row_dtype), "cell": cell[o].astype(np.int8),
            "n0": np.bincount(local[cat == 0], minlength=n), "n1": np.bincount(local[cat == 1], minlength=n),
            "total": np.bincount(local, minlength=n)}
