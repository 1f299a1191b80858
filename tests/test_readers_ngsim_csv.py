"""Combined NGSIM CSV export: case-insensitive header, split by location and time, errors."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reader_cases import (
    CASES,
    SETTINGS,
    any_case,
    case_report,
    check_clean_is_sane,
    check_table,
    corrupt_tokens,
    failed_clearly,
    ngsim_rows,
    read_or_error,
    text_lines,
    write_bytes,
)
from trajpool.constants import FT
from trajpool.data.readers import read_tracks
from trajpool.data.readers.ngsim_text import NGSIM_COLUMNS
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


# ---- hypothesis: NGSIM CSV files ---------------------------------------------------------------------------
# Property-based: valid files round-trip, corrupt ones read faithfully or fail with one clear InputError
# (the contract and the shared generators: reader_cases.py).

_report_cases = case_report("ngsim_csv")


CSV_EXTRA = ("O_Zone", "D_Zone", "Int_ID", "Section_ID", "Direction", "Movement", "Location")
CSV_NUMERIC_USED = ("Vehicle_ID", "Frame_ID", "Global_Time", "Local_X", "Local_Y", "v_Length", "v_Width",
                    "v_Class", "v_Vel", "v_Acc", "Lane_ID")


def csv_text(cols: dict[str, np.ndarray], names: list[str], location: str, eol: str = "\n") -> list[list[str]]:
    rows = text_lines(cols)
    return [r + ["", "", "", "", "2", "", location] for r in rows]


def csv_bytes(header: list[str], rows: list[list[str]], eol: str) -> bytes:
    return (eol.join([",".join(header)] + [",".join(r) for r in rows]) + eol).encode()


@settings(max_examples=80, **SETTINGS)
@given(seed=st.integers(0, 2**31), n_veh=st.integers(1, 5), max_frames=st.integers(1, 20),
       eol=st.sampled_from(["\n", "\r\n"]), gz=st.booleans(), case=st.booleans())
def test_ngsim_csv_round_trip(tmp_path_factory, seed, n_veh, max_frames, eol, gz, case):
    CASES["ngsim_csv valid"] += 1
    rng = np.random.default_rng(seed)
    cols = ngsim_rows(seed, n_veh, max_frames)
    header = list(NGSIM_COLUMNS + CSV_EXTRA)
    if case:  # header names in any case (docs/reference.md §2)
        header = [any_case(h, rng) for h in header]
    path = write_bytes(tmp_path_factory.mktemp("csv") / "ngsim.csv",
                       csv_bytes(header, csv_text(cols, header, "us-101"), eol), gz)
    table = read_tracks(path)
    check_table(table, cols)
    assert {r.location for r in table.recordings} == {"us101"}
    check_clean_is_sane(table)


CSV_CORRUPTIONS = ["truncate_end", "drop_tail", "extra_field", "missing_field", "text", "nonfinite", "negative",
                   "huge", "duplicate", "unsorted", "one_row", "empty", "header_only", "missing_column",
                   "header_case"]


@settings(max_examples=600, **SETTINGS)
@given(seed=st.integers(0, 2**31), kind=st.sampled_from(CSV_CORRUPTIONS), gz=st.booleans(),
       eol=st.sampled_from(["\n", "\r\n"]))
def test_ngsim_csv_corruptions(tmp_path_factory, seed, kind, gz, eol):
    CASES[f"ngsim_csv {kind}"] += 1
    rng = np.random.default_rng(seed)
    cols = ngsim_rows(seed, int(rng.integers(1, 4)), int(rng.integers(2, 12)))
    header = list(NGSIM_COLUMNS + CSV_EXTRA)
    rows = csv_text(cols, header, "us-101")
    n = len(rows)
    expect, err_at = None, None
    k = int(rng.integers(n))
    j = int(rng.integers(len(NGSIM_COLUMNS)))
    name = NGSIM_COLUMNS[j]
    used = name in CSV_NUMERIC_USED
    if kind == "truncate_end":
        data = csv_bytes(header, rows, eol)
        last_start = data.rstrip(b"\r\n").rfind(b"\n") + 1
        cut = int(rng.integers(last_start + 1, len(data.rstrip(b"\r\n"))))
        data = data[:cut]
        kept = data[last_start:].split(b",")
        if len(kept) == len(header):  # cut inside Location ('us-101' → 'us-1…'): values unchanged
            expect = "any"
        else:
            err_at = (n + 1, None)
    elif kind in ("drop_tail", "extra_field", "missing_field"):
        if kind == "drop_tail":
            del rows[k][-int(rng.integers(1, len(header))):]
        elif kind == "extra_field":
            rows[k].insert(int(rng.integers(len(rows[k]) + 1)), "1.5")
        else:
            del rows[k][int(rng.integers(len(rows[k])))]
        data = csv_bytes(header, rows, eol)
        err_at = (k + 2, None)
    elif kind in ("text", "nonfinite", "negative", "huge"):
        if kind == "text":
            rows[k][j] = str(rng.choice(["abc", "1.2.3", "--5", "x12", "12ft", "N/A"]))
            value = None
        else:
            _, _, value = corrupt_tokens(kind, [rows[k]], np.random.default_rng([seed, 1]))
            j = next(i for i, t in enumerate(rows[k]) if i < 18 and t != text_lines(cols)[k][i])
            name, used = NGSIM_COLUMNS[j], NGSIM_COLUMNS[j] in CSV_NUMERIC_USED
        data = csv_bytes(header, rows, eol)
        if not used:
            expect = "any"  # a column trajpool does not read
        elif kind == "text" or (kind == "nonfinite" and name in ("Vehicle_ID", "Frame_ID", "Global_Time")):
            err_at = (k + 2, j + 1)
        elif name in ("Vehicle_ID", "Frame_ID", "Global_Time") and abs(value) >= 2**53:
            err_at = (k + 2, j + 1)
        else:
            expect = {c: v.copy() for c, v in cols.items()}
            expect[name][k] = value
    elif kind == "duplicate":
        rows.insert(k + 1, list(rows[k]))
        data = csv_bytes(header, rows, eol)
        expect = {c: np.insert(v, k + 1, v[k]) for c, v in cols.items()}
    elif kind == "unsorted":
        perm = rng.permutation(n)
        data = csv_bytes(header, [rows[i] for i in perm], eol)
        expect = {c: v[perm] for c, v in cols.items()}
    elif kind == "one_row":
        data = csv_bytes(header, rows[:1], eol)
        expect = {c: v[:1] for c, v in cols.items()}
    elif kind == "empty":
        data = b""
        err_at = (None, None)
    elif kind == "header_only":
        data = csv_bytes(header, [], eol)
        err_at = (None, None)
    elif kind == "missing_column":
        drop = int(rng.integers(len(header)))
        dropped = header[drop]
        header = header[:drop] + header[drop + 1:]
        rows = [r[:drop] + r[drop + 1:] for r in rows]
        data = csv_bytes(header, rows, eol)
        if dropped in CSV_NUMERIC_USED:
            err_at = (1, None)
        else:
            expect = "any"
    elif kind == "header_case":
        header = [any_case(h, rng) for h in header]
        data = csv_bytes(header, rows, eol)
        expect = {c: v.copy() for c, v in cols.items()}
    else:
        raise AssertionError(kind)
    path = write_bytes(tmp_path_factory.mktemp("badcsv") / "ngsim.csv", data, gz)
    read_or_error(path)  # format detection on a corrupt file: a table or an InputError only
    table, err = read_or_error(path, fmt="ngsim_csv")
    if failed_clearly("ngsim_csv", kind, table, err, path, err_at):
        return
    if isinstance(expect, dict):
        check_table(table, expect)
    else:
        check_table(table, cols)
    check_clean_is_sane(table)
    CASES["ngsim_csv read faithfully"] += 1
