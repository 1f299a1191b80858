"""NGSIM trajectory text reader: units, formats (gzip, CRLF, padding), names → location, errors."""

import gzip
import json
import logging

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reader_cases import (
    CASES,
    SETTINGS,
    case_report,
    check_clean_is_sane,
    check_table,
    corrupt_tokens,
    failed_clearly,
    join_lines,
    ngsim_rows,
    read_or_error,
    text_lines,
    write_bytes,
)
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



def _big_scene(tmp_path, name="big.txt"):
    """~50 k rows, > 4 MiB: several of the parser's blocks (chunks), odd values in every column."""
    rng = np.random.default_rng(5)
    cols = ngsim_columns(n_veh=250, n_frames=200)
    n = len(cols["Vehicle_ID"])
    for c in ("Local_X", "Local_Y", "v_Vel", "v_Acc", "v_Length", "v_Width", "Space_Headway"):
        cols[c] = cols[c] + rng.uniform(-3, 3, n)
    cols["Lane_ID"] = rng.integers(0, 9, n)
    cols["v_Class"] = rng.integers(1, 4, n)
    p = tmp_path / name
    write_ngsim_text(p, cols)
    assert p.stat().st_size > 4 << 20
    return p


def test_streamed_read_equals_the_parsed_columns(tmp_path, monkeypatch):
    from trajpool.data.readers import ngsim_text as nt
    from trajpool.data.readers._ngsim import table_from_ngsim

    p = _big_scene(tmp_path)
    sampled = {}
    monkeypatch.setattr(nt, "warn_if_metres_sampled", lambda path, c: sampled.update(c))
    streamed = nt._read_streamed(p)
    assert streamed is not None  # a plain single-space file takes the streamed path
    raw = parse_ngsim_text(p)
    ref = table_from_ngsim(raw)
    assert streamed.keys() == ref.keys()
    for c in ref:
        assert streamed[c].dtype == ref[c].dtype, c
        np.testing.assert_array_equal(streamed[c], ref[c], err_msg=c)
    for c, v in sampled.items():  # warn_if_metres' every 7th row, across the chunks
        np.testing.assert_array_equal(v, raw[c][::7], err_msg=c)
    assert len(sampled) == 5


def test_streamed_read_names_a_bad_key_far_into_the_file(tmp_path):
    p = _big_scene(tmp_path)
    lines = p.read_bytes().split(b"\n")
    k = len(lines) - 100  # well past the first 4 MiB block
    fields = lines[k].split(b" ")
    fields[1] = b"7.25"
    lines[k] = b" ".join(fields)
    p.write_bytes(b"\n".join(lines))
    with pytest.raises(InputError, match="Frame_ID is") as e:
        read_tracks(p)
    assert (e.value.line, e.value.column) == (k + 1, 2)


def test_streamed_read_defers_to_the_checks_of_the_whole_file(tmp_path):
    from trajpool.data.readers import ngsim_text as nt

    p = _big_scene(tmp_path)
    data = p.read_bytes()
    assert nt._streamable(p)
    p.write_bytes(data + b"   ")  # cut in the padding of a last line: parse_ngsim_text's error
    assert not nt._streamable(p)
    with pytest.raises(InputError, match="truncated last line"):
        read_tracks(p)
    p.write_bytes(b" " * (70 << 10) + b"\n" + data)  # blank for more than the first 64 KiB
    assert not nt._streamable(p)
    assert len(read_tracks(p, fmt="ngsim_text")) == len(parse_ngsim_text(p)["Frame_ID"])

# ---- hypothesis: NGSIM text files --------------------------------------------------------------------------
# Property-based: valid files round-trip, corrupt ones read faithfully or fail with one clear InputError
# (the contract and the shared generators: reader_cases.py).

_report_cases = case_report("ngsim_text")


@settings(max_examples=100, **SETTINGS)
@given(seed=st.integers(0, 2**31), n_veh=st.integers(1, 5), max_frames=st.integers(1, 30),
       layout=st.sampled_from(["writer", "single", "padded", "tabs"]), eol=st.sampled_from(["\n", "\r\n"]),
       gz=st.booleans(), shuffle=st.booleans())
def test_ngsim_text_round_trip(tmp_path_factory, seed, n_veh, max_frames, layout, eol, gz, shuffle):
    CASES["ngsim_text valid"] += 1
    cols = ngsim_rows(seed, n_veh, max_frames)
    if shuffle:
        perm = np.random.default_rng(seed).permutation(len(cols["Vehicle_ID"]))
        cols = {k: v[perm] for k, v in cols.items()}
    folder = tmp_path_factory.mktemp("txt")
    path = folder / "us101-0750-0805.txt"
    if layout == "writer" and eol == "\n" and not gz:
        write_ngsim_text(path, cols)
    else:
        sep = "\t" if layout == "tabs" else " "
        path = write_bytes(path, join_lines(text_lines(cols), sep, eol, pad=layout == "padded"), gz)
    table = read_tracks(path)  # format detected from the content
    check_table(table, cols)
    assert table.recordings[0].location == "us101"
    check_clean_is_sane(table)


