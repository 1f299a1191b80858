"""Plausible random batches for tests and benchmarks (no dataset needed), and a large synthetic
track table (``synthetic_table``, NGSIM-like density) for the data-layer benchmarks and memory tests.

Highway-like kinematics in SI units: ego speeds 8–30 m/s with a lateral / longitudinal maneuver per
sample (lane changes of one 3.66 m lane, accelerations that match the longitudinal label), future
steps sometimes cut short (masked), neighbours in the 13 × 3 grid (one per cell) or anywhere in the
distance neighbourhood, at constant speed. Features follow docs/reference.md §4.
"""

from __future__ import annotations

import numpy as np
import torch

from trajpool.constants import FUT_LEN, GRID_CELL_LEN, GRID_COLS, GRID_HALF_LEN, GRID_ROWS, HIST_LEN, MODEL_DT
from trajpool.data.batch_types import Batch
from trajpool.data.tracks import US101_LANE_ROLES, RecordingInfo, TrackTable
from trajpool.features.representations import cart_to_polar

LANE_WIDTH = 3.66  # m (12 ft)
D_LAT = 5.49  # m, distance-neighbourhood half width (1.5 lanes)
EGO_CELL = 1 * GRID_ROWS + GRID_ROWS // 2  # col 1 (same lane), row 6 (Δy = 0)


def _uniform(shape: tuple[int, ...], low: float, high: float, g: torch.Generator) -> torch.Tensor:
    return low + (high - low) * torch.rand(shape, generator=g, dtype=torch.float64)


def _ego_motion(b: int, g: torch.Generator) -> dict[str, torch.Tensor]:
    """Ego positions/velocities at τ = -3.0 … +5.0 s (41 points, index 15 is t), plus labels."""
    tau = torch.arange(-(HIST_LEN - 1), FUT_LEN + 1, dtype=torch.float64) * MODEL_DT  # (41,)
    v0 = _uniform((b,), 8.0, 30.0, g)
    lat = torch.multinomial(torch.tensor([0.6, 0.2, 0.2]), b, replacement=True, generator=g)
    lon = torch.multinomial(torch.tensor([0.5, 0.25, 0.25]), b, replacement=True, generator=g)
    a_f = torch.where(lon == 1, -_uniform((b,), 0.4, 1.5, g),
                      torch.where(lon == 2, _uniform((b,), 0.4, 1.2, g), _uniform((b,), -0.1, 0.1, g)))
    a_h = _uniform((b,), -0.5, 0.5, g)
    acc = torch.where(tau > 0, a_f.unsqueeze(1), a_h.unsqueeze(1))
    vy = (v0.unsqueeze(1) + acc * tau).clamp_min(0.5)  # (B, 41) m/s along +y
    # y by the trapezoid rule from τ = 0 (y(0) = 0)
    steps = 0.5 * (vy[:, 1:] + vy[:, :-1]) * MODEL_DT
    y = torch.cat((torch.zeros(b, 1, dtype=torch.float64), steps.cumsum(1)), 1)
    y = y - y[:, HIST_LEN - 1 : HIST_LEN]
    # lateral: small drift, plus a smooth lane change of ±3.66 m centred at τc in (0.5, 4) s
    drift = 0.1 * torch.randn(b, 1, generator=g, dtype=torch.float64)
    direction = torch.where(lat == 1, -1.0, torch.where(lat == 2, 1.0, 0.0)).double().unsqueeze(1)
    tc = _uniform((b, 1), 0.5, 4.0, g)
    sig = torch.sigmoid((tau - tc) / 0.5)
    x = drift * tau + direction * LANE_WIDTH * (sig - sig[:, HIST_LEN - 1 : HIST_LEN])
    vx = drift + direction * LANE_WIDTH * sig * (1 - sig) / 0.5
    return {"tau": tau, "x": x, "y": y, "vx": vx, "vy": vy, "v0": v0, "lat": lat, "lon": lon}


