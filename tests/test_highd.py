"""highD reader: direction normalisation, box → front centre, 25 → 10 Hz, lanes, roles, labels, bad input.

Fixtures are tiny highD-format recordings written by ``write_recording`` below (25 Hz, image
coordinates: X right, Y down; x, y the box's upper-left corner; width = length along the road).
Road of the main fixture: upper markings 2, 5.75, 9.5, 13.25 (three lanes, median at 13.25), lower
markings 16, 19.75, 23.5, 27.25 (three lanes, median at 16); lane centres 1.875, 5.625, 9.375 m from
the median.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reader_cases import CASES, SETTINGS, any_case, case_report, check_clean_is_sane, failed_clearly, read_or_error
from trajpool.data.readers import highd, read_tracks
from trajpool.data.splits import assign_splits, highd_split
from trajpool.errors import InputError

UPPER = (2.0, 5.75, 9.5, 13.25)
LOWER = (16.0, 19.75, 23.5, 27.25)
CENTRE = (1.875, 5.625, 9.375)  # lane centres, m from the median marking
RATE = 25.0
TRACK_HEADER = ("frame,id,x,y,width,height,xVelocity,yVelocity,xAcceleration,yAcceleration,"
                "frontSightDistance,backSightDistance,dhw,thw,ttc,precedingXVelocity,precedingId,"
                "followingId,leftPrecedingId,leftAlongsideId,leftFollowingId,rightPrecedingId,"
                "rightAlongsideId,rightFollowingId,laneId").split(",")


def vehicle(vid: int, direction: int, frames: np.ndarray, front: np.ndarray, lateral: np.ndarray,
            length: float = 4.5, width: float = 1.8, cls: str = "Car") -> dict:
    """One vehicle: ``front`` = image X of its front bumper, ``lateral`` = m from the median (outward)."""
    frames = np.asarray(frames, dtype=np.int64)
    front = np.asarray(front, dtype=np.float64)
    lateral = np.broadcast_to(np.asarray(lateral, dtype=np.float64), frames.shape)
    if direction == 2:  # lower half, driving +X: front = right edge, Y grows away from the median
        x, yc = front - length, LOWER[0] + lateral
    else:  # upper half, driving -X: front = left edge, Y shrinks away from the median
        x, yc = front, UPPER[-1] - lateral
    vx = np.gradient(front, 1 / RATE) if len(front) > 1 else np.zeros(1)
    ax = np.gradient(vx, 1 / RATE) if len(front) > 1 else np.zeros(1)
    vy = np.gradient(yc, 1 / RATE) if len(front) > 1 else np.zeros(1)
    return {"id": vid, "direction": direction, "class": cls, "length": length, "width": width,
            "frame": frames, "x": x, "y": yc - width / 2, "xVelocity": vx, "yVelocity": vy,
            "xAcceleration": ax, "yAcceleration": np.zeros_like(ax)}


def write_recording(folder: Path, number: int, vehicles: list[dict], upper=UPPER, lower=LOWER,
                    location: int = 2, gz: bool = False) -> Path:
    """Write NN_tracks.csv, NN_tracksMeta.csv, NN_recordingMeta.csv; returns the tracks path."""
    folder.mkdir(parents=True, exist_ok=True)
    ext = ".csv.gz" if gz else ".csv"
    opener = (lambda p: gzip.open(p, "wt")) if gz else (lambda p: open(p, "w"))
    rows = []
    for v in vehicles:
        for i, f in enumerate(v["frame"]):
            vals = {c: 0 for c in TRACK_HEADER}
            vals.update(frame=int(f), id=v["id"], x=v["x"][i], y=v["y"][i], width=v["length"],
                        height=v["width"], xVelocity=v["xVelocity"][i], yVelocity=v["yVelocity"][i],
                        xAcceleration=v["xAcceleration"][i], yAcceleration=v["yAcceleration"][i], laneId=3)
            rows.append((int(f), v["id"], ",".join(_fmt(vals[c]) for c in TRACK_HEADER)))
    rows.sort()
    with opener(folder / f"{number:02d}_tracks{ext}") as fh:
        fh.write(",".join(TRACK_HEADER) + "\n" + "".join(r[2] + "\n" for r in rows))
    with opener(folder / f"{number:02d}_tracksMeta{ext}") as fh:
        fh.write("id,width,height,initialFrame,finalFrame,numFrames,class,drivingDirection,traveledDistance\n")
        for v in vehicles:
            fh.write(f"{v['id']},{v['length']},{v['width']},{v['frame'][0]},{v['frame'][-1]},"
                     f"{len(v['frame'])},{v['class']},{v['direction']},100.0\n")
    with opener(folder / f"{number:02d}_recordingMeta{ext}") as fh:
        fh.write("id,frameRate,locationId,speedLimit,month,weekDay,startTime,duration,numVehicles,"
                 "upperLaneMarkings,lowerLaneMarkings\n")
        fh.write(f"{number},{RATE:g},{location},-1.00,09.2017,Tue,08:38,1047.56,{len(vehicles)},"
                 f"{';'.join(map(str, upper))},{';'.join(map(str, lower))}\n")
    return folder / f"{number:02d}_tracks{ext}"


def _fmt(v) -> str:
    return str(v) if isinstance(v, (int, np.integer)) else f"{float(v):.6f}"


def ramp(frames: np.ndarray, f0: int, f1: int, a: float, b: float) -> np.ndarray:
    """a before frame f0, b after f1, linear in between (a lane change)."""
    return a + (b - a) * np.clip((frames - f0) / (f1 - f0), 0, 1)


F = np.arange(1, 251)  # 10 s at 25 Hz


def main_vehicles() -> list[dict]:
    t = F / RATE
    return [
        # dir 2 (driving +X): 1 changes left 2 → 1 (towards smaller Y), 2 (truck) right 2 → 3
        vehicle(1, 2, F, 10 + 30 * t, ramp(F, 100, 154.6, CENTRE[1], CENTRE[0])),  # crosses at 127.3
        vehicle(2, 2, F, 5 + 25 * t + 0.5 * t**2, ramp(F, 120, 170, CENTRE[1], CENTRE[2]),
                length=12.0, width=2.5, cls="Truck"),
        # dir 1 (driving -X): 3 changes left 2 → 1 (towards larger Y), 4 right 1 → 2, 5 keeps lane 3
        vehicle(3, 1, F, 390 - 28 * t, ramp(F, 100, 150, CENTRE[1], CENTRE[0])),
        vehicle(4, 1, F, 395 - 32 * t, ramp(F, 60, 110, CENTRE[0], CENTRE[1])),
        vehicle(5, 1, F[:200], 380 - 20 * t[:200], CENTRE[2]),
    ]


@pytest.fixture()
def main_recording(tmp_path: Path) -> Path:
    return write_recording(tmp_path / "data", 1, main_vehicles())


def rows_of(table, vid: int):
    sel = table.vehicle == vid
    return {c: v[sel] for c, v in table.columns().items()}


def test_recordings_one_per_direction_with_metadata(main_recording):
    table = highd.read(main_recording)
    names = [r.name for r in table.recordings]
    assert names == ["highd-01-dir1", "highd-01-dir2"]
    for info in table.recordings:
        assert info.frame_rate == 10.0 and info.location == "highd2"
        assert info.extra["resampled_from_hz"] == 25.0 and "0.1 s grid" in info.extra["method"]
        assert info.lane_roles == {1: "mainline", 2: "mainline", 3: "mainline"}
        assert info.extra["n_lanes"] == 3 and info.extra["share_outside_markings"] == 0.0
    # directions never mix: dir1 holds vehicles 3, 4, 5; dir2 holds 1, 2
    assert set(table.vehicle[table.recording == 0]) == {3, 4, 5}
    assert set(table.vehicle[table.recording == 1]) == {1, 2}
    order = np.lexsort((table.frame, table.vehicle, table.recording))
    assert (order == np.arange(len(table))).all()


def test_resampling_25_to_10_hz_by_hand(main_recording):
    table = highd.read(main_recording)
    v2 = rows_of(table, 2)  # frames 1..250 at 25 Hz = 0.04 … 10 s → 10 Hz frames 1 … 100
    assert v2["frame"].tolist() == list(range(1, 101))
    # 10 Hz frame 10 is source frame 25 exactly: front X = x + 12 = 5 + 25·1 + 0.5·1 = 30.5
    k10 = v2["frame"] == 10
    assert v2["y"][k10][0] == pytest.approx(30.5, abs=1e-5)
    # 10 Hz frame 11 is source frame 27.5: the mean of source frames 27 and 28

    def front(f):
        return 5 + 25 * f / RATE + 0.5 * (f / RATE) ** 2

    k11 = v2["frame"] == 11
    assert v2["y"][k11][0] == pytest.approx((front(27) + front(28)) / 2, abs=1e-5)
    # speed at 27.5: mean of the two source speeds (here |v| = xVelocity, no lateral motion yet)
    src_v = np.gradient(front(F.astype(float)), 1 / RATE)
    assert v2["speed"][k11][0] == pytest.approx((src_v[26] + src_v[27]) / 2, abs=1e-4)
    # size from the track, class from tracksMeta
    assert (v2["length"] == 12.0).all() and (v2["width"] == 2.5).all() and (v2["vclass"] == 3).all()
    # vehicle 5 has source frames 1..200 → 10 Hz frames 1..80
    assert rows_of(table, 5)["frame"].tolist() == list(range(1, 81))
    assert (rows_of(table, 5)["vclass"] == 2).all()


def test_bounding_box_to_front_centre_both_directions(main_recording):
    table = highd.read(main_recording)
    x_ref = table.recordings[0].extra["x_ref"]
    # x_ref = the section's right end: max(x + width) over the file, rounded up to a metre
    assert x_ref == np.ceil(max(10 + 30 * 10, 5 + 25 * 10 + 50, 395 - 32 * 0.04 + 4.5))
    v1 = rows_of(table, 1)  # dir 2 at 10 Hz frame 20 = source frame 50 (2 s): front 10 + 60
    k = v1["frame"] == 20
    assert v1["y"][k][0] == pytest.approx(70.0, abs=1e-5)
    assert v1["x"][k][0] == pytest.approx(CENTRE[1], abs=1e-5)  # box centre, m right of the median
    v3 = rows_of(table, 3)  # dir 1: front = left edge x = 390 - 56 = 334 → y = x_ref - 334
    k = v3["frame"] == 20
    assert v3["y"][k][0] == pytest.approx(x_ref - 334.0, abs=1e-5)
    assert v3["x"][k][0] == pytest.approx(CENTRE[1], abs=1e-5)


def test_direction_normalisation_keeps_left_and_right(main_recording):
    table = highd.read(main_recording)
    for vid in (1, 2, 3, 4, 5):  # everyone drives +y with positive speed, whatever the image direction
        r = rows_of(table, vid)
        assert (np.diff(r["y"]) > 0).all(), vid
        assert (r["speed"] > 0).all()
    # vehicle 2 speeds up at 1 m/s² along +X; the others are constant along their travel
    assert rows_of(table, 2)["accel"][10:-10] == pytest.approx(1.0, abs=1e-3)
    assert np.abs(rows_of(table, 3)["accel"][10:-10]).max() < 1e-3
    lanes = {vid: rows_of(table, vid)["lane"] for vid in (1, 2, 3, 4, 5)}
    assert (lanes[1][0], lanes[1][-1]) == (2, 1)  # dir 2 left: towards the median, lane id down
    assert (lanes[2][0], lanes[2][-1]) == (2, 3)  # dir 2 right
    assert (lanes[3][0], lanes[3][-1]) == (2, 1)  # dir 1 left: image Y grows, still lane 2 → 1
    assert (lanes[4][0], lanes[4][-1]) == (1, 2)  # dir 1 right
    assert set(lanes[5]) == {3}
    # the lateral position follows: a left change lowers x (towards the median)
    assert rows_of(table, 3)["x"][0] > rows_of(table, 3)["x"][-1]


def test_lane_renumbering_from_markings():
    offsets = np.array([0.0, 3.75, 7.5, 11.25])
    lat = np.array([-0.5, 0.0, 0.1, 3.74, 3.75, 3.76, 7.6, 11.3, 50.0])
    assert highd.lane_from_lateral(lat, offsets).tolist() == [1, 1, 1, 1, 2, 2, 3, 3, 3]


def test_lane_change_frame_is_the_marking_crossing(main_recording):
    table = highd.read(main_recording)
    # vehicle 1 crosses the marking (lateral 3.75, half-way of its ramp 100 → 154.6) at source frame
    # 127.3. 10 Hz frame 51 is source frame 127.5: its lane is source frame 127's (the previous one),
    # still lane 2, although the interpolated position is already over the marking; frame 52 (source
    # 130) is the first in lane 1
    v1 = rows_of(table, 1)
    assert v1["lane"][v1["frame"] == 51][0] == 2 and v1["x"][v1["frame"] == 51][0] < 3.75
    assert v1["frame"][np.argmax(v1["lane"] == 1)] == 52
    # vehicle 3 (dir 1) crosses half-way of 100 → 150, at source 125 ± rounding: 10 Hz frame 50 or 51
    v3 = rows_of(table, 3)
    assert v3["frame"][np.argmax(v3["lane"] == 1)] in (50, 51)
    assert v3["lane"][v3["frame"] == 49][0] == 2 and v3["lane"][v3["frame"] == 52][0] == 1


def test_labels_left_and_right_in_both_directions(main_recording):
    labels = pytest.importorskip("trajpool.data.labels")
    table = highd.read(main_recording)
    idx = labels.track_index(table.recording, table.vehicle, table.frame)
    lat, from_lane = labels.lateral_labels(table.lane, idx)
    for vid, want in ((1, labels.LAT_LEFT), (3, labels.LAT_LEFT), (2, labels.LAT_RIGHT), (4, labels.LAT_RIGHT)):
        sel = table.vehicle == vid
        assert set(lat[sel].tolist()) == {labels.LAT_KEEP, want}, vid
    # at frame 20 vehicle 1's change (frame 50) is within the 5 s horizon: left; at frame 60: keep

    def f(vid, k):
        return lat[(table.vehicle == vid) & (table.frame == k)][0]

    assert f(1, 20) == labels.LAT_LEFT and f(1, 60) == labels.LAT_KEEP and f(5, 20) == labels.LAT_KEEP
    cls = labels.evaluation_class(lat, from_lane, table.recording, table.recordings)
    assert not (cls == labels.CLS_MERGE).any()  # no ramps here: merge is empty
    events = labels.lane_changes(table)
    assert sorted(zip(events["vehicle"].tolist(), events["direction"].tolist())) == [(1, -1), (2, 1), (3, -1), (4, 1)]


def front_centre(v: dict, frame: int) -> tuple[float, float]:
    """The fixture vehicle's front-bumper centre in highD's image axes at source ``frame``."""
    i = int(np.flatnonzero(v["frame"] == frame)[0])
    front = v["x"][i] + v["length"] if v["direction"] == 2 else v["x"][i]
    return front, v["y"][i] + v["width"] / 2


def test_the_recorded_source_frame_maps_every_row_back_to_the_highd_file(main_recording):
    """extra["source_frame"] inverts the rotation/flip and the resampling: each 10 Hz row on a whole source
    frame (every 2nd: frame 2.5 k) is the source row's front-bumper centre, the rows themselves unchanged."""
    table = highd.read(main_recording)
    by_id = {v["id"]: v for v in main_vehicles()}
    checked = 0
    for r, info in enumerate(table.recordings):
        sf = info.source_frame()
        assert sf.units == "m" and sf.frame_step == 2.5 and sf.frame_rate == 25.0
        assert np.linalg.det(np.asarray(sf.rotation)) == -1.0  # image y points down: a flip of trajpool's axes
        for i in np.flatnonzero((table.recording == r) & (table.frame % 2 == 0)):
            v = by_id[int(table.vehicle[i])]
            source = sf.frames(table.frame[i])
            assert sf.positions([table.x[i], table.y[i]]) == pytest.approx(front_centre(v, int(source)), abs=1e-5)
            checked += 1
    assert checked == 4 * 50 + 40  # the even 10 Hz frames of vehicles 1–4 (1–100) and 5 (1–80)
    assert sf.from_frames([200, 201, 202, 204, 205]).tolist() == [80, 80, 80, 80, 82]  # latest whole frame, ≤ f


