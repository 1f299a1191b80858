"""Sample indices → ``Batch`` of padded CPU tensors, by row-index arithmetic only: gather → augment → encode.

Tracks are stored as consecutive frames, so a sample at row r has its history at rows
r−30, r−28, …, r and its future at r+2 … r+50 (masked beyond ``fut_frames``); a neighbour at row n
has its history at n−30 … n. ``BatchAssembler.gather`` is therefore one gather from a packed per-row
array (x, y relative to a per-recording origin, speed, heading; float32), no per-sample Python and no
search, into a ``Gathered``; augmentations (objects, applied in order; evaluation takes none) act on
it; ``encode`` then computes the features (docs/reference.md §4: ``features.representations`` and
``features.frames``) on whole arrays, for the real neighbours only, and scatters them into the padded
(B, K) layout.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np
import torch

from trajpool.constants import DOWNSAMPLE, FUT_FRAMES, HIST_FRAMES, HIST_LEN
from trajpool.data.batch_types import Batch
from trajpool.errors import TrajpoolError
from trajpool.features import FeatureConfig
from trajpool.features.frames import longitudinal_speed, moving_shift
from trajpool.features.representations import representation

HIST_OFFSETS = np.arange(-HIST_FRAMES, 1, DOWNSAMPLE, dtype=np.int64)  # (16,) −30 … 0
FUT_OFFSETS = np.arange(DOWNSAMPLE, FUT_FRAMES + 1, DOWNSAMPLE, dtype=np.int64)  # (25,) 2 … 50
_TOL = 1e-6
T = HIST_LEN - 1  # index of the point at t in a gathered track


@dataclass
class Gathered:
    """One batch's rows before any feature: what an augmentation may change.

    ``ego`` (B, 41, 4) and ``nbr`` (E, 16, 4) hold x, y (m, relative to the recording's origin), speed
    (m/s) and heading (rad) at the ego's history t−30 … t and future t+2 … t+50 and at each neighbour
    entry's history t−30 … t; ``owner`` (E,) is the sample of each neighbour entry, ``slot`` (E,) its
    place in the (B · k) padding and ``cell`` (E,) its grid cell (−1 outside the grid). Labels and the
    lane context are per sample.
    """

    index: np.ndarray  # (B,) sample indices in the dataset
    rows: np.ndarray  # (B,) track row of each sample at t
    ego: np.ndarray  # (B, 41, 4)
    nbr: np.ndarray  # (E, 16, 4)
    owner: np.ndarray  # (E,)
    slot: np.ndarray  # (E,)
    cell: np.ndarray  # (E,)
    k: int  # neighbour slots per sample
    fut_mask: np.ndarray  # (B, 25) bool
    lat: np.ndarray  # (B,) int64
    lon: np.ndarray  # (B,) int64
    cls: np.ndarray  # (B,) int64
    context: np.ndarray | None  # (B, 9) float32 lane context, with ``FeatureConfig.lane_context``


class Augmentation(Protocol):
    """A training augmentation: ``augmentation(gathered, rng) -> gathered`` (in place or a new one),
    acting on positions, speeds, headings, cells and labels before any feature is computed, so r, φ and
    Vr follow it consistently. ``rng`` is the batch's generator, a pure function of where training
    stands, so a resumed run augments exactly as an uninterrupted one."""

    def __call__(self, gathered: Gathered, rng: np.random.Generator) -> Gathered: ...


class BatchAssembler:
    """``assembler(indices[, rng]) -> Batch`` for a ``Dataset`` (``data/dataset.py``) and a ``FeatureConfig``."""

    def __init__(self, dataset, feature_config: FeatureConfig | None = None,
                 augmentations: Sequence[Augmentation] = ()) -> None:
        fc = feature_config or FeatureConfig()
        self.dataset = dataset
        self.config = fc
        self.augmentations = tuple(augmentations)
        self.representation = representation(fc.representation)
        tr = dataset.tracks
        rec = np.asarray(tr["recording"]).astype(np.int64)
        x, y = np.asarray(tr["x"]), np.asarray(tr["y"])
        n = len(x)
        n_rec = int(rec.max()) + 1 if n else 1
        x0, y0 = recording_origins(rec, np.asarray(tr["frame"]), x, y, n_rec)
        pack = np.empty((max(n, 1), 4), dtype=np.float32)  # x, y, speed, heading per row
        if n:
            pack[:, 0] = x - x0[rec]
            pack[:, 1] = y - y0[rec]
            pack[:, 2] = np.asarray(tr["speed"])
            pack[:, 3] = np.asarray(tr["heading"])
        else:
            pack[:] = 0
        self._pack = pack
        self._lane_context = dataset.lane_context if fc.lane_context else None  # (N, CONTEXT_DIM), per row
        s = dataset.samples
        self._rows = np.asarray(s["row"])
        self._fut_frames = np.asarray(s["fut_frames"])
        lo, hi = dataset.neighbour_range(fc.neighbourhood)
        self._lo, self._hi = np.asarray(lo), np.asarray(hi)
        nb = dataset.neighbours
        self._nbr_row = np.asarray(nb["row"]) if len(nb["row"]) else np.zeros(1, np.int64)
        self._nbr_cell = np.asarray(nb["cell"]) if len(nb["cell"]) else np.full(1, -1, np.int8)
        self._labels = {k: np.asarray(v) for k, v in dataset.labels.items()}
        self._narrow = False
        if fc.neighbourhood == "distance":
            prep = dataset.config
            if fc.d_lat > prep.d_lat + _TOL or fc.d_lon > prep.d_lon + _TOL:
                raise TrajpoolError(f"distance neighbourhood d_lat={fc.d_lat}, d_lon={fc.d_lon} is wider than the "
                                    f"dataset was prepared with (d_lat={prep.d_lat}, d_lon={prep.d_lon}); "
                                    "prepare it again with wider d_lat/d_lon")
            self._narrow = fc.d_lat < prep.d_lat - _TOL or fc.d_lon < prep.d_lon - _TOL

    def __len__(self) -> int:
        return int(len(self._rows))

    def __call__(self, indices, rng: np.random.Generator | None = None) -> Batch:
        """Batch of samples ``indices`` (B,) (array, list or tensor of int), augmented with ``rng`` when
        the assembler has augmentations."""
        gathered = self.gather(indices)
        if self.augmentations:
            if rng is None:
                raise ValueError("an assembler with augmentations needs the batch's rng")
            for augmentation in self.augmentations:
                gathered = augmentation(gathered, rng)
        return self.encode(gathered)

    def gather(self, indices) -> Gathered:
        """The rows of samples ``indices``: their histories, futures and neighbours, no features yet."""
        if isinstance(indices, torch.Tensor):
            indices = indices.numpy()
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        b = len(idx)
        rows = self._rows[idx].astype(np.int64)
        lo = self._lo[idx].astype(np.int64)
        cnt = self._hi[idx] - lo
        k = max(int(cnt.max()) if b else 0, 1)
        ne = int(cnt.sum())
        ar = np.arange(ne, dtype=np.int64)
        first = np.cumsum(cnt) - cnt
        owner = np.repeat(np.arange(b, dtype=np.int64), cnt)  # (ne,) sample of each neighbour entry
        slot = owner * k + ar - np.repeat(first, cnt)  # (ne,) slot in the (B·K) padding
        epos = np.repeat(lo - first, cnt) + ar
        nrow = self._nbr_row[epos].astype(np.int64)
        ncell = self._nbr_cell[epos].astype(np.int64)
        if self._narrow:  # narrower distance neighbourhood than prepared: judged at t
            d = np.take(self._pack, nrow, axis=0)[:, :2] - np.take(self._pack, rows[owner], axis=0)[:, :2]
            keep = (np.abs(d[:, 0]) <= self.config.d_lat + _TOL) & (np.abs(d[:, 1]) <= self.config.d_lon + _TOL)
            owner, slot, nrow, ncell = owner[keep], slot[keep], nrow[keep], ncell[keep]
        fmask = FUT_OFFSETS <= self._fut_frames[idx][:, None]  # (B, 25)
        ego_rows = np.concatenate((rows[:, None] + HIST_OFFSETS,
                                   np.where(fmask, rows[:, None] + FUT_OFFSETS, rows[:, None])), axis=1)  # (B, 41)
        gather = np.concatenate((ego_rows.ravel(), (nrow[:, None] + HIST_OFFSETS).ravel()))
        g = np.take(self._pack, gather, axis=0)  # (B·41 + ne·16, 4); ~10x faster than pack[gather]
        lab = self._labels
        return Gathered(
            index=idx, rows=rows, ego=g[: b * 41].reshape(b, 41, 4), nbr=g[b * 41:].reshape(len(nrow), 16, 4),
            owner=owner, slot=slot, cell=ncell, k=k, fut_mask=fmask, lat=lab["lat"][idx].astype(np.int64),
            lon=lab["lon"][idx].astype(np.int64), cls=lab["cls"][idx].astype(np.int64),
            context=self._lane_context[rows] if self._lane_context is not None else None)

    def encode(self, g: Gathered) -> Batch:
        """The features of gathered rows, as the model reads them (numpy only, no torch ops: the batch is
        assembled in a background thread, and a torch op there would start a second OpenMP team that
        fights the training step's for the cores; measured: the step ran at half speed on 2 cores)."""
        b, owner, fmask = len(g.index), g.owner, g.fut_mask
        ge, gn = g.ego, g.nbr
        origin = ge[:, T, :2]  # (B, 2) the ego at t
        v0, h0 = ge[:, T, 2], ge[:, T, 3]
        ego_xy = ge[..., :2] - origin[:, None]  # (B, 41, 2) history then future, relative to O
        n_xy = gn[..., :2] - origin[owner][:, None]  # (ne, 16, 2)
        hist_xy = ego_xy[:, :HIST_LEN]
        fut_xy = ego_xy[:, HIST_LEN:] * fmask[..., None]
        if self.config.representation == "cartesian":
            hist, fut, n_in = hist_xy, fut_xy, n_xy
            if self.config.frame == "moving":
                shift = moving_shift(longitudinal_speed(v0, h0))
                hist, n_in = hist_xy - shift, n_xy - shift[owner]
        else:
            rep = self.representation
            ego_f = rep.encode(ego_xy, ge[..., 2], ge[..., 3], v0[:, None], h0[:, None])  # (B, 41, C)
            n_in = rep.encode(n_xy, gn[..., 2], gn[..., 3], v0[owner][:, None], h0[owner][:, None])
            hist, fut = ego_f[:, :HIST_LEN], ego_f[:, HIST_LEN:] * fmask[..., None]
        c, k = n_in.shape[-1], g.k
        nbr_hist: np.ndarray = np.zeros((b * k, HIST_LEN, c), dtype=np.float32)  # (B·K, …), then (B, K, …)
        nbr_hist[g.slot] = n_in
        nbr_xy: np.ndarray = np.zeros((b * k, HIST_LEN, 2), dtype=np.float32)
        nbr_xy[g.slot] = n_xy
        mask = np.zeros(b * k, dtype=bool)
        mask[g.slot] = True
        cell = np.full(b * k, -1, dtype=np.int64)
        cell[g.slot] = g.cell

        def t(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(a))

        return Batch(
            representation=self.config.representation, hist=t(hist),
            nbr_hist=torch.from_numpy(nbr_hist.reshape(b, k, HIST_LEN, c)),
            nbr_mask=torch.from_numpy(mask.reshape(b, k)),
            nbr_cell=torch.from_numpy(cell.reshape(b, k)), fut=t(fut), fut_mask=torch.from_numpy(fmask),
            hist_xy=t(hist_xy), fut_xy=t(fut_xy), nbr_xy=torch.from_numpy(nbr_xy.reshape(b, k, HIST_LEN, 2)),
            ego_speed=t(v0), ego_heading=t(h0), lat=torch.from_numpy(g.lat), lon=torch.from_numpy(g.lon),
            cls=torch.from_numpy(g.cls), index=torch.from_numpy(g.index.copy()),
            ego_context=torch.from_numpy(g.context) if g.context is not None else None)


def recording_origins(rec: np.ndarray, frame: np.ndarray, x: np.ndarray, y: np.ndarray,
                      n_rec: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-recording origin (n_rec,) of the float32 packed positions: the position of the first row at
    the recording's earliest frame (rows sorted by recording).

    A local origin keeps float32 positions precise (≲ 1e-4 m over NGSIM's 700 m). It must not depend
    on rows after any sample's t (the min over all rows did): the float32 rounding of x − x0 would
    then change an input at t when only later rows change. The earliest frame is ≤ every t.
    """
    x0, y0 = np.zeros(n_rec), np.zeros(n_rec)
    if len(rec) == 0:
        return x0, y0
    first = np.flatnonzero(np.r_[True, rec[1:] != rec[:-1]])
    block = np.cumsum(np.r_[False, rec[1:] != rec[:-1]])  # (N,) recording block of each row
    fmin = np.minimum.reduceat(frame, first)
    at_min = np.flatnonzero(frame == fmin[block])  # ascending, so the first of each block comes first
    ref = at_min[np.r_[True, block[at_min][1:] != block[at_min][:-1]]]
    x0[rec[first]] = x[ref]
    y0[rec[first]] = y[ref]
    return x0, y0
