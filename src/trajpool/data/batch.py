"""Sample indices → ``Batch`` of padded CPU tensors, by row-index arithmetic only.

Tracks are stored as consecutive frames, so a sample at row r has its history at rows
r−30, r−28, …, r and its future at r+2 … r+50 (masked beyond ``fut_frames``); a neighbour at row n
has its history at n−30 … n. Each batch is therefore one gather from a packed per-row array
(x, y relative to a per-recording origin, speed, heading; float32), no per-sample Python and no
search. Features (SPEC §4) are then computed on whole tensors with ``trajpool.features``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from trajpool.constants import DOWNSAMPLE, FUT_FRAMES, HIST_FRAMES
from trajpool.data.batch_types import Batch
from trajpool.features import REPRESENTATIONS, cart_to_polar, input_dim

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
        x0 = np.zeros(n_rec)
        y0 = np.zeros(n_rec)
        if n:  # per-recording origin keeps float32 positions precise (≲ 1e-4 m for NGSIM's 700 m)
            first = np.flatnonzero(np.r_[True, rec[1:] != rec[:-1]])
            x0[rec[first]] = np.minimum.reduceat(x, first)
            y0[rec[first]] = np.minimum.reduceat(y, first)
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
                raise ValueError(f"distance neighbourhood d_lat={fc.d_lat}, d_lon={fc.d_lon} is wider than the "
                                 f"dataset was prepared with (d_lat={prep.d_lat}, d_lon={prep.d_lon}); "
                                 "prepare it again with wider d_lat/d_lon")
            self._narrow = fc.d_lat < prep.d_lat - _TOL or fc.d_lon < prep.d_lon - _TOL
        self._ar = np.arange(64, dtype=np.int64)

    def __len__(self) -> int:
        return int(len(self._rows))

    def __call__(self, indices) -> Batch:
        """Batch of samples ``indices`` (B,) (array, list or tensor of int)."""
        if isinstance(indices, torch.Tensor):
            indices = indices.numpy()
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        b = len(idx)
        rows = self._rows[idx].astype(np.int64)
        lo = self._lo[idx]
        cnt = self._hi[idx] - lo
        k = max(int(cnt.max()) if b else 0, 1)
        if k > len(self._ar):
            self._ar = np.arange(2 * k, dtype=np.int64)
        ar = self._ar[:k]
        kmask = ar < cnt[:, None]  # (B, K)
        pos = np.where(kmask, lo[:, None] + ar, 0)
        nrow = np.where(kmask, self._nbr_row[pos], rows[:, None])  # padding points at the ego: valid rows
        cell = np.where(kmask, self._nbr_cell[pos], -1).astype(np.int64)
        fmask = FUT_OFFSETS <= self._fut_frames[idx][:, None]  # (B, 25)
        frow = np.where(fmask, rows[:, None] + FUT_OFFSETS, rows[:, None])
        gather = np.concatenate(((rows[:, None] + HIST_OFFSETS).ravel(), frow.ravel(),
                                 (nrow[:, :, None] + HIST_OFFSETS).ravel()))
        g = torch.from_numpy(self._pack[gather])  # (B·16 + B·25 + B·K·16, 4)
        e = g[: b * 16].view(b, 16, 4)
        f = g[b * 16: b * 41].view(b, 25, 4)
        nb = g[b * 41:].view(b, k, 16, 4)
        km = torch.from_numpy(kmask)
        fm = torch.from_numpy(fmask)
        origin = e[:, -1, :2]  # (B, 2) ego at t
        v0 = e[:, -1, 2]  # (B,)
        h0 = e[:, -1, 3]
        hist_xy = e[..., :2] - origin[:, None]
        fut_xy = (f[..., :2] - origin[:, None]) * fm[..., None]
        nbr_xy = (nb[..., :2] - origin[:, None, None]) * km[..., None, None]
        if self._narrow:  # narrower distance neighbourhood than prepared: mask, judged at t
            at_t = nbr_xy[:, :, -1]
            km = km & (at_t[..., 0].abs() <= self.config.d_lat + _TOL) & (at_t[..., 1].abs() <= self.config.d_lon + _TOL)
            nbr_xy = nbr_xy * km[..., None, None]
            cell = np.where(km.numpy(), cell, -1)
        rep = self.config.representation
        if rep == "cartesian":
            hist, nbr_hist, fut = hist_xy, nbr_xy, fut_xy
        else:
            hist = self._features(hist_xy, e[..., 2], e[..., 3], v0[:, None], h0[:, None])
            nbr_hist = self._features(nbr_xy, nb[..., 2], nb[..., 3], v0[:, None, None], h0[:, None, None])
            nbr_hist = nbr_hist * km[..., None, None]
            fut = self._features(fut_xy, f[..., 2], f[..., 3], v0[:, None], h0[:, None], encode=False)
            fut = fut * fm[..., None]
        lab = self._labels
        return Batch(
            representation=rep, hist=hist.contiguous(), nbr_hist=nbr_hist.contiguous(), nbr_mask=km,
            nbr_cell=torch.from_numpy(cell), fut=fut.contiguous(), fut_mask=fm, hist_xy=hist_xy,
            fut_xy=fut_xy, nbr_xy=nbr_xy, ego_speed=v0.clone(), ego_heading=h0.clone(),
            lat=torch.from_numpy(lab["lat"][idx].astype(np.int64)),
            lon=torch.from_numpy(lab["lon"][idx].astype(np.int64)),
            cls=torch.from_numpy(lab["cls"][idx].astype(np.int64)),
            index=torch.from_numpy(idx.copy()))

    def _features(self, xy: torch.Tensor, speed: torch.Tensor, heading: torch.Tensor, v0: torch.Tensor,
                  h0: torch.Tensor, encode: bool = True) -> torch.Tensor:
        """(…, 2) Cartesian → (…, 2|3|4) polar features; φ = the point's own heading where r ≈ 0."""
        rphi = cart_to_polar(xy, heading=heading)
        r, phi = rphi[..., 0], rphi[..., 1]
        chans = [r, phi]
        if encode and self.config.angle_encoding == "sincos":
            chans = [r, torch.sin(phi), torch.cos(phi)]
        if self.config.representation == "polar_vr":
            if self.config.vr == "paper":
                vr = (speed - v0) * torch.cos(heading - phi)
            else:  # physical range rate (v⃗_i − v⃗_0(t)) · r̂
                vx = speed * torch.cos(heading) - v0 * torch.cos(h0)
                vy = speed * torch.sin(heading) - v0 * torch.sin(h0)
                vr = vx * torch.cos(phi) + vy * torch.sin(phi)
            chans.append(vr)
        return torch.stack(chans, dim=-1)
