"""SUMO scenes → NGSIM text: read-back, lane changes vs SUMO's own log, merges, gaps, bounds, determinism.

Each simulation is short (a minute or less recorded after a 60 s warm-up): a few seconds each.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from trajpool.constants import FT
from trajpool.data.labels import lane_changes
from trajpool.data.readers import read_tracks
from trajpool.data.readers.ngsim_text import NGSIM_COLUMNS
from trajpool.data.tracks import I80_LANE_ROLES, US101_LANE_ROLES
from trajpool.sim import run as sim_run
from trajpool.sim.network import build_network, scene_edges, sumo_index
from trajpool.sim.scenes import SCENES

pytest.importorskip("sumo")

WARMUP = 60.0


@pytest.fixture(scope="module")
def us101(tmp_path_factory):
    from trajpool.sim.simulate import simulate

    base = tmp_path_factory.mktemp("us101")
    result = simulate("us101", base / "out", minutes=1.0, seed=3, warmup=WARMUP, keep_work=base / "work")
    return result, base / "work"


@pytest.fixture(scope="module")
def i80(tmp_path_factory):
    from trajpool.sim.simulate import simulate

    base = tmp_path_factory.mktemp("i80")
    result = simulate("i80", base / "out", minutes=0.5, seed=5, warmup=WARMUP, keep_work=base / "work")
    return result, base / "work"


def load(path: Path) -> dict[str, np.ndarray]:
    d = np.loadtxt(path)
    return {name: d[:, i] for i, name in enumerate(NGSIM_COLUMNS)}


def sumo_log(work: Path, begin: float, end: float) -> list[tuple[int, int, str, str]]:
    """(vehicle, frame, from lane, to lane) of SUMO's lane-change output in the recorded period."""
    out = []
    for el in ET.parse(next(work.glob("lanechange.xml"))).getroot().iter("change"):
        t = float(el.get("time"))
        if begin <= t < end:
            out.append((int(el.get("id")), int(round((t - begin) * 10)) + 1, el.get("from"), el.get("to")))
    return out


def test_file_names_and_sidecar(us101):
    result, _ = us101
    assert result.path.name == "us101-sim-s3.txt" and result.sidecar.name == "us101-sim-s3.json"
    meta = json.loads(result.sidecar.read_text())
    assert meta["scene"] == "us101" and meta["location"] == "us101"
    assert meta["lane_roles"] == {str(k): v for k, v in US101_LANE_ROLES.items()}
    assert meta["options"] == {"minutes": 1.0, "seed": 3, "demand_scale": 1.0, "lc_model": "sl2015",
                               "lc_duration_s": None, "warmup_s": WARMUP}
    assert meta["sumo_version"][0].isdigit()
    cols = load(result.path)
    assert meta["counts"]["rows"] == len(cols["Vehicle_ID"])
    assert meta["counts"]["vehicles"] == len(np.unique(cols["Vehicle_ID"]))
    assert meta["counts"]["frames"] == 600


def test_reads_back_through_ngsim_reader(us101):
    result, _ = us101
    table = read_tracks([result.path])
    cols = load(result.path)
    assert len(table) == len(cols["Vehicle_ID"])
    info = table.recordings[0]
    assert info.location == "us101" and info.lane_roles == US101_LANE_ROLES
    # SI conversion of what we wrote in feet
    order = np.lexsort((cols["Frame_ID"], cols["Vehicle_ID"]))
    np.testing.assert_allclose(table.y, cols["Local_Y"][order] * FT, atol=1e-3)
    np.testing.assert_allclose(table.speed, cols["v_Vel"][order] * FT, atol=1e-3)
    assert set(np.unique(table.lane)) <= set(US101_LANE_ROLES)


