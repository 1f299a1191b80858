"""Sample indices → ``Batch`` of padded CPU tensors, by row-index arithmetic only.

Tracks are stored as consecutive frames, so a sample at row r has its history at rows
r−30, r−28, …, r and its future at r+2 … r+50 (masked beyond ``fut_frames``); a neighbour at row n
has its history at n−30 … n. Each batch is therefore one gather from a packed per-row array
(x, y relative to a per-recording origin, speed, heading; float32), no per-sample Python and no
search. Features (SPEC §4) are then computed on whole tensors with ``trajpool.features``, for the
real neighbours only, and scattered into the padded (B, K) layout.

Training batches may be augmented (beyond the paper; ``TrainingBatches``, evaluation never is):
left–right mirroring and Gaussian position noise act on the gathered positions and headings before
any feature is computed, so r, φ and Vr follow them consistently (``Augment``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from trajpool.constants import DOWNSAMPLE, FUT_FRAMES, GRID_ROWS, HIST_FRAMES, RAW_RATE_HZ
from trajpool.data.batch_types import Batch
from trajpool.data.lanes import mirror_context
from trajpool.errors import TrajpoolError
from trajpool.features import FeatureConfig, polar_np  # defined in features.py; importable from here too

HIST_OFFSETS = np.arange(-HIST_FRAMES, 1, DOWNSAMPLE, dtype=np.int64)  # (16,) −30 … 0
FUT_OFFSETS = np.arange(DOWNSAMPLE, FUT_FRAMES + 1, DOWNSAMPLE, dtype=np.int64)  # (25,) 2 … 50
_TOL = 1e-6
HIST_TIMES = (HIST_OFFSETS / RAW_RATE_HZ).astype(np.float32)  # (16,) s, −3.0 … 0
LAT_MIRROR = np.array([0, 2, 1], dtype=np.int64)  # keep, left, right → keep, right, left
CLS_MIRROR = np.array([0, 3, 3, 2], dtype=np.int64)  # keep, merge, left, right → keep, right, right, left


@dataclass(frozen=True)
class Augment:
    """One batch's training augmentation, per sample (beyond the paper; drawn by ``TrainingBatches``).

    ``mirror`` (B,) bool: the sample is mirrored left–right about the ego's track: every lateral
    coordinate x → −x (ego and neighbours, history and future), every heading θ → π − θ (so φ → π − φ,
    Vr unchanged), the grid's left and right lane columns swap, and so do the left and right labels
    (lat left ↔ right; cls merge/left → right, right → left). ``ego_noise`` (B, 15, 2) and
    ``nbr_noise`` (E, 16, 2): metres added to the ego's history t−30 … t−2 and to the neighbour
    histories t−30 … t, E being the batch's neighbour entries of the prepared range in order (before a
    narrower distance neighbourhood drops some). The ego's point at t is the origin O and stays exact,
    so the targets, relative to O, are untouched. ``ego_speed_noise`` (B, 16) and ``nbr_speed_noise``
    (E, 16): m/s added to the recorded speed at the ego's history points t−30 … t (its speed at t too,
    which the speed anchor, the moving frame and Vr read) and at the neighbours' (clipped at 0); the
    future's speeds (Vr's targets) are untouched.
    """

    mirror: np.ndarray | None = None
    ego_noise: np.ndarray | None = None
    nbr_noise: np.ndarray | None = None
    ego_speed_noise: np.ndarray | None = None
    nbr_speed_noise: np.ndarray | None = None


class BatchAssembler:
    """``assembler(indices[, augment]) -> Batch`` for a ``Dataset`` (see ``store.py``) and a ``FeatureConfig``."""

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

    def neighbour_counts(self, indices: np.ndarray) -> np.ndarray:
        """(B,) neighbour entries of each sample in the prepared range (what ``Augment.nbr_noise`` covers)."""
        idx = np.asarray(indices, dtype=np.int64)
        return (self._hi[idx] - self._lo[idx]).astype(np.int64)

    def __call__(self, indices, augment: Augment | None = None) -> Batch:
        """Batch of samples ``indices`` (B,) (array, list or tensor of int), ``augment``ed if given.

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
        nbr_noise = augment.nbr_noise if augment is not None else None
        nbr_speed_noise = augment.nbr_speed_noise if augment is not None else None
        if self._narrow:  # narrower distance neighbourhood than prepared: judged at t
            d = np.take(self._pack, nrow, axis=0)[:, :2] - np.take(self._pack, rows[owner], axis=0)[:, :2]
            keep = (np.abs(d[:, 0]) <= self.config.d_lat + _TOL) & (np.abs(d[:, 1]) <= self.config.d_lon + _TOL)
            owner, flat, nrow, ncell = owner[keep], flat[keep], nrow[keep], ncell[keep]
            nbr_noise = nbr_noise[keep] if nbr_noise is not None else None
            nbr_speed_noise = nbr_speed_noise[keep] if nbr_speed_noise is not None else None
            ne = len(nrow)
        fmask = FUT_OFFSETS <= self._fut_frames[idx][:, None]  # (B, 25)
        ego_rows = np.concatenate((rows[:, None] + HIST_OFFSETS,
                                   np.where(fmask, rows[:, None] + FUT_OFFSETS, rows[:, None])), axis=1)  # (B, 41)
        gather = np.concatenate((ego_rows.ravel(), (nrow[:, None] + HIST_OFFSETS).ravel()))
        # (B·41 + ne·16, 4) x, y, speed, heading (~10x faster than pack[gather])
        g = np.take(self._pack, gather, axis=0)
        ge = g[: b * 41].reshape(b, 41, 4)
        gn = g[b * 41:].reshape(ne, 16, 4)
        mirror = augment.mirror if augment is not None else None
        if mirror is not None:  # θ → π − θ before anything reads a heading (g is this call's own copy)
            ge[..., 3] = np.where(mirror[:, None], mirror_heading(ge[..., 3]), ge[..., 3])
            gn[..., 3] = np.where(mirror[owner][:, None], mirror_heading(gn[..., 3]), gn[..., 3])
            ncell = np.where(mirror[owner], mirror_cell(ncell), ncell)
        v0_true = None  # the targets' Vr stays relative to the true speed at t
        if augment is not None and augment.ego_speed_noise is not None:  # before anything reads a speed
            v0_true = ge[:, 15, 2].copy()
            ge[:, :16, 2] = np.maximum(ge[:, :16, 2] + augment.ego_speed_noise, 0)
        if nbr_speed_noise is not None:
            gn[..., 2] = np.maximum(gn[..., 2] + nbr_speed_noise, 0)
        origin = ge[:, 15, :2]  # (B, 2) the ego at t
        v0, h0 = ge[:, 15, 2], ge[:, 15, 3]
        ego_xy = ge[..., :2] - origin[:, None]  # (B, 41, 2) history then future, relative to O
        n_xy = gn[..., :2] - origin[owner][:, None]  # (ne, 16, 2)
        if augment is not None:
            _augment_positions(ego_xy, n_xy, owner, mirror, augment.ego_noise, nbr_noise)
        hist_xy = ego_xy[:, :16]
        fut_xy = ego_xy[:, 16:] * fmask[..., None]
        rep = self.config.representation
        if rep == "cartesian":
            hist, fut, n_in = hist_xy, fut_xy, n_xy
            if self.config.frame == "moving":  # the frame's y at t_j: v_y(t)·(t_j − t), ego and neighbours
                shift = np.zeros((b, 16, 2), dtype=np.float32)
                shift[..., 1] = (v0 * np.sin(h0))[:, None] * HIST_TIMES
                hist, n_in = hist_xy - shift, n_xy - shift[owner]
        else:
            v0_f = v0[:, None] if v0_true is None else np.concatenate((np.repeat(v0[:, None], 16, 1),
                                                                        np.repeat(v0_true[:, None], 25, 1)), 1)
            ego_f = self._features(ego_xy, ge[..., 2], ge[..., 3], v0_f, h0[:, None])  # (B, 41, C)
            n_f = self._features(n_xy, gn[..., 2], gn[..., 3], v0[owner][:, None], h0[owner][:, None])
            hist, n_in = self._encode(ego_f[:, :16]), self._encode(n_f)
            fut = ego_f[:, 16:] * fmask[..., None]
        # numpy only, no torch ops: the batch is assembled in a background thread, and a torch op there
        # would start a second OpenMP team that fights the training step's for the cores (measured:
        # the step ran at half speed on 2 cores)
        c = n_in.shape[-1]
        nbr_hist: np.ndarray = np.zeros((b * k, 16, c), dtype=np.float32)  # (B·K, …), then (B, K, …)
        nbr_hist[flat] = n_in
        nbr_xy: np.ndarray = np.zeros((b * k, 16, 2), dtype=np.float32)
        nbr_xy[flat] = n_xy
        nbr_hist, nbr_xy = nbr_hist.reshape(b, k, 16, c), nbr_xy.reshape(b, k, 16, 2)
        mask = np.zeros(b * k, dtype=bool)
        mask[flat] = True
        cell = np.full(b * k, -1, dtype=np.int64)
        cell[flat] = ncell
        def t(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(a))

        lab = self._labels
        lat, cls = lab["lat"][idx].astype(np.int64), lab["cls"][idx].astype(np.int64)
        if mirror is not None:
            lat, cls = np.where(mirror, LAT_MIRROR[lat], lat), np.where(mirror, CLS_MIRROR[cls], cls)
        context = None
        if self._lane_context is not None:
            ctx = self._lane_context[rows]  # a copy
            if mirror is not None:  # the offset's sign and the lanes to the left and right swap
                ctx = mirror_context(ctx, mirror)
            context = torch.from_numpy(ctx)
        return Batch(
            representation=rep, hist=t(hist), nbr_hist=torch.from_numpy(nbr_hist),
            nbr_mask=torch.from_numpy(mask.reshape(b, k)),
            nbr_cell=torch.from_numpy(cell.reshape(b, k)), fut=t(fut), fut_mask=torch.from_numpy(fmask),
            hist_xy=t(hist_xy), fut_xy=t(fut_xy), nbr_xy=torch.from_numpy(nbr_xy), ego_speed=t(v0), ego_heading=t(h0),
            lat=torch.from_numpy(lat), lon=torch.from_numpy(lab["lon"][idx].astype(np.int64)),
            cls=torch.from_numpy(cls),
            index=torch.from_numpy(idx.copy()), ego_context=context)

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


