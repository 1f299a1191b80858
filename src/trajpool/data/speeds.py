"""Which speed a row carries: the recorded column, or a causal estimate from the positions.

Why: the speed at t is an input of every model in the recipe (the speed anchor, the moving frame,
Polar-Vr's Vr), and recorded speeds are not always a measurement. Deo's .mat files carry none, so
the reader takes the difference of two successive positions; NGSIM's ``v_Vel`` is itself derived
from noisy positions. A difference over 0.1 s turns 15 cm of position noise into 2.1 m/s of speed
noise, 10 m at 5 s through the anchor alone, and a model trained on exact speeds trusts it
(measured: 3–4× the constant-velocity error at 5 s, docs/generalisation.md "Noisy recordings").

A speed column is judged by its own *jitter*: the robust standard deviation (1.4826 × MAD) of its
second difference over successive frames. Physical speeds change smoothly (|Δ²v| = |jerk|·dt², a few
cm/s at 10 Hz; the simulator's 0.09 m/s), a differenced noisy position does not (≈ 4.5 σ_pos / dt:
6.7 m/s at σ = 15 cm). ``speed_source="auto"`` keeps the recorded column of each recording whose
jitter is below ``JITTER_LIMIT`` (bit for bit) and replaces the others by ``causal_speed``: the
slope at t of a quadratic fitted to the longitudinal positions of the last ``WINDOW`` frames (t −
1.9 s … t) — causal, unbiased under constant acceleration, and 0.25 m/s from the true speed at 15 cm
of position noise (0.10 m/s of lag error on exact positions), where the 1-frame difference is 2.1.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from trajpool.constants import RAW_RATE_HZ
from trajpool.data.labels import TrackIndex

SPEED_SOURCES = ("auto", "recorded", "positions")
JITTER_LIMIT = 0.5  # m/s: robust std of the speed's second difference per frame above which it is noise
WINDOW = 20  # frames of the causal quadratic fit (2 s at 10 Hz)


def speed_jitter(speed: np.ndarray, idx: TrackIndex, recording: np.ndarray, n_recordings: int) -> np.ndarray:
    """(R,) m/s: per recording, 1.4826 × the median absolute second difference of ``speed`` over three
    successive frames of one track (NaN for a recording without such triples)."""
    out = np.full(n_recordings, np.nan)
    if len(speed) < 3:
        return out
    v = np.asarray(speed, dtype=np.float64)
    d2 = v[2:] - 2 * v[1:-1] + v[:-2]
    same = idx.track[2:] == idx.track[:-2]  # frames are consecutive within a track
    rec = np.asarray(recording)[2:][same].astype(np.int64)
    d2 = np.abs(d2[same])
    if len(rec) > 1 and (np.diff(rec) < 0).any():  # rows are sorted by recording in a prepared table
        order = np.argsort(rec, kind="stable")
        rec, d2 = rec[order], d2[order]
    bounds = np.searchsorted(rec, np.arange(n_recordings + 1))  # one slice per recording, O(rows)
    for r in range(n_recordings):
        sel = d2[bounds[r]:bounds[r + 1]]
        sel = sel[np.isfinite(sel)]
        if len(sel):
            out[r] = 1.4826 * float(np.median(sel))  # d2 of noise is centred: MAD about 0
    return out


def causal_speed(y: np.ndarray, idx: TrackIndex, window: int = WINDOW, rate_hz: float = RAW_RATE_HZ) -> np.ndarray:
    """(N,) float32 m/s ≥ 0: at each row the slope, at that row, of the least-squares quadratic through
    the longitudinal positions ``y`` of the track's last ``window`` rows up to it (fewer near the
    track's start: a line through what there is, and at its first row the difference to the next)."""
    y = np.asarray(y, dtype=np.float64)
    n = len(y)
    out = np.zeros(n)
    if n == 0:
        return out.astype(np.float32)
    pos = np.arange(n) - idx.row_start  # rows of the track before this one
    dt = 1.0 / rate_hz
    for k in range(1, window):  # rows with only k earlier rows: a line through those k + 1
        sel = np.flatnonzero(pos == k) if k < window - 1 else np.flatnonzero(pos >= k)
        if not len(sel):
            continue
        m = k + 1
        t = (np.arange(m) - k) * dt  # −k·dt … 0
        basis = np.stack([t ** d for d in range(3 if m >= 4 else 2)], axis=1)
        slope = np.linalg.pinv(basis)[1]  # (m,) weights: d/dt at t = 0
        for j, w in enumerate(slope):  # y at row − (k − j), summed one lag at a time (no (n, m) copy)
            out[sel] += w * y[sel - (k - j)]
    first = np.flatnonzero(pos == 0)
    nxt = np.minimum(first + 1, idx.row_end[first])
    out[first] = np.where(nxt > first, (y[nxt] - y[first]) * rate_hz, 0.0)
    return np.maximum(out, 0.0).astype(np.float32)


def resolve_speed_sources(source: str, jitter: np.ndarray) -> list[str]:
    """The speed used per recording: ``source`` itself, or for "auto" "positions" where the recorded
    column's jitter exceeds ``JITTER_LIMIT``, else "recorded"."""
    if source not in SPEED_SOURCES:
        raise ValueError(f"unknown speed_source {source!r}; valid: {', '.join(SPEED_SOURCES)}")
    if source != "auto":
        return [source] * len(jitter)
    return ["positions" if np.isfinite(j) and j > JITTER_LIMIT else "recorded" for j in jitter]


def row_speeds(speed: np.ndarray, y: np.ndarray, idx: TrackIndex, recording: np.ndarray,
               sources: Sequence[str]) -> np.ndarray:
    """The speed column to store: ``speed`` where its recording's source is "recorded" (the same
    array when all are), ``causal_speed`` elsewhere."""
    use = np.array([s == "positions" for s in sources] + [False], dtype=bool)
    if not use.any():
        return speed
    rows = use[np.minimum(np.asarray(recording, dtype=np.int64), len(sources))]
    return np.where(rows, causal_speed(y, idx), speed).astype(np.float32)