def test_lane_changes_agree_with_sumo(us101):
    """trajpool's labeller on the file read back finds exactly SUMO's lane changes, event by event.

    Allowed differences, all from the study-area boundary: a change in the first recorded frame has no
    previous frame in the file; the aux lane → off-ramp (6 → 8) step happens at a junction, which SUMO
    does not log as a lane change, so those are excluded; and a vehicle can log a change on the frame
    it leaves the study area. So at most 2 events + 2 % may differ.
    """
    result, work = us101
    table = read_tracks([result.path])
    ev = lane_changes(table)
    network = build_network(SCENES.get("us101"), work / "check", sim_run.find_sumo().netconvert)
    study = set(network.study_edges)
    theirs = set()
    for vid, frame, frm, to in sumo_log(work, WARMUP, WARMUP + 60.0):
        if frm.rsplit("_", 1)[0] in study and 1 < frame:
            theirs.add((vid, frame, network.lane_map[frm], network.lane_map[to]))
    junction = (ev["from_lane"] == 6) & (ev["to_lane"] == 8)
    ours = {(int(v), int(f), int(a), int(b)) for v, f, a, b, j in
            zip(ev["vehicle"], ev["frame"], ev["from_lane"], ev["to_lane"], junction) if not j}
    assert len(theirs) > 20
    assert len(ours ^ theirs) <= 2 + 0.02 * len(theirs), sorted(ours ^ theirs)[:10]
    # both directions occur
    assert (ev["direction"] < 0).sum() > 5 and (ev["direction"] > 0).sum() > 2


def test_merges_come_from_ramp_and_auxiliary_lane(us101):
    result, _ = us101
    ev = lane_changes(read_tracks([result.path]))
    frm, to, d = ev["from_lane"], ev["to_lane"], ev["direction"]
    merges = (d < 0) & np.isin(frm, [6, 7])
    assert merges.sum() >= 3
    assert json.loads(result.sidecar.read_text())["counts"]["merges"] == int(merges.sum())
    assert np.all(to[frm == 7] == 6)  # the on-ramp lane only empties into the auxiliary lane
    assert not np.any(to == 7)  # nobody changes into the on-ramp
    assert np.all(frm[to == 8] == 6)  # the off-ramp is reached from the auxiliary lane only
    assert np.all(np.abs(to - frm)[frm != 6] == 1)  # one lane at a time (6 → 8 is the diverge)


def test_no_frame_gaps_and_total_frames(us101):
    cols = load(us101[0].path)
    vid, frame = cols["Vehicle_ID"], cols["Frame_ID"]
    same = vid[1:] == vid[:-1]
    assert np.all(np.diff(vid) >= 0)
    assert np.all(frame[1:][same] == frame[:-1][same] + 1)
    _, first, counts = np.unique(vid, return_index=True, return_counts=True)
    assert np.all(cols["Total_Frames"][first] == counts)
    np.testing.assert_array_equal(cols["Global_Time"], 1118847000000 + (frame - 1) * 100)


def test_physical_bounds(us101):
    cols = load(us101[0].path)
    speed, acc = cols["v_Vel"] * FT, cols["v_Acc"] * FT
    assert speed.min() >= 0 and speed.max() < 45.0  # m/s (100 mph)
    # m/s²: SUMO's emergency braking (9 m/s², ft rounding) is the hard floor, and a rare event
    assert acc.min() >= -9.01 and acc.max() <= 5.0
    assert np.mean(acc < -4.5) < 0.01
    x, y = cols["Local_X"] * FT, cols["Local_Y"] * FT
    assert x.min() > 0 and x.max() < 8 * 3.66 + 10  # within the 8 lanes (+ off-ramp divergence)
    assert y.min() >= 0 and y.max() <= 640.0 + 1
    assert set(np.unique(cols["v_Class"])) <= {1, 2, 3}
    assert cols["v_Length"].min() > 5 and cols["v_Length"].max() < 60  # ft
    lane = cols["Lane_ID"]
    for k in range(1, 8):  # lane k's vehicles are near its centre, (k − ½) lane widths from the median
        sel = lane == k
        if sel.any():
            assert np.all(np.abs(x[sel] - (k - 0.5) * 3.66) < 3.66)