class TrainingBatches:
    """``batches((epoch, pos, global_indices)) -> Batch``: this process's share of training step
    ``pos`` of ``epoch``, augmented (beyond the paper; both off by default, and then it is exactly
    ``assembler(share)``).

    ``mirror``: the probability that a sample is mirrored left–right (``Augment``): driving is
    left–right symmetric up to the side of the median and the ramps (which the mirror swaps too), and
    mirroring turns left changes into right ones and back, so the rarer direction gets the examples
    of the more common one. ``noise``: σ (m) of Gaussian
    noise per axis and per history point of the ego and its neighbours (NGSIM's positions are noisy,
    the simulator's exact), so a model trained on simulated traffic does not rely on exact positions.
    ``speed_noise``: the largest σ (m/s) of Gaussian noise on every recorded speed of the histories
    (``Augment``), σ drawn per sample uniformly in [0, speed_noise]: a speed column derived from noisy
    positions (Deo's .mat carries none, so it is their difference over one frame: metres per second
    of noise) would otherwise reach the speed anchor and the moving frame unfiltered, and a model
    that never saw a wrong speed trusts it (measured: 3–4× CV's error at 5 s).

    The draws are a pure function of (seed, epoch, pos) (``numpy.random.default_rng([seed, epoch,
    pos])``), so a resumed run augments exactly as an uninterrupted one. They are made for the whole
    global batch and each DDP rank takes its share (``rank``/``world``, the slicing of
    ``train.distributed.rank_slice``): a sample's augmentation depends on its place in the global
    batch only, not on the number of processes.
    """

    def __init__(self, assembler: BatchAssembler, *, mirror: float = 0.0, noise: float = 0.0, seed: int = 0,
                 rank: int = 0, world: int = 1, speed_noise: float = 0.0) -> None:
        self.assembler, self.mirror, self.noise, self.seed = assembler, float(mirror), float(noise), int(seed)
        self.speed_noise = float(speed_noise)
        self.rank, self.world = int(rank), int(world)

    @property
    def augments(self) -> bool:
        return self.mirror > 0 or self.noise > 0 or self.speed_noise > 0

    def __call__(self, step: tuple[int, int, np.ndarray]) -> Batch:
        epoch, pos, global_idx = step
        global_idx = np.asarray(global_idx, dtype=np.int64)
        per = len(global_idx) // self.world
        lo, hi = self.rank * per, (self.rank + 1) * per
        if not self.augments:
            return self.assembler(global_idx[lo:hi])
        return self.assembler(global_idx[lo:hi], self.draw(global_idx, epoch, pos, lo, hi))

    def draw(self, global_idx: np.ndarray, epoch: int, pos: int, lo: int = 0, hi: int | None = None) -> Augment:
        """The augmentation of samples ``lo:hi`` of the global batch ``global_idx`` at (epoch, pos)."""
        hi = len(global_idx) if hi is None else hi
        rng = np.random.default_rng([self.seed, epoch, pos])
        n = len(global_idx)
        mirror = rng.random(n)[lo:hi] < self.mirror if self.mirror > 0 else None
        if not (self.noise > 0 or self.speed_noise > 0):
            return Augment(mirror=mirror)
        cnt = self.assembler.neighbour_counts(global_idx)
        first = np.concatenate(([0], np.cumsum(cnt)))
        ego = nbr = ego_v = nbr_v = None
        if self.noise > 0:
            sigma = np.float32(self.noise)
            ego = rng.standard_normal((n, 15, 2), dtype=np.float32)[lo:hi] * sigma
            nbr = rng.standard_normal((int(first[-1]), 16, 2), dtype=np.float32)[first[lo]:first[hi]] * sigma
        if self.speed_noise > 0:  # σ per sample in [0, speed_noise]: clean speeds are among the draws
            sigma_v = rng.random(n, dtype=np.float32) * np.float32(self.speed_noise)
            ego_v = (rng.standard_normal((n, 16), dtype=np.float32) * sigma_v[:, None])[lo:hi]
            nbr_v = (rng.standard_normal((int(first[-1]), 16), dtype=np.float32)
                     * np.repeat(sigma_v, cnt)[:, None])[first[lo]:first[hi]]
        return Augment(mirror=mirror, ego_noise=ego, nbr_noise=nbr, ego_speed_noise=ego_v, nbr_speed_noise=nbr_v)


