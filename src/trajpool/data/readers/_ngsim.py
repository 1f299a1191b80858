"""What the NGSIM formats share: the 18 trajectory columns, the six periods, NGSIM → SI and back.

Used by the text reader (``ngsim_text``), the combined-CSV reader (``ngsim_csv``), the Deo ``.mat``
reader (dataset ids 1–6 are the periods) and the writers (``trajpool.data.writers``). Private to
``trajpool.data``: the public names of the formats stay in their reader modules
(``ngsim_text.NGSIM_COLUMNS``, ``ngsim_text.NGSIM_PERIODS``).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from trajpool.constants import FT
from trajpool.data.readers.units import lane_spacing
from trajpool.data.tracks import SourceFrame

log = logging.getLogger(__name__)

NGSIM_COLUMNS: tuple[str, ...] = (
    "Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y", "Global_X",
    "Global_Y", "v_Length", "v_Width", "v_Class", "v_Vel", "v_Acc", "Lane_ID", "Preceding",
    "Following", "Space_Headway", "Time_Headway",
)
INTEGER_COLUMNS = frozenset({"Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "v_Class",
                             "Lane_ID", "Preceding", "Following"})

# The six NGSIM periods (docs/reference.md §2) in 24 h time → location. Deo's dataset ids 1–6 follow this order.
NGSIM_PERIODS: tuple[tuple[str, str], ...] = (
    ("us101", "0750-0805"), ("us101", "0805-0820"), ("us101", "0820-0835"),
    ("i80", "1600-1615"), ("i80", "1700-1715"), ("i80", "1715-1730"),
)

# Where NGSIM's rows live: feet, Local_X/Local_Y (trajpool's x/y are them in metres), 10 Hz Frame_ID.
NGSIM_SOURCE_FRAME = SourceFrame(
    units="ft", names=("Local_X", "Local_Y", "Frame_ID"),
    axes="Local_X lateral (right of travel, from the section's left edge), Local_Y longitudinal (direction of "
         "travel, from the section's entry edge)")

# A field that is a number (as pyarrow's float cast reads it): used to point at the first one that is not.
NUMBER_RE = r"(?i)^[+-]?((\d+\.?\d*)|(\.\d+))(e[+-]?\d+)?$|^[+-]?(nan|inf|infinity)$"


def warn_if_metres(path: Path, columns: dict[str, np.ndarray]) -> None:
    """Warn when positions look like metres passed as feet (vehicles ~4.5 'ft' long, lanes ~3.7 'ft').

    ``columns``: NGSIM-named columns in NGSIM units. Looks at every 7th row (cheap).
    """
    warn_if_metres_sampled(path, {k: columns[k][::7] for k in ("v_Length", "Local_X", "Local_Y", "Lane_ID",
                                                                 "Frame_ID")})


def warn_if_metres_sampled(path: Path, c: dict[str, np.ndarray]) -> None:
    """``warn_if_metres`` given its sample already: every 7th row (0, 7, 14, …) of v_Length, Local_X,
    Local_Y, Lane_ID and Frame_ID (what a reader that never holds whole NGSIM columns passes)."""
    length = c["v_Length"]
    length = length[np.isfinite(length) & (length > 0)]
    reasons = []
    if len(length) and np.median(length) < 8.0:
        reasons.append(f"median v_Length {np.median(length):.1f} ft")
    spacing = lane_spacing(c["Local_X"], c["Lane_ID"])
    if spacing is not None and 0 < spacing < 7.0:
        reasons.append(f"lane spacing {spacing:.1f} ft")
    y, frames = c["Local_Y"], c["Frame_ID"]
    if len(y) > 2000 and np.ptp(frames) > 3000 and np.ptp(y[np.isfinite(y)]) < 800:
        reasons.append(f"Local_Y range {np.ptp(y[np.isfinite(y)]):.0f} ft")
    if reasons:
        log.warning("%s: positions look like metres passed as feet (%s; NGSIM text is in feet: "
                    "vehicles ~15 ft, lanes ~12 ft)", path, ", ".join(reasons))


def table_from_ngsim(v: dict[str, np.ndarray], recording: int | np.ndarray = 0) -> dict[str, np.ndarray]:
    """TrackTable columns (SI) from NGSIM-named columns (feet, ft/s, ft/s²)."""
    lane = v["Lane_ID"]
    vclass = v["v_Class"]
    n = len(lane)
    return {
        "recording": np.broadcast_to(np.asarray(recording, np.int32), (n,)).copy(),
        "vehicle": v["Vehicle_ID"].astype(np.int64),
        "frame": v["Frame_ID"].astype(np.int64),
        "x": v["Local_X"] * FT,
        "y": v["Local_Y"] * FT,
        "speed": v["v_Vel"] * FT,
        "accel": v["v_Acc"] * FT,
        # a non-finite lane becomes 0, which cleaning drops and counts as "bad lane"
        "lane": np.where(np.isfinite(lane) & (np.abs(lane) < 30000), lane, 0).astype(np.int16),
        "length": v["v_Length"] * FT,
        "width": v["v_Width"] * FT,
        "vclass": np.where(np.isfinite(vclass) & (np.abs(vclass) < 100), vclass, 0).astype(np.int8),
    }
