"""SUMO FCD (parquet or XML) → the 18 NGSIM columns, vectorised (no loop over rows or vehicles).

Conventions (documented in the sidecar too):
- Frame_ID = round((t − warm-up) / 0.1 s) + 1, so the first recorded step is frame 1.
- Global_Time (ms) = scene.start_epoch_ms + (Frame_ID − 1) × 100.
- Local_Y (ft) = (SUMO x − study-area origin) / 0.3048; Local_X (ft) = −SUMO y / 0.3048 (the median
  edge of lane 1 is at SUMO y = 0). Both are the front-bumper centre, as in NGSIM and SUMO's FCD.
- Global_X/Y (ft) = Local_X/Y + scene.global_offset_ft (a translation, no rotation).
- Preceding/Following: the next vehicle ahead/behind in the same lane and frame (0 when none);
  Space_Headway (ft) front-to-front distance to the preceding vehicle, Time_Headway (s) that
  distance over v_Vel; both 0 without a preceding vehicle and Time_Headway 9999.99 when v_Vel is 0,
  as in the NGSIM files.
- A vehicle's rows form one run of consecutive frames: should a vehicle leave the study area and
  come back (a SUMO teleport), only its first run is kept.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.compute as pc

from trajpool.constants import FT
from trajpool.sim.demand import fleet_types
from trajpool.sim.fcd_io import read_fcd
from trajpool.sim.network import Network
from trajpool.sim.scenes import Scene

log = logging.getLogger(__name__)

NO_SPEED_HEADWAY = 9999.99  # NGSIM's Time_Headway when the follower stands still


@dataclass(frozen=True)
class Converted:
    columns: dict[str, np.ndarray]  # the 18 NGSIM columns, NGSIM units
    dropped_rows: int  # rows of vehicles' second and later runs (teleports)


def _dictionary_map(values, mapping: dict[str, float], default: float) -> np.ndarray:
    """Map a string column through ``mapping`` via its dictionary encoding (one lookup per distinct value)."""
    enc = pc.dictionary_encode(values).combine_chunks()
    table = np.array([mapping.get(str(v), default) for v in enc.dictionary.to_pylist()], dtype=np.float64)
    return table[enc.indices.to_numpy(zero_copy_only=False)]


def fcd_to_ngsim(fcd_file: Path, network: Network, scene: Scene, warmup: float) -> Converted:
    """Read an FCD file (parquet or XML) and return the NGSIM columns sorted by (Vehicle_ID, Frame_ID)."""
    t = read_fcd(fcd_file)
    time = t["timestep_time"].to_numpy()
    vehicle = pc.cast(t["vehicle_id"], "int64").to_numpy()
    sumo_x = t["vehicle_x"].to_numpy().astype(np.float64)
    sumo_y = t["vehicle_y"].to_numpy().astype(np.float64)
    speed = t["vehicle_speed"].to_numpy().astype(np.float64)
    accel = t["vehicle_acceleration"].to_numpy().astype(np.float64)
    lane = _dictionary_map(t["vehicle_lane"], {k: float(v) for k, v in network.lane_map.items()}, -1.0)
    if np.any(lane < 0):
        raise RuntimeError("FCD holds lanes outside the lane map; the study-area edge filter is wrong")
    types = {vt.name: vt for vt in fleet_types(scene)}
    length = _dictionary_map(t["vehicle_type"], {k: v.length for k, v in types.items()}, np.nan)
    width = _dictionary_map(t["vehicle_type"], {k: v.width for k, v in types.items()}, np.nan)
    vclass = _dictionary_map(t["vehicle_type"], {k: float(v.vclass) for k, v in types.items()}, 2.0)
    frame = np.rint((time - warmup) / 0.1).astype(np.int64) + 1

    order = np.lexsort((frame, vehicle))
    vehicle, frame = vehicle[order], frame[order]
    new_vehicle = np.r_[True, vehicle[1:] != vehicle[:-1]]
    jump = np.r_[False, (frame[1:] != frame[:-1] + 1) & ~new_vehicle[1:]]
    run_id = np.cumsum(jump | new_vehicle)  # one id per (vehicle, run of consecutive frames)
    first_run = np.maximum.accumulate(np.where(new_vehicle, run_id, 0))
    keep = run_id == first_run
    order = order[keep]
    vehicle, frame = vehicle[keep], frame[keep]
    dropped = int((~keep).sum())
    if dropped:
        log.info("dropped %d FCD rows of vehicles that re-entered the study area (teleports)", dropped)

    local_x = -sumo_y[order] / FT
    local_y = (sumo_x[order] - network.origin_x) / FT
    v_vel = speed[order] / FT
    lane_id = lane[order].astype(np.int64)
    starts = np.r_[True, vehicle[1:] != vehicle[:-1]]
    seg = np.cumsum(starts) - 1
    total = np.bincount(seg)[seg]
    preceding, following, space, thw = headways(vehicle, frame, lane_id, local_y, v_vel)
    gx, gy = scene.global_offset_ft
    columns = {
        "Vehicle_ID": vehicle, "Frame_ID": frame, "Total_Frames": total,
        "Global_Time": scene.start_epoch_ms + (frame - 1) * 100,
        "Local_X": local_x, "Local_Y": local_y, "Global_X": local_x + gx, "Global_Y": local_y + gy,
        "v_Length": length[order] / FT, "v_Width": width[order] / FT, "v_Class": vclass[order],
        "v_Vel": v_vel, "v_Acc": accel[order] / FT, "Lane_ID": lane_id,
        "Preceding": preceding, "Following": following, "Space_Headway": space, "Time_Headway": thw,
    }
    return Converted(columns, dropped)


def headways(vehicle: np.ndarray, frame: np.ndarray, lane: np.ndarray, y: np.ndarray,
             v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Preceding/following ids, space headway (units of ``y``) and time headway (``y`` / ``v`` units).

    Sort by (frame, lane, y): a row's preceding vehicle is the next row of the same frame and lane.
    """
    n = len(vehicle)
    order = np.lexsort((y, lane, frame))
    f, ln = frame[order], lane[order]
    same = np.r_[(f[1:] == f[:-1]) & (ln[1:] == ln[:-1]), False]  # row i and i+1 share frame and lane
    ahead = np.where(same, np.arange(n) + 1, -1)  # sorted index of the vehicle ahead
    preceding = np.zeros(n, np.int64)
    following = np.zeros(n, np.int64)
    space = np.zeros(n)
    vs = vehicle[order]
    has = ahead >= 0
    preceding[order[has]] = vs[ahead[has]]
    following[order[ahead[has]]] = vs[has]
    space[order[has]] = y[order][ahead[has]] - y[order][has]
    thw = np.zeros(n)
    moving = v > 1e-6
    hp = preceding > 0
    thw[hp & moving] = space[hp & moving] / v[hp & moving]
    thw[hp & ~moving] = NO_SPEED_HEADWAY
    return preceding, following, space, thw


