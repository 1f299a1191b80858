"""Property-based tests of every reader: valid files round-trip, corrupt files fail clearly.

For each reader (NGSIM text, NGSIM CSV, Deo .mat, highD) hypothesis draws small valid files
(random vehicles, frames and values) and random corruptions of them. The contract (issue 8):

- a valid file (any line endings, gzip or not, rows in any order) reads back to the same values in
  SI (feet × 0.3048) — ``read_tracks`` sorts, so row order never matters;
- a corrupt file either reads to exactly what it says (the reader is faithful; ``clean`` then drops
  the impossible rows, leaving only finite, plausible values) or raises ONE ``InputError`` that names
  the file, and the line and column of the corruption where the file has lines. Any other exception
  type fails the test (it propagates).

Counts of the cases tried are kept in ``CASES`` and printed at the end of the module (``-s``).
"""

from __future__ import annotations

import gzip
import io
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trajpool.constants import FT
from trajpool.data.cleaning import VALID_RANGES, clean
from trajpool.data.readers import read_tracks
from trajpool.data.readers.ngsim_text import NGSIM_COLUMNS
from trajpool.data.writers import write_ngsim_text
from trajpool.data.tracks import TrackTable
from trajpool.errors import InputError

CASES: Counter[str] = Counter()
SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                      HealthCheck.too_slow])

# columns of the NGSIM formats that reach the track table, and how (factor to SI)
USED = {"Vehicle_ID": None, "Frame_ID": None, "Local_X": FT, "Local_Y": FT, "v_Vel": FT, "v_Acc": FT,
        "v_Length": FT, "v_Width": FT}
TABLE_OF = {"Vehicle_ID": "vehicle", "Frame_ID": "frame", "Local_X": "x", "Local_Y": "y", "v_Vel": "speed",
            "v_Acc": "accel", "v_Length": "length", "v_Width": "width"}


@pytest.fixture(scope="module", autouse=True)
def _report_counts():
    yield
    total = sum(v for k, v in CASES.items() if not k.endswith(("read faithfully", "clear error")))
    print(f"\n[hardening readers] {total} cases tried: " + ", ".join(f"{k} {v}" for k, v in sorted(CASES.items())))


# ---- generating valid NGSIM rows --------------------------------------------------------------------

def ngsim_rows(seed: int, n_veh: int, max_frames: int) -> dict[str, np.ndarray]:
    """Plausible NGSIM rows (feet, ft/s, ms), sorted by (vehicle, frame); values rounded to 3 decimals."""
    rng = np.random.default_rng(seed)
    ids = rng.choice(np.arange(1, 3000), n_veh, replace=False)
    lengths = rng.integers(1, max_frames + 1, n_veh)
    veh = np.repeat(ids, lengths)
    start = rng.integers(1, 9000, n_veh)
    frame = np.repeat(start, lengths) + (np.arange(len(veh)) - np.repeat(np.cumsum(lengths) - lengths, lengths))
    n = len(veh)
    lane = rng.integers(1, 7, n)
    cols = {
        "Vehicle_ID": veh.astype(float), "Frame_ID": frame.astype(float),
        "Total_Frames": np.repeat(lengths, lengths).astype(float),
        "Global_Time": 1118847000000.0 + 100.0 * frame,
        "Local_X": np.round(lane * 12.0 - 6 + rng.uniform(-2, 2, n), 3),
        "Local_Y": np.round(rng.uniform(0, 2000, n), 3),
        "Global_X": np.round(rng.uniform(6e6, 6.1e6, n), 3), "Global_Y": np.round(rng.uniform(1.8e6, 1.9e6, n), 3),
        "v_Length": np.repeat(np.round(rng.uniform(8, 60, n_veh), 3), lengths),
        "v_Width": np.repeat(np.round(rng.uniform(4, 9, n_veh), 3), lengths),
        "v_Class": np.repeat(rng.integers(1, 4, n_veh), lengths).astype(float),
        "v_Vel": np.round(rng.uniform(0, 80, n), 3), "v_Acc": np.round(rng.uniform(-11, 11, n), 3),
        "Lane_ID": lane.astype(float), "Preceding": rng.integers(0, 3000, n).astype(float),
        "Following": rng.integers(0, 3000, n).astype(float),
        "Space_Headway": np.round(rng.uniform(0, 300, n), 3), "Time_Headway": np.round(rng.uniform(0, 99, n), 3),
    }
    return cols


