"""The on-disk dataset: prepare → open round trip, atomic writes, validation, splits, CLI."""

import json

import numpy as np
import pytest

import scenes
from trajpool.cli import main
from trajpool.constants import FT
from trajpool.data import store
from trajpool.data.batch import BatchAssembler, FeatureConfig
from trajpool.data.splits import assign_splits
from trajpool.data.store import Dataset, PrepareConfig, open_dataset, write_dataset
from trajpool.data.tracks import TrackTable
from trajpool.errors import InputError, TrajpoolError

NGSIM_NAME = "trajectories-0750am-0805am.txt"  # a US-101 period: lane roles from the file name


@pytest.fixture(scope="module")
def table():
    return scenes.to_table(scenes.maneuver_scene().columns())


@pytest.fixture()
def written(tmp_path, table):
    return write_dataset(table, tmp_path / "ds", PrepareConfig())


def test_samples_need_3s_history_and_a_future_point(table):
    ds = Dataset.from_tracks(table)
    k = ds.sample_keys()
    # 150-frame tracks: t = 31 … 148 (t+2 must exist); vehicle 8: 1…60 → 31…58, 91…180 → 121…178
    assert ds.num_samples == 7 * 118 + 28 + 58
    v8 = np.sort(k["frame"][k["vehicle"] == 8])
    assert v8[0] == 31 and v8[27] == 58 and v8[28] == 121 and v8[-1] == 178
    assert ds.samples["fut_frames"].max() == 50 and ds.samples["fut_frames"].min() == 2


def test_write_open_round_trip(written, table):
    ds = open_dataset(written)
    mem = Dataset.from_tracks(table)
    assert isinstance(ds.samples["row"], np.memmap) and isinstance(ds.tracks["x"], np.memmap)
    assert ds.num_samples == mem.num_samples
    for key in ("lat", "lon", "cls", "split"):
        np.testing.assert_array_equal(ds.labels[key], mem.labels[key])
    np.testing.assert_array_equal(ds.tracks["y"], table.y)
    assert ds.meta["format_version"] == store.FORMAT_VERSION and ds.meta["config"]["lat_label"] == "paper"
    assert ds.meta["counts"] == ds.summary()
    assert ds.recordings[0].lane_roles[7] == "onramp"
    s = ds.summary()
    assert s["rows"] == len(table) and s["vehicles"] == 9 and s["recordings"] == 1
    assert s["lane_changes"] == {"left": 3, "right": 1}
    assert sum(s["samples"].values()) == sum(s["classes"].values()) == sum(s["lon"].values()) == ds.num_samples
    assert s["classes"]["merge"] == 118 - 49  # vehicle 3: t = 31 … 99 (changes at 60 and 100)
    with pytest.raises(ValueError):
        ds.samples["row"][0] = 1  # read-only memory map


def test_failed_write_keeps_the_old_dataset(written, table, monkeypatch):
    before = sorted(p.name for p in written.parent.iterdir())
    real_finish = store._UnitWriter.finish

    def failing_finish(self):  # every array written, then the disk fills up while the headers are
        real_finish(self)
        raise OSError("disk full")

    monkeypatch.setattr(store._UnitWriter, "finish", failing_finish)
    with pytest.raises(OSError, match="disk full"):
        write_dataset(table, written, PrepareConfig(lat_label="deo"))
    monkeypatch.undo()
    assert sorted(p.name for p in written.parent.iterdir()) == before  # no temporary folder left
    assert open_dataset(written).meta["config"]["lat_label"] == "paper"


def test_refuses_to_replace_a_folder_that_is_not_a_dataset(tmp_path, table):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    with pytest.raises(InputError, match="not a trajpool dataset"):
        write_dataset(table, tmp_path / "mine")
    assert (tmp_path / "mine" / "notes.txt").exists()