def test_prediction_in_highd_frame_round_trip(main_recording, tmp_path: Path):
    """A prediction in highD's frame (the default) is the trajpool-frame one through the recorded inverse:
    positions, covariances (a flip, no scale) and 25 Hz frame numbers; the origin is the file's vehicle."""
    from test_predict import write_checkpoint
    from trajpool.predict import Predictor

    write_checkpoint(tmp_path / "csp.pt", "csp")
    predictor = Predictor.from_checkpoint(tmp_path / "csp.pt")
    table = highd.read(main_recording)
    own = predictor.predict(table, at=200)  # highD frame 200 = 8 s = 10 Hz frame 80
    ours = predictor.predict(table, at=80, frame="trajpool")
    assert own.units == "m" and own.coordinates == "source" and len(own) == 5
    np.testing.assert_array_equal(own.vehicle, ours.vehicle)
    assert set(own.frame.tolist()) == {200} and set(ours.frame.tolist()) == {80}
    by_id = {v["id"]: v for v in main_vehicles()}
    for i, name in enumerate(own.recording):
        assert name == ours.recording[i]
        sf = table.recordings[[r.name for r in table.recordings].index(name)].source_frame()
        a = sf.matrix
        np.testing.assert_allclose(own.origin[i], sf.positions(ours.origin[i]), atol=1e-9)
        np.testing.assert_allclose(own.mean[i], sf.positions(ours.mean[i]), atol=1e-9)
        np.testing.assert_allclose(own.cov[i], a @ ours.cov[i] @ a.T, atol=1e-12)
        np.testing.assert_allclose(np.linalg.eigvalsh(own.cov[i]), np.linalg.eigvalsh(ours.cov[i]), atol=1e-9)
        v = by_id[int(own.vehicle[i])]
        assert own.origin[i] == pytest.approx(front_centre(v, 200), abs=1e-5)
        ahead = own.mean[i, :, -1, 0] - own.origin[i, 0]  # along image x: + driving right (2), − driving left (1)
        assert np.all(np.sign(ahead) == (1 if v["direction"] == 2 else -1))
    assert predictor.predict(table, at=201).frame.tolist() == own.frame.tolist()  # to the latest whole frame ≤ 201
    obj = own.to_json()
    assert obj["units"]["position"] == "m" and obj["axes"] == "per recording (see recordings)"
    assert {r["frame_rate_hz"] for r in obj["recordings"]} == {25.0}
    assert all("highD image axes" in r["axes"] for r in obj["recordings"])