def _fmt(name: str, v: float) -> str:
    if name in ("Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "v_Class", "Lane_ID", "Preceding",
                "Following"):
        return str(int(v))
    return repr(float(v))


def text_lines(cols: dict[str, np.ndarray], sep: str = " ") -> list[list[str]]:
    n = len(cols["Vehicle_ID"])
    return [[_fmt(c, cols[c][i]) for c in NGSIM_COLUMNS] for i in range(n)]


def join_lines(tokens: list[list[str]], sep: str, eol: str, pad: bool = False) -> bytes:
    if pad:  # the original releases: runs of blanks and tabs, leading blanks
        lines = ["  " + (sep * 3).join(t) + "  " for t in tokens]
    else:
        lines = [sep.join(t) for t in tokens]
    return (eol.join(lines) + eol).encode()


def check_table(table: TrackTable, cols: dict[str, np.ndarray], *, rtol: float = 1e-12) -> None:
    """``table`` holds exactly the rows of ``cols`` (NGSIM units), in SI, whatever the row order."""
    order = np.lexsort((cols["Frame_ID"], cols["Vehicle_ID"]))
    assert len(table) == len(order)
    # read_tracks sorts by (recording, vehicle, frame); compare in (vehicle, frame) order
    assert (np.lexsort((table.frame, table.vehicle, table.recording)) == np.arange(len(table))).all()
    mine = np.lexsort((table.frame, table.vehicle))
    table = table.take(mine)
    for name, factor in USED.items():
        want = cols[name][order]
        got = getattr(table, TABLE_OF[name])
        if factor is None:
            np.testing.assert_array_equal(got, want, err_msg=name)
        else:
            np.testing.assert_allclose(got, want * factor, rtol=rtol, atol=0, err_msg=name)
    lane = cols["Lane_ID"][order]
    with np.errstate(invalid="ignore"):  # an unusable lane id becomes 0 (cleaning drops it as bad_lane)
        lane = np.where(np.isfinite(lane) & (np.abs(lane) < 30000), lane, 0).astype(np.int16)
    np.testing.assert_array_equal(table.lane, lane)


def check_clean_is_sane(table: TrackTable) -> None:
    """After cleaning: only finite values within the limits cleaning enforces, keys never doubled."""
    t, report = clean(table)
    for c in ("x", "y", "speed", "accel", "length", "width"):
        assert np.isfinite(getattr(t, c)).all(), c
    assert (t.length > 0).all() and (t.width > 0).all() and (t.lane >= 1).all()
    assert (t.speed >= 0).all() and (t.speed <= 90).all() and (np.abs(t.accel) <= 50).all()  # no negative speed
    assert (np.abs(t.x) < 1e7).all() and (np.abs(t.y) < 1e7).all()
    for rng in VALID_RANGES:  # the one table cleaning enforces
        v = getattr(t, rng.column)
        assert not (rng.below(v) | rng.above(v)).any(), rng.column
    if len(t) > 1:
        same = (t.recording[1:] == t.recording[:-1]) & (t.vehicle[1:] == t.vehicle[:-1])
        assert (np.diff(t.frame)[same] > 0).all()


def assert_clear_error(err: InputError, path: Path, line: int | None = None, column: int | None = None) -> None:
    assert err.path == str(path), (err.path, path)
    assert str(path) in str(err)
    if line is not None:
        assert err.line == line, (str(err), line)
    if column is not None:
        assert err.column == column, (str(err), column)


def read_or_error(path: Path, fmt: str | None = None) -> tuple[TrackTable | None, InputError | None]:
    """The reader's result or its InputError; any other exception propagates (and fails the test)."""
    try:
        return read_tracks(path, fmt=fmt), None
    except InputError as exc:
        return None, exc


def write_bytes(path: Path, data: bytes, gz: bool) -> Path:
    if gz:
        path = path.with_name(path.name + ".gz")
        path.write_bytes(gzip.compress(data))
    else:
        path.write_bytes(data)
    return path


# ==== NGSIM text ======================================================================================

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