def _neighbours(b: int, k: int, neighbourhood: str, g: torch.Generator) -> dict[str, torch.Tensor]:
    """Neighbour positions at t, masks and grid cells; constant velocity over the history."""
    mask = torch.rand(b, k, generator=g) < 0.75
    if neighbourhood == "grid":
        scores = torch.rand(b, GRID_ROWS * GRID_COLS, generator=g)
        scores[:, EGO_CELL] = 2.0  # never the ego's own cell
        cells = scores.argsort(dim=1)[:, :k]  # distinct cells per sample
        row, col = cells % GRID_ROWS, cells // GRID_ROWS
        dy = (row - GRID_ROWS // 2).double() * GRID_CELL_LEN + _uniform((b, k), -2.2, 2.2, g)
        dy = dy.clamp(-GRID_HALF_LEN + 0.01, GRID_HALF_LEN - 0.01)
        dx = (col - 1).double() * LANE_WIDTH + 0.3 * torch.randn(b, k, generator=g, dtype=torch.float64)
    elif neighbourhood == "distance":
        dx = _uniform((b, k), -D_LAT, D_LAT, g)
        dy = _uniform((b, k), -GRID_HALF_LEN + 0.01, GRID_HALF_LEN - 0.01, g)
    else:
        raise ValueError(f"unknown neighbourhood {neighbourhood!r}; valid: grid, distance")
    # cell from the position, as the data layer computes it (round half up), ego cell excluded
    row = torch.floor((dy + GRID_HALF_LEN) / GRID_CELL_LEN + 0.5).long()
    col = (torch.round(dx / LANE_WIDTH).long() + 1).clamp(0, GRID_COLS - 1)
    cell = col * GRID_ROWS + row
    cell = torch.where(mask & (cell != EGO_CELL), cell, torch.full_like(cell, -1))
    return {"dx": dx, "dy": dy, "mask": mask, "cell": cell}


def _features(xy: torch.Tensor, vx: torch.Tensor, vy: torch.Tensor, v0: torch.Tensor,
              representation: str, heading: torch.Tensor | None) -> torch.Tensor:
    """(…, T, 2) Cartesian → (…, T, F) in the representation (float64, from the exact velocities: the
    data layer's ``features.representations`` reads the estimated heading instead)."""
    if representation == "cartesian":
        return xy
    rphi = cart_to_polar(xy, heading=heading)
    r, phi = rphi[..., 0:1], rphi[..., 1:2]
    parts = [r, phi]
    if representation == "polar_vr":
        speed = torch.sqrt(vx * vx + vy * vy)
        theta = torch.atan2(vy, vx)
        vr = (speed - v0) * torch.cos(theta - phi[..., 0])
        parts.append(vr.unsqueeze(-1))
    return torch.cat(parts, dim=-1)


def random_batch(batch_size: int, representation: str = "cartesian", neighbourhood: str = "grid",
                 max_neighbours: int = 8, seed: int = 0) -> Batch:
    """A valid ``Batch`` of ``batch_size`` samples with up to ``max_neighbours`` neighbours each
    (about 75 % of the slots real), deterministic for a given seed."""
    if representation not in ("cartesian", "polar", "polar_vr"):
        raise ValueError(f"unknown representation {representation!r}")
    g = torch.Generator().manual_seed(seed)
    b, k = batch_size, max_neighbours
    ego = _ego_motion(b, g)
    h = slice(0, HIST_LEN)
    f = slice(HIST_LEN, HIST_LEN + FUT_LEN)
    ego_xy = torch.stack((ego["x"], ego["y"]), -1)  # (B, 41, 2)
    heading = torch.atan2(ego["vy"], ego["vx"])  # (B, 41)
    heading_t = heading[:, HIST_LEN - 1]
    v0 = ego["v0"].view(b, 1)

    nb = _neighbours(b, k, neighbourhood, g)
    tau_h = ego["tau"][h].view(1, 1, -1)
    nbr_vy = (ego["v0"].view(b, 1) + 3.0 * torch.randn(b, k, generator=g, dtype=torch.float64)).clamp_min(0.5)
    nbr_vx = 0.1 * torch.randn(b, k, generator=g, dtype=torch.float64)
    nbr_xy = torch.stack((nb["dx"].unsqueeze(-1) + nbr_vx.unsqueeze(-1) * tau_h,
                          nb["dy"].unsqueeze(-1) + nbr_vy.unsqueeze(-1) * tau_h), -1)  # (B, K, 16, 2)
    m = nb["mask"].view(b, k, 1, 1)
    nbr_xy = torch.where(m, nbr_xy, torch.zeros_like(nbr_xy))

    hist = _features(ego_xy[:, h], ego["vx"][:, h], ego["vy"][:, h], v0, representation, heading[:, h])
    nbr_hist = _features(nbr_xy, nbr_vx.unsqueeze(-1).expand(-1, -1, HIST_LEN),
                         nbr_vy.unsqueeze(-1).expand(-1, -1, HIST_LEN), v0.unsqueeze(-1), representation, None)
    nbr_hist = torch.where(m, nbr_hist, torch.zeros_like(nbr_hist))
    fut = _features(ego_xy[:, f], ego["vx"][:, f], ego["vy"][:, f], v0, representation, heading[:, f])

    # ~10 % of the samples have a future cut short (track ends): mask the tail
    n_valid = torch.where(torch.rand(b, generator=g) < 0.1,
                          torch.randint(1, FUT_LEN, (b,), generator=g), torch.full((b,), FUT_LEN))
    fut_mask = torch.arange(FUT_LEN).unsqueeze(0) < n_valid.unsqueeze(1)
    lat = ego["lat"]
    merge = (lat == 1) & (torch.rand(b, generator=g) < 0.3)
    cls = torch.where(lat == 0, 0, torch.where(lat == 2, 3, torch.where(merge, 1, 2)))
    fl = torch.float32
    return Batch(representation=representation, hist=hist.to(fl), nbr_hist=nbr_hist.to(fl),
                 nbr_mask=nb["mask"], nbr_cell=nb["cell"], fut=fut.to(fl), fut_mask=fut_mask,
                 hist_xy=ego_xy[:, h].to(fl), fut_xy=ego_xy[:, f].to(fl), nbr_xy=nbr_xy.to(fl),
                 ego_speed=ego["v0"].to(fl), ego_heading=heading_t.to(fl), lat=lat.long(),
                 lon=ego["lon"].long(), cls=cls.long(), index=torch.arange(b))


def synthetic_table(n_rows: int = 1_500_000, seed: int = 0, n_frames: int = 9000) -> TrackTable:
    """~n_rows rows: vehicles entering over ``n_frames`` at 10 Hz, 5 lanes, one lane change each for
    a third of them, speeds 8–16 m/s with a gentle acceleration; vectorised."""
    rng = np.random.default_rng(seed)
    track_len = 700
    n_veh = max(1, n_rows // track_len)
    entry = np.sort(rng.integers(0, n_frames - track_len, n_veh))
    lane0 = rng.integers(1, 6, n_veh)
    v0 = rng.uniform(8, 16, n_veh)
    acc = rng.uniform(-0.3, 0.3, n_veh)
    change_at = np.where(rng.random(n_veh) < 0.33, rng.integers(50, track_len - 50, n_veh), track_len + 1)
    dl = np.where(lane0 == 1, 1, np.where(lane0 == 5, -1, rng.choice([-1, 1], n_veh)))
    veh = np.repeat(np.arange(1, n_veh + 1), track_len)
    k = np.tile(np.arange(track_len), n_veh)
    i = veh - 1
    t = k / 10.0
    speed = np.maximum(v0[i] + acc[i] * t, 1.0)
    y = v0[i] * t + 0.5 * acc[i] * t**2 + rng.normal(0, 0.02, len(k))
    lane = lane0[i] + np.where(k >= change_at[i], dl[i], 0)
    frac = np.clip((k - change_at[i] + 20) / 40.0, 0, 1)
    x = (lane0[i] - 0.5) * LANE_WIDTH + dl[i] * frac * LANE_WIDTH + rng.normal(0, 0.05, len(k))
    n = len(k)
    info = RecordingInfo(name="synthetic", source="synthetic", location="us101", lane_roles=dict(US101_LANE_ROLES))
    return TrackTable(recording=np.zeros(n, np.int32), vehicle=veh, frame=entry[i] + k, x=x, y=y, speed=speed,
                      accel=np.full(n, 0.0) + acc[i], lane=lane, length=np.full(n, 4.5), width=np.full(n, 1.8),
                      vclass=np.full(n, 2), recordings=[info])


__all__ = ["random_batch", "synthetic_table"]