def onramp_vehicles() -> list[dict]:
    """dir 2, three lanes, lane 3 an acceleration lane over X 0 … 150 m of a 400 m section."""
    out = []
    t = F / RATE
    for i in range(6):  # merging vehicles: appear in lane 3, change left to lane 2 before X ≈ 130
        fr = F[:150] + 10 * i
        tt = fr / RATE - 10 * i / RATE
        front = 5 + 25 * tt
        out.append(vehicle(10 + i, 2, fr, front, ramp(fr, fr[0] + 60, fr[0] + 100, CENTRE[2], CENTRE[1])))
    for i in range(4):  # through traffic, lanes 1 and 2, the whole section
        out.append(vehicle(30 + i, 2, F + 5 * i, 5 + 38 * t, CENTRE[i % 2]))
    return out


def test_onramp_only_when_the_data_shows_it(tmp_path: Path):
    path = write_recording(tmp_path / "ramp", 7, onramp_vehicles(), location=5)
    table = highd.read(path)
    (info,) = table.recordings
    assert info.name == "highd-07-dir2" and info.location == "highd5"
    assert info.lane_roles == {1: "mainline", 2: "mainline", 3: "onramp"}
    ev = info.extra["lane_role_evidence"]
    assert ev["users"] == 6 and ev["enter_share"] == 1.0 and ev["leave_share"] == 1.0 and ev["span_share"] < 0.6
    labels = pytest.importorskip("trajpool.data.labels")
    idx = labels.track_index(table.recording, table.vehicle, table.frame)
    lat, from_lane = labels.lateral_labels(table.lane, idx)
    cls = labels.evaluation_class(lat, from_lane, table.recording, table.recordings)
    merging = np.isin(table.vehicle, np.arange(10, 16))
    assert (cls[merging] == labels.CLS_MERGE).any() and not (cls[~merging] == labels.CLS_MERGE).any()


