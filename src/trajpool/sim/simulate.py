"""``simulate``: a scene → SUMO → ``<out>/<scene>-sim-s<seed>.txt`` (NGSIM text) + ``<stem>.json``.

The sidecar carries what the NGSIM text cannot: scene, options, location, lane roles, SUMO version,
the coordinate conventions and counts. It holds no timestamps or paths, so the same options and
seed give byte-identical files.
"""

from __future__ import annotations

import logging
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trajpool import __version__
from trajpool.data.writers import write_ngsim_text
from trajpool.errors import TrajpoolError
from trajpool.io import write_json_atomic
from trajpool.sim.fcd import fcd_to_ngsim, lane_change_counts, sumo_lane_changes
from trajpool.sim.run import run_sumo
from trajpool.sim.scenes import SCENES

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimResult:
    path: Path  # the NGSIM text file
    sidecar: Path  # <stem>.json
    meta: dict[str, Any]
    seconds: float  # wall time


def output_stem(scene: str, seed: int) -> str:
    return f"{scene}-sim-s{int(seed)}"


def simulate(scene: str, out_dir: str | Path, *, minutes: float = 15.0, seed: int = 0, demand_scale: float = 1.0,
             lc_model: str = "sl2015", warmup: float | None = None, keep_work: str | Path | None = None,
             lc_duration: float | None = None) -> SimResult:
    """Simulate ``minutes`` recorded minutes of ``scene`` and write the NGSIM file and its sidecar.

    ``lc_duration`` (s, LC2013 only): how long a lane change takes (``run.LC_DURATION`` by default).
    ``warmup`` (s, unrecorded) defaults to the scene's; ``keep_work`` keeps SUMO's files (network,
    routes, FCD, lane-change log) in that folder instead of a temporary one.
    """
    if scene not in SCENES:
        raise TrajpoolError(f"unknown scene {scene!r}; valid scenes: {', '.join(SCENES.names())}")
    sc = SCENES.get(scene)
    start = time.perf_counter()
    out_dir = Path(out_dir)
    with tempfile.TemporaryDirectory(prefix="trajpool-sim-") as tmp:
        work = Path(keep_work) if keep_work is not None else Path(tmp)
        run = run_sumo(sc, work, minutes=minutes, seed=seed, demand_scale=demand_scale, lc_model=lc_model,
                       warmup=warmup, lc_duration=lc_duration)
        conv = fcd_to_ngsim(run.fcd_file, run.network, sc, run.warmup)
        sumo_lc = sumo_lane_changes(run.lanechange_file, run.network, run.warmup, run.warmup + run.duration)
    cols = conv.columns
    if len(cols["Vehicle_ID"]) == 0:
        raise TrajpoolError(f"scene {scene}: no vehicle reached the study area in {minutes} min")
    counts = {"vehicles": int(len(np.unique(cols["Vehicle_ID"]))), "rows": int(len(cols["Vehicle_ID"])),
              "frames": int(cols["Frame_ID"].max()), **lane_change_counts(cols, sc.lane_roles),
              "sumo_lane_changes_left": sumo_lc["left"], "sumo_lane_changes_right": sumo_lc["right"],
              "vehicles_scheduled": run.vehicles_scheduled, "dropped_rows": conv.dropped_rows}
    stem = output_stem(scene, seed)
    path, sidecar = out_dir / f"{stem}.txt", out_dir / f"{stem}.json"
    meta = {
        "format": "trajpool-sim", "trajpool_version": __version__, "scene": scene, "location": sc.location,
        "lane_roles": {str(k): v for k, v in sorted(sc.lane_roles.items())},
        "options": {"minutes": minutes, "seed": int(seed), "demand_scale": demand_scale, "lc_model": lc_model,
                    "lc_duration_s": run.lc_duration, "warmup_s": run.warmup},
        "sumo_version": run.version, "frame_rate": 10.0,
        "study_area": {"length_m": sc.study_length, "lane_width_m": sc.lane_width},
        "conventions": {
            "units": "NGSIM: ft, ft/s, ft/s^2, ms",
            "Frame_ID": "round((t - warmup_s) / 0.1) + 1",
            "Global_Time": f"{sc.start_epoch_ms} + (Frame_ID - 1) * 100",
            "Global_X": f"Local_X + {sc.global_offset_ft[0]}", "Global_Y": f"Local_Y + {sc.global_offset_ft[1]}",
            "Local_X": "lateral, ft from the median edge of lane 1, front-bumper centre",
            "Local_Y": "longitudinal, ft from the upstream end of the study area, front bumper",
            "Time_Headway": "0 without a preceding vehicle, 9999.99 when v_Vel is 0",
        },
        "counts": counts,
    }
    write_ngsim_text(path, cols)
    write_json_atomic(sidecar, meta)
    seconds = time.perf_counter() - start
    log.info("wrote %s (%d vehicles, %d rows, %d left / %d right lane changes, %d merges) in %.1f s",
             path, counts["vehicles"], counts["rows"], counts["lane_changes_left"], counts["lane_changes_right"],
             counts["merges"], seconds)
    return SimResult(path, sidecar, meta, seconds)
