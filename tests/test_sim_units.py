"""Pieces of the simulator that need no SUMO: headways, lane-change counts, demand, realism summary."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from trajpool.data.tracks import US101_LANE_ROLES, RecordingInfo, TrackTable
from trajpool.sim.demand import fleet_types, poisson_times, write_routes
from trajpool.sim.fcd import NO_SPEED_HEADWAY, headways, lane_change_counts
from trajpool.sim.network import scene_edges
from trajpool.sim.realism import format_summary, summarise
from trajpool.sim.scenes import SCENES


def test_headways_hand_computed():
    # frame 1: lane 2 has vehicles 1 (y 10), 2 (y 30), 3 (y 20); lane 3 has vehicle 4; frame 2: 1 behind 2
    vehicle = np.array([1, 2, 3, 4, 1, 2])
    frame = np.array([1, 1, 1, 1, 2, 2])
    lane = np.array([2, 2, 2, 3, 2, 2])
    y = np.array([10.0, 30.0, 20.0, 15.0, 12.0, 31.0])
    v = np.array([5.0, 5.0, 0.0, 5.0, 2.0, 5.0])
    prec, foll, space, thw = headways(vehicle, frame, lane, y, v)
    np.testing.assert_array_equal(prec, [3, 0, 2, 0, 2, 0])
    np.testing.assert_array_equal(foll, [0, 3, 1, 0, 0, 1])
    np.testing.assert_allclose(space, [10.0, 0.0, 10.0, 0.0, 19.0, 0.0])
    np.testing.assert_allclose(thw, [2.0, 0.0, NO_SPEED_HEADWAY, 0.0, 9.5, 0.0])


def test_lane_change_counts_left_right_merge():
    cols = {"Vehicle_ID": np.array([1, 1, 1, 1, 2, 2, 2, 3, 3]),
            "Lane_ID": np.array([7, 7, 6, 5, 2, 3, 3, 4, 3])}
    # vehicle 1: 7→6, 6→5 (two merges); vehicle 2: 2→3 right; 2→3 across vehicles is not a change;
    # vehicle 3: 4→3 left from the mainline
    assert lane_change_counts(cols, US101_LANE_ROLES) == {"lane_changes_left": 3, "lane_changes_right": 1,
                                                          "merges": 2}


def test_poisson_times_rate_and_range():
    rng = np.random.default_rng(0)
    t = poisson_times(rng, rate=2.0, duration=5000.0)
    assert np.all(np.diff(t) > 0) and t.min() >= 0 and t.max() < 5000
    assert abs(len(t) - 10000) < 4 * np.sqrt(10000)
    gaps = np.diff(t)
    assert abs(gaps.std() / gaps.mean() - 1.0) < 0.05  # exponential gaps: coefficient of variation 1
    assert len(poisson_times(rng, 0.0, 10.0)) == 0


def test_routes_file_deterministic_and_fleet(tmp_path):
    scene = SCENES.get("i80")
    _, _, routes = scene_edges(scene)
    a, b = tmp_path / "a.xml", tmp_path / "b.xml"
    n = write_routes(scene, routes, a, duration=600, seed=4, demand_scale=1.0, sublane=True)
    write_routes(scene, routes, b, duration=600, seed=4, demand_scale=1.0, sublane=True)
    assert a.read_bytes() == b.read_bytes()
    expected = (scene.mainline_flow + scene.ramp_flow) * 600 / 3600
    assert abs(n - expected) < 5 * np.sqrt(expected)
    root = ET.parse(a).getroot()
    types = {t.get("id"): t for t in root.iter("vType")}
    assert {t.name for t in fleet_types(scene)} == set(types)
    assert types["car_hov"].get("vClass") == "hov" and types["semi"].get("vClass") == "truck"
    departs = [float(v.get("depart")) for v in root.iter("vehicle")]
    assert departs == sorted(departs)
    used = {v.get("type") for v in root.iter("vehicle")}
    assert {"car", "truck", "motorcycle"} <= used
    lc = tmp_path / "lc.xml"
    write_routes(scene, routes, lc, duration=60, seed=4, demand_scale=1.0, sublane=False)
    assert all(t.get("lcSigma") is None for t in ET.parse(lc).getroot().iter("vType"))


def test_fleet_shares_and_sizes():
    for scene in (SCENES.get("us101"), SCENES.get("i80")):
        fleet = fleet_types(scene)
        assert sum(t.share for t in fleet) == pytest.approx(1.0)
        assert {t.vclass for t in fleet} == {1, 2, 3}
        for t in fleet:
            assert 1.5 < t.length < 20 and 0.6 < t.width < 2.6 and 1.0 <= t.tau <= 1.8


def test_scene_lane_layout():
    us, _, us_routes = scene_edges(SCENES.get("us101"))
    by = {e.id: e for e in us}
    assert by["s1"].lanes == (1, 2, 3, 4, 5, 6, 7) and by["s2"].lanes == (1, 2, 3, 4, 5, 6)
    assert by["off"].lanes == (8,) and by["s3"].lanes == (1, 2, 3, 4, 5)
    assert sum(e.study for e in us) == 4 and max(e.y1 for e in us if e.study) == 640.0
    assert set(us_routes) == {"main", "ramp", "main_exit", "ramp_exit"}
    i80, _, i80_routes = scene_edges(SCENES.get("i80"))
    by = {e.id: e for e in i80}
    assert by["s1"].lanes == (1, 2, 3, 4, 5, 6, 7) and by["s2"].y1 == 500.0
    assert by["s1"].allow_first == "hov motorcycle"
    assert set(i80_routes) == {"main", "ramp"}


def _table() -> TrackTable:
    # vehicle 1: on-ramp 7 → 6 → 5 (two merges), 10 frames; vehicle 2: lane 2 → 3 (right), 3 frames;
    # vehicle 3: 700 frames, 10 m/s in the first minute, 20 m/s after, moving right 0.1 m per frame
    lanes1 = [7] * 4 + [6] * 3 + [5] * 3
    n3 = 700
    vehicle = np.r_[np.full(10, 1), np.full(3, 2), np.full(n3, 3)]
    frame = np.r_[np.arange(1, 11), np.arange(1, 4), np.arange(1, n3 + 1)]
    lane = np.r_[lanes1, [2, 3, 3], np.full(n3, 4)]
    speed = np.r_[np.full(13, 10.0), np.where(np.arange(1, n3 + 1) <= 600, 10.0, 20.0)]
    x = np.r_[np.zeros(13), 0.1 * np.arange(n3)]
    n = len(vehicle)
    info = RecordingInfo(name="toy", source="toy.txt", location="us101", lane_roles=US101_LANE_ROLES)
    return TrackTable(recording=np.zeros(n), vehicle=vehicle, frame=frame, x=x, y=np.arange(n) * 1.0,
                      speed=speed, accel=np.linspace(-1, 1, n), lane=lane, length=np.full(n, 4.5),
                      width=np.full(n, 1.8), vclass=np.full(n, 2), recordings=[info])


def test_realism_summary_hand_built():
    (s,) = summarise(_table())
    assert s["vehicles"] == 3 and s["rows"] == 713
    assert s["lane_changes"] == {"left": 2, "right": 1, "merges": 2,
                                 "total_per_15min": pytest.approx(3 * 15 / s["duration_min"], rel=0.01)}
    assert s["lanes"]["7"]["merges_from"] == 1 and s["lanes"]["6"]["merges_from"] == 1
    assert s["lanes"]["2"]["right_from"] == 1 and s["lanes"]["8"]["row_share"] == 0
    # minute 0 = frames 1..600: all 10 m/s; minute 1: vehicle 3's 100 frames at 20 m/s
    assert s["speed_per_minute_mps"] == [10.0, 20.0]
    # lateral speed: vehicle 3 moves 0.1 m per 0.1 s = 1 m/s, the others 0
    assert s["lateral_speed_abs_mps"]["p99"] == pytest.approx(1.0)
    assert s["lateral_speed_abs_mps"]["p1"] == pytest.approx(0.0) or s["lateral_speed_abs_mps"]["p1"] == 1.0
    text = format_summary(s)
    assert "2 left, 1 right, 2 merges" in text and "auxiliary" in text