def test_outer_lane_used_through_is_mainline():
    # 6 vehicles in lane 3 over the whole section: not a ramp even though all "enter" in it
    y = np.tile(np.linspace(0, 400, 50), 6)
    vehicle_ids = np.repeat(np.arange(6), 50)
    roles, ev = highd.lane_roles_from_data(vehicle_ids, y, np.full(300, 3, np.int16), 3)
    assert roles[3] == "mainline" and ev.span_share > 0.9
    # an off-ramp: users come from lane 2 and stay in lane 3, which covers the last quarter only
    lane = np.where(np.tile(np.linspace(0, 400, 50), 6) > 300, 3, 2).astype(np.int16)
    roles, _ = highd.lane_roles_from_data(vehicle_ids, y, lane, 3)
    assert roles[3] == "offramp"
    # too few users: no evidence either way
    roles, _ = highd.lane_roles_from_data(vehicle_ids[:100], y[:100], lane[:100], 3)
    assert roles[3] == "mainline"


def test_sniff_expand_dir_canonical_and_gzip(tmp_path: Path):
    a = write_recording(tmp_path / "d", 1, main_vehicles()[:2])
    b = write_recording(tmp_path / "d", 12, main_vehicles()[2:], gz=True)
    assert highd.expand_dir(tmp_path / "d") == [a, b]
    assert highd.expand_dir(tmp_path) == [a, b]  # falls back to sub-folders
    for p in (a, tmp_path / "d" / "01_tracksMeta.csv", tmp_path / "d" / "12_recordingMeta.csv.gz"):
        assert highd.sniff(p)
    assert highd.canonical(tmp_path / "d" / "01_recordingMeta.csv") == a
    other = tmp_path / "x.txt"
    other.write_text("1 2 3 4\n")
    assert not highd.sniff(other)
    renamed = tmp_path / "some_tracks_file.csv"  # content sniffing without the NN_ name
    renamed.write_text(a.read_text())
    assert highd.sniff(renamed)
    tb = highd.read(b)
    assert [r.name for r in tb.recordings] == ["highd-12-dir1"] and set(tb.vehicle) == {3, 4, 5}


