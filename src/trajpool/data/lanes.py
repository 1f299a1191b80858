"""Lane context of each row, estimated from the tracks themselves (beyond the paper).

Why: every representation is relative to the ego at t, so a model cannot see where in its lane the
ego is, nor whether there is a lane to change into — the two things a driver's lane change depends on
most. No data set of this field ships lane geometry in the same form (NGSIM has lane ids and x, highD
lane markings, Deo's .mat lane ids only), but all have a lane id per row, so the geometry is estimated
from the rows: the centre of lane l in a longitudinal bin of ``bin_m`` metres is the median lateral
position of the rows in that lane and bin (recorded vehicles drive near lane centres; the few in the
middle of a change shift a median little). Nothing here uses labels or the future of any row: it is
the road's map, read from where vehicles drive.

``lane_context`` gives, per row, (offset from its lane's centre in m, positive to the right;
lanes to its left, lanes to its right, each counted among the lanes present in its bin and capped
at ``MAX_LANES``). Lane ids follow SPEC §1: lane 1 is the leftmost, ids grow to the right.
"""

from __future__ import annotations

import numpy as np

CONTEXT_DIM = 3  # offset, lanes to the left, lanes to the right
MAX_LANES = 2  # lanes beyond the adjacent two do not change what a driver can do next
BIN_M = 50.0  # m, longitudinal bin of the lane-centre estimate
MIN_ROWS = 20  # rows of a lane in a bin for it to count as present there


def _keys(rec: np.ndarray, ybin: np.ndarray, lane: np.ndarray) -> np.ndarray:
    """One int64 per (recording, bin, lane), ordered as the tuple (bins and lanes shifted ≥ 0)."""
    rec, ybin, lane = rec.astype(np.int64), ybin.astype(np.int64), lane.astype(np.int64)
    return (rec << 40) | ((ybin + (1 << 23)) << 16) | (lane + (1 << 15))


def lane_centres(rec: np.ndarray, lane: np.ndarray, x: np.ndarray, y: np.ndarray, bin_m: float = BIN_M
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(unique keys sorted, median x of each key, rows of each key) over (recording, y bin, lane)."""
    ybin = np.floor(np.asarray(y, dtype=np.float64) / bin_m).astype(np.int64)
    key = _keys(np.asarray(rec), ybin, np.asarray(lane))
    order = np.lexsort((np.asarray(x), key))
    k_sorted, x_sorted = key[order], np.asarray(x, dtype=np.float64)[order]
    starts = np.flatnonzero(np.r_[True, k_sorted[1:] != k_sorted[:-1]])
    counts = np.diff(np.r_[starts, len(k_sorted)])
    lo, hi = starts + (counts - 1) // 2, starts + counts // 2  # the median's two middle rows
    return k_sorted[starts], 0.5 * (x_sorted[lo] + x_sorted[hi]), counts


def lane_context(rec: np.ndarray, lane: np.ndarray, x: np.ndarray, y: np.ndarray, bin_m: float = BIN_M,
                 min_rows: int = MIN_ROWS) -> np.ndarray:
    """(N, 3) float32 per row: offset from the lane centre (m, + right), lanes left, lanes right."""
    n = len(x)
    out = np.zeros((n, CONTEXT_DIM), dtype=np.float32)
    if n == 0:
        return out
    rec, lane = np.asarray(rec).astype(np.int64), np.asarray(lane).astype(np.int64)
    keys, centre, counts = lane_centres(rec, lane, x, y, bin_m)
    ybin = np.floor(np.asarray(y, dtype=np.float64) / bin_m).astype(np.int64)
    row_key = _keys(rec, ybin, lane)
    pos = np.searchsorted(keys, row_key)  # every row's key is in ``keys``
    out[:, 0] = np.asarray(x, dtype=np.float64) - centre[pos]
    present = keys[counts >= min_rows]
    bin_lo = np.searchsorted(present, _keys(rec, ybin, np.zeros_like(lane) - (1 << 15)))  # first lane of the bin
    bin_hi = np.searchsorted(present, _keys(rec, ybin + 1, np.zeros_like(lane) - (1 << 15)))
    own = np.searchsorted(present, row_key)  # first present lane with id ≥ the row's
    own_present = (own < len(present)) & (present[np.minimum(own, len(present) - 1)] == row_key)
    out[:, 1] = np.minimum(own - bin_lo, MAX_LANES)
    out[:, 2] = np.minimum(bin_hi - own - own_present, MAX_LANES)
    return out
