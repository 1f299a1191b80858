"""Tiny NGSIM-format scenes with known answers, built in code (feet, ft/s, 10 Hz, US-101 lanes).

``maneuver_scene`` — one vehicle each: a left change (lane 3→2 at frame 60), a right change
(2→3 at frame 80), a merge (on-ramp 7→6 at frame 60, then auxiliary 6→5 at frame 100), a braking
vehicle (−5 ft/s² from frame 40 to 120), constant ±accelerations, a track with a 30-frame gap, all
far apart in y so they are nobody's neighbours.
``neighbour_scene`` — an ego (vehicle 10, lane 3, y = 1000 ft at frame 50) and vehicles at known
offsets (cell edges ±7.5 ft, ±90 ft, two in one cell, out-of-range ones, a late entrant).
``to_table`` turns NGSIM columns into a ``TrackTable`` (SI) without the reader, for unit tests.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from trajpool.constants import FT
from trajpool.data.readers.ngsim_text import NGSIM_COLUMNS
from trajpool.data.tracks import US101_LANE_ROLES, RecordingInfo, TrackTable
from trajpool.data.writers import write_ngsim_text

LANE_FT = 12.0
T_EGO = 50  # the frame the neighbour scene is designed around


def lane_centre(lane: float) -> float:
    return (lane - 0.5) * LANE_FT


class SceneBuilder:
    """Accumulates vehicles as NGSIM rows (feet)."""

    def __init__(self) -> None:
        self.rows: list[dict[str, np.ndarray]] = []

    def add(self, vid: int, frames: np.ndarray, x: np.ndarray, y: np.ndarray, speed: np.ndarray,
            accel: np.ndarray, lane: np.ndarray, length: float = 15.0, width: float = 6.0, vclass: int = 2) -> None:
        n = len(frames)

        def full(v):
            return np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)).copy()

        self.rows.append({
            "Vehicle_ID": full(vid), "Frame_ID": np.asarray(frames, np.float64), "Total_Frames": full(n),
            "Global_Time": np.asarray(frames, np.float64) * 100 + 1_113_433_000_000, "Local_X": full(x),
            "Local_Y": full(y), "Global_X": full(x) + 6_451_000, "Global_Y": full(y) + 1_873_000,
            "v_Length": full(length), "v_Width": full(width), "v_Class": full(vclass), "v_Vel": full(speed),
            "v_Acc": full(accel), "Lane_ID": full(lane), "Preceding": full(0), "Following": full(0),
            "Space_Headway": full(0), "Time_Headway": full(0)})

    def straight(self, vid: int, lane: int, y_at: float, speed: float, f0: int = 1, f1: int = 150,
                 at_frame: int = T_EGO, x: float | None = None, vx: float = 0.0) -> None:
        """Constant speed along +y (ft/s); y = ``y_at`` ft at ``at_frame``; lateral speed ``vx`` ft/s."""
        fr = np.arange(f0, f1 + 1)
        t = (fr - at_frame) / 10.0
        x_at = lane_centre(lane) if x is None else x
        self.add(vid, fr, x_at + vx * t, y_at + speed * t, math.hypot(speed, vx), 0.0, lane)

    def accelerating(self, vid: int, lane: int, y0: float, v0: float, acc: float, f0: int = 1, f1: int = 150,
                     acc_from: int = 1, acc_to: int = 10_000) -> None:
        """Speed v0 ft/s, acceleration ``acc`` ft/s² between frames acc_from and acc_to."""
        fr = np.arange(f0, f1 + 1)
        t = (fr - f0) / 10.0
        ta, tb = (acc_from - f0) / 10.0, (acc_to - f0) / 10.0
        tau = np.clip(t, ta, tb) - ta  # time spent accelerating so far
        speed = v0 + acc * tau
        ramp = np.where(t <= tb, 0.5 * tau ** 2, 0.5 * (tb - ta) ** 2 + (tb - ta) * (t - tb))  # ∫ tau dt
        y = y0 + v0 * t + acc * ramp
        accel = np.where((t >= ta) & (t < tb), acc, 0.0)
        self.add(vid, fr, lane_centre(lane), y, speed, accel, lane)

    def lane_change(self, vid: int, lanes: list[int], change_frames: list[int], y0: float, speed: float,
                    f0: int = 1, f1: int = 150) -> None:
        """Lane id switches from lanes[i] to lanes[i+1] at change_frames[i]; x ramps over ±10 frames."""
        fr = np.arange(f0, f1 + 1)
        lane = np.full(len(fr), lanes[0], dtype=np.float64)
        x = np.full(len(fr), lane_centre(lanes[0]))
        for (a, b), cf in zip(zip(lanes[:-1], lanes[1:]), change_frames):
            lane[fr >= cf] = b
            frac = np.clip((fr - (cf - 10)) / 20.0, 0.0, 1.0)
            x = np.where(fr >= cf - 10, lane_centre(a) + (lane_centre(b) - lane_centre(a)) * frac, x)
        self.add(vid, fr, x, y0 + speed * (fr - f0) / 10.0, speed, 0.0, lane)

    def columns(self) -> dict[str, np.ndarray]:
        cols = {c: np.concatenate([r[c] for r in self.rows]) for c in NGSIM_COLUMNS}
        order = np.lexsort((cols["Frame_ID"], cols["Vehicle_ID"]))
        return {c: v[order] for c, v in cols.items()}

    def write(self, path: str | Path) -> Path:
        write_ngsim_text(path, self.columns())
        return Path(path)


def maneuver_scene() -> SceneBuilder:
    s = SceneBuilder()
    s.lane_change(1, [3, 2], [60], y0=100.0, speed=40.0)  # left
    s.lane_change(2, [2, 3], [80], y0=1100.0, speed=40.0)  # right
    s.lane_change(3, [7, 6, 5], [60, 100], y0=2100.0, speed=40.0)  # merge from the on-ramp, then from aux
    s.accelerating(4, 1, y0=3100.0, v0=50.0, acc=-5.0, acc_from=40, acc_to=120)  # braking
    s.accelerating(5, 4, y0=4100.0, v0=40.0, acc=0.3 / FT)  # +0.3 m/s² throughout → speeding
    s.accelerating(6, 5, y0=5100.0, v0=40.0, acc=0.1 / FT)  # +0.1 m/s² → constant
    s.accelerating(7, 5, y0=6100.0, v0=60.0, acc=-0.3 / FT)  # −0.3 m/s² → slowing
    fr = np.r_[np.arange(1, 61), np.arange(91, 181)]  # a 30-frame gap → two tracks
    s.add(8, fr, lane_centre(2), 7100.0 + 40.0 * (fr - 1) / 10.0, 40.0, 0.0, 2)
    return s


# Neighbour scene: vehicle → (lane, Δy ft at T_EGO, expected grid cell or None, in distance set?)
NEIGHBOURS: dict[int, tuple[int, float, int | None, bool]] = {
    11: (3, +7.5, 1 * 13 + 7, True),  # cell edge: round half up → row 7
    12: (3, -7.5, None, True),  # row 6 of the own lane: the ego's cell, not a grid neighbour
    13: (2, +90.0, None, True),  # |Δy| = 90 ft: outside the grid (strict), inside d_lon (inclusive)
    14: (4, -90.0, None, True),
    15: (4, -82.5, 2 * 13 + 1, True),  # edge between rows 0 and 1 → row 1
    16: (2, +30.0, 0 * 13 + 8, True),  # faster (35 ft/s), at the centre of row 8
    17: (2, +32.0, None, True),  # same cell as 16 but 2 ft off-centre: loses the cell, stays a distance nbr
    18: (5, 0.0, None, False),  # two lanes right, Δx = 24 ft > d_lat
    19: (3, +100.0, None, False),  # too far ahead
    20: (4, +45.0, None, False),  # enters at frame 41: no full history at T_EGO
    21: (4, +60.0, 2 * 13 + 10, False),  # Δx = 5.5 m > d_lat, drifts right at 1 ft/s
}
EGO_Y = 1000.0
EGO_SPEED = 30.0


def neighbour_scene() -> SceneBuilder:
    s = SceneBuilder()
    s.straight(10, 3, EGO_Y, EGO_SPEED)
    for vid, (lane, dy, _, _) in NEIGHBOURS.items():
        speed = 35.0 if vid == 16 else EGO_SPEED
        if vid == 20:
            s.straight(vid, lane, EGO_Y + dy, speed, f0=41)
        elif vid == 21:
            s.straight(vid, lane, EGO_Y + dy, speed, x=lane_centre(3) + 5.5 / FT, vx=1.0)
        else:
            s.straight(vid, lane, EGO_Y + dy, speed)
    return s


def with_duplicate(cols: dict[str, np.ndarray], vid: int, k: int = 10) -> dict[str, np.ndarray]:
    """The columns with the k-th row of vehicle ``vid`` written twice (an exact duplicate row)."""
    i = int(np.flatnonzero(cols["Vehicle_ID"] == vid)[k])
    return {c: np.insert(v, i, v[i]) for c, v in cols.items()}


def to_table(cols: dict[str, np.ndarray], location: str | None = "us101", name: str = "scene") -> TrackTable:
    """NGSIM columns (feet) → sorted ``TrackTable`` (SI), one recording — a stand-in for the reader."""
    roles = dict(US101_LANE_ROLES) if location == "us101" else None
    info = RecordingInfo(name=name, source=f"{name}.txt", location=location, lane_roles=roles)
    n = len(cols["Vehicle_ID"])
    table = TrackTable(
        recording=np.zeros(n, np.int32), vehicle=cols["Vehicle_ID"], frame=cols["Frame_ID"],
        x=cols["Local_X"] * FT, y=cols["Local_Y"] * FT, speed=cols["v_Vel"] * FT, accel=cols["v_Acc"] * FT,
        lane=cols["Lane_ID"], length=cols["v_Length"] * FT, width=cols["v_Width"] * FT, vclass=cols["v_Class"],
        recordings=[info])
    return table.sort()


def disagreeing_accel_table(n_frames: int = 100) -> TrackTable:
    """Two recordings (SI), one vehicle (id 5) each, frames 0…99: the speed falls at −0.5 m/s²
    throughout, while the recorded accel column says 0 before frame 40 and +0.5 m/s² from it
    (recording 0, "with-accel") or is all zeros (recording 1, "no-accel": a format without it)."""
    fr = np.arange(n_frames)
    one = dict(vehicle=np.full(n_frames, 5), frame=fr, x=np.full(n_frames, 1.8), y=2.0 * fr - 0.0025 * fr ** 2,
               speed=20.0 - 0.05 * fr, lane=np.full(n_frames, 2), length=np.full(n_frames, 4.5),
               width=np.full(n_frames, 1.8), vclass=np.full(n_frames, 2))
    cols = {k: np.concatenate([v, v]) for k, v in one.items()}
    cols["recording"] = np.repeat([0, 1], n_frames)
    cols["accel"] = np.concatenate([np.where(fr >= 40, 0.5, 0.0), np.zeros(n_frames)])
    recs = [RecordingInfo("with-accel", "a.txt"), RecordingInfo("no-accel", "b.txt")]
    return TrackTable.from_columns(cols, recs)


def events_scene() -> SceneBuilder:
    """Ten vehicles, far apart; with the default vehicle split (max id 10) 1–7 are train, 8 val,
    9–10 test. Lane-change vehicles per split: train left {1, 2}, right {2, 5}, merge {3};
    val left {8}; test left {9}, right {10}, merge {9}."""
    s = SceneBuilder()
    s.lane_change(1, [3, 2], [60], y0=100.0, speed=40.0)
    s.lane_change(2, [3, 2, 3], [60, 120], y0=1100.0, speed=40.0)  # a left, then a right
    s.lane_change(3, [7, 6, 5], [60, 100], y0=2100.0, speed=40.0)  # two merges (on-ramp, auxiliary)
    s.straight(4, 2, 3100.0, 40.0)
    s.lane_change(5, [2, 3], [80], y0=4100.0, speed=40.0)
    s.straight(6, 3, 5100.0, 40.0)
    s.straight(7, 4, 6100.0, 40.0)
    s.lane_change(8, [4, 3], [60], y0=7100.0, speed=40.0)
    s.lane_change(9, [7, 6, 5, 4], [40, 80, 120], y0=8100.0, speed=40.0)  # merge, merge, then a plain left
    s.lane_change(10, [3, 4], [90], y0=9100.0, speed=40.0)
    return s


T_CAUSAL = 60  # the prediction time the causality scene is designed around


def causality_scene() -> SceneBuilder:
    """Around t = ``T_CAUSAL``: an ego (10, lane 3) that changes to lane 2 with the lane id switching
    at frame 62 (x ramps over 52…72, so it is already turning at t), neighbours ahead and behind in
    the three lanes, one (12) changing 4 → 3 at 66, a vehicle (13) standing still until frame 64 and
    then pulling away diagonally, a creeping one (14, 1 ft/s, below the standing threshold), one
    that leaves right after t (18) and a late entrant without a full history at t (17)."""
    s = SceneBuilder()
    y_ego = 1000.0

    def at(dy, speed):  # y at frame 1 for Δy at t
        return y_ego + dy - speed * (T_CAUSAL - 1) / 10.0

    s.lane_change(10, [3, 2], [62], y0=at(0.0, 30.0), speed=30.0)
    s.straight(11, 2, y_ego + 30.0, 35.0, at_frame=T_CAUSAL)
    s.lane_change(12, [4, 3], [66], y0=at(-40.0, 33.0), speed=33.0)
    fr = np.arange(1, 151)
    go = np.clip((fr - 64) / 10.0, 0.0, None)  # s since it started moving
    speed = np.where(go > 0, np.hypot(8.0 * go, 2.0), 0.0)  # 8 ft/s² along y, 2 ft/s to the right
    s.add(13, fr, lane_centre(4) + 2.0 * go, y_ego + 20.0 + 4.0 * go ** 2, speed, np.where(fr > 64, 8.0, 0.0), 4)
    s.straight(14, 2, y_ego - 20.0, 1.0, at_frame=T_CAUSAL)
    s.straight(15, 3, y_ego + 60.0, 30.0, at_frame=T_CAUSAL)
    s.straight(16, 3, y_ego - 50.0, 36.0, at_frame=T_CAUSAL)
    s.straight(17, 4, y_ego - 10.0, 30.0, f0=35, at_frame=T_CAUSAL)
    s.straight(18, 2, y_ego + 70.0, 30.0, f1=T_CAUSAL + 3, at_frame=T_CAUSAL)
    return s


def perturb_after(cols: dict[str, np.ndarray], t: int, seed: int = 0) -> dict[str, np.ndarray]:
    """NGSIM columns with every row after frame ``t`` changed (x, y, speed, accel, lane), within the
    valid ranges so cleaning keeps them; some y moved 3000 ft back (below every earlier position)."""
    rng = np.random.default_rng(seed)
    out = {c: v.copy() for c, v in cols.items()}
    late = np.flatnonzero(cols["Frame_ID"] > t)
    n = len(late)
    out["Local_X"][late] += rng.normal(0.0, 3.0, n)
    out["Local_Y"][late] += rng.normal(0.0, 20.0, n) - 3000.0 * (rng.random(n) < 0.2)
    out["v_Vel"][late] = np.abs(out["v_Vel"][late] + rng.normal(0.0, 5.0, n))
    out["v_Acc"][late] += rng.normal(0.0, 3.0, n)
    out["Lane_ID"][late] = rng.integers(1, 9, n)
    return out