def test_header_case_insensitive(tmp_path: Path):
    path = write_recording(tmp_path, 3, main_vehicles()[:1])
    text = path.read_text().split("\n", 1)
    path.write_text(text[0].upper() + "\n" + text[1].replace("\n", "\r\n"))
    table = highd.read(path)
    assert len(table) == 100 and set(table.lane) == {1, 2}


def _rewrite(path: Path, line: int, column: int, value: str) -> None:
    lines = path.read_text().splitlines()
    cells = lines[line - 1].split(",")
    cells[column - 1] = value
    lines[line - 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


def test_bad_input_missing_sibling(tmp_path: Path):
    path = write_recording(tmp_path, 1, main_vehicles()[:1])
    (tmp_path / "01_tracksMeta.csv").unlink()
    with pytest.raises(InputError, match="01_tracksMeta.csv"):
        highd.read(path)
    with pytest.raises(InputError, match="file not found"):
        highd.read(tmp_path / "09_tracks.csv")


def test_bad_input_missing_column(tmp_path: Path):
    path = write_recording(tmp_path, 1, main_vehicles()[:1])
    text = path.read_text()
    path.write_text(text.replace("xVelocity", "xSpeed", 1))
    with pytest.raises(InputError, match=r"line 1: missing column\(s\) xVelocity") as exc:
        highd.read(path)
    assert exc.value.path == str(path)


def test_bad_input_non_numeric_field(tmp_path: Path):
    path = write_recording(tmp_path, 1, main_vehicles()[:2])
    _rewrite(path, 6, 3, "abc")  # line 6, column 3 = x
    with pytest.raises(InputError) as exc:
        highd.read(path)
    assert (exc.value.line, exc.value.column) == (6, 3) and "'x'" in str(exc.value) and "abc" in str(exc.value)
    path = write_recording(tmp_path, 1, main_vehicles()[:2])
    _rewrite(path, 4, 7, "")  # an empty xVelocity
    with pytest.raises(InputError) as exc:
        highd.read(path)
    assert (exc.value.line, exc.value.column) == (4, 7) and "empty" in str(exc.value)


def test_bad_input_truncated_line_and_empty_file(tmp_path: Path):
    path = write_recording(tmp_path, 1, main_vehicles()[:1])
    text = path.read_text()
    path.write_text(text[: len(text) - 30])  # cut the last line short
    n_lines = len(path.read_text().splitlines())
    with pytest.raises(InputError, match="truncated") as exc:
        highd.read(path)
    assert exc.value.line == n_lines
    path.write_text("")
    with pytest.raises(InputError, match="empty file") as exc:
        highd.read(path)
    assert exc.value.line == 1


def test_bad_input_meta_files(tmp_path: Path):
    path = write_recording(tmp_path, 1, main_vehicles()[:2])
    meta = tmp_path / "01_tracksMeta.csv"
    _rewrite(meta, 3, 7, "Tractor")
    with pytest.raises(InputError, match="unknown vehicle class 'Tractor'") as exc:
        highd.read(path)
    assert (exc.value.path, exc.value.line, exc.value.column) == (str(meta), 3, 7)
    write_recording(tmp_path, 1, main_vehicles()[:2])
    _rewrite(meta, 2, 8, "3")
    with pytest.raises(InputError, match="drivingDirection 1 or 2") as exc:
        highd.read(path)
    assert (exc.value.line, exc.value.column) == (2, 8)
    write_recording(tmp_path, 1, main_vehicles()[:2])
    rec = tmp_path / "01_recordingMeta.csv"
    _rewrite(rec, 2, 11, "16;x;20")
    with pytest.raises(InputError, match="lane markings") as exc:
        highd.read(path)
    assert (exc.value.path, exc.value.line, exc.value.column) == (str(rec), 2, 11)


def test_bad_input_unknown_vehicle_and_duplicate_row(tmp_path: Path):
    path = write_recording(tmp_path, 1, main_vehicles()[:2])
    _rewrite(path, 5, 2, "99")
    with pytest.raises(InputError, match="vehicle id 99 is not listed") as exc:
        highd.read(path)
    assert (exc.value.line, exc.value.column) == (5, 2)
    path = write_recording(tmp_path, 1, main_vehicles()[:1])
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines + [lines[10]]) + "\n")
    with pytest.raises(InputError, match="duplicate row for vehicle 1 at frame 10") as exc:
        highd.read(path)
    assert exc.value.line == len(lines) + 1


