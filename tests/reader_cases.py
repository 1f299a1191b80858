"""Shared by the property-based reader tests (test_readers_ngsim_text, test_readers_ngsim_csv,
test_readers_deo_mat, test_highd): hypothesis draws small valid files (random vehicles, frames and
values) and random corruptions of them. The contract:

- a valid file (any line endings, gzip or not, rows in any order) reads back to the same values in
  SI (feet × 0.3048) — ``read_tracks`` sorts, so row order never matters;
- a corrupt file either reads to exactly what it says (the reader is faithful; ``clean`` then drops
  the impossible rows, leaving only finite, plausible values) or raises ONE ``InputError`` that names
  the file, and the line and column of the corruption where the file has lines. Any other exception
  type fails the test (it propagates).

Counts of the cases tried are kept in ``CASES``; each module prints its reader's at its end (``-s``),
through the fixture ``case_report(reader)`` makes.
"""

from __future__ import annotations

import gzip
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck

from trajpool.constants import FT
from trajpool.data.cleaning import VALID_RANGES, clean
from trajpool.data.readers import read_tracks
from trajpool.data.readers.ngsim_text import NGSIM_COLUMNS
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


def failed_clearly(reader: str, kind: str, table: TrackTable | None, err: InputError | None, path: Path,
                   err_at: tuple[int | None, int | None] | None = None, may_fail: bool = False) -> bool:
    """Whether a read of a corrupt file failed, as it may: with ``err_at`` (line, column; either may be
    None) it must have failed with an error naming the file and that line and column; without, an error
    is allowed only where ``may_fail`` (a corruption that may leave the file valid or not) and must name
    the file. Counts the clear errors in ``CASES``; False: the file was read (check the table)."""
    if err_at is not None:
        assert table is None and err is not None, f"{kind}: a corrupt file was read without an error"
        assert_clear_error(err, path, *err_at)
    elif err is not None:
        assert may_fail, f"{kind}: unexpected error {err}"
        assert_clear_error(err, path)
    else:
        return False
    CASES[f"{reader} clear error"] += 1
    return True


def corrupt_tokens(kind: str, tokens: list[list[str]], rng: np.random.Generator):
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


def any_case(name: str, rng: np.random.Generator) -> str:
    return str(rng.choice([name, name.upper(), name.lower(), name.swapcase()]))


def case_report(reader: str):
    """A module-scoped autouse fixture (assign it to a module name) that prints, after the module, how
    many cases of ``reader`` (a ``CASES`` key prefix: ngsim_text, ngsim_csv, deo_mat, highd) were tried."""

    @pytest.fixture(scope="module", autouse=True, name=f"_report_{reader}_cases")
    def report():
        yield
        mine = {k: v for k, v in CASES.items() if k.split()[0] == reader}
        total = sum(v for k, v in mine.items() if not k.endswith(("read faithfully", "clear error")))
        print(f"\n[reader cases] {total} cases tried: " + ", ".join(f"{k} {v}" for k, v in sorted(mine.items())))

    return report