def _corrupt_tokens(kind: str, tokens: list[list[str]], rng: np.random.Generator):
    """Apply ``kind`` to the token lines in place; returns (line, column, new value) of the change."""
    k = int(rng.integers(len(tokens)))
    j = int(rng.integers(len(NGSIM_COLUMNS)))
    if kind == "drop_tail":
        m = int(rng.integers(1, len(NGSIM_COLUMNS)))
        del tokens[k][-m:]
        return k, None, None
    if kind == "extra_field":
        tokens[k].insert(int(rng.integers(len(tokens[k]) + 1)), "1.5")
        return k, None, None
    if kind == "missing_field":
        del tokens[k][j]
        return k, None, None
    if kind == "text":
        tokens[k][j] = str(rng.choice(["abc", "1.2.3", "--5", "x12", "12ft", "N/A", "1,5"]))
        return k, j, None
    if kind == "nonfinite":
        tokens[k][j] = str(rng.choice(["nan", "NaN", "inf", "-inf", "Infinity"]))
        return k, j, float(tokens[k][j])
    if kind == "negative":
        tokens[k][j] = str(-abs(float(tokens[k][j])) - 1)
        return k, j, float(tokens[k][j])
    if kind == "huge":
        tokens[k][j] = str(rng.choice(["1e300", "-1e300", "1e19", "9223372036854775808", "1e400", "3e38"]))
        return k, j, float(tokens[k][j])
    raise AssertionError(kind)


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
        k, _, _ = _corrupt_tokens(kind, tokens, rng)
        data = join_lines(tokens, " ", "\n", padded)
        err_at = (k + 1, None)
    elif kind in ("text", "nonfinite", "negative", "huge"):
        k, j, value = _corrupt_tokens(kind, tokens, rng)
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
    if expect is not None and err_at is None:
        assert err is None, f"{kind}: unexpected error {err}"
        check_table(table, expect)
        check_clean_is_sane(table)
        CASES["ngsim_text read faithfully"] += 1
    elif err_at is not None and expect is None:
        assert table is None and err is not None, f"{kind}: a corrupt file was read without an error"
        assert_clear_error(err, path, *err_at)
        CASES["ngsim_text clear error"] += 1
    else:  # pragma: no cover
        raise AssertionError("bad test case")


# ==== NGSIM CSV =======================================================================================

CSV_EXTRA = ("O_Zone", "D_Zone", "Int_ID", "Section_ID", "Direction", "Movement", "Location")
CSV_NUMERIC_USED = ("Vehicle_ID", "Frame_ID", "Global_Time", "Local_X", "Local_Y", "v_Length", "v_Width",
                    "v_Class", "v_Vel", "v_Acc", "Lane_ID")


def csv_text(cols: dict[str, np.ndarray], names: list[str], location: str, eol: str = "\n") -> list[list[str]]:
    rows = text_lines(cols)
    return [r + ["", "", "", "", "2", "", location] for r in rows]


def csv_bytes(header: list[str], rows: list[list[str]], eol: str) -> bytes:
    return (eol.join([",".join(header)] + [",".join(r) for r in rows]) + eol).encode()


def _case(name: str, rng: np.random.Generator) -> str:
    return str(rng.choice([name, name.upper(), name.lower(), name.swapcase()]))


@settings(max_examples=80, **SETTINGS)
@given(seed=st.integers(0, 2**31), n_veh=st.integers(1, 5), max_frames=st.integers(1, 20),
       eol=st.sampled_from(["\n", "\r\n"]), gz=st.booleans(), case=st.booleans())
def test_ngsim_csv_round_trip(tmp_path_factory, seed, n_veh, max_frames, eol, gz, case):
    CASES["ngsim_csv valid"] += 1
    rng = np.random.default_rng(seed)
    cols = ngsim_rows(seed, n_veh, max_frames)
    header = list(NGSIM_COLUMNS + CSV_EXTRA)
    if case:  # header names in any case (SPEC §2)
        header = [_case(h, rng) for h in header]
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
            _, _, value = _corrupt_tokens(kind, [rows[k]], np.random.default_rng([seed, 1]))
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
        header = [_case(h, rng) for h in header]
        data = csv_bytes(header, rows, eol)
        expect = {c: v.copy() for c, v in cols.items()}
    else:
        raise AssertionError(kind)
    path = write_bytes(tmp_path_factory.mktemp("badcsv") / "ngsim.csv", data, gz)
    read_or_error(path)  # format detection on a corrupt file: a table or an InputError only
    table, err = read_or_error(path, fmt="ngsim_csv")
    if err_at is not None:
        assert table is None and err is not None, f"{kind}: a corrupt file was read without an error"
        assert_clear_error(err, path, *err_at)
        CASES["ngsim_csv clear error"] += 1
        return
    assert err is None, f"{kind}: unexpected error {err}"
    if isinstance(expect, dict):
        check_table(table, expect)
    else:
        check_table(table, cols)
    check_clean_is_sane(table)
    CASES["ngsim_csv read faithfully"] += 1


