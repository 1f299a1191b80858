"""Combined NGSIM CSV export: case-insensitive header, split by location and time, errors."""

import numpy as np
import pytest

from trajpool.constants import FT
from trajpool.data.readers import read_tracks
from trajpool.errors import InputError

HEADER = ("Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,v_length,"
          "v_Width,v_Class,v_Vel,v_Acc,Lane_ID,O_Zone,D_Zone,Int_ID,Section_ID,Direction,Movement,"
          "Preceding,Following,Space_Headway,Time_Headway,Location")
T0_US101 = 1118847000000  # 2005-06-15 07:50:00 PDT
T0_I80 = 1113433200000  # 2005-04-13 16:00:00 PDT


def _rows(location, t0, vehicles, frames, lane=2):
    out = []
    for v in vehicles:
        for f in frames:
            out.append(f"{v},{f},{len(frames)},{t0 + 100 * f},{6.0 * lane},{100 + 4 * f},0,0,15,6,2,40,"
                       f"1.5,{lane},,,,,,,0,0,0,0,{location}")
    return out


def _write(path, lines, header=HEADER):
    path.write_text(header + "\n" + "\n".join(lines) + "\n")
    return path


def test_split_by_location_and_back_to_back_periods(tmp_path):
    frames = list(range(1, 11))
    # two US-101 periods with no time gap between them but restarting frame numbers,
    # one I-80 period and a Lankershim one
    lines = (_rows("us-101", T0_US101, [1, 2], frames)
             + _rows("us-101", T0_US101 + 15 * 60_000, [1], frames)
             + _rows("i-80", T0_I80, [7], frames, lane=3)
             + _rows("lankershim", T0_I80 + 3600_000, [3], frames))
    p = _write(tmp_path / "ngsim.csv", lines)
    t = read_tracks(p)
    names = sorted(r.name for r in t.recordings)
    assert len(t.recordings) == 4
    assert "us101-0750-0750" in names and "i80-1600-1600" in names
    by_name = {r.name: i for i, r in enumerate(t.recordings)}
    us = [i for n, i in by_name.items() if n.startswith("us101")]
    assert sorted(int((t.recording == i).sum()) for i in us) == [10, 20]
    lank = next(r for r in t.recordings if r.location == "lankershim")
    assert lank.lane_roles is None
    i80 = t.recordings[by_name["i80-1600-1600"]]
    assert i80.lane_roles[7] == "onramp" and i80.extra["csv_location"] == "i-80"
    sel = t.recording == by_name["i80-1600-1600"]
    np.testing.assert_allclose(t.x[sel], 18 * FT)
    np.testing.assert_allclose(t.speed[sel], 40 * FT)
    assert set(t.vehicle[sel]) == {7} and t.lane[sel][0] == 3


def test_time_gap_splits_a_recording(tmp_path):
    frames = list(range(1, 6))
    late = [f"9,{f + 3000},5,{T0_US101 + 100 * (f + 3000)},6,100,0,0,15,6,2,40,0,1,,,,,,,0,0,0,0,us-101"
            for f in frames]  # same epoch, 5 minutes later
    p = _write(tmp_path / "gap.csv", _rows("us-101", T0_US101, [1], frames) + late)
    t = read_tracks(p)
    assert len(t.recordings) == 2


def test_header_case_insensitive_and_column_order_free(tmp_path):
    cols = HEADER.split(",")
    perm = cols[::-1]
    header = ",".join(c.upper() for c in perm)
    lines = [",".join(reversed(r.split(","))) for r in _rows("us-101", T0_US101, [4], range(1, 4))]
    t = read_tracks(_write(tmp_path / "upper.csv", lines, header))
    assert len(t) == 3 and t.vehicle.tolist() == [4, 4, 4]
    np.testing.assert_allclose(t.y, (100 + 4 * np.arange(1, 4)) * FT)


def test_missing_column_is_named(tmp_path):
    header = HEADER.replace("Local_Y", "Local_Q")
    with pytest.raises(InputError, match="no Local_Y column") as e:
        read_tracks(_write(tmp_path / "h.csv", _rows("us-101", T0_US101, [1], [1]), header))
    assert e.value.line == 1


def test_bad_field_names_line_and_column(tmp_path):
    lines = _rows("us-101", T0_US101, [1], range(1, 6))
    f = lines[2].split(",")
    f[5] = "abc"
    lines[2] = ",".join(f)
    with pytest.raises(InputError) as e:
        read_tracks(_write(tmp_path / "bad.csv", lines))
    assert (e.value.line, e.value.column) == (4, 6) and "Local_Y" in str(e.value)


def test_wrong_field_count_and_truncation(tmp_path):
    lines = _rows("us-101", T0_US101, [1], range(1, 6))
    lines[1] = lines[1] + ",extra"
    with pytest.raises(InputError, match="expected 25") as e:
        read_tracks(_write(tmp_path / "n.csv", lines))
    assert e.value.line == 3
    lines = _rows("us-101", T0_US101, [1], range(1, 6))
    p = tmp_path / "cut.csv"
    p.write_text(HEADER + "\n" + "\n".join(lines[:-1]) + "\n" + lines[-1][:15])
    with pytest.raises(InputError, match="truncated last line") as e:
        read_tracks(p)
    assert e.value.line == 6