def test_highd_split_vehicle_scheme_matches_the_matlab_cut():
    # one direction with 15 vehicles: round(0.7·15) = round(10.5) = 11 (MATLAB rounds half away from
    # zero; Python's round would give 10), round(0.8·15) = 12 → 11 train, 1 val, 3 test
    vehicles = np.repeat(np.arange(101, 116), 3)  # several samples per vehicle
    recording = np.zeros(len(vehicles), dtype=np.int64)
    split = highd_split(recording, vehicles)
    per_vehicle = {int(v): int(s) for v, s in zip(vehicles, split)}
    assert [per_vehicle[v] for v in range(101, 116)] == [0] * 11 + [1] + [2] * 3
    # each recording (direction) is cut on its own; ids need not be contiguous
    rec2 = np.r_[recording, np.ones(10, np.int64)]
    veh2 = np.r_[vehicles, np.arange(10) * 7]
    s2 = highd_split(rec2, veh2)
    assert (s2[:len(vehicles)] == split).all()
    assert s2[len(vehicles):].tolist() == [0] * 7 + [1] + [2] * 2


def test_highd_split_recording_scheme_keeps_directions_together():
    from trajpool.data.tracks import RecordingInfo
    recs = [RecordingInfo(name=f"highd-{n:02d}-dir{d}", source="", extra={"recording_id": n})
            for n in range(1, 11) for d in (1, 2)]
    recording = np.arange(20)
    split = highd_split(recording, np.zeros(20, np.int64), recs, scheme="recording")
    assert split.tolist() == [0] * 14 + [1] * 2 + [2] * 4
    with pytest.raises(ValueError, match="valid: vehicle, recording"):
        highd_split(recording, recording, scheme="random")


def test_the_highd_split_method_is_highd_split_through_the_registry():
    rec, veh = np.zeros(6, np.int64), np.array([5, 1, 4, 2, 6, 3])
    pool = (np.zeros(10, np.int64), np.arange(1, 11))
    codes, leaky = assign_splits(rec, veh, "highd", pool=pool)
    assert np.array_equal(codes, highd_split(rec, veh, pool=pool)) and not leaky
    with pytest.raises(ValueError, match="unknown split method 'nope'; valid: .*highd.*random_sample.*vehicle"):
        assign_splits(rec, veh, "nope")


def test_read_speed_on_a_larger_recording(tmp_path: Path):
    # 400 vehicles × 250 frames = 100 k source rows: must stay well under a second or two
    import time
    vs = [vehicle(i + 1, 1 + i % 2, F, (10 + 30 * F / RATE) if i % 2 else (390 - 30 * F / RATE),
                  CENTRE[i % 3]) for i in range(400)]
    path = write_recording(tmp_path, 2, vs)
    t0 = time.perf_counter()
    table = highd.read(path)
    elapsed = time.perf_counter() - t0
    assert len(table) == 400 * 100
    assert elapsed < 5.0


def test_highd_split_pool_uses_every_vehicle_of_the_direction():
    # samples only of vehicles 1..5, but the direction has vehicles 1..10: the cut is over all ten
    pool = (np.zeros(10, np.int64), np.arange(1, 11))
    split = highd_split(np.zeros(5, np.int64), np.arange(1, 6), pool=pool)
    assert split.tolist() == [0] * 5
    split = highd_split(np.zeros(3, np.int64), np.array([7, 8, 9]), pool=pool)
    assert split.tolist() == [0, 1, 2]


def test_through_the_reader_registry_and_the_store(tmp_path: Path):
    readers = pytest.importorskip("trajpool.data.readers")
    if "highd" not in readers.READERS:
        pytest.skip("highd not registered yet")
    folder = tmp_path / "highD" / "data"
    write_recording(folder, 1, main_vehicles())
    write_recording(folder, 7, onramp_vehicles(), location=5)
    table = readers.read_tracks([tmp_path / "highD"])  # a folder of recordings (in a sub-folder)
    assert [r.name for r in table.recordings] == ["highd-01-dir1", "highd-01-dir2", "highd-07-dir2"]
    assert readers.detect_format(folder / "01_tracksMeta.csv") == "highd"
    # the three files of one recording, given explicitly, are read once
    three = readers.read_tracks([folder / "01_tracks.csv", folder / "01_tracksMeta.csv",
                                 folder / "01_recordingMeta.csv"])
    assert len(three) == len(highd.read(folder / "01_tracks.csv"))
    dataset = pytest.importorskip("trajpool.data.dataset")
    ds = dataset.Dataset.from_tracks(table)
    summary = ds.summary()
    assert summary["recordings"] == 3 and summary["classes"]["merge"] > 0
    assert summary["lane_changes"] == {"left": 2 + 6, "right": 2}
    # the two directions are never neighbours of each other (vehicles 1 and 3 drive side by side
    # in lane 2 at the same y, one in each direction)
    keys = ds.sample_keys()
    lo, hi = ds.neighbour_range("distance")
    nbr_rec = np.asarray(ds.tracks["recording"])[np.asarray(ds.neighbours["row"])]
    owner = np.repeat(np.arange(ds.num_samples), np.diff(np.asarray(ds.samples["nbr_offsets"])))
    assert (nbr_rec == keys["recording"][owner]).all()
    assert (np.asarray(hi) - lo).sum() > 0