def test_open_dataset_errors(tmp_path, written):
    with pytest.raises(InputError, match="not a folder"):
        open_dataset(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no meta.json"):
        open_dataset(tmp_path / "empty")
    meta = json.loads((written / "meta.json").read_text())
    (written / "meta.json").write_text(json.dumps({**meta, "format_version": 99}))
    with pytest.raises(InputError, match="version 99"):
        open_dataset(written)
    (written / "meta.json").write_text(json.dumps(meta))
    (written / "samples" / "lat.npy").unlink()
    with pytest.raises(InputError, match="missing array"):
        open_dataset(written)
    (written / "meta.json").write_text("{not json")
    with pytest.raises(InputError, match="line 1"):
        open_dataset(written)


def test_split_indices_and_stride(table):
    ds = Dataset.from_tracks(table)
    parts = [ds.split_indices(s) for s in ("train", "val", "test")]
    assert sum(len(p) for p in parts) == ds.num_samples
    assert len(np.unique(np.concatenate(parts))) == ds.num_samples
    frames = ds.sample_keys(ds.split_indices("train", stride=4))["frame"]
    assert len(frames) and np.all(frames % 4 == 0)
    with pytest.raises(ValueError, match="unknown split"):
        ds.split_indices("dev")


def test_deo_vehicle_split_thresholds():
    veh = np.arange(1, 11)  # max id 10: train ≤ round(7) = 7, val ≤ round(8) = 8, test 9, 10
    codes, leaky = assign_splits(np.zeros(10), veh, "vehicle")
    assert codes.tolist() == [0] * 7 + [1] + [2, 2] and not leaky
    codes, _ = assign_splits(np.zeros(3), np.array([3, 4, 5]), "vehicle", max_vehicle_id=np.array([5]))
    assert codes.tolist() == [0, 0, 2]  # ul1 = round(3.5) = 4 (half up), ul2 = round(4.0) = 4: val is empty


@pytest.mark.parametrize("method", ["vehicle", "random_vehicle"])
def test_vehicle_splits_are_disjoint(method):
    rng = np.random.default_rng(0)
    rec = rng.integers(0, 2, 5000)
    veh = rng.integers(1, 300, 5000)
    codes, leaky = assign_splits(rec, veh, method, seed=1)
    assert not leaky
    key = rec * 1000 + veh
    for a in range(3):
        for b in range(a + 1, 3):
            assert not set(key[codes == a]) & set(key[codes == b])
    if method == "random_vehicle":
        n = len(np.unique(key))
        assert abs((np.unique(key[codes == 0]).size / n) - 0.72) < 0.01
        again, _ = assign_splits(rec, veh, method, seed=1)
        other, _ = assign_splits(rec, veh, method, seed=2)
        assert np.array_equal(codes, again) and not np.array_equal(codes, other)


def test_random_sample_split_is_flagged_leaky(table):
    ds = Dataset.from_tracks(table, PrepareConfig(split="random_sample", split_seed=3))
    assert ds.meta["leaky"] and ds.summary()["leaky"]
    frac = np.bincount(ds.labels["split"], minlength=3) / ds.num_samples
    np.testing.assert_allclose(frac, [0.72, 0.10, 0.18], atol=0.01)


def test_from_tracks_with_pairs_needs_history_not_future(table):
    last = int(table.frame[table.vehicle == 1].max())
    ds = Dataset.from_tracks(table, samples=np.array([[1, last], [2, 40]]))
    assert ds.num_samples == 2 and ds.samples["fut_frames"].tolist() == [0, 50]
    b = BatchAssembler(ds, FeatureConfig("polar", "distance"))([0, 1])
    assert not b.fut_mask[0].any() and b.fut_mask[1].all()
    with pytest.raises(TrajpoolError, match="less than 3 s"):
        Dataset.from_tracks(table, samples=np.array([[1, 20]]))
    with pytest.raises(TrajpoolError, match="not in the track table"):
        Dataset.from_tracks(table, samples=np.array([[99, 50]]))
    hist = Dataset.from_tracks(table, samples="history")
    assert hist.num_samples == Dataset.from_tracks(table).num_samples + 9 * 2  # + last 2 rows of each track


def test_round_trip_ngsim_text_prepare_batch_feet(tmp_path):
    """NGSIM text → prepare (real reader + cleaning) → batch → positions back in feet."""
    builder = scenes.neighbour_scene()
    path = builder.write(tmp_path / NGSIM_NAME)
    cols = builder.columns()
    ds = open_dataset(store.prepare([path], tmp_path / "ds"))
    assert ds.recordings[0].location == "us101"
    k = ds.sample_keys()
    idx = np.flatnonzero(k["vehicle"] == 10)
    b = BatchAssembler(ds, FeatureConfig("cartesian", "grid"))(idx)
    rows = ds.samples["row"][idx]
    ox, oy = ds.tracks["x"][rows], ds.tracks["y"][rows]
    ego = cols["Vehicle_ID"] == 10
    by_frame = {int(f): (x, y) for f, x, y in zip(cols["Frame_ID"][ego], cols["Local_X"][ego], cols["Local_Y"][ego])}
    for i, t in enumerate(k["frame"][idx]):
        want = np.array([by_frame[int(t) + j] for j in range(-30, 1, 2)])
        got = (b.hist_xy[i].numpy() + [ox[i], oy[i]]) / FT
        np.testing.assert_allclose(got, want, atol=2e-3)
        valid = b.fut_mask[i].numpy()
        want_f = np.array([by_frame.get(int(t) + j, (0, 0)) for j in range(2, 51, 2)])[valid]
        np.testing.assert_allclose((b.fut_xy[i].numpy()[valid] + [ox[i], oy[i]]) / FT, want_f, atol=2e-3)


def test_prepare_with_duplicate_row_and_gap(tmp_path):
    cols = scenes.maneuver_scene().columns()
    doubled = scenes.with_duplicate(cols, 4)
    assert len(doubled["Vehicle_ID"]) == len(cols["Vehicle_ID"]) + 1
    path = tmp_path / NGSIM_NAME
    from trajpool.data.readers.ngsim_text import write_ngsim_text
    write_ngsim_text(path, doubled)
    ds = open_dataset(store.prepare([path], tmp_path / "ds"))
    ref = Dataset.from_tracks(scenes.to_table(cols))
    assert ds.num_samples == ref.num_samples  # the duplicate is not doubled, the gap splits the track
    assert ds.summary()["vehicles"] == 9
    assert ds.meta["cleaning"] is not None and ds.meta["inputs"][0]["size"] == path.stat().st_size
    # with max_gap ≥ 30 the 30-frame gap of vehicle 8 is interpolated instead: one track, more samples
    ds2 = open_dataset(store.prepare([path], tmp_path / "ds2", config=PrepareConfig(max_gap=30)))
    assert ds2.summary()["vehicles"] == 8 and ds2.num_samples == ds.num_samples + 62


def test_cli_prepare_and_inspect_json(tmp_path, capsys):
    path = scenes.maneuver_scene().write(tmp_path / NGSIM_NAME)
    rc = main(["prepare", str(path), "--out", str(tmp_path / "ds"), "lat_label=deo", "split=random_vehicle"])
    assert rc == 0
    assert "samples" in capsys.readouterr().out
    assert open_dataset(tmp_path / "ds").config.lat_label == "deo"
    assert main(["inspect", str(tmp_path / "ds"), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    for key in ("recordings", "vehicles", "rows", "samples", "classes", "lon", "lane_changes"):
        assert key in obj
    assert set(obj["samples"]) == {"train", "val", "test"}
    assert set(obj["classes"]) == {"keep", "merge", "left", "right"}
    assert set(obj["lon"]) == {"constant", "speeding", "slowing"}
    assert obj["lane_changes"] == {"left": 3, "right": 1}
    assert main(["inspect", str(tmp_path / "ds")]) == 0
    assert "merge" in capsys.readouterr().out
    assert main(["inspect", str(tmp_path / "nothing")]) == 2
    assert "error" in capsys.readouterr().err
    assert main(["prepare", str(path), "--out", str(tmp_path / "x"), "nonsense=1"]) == 2
    assert "unknown config key" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    toml = tmp_path / "prep.toml"
    toml.write_text('split = "random_sample"\nsplit_seed = 5\n')
    other = scenes.maneuver_scene().write(tmp_path / "scene.txt")  # no location in the name
    assert main(["prepare", str(other), "d_lon=20", "--out", str(tmp_path / "ds3"), "--config", str(toml),
                 "--location", "us101", "--format", "ngsim_text"]) == 0
    ds3 = open_dataset(tmp_path / "ds3")
    assert ds3.config.split == "random_sample" and ds3.config.split_seed == 5 and ds3.config.d_lon == 20.0
    assert ds3.meta["leaky"] and ds3.summary()["classes"]["merge"] > 0  # lane roles from --location


def test_heading_from_smoothed_displacement_and_held_when_standing(table):
    from trajpool.data.labels import track_index
    from trajpool.data.store import smoothed_heading

    idx = track_index(table.recording, table.vehicle, table.frame)
    heading = smoothed_heading(table.x, table.y, idx)
    sel = np.flatnonzero(table.vehicle == 1)  # 3 → 2: x ramps −12 ft over frames 50…70 (−6 ft/s) at 40 ft/s
    fr = table.frame[sel]
    np.testing.assert_allclose(heading[sel][(fr >= 55) & (fr <= 65)], np.arctan2(40, -6), atol=1e-5)
    np.testing.assert_allclose(heading[sel][fr <= 40], np.pi / 2, atol=1e-6)
    # a vehicle driving at heading atan2(10, 1) for 40 frames, standing for 30, then driving straight
    n = 100
    fr = np.arange(n)
    t = np.minimum(fr, 40) / 10.0
    x = 1.0 * t
    y = 10.0 * t + np.where(fr > 70, (fr - 70) / 10.0 * 10.0, 0.0)
    tab = TrackTable(recording=np.zeros(n), vehicle=np.ones(n), frame=fr, x=x, y=y, speed=np.zeros(n),
                     accel=np.zeros(n), lane=np.ones(n), length=np.ones(n), width=np.ones(n), vclass=np.ones(n))
    h = smoothed_heading(tab.x, tab.y, track_index(tab.recording, tab.vehicle, tab.frame))
    np.testing.assert_allclose(h[:30], np.arctan2(10, 1), atol=1e-5)
    stand = (fr > 48) & (fr < 62)  # no displacement within ±5 frames
    np.testing.assert_allclose(h[stand], np.arctan2(10, 1), atol=1e-5)  # held from the last moving frame
    np.testing.assert_allclose(h[fr >= 80], np.pi / 2, atol=1e-5)


@pytest.mark.parametrize("split", ["vehicle", "random_sample", "random_vehicle"])
def test_prepare_streams_units_and_equals_the_whole_table(tmp_path, split):
    """Three input files are read, cleaned and written one after another; the dataset equals the one
    built in memory from the three tables concatenated: every array, every index shifted right,
    and a random split drawn over all samples (not per file)."""
    from trajpool.data.cleaning import clean
    from trajpool.data.readers import read_tracks

    paths = [scenes.maneuver_scene().write(tmp_path / "trajectories-0750am-0805am.txt"),
             scenes.neighbour_scene().write(tmp_path / "trajectories-0805am-0820am.txt"),
             scenes.maneuver_scene().write(tmp_path / "trajectories-0400-0415.txt")]
    config = PrepareConfig(split=split, split_seed=3)
    ds = open_dataset(store.prepare(paths, tmp_path / "ds", config=config))
    table, report = clean(read_tracks(paths))
    ref = Dataset.from_tracks(table, config)
    assert [r.name for r in ds.recordings] == [r.name for r in ref.recordings] and len(ds.recordings) == 3
    for group in store.GROUPS:
        ours, theirs = getattr(ds, {"lane_changes": "lane_change_events"}.get(group, group)), \
            getattr(ref, {"lane_changes": "lane_change_events"}.get(group, group))
        assert sorted(ours) == sorted(theirs), group
        for name in theirs:
            a, b = np.asarray(ours[name]), np.asarray(theirs[name])
            if a.dtype.kind == "f":  # running sums start afresh per unit: the last bits may differ
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-9, err_msg=f"{group}/{name}")
            else:
                np.testing.assert_array_equal(a, b, err_msg=f"{group}/{name}")
            assert np.asarray(ours[name]).dtype == np.asarray(theirs[name]).dtype, f"{group}/{name}"
    assert ds.summary() == ref.summary()
    assert ds.meta["cleaning"]["rows_in"] == report.rows_in and ds.meta["cleaning"]["tracks"] == report.tracks
    assert ds.meta["leaky"] == (split == "random_sample")
    # batches assemble across the unit boundaries (neighbour rows point into the right unit)
    batch = BatchAssembler(ds, FeatureConfig("polar_vr", "distance"))(np.arange(ds.num_samples))
    want = BatchAssembler(ref, FeatureConfig("polar_vr", "distance"))(np.arange(ref.num_samples))
    assert torch_equal(batch.nbr_hist, want.nbr_hist) and torch_equal(batch.fut_xy, want.fut_xy)


def torch_equal(a, b) -> bool:
    import torch

    return bool(torch.equal(a, b))
