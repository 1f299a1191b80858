"""A tiny synthetic highway made by code for the training / evaluation tests (no SUMO, seconds).

Three lanes (US-101 ids 4, 5 mainline and 6 auxiliary, so left changes out of lane 6 are merges),
vehicles with a speed oscillating around 12 m/s (period 8 s: predictable from 3 s of history, not by
constant velocity) and smooth lane changes in both directions.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from trajpool.data.tracks import US101_LANE_ROLES, RecordingInfo, TrackTable

LANE_W = 3.66


def make_tracks(per_lane: int = 10, frames: int = 300, seed: int = 0,
                amp: tuple[float, float] = (1.0, 3.0)) -> TrackTable:
    rng = np.random.default_rng(seed)
    lanes = np.array([4, 5, 6])
    n = per_lane * len(lanes)
    lane0 = np.repeat(lanes, per_lane)
    t = np.arange(frames) / 10.0  # (T,) s
    v0 = rng.uniform(10.0, 14.0, n)
    amp = rng.uniform(amp[0], amp[1], n)
    psi = rng.uniform(0, 2 * np.pi, n)
    period = 8.0
    speed = v0[:, None] + amp[:, None] * np.sin(2 * np.pi * t[None] / period + psi[:, None])  # (N, T)
    y = (np.tile(np.arange(per_lane) * 22.0, len(lanes)) + rng.uniform(0, 5, n))[:, None] \
        + v0[:, None] * t[None] - amp[:, None] * period / (2 * np.pi) * (
            np.cos(2 * np.pi * t[None] / period + psi[:, None]) - np.cos(psi[:, None]))
    accel = np.gradient(speed, t, axis=1)
    # lane changes: ~40 % of the vehicles, towards a lane that exists, a 3 s cosine ramp
    direction = np.where(lane0 == 4, 1, np.where(lane0 == 6, -1, rng.choice([-1, 1], n)))
    changes = rng.random(n) < 0.4
    t0 = rng.uniform(4.0, 22.0, n)
    ramp = np.clip((t[None] - t0[:, None]) / 3.0, 0, 1)
    shift = np.where(changes, direction, 0)[:, None] * LANE_W * (0.5 - 0.5 * np.cos(np.pi * ramp))
    x = (lane0 - 0.5)[:, None] * LANE_W + shift + 0.05 * np.sin(t[None] * 1.3 + psi[:, None])
    lane = np.floor(x / LANE_W + 1).astype(np.int16)
    start = rng.integers(0, 60, n)  # staggered entries
    keep = np.arange(frames)[None] >= start[:, None]
    veh = np.broadcast_to(np.arange(1, n + 1)[:, None], (n, frames))
    frame = np.broadcast_to(np.arange(frames)[None], (n, frames))
    cols = {"recording": np.zeros(keep.sum(), np.int32), "vehicle": veh[keep], "frame": frame[keep],
            "x": x[keep], "y": y[keep], "speed": speed[keep], "accel": accel[keep], "lane": lane[keep],
            "length": np.full(keep.sum(), 4.5), "width": np.full(keep.sum(), 1.8),
            "vclass": np.full(keep.sum(), 2, np.int8)}
    rec = RecordingInfo(name="synthetic", source="tests/train_data.py", location="us101",
                        lane_roles=dict(US101_LANE_ROLES))
    return TrackTable.from_columns(cols, [rec])


def make_dataset(out: Path, **kwargs) -> Path:
    from trajpool.data.prepare import write_dataset

    return write_dataset(make_tracks(**kwargs), out)
