"""NGSIM trajectory text reader: units, formats (gzip, CRLF, padding), names → location, errors."""

import gzip
import json
import logging

import numpy as np
import pytest

from trajpool.constants import FT
from trajpool.data.readers import READERS, read_tracks
from trajpool.data.readers.ngsim_text import NGSIM_COLUMNS, parse_ngsim_text, recording_from_name
from trajpool.data.writers import write_ngsim_text
from trajpool.errors import InputError


def ngsim_columns(n_veh: int = 3, n_frames: int = 5, lane_ft: float = 12.0, length_ft: float = 15.0):
    """Vehicles 1..n_veh in lanes 1..n_veh, 40 ft/s, 10 Hz (NGSIM units)."""
    veh = np.repeat(np.arange(1, n_veh + 1), n_frames)
    frame = np.tile(np.arange(100, 100 + n_frames), n_veh)
    cols = {c: np.zeros(len(veh)) for c in NGSIM_COLUMNS}
    cols.update(Vehicle_ID=veh, Frame_ID=frame, Total_Frames=np.full(len(veh), n_frames),
                Global_Time=1118846980000 + frame * 100, Local_X=(veh - 0.5) * lane_ft,
                Local_Y=50.0 * veh + 4.0 * (frame - 100), v_Length=np.full(len(veh), length_ft),
                v_Width=np.full(len(veh), 6.0), v_Class=np.full(len(veh), 2), v_Vel=np.full(len(veh), 40.0),
                v_Acc=np.full(len(veh), -2.5), Lane_ID=veh)
    return cols


def test_units_are_converted_to_si(tmp_path):
    p = tmp_path / "scene.txt"
    write_ngsim_text(p, ngsim_columns())
    t = read_tracks(p, location="us101")
    assert len(t) == 15
    np.testing.assert_allclose(t.x[:5], 6.0 * FT)
    np.testing.assert_allclose(t.y[:2], [50 * FT, 54 * FT])
    np.testing.assert_allclose(t.speed, 40 * 0.3048)
    np.testing.assert_allclose(t.accel, -2.5 * 0.3048)
    np.testing.assert_allclose(t.length, 15 * 0.3048)
    np.testing.assert_allclose(t.width, 6 * 0.3048)
    assert t.lane.tolist() == [1] * 5 + [2] * 5 + [3] * 5
    assert t.vehicle.dtype == np.int64 and t.frame[0] == 100
    assert t.recordings[0].location == "us101" and t.recordings[0].lane_roles[7] == "onramp"


def test_padded_whitespace_tabs_crlf_and_gzip_read_the_same(tmp_path):
    p = tmp_path / "plain.txt"
    write_ngsim_text(p, ngsim_columns())
    text = p.read_text()
    padded = "\r\n".join("   " + "  \t ".join(line.split(" ")) + "  " for line in text.splitlines()) + "\r\n\r\n"
    (tmp_path / "padded.txt").write_text(padded, newline="")
    (tmp_path / "crlf.txt").write_bytes(text.replace("\n", "\r\n").encode())
    (tmp_path / "z.txt.gz").write_bytes(gzip.compress(text.encode()))
    ref = parse_ngsim_text(p)
    for name in ("padded.txt", "crlf.txt", "z.txt.gz"):
        got = parse_ngsim_text(tmp_path / name)
        for c in NGSIM_COLUMNS:
            np.testing.assert_array_equal(got[c], ref[c], err_msg=f"{name} {c}")
    # gzip is detected from the content, not the name
    (tmp_path / "noext").write_bytes(gzip.compress(text.encode()))
    assert len(read_tracks(tmp_path / "noext")) == 15


@pytest.mark.parametrize("name, recording, location", [
    ("trajectories-0750am-0805am.txt", "us101-0750-0805", "us101"),
    ("trajectories-0805am-0820am.txt", "us101-0805-0820", "us101"),
    ("trajectories-0820am-0835am.txt", "us101-0820-0835", "us101"),
    ("trajectories-0400-0415.txt", "i80-1600-1615", "i80"),
    ("trajectories-0500-0515.txt", "i80-1700-1715", "i80"),
    ("trajectories-0515-0530.txt.gz", "i80-1715-1730", "i80"),
    ("us101-0750-0805.txt", "us101-0750-0805", "us101"),
    ("i80-1600-1615.txt", "i80-1600-1615", "i80"),
    ("US-101_0820-0835.txt", "us101-0820-0835", "us101"),
    ("my-scene.txt", "my-scene", None),
    ("trajectories-0900-0915.txt", "trajectories-0900-0915", None),
    ("trajectories-0400pm-0415pm.txt", "trajectories-0400pm-0415pm", None),  # Peachtree's naming
    ("peachtree-trajectories-1245pm-0100pm.txt", "peachtree-trajectories-1245pm-0100pm", "peachtree"),
    ("i80-0500pm-0515pm.txt", "i80-1700-1715", "i80"),
])
def test_file_names_give_recording_and_location(name, recording, location):
    from pathlib import Path
    assert recording_from_name(Path(name)) == (recording, location)


def test_unknown_location_has_no_lane_roles_and_says_so(tmp_path, caplog):
    p = tmp_path / "scene.txt"
    write_ngsim_text(p, ngsim_columns())
    with caplog.at_level(logging.INFO):
        t = read_tracks(p)
    assert t.recordings[0].location is None and t.recordings[0].lane_roles is None
    assert sum("merge" in r.message for r in caplog.records) == 1
    assert read_tracks(p, location="I-80").recordings[0].lane_roles[1] == "hov"


