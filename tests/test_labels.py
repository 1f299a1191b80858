"""Maneuver labels and lane-change events against the hand-built scene (tests/scenes.py)."""

import numpy as np
import pytest

import scenes
from trajpool.constants import FT
from trajpool.data import labels as lab
from trajpool.data.tracks import TrackTable


@pytest.fixture(scope="module")
def idx(table):
    return lab.track_index(table.recording, table.vehicle, table.frame)


def rows_of(table, vid):
    sel = np.flatnonzero(table.vehicle == vid)
    return sel, table.frame[sel]


def test_track_index_splits_at_frame_jumps(table, idx):
    assert len(idx.start) == 9  # 8 vehicles, vehicle 8 has a 30-frame gap
    sel, frames = rows_of(table, 8)
    tracks = np.unique(idx.track[sel])
    assert len(tracks) == 2
    assert idx.length[tracks].tolist() == [60, 90]
    assert np.all(idx.row_end[sel][frames <= 60] == sel[59])
    assert np.all(idx.row_start[sel][frames >= 91] == sel[60])


@pytest.mark.parametrize("vid, change, code", [(1, 60, lab.LAT_LEFT), (2, 80, lab.LAT_RIGHT)])
def test_paper_lateral_label_is_first_change_within_5s(table, idx, vid, change, code):
    lat, _ = lab.lateral_labels(table.lane, idx, "paper")
    sel, t = rows_of(table, vid)
    expected = np.where((t < change) & (change <= t + 50), code, lab.LAT_KEEP)
    np.testing.assert_array_equal(lat[sel], expected)


@pytest.mark.parametrize("vid, change, code", [(1, 60, lab.LAT_LEFT), (2, 80, lab.LAT_RIGHT)])
def test_deo_lateral_label_looks_4s_both_ways(table, idx, vid, change, code):
    lat, _ = lab.lateral_labels(table.lane, idx, "deo")
    sel, t = rows_of(table, vid)
    # lane(min(t+40, end)) differs from lane(t), or lane(t) from lane(max(t-40, start))
    expected = np.where((t + 40 >= change) & (t - 40 < change), code, lab.LAT_KEEP)
    np.testing.assert_array_equal(lat[sel], expected)


def test_merge_class_from_onramp_and_auxiliary_lanes(table, idx):
    lat, from_lane = lab.lateral_labels(table.lane, idx, "paper")
    cls = lab.evaluation_class(lat, from_lane, table.recording, table.recordings)
    sel, t = rows_of(table, 3)  # 7 (on-ramp) → 6 at 60, 6 (auxiliary) → 5 at 100
    expected = np.where((t >= 10) & (t < 100), lab.CLS_MERGE, lab.CLS_KEEP)
    np.testing.assert_array_equal(cls[sel], expected)
    np.testing.assert_array_equal(from_lane[sel][t < 60], 7)
    np.testing.assert_array_equal(from_lane[sel][(t >= 60) & (t < 100)], 6)
    sel1, _ = rows_of(table, 1)  # a left change from mainline lane 3 is *left*, not merge
    assert set(cls[sel1].tolist()) == {lab.CLS_KEEP, lab.CLS_LEFT}
    sel2, _ = rows_of(table, 2)
    assert set(cls[sel2].tolist()) == {lab.CLS_KEEP, lab.CLS_RIGHT}


def test_no_merge_class_without_lane_roles(table, idx):
    no_roles = scenes.to_table(scenes.maneuver_scene().columns(), location=None)
    lat, from_lane = lab.lateral_labels(no_roles.lane, idx, "paper")
    cls = lab.evaluation_class(lat, from_lane, no_roles.recording, no_roles.recordings)
    assert lab.CLS_MERGE not in cls
    sel, t = rows_of(no_roles, 3)
    assert np.all(cls[sel][(t >= 10) & (t < 100)] == lab.CLS_LEFT)


