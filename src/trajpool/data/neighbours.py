"""Grid and distance neighbourhoods of every sample (docs/reference.md §3), found without per-sample Python.

Candidates (rows with a full 16-point history) are sorted by one float key,
``group · span + (y − y_min)`` with group = (recording, frame); each ego's candidates are then one
``searchsorted`` window of ±max(d_lon, 90 ft) in that order. The windows are expanded into pairs in
chunks (bounded memory at NGSIM scale), filtered exactly, reduced to one vehicle per grid cell, and
written as CSR arrays. Within a sample the entries are ordered *grid only*, *both*, *distance only*
(each by cell, then Δy), so each neighbourhood is one contiguous range:
grid = [offsets[s], grid_end[s]), distance = [dist_start[s], offsets[s+1]).

Causality (docs/reference.md §4): who is a neighbour of a sample at t, its cell and its order depend on the rows
at frame t only (positions and lanes at t; a candidate needs its 30 frames of history, which lie
before t). The sort key's offsets (the table's min y and span) come from all rows, but they only
shift the key: vehicles of one frame keep their order by y, except two whose y agree to ~1e-8 m,
which may tie differently (then the row order decides).
"""

from __future__ import annotations

import logging
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from trajpool.constants import FT, GRID_ROWS
from trajpool.runtime import available_cpus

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
    return _grid_cell_ft(dx_lane, np.asarray(dy, dtype=np.float64) / FT)


def _grid_cell_ft(dx_lane: np.ndarray, dy_ft: np.ndarray) -> np.ndarray:
    """``grid_cell`` with Δy already in feet (float64)."""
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
    empty: dict[str, np.ndarray] = {
        "offsets": np.zeros(n_samples + 1, np.int64), "grid_end": np.zeros(n_samples, np.int64),
        "dist_start": np.zeros(n_samples, np.int64), "row": np.zeros(0, np.int32),
        "cell": np.zeros(0, np.int8), "dist": np.zeros(0, bool)}
    if n_samples == 0 or len(cand) == 0:
        return empty
    half = max(d_lon, GRID_HALF_FT * FT) + 1e-3  # window half-length, m (margin; exact filter below)
    row_dtype = np.int32 if cand[-1] < 2**31 else np.int64  # cand ascends here: its last is its largest
    cand, lo, counts, at = _windows(recording, frame, y, cand, sample_rows, half)
    # contiguous in window order; lanes as int32 (an int16 difference can overflow int16, never int32)
    cx, cy, clane = x[cand], y[cand], lane[cand].astype(np.int32)
    ego = (x[sample_rows], y[sample_rows], lane[sample_rows].astype(np.int32), at)
    bounds, n_pairs = _chunk_bounds(counts)
    # per sample: entries that are grid only, both, in all; each chunk fills its own slice
    n0, n1, total = (np.empty(n_samples, np.int64) for _ in range(3))
    # chunks are independent and numpy releases the GIL in its array loops: a thread per core
    workers = min(len(bounds), available_cpus())
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="trajpool-nbr") as pool:
        # F821: ruff takes the `del` below for one before the lambda runs (it runs inside the pool)
        parts = list(pool.map(lambda b: _chunk(b[0], b[1], lo, counts, cand, cx, cy, clane, ego,  # noqa: F821
                                               d_lat, d_lon, row_dtype, (n0, n1, total)), bounds))
    del lo, counts, cx, cy, clane, ego
    out_rows = np.concatenate([p[0] for p in parts])
    cell = np.concatenate([p[1] for p in parts])
    dist = np.concatenate([p[2] for p in parts])
    del parts
    offsets = np.zeros(n_samples + 1, np.int64)
    np.cumsum(total, out=offsets[1:])
    log.debug("neighbours: %d samples, %d window pairs, %d entries", n_samples, n_pairs, len(out_rows))
    dist_start = offsets[:-1] + n0
    return {"offsets": offsets, "grid_end": np.add(dist_start, n1, out=n1), "dist_start": dist_start,
            "row": out_rows, "cell": cell, "dist": dist}


