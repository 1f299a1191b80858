"""Do a track table's values fit the units it says? The checks that catch feet taken as metres (and the reverse).

A file's units come with its format (NGSIM and Deo files are in feet, highD in metres); an in-memory
table states them (``trajpool.predict.as_track_table``). ``check_units`` refuses such a table whose
values only make sense in other units, naming the column, the range found and what was expected: a
table in feet read as metres otherwise yields predictions 3.3× too far, with no error anywhere.
``lane_spacing`` is also what the NGSIM readers' metres-passed-as-feet warning looks at (``_ngsim.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from trajpool.data.cleaning import MAX_SPEED
from trajpool.data.tracks import LENGTH_UNITS
from trajpool.errors import InputError

MAX_LANES = 12  # lane ids beyond this are not lanes of a highway section (NGSIM's 0/99 fillers)


@dataclass(frozen=True)
class Plausible:
    """What a statistic of a column (SI) must lie in, and what it is: the error's words."""

    what: str  # e.g. "median width"
    low: float
    high: float
    unit: str  # SI unit of the statistic ("m", "m/s", "" for a ratio)
    why: str  # what the range stands for


WIDTH = Plausible("median width", 0.6, 3.0, "m", "road vehicles are 0.6–3 m wide (a car 1.8 m, 6 ft)")
LENGTH = Plausible("median length", 1.5, 12.0, "m", "most road vehicles are 1.5–12 m long (a car 4.5 m, 15 ft)")
LANE_SPACING = Plausible("lane spacing (median x of adjacent lanes)", 2.0, 6.0, "m",
                         "highway lanes are 2–6 m apart (12 ft = 3.66 m)")
SPEED = Plausible("99th percentile of speed", 0.0, MAX_SPEED, "m/s",
                  f"no road vehicle is faster than {MAX_SPEED:g} m/s (~200 mph)")
SPEED_RATIO = Plausible("median ratio of speed to the speed of the x, y displacement", 0.67, 1.5, "",
                        "speed and positions in the same units (and frames at 10 Hz) give a ratio of 1")
MIN_MOVING = 2.0  # m/s: the displacement speed below which a row says nothing about the ratio


def lane_spacing(x: np.ndarray, lane: np.ndarray) -> float | None:
    """Median distance between adjacent lanes' centres (the median x of each lane) per lane id, in x's
    units; None with fewer than 3 lanes among ids 1–``MAX_LANES``."""
    lane = np.asarray(lane)
    lanes = np.unique(lane[np.isfinite(lane) & (lane >= 1) & (lane <= MAX_LANES)])
    if len(lanes) < 3:
        return None
    centres = np.array([np.median(x[lane == k]) for k in lanes])  # ≤ 12 lanes: not a hot loop
    return float(np.median(np.diff(centres) / np.diff(lanes)))


def check_units(cols: Mapping[str, np.ndarray], given: set[str], units: str,
                displacement_speed: np.ndarray, source: str = "<tracks>") -> None:
    """InputError when a statistic of the table (columns in SI, converted from ``units``) is outside
    what a highway recording holds. ``given``: the columns the caller gave (defaults prove nothing);
    ``displacement_speed``: m/s of each row from its positions (``as_track_table``'s estimate)."""
    speed_given = "speed" in given
    checks: list[tuple[Plausible, str, np.ndarray, float | None]] = []  # (rule, column, values, statistic)
    for name, rule in (("width", WIDTH), ("length", LENGTH)):
        if name in given and len(cols[name]):
            checks.append((rule, name, cols[name], float(np.nanmedian(cols[name]))))
    spacing = lane_spacing(np.asarray(cols["x"], float), cols["lane"])
    if spacing is not None:
        checks.append((LANE_SPACING, "x", cols["x"], spacing))
    speed = cols["speed"] if speed_given else displacement_speed
    if len(speed):
        checks.append((SPEED, "speed" if speed_given else "x, y (the speed of their displacement)", speed,
                       float(np.nanpercentile(speed, 99))))
    moving = np.isfinite(displacement_speed) & (displacement_speed > MIN_MOVING)
    if speed_given and moving.sum() >= 10:
        ratio = float(np.nanmedian(cols["speed"][moving] / displacement_speed[moving]))
        checks.append((SPEED_RATIO, "speed", cols["speed"], ratio))
    for rule, column, values, stat in checks:
        if stat is not None and not rule.low <= stat <= rule.high:
            raise InputError(source, _message(rule, column, values, stat, units))


def _message(rule: Plausible, column: str, values: np.ndarray, stat: float, units: str) -> str:
    """What was found, in SI and in the units given, what was expected, and which units would fit."""
    per_m = LENGTH_UNITS[units]
    found = f"{rule.what} {stat:.3g}{' ' + rule.unit if rule.unit else ''}"
    finite = np.asarray(values, float)[np.isfinite(np.asarray(values, float))]
    if rule.unit and len(finite):
        lo, hi = float(finite.min()), float(finite.max())
        found += f" (values {lo:.4g} to {hi:.4g} {rule.unit}"
        found += f", given as {lo * per_m:.4g} to {hi * per_m:.4g} {units}" if units != "m" else ""
        found += ")"
    expected = f"expected {rule.low:g}–{rule.high:g}{' ' + rule.unit if rule.unit else ''}: {rule.why}"
    too_big = stat > rule.high
    if rule is SPEED_RATIO:
        hint = ("speed and x, y are in different units, or the frames are not 10 Hz frame numbers; "
                "give every length-based column in the units passed")
    elif too_big and units == "m":
        hint = ("the values look like feet (or km/h): a table in feet takes units='ft'" if rule is SPEED else
                "the values look like feet: pass units='ft'")
    elif not too_big and units == "ft":
        hint = "the values look like metres: pass units='m'"
    else:
        hint = f"check the column (units={units!r} was passed)"
    return f"column {column}: {found}; {expected}; {hint}"