@pytest.mark.parametrize("vid, accel, code", [(5, 0.3, lab.LON_SPEEDING), (6, 0.1, lab.LON_CONSTANT),
                                              (7, -0.3, lab.LON_SLOWING)])
def test_longitudinal_constant_acceleration_is_recovered_exactly(table, idx, vid, accel, code):
    lon, acc = lab.longitudinal_labels(table.speed, idx, 0.2)
    sel, t = rows_of(table, vid)
    has_future = t < t.max()
    np.testing.assert_allclose(acc[sel][has_future], accel, atol=1e-6)
    assert np.all(lon[sel][has_future] == code)


def test_braking_vehicle_is_slowing(table, idx):
    lon, acc = lab.longitudinal_labels(table.speed, idx, 0.2)
    sel, t = rows_of(table, 4)  # −5 ft/s² from frame 40 to 120
    inside = (t >= 44) & (t + 50 <= 120)  # both 0.5 s speed windows and the horizon inside the braking
    np.testing.assert_allclose(acc[sel][inside], -5 * FT, atol=1e-6)
    assert np.all(lon[sel][(t >= 31) & (t <= 100)] == lab.LON_SLOWING)
    assert np.all(lon[sel][t >= 121] == lab.LON_CONSTANT)


def test_threshold_is_configurable(table, idx):
    lon, _ = lab.longitudinal_labels(table.speed, idx, 0.05)
    sel, t = rows_of(table, 6)
    assert np.all(lon[sel][t < t.max()] == lab.LON_SPEEDING)


def test_lane_changes_events(table):
    ev = lab.lane_changes(table)
    got = sorted(zip(ev["vehicle"].tolist(), ev["frame"].tolist(), ev["from_lane"].tolist(),
                     ev["to_lane"].tolist(), ev["direction"].tolist()))
    assert got == [(1, 60, 3, 2, -1), (2, 80, 2, 3, 1), (3, 60, 7, 6, -1), (3, 100, 6, 5, -1)]
    assert set(ev) == {"recording", "vehicle", "frame", "from_lane", "to_lane", "direction"}


def test_no_lane_change_across_a_gap_or_between_vehicles():
    cols = {"recording": np.zeros(6, np.int32), "vehicle": np.array([1, 1, 1, 1, 2, 2]),
            "frame": np.array([1, 2, 10, 11, 11, 12]), "lane": np.array([2, 2, 3, 3, 1, 2])}
    n = 6
    t = TrackTable(**cols, x=np.zeros(n), y=np.zeros(n), speed=np.zeros(n), accel=np.zeros(n),
                   length=np.ones(n), width=np.ones(n), vclass=np.full(n, 2))
    ev = lab.lane_changes(t)
    assert ev["vehicle"].tolist() == [2] and ev["frame"].tolist() == [12] and ev["direction"].tolist() == [1]
    idx = lab.track_index(t.recording, t.vehicle, t.frame)
    lat, _ = lab.lateral_labels(t.lane, idx, "paper")
    assert lat.tolist() == [0, 0, 0, 0, lab.LAT_RIGHT, 0]


def test_unknown_rule_raises(table, idx):
    with pytest.raises(ValueError, match="paper, deo"):
        lab.lateral_labels(table.lane, idx, "sideways")


def test_deo_rule_merge_class_for_changes_ahead_and_behind(table, idx):
    lat, from_lane = lab.lateral_labels(table.lane, idx, "deo")
    cls = lab.evaluation_class(lat, from_lane, table.recording, table.recordings)
    sel, t = rows_of(table, 3)  # 7 → 6 at 60, 6 → 5 at 100, frames 1 … 150
    by_t = dict(zip(t.tolist(), zip(lat[sel].tolist(), from_lane[sel].tolist(), cls[sel].tolist())))
    assert by_t[50] == (lab.LAT_LEFT, 7, lab.CLS_MERGE)  # change ahead, from the on-ramp
    assert by_t[80] == (lab.LAT_LEFT, 6, lab.CLS_MERGE)  # change ahead (100), from the auxiliary lane
    assert by_t[130] == (lab.LAT_LEFT, 6, lab.CLS_MERGE)  # change 3 s behind: from lane(t − 40) = 6
    assert by_t[145] == (lab.LAT_KEEP, 5, lab.CLS_KEEP)  # both changes more than 4 s behind