# ==== Deo .mat ========================================================================================

def deo_arrays(seed: int, n_veh: int, max_frames: int, toolbox: bool):
    """(traj, tracks, truth) of one dataset id (1 = us101 0750): tracks in feet, traj from frame 31."""
    rng = np.random.default_rng(seed)
    ids = np.sort(rng.choice(np.arange(1, 40), n_veh, replace=False))
    tracks = np.empty((1, int(ids.max())), dtype=object)
    tracks.fill(np.zeros((0, 0)))
    rows, truth = [], []
    for v in ids:
        n = int(rng.integers(1, max_frames + 1))
        f = np.arange(1, n + 1, dtype=float) + float(rng.integers(0, 50))
        x = np.round(np.full(n, 12.0 * rng.integers(1, 6) - 6) + rng.uniform(-1, 1, n), 3)
        y = np.round(rng.uniform(0, 1500) + np.cumsum(rng.uniform(0, 8, n)), 3)
        vel = np.round(rng.uniform(0, 70, n), 3)
        tracks[0, v - 1] = np.vstack([f, x, y] + ([vel] if toolbox else []))
        truth.append((np.full(n, v), f, x, y))
        lane = rng.integers(1, 6)
        for i in range(min(n, 5)):
            head = [1, v, f[i], x[i], y[i], lane] + ([0.5, vel[i]] if toolbox else [])
            rows.append(head + [1, 1] + [0] * 39)
    traj = np.array(rows, dtype=float).reshape(-1, 49 if toolbox else 47)
    t = [np.concatenate(c) for c in zip(*truth)]
    return traj, tracks, {"vehicle": t[0], "frame": t[1], "x": t[2], "y": t[3]}


def check_deo(table: TrackTable, truth: dict[str, np.ndarray]) -> None:
    order = np.lexsort((truth["frame"], truth["vehicle"]))
    assert len(table) == len(order)
    np.testing.assert_array_equal(table.vehicle, truth["vehicle"][order])
    np.testing.assert_array_equal(table.frame, truth["frame"][order])
    np.testing.assert_allclose(table.x, truth["x"][order] * FT, rtol=1e-12)
    np.testing.assert_allclose(table.y, truth["y"][order] * FT, rtol=1e-12)


def mat_bytes(d: dict) -> bytes:
    buf = io.BytesIO()
    scipy.io.savemat(buf, d)
    return buf.getvalue()


@settings(max_examples=50, **SETTINGS)
@given(seed=st.integers(0, 2**31), n_veh=st.integers(1, 5), max_frames=st.integers(1, 40),
       toolbox=st.booleans(), gz=st.booleans())
def test_deo_mat_round_trip(tmp_path_factory, seed, n_veh, max_frames, toolbox, gz):
    CASES["deo_mat valid"] += 1
    traj, tracks, truth = deo_arrays(seed, n_veh, max_frames, toolbox)
    path = write_bytes(tmp_path_factory.mktemp("mat") / "TestSet.mat", mat_bytes({"traj": traj, "tracks": tracks}),
                       gz)
    table = read_tracks(path)
    check_deo(table, truth)
    assert table.recordings[0].name == "us101-0750-0805"
    check_clean_is_sane(table)


DEO_CORRUPTIONS = ["nonfinite_track", "huge_track", "nonfinite_id", "bad_columns", "truncated", "empty", "garbage",
                   "unsorted_track", "duplicate_traj", "one_row", "wrong_shape_cell", "no_traj"]