def _windows(recording: np.ndarray, frame: np.ndarray, y: np.ndarray, cand: np.ndarray, sample_rows: np.ndarray,
             half: float) -> tuple[np.ndarray, ...]:
    """The candidates ``cand`` (ascending rows) in window order, sorted by the key of the module doc, and per
    sample its window [lo, lo + counts) of ±``half`` m in that order and its own position ``at`` in it."""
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
    del order
    # Windows of every candidate, with sorted queries (fast), then looked up for the samples (every
    # sample row has a full history, so it is a candidate).
    lo_c = np.searchsorted(ckey, ckey - half, side="left")
    hi_c = np.searchsorted(ckey, ckey + half, side="right")
    del ckey
    where = np.full(len(frame), -1, dtype=np.int64)
    where[cand] = np.arange(len(cand))
    at = where[sample_rows]  # each sample's own position in window order
    del where
    if (at < 0).any():
        raise ValueError("every sample row needs a full history (be a candidate)")
    lo = lo_c[at]
    counts = hi_c[at] - lo
    return cand, lo, counts, at


def _chunk_bounds(counts: np.ndarray) -> tuple[list[tuple[int, int]], int]:
    """Consecutive sample ranges [s0, s1) of about ``CHUNK_PAIRS`` window pairs each (at least one sample);
    the number of pairs in all."""
    n_samples = len(counts)
    cum = np.cumsum(counts)
    bounds, s0 = [], 0
    while s0 < n_samples:
        base = cum[s0 - 1] if s0 else 0
        s1 = int(np.searchsorted(cum, base + CHUNK_PAIRS, side="right"))
        s1 = min(max(s1, s0 + 1), n_samples)
        bounds.append((s0, s1))
        s0 = s1
    return bounds, int(cum[-1])


def _chunk(s0: int, s1: int, lo: np.ndarray, counts: np.ndarray, cand: np.ndarray, cx: np.ndarray,
           cy: np.ndarray, clane: np.ndarray, ego: tuple[np.ndarray, ...], d_lat: float, d_lon: float,
           row_dtype: type, per_sample: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
    """Entries (row, cell, dist) of samples s0…s1-1, sorted by (sample, category, cell, Δy); their
    counts (grid only, both, all) go into ``per_sample``'s slice s0:s1. ``ego``: the samples'
    x, y, lane and own position in window order."""
    c = counts[s0:s1]
    total = int(c.sum())
    first = np.cumsum(c) - c
    pos = np.repeat(lo[s0:s1] - first, c) + np.arange(total, dtype=np.int64)
    dx = cx[pos] - np.repeat(ego[0][s0:s1], c)
    dl = clane[pos] - np.repeat(ego[2][s0:s1], c)
    # cheap pre-filter: only adjacent lanes (grid) or laterally close vehicles (distance) survive,
    # and never the ego itself
    keep = (np.abs(dl) <= 1) | (np.abs(dx) <= d_lat + _EPS_M)
    keep &= pos != np.repeat(ego[3][s0:s1], c)
    sel = np.flatnonzero(keep)
    del keep
    sample = np.repeat(np.arange(s0, s1, dtype=np.int64), c)[sel]
    pos, dx, dl = pos[sel], dx[sel], dl[sel]
    del sel
    nrow = cand[pos]
    dy = cy[pos] - ego[1][sample]
    in_dist = (np.abs(dx) <= d_lat + _EPS_M) & (np.abs(dy) <= d_lon + _EPS_M)
    dy_ft = dy / FT
    cell = _grid_cell_ft(dl, dy_ft)
    in_grid = (cell >= 0) & (cell != EGO_CELL)
    # One vehicle per cell: the one closest to the cell centre (ties: the first in Δy order).
    gi = np.flatnonzero(in_grid)
    gcell = cell[gi]
    off_centre = np.abs(dy_ft[gi] - (gcell % GRID_ROWS - GRID_ROWS // 2) * CELL_FT)  # ≤ 7.5 ft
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
    n0, n1, n_all = per_sample
    n0[s0:s1] = np.bincount(local[cat == 0], minlength=n)
    n1[s0:s1] = np.bincount(local[cat == 1], minlength=n)
    n_all[s0:s1] = np.bincount(local, minlength=n)
    return nrow[o].astype(row_dtype), cell[o].astype(np.int8), cat[o] >= 1
