"""Deo-format .mat files: both layouts, lanes and speeds filled, Train/Val/Test merged, round trip."""

import io

import numpy as np
import pytest
import scipy.io
from hypothesis import given, settings
from hypothesis import strategies as st

from reader_cases import CASES, SETTINGS, case_report, check_clean_is_sane, failed_clearly, read_or_error, write_bytes
from trajpool.constants import FT
from trajpool.data.readers import read_tracks
from trajpool.data.tracks import RecordingInfo, TrackTable, lane_roles_for
from trajpool.data.writers import write_deo_mat
from trajpool.errors import InputError


def _deo_file(path, layout, ds_id, vehicles, grid_nbr=None):
    """Vehicles moving at 40 ft/s (y = 4 ft/frame) for frames 1..40, samples from frame 31 on.

    traj rows exist only for frames ≥ 31 (as in Deo's files) and put vehicle v in lane v.
    """
    n_veh = max(vehicles)
    tracks = np.empty((ds_id, n_veh), dtype=object)
    tracks.fill(np.zeros((0, 0)))
    rows = []
    for v in vehicles:
        f = np.arange(1, 41, dtype=float)
        x = np.full(40, 12.0 * v - 6)
        y = 100.0 * v + 4.0 * f
        cell = [f, x, y] + ([np.full(40, 40.0)] if layout == "toolbox" else [])
        tracks[ds_id - 1, v - 1] = np.vstack(cell)
        for k in range(30, 40):
            head = [ds_id, v, f[k], x[k], y[k], v] + ([1.25, 40.0] if layout == "toolbox" else [])
            grid = np.zeros(39)
            if grid_nbr is not None:
                grid[20] = grid_nbr
            rows.append(head + [1, 1] + list(grid))
    scipy.io.savemat(path, {"traj": np.array(rows, dtype=float), "tracks": tracks})
    return path


@pytest.mark.parametrize("layout, ncols", [("deo", 47), ("toolbox", 49)])
def test_layouts_read_to_si_with_lanes_and_speeds(tmp_path, layout, ncols):
    p = _deo_file(tmp_path / "TestSet.mat", layout, ds_id=4, vehicles=[2, 3])
    assert scipy.io.loadmat(p)["traj"].shape[1] == ncols
    t = read_tracks(p)
    assert len(t) == 80 and len(t.recordings) == 1
    info = t.recordings[0]
    assert info.name == "i80-1600-1615" and info.location == "i80" and info.lane_roles[1] == "hov"
    assert info.extra["layout"] == layout and info.extra["deo_split"] == {"test": [[2, 3]]}
    assert info.extra["defaults"]["length_ft"] == 15.0
    v2 = t.vehicle == 2
    np.testing.assert_allclose(t.x[v2], 18 * FT)
    np.testing.assert_allclose(t.y[v2][:3], (200 + 4 * np.arange(1, 4)) * FT)
    np.testing.assert_allclose(t.speed, 40 * FT, rtol=1e-9)  # column or finite differences
    # the first 30 frames have no traj row: their lane is filled along the track
    assert (t.lane[v2] == 2).all() and (t.lane[t.vehicle == 3] == 3).all()
    np.testing.assert_allclose(t.length, 15 * FT)
    if layout == "toolbox":
        np.testing.assert_allclose(t.accel[v2][30:], 1.25 * FT)


def test_train_val_test_are_one_recording_with_split_ranges(tmp_path):
    _deo_file(tmp_path / "TrainSet.mat", "deo", 1, [1, 2, 3])
    _deo_file(tmp_path / "ValSet.mat", "deo", 1, [4])
    _deo_file(tmp_path / "TestSet.mat", "deo", 1, [5, 6])
    t = read_tracks(tmp_path)  # the folder
    assert len(t.recordings) == 1 and len(t) == 6 * 40
    info = t.recordings[0]
    assert info.name == "us101-0750-0805"
    assert info.extra["deo_split"] == {"train": [[1, 3]], "val": [[4, 4]], "test": [[5, 6]]}


def test_track_without_traj_rows_gets_nearest_lane(tmp_path):
    p = _deo_file(tmp_path / "TrainSet.mat", "deo", 2, [1, 3])
    m = scipy.io.loadmat(p)
    tracks = np.empty((2, 4), dtype=object)
    tracks.fill(np.zeros((0, 0)))
    tracks[1, :3] = m["tracks"][1, :3]
    f = np.arange(1, 11, dtype=float)
    tracks[1, 3] = np.vstack([f, np.full(10, 12.0 * 3 - 5), 50 + 4 * f])  # vehicle 4 near lane 3's centre
    scipy.io.savemat(p, {"traj": m["traj"], "tracks": tracks})
    t = read_tracks(p)
    assert (t.lane[t.vehicle == 4] == 3).all()


def test_bad_files(tmp_path):
    p = tmp_path / "bad.mat"
    scipy.io.savemat(p, {"traj": np.zeros((2, 30))})
    with pytest.raises(InputError, match="47 .*49"):
        read_tracks(p)
    q = tmp_path / "other.mat"
    scipy.io.savemat(q, {"x": np.zeros(3)})
    with pytest.raises(InputError, match="no 'traj'"):
        read_tracks(q)
    h = tmp_path / "v73.mat"
    h.write_bytes(b"MATLAB 7.3 MAT-file, Platform: GLNXA64".ljust(124, b" ") + b"\x00\x02IM" + bytes(384)
                      + b"\x89HDF\r\n\x1a\n")
    try:
        import h5py  # noqa: F401
    except ImportError:
        with pytest.raises(InputError, match="h5py"):
            read_tracks(h)


