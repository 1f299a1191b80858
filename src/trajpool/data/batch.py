"""Sample indices → ``Batch`` of padded CPU tensors, by row-index arithmetic only.

Tracks are stored as consecutive frames, so a sample at row r has its history at rows
r−30, r−28, …, r and its future at r+2 … r+50 (masked beyond ``fut_frames``); a neighbour at row n
has its history at n−30 … n. Each batch is therefore one gather from a packed per-row array
(x, y relative to a per-recording origin, speed, heading; float32), no per-sample Python and no
search. Features (SPEC §4) are then computed on whole tensors with ``trajpool.features``, for the
real neighbours only, and scattered into the padded (B, K) layout.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from trajpool.constants import DOWNSAMPLE, FUT_FRAMES, HIST_FRAMES
from trajpool.data.batch_types import Batch
from trajpool.errors import TrajpoolError
from trajpool.features import REPRESENTATIONS, input_dim

HIST_OFFSETS = np.arange(-HIST_FRAMES, 1, DOWNSAMPLE, dtype=np.int64)  # (16,) −30 … 0
FUT_OFFSETS = np.arange(DOWNSAMPLE, FUT_FRAMES + 1, DOWNSAMPLE, dtype=np.int64)  # (25,) 2 … 50
_TOL = 1e-6


@dataclass(frozen=True)
class FeatureConfig:
    """What the batch contains. Distances in metres.

    ``neighbourhood``: "grid" (the 13×3 grid neighbours) or "distance" (|Δx| ≤ d_lat, |Δy| ≤ d_lon;
    d_lat/d_lon may only narrow what the dataset was prepared with). ``vr``: "paper"
    (Vr = (speed_i − ego speed at t)·cos(θ_i − φ_i)) or "range_rate" ((v⃗_i − v⃗_0(t))·r̂).
    ``angle_encoding="sincos"`` replaces φ by (sin φ, cos φ) in the inputs (never in ``fut``).
    """

    representation: Literal["cartesian", "polar", "polar_vr"] = "cartesian"
    neighbourhood: Literal["grid", "distance"] = "grid"
    angle_encoding: Literal["raw", "sincos"] = "raw"
    vr: Literal["paper", "range_rate"] = "paper"
    d_lat: float = 5.49
    d_lon: float = 27.432

    def __post_init__(self) -> None:
        checks = {"representation": REPRESENTATIONS, "neighbourhood": ("grid", "distance"),
                  "angle_encoding": ("raw", "sincos"), "vr": ("paper", "range_rate")}
        for name, valid in checks.items():
            if getattr(self, name) not in valid:
                raise ValueError(f"FeatureConfig.{name}={getattr(self, name)!r}; valid: {', '.join(valid)}")

    @property
    def input_dim(self) -> int:
        return input_dim(self.representation, self.angle_encoding)


class BatchAssembler:
    """``assembler(indices) -> Batch`` for a ``Dataset`` (see ``store.py``) and a ``FeatureConfig``."""

    def __init__(self, dataset, feature_config: FeatureConfig | None = None) -> None:
        fc = feature_config or FeatureConfig()
        self.dataset = dataset
        self.config = fc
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

    def __call__(self, indices) -> Batch:
        """Batch of samples ``indices`` (B,) (array, list or tensor of int).

        Features are computed only for real neighbours (packed, ``ne`` entries) and then scattered
        into the (B, K) padding, so a batch costs its neighbours, not its largest neighbourhood.
        """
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
        flat = owner * k + ar - np.repeat(first, cnt)  # (ne,) slot in the (B·K) padding
        epos = np.repeat(lo - first, cnt) + ar
        nrow = self._nbr_row[epos].astype(np.int64)
        ncell = self._nbr_cell[epos].astype(np.int64)
        if self._narrow:  # narrower distance neighbourhood than prepared: judged at t
            d = np.take(self._pack, nrow, axis=0)[:, :2] - np.take(self._pack, rows[owner], axis=0)[:, :2]
            keep = (np.abs(d[:, 0]) <= self.config.d_lat + _TOL) & (np.abs(d[:, 1]) <= self.config.d_lon + _TOL)
            owner, flat, nrow, ncell = owner[keep], flat[keep], nrow[keep], ncell[keep]
            ne = len(nrow)
        fmask = FUT_OFFSETS <= self._fut_frames[idx][:, None]  # (B, 25)
        ego_rows = np.concatenate((rows[:, None] + HIST_OFFSETS,
                                   np.where(fmask, rows[:, None] + FUT_OFFSETS, rows[:, None])), axis=1)  # (B, 41)
        gather = np.concatenate((ego_rows.ravel(), (nrow[:, None] + HIST_OFFSETS).ravel()))
        g = np.take(self._pack, gather, axis=0)  # (B·41 + ne·16, 4) x, y, speed, heading (~10x faster than pack[gather])
        ge = g[: b * 41].reshape(b, 41, 4)
        gn = g[b * 41:].reshape(ne, 16, 4)
        origin = ge[:, 15, :2]  # (B, 2) the ego at t
        v0, h0 = ge[:, 15, 2], ge[:, 15, 3]
        ego_xy = ge[..., :2] - origin[:, None]  # (B, 41, 2) history then future, relative to O
        n_xy = gn[..., :2] - origin[owner][:, None]  # (ne, 16, 2)
        hist_xy = ego_xy[:, :16]
        fut_xy = ego_xy[:, 16:] * fmask[..., None]
        rep = self.config.representation
        if rep == "cartesian":
            hist, fut, n_in = hist_xy, fut_xy, n_xy
        else:
            ego_f = self._features(ego_xy, ge[..., 2], ge[..., 3], v0[:, None], h0[:, None])  # (B, 41, C)
            n_f = self._features(n_xy, gn[..., 2], gn[..., 3], v0[owner][:, None], h0[owner][:, None])
            hist, n_in = self._encode(ego_f[:, :16]), self._encode(n_f)
            fut = ego_f[:, 16:] * fmask[..., None]
        # numpy only, no torch ops: the batch is assembled in a background thread, and a torch op there
        # would start a second OpenMP team that fights the training step's for the cores (measured:
        # the step ran at half speed on 2 cores)
        c = n_in.shape[-1]
        nbr_hist = np.zeros((b * k, 16, c), dtype=np.float32)
        nbr_hist[flat] = n_in
        nbr_xy = np.zeros((b * k, 16, 2), dtype=np.float32)
        nbr_xy[flat] = n_xy
        nbr_hist, nbr_xy = nbr_hist.reshape(b, k, 16, c), nbr_xy.reshape(b, k, 16, 2)
        mask = np.zeros(b * k, dtype=bool)
        mask[flat] = True
        cell = np.full(b * k, -1, dtype=np.int64)
        cell[flat] = ncell
        t = lambda a: torch.from_numpy(np.ascontiguousarray(a))
        lab = self._labels
        return Batch(
            representation=rep, hist=t(hist), nbr_hist=torch.from_numpy(nbr_hist),
            nbr_mask=torch.from_numpy(mask.reshape(b, k)),
            nbr_cell=torch.from_numpy(cell.reshape(b, k)), fut=t(fut), fut_mask=torch.from_numpy(fmask),
            hist_xy=t(hist_xy), fut_xy=t(fut_xy), nbr_xy=torch.from_numpy(nbr_xy), ego_speed=t(v0), ego_heading=t(h0),
            lat=torch.from_numpy(lab["lat"][idx].astype(np.int64)),
            lon=torch.from_numpy(lab["lon"][idx].astype(np.int64)),
            cls=torch.from_numpy(lab["cls"][idx].astype(np.int64)),
            index=torch.from_numpy(idx.copy()))

    def _features(self, xy: np.ndarray, speed: np.ndarray, heading: np.ndarray, v0: np.ndarray,
                  h0: np.ndarray) -> np.ndarray:
        """(…, 2) Cartesian → (…, 2|3) float32 (r, φ[, Vr]); φ = the point's own heading where r ≈ 0.

        ``speed``/``heading`` (…) of the vehicle at each point; ``v0``/``h0`` the ego's at t
        (broadcastable). numpy twin of ``features.cart_to_polar`` (tested equal): torch.atan2 on CPU
        is ~10x slower than numpy's.
        """
        rphi = polar_np(xy, heading)
        if self.config.representation != "polar_vr":
            return rphi
        phi = rphi[..., 1]
        if self.config.vr == "paper":  # Vr = (V_i(j) − V_0(t)) · cos(θ_i(j) − φ_i(j))
            vr = (speed - v0) * np.cos(heading - phi)
        else:  # physical range rate (v⃗_i − v⃗_0(t)) · r̂
            vx = speed * np.cos(heading) - v0 * np.cos(h0)
            vy = speed * np.sin(heading) - v0 * np.sin(h0)
            vr = vx * np.cos(phi) + vy * np.sin(phi)
        return np.concatenate((rphi, vr[..., None].astype(np.float32)), axis=-1)

    def _encode(self, f: np.ndarray) -> np.ndarray:
        """(…, C) (r, φ[, Vr]) → model inputs: φ → (sin φ, cos φ) with ``angle_encoding="sincos"``."""
        if self.config.angle_encoding != "sincos":
            return f
        phi = f[..., 1:2]
        return np.concatenate((f[..., :1], np.sin(phi), np.cos(phi), f[..., 2:]), axis=-1)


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


def polar_np(xy: np.ndarray, heading: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """numpy ``features.cart_to_polar``: (…, 2) (Δx, Δy) → (…, 2) (r, φ = atan2(Δy, Δx)); φ = heading at r < eps."""
    x, y = xy[..., 0], xy[..., 1]
    r = np.sqrt(x * x + y * y)
    phi = np.where(r < eps, heading, np.arctan2(y, x))
    return np.stack((r, phi), axis=-1).astype(np.float32, copy=False)