def _augment_positions(ego_xy: np.ndarray, n_xy: np.ndarray, owner: np.ndarray, mirror: np.ndarray | None,
                       ego_noise: np.ndarray | None, nbr_noise: np.ndarray | None) -> None:
    """In place on the positions relative to O: x → −x for mirrored samples (ego history and future,
    neighbours), then the history noise (not on the ego at t, the origin; not on the future)."""
    if mirror is not None:
        sign = np.where(mirror, np.float32(-1), np.float32(1))
        ego_xy[..., 0] *= sign[:, None]
        n_xy[..., 0] *= sign[owner][:, None]
    if ego_noise is not None:
        ego_xy[:, :15] += ego_noise
    if nbr_noise is not None:
        n_xy += nbr_noise


def mirror_heading(heading: np.ndarray) -> np.ndarray:
    """θ → π − θ (φ's axes: atan2(Δy, Δx), π/2 straight ahead), float32: the heading of the left–right
    mirrored motion. π is float32's π (what atan2 gives a float32 angle), so the range stays
    [−π, π] as stored, and mirroring twice gives the heading back (a float64 π would send π to −π)."""
    pi = float(np.float32(np.pi))
    h = pi - heading.astype(np.float64)
    return np.where(h > pi, h - 2 * pi, h).astype(np.float32)


def mirror_cell(cell: np.ndarray) -> np.ndarray:
    """Grid cell col·13 + row → (2 − col)·13 + row (left and right lane columns swap); −1 stays −1."""
    cell = np.asarray(cell, dtype=np.int64)
    return np.where(cell >= 0, (2 - cell // GRID_ROWS) * GRID_ROWS + cell % GRID_ROWS, cell)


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