TEXT_CORRUPTIONS = ["truncate_end", "drop_tail", "extra_field", "missing_field", "text", "nonfinite", "negative",
                    "huge", "duplicate", "unsorted", "one_row", "empty", "blank", "header", "crlf_gzip",
                    "binary"]


@settings(max_examples=800, **SETTINGS)
@given(seed=st.integers(0, 2**31), kind=st.sampled_from(TEXT_CORRUPTIONS), gz=st.booleans(),
       padded=st.booleans())
def test_ngsim_text_corruptions(tmp_path_factory, seed, kind, gz, padded):
    CASES[f"ngsim_text {kind}"] += 1
    rng = np.random.default_rng(seed)
    cols = ngsim_rows(seed, int(rng.integers(1, 4)), int(rng.integers(2, 15)))
    tokens = text_lines(cols)
    path = tmp_path_factory.mktemp("bad") / "trajectories-0750am-0805am.txt"
    n = len(tokens)
    expect: dict | None = None  # the columns the file now says, when it must read back faithfully
    err_at: tuple[int | None, int | None] | None = None  # (line, column) an error must name
    data: bytes
    if kind == "truncate_end":
        data = join_lines(tokens, " ", "\n", padded)
        last_start = data.rstrip(b"\n").rfind(b"\n") + 1
        cut = int(rng.integers(last_start + 1, len(data) - 1))
        data = data[:cut]
        kept = data[last_start:].split()
        if len(kept) == len(NGSIM_COLUMNS):  # cut inside the last field (Time_Headway, unused)
            expect = {c: v.copy() for c, v in cols.items()}
        else:
            err_at = (n, None)
    elif kind in ("drop_tail", "extra_field", "missing_field"):
        k, _, _ = corrupt_tokens(kind, tokens, rng)
        data = join_lines(tokens, " ", "\n", padded)
        err_at = (k + 1, None)
    elif kind in ("text", "nonfinite", "negative", "huge"):
        k, j, value = corrupt_tokens(kind, tokens, rng)
        data = join_lines(tokens, " ", "\n", padded)
        name = NGSIM_COLUMNS[j]
        if kind == "text":
            err_at = (k + 1, j + 1)
        else:
            expect = {c: v.copy() for c, v in cols.items()}
            expect[name][k] = value
            if name in ("Vehicle_ID", "Frame_ID") and (not np.isfinite(value) or abs(value) >= 2**53):
                err_at, expect = (k + 1, j + 1), None  # a key that is not an exact integer
    elif kind == "duplicate":
        k = int(rng.integers(n))
        tokens.insert(k + 1, list(tokens[k]))
        data = join_lines(tokens, " ", "\n", padded)
        expect = {c: np.insert(v, k + 1, v[k]) for c, v in cols.items()}
    elif kind == "unsorted":
        perm = rng.permutation(n)
        data = join_lines([tokens[i] for i in perm], " ", "\n", padded)
        expect = {c: v[perm] for c, v in cols.items()}
    elif kind == "one_row":
        data = join_lines(tokens[:1], " ", "\n", padded)
        expect = {c: v[:1] for c, v in cols.items()}
    elif kind == "empty":
        data = b""
        err_at = (None, None)
    elif kind == "blank":
        data = b" \n\n\t\r\n"
        err_at = (None, None)
    elif kind == "header":  # a header row of column names in some case
        names = [str(rng.choice([c, c.upper(), c.lower()])) for c in NGSIM_COLUMNS]
        data = (" ".join(names) + "\n").encode() + join_lines(tokens, " ", "\n", padded)
        err_at = (1, 1)
    elif kind == "crlf_gzip":
        data = join_lines(tokens, " ", "\r\n", padded)
        expect = {c: v.copy() for c, v in cols.items()}
    elif kind == "binary":
        data = join_lines(tokens, " ", "\n", padded)
        pos = int(rng.integers(len(data)))
        data = data[:pos] + bytes(rng.integers(128, 256, 3).astype(np.uint8)) + data[pos:]
        err_at = (None, None)  # either an error or, if it landed harmlessly… it never does: a number breaks
    else:
        raise AssertionError(kind)
    path = write_bytes(path, data, gz)
    auto, auto_err = read_or_error(path)  # format detection on a corrupt file: a table or an InputError only
    assert auto is None or auto_err is None
    table, err = read_or_error(path, fmt="ngsim_text")
    if (expect is None) == (err_at is None):  # pragma: no cover
        raise AssertionError("bad test case")
    if not failed_clearly("ngsim_text", kind, table, err, path, err_at):
        check_table(table, expect)
        check_clean_is_sane(table)
        CASES["ngsim_text read faithfully"] += 1