@settings(max_examples=250, **SETTINGS)
@given(seed=st.integers(0, 2**31), kind=st.sampled_from(DEO_CORRUPTIONS), gz=st.booleans())
def test_deo_mat_corruptions(tmp_path_factory, seed, kind, gz):
    CASES[f"deo_mat {kind}"] += 1
    rng = np.random.default_rng(seed)
    traj, tracks, truth = deo_arrays(seed, int(rng.integers(1, 4)), int(rng.integers(2, 20)), False)
    cells = [(0, i) for i in range(tracks.shape[1]) if tracks[0, i].size]
    c = cells[int(rng.integers(len(cells)))]
    expect, error = None, False
    if kind in ("nonfinite_track", "huge_track"):
        a = tracks[c].copy()
        i = int(rng.integers(a.shape[1]))
        r = int(rng.integers(1, 3))  # x or y
        a[r, i] = rng.choice([np.nan, np.inf, -np.inf]) if kind == "nonfinite_track" else rng.choice([1e300, -1e300])
        tracks[c] = a
        expect = "sane"
    elif kind == "nonfinite_id":
        if len(traj) == 0:
            pytest.skip("no traj rows")
        traj[int(rng.integers(len(traj))), int(rng.integers(3))] = np.nan
        error = True
    elif kind == "bad_columns":
        traj = np.hstack([traj, np.zeros((len(traj), 1))]) if len(traj) else np.zeros((1, 30))
        error = True
    elif kind == "unsorted_track":
        a = tracks[c]
        tracks[c] = a[:, rng.permutation(a.shape[1])]
        expect = truth
    elif kind == "duplicate_traj":
        traj = np.vstack([traj, traj[:1]])
        expect = truth
    elif kind == "one_row":
        for cc in cells:
            tracks[cc] = tracks[cc][:, :1]
        keep = np.zeros(len(truth["vehicle"]), bool)
        keep[np.unique(truth["vehicle"], return_index=True)[1]] = True
        expect = {k: v[keep] for k, v in truth.items()}
        traj = traj[np.isin(traj[:, 2], expect["frame"])] if len(traj) else traj
    elif kind == "wrong_shape_cell":
        tracks[c] = np.zeros((5, 3))
        error = True
    elif kind == "no_traj":
        error = True
    data = mat_bytes({"tracks": tracks} if kind == "no_traj" else {"traj": traj, "tracks": tracks})
    if kind == "truncated":
        data = data[: int(rng.integers(130, len(data) - 1))]
        expect = "any"
    elif kind == "empty":
        data = b""
        error = True
    elif kind == "garbage":
        data = data[:128] + bytes(rng.integers(0, 256, 300).astype(np.uint8))
        expect = "any"
    path = write_bytes(tmp_path_factory.mktemp("badmat") / "TestSet.mat", data, gz)
    read_or_error(path)  # format detection on a corrupt file: a table or an InputError only
    table, err = read_or_error(path, fmt="deo_mat")
    if error:
        assert err is not None and table is None, kind
        assert_clear_error(err, path)
        CASES["deo_mat clear error"] += 1
        return
    if err is not None:
        assert expect == "any", f"{kind}: unexpected error {err}"
        assert_clear_error(err, path)
        CASES["deo_mat clear error"] += 1
        return
    if isinstance(expect, dict):
        check_deo(table, expect)
    check_clean_is_sane(table)
    CASES["deo_mat read faithfully"] += 1


# ==== highD ===========================================================================================

from test_highd import CENTRE, RATE, vehicle, write_recording  # noqa: E402

from trajpool.data.readers import highd  # noqa: E402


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
        body[k][j] = str(rng.choice(["nan", "inf", "-inf"])) if kind == "nonfinite" else str(rng.choice(["1e300", "-1e300"]))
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
        header = [_case(h, rng) for h in header]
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
    if err_at is not None:
        assert table is None and err is not None, f"{kind}: a corrupt file was read without an error"
        assert_clear_error(err, path, *err_at)
        CASES["highd clear error"] += 1
        return
    if err is not None:
        assert expect == "any", f"{kind}: unexpected error {err}"
        assert_clear_error(err, path)
        CASES["highd clear error"] += 1
        return
    if expect == "good":
        for c in ("vehicle", "frame", "x", "y", "speed", "lane"):
            np.testing.assert_allclose(getattr(table, c), getattr(good, c), rtol=1e-9, err_msg=c)
    check_clean_is_sane(table)
    CASES["highd read faithfully"] += 1