def test_headways_are_consistent(us101):
    cols = load(us101[0].path)
    key = {(int(v), int(f)): i for i, (v, f) in enumerate(zip(cols["Vehicle_ID"], cols["Frame_ID"]))}
    rows = np.flatnonzero(cols["Preceding"] > 0)
    assert len(rows) > 1000
    for i in rows[:: max(1, len(rows) // 500)]:
        j = key[(int(cols["Preceding"][i]), int(cols["Frame_ID"][i]))]
        assert cols["Lane_ID"][j] == cols["Lane_ID"][i]
        assert cols["Local_Y"][j] >= cols["Local_Y"][i]
        assert abs(cols["Space_Headway"][i] - (cols["Local_Y"][j] - cols["Local_Y"][i])) < 2e-3
        assert cols["Following"][j] == cols["Vehicle_ID"][i]
        if cols["v_Vel"][i] > 1:
            assert abs(cols["Time_Headway"][i] - cols["Space_Headway"][i] / cols["v_Vel"][i]) < 0.01
    none = cols["Preceding"] == 0
    assert np.all(cols["Space_Headway"][none] == 0) and np.all(cols["Time_Headway"][none] == 0)


def test_i80_hov_and_onramp(i80):
    result, _ = i80
    table = read_tracks([result.path])
    assert table.recordings[0].location == "i80" and table.recordings[0].lane_roles == I80_LANE_ROLES
    assert set(np.unique(table.lane)) <= set(range(1, 8))
    ev = lane_changes(table)
    assert np.all(ev["to_lane"][ev["from_lane"] == 7] == 6)
    assert ((ev["from_lane"] == 7) & (ev["direction"] < 0)).sum() >= 1  # on-ramp merges
    # only HOV cars and motorcycles use the HOV lane: far fewer rows than the mainline lanes
    counts = np.bincount(table.lane, minlength=8)
    assert counts[1] < counts[2:7].mean()


def test_same_seed_same_bytes_other_seed_differs(tmp_path):
    from trajpool.sim.simulate import simulate

    for model in ("sl2015", "lc2013"):
        a = simulate("i80", tmp_path / f"a{model}", minutes=0.2, seed=11, warmup=30.0, lc_model=model)
        b = simulate("i80", tmp_path / f"b{model}", minutes=0.2, seed=11, warmup=30.0, lc_model=model)
        assert a.path.read_bytes() == b.path.read_bytes(), model
        assert a.sidecar.read_bytes() == b.sidecar.read_bytes(), model
    c = simulate("i80", tmp_path / "c", minutes=0.2, seed=12, warmup=30.0, lc_model="lc2013")
    assert a.path.read_bytes() != c.path.read_bytes()
    # lc2013 keeps vehicles on lane centres: x is one of the lane centres (± rounding) off lane changes
    cols = load(a.path)
    off = np.abs(cols["Local_X"] * FT - (cols["Lane_ID"] - 0.5) * 3.66)
    assert np.median(off) < 0.01


def _lateral_steps(cols: dict) -> tuple[np.ndarray, np.ndarray]:
    """(|Δx| m between consecutive frames of a vehicle, whether its lane id changed there)."""
    order = np.lexsort((cols["Frame_ID"], cols["Vehicle_ID"]))
    veh, frame = cols["Vehicle_ID"][order], cols["Frame_ID"][order]
    x, lane = cols["Local_X"][order] * FT, cols["Lane_ID"][order]
    same = (veh[1:] == veh[:-1]) & (frame[1:] == frame[:-1] + 1)
    return np.abs(np.diff(x))[same], (np.diff(lane) != 0)[same]


def test_lc2013_lane_changes_are_a_lateral_ramp_not_a_jump(tmp_path):
    """By default an LC2013 change moves the vehicle 3.66 m sideways in 3 s (1.22 m/s: 0.122 m a frame),
    the lane id switching on the way; lc_duration=0 is SUMO's own one-step jump to the next lane centre,
    which no recorded vehicle makes. The sidecar says which."""
    from trajpool.sim.simulate import simulate

    ramp = simulate("i80", tmp_path / "ramp", minutes=0.5, seed=11, warmup=30.0, lc_model="lc2013")
    jump = simulate("i80", tmp_path / "jump", minutes=0.5, seed=11, warmup=30.0, lc_model="lc2013", lc_duration=0)
    assert ramp.meta["options"]["lc_duration_s"] == 3.0 and jump.meta["options"]["lc_duration_s"] == 0.0
    dx, changed = _lateral_steps(load(ramp.path))
    assert changed.sum() >= 5
    assert dx.max() < 3.66 / 3.0 * 0.1 * 1.05  # never faster than the ramp
    np.testing.assert_allclose(np.median(dx[changed]), 0.122, atol=0.01)  # mid-ramp where the lane id switches
    dx, changed = _lateral_steps(load(jump.path))
    assert changed.sum() >= 5 and np.all(dx[changed] > 3.5)  # the whole lane width within one frame


def test_lc_duration_is_checked():
    from trajpool.errors import TrajpoolError
    from trajpool.sim.run import LC_DURATION, lane_change_duration

    assert lane_change_duration("lc2013") == LC_DURATION == 3.0
    assert lane_change_duration("lc2013", 1.5) == 1.5 and lane_change_duration("sl2015") is None
    with pytest.raises(TrajpoolError, match="for --lc-model lc2013"):
        lane_change_duration("sl2015", 2.0)
    for bad in (-1.0, float("nan"), 90.0):
        with pytest.raises(TrajpoolError, match="must be in"):
            lane_change_duration("lc2013", bad)


def test_lane_numbering_matches_geometry(tmp_path):
    """NGSIM lane k's centre lies (k − ½) lane widths right of the median in the built network."""
    scene = SCENES.get("us101")
    net = build_network(scene, tmp_path, sim_run.find_sumo().netconvert)
    edges, _, _ = scene_edges(scene)
    root = ET.parse(net.net_file).getroot()
    shapes = {ln.get("id"): ln.get("shape") for ln in root.iter("lane")}
    for e in edges:
        if e.id in ("off", "off_down"):
            continue
        for k in e.lanes:
            lane_id = f"{e.id}_{sumo_index(e.lanes, k)}"
            y = float(shapes[lane_id].split()[0].split(",")[1])
            assert -y == pytest.approx((k - 0.5) * scene.lane_width, abs=0.01), lane_id
            assert net.lane_map[lane_id] == k
    assert sumo_index((1, 2, 3, 4, 5), 5) == 0 and sumo_index((1, 2, 3, 4, 5), 1) == 4


def test_missing_sumo_is_one_line(monkeypatch, tmp_path, capsys):
    import builtins
    import shutil

    from trajpool.cli import main

    real_import = builtins.__import__

    def no_sumo(name, *args, **kwargs):
        if name == "sumo":
            raise ImportError("no sumo")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_sumo)
    monkeypatch.delenv("SUMO_HOME", raising=False)
    monkeypatch.setattr(shutil, "which", lambda name: None)
    rc = main(["simulate", "--scene", "us101", "--minutes", "0.1", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and "pip install 'trajpool[sim]'" in err
    assert not list(tmp_path.iterdir())


def test_bad_options_are_errors(tmp_path):
    from trajpool.errors import TrajpoolError
    from trajpool.sim.simulate import simulate

    with pytest.raises(TrajpoolError, match="unknown scene"):
        simulate("nowhere", tmp_path)
    with pytest.raises(TrajpoolError, match="minutes"):
        simulate("us101", tmp_path, minutes=0)
    with pytest.raises(TrajpoolError, match="lane-change model"):
        simulate("us101", tmp_path, minutes=1, lc_model="idm")


def test_xml_fcd_fallback_matches_parquet(tmp_path, monkeypatch):
    """A SUMO build without Parquet writes XML FCD; the NGSIM file is the same up to output rounding."""
    from dataclasses import replace

    from trajpool.sim.simulate import simulate

    real = sim_run.find_sumo()
    if not real.parquet:
        pytest.skip("this SUMO build has no Parquet: the XML path is what every other test runs")
    a = simulate("i80", tmp_path / "pq", minutes=0.2, seed=11, warmup=30.0, lc_model="lc2013",
                 keep_work=tmp_path / "w_pq")
    monkeypatch.setattr(sim_run, "find_sumo", lambda: replace(real, parquet=False))
    b = simulate("i80", tmp_path / "xml", minutes=0.2, seed=11, warmup=30.0, lc_model="lc2013",
                 keep_work=tmp_path / "w_xml")
    assert (tmp_path / "w_xml" / "fcd.xml").is_file() and not (tmp_path / "w_xml" / "fcd.parquet").exists()
    ca, cb = load(a.path), load(b.path)
    assert len(ca["Vehicle_ID"]) == len(cb["Vehicle_ID"]) > 100
    for name in NGSIM_COLUMNS:
        np.testing.assert_allclose(cb[name], ca[name], atol=0.01 if name != "Time_Headway" else 0.02,
                                   err_msg=name)


def test_realism_command_json_matches_sidecar(us101, capsys):
    from trajpool.cli import main

    result, _ = us101
    assert main(["realism", str(result.path), "--json"]) == 0
    (s,) = json.loads(capsys.readouterr().out)
    counts = json.loads(result.sidecar.read_text())["counts"]
    assert s["vehicles"] == counts["vehicles"] and s["rows"] == counts["rows"]
    assert s["lane_changes"]["left"] == counts["lane_changes_left"]
    assert s["lane_changes"]["right"] == counts["lane_changes_right"]
    assert s["lane_changes"]["merges"] == counts["merges"]
    assert len(s["speed_per_minute_mps"]) == 1 and 0 < s["mean_speed_mps"] < 35
    assert main(["realism", str(result.path.parent)]) == 0  # a folder works too
    assert "lane changes:" in capsys.readouterr().out
