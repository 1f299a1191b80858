"""Cleaning: impossible rows dropped with counts, duplicates, gaps interpolated or kept."""

import json

import numpy as np
import pytest

from trajpool.data.cleaning import (
    MAX_ACCEL,
    MAX_LENGTH,
    MAX_POSITION,
    MAX_SPEED,
    MAX_WIDTH,
    REASONS,
    VALID_RANGES,
    CleaningReport,
    clean,
)
from trajpool.data.tracks import RecordingInfo, TrackTable
from trajpool.errors import InputError


def _table(vehicle, frame, **over):
    n = len(frame)
    cols = dict(recording=np.zeros(n), vehicle=np.asarray(vehicle), frame=np.asarray(frame),
                x=np.full(n, 1.8), y=np.asarray(frame, float) * 1.2, speed=np.full(n, 12.0),
                accel=np.zeros(n), lane=np.ones(n), length=np.full(n, 4.5), width=np.full(n, 1.8),
                vclass=np.full(n, 2))
    cols.update({k: np.asarray(v) for k, v in over.items()})
    return TrackTable(**cols, recordings=[RecordingInfo("rec", "test.txt")])


def test_short_gap_interpolated_long_gap_kept():
    frame = [1, 2, 5, 6, 20, 21]  # gap of 2 missing frames, then one of 13
    t = _table([1] * 6, frame, speed=[10, 10, 16, 16, 16, 16], lane=[2, 2, 3, 3, 3, 3])
    c, r = clean(t)
    assert c.frame.tolist() == [1, 2, 3, 4, 5, 6, 20, 21]
    np.testing.assert_allclose(c.y[2:4], [3 * 1.2, 4 * 1.2])
    np.testing.assert_allclose(c.speed[2:4], [12, 14])  # linear between 10 at frame 2 and 16 at 5
    assert c.lane[2:4].tolist() == [2, 2]  # the previous row's lane
    assert (r.gaps_interpolated, r.rows_interpolated, r.long_gaps) == (1, 2, 1)
    assert r.rows_in == 6 and r.rows_out == 8


def test_gap_of_exactly_max_gap_is_filled():
    c, r = clean(_table([1, 1], [1, 5]))  # 3 missing frames
    assert c.frame.tolist() == [1, 2, 3, 4, 5] and r.long_gaps == 0
    c, r = clean(_table([1, 1], [1, 6]))  # 4 missing frames
    assert c.frame.tolist() == [1, 6] and r.long_gaps == 1
    c, r = clean(_table([1, 1], [1, 6]), max_gap=4)
    assert len(c) == 6


def test_gaps_are_not_bridged_between_vehicles():
    c, r = clean(_table([1, 1, 2, 2], [1, 2, 4, 5]))
    assert len(c) == 4 and r.gaps_interpolated == 0 and r.long_gaps == 0 and r.tracks == 2


def test_impossible_rows_dropped_with_counts_per_reason():
    n = 8
    t = _table([1] * n, list(range(1, n + 1)),
               x=[1.8, np.nan, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8],
               length=[4.5, 4.5, -1, 4.5, 4.5, 4.5, 4.5, 4.5],
               lane=[1, 1, 1, 0, 1, 1, 1, 1],
               speed=[12, 12, 12, 12, 150, 12, 12, 12],
               accel=[0, 0, 0, 0, 0, np.inf, 80, 0])
    c, r = clean(t)
    assert r.dropped == {"non_finite": 2, "bad_size": 1, "bad_lane": 1, "negative_speed": 0, "absurd_speed": 1,
                         "absurd_accel": 1, "absurd_position": 0}
    assert r.rows_dropped == 6 and r.rows_out == 2 + 0  # frames 1 and 8 left; gap 6 > 3 stays
    assert c.frame.tolist() == [1, 8] and r.long_gaps == 1


def test_duplicates_exact_dropped_conflicting_reported():
    t = _table([1, 1, 1, 1], [1, 2, 2, 3])
    c, r = clean(t)
    assert r.exact_duplicates == 1 and r.conflicting_duplicates == 0 and c.frame.tolist() == [1, 2, 3]
    t = _table([1, 1, 1, 1, 1], [1, 2, 2, 2, 3], x=[1.8, 1.8, 5.0, 1.8, 1.8])
    c, r = clean(t)
    assert (r.exact_duplicates, r.conflicting_duplicates) == (1, 1)
    assert c.frame.tolist() == [1, 2, 3] and c.x[1] == 1.8  # the first in source order is kept
    with pytest.raises(InputError, match="vehicle 1, frame 2"):
        clean(t, strict=True)


