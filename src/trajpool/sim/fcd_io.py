"""Reading SUMO's FCD output: parquet (fast, SUMO builds with Parquet) or XML (the fallback).

Both give one pyarrow table with the parquet writer's column names: ``timestep_time``,
``vehicle_id``, ``vehicle_x``, ``vehicle_y``, ``vehicle_speed``, ``vehicle_acceleration``,
``vehicle_lane``, ``vehicle_type``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

FCD_COLUMNS = ("timestep_time", "vehicle_id", "vehicle_x", "vehicle_y", "vehicle_speed",
               "vehicle_acceleration", "vehicle_lane", "vehicle_type")
_XML_ATTRS = ("x", "y", "speed", "acceleration")


def read_fcd(path: Path) -> pa.Table:
    """The FCD rows of ``path`` (``.parquet`` or ``.xml``) as a table of ``FCD_COLUMNS``."""
    path = Path(path)
    if path.suffix == ".parquet":
        return pq.read_table(path, columns=list(FCD_COLUMNS))
    return read_fcd_xml(path)


def read_fcd_xml(path: Path) -> pa.Table:
    """Parse an FCD XML file in one streaming pass (elements are cleared as they are read)."""
    times: list[float] = []
    ids: list[str] = []
    lanes: list[str] = []
    types: list[str] = []
    nums: dict[str, list[str]] = {a: [] for a in _XML_ATTRS}
    now = float("nan")
    for event, el in ET.iterparse(path, events=("start", "end")):
        if event == "start":
            if el.tag == "timestep":
                now = float(el.get("time", "nan"))
            continue
        if el.tag == "vehicle":
            get = el.get
            times.append(now)
            ids.append(get("id", ""))
            lanes.append(get("lane", ""))
            types.append(get("type", ""))
            for a in _XML_ATTRS:
                nums[a].append(get(a, "nan"))
            el.clear()
        elif el.tag == "timestep":
            el.clear()
    columns = {"timestep_time": pa.array(np.array(times, dtype=np.float64)), "vehicle_id": pa.array(ids)}
    for a in _XML_ATTRS:
        columns[f"vehicle_{a}"] = pa.array(np.array(nums[a], dtype=np.float64))
    columns["vehicle_lane"] = pa.array(lanes)
    columns["vehicle_type"] = pa.array(types)
    return pa.table({c: columns[c] for c in FCD_COLUMNS})