def _scene(n_veh=20, n_frames=120):
    """Three lanes, vehicle 5 changes lane right at frame 60, vehicle 8 brakes."""
    veh = np.repeat(np.arange(1, n_veh + 1), n_frames)
    fr = np.tile(np.arange(1, n_frames + 1), n_veh)
    lane = ((veh - 1) % 3 + 1).astype(float)
    x = (lane - 0.5) * 12 * FT
    ch = (veh == 5) & (fr >= 60)
    lane[ch] += 1
    x[ch] += 12 * FT
    speed = np.where(veh == 8, np.maximum(12.0 - 0.2 * (fr - 1) / 10 * 10, 2.0), 12.0)
    y = veh * 9.0 + np.cumsum(speed.reshape(n_veh, n_frames), axis=1).ravel() / 10
    accel = np.gradient(speed.reshape(n_veh, n_frames), axis=1).ravel() * 10
    n = len(veh)
    return TrackTable(recording=np.zeros(n), vehicle=veh, frame=fr, x=x, y=y, speed=speed, accel=accel,
                      lane=lane, length=np.full(n, 15 * FT), width=np.full(n, 6 * FT), vclass=np.full(n, 2),
                      recordings=[RecordingInfo("us101-0805-0820", "scene", "us101", lane_roles_for("us101"))])


@pytest.mark.parametrize("layout", ["deo", "toolbox"])
def test_round_trip_write_then_read(tmp_path, layout):
    from trajpool.data.dataset import Dataset

    table = _scene()
    ds = Dataset.from_tracks(table)
    paths = write_deo_mat(ds, tmp_path / "mat", layout=layout)
    assert [p.name for p in paths] == ["TrainSet.mat", "ValSet.mat", "TestSet.mat"]
    train = scipy.io.loadmat(paths[0])
    split = np.asarray(ds.samples["split"])
    assert train["traj"].shape == (int((split == 0).sum()), 47 if layout == "deo" else 49)
    assert set(train["traj"][:, 0]) == {2}  # us101-0805-0820 is Deo's dataset 2
    # labels in Deo's codes
    lat_col = 6 if layout == "deo" else 8
    lat = np.asarray(ds.samples["lat"])[split == 0] + 1
    np.testing.assert_array_equal(train["traj"][:, lat_col], lat)
    # grid ids: every listed neighbour is a real vehicle; the ego is never its own neighbour
    grid = train["traj"][:, -39:]
    assert grid.max() <= 20 and not (grid == train["traj"][:, [1]]).any() and (grid > 0).any()
    back = read_tracks(tmp_path / "mat")
    assert len(back) == len(table) and back.recordings[0].name == "us101-0805-0820"
    np.testing.assert_array_equal(back.frame, table.frame)
    np.testing.assert_allclose(back.x, table.x, atol=1e-4)
    np.testing.assert_allclose(back.y, table.y, atol=1e-4)
    np.testing.assert_array_equal(back.lane, table.lane)
    # deo: central differences of y
    np.testing.assert_allclose(back.speed, table.speed, atol=1e-4 if layout == "toolbox" else 0.21)
    # the per-vehicle split survives: vehicle → split of the dataset == vehicle → ranges read back
    keys = ds.sample_keys()
    ranges = back.recordings[0].extra["deo_split"]
    for v, s in zip(keys["vehicle"], split):
        name = ("train", "val", "test")[s]
        assert any(lo <= v <= hi for lo, hi in ranges[name])


def test_export_mat_command(tmp_path, capsys):
    from trajpool.cli import main
    from trajpool.data.prepare import write_dataset

    table = _scene()
    write_dataset(table, tmp_path / "ds")
    rc = main(["export-mat", str(tmp_path / "ds"), "--out", str(tmp_path / "mat"), "--layout", "toolbox",
               "--no-compress"])
    assert rc == 0
    assert sorted(p.name for p in (tmp_path / "mat").iterdir()) == ["TestSet.mat", "TrainSet.mat", "ValSet.mat"]
    assert scipy.io.loadmat(tmp_path / "mat" / "ValSet.mat")["traj"].shape[1] == 49
    assert main(["export-mat", str(tmp_path / "missing"), "--out", str(tmp_path / "x")]) == 2
    assert "missing" in capsys.readouterr().err


def test_location_override_and_traj_only_files(tmp_path):
    p = _deo_file(tmp_path / "TrainSet.mat", "toolbox", ds_id=1, vehicles=[1, 2])
    t = read_tracks(p, location="i80")
    assert t.recordings[0].location == "i80" and t.recordings[0].lane_roles[7] == "onramp"
    # a file with traj rows only (no tracks cell array): the rows themselves are the tracks
    m = scipy.io.loadmat(p)
    q = tmp_path / "ValSet.mat"
    scipy.io.savemat(q, {"traj": m["traj"]})
    u = read_tracks(q)
    assert len(u) == 20 and (u.lane[u.vehicle == 2] == 2).all()
    np.testing.assert_allclose(u.speed, 40 * FT)
    assert u.recordings[0].extra["deo_split"] == {"val": [[1, 2]]}


# ---- hypothesis: Deo .mat files ----------------------------------------------------------------------------
# Property-based: valid files round-trip, corrupt ones read faithfully or fail with one clear InputError
# (the contract and the shared generators: reader_cases.py).

_report_cases = case_report("deo_mat")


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
    if failed_clearly("deo_mat", kind, table, err, path, (None, None) if error else None, may_fail=expect == "any"):
        return
    if isinstance(expect, dict):
        check_deo(table, expect)
    check_clean_is_sane(table)
    CASES["deo_mat read faithfully"] += 1
