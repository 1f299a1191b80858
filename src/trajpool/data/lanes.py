"""Lane context of each row, estimated from the tracks themselves (beyond the paper).

Why: every representation is relative to the ego at t, so a model cannot see where in its lane the
ego is, nor whether there is a lane to change into — the two things a driver's lane change depends on
most. No data set of this field ships lane geometry in the same form (NGSIM has lane ids and x, highD
lane markings, Deo's .mat lane ids only), but all have a lane id per row, so the geometry is estimated
from the rows: the centre of lane l in a longitudinal bin of ``bin_m`` metres is the median lateral
position of the rows in that lane and bin (recorded vehicles drive near lane centres; the few in the
middle of a change shift a median little). Nothing here uses labels or the future of any row: it is
the road's map, read from where vehicles drive.

``lane_context`` gives, per row, its offset from its lane's centre (m, positive to the right), the lanes
to its left and to its right (counted among the lanes present in its bin, capped at ``MAX_LANES``),
and the same for the bins ahead with whether its own lane goes on (``COLUMNS``). Lane ids follow
SPEC §1: lane 1 is the leftmost, ids grow to the right; y grows in the direction of travel.
"""

from __future__ import annotations

import numpy as np

AHEAD_BINS = 2  # bins along the road ahead whose lanes are described too
COLUMNS = ("offset", "left", "right") + tuple(f"{c}_ahead{k}" for k in range(1, AHEAD_BINS + 1)
                                              for c in ("own", "left", "right"))
CONTEXT_DIM = len(COLUMNS)
MAX_LANES = 2  # lanes beyond the adjacent two do not change what a driver can do next
BIN_M = 50.0  # m, longitudinal bin of the lane-centre estimate
MIN_ROWS = 20  # rows of a lane in a bin for it to count as present there


def _keys(rec: np.ndarray, ybin: np.ndarray, lane: np.ndarray) -> np.ndarray:
    """One int64 per (recording, bin, lane), ordered as the tuple (bins and lanes shifted ≥ 0)."""
    rec, ybin, lane = rec.astype(np.int64), ybin.astype(np.int64), lane.astype(np.int64)
    return (rec << 40) | ((ybin + (1 << 23)) << 16) | (lane + (1 << 15))


def _row_keys(rec: np.ndarray, lane: np.ndarray, y: np.ndarray, bin_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(y bin, key) of every row."""
    ybin = np.floor(np.asarray(y, dtype=np.float64) / bin_m).astype(np.int64)
    return ybin, _keys(np.asarray(rec), ybin, np.asarray(lane))


def _centres(key: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(unique keys sorted, median x of each key, rows of each key) of the rows' keys."""
    order = np.lexsort((np.asarray(x), key))
    k_sorted, x_sorted = key[order], np.asarray(x, dtype=np.float64)[order]
    starts = np.flatnonzero(np.r_[True, k_sorted[1:] != k_sorted[:-1]])
    counts = np.diff(np.r_[starts, len(k_sorted)])
    lo, hi = starts + (counts - 1) // 2, starts + counts // 2  # the median's two middle rows
    return k_sorted[starts], 0.5 * (x_sorted[lo] + x_sorted[hi]), counts


def lane_centres(rec: np.ndarray, lane: np.ndarray, x: np.ndarray, y: np.ndarray, bin_m: float = BIN_M
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(unique keys sorted, median x of each key, rows of each key) over (recording, y bin, lane)."""
    return _centres(_row_keys(rec, lane, y, bin_m)[1], x)


def _lanes_in_bin(present: np.ndarray, rec: np.ndarray, ybin: np.ndarray, lane: np.ndarray,
                  key: np.ndarray | None = None):
    """Per row, among the lanes present in bin ``ybin``: (lanes left of ``lane``, lanes right of it,
    whether ``lane`` itself is present, lanes in the bin). ``key``: the rows' (rec, ybin, lane) keys
    when the caller has them."""
    first = np.full_like(lane, -(1 << 15))  # below every lane id: the bin's first key
    lo, hi = np.searchsorted(present, _keys(rec, ybin, first)), np.searchsorted(present, _keys(rec, ybin + 1, first))
    key = _keys(rec, ybin, lane) if key is None else key
    own = np.searchsorted(present, key)  # the first present lane with an id ≥ the row's
    own_present = (own < len(present)) & (present[np.minimum(own, len(present) - 1)] == key)
    return own - lo, hi - own - own_present, own_present, hi - lo


def lane_context(rec: np.ndarray, lane: np.ndarray, x: np.ndarray, y: np.ndarray, bin_m: float = BIN_M,
                 min_rows: int = MIN_ROWS) -> np.ndarray:
    """(N, CONTEXT_DIM) float32 per row (``COLUMNS``): the offset from its lane centre (m, + right);
    the lanes to its left and right in its bin; then for each of the next ``AHEAD_BINS`` bins along
    the road whether its lane goes on there (a lane that ends: a merge ahead) and the lanes to its left
    and right there (a lane that begins: an exit or an added lane). Past the recorded section's end
    the road is taken to go on as it is."""
    n = len(x)
    out = np.zeros((n, CONTEXT_DIM), dtype=np.float32)
    if n == 0:
        return out
    rec, lane = np.asarray(rec).astype(np.int64), np.asarray(lane).astype(np.int64)
    ybin, row_key = _row_keys(rec, lane, y, bin_m)
    keys, centre, counts = _centres(row_key, x)
    out[:, 0] = np.asarray(x, dtype=np.float64) - centre[np.searchsorted(keys, row_key)]
    present = keys[counts >= min_rows]
    left, right, own, _ = _lanes_in_bin(present, rec, ybin, lane, row_key)
    out[:, 1], out[:, 2] = np.minimum(left, MAX_LANES), np.minimum(right, MAX_LANES)
    for k in range(1, AHEAD_BINS + 1):
        l_k, r_k, own_k, n_k = _lanes_in_bin(present, rec, ybin + k, lane)
        beyond = n_k == 0  # past the recorded section
        col = 3 * k
        out[:, col] = np.where(beyond, own, own_k)
        out[:, col + 1] = np.minimum(np.where(beyond, left, l_k), MAX_LANES)
        out[:, col + 2] = np.minimum(np.where(beyond, right, r_k), MAX_LANES)
    return out