def test_resampling_bridges_short_gaps_only_and_stays_bounded(tmp_path: Path):
    t = F / RATE
    v = vehicle(1, 2, F, 10 + 30 * t, CENTRE[1])
    keep = ~((F > 100) & (F < 111)) & (F != 51)  # a 10-frame gap (0.4 s) and a 1-frame hole at 51
    for c in ("frame", "x", "y", "xVelocity", "yVelocity", "xAcceleration", "yAcceleration"):
        v[c] = v[c][keep]
    table = highd.read(write_recording(tmp_path, 1, [v]))
    # source 1..100 → 10 Hz 1..40 (the hole at 51 is bridged: 10 Hz 20 = source 50, 21 = 52.5);
    # source 111..250 → 10 Hz 45..100 (111 / 2.5 = 44.4); nothing inside the long gap
    assert table.frame.tolist() == list(range(1, 41)) + list(range(45, 101))
    assert table.y[table.frame == 21][0] == pytest.approx(10 + 30 * 52.5 / RATE, abs=1e-5)
    # a corrupt frame number far away adds at most one row, never billions
    v2 = vehicle(2, 2, np.r_[np.arange(1, 51), 10**9], np.r_[10 + 30 * F[:50] / RATE, 400.0], CENTRE[0])
    table = highd.read(write_recording(tmp_path / "b", 1, [v2]))
    assert len(table) == 20 + 1 and table.frame.max() == 4 * 10**8