@pytest.mark.parametrize("sidecar_name", ["scene.txt.json", "scene.json"])
def test_sidecar_sets_location_and_lane_roles(tmp_path, sidecar_name):
    p = tmp_path / "scene.txt"
    write_ngsim_text(p, ngsim_columns())
    (tmp_path / sidecar_name).write_text(json.dumps(
        {"location": "sim-us101", "lane_roles": {"1": "mainline", "2": "mainline", "3": "onramp"}}))
    info = read_tracks(p).recordings[0]
    assert info.location == "simus101"
    assert info.lane_roles == {1: "mainline", 2: "mainline", 3: "onramp"}
    assert info.extra["sidecar"] == sidecar_name
    # the folder listing reads the text file, never the sidecar
    assert len(read_tracks(tmp_path).recordings) == 1


def test_bad_sidecar_role_names_the_sidecar(tmp_path):
    p = tmp_path / "scene.txt"
    write_ngsim_text(p, ngsim_columns())
    (tmp_path / "scene.json").write_text(json.dumps({"lane_roles": {"1": "motorway"}}))
    with pytest.raises(InputError, match=r"scene\.json.*'motorway'"):
        read_tracks(p)


def _lines(tmp_path):
    p = tmp_path / "base.txt"
    write_ngsim_text(p, ngsim_columns())
    return p.read_text().splitlines()


def test_wrong_column_count_names_the_line(tmp_path):
    lines = _lines(tmp_path)
    lines[3] = " ".join(lines[3].split()[:17])
    p = tmp_path / "bad.txt"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as e:
        read_tracks(p)
    assert e.value.line == 4 and "expected 18" in str(e.value) and "found 17" in str(e.value)
    assert str(p) in str(e.value)


def test_wrong_column_count_after_blank_lines_counts_real_lines(tmp_path):
    lines = _lines(tmp_path)
    lines[5] = lines[5] + " 7"
    p = tmp_path / "bad.txt"
    p.write_text("\n".join(lines[:2] + ["", "  "] + lines[2:]) + "\n")
    with pytest.raises(InputError) as e:
        read_tracks(p, fmt="ngsim_text")
    assert e.value.line == 8 and "found 19" in str(e.value)


def test_non_numeric_field_names_line_and_column(tmp_path):
    lines = _lines(tmp_path)
    fields = lines[6].split()
    fields[4] = "12.x"
    lines[6] = "  ".join(fields)  # padded: the whitespace path
    p = tmp_path / "bad.txt"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as e:
        read_tracks(p)
    assert (e.value.line, e.value.column) == (7, 5)
    assert "Local_X" in str(e.value) and "'12.x'" in str(e.value)


def test_non_integer_vehicle_id_is_an_error(tmp_path):
    lines = _lines(tmp_path)
    fields = lines[2].split()
    fields[0] = "1.5"
    lines[2] = " ".join(fields)
    p = tmp_path / "bad.txt"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as e:
        read_tracks(p)
    assert (e.value.line, e.value.column) == (3, 1) and "Vehicle_ID" in str(e.value)


def test_truncated_last_line(tmp_path):
    lines = _lines(tmp_path)
    p = tmp_path / "cut.txt"
    p.write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:20])
    with pytest.raises(InputError, match="truncated last line") as e:
        read_tracks(p)
    assert e.value.line == len(lines)


def test_file_cut_in_the_padding_of_the_last_line(tmp_path):
    lines = _lines(tmp_path)
    p = tmp_path / "cut.txt"
    p.write_text("\n".join(lines) + "\n   ")  # the last line lost everything but its leading blanks
    with pytest.raises(InputError, match="truncated last line") as e:
        read_tracks(p)
    assert e.value.line == len(lines) + 1


def test_empty_file(tmp_path):
    p = tmp_path / "empty.txt"
    p.write_text("\n \n")
    with pytest.raises(InputError, match="empty file"):
        read_tracks(p, fmt="ngsim_text")


def test_metres_passed_as_feet_warns(tmp_path, caplog):
    p = tmp_path / "metric.txt"
    write_ngsim_text(p, ngsim_columns(n_veh=4, lane_ft=3.66, length_ft=4.5))
    with caplog.at_level(logging.WARNING):
        read_tracks(p)
    warnings = [r.message for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "metres passed as feet" in warnings[0] and "metric.txt" in warnings[0]
    caplog.clear()
    q = tmp_path / "feet.txt"
    write_ngsim_text(q, ngsim_columns(n_veh=4))
    with caplog.at_level(logging.WARNING):
        read_tracks(q)
    assert not [r for r in caplog.records if r.levelno == logging.WARNING]


def test_sniff_reads_content_not_name(tmp_path):
    p = tmp_path / "data.bin"
    write_ngsim_text(p, ngsim_columns())
    assert READERS.get("ngsim_text").sniff(p)
    q = tmp_path / "notes.txt"
    q.write_text("hello world\n")
    assert not READERS.get("ngsim_text").sniff(q)


def test_blank_lines_inside_the_file_are_skipped(tmp_path):
    p = tmp_path / "plain.txt"
    write_ngsim_text(p, ngsim_columns())
    lines = p.read_text().splitlines()
    (tmp_path / "gaps.txt").write_text("\n\n" + "\n".join(lines[:4]) + "\n \t\n\n  " + "  ".join(lines[4].split())
                                       + "\n" + "\n".join(lines[5:]) + "\n\n")
    got, ref = parse_ngsim_text(tmp_path / "gaps.txt"), parse_ngsim_text(p)
    for c in NGSIM_COLUMNS:
        np.testing.assert_array_equal(got[c], ref[c])