def test_acceleration_rule_is_the_mean_recorded_accel_over_the_future():
    t = scenes.disagreeing_accel_table()
    idx = lab.track_index(t.recording, t.vehicle, t.frame)
    lon, acc = lab.acceleration_labels(t.accel, idx, 0.2)
    a = acc[:100]
    # t = 0: frames 1…50, 11 of them (40…50) at 0.5 → 0.11; t = 9: 10…59, 20 → 0.2 (not above it);
    # t = 10: 11…60, 21 → 0.21; t = 60: 61…99 (h = 39), all 0.5; t = 98: frame 99 alone; t = 99: no future
    np.testing.assert_allclose(a[[0, 9, 10, 60, 98, 99]], [0.11, 0.2, 0.21, 0.5, 0.5, 0.0], atol=1e-12)
    assert lon[:100][[0, 9, 10, 60, 98, 99]].tolist() == [lab.LON_CONSTANT, lab.LON_CONSTANT, lab.LON_SPEEDING,
                                                         lab.LON_SPEEDING, lab.LON_SPEEDING, lab.LON_CONSTANT]
    fr = np.arange(100)
    h = np.minimum(50, 99 - fr)
    count = np.maximum(0, fr + h - np.maximum(fr, 39))  # future frames ≥ 40 in (t, t+h]
    np.testing.assert_allclose(a, np.where(h > 0, 0.5 * count / np.maximum(h, 1), 0.0), atol=1e-12)
    # the speed rule on the same track: the speed really falls at 0.5 m/s², so every row with a future slows
    lon_s, acc_s = lab.longitudinal_labels(t.speed, idx, 0.2)
    np.testing.assert_allclose(acc_s[:99], -0.5, atol=1e-9)
    assert np.all(lon_s[:99] == lab.LON_SLOWING) and lon_s[99] == lab.LON_CONSTANT
    assert np.all(lon[:100][(fr >= 10) & (fr < 99)] == lab.LON_SPEEDING)  # the two rules disagree there


def test_auto_rule_uses_acceleration_only_where_the_column_is_usable():
    t = scenes.disagreeing_accel_table()
    assert lab.usable_acceleration(t.accel, t.recording, 2).tolist() == [True, False]
    assert lab.resolve_lon_rules("auto", t.accel, t.recording, 2) == ["acceleration", "speed"]
    assert lab.resolve_lon_rules("speed", t.accel, t.recording, 2) == ["speed", "speed"]
    nan = t.accel.copy()
    nan[5] = np.nan
    assert lab.usable_acceleration(nan, t.recording, 3).tolist() == [False, False, False]  # no rows: unusable
    # a reader that derived its accel from speeds says so: not the paper's recorded column
    assert lab.resolve_lon_rules("auto", t.accel, t.recording, 2, recorded=[False, True]) == ["speed", "speed"]
    idx = lab.track_index(t.recording, t.vehicle, t.frame)
    lon, acc = lab.longitudinal_by_rule(["acceleration", "speed"], t.speed, t.accel, t.recording, idx, 0.2)
    np.testing.assert_array_equal(acc[:100], lab.acceleration_labels(t.accel, idx)[1][:100])
    np.testing.assert_array_equal(acc[100:], lab.longitudinal_labels(t.speed, idx)[1][100:])
    assert lon[10] == lab.LON_SPEEDING and lon[110] == lab.LON_SLOWING
    with pytest.raises(ValueError, match="auto, acceleration, speed"):
        lab.resolve_lon_rules("jerk", t.accel, t.recording, 2)
