"""The per-row heading stored by ``prepare``: ``causal_heading`` (frames ≤ t only, what every dataset
holds) and ``centred_heading``, heading version 1's leaky rule, kept to test and measure its leak."""

from __future__ import annotations

import math

import numpy as np

from trajpool.constants import RAW_RATE_HZ
from trajpool.data import labels as lab


def causal_heading(x: np.ndarray, y: np.ndarray, idx: lab.TrackIndex, window: int = 10,
                   min_speed: float = 0.5, rate_hz: float = RAW_RATE_HZ) -> np.ndarray:
    """Heading (N,) float32 rad in the axes of φ (atan2(Δy, Δx); π/2 = straight along +y), from
    frames ≤ t only (docs/reference.md §4: it is an input of Polar and Polar-Vr at t).

    The direction of the displacement from frame t−``window`` to t (clipped at the track start, so
    the first rows use a shorter span), a backward difference that averages out NGSIM's position
    noise over 1 s like the old centred ±5-frame window did. Where that displacement is below
    ``min_speed`` × its span the vehicle stands still (or the row is its track's first): the heading
    is held from its last moving row, and before its first moving row it is π/2 (straight along +y,
    the direction of travel in trajpool's axes). Nothing after t is looked at, so a vehicle that
    stands at t keeps its last heading whatever it does next.
    """
    n = len(x)
    rows = np.arange(n, dtype=np.int64)
    start = idx.row_start
    a = np.maximum(rows - window, start)
    dx, dy = x - x[a], y - y[a]
    span = (rows - a) / rate_hz
    moving = (rows > a) & (np.hypot(dx, dy) > min_speed * span)
    raw = np.arctan2(dy, dx)
    last = np.maximum.accumulate(np.where(moving, rows, -1)) if n else rows
    heading = np.where(last >= start, raw[np.maximum(last, 0)], math.pi / 2)
    return heading.astype(np.float32)


def centred_heading(x: np.ndarray, y: np.ndarray, idx: lab.TrackIndex, window: int = 10,
                    min_speed: float = 0.5, rate_hz: float = RAW_RATE_HZ) -> np.ndarray:
    """The LEAKY rule of heading version 1, kept only to test and measure its leak (never used to
    prepare): the displacement t − window/2 → t + window/2, and a vehicle standing at its track start
    takes the heading of its first moving frame — both look ahead."""
    half = window // 2
    n = len(x)
    rows = np.arange(n, dtype=np.int64)
    start, end = idx.row_start, idx.row_end
    a, b = np.maximum(rows - half, start), np.minimum(rows + half, end)
    dx, dy = x[b] - x[a], y[b] - y[a]
    moving = (np.hypot(dx, dy) > min_speed * np.maximum((b - a) / rate_hz, 1e-9)) & (b > a)
    raw = np.arctan2(dy, dx)
    last = np.maximum.accumulate(np.where(moving, rows, -1))
    nxt = np.minimum.accumulate(np.where(moving, rows, n)[::-1])[::-1]
    src = np.where(last >= start, last, np.where(nxt <= end, nxt, -1))
    return np.where(src >= 0, raw[np.maximum(src, 0)], math.pi / 2).astype(np.float32)