def lane_change_counts(columns: dict[str, np.ndarray], lane_roles: dict[int, str]) -> dict[str, int]:
    """Lane changes in NGSIM columns sorted by (Vehicle_ID, Frame_ID): left, right and merges.

    A change is a Lane_ID step between consecutive frames of a vehicle (left lowers it); a merge is a
    left change out of an on-ramp or auxiliary lane (docs/reference.md §3).
    """
    vid, lane = columns["Vehicle_ID"], columns["Lane_ID"]
    same = vid[1:] == vid[:-1]
    step = np.where(same, lane[1:] - lane[:-1], 0)
    frm = lane[:-1]
    roles = np.array([lane_roles.get(int(k), "") in ("onramp", "auxiliary")
                      for k in range(int(lane.max(initial=0)) + 2)])
    left, right = step < 0, step > 0
    return {"lane_changes_left": int(left.sum()), "lane_changes_right": int(right.sum()),
            "merges": int((left & roles[np.clip(frm, 0, len(roles) - 1)]).sum())}


def sumo_lane_changes(lanechange_file: Path, network: Network, begin: float, end: float) -> dict[str, int]:
    """SUMO's own lane-change log, restricted to the study area and the recorded period."""
    study = set(network.study_edges)
    left = right = 0
    for _, el in ET.iterparse(lanechange_file):
        if el.tag != "change":
            continue
        t = float(el.get("time", "nan"))
        frm = el.get("from", "")
        if begin <= t < end and frm.rsplit("_", 1)[0] in study:
            a, b = network.lane_map.get(frm), network.lane_map.get(el.get("to", ""))
            if a is not None and b is not None and a != b:
                if b < a:
                    left += 1
                else:
                    right += 1
        el.clear()
    return {"left": left, "right": right}