def test_sorts_and_keeps_one_row_tracks():
    t = _table([3, 1, 1, 2], [5, 2, 1, 9])
    c, r = clean(t)
    assert c.vehicle.tolist() == [1, 1, 2, 3] and c.frame.tolist() == [1, 2, 9, 5]
    assert r.tracks == 3 and r.one_row_tracks == 2


def test_report_json_and_summary():
    _, r = clean(_table([1, 1, 1], [1, 3, 3]))
    assert isinstance(r, CleaningReport)
    d = json.loads(json.dumps(r.to_json()))
    assert d["exact_duplicates"] == 1 and d["rows_interpolated"] == 1 and d["rows_dropped"] == 0
    line = r.summary()
    assert "\n" not in line and "1 gaps interpolated" in line


def test_empty_table():
    c, r = clean(_table([], []))
    assert len(c) == 0 and r.rows_out == 0 and r.tracks == 0


# one bad value per case: (column, value, reason, the range the strict message names)
BAD_VALUES = [
    ("x", np.nan, "non_finite", "finite"),
    ("accel", -np.inf, "non_finite", "finite"),
    ("length", 0.0, "bad_size", "(0, 60]"),
    ("length", MAX_LENGTH + 0.5, "bad_size", "(0, 60]"),
    ("width", -1.8, "bad_size", "(0, 10]"),
    ("width", MAX_WIDTH + 0.1, "bad_size", "(0, 10]"),
    ("lane", 0, "bad_lane", "[1, inf)"),
    ("speed", -1.524, "negative_speed", "[0, 90]"),  # −5 ft/s, the fuzzer's v_Vel
    ("speed", MAX_SPEED + 1, "absurd_speed", "[0, 90]"),
    ("accel", -MAX_ACCEL - 1, "absurd_accel", "[-50, 50]"),
    ("accel", MAX_ACCEL + 1, "absurd_accel", "[-50, 50]"),
    ("x", -2 * MAX_POSITION, "absurd_position", "[-1e+06, 1e+06]"),
    ("y", 2 * MAX_POSITION, "absurd_position", "[-1e+06, 1e+06]"),
]


def _with_bad(column, value, k=2):
    """Five consecutive frames of vehicle 7 with ``column`` = ``value`` at frame k + 1 (row k)."""
    t = _table([7] * 5, [1, 2, 3, 4, 5])
    col = getattr(t, column).copy()
    col[k] = value
    setattr(t, column, col)
    return t


def test_every_reason_of_the_table_is_tested():
    assert set(REASONS) == {r for _, _, r, _ in BAD_VALUES}
    assert {v.column for v in VALID_RANGES} == {"x", "y", "speed", "accel", "lane", "length", "width"}


@pytest.mark.parametrize("column, value, reason, valid", BAD_VALUES)
def test_a_value_outside_its_range_is_dropped_and_counted(column, value, reason, valid):
    c, r = clean(_with_bad(column, value))
    assert r.dropped == {k: int(k == reason) for k in REASONS}
    assert c.frame.tolist() == [1, 2, 3, 4, 5] and r.rows_interpolated == 1  # frame 3 dropped, refilled
    want = getattr(_table([7] * 5, [1, 2, 3, 4, 5]), column)  # the valid table is linear in every column
    np.testing.assert_allclose(getattr(c, column), want, rtol=1e-12)  # so the refilled row is exact
    assert np.isfinite(c.speed).all() and (c.speed >= 0).all()


@pytest.mark.parametrize("column, value, reason, valid", BAD_VALUES)
def test_strict_refuses_with_file_vehicle_frame_column_value_and_range(column, value, reason, valid):
    with pytest.raises(InputError) as err:
        clean(_with_bad(column, value), strict=True)
    msg = str(err.value)
    assert err.value.path == "test.txt"
    assert "recording rec, vehicle 7, frame 3" in msg
    assert f"{column} = {value:g}" in msg and valid in msg, msg


def test_negative_speed_never_becomes_a_valid_speed():
    t = _table([1] * 4, [1, 2, 3, 4], speed=[3.0, -1.524, 0.0, 2.0])
    c, r = clean(t)
    assert r.dropped["negative_speed"] == 1 and r.rows_dropped == 1
    np.testing.assert_allclose(c.speed, [3.0, 1.5, 0.0, 2.0])  # frame 2 refilled half-way between 3.0 and 0.0
    assert "negative_speed 1" in r.summary()
    with pytest.raises(InputError, match=r"speed = -1\.524 is outside its valid range \[0, 90\]"):
        clean(t, strict=True)
    clean(_table([1] * 4, [1, 2, 3, 4], speed=[3.0, 0.0, 0.0, 2.0]), strict=True)  # standing is valid
