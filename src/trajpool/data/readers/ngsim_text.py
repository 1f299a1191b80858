"""NGSIM trajectory text files: 18 whitespace-separated numeric columns, feet, 10 Hz (SPEC §2).

This module holds the format's column list and the writer (used by the simulator and by test
fixtures); the reader lives beside it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from trajpool.io import atomic_path

NGSIM_COLUMNS: tuple[str, ...] = (
    "Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y", "Global_X",
    "Global_Y", "v_Length", "v_Width", "v_Class", "v_Vel", "v_Acc", "Lane_ID", "Preceding",
    "Following", "Space_Headway", "Time_Headway",
)
INTEGER_COLUMNS = frozenset({"Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "v_Class",
                             "Lane_ID", "Preceding", "Following"})


def write_ngsim_text(path: str | Path, columns: dict[str, np.ndarray]) -> None:
    """Write the 18 NGSIM columns (NGSIM units: feet, ft/s, ft/s², ms) as a text file, atomically.

    Integer columns are written as integers, the others rounded to 3 decimals (pyarrow's
    columnar writer: ~0.5 M rows/s, where a per-row Python formatter is 10× slower).
    """
    missing = [c for c in NGSIM_COLUMNS if c not in columns]
    if missing:
        raise ValueError(f"write_ngsim_text: missing column(s) {missing}")
    n = len(columns["Vehicle_ID"])
    arrays = []
    for name in NGSIM_COLUMNS:
        col = np.asarray(columns[name])
        if col.shape != (n,):
            raise ValueError(f"write_ngsim_text: column {name} has shape {col.shape}, expected ({n},)")
        if name in INTEGER_COLUMNS:
            arrays.append(pa.array(np.rint(col).astype(np.int64)))
        else:
            arrays.append(pa.array(np.round(col.astype(np.float64), 3)))
    table = pa.table(arrays, names=list(NGSIM_COLUMNS))
    options = pacsv.WriteOptions(include_header=False, delimiter=" ", quoting_style="none")
    with atomic_path(path) as tmp:
        pacsv.write_csv(table, tmp, options)