def test_cli_prepare_and_inspect_a_highd_folder(tmp_path: Path, capsys):
    import importlib.util
    import json
    if not all(importlib.util.find_spec(f"trajpool.commands.{m}") for m in ("prepare", "inspect")):
        pytest.skip("prepare/inspect commands not there yet")
    from trajpool.cli import main
    write_recording(tmp_path / "highD" / "data", 1, main_vehicles())
    assert main(["prepare", str(tmp_path / "highD" / "data"), "--out", str(tmp_path / "ds")]) == 0
    capsys.readouterr()
    assert main(["inspect", str(tmp_path / "ds"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["recordings"] == 2 and summary["vehicles"] == 5
    assert summary["lane_changes"] == {"left": 2, "right": 2}
    assert summary["classes"]["merge"] == 0 and summary["classes"]["left"] > 0 and summary["classes"]["right"] > 0
    # a bad file: one line, exit code 2, naming file, line and column
    _rewrite(tmp_path / "highD" / "data" / "01_tracks.csv", 6, 3, "abc")
    assert main(["prepare", str(tmp_path / "highD" / "data"), "--out", str(tmp_path / "ds2")]) == 2
    err = capsys.readouterr().err
    assert "01_tracks.csv, line 6, column 3" in err and not (tmp_path / "ds2").exists()


def test_prepare_with_the_highd_split(tmp_path: Path):
    from trajpool.cli import main
    from trajpool.data.dataset import open_dataset

    folder = tmp_path / "highD" / "data"
    write_recording(folder, 1, main_vehicles())
    assert main(["prepare", str(folder), "--out", str(tmp_path / "ds"), "split=highd"]) == 0
    ds = open_dataset(tmp_path / "ds")
    assert ds.config.split == "highd" and ds.summary()["split_method"] == "highd"
    keys = ds.sample_keys()
    tracks_rec, tracks_veh = np.asarray(ds.tracks["recording"]), np.asarray(ds.tracks["vehicle"])
    expected = highd_split(keys["recording"], keys["vehicle"], pool=(tracks_rec, tracks_veh))
    assert np.array_equal(np.asarray(ds.samples["split"]), expected)
    # every vehicle in one split only
    pairs = {(r, v): s for r, v, s in zip(keys["recording"], keys["vehicle"], np.asarray(ds.samples["split"]))}
    for (r, v), s in pairs.items():
        sel = (keys["recording"] == r) & (keys["vehicle"] == v)
        assert set(np.asarray(ds.samples["split"])[sel].tolist()) == {s}
    assert main(["prepare", str(folder), "--out", str(tmp_path / "bad"), "split=nope"]) == 2


# ---- hypothesis: highD recordings --------------------------------------------------------------------------
# Property-based: valid files round-trip, corrupt ones read faithfully or fail with one clear InputError
# (the contract and the shared generators: reader_cases.py).

_report_cases = case_report("highd")


def highd_vehicles(seed: int, n_veh: int) -> list[dict]:
    """Vehicles at constant speed along their lane (both directions): exact under interpolation."""
    rng = np.random.default_rng(seed)
    out = []
    for vid in range(1, n_veh + 1):
        n = int(rng.integers(3, 80))
        f0 = int(rng.integers(1, 100))
        frames = np.arange(f0, f0 + n)
        speed = float(rng.uniform(5, 40))
        direction = int(rng.integers(1, 3))
        lane = int(rng.integers(3))
        t = frames / RATE
        front = 10 + speed * t if direction == 2 else 390 - speed * t
        out.append(vehicle(vid, direction, frames, front, CENTRE[lane] + 0.1,
                           length=float(rng.uniform(3.5, 15)), cls=str(rng.choice(["Car", "Truck"]))))
        out[-1]["speed"] = speed
        out[-1]["lane"] = lane + 1
    return out


@settings(max_examples=40, **SETTINGS)
@given(seed=st.integers(0, 2**31), n_veh=st.integers(1, 5), gz=st.booleans())
def test_highd_round_trip(tmp_path_factory, seed, n_veh, gz):
    CASES["highd valid"] += 1
    vehicles = highd_vehicles(seed, n_veh)
    path = write_recording(tmp_path_factory.mktemp("highd") / "data", 7, vehicles, gz=gz)
    table = read_tracks(path)
    for v in vehicles:
        sel = table.vehicle == v["id"]
        src = v["frame"]
        # 10 Hz frame k = source frame 2.5 k: every k with 2.5 k inside the source frames
        ks = np.arange(np.ceil(src[0] / 2.5), np.floor(src[-1] / 2.5) + 1).astype(int)
        np.testing.assert_array_equal(table.frame[sel], ks)
        np.testing.assert_allclose(table.speed[sel], v["speed"], rtol=1e-5)
        np.testing.assert_allclose(table.x[sel], CENTRE[v["lane"] - 1] + 0.1, atol=1e-5)
        assert (table.lane[sel] == v["lane"]).all()
        if sel.sum() > 1:
            np.testing.assert_allclose(np.diff(table.y[sel]), v["speed"] / 10, rtol=1e-4)
    check_clean_is_sane(table)


HIGHD_CORRUPTIONS = ["text", "nonfinite", "huge", "drop_tail", "extra_field", "truncate_end", "duplicate",
                     "unsorted", "one_row", "header_case", "missing_column", "empty", "crlf"]


@settings(max_examples=250, **SETTINGS)
@given(seed=st.integers(0, 2**31), kind=st.sampled_from(HIGHD_CORRUPTIONS), gz=st.booleans())
def test_highd_corruptions(tmp_path_factory, seed, kind, gz):
    CASES[f"highd {kind}"] += 1
    rng = np.random.default_rng(seed)
    vehicles = highd_vehicles(seed, int(rng.integers(1, 4)))
    folder = tmp_path_factory.mktemp("badhighd") / "data"
    path = write_recording(folder, 3, vehicles, gz=False)
    good = read_tracks(path)
    lines = path.read_text().splitlines()
    header, body = lines[0].split(","), [ln.split(",") for ln in lines[1:]]
    k = int(rng.integers(len(body)))
    j = int(rng.integers(len(header)))
    numeric = set(highd.TRACKS_COLUMNS)  # the columns the reader uses (lanes come from the markings)
    expect, err_at = None, None
    used = header[j] in numeric
    if kind == "text":
        body[k][j] = "abc"
        err_at = (k + 2, j + 1) if used else None
        expect = None if used else "good"
    elif kind in ("nonfinite", "huge"):
        body[k][j] = str(rng.choice(["nan", "inf", "-inf"] if kind == "nonfinite" else ["1e300", "-1e300"]))
        if header[j] in ("frame", "id"):
            err_at = (k + 2, j + 1) if kind == "nonfinite" else None
            expect = None if kind == "nonfinite" else "any"
        else:
            expect = "sane"
    elif kind == "drop_tail":
        del body[k][-int(rng.integers(1, len(header))):]
        err_at = (k + 2, None)
    elif kind == "extra_field":
        body[k].append("1.0")
        err_at = (k + 2, None)
    elif kind == "duplicate":
        body.insert(k + 1, list(body[k]))
        err_at = (None, None)  # highD has no duplicate rows: an error naming the row
    elif kind == "unsorted":
        body = [body[i] for i in rng.permutation(len(body))]
        expect = "good"
    elif kind == "one_row":
        body = body[:1]
        expect = "sane"
    elif kind == "header_case":
        header = [any_case(h, rng) for h in header]
        expect = "good"
    elif kind == "missing_column":
        header, body = header[:j] + header[j + 1:], [r[:j] + r[j + 1:] for r in body]
        err_at = (1, None) if used else None
        expect = None if used else "good"
    elif kind == "empty":
        header, body = [], []
        err_at = (None, None)
    elif kind in ("crlf", "truncate_end"):
        expect = "good"
    text = "\r\n".join([",".join(header)] + [",".join(r) for r in body]) if kind == "crlf" else \
        "\n".join([",".join(header)] + [",".join(r) for r in body])
    text = text + ("\r\n" if kind == "crlf" else "\n") if header else ""
    if kind == "truncate_end":
        last = text.rstrip("\n").rfind("\n") + 1
        cut = int(rng.integers(last + 1, len(text) - 1))
        text = text[:cut]
        n_fields = len(text[last:].split(","))
        if n_fields == len(header):
            expect = "any"  # cut inside laneId (the last field, a number): a different but valid file
        else:
            err_at, expect = (len(body) + 1, None), None
    path.unlink()
    if gz:
        path = path.with_name(path.name + ".gz")
        path.write_bytes(gzip.compress(text.encode()))
        for other in folder.glob("03_*Meta.csv"):
            other.with_name(other.name + ".gz").write_bytes(gzip.compress(other.read_bytes()))
            other.unlink()
    else:
        path.write_text(text, newline="")
    table, err = read_or_error(path, fmt="highd")
    if failed_clearly("highd", kind, table, err, path, err_at, may_fail=expect == "any"):
        return
    if expect == "good":
        for c in ("vehicle", "frame", "x", "y", "speed", "lane"):
            np.testing.assert_allclose(getattr(table, c), getattr(good, c), rtol=1e-9, err_msg=c)
    check_clean_is_sane(table)
    CASES["highd read faithfully"] += 1
