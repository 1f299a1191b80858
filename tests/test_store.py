"""The on-disk dataset: prepare → open round trip, atomic writes, validation, splits, CLI."""

import json

import numpy as np
import pytest

import scenes
from trajpool.cli import main
from trajpool.constants import FT
from trajpool.data import dataset, prepare
from trajpool.data.batch import BatchAssembler, FeatureConfig
from trajpool.data.build import PrepareConfig
from trajpool.data.dataset import Dataset, open_dataset
from trajpool.data.prepare import write_dataset
from trajpool.data.splits import assign_splits
from trajpool.data.tracks import TrackTable
from trajpool.errors import InputError, TrajpoolError

NGSIM_NAME = "trajectories-0750am-0805am.txt"  # a US-101 period: lane roles from the file name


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
    assert ds.meta["format_version"] == dataset.FORMAT_VERSION and ds.meta["config"]["lat_label"] == "paper"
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
    real_finish = prepare._UnitWriter.finish

    def failing_finish(self):  # every array written, then the disk fills up while the headers are
        real_finish(self)
        raise OSError("disk full")

    monkeypatch.setattr(prepare._UnitWriter, "finish", failing_finish)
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
    ds = open_dataset(prepare.prepare([path], tmp_path / "ds"))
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
    from trajpool.data.writers import write_ngsim_text
    write_ngsim_text(path, doubled)
    ds = open_dataset(prepare.prepare([path], tmp_path / "ds"))
    ref = Dataset.from_tracks(scenes.to_table(cols))
    assert ds.num_samples == ref.num_samples  # the duplicate is not doubled, the gap splits the track
    assert ds.summary()["vehicles"] == 9
    assert ds.meta["cleaning"] is not None and ds.meta["inputs"][0]["size"] == path.stat().st_size
    # with max_gap ≥ 30 the 30-frame gap of vehicle 8 is interpolated instead: one track, more samples
    ds2 = open_dataset(prepare.prepare([path], tmp_path / "ds2", config=PrepareConfig(max_gap=30)))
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


def test_heading_from_the_past_displacement_and_held_when_standing(table):
    """The heading at t is the direction of the displacement t−10 → t (frames ≤ t only, docs/reference.md §4)."""
    from trajpool.data.heading import causal_heading
    from trajpool.data.labels import track_index

    idx = track_index(table.recording, table.vehicle, table.frame)
    heading = causal_heading(table.x, table.y, idx)
    sel = np.flatnonzero(table.vehicle == 1)  # 3 → 2: x ramps −12 ft over frames 50…70 (−0.6 ft/frame), 4 ft/frame in y
    fr = table.frame[sel]
    in_ramp = np.clip(fr, 50, 70) - np.clip(fr - 10, 50, 70)  # frames of the window t−10…t inside the ramp
    want = np.arctan2(40.0, -0.6 * in_ramp)  # Δy = 40 ft over any 10 frames (rows ≥ 11: no clipping)
    np.testing.assert_allclose(heading[sel][fr >= 11], want[fr >= 11], atol=1e-5)
    np.testing.assert_allclose(heading[sel][(fr >= 60) & (fr <= 70)], np.arctan2(40, -6), atol=1e-5)
    np.testing.assert_allclose(heading[sel][fr <= 50], np.pi / 2, atol=1e-6)  # the change ahead is not seen
    # a vehicle driving at heading atan2(10, 1) (1.005 m/frame) for 40 frames, standing for 30, then straight
    n = 100
    fr = np.arange(n)
    t = np.minimum(fr, 40) / 10.0
    x = 1.0 * t
    y = 10.0 * t + np.where(fr > 70, (fr - 70) / 10.0 * 10.0, 0.0)
    tab = TrackTable(recording=np.zeros(n), vehicle=np.ones(n), frame=fr, x=x, y=y, speed=np.zeros(n),
                     accel=np.zeros(n), lane=np.ones(n), length=np.ones(n), width=np.ones(n), vclass=np.ones(n))
    h = causal_heading(tab.x, tab.y, track_index(tab.recording, tab.vehicle, tab.frame))
    assert h[0] == np.float32(np.pi / 2)  # the first row has no past: straight along +y, never the next heading
    np.testing.assert_allclose(h[1:50], np.arctan2(10, 1), atol=1e-5)  # moving: t−10…t holds ≥ 1 frame of travel
    np.testing.assert_allclose(h[50:71], np.arctan2(10, 1), atol=1e-5)  # standing: held from the last moving frame
    np.testing.assert_allclose(h[fr >= 71], np.pi / 2, atol=1e-5)  # 1 m in 10 frames (> 0.5 m/s): moving again
    # a vehicle that stands from its first frame on has heading π/2 until it first moves
    still = causal_heading(np.r_[np.zeros(20), -0.1 * np.arange(1, 11)], np.zeros(30),
                           track_index(np.zeros(30), np.ones(30), np.arange(30)))
    # it creeps along −x from frame 20 at 0.1 m/frame: moving once the 10-frame displacement 0.1·(j+1)
    # exceeds 0.5 m/s × 1 s, i.e. from frame 25 on
    assert np.all(still[:25] == np.float32(np.pi / 2))
    np.testing.assert_allclose(still[25:], np.pi, atol=1e-6)


def test_old_configs_load_and_map_the_centred_window():
    cfg = PrepareConfig.from_json({"lat_label": "deo", "heading_half_window": 4, "heading_min_speed": 0.5,
                                   "some_future_key": 1})
    assert cfg.lat_label == "deo" and cfg.heading_window == 8 and cfg.lon_rule == "auto"
    assert PrepareConfig.from_json({"heading_half_window": 5}) == PrepareConfig()  # today's span of 10 frames
    assert PrepareConfig.from_json(None) == PrepareConfig()
    assert PrepareConfig(lon_rule="speed", d_lon=20.0).overrides() == ["lon_rule=speed", "d_lon=20.0"]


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
    ds = open_dataset(prepare.prepare(paths, tmp_path / "ds", config=config))
    table, report = clean(read_tracks(paths))
    ref = Dataset.from_tracks(table, config)
    assert [r.name for r in ds.recordings] == [r.name for r in ref.recordings] and len(ds.recordings) == 3
    for group in dataset.GROUPS:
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


# ---- longitudinal rule, events, versions ------------------------------------------------------------

def test_lon_rule_auto_per_recording_and_recorded_in_meta():
    from trajpool.data import labels as lab

    table = scenes.disagreeing_accel_table()
    ds = Dataset.from_tracks(table)  # auto
    k = ds.sample_keys()
    rows = np.asarray(ds.samples["row"])
    fr, rec = k["frame"], k["recording"]
    lon = np.asarray(ds.labels["lon"])
    # recording 0 (usable accel): the paper's rule, e.g. t = 30: frames 31…80 with 41 at +0.5 → 0.41 m/s²
    assert lon[(rec == 0) & (fr == 30)].tolist() == [lab.LON_SPEEDING]
    np.testing.assert_allclose(ds.samples["lon_accel"][(rec == 0) & (fr == 30)], 0.41, atol=1e-6)
    assert np.all(lon[rec == 0] == lab.LON_SPEEDING)  # t ≥ 30: always more than 40 % of the future at +0.5
    assert np.all(lon[rec == 1] == lab.LON_SLOWING)  # all-zero accel column: the speed rule, −0.5 m/s²
    assert rows.size == 2 * (97 - 30 + 1)  # t = 30 … 97 (3 s of history, 2 frames of future)
    assert ds.meta["lon_rule"] == {"requested": "auto", "used": "mixed",
                                   "recordings": [{"name": "with-accel", "rule": "acceleration"},
                                                  {"name": "no-accel", "rule": "speed"}]}
    assert ds.summary()["lon_rule"] == ds.meta["lon_rule"]
    speed = Dataset.from_tracks(table, PrepareConfig(lon_rule="speed"))
    assert np.all(np.asarray(speed.labels["lon"]) == lab.LON_SLOWING) and speed.lon_rule()["used"] == "speed"
    acc = Dataset.from_tracks(table, PrepareConfig(lon_rule="acceleration"))
    lon_a, rec_a = np.asarray(acc.labels["lon"]), acc.sample_keys()["recording"]
    assert np.all(lon_a[rec_a == 0] == lab.LON_SPEEDING) and np.all(lon_a[rec_a == 1] == lab.LON_CONSTANT)
    assert acc.meta["lon_rule"]["used"] == "acceleration"
    old = Dataset({**ds.meta, "lon_rule": None}, {"tracks": ds.tracks, "track_index": ds.track_index,
                                                  "samples": ds.samples, "neighbours": ds.neighbours,
                                                  "lane_changes": ds.lane_change_events})
    assert old.lon_rule()["used"] == "speed" and old.lon_rule()["requested"] is None  # before lon_rule: speed


def test_events_count_distinct_vehicles_per_split_and_class():
    ds = Dataset.from_tracks(scenes.to_table(scenes.events_scene().columns()))
    assert ds.summary()["events"] == {"train": {"left": 2, "right": 2, "merge": 1},
                                      "val": {"left": 1, "right": 0, "merge": 0},
                                      "test": {"left": 1, "right": 1, "merge": 1}}
    # the sample counts are much larger: one change gives up to 50 samples
    assert ds.summary()["classes"]["left"] > 100
    straight = Dataset.from_tracks(scenes.to_table(scenes.neighbour_scene().columns()))  # no lane change
    assert straight.events() == {s: {"left": 0, "right": 0, "merge": 0} for s in ("train", "val", "test")}


def test_cli_prepare_lon_rule_and_inspect_shows_rule_versions_events(tmp_path, capsys):
    from trajpool.versions import DATA_VERSIONS

    path = scenes.events_scene().write(tmp_path / NGSIM_NAME)
    assert main(["prepare", str(path), "--out", str(tmp_path / "ds"), "lon_rule=speed"]) == 0
    assert "longitudinal labels: speed rule (lon_rule=speed)" in capsys.readouterr().out
    ds = open_dataset(tmp_path / "ds")
    assert ds.config.lon_rule == "speed" and ds.meta["lon_rule"]["used"] == "speed"
    assert ds.meta["versions"] == DATA_VERSIONS and ds.stale_versions() == []
    assert main(["inspect", str(tmp_path / "ds"), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["versions"] == DATA_VERSIONS and obj["stale_versions"] == []
    assert obj["lon_rule"] == {"requested": "speed", "used": "speed",
                               "recordings": [{"name": ds.recordings[0].name, "rule": "speed"}]}
    assert obj["events"]["test"] == {"left": 1, "right": 1, "merge": 1}
    assert main(["inspect", str(tmp_path / "ds")]) == 0
    text = capsys.readouterr().out
    assert "speed rule (lon_rule=speed)" in text and "format 2" in text and "STALE" not in text
    assert "test" in text and "merge 1" in text
    assert main(["prepare", str(path), "--out", str(tmp_path / "auto")]) == 0  # v_Acc all 0 in this scene
    assert "speed rule (lon_rule=auto)" in capsys.readouterr().out
    braking = scenes.maneuver_scene().write(tmp_path / "m" / NGSIM_NAME)  # a recorded v_Acc: the paper's rule
    assert main(["prepare", str(braking), "--out", str(tmp_path / "auto")]) == 0
    assert "acceleration rule (lon_rule=auto)" in capsys.readouterr().out


def test_cli_prepare_strict_refuses_a_negative_speed(tmp_path, capsys):
    from trajpool.data.writers import write_ngsim_text

    cols = scenes.maneuver_scene().columns()
    i = int(np.flatnonzero((cols["Vehicle_ID"] == 4) & (cols["Frame_ID"] == 77))[0])
    cols["v_Vel"][i] = -5.0  # ft/s, as the fuzzer found
    path = tmp_path / NGSIM_NAME
    write_ngsim_text(path, cols)
    assert main(["prepare", str(path), "--out", str(tmp_path / "ds")]) == 0
    capsys.readouterr()
    assert open_dataset(tmp_path / "ds").meta["cleaning"]["dropped"]["negative_speed"] == 1
    assert main(["prepare", str(path), "--out", str(tmp_path / "strict"), "--strict"]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "vehicle 4, frame 77" in err and "speed = -1.524" in err and "[0, 90]" in err
    assert not (tmp_path / "strict").exists()


def _age(ds_path, **older):
    meta = json.loads((ds_path / "meta.json").read_text())
    if older:
        meta["versions"] = {**meta["versions"], **older}
    else:
        del meta["versions"]
    (ds_path / "meta.json").write_text(json.dumps(meta))


def test_stale_dataset_is_refused_with_the_one_command_that_rebuilds_it(tmp_path, monkeypatch, capsys):
    import shlex

    from trajpool.data.dataset import require_current
    from trajpool.versions import DATA_VERSIONS

    other = scenes.maneuver_scene().write(tmp_path / "scene.txt")  # no location in the name
    out = tmp_path / "my data"  # a space: the command must quote it
    assert main(["prepare", str(other), "--out", str(out), "--location", "us101", "--format", "ngsim_text",
                 "lon_rule=speed", "d_lon=20"]) == 0
    fresh = open_dataset(out)
    assert fresh.stale_versions() == [] and require_current(fresh) is None
    assert require_current(Dataset.from_tracks(scenes.to_table(scenes.maneuver_scene().columns()))) is None
    _age(out, heading=1, labels=1)
    stale = open_dataset(out)
    assert stale.stale_versions() == ["heading", "labels"]
    with pytest.raises(TrajpoolError) as err:
        require_current(stale)
    msg = str(err.value)
    assert "heading 1 → 2" in msg and "labels 1 → 2" in msg and str(out) in msg
    assert "\n" not in msg  # the CLI prints errors in one line
    command = msg.split("rebuild it with: ")[1]
    assert command == stale.rebuild_command()
    words = shlex.split(command)
    assert words[:3] == ["trajpool", "prepare", str(other.resolve())]
    assert words[3:] == ["--out", str(out), "--format", "ngsim_text", "--location", "us101",
                         "lon_rule=speed", "d_lon=20.0"]
    del stale
    # the command really rebuilds it, in place, with the same config
    assert main(words[1:]) == 0
    capsys.readouterr()
    again = open_dataset(out)
    assert again.stale_versions() == [] and require_current(again) is None
    assert again.config == fresh.config and again.num_samples == fresh.num_samples
    assert again.summary()["classes"]["merge"] > 0  # --location came back too
    _age(out)  # made before versioning: every version is stale
    assert open_dataset(out).stale_versions() == sorted(DATA_VERSIONS)
    with pytest.raises(TrajpoolError, match="no versions recorded"):
        require_current(open_dataset(out))
    assert main(["inspect", str(out)]) == 0
    assert "STALE" in capsys.readouterr().out


@pytest.mark.parametrize("layout, rule", [("deo", "speed"), ("toolbox", "acceleration")])
def test_auto_lon_rule_of_deo_files_follows_whether_they_carry_v_acc(tmp_path, layout, rule):
    """The Deo layout has no v_Acc (its accel is a difference of speeds): auto takes the speed rule."""
    from trajpool.data.writers import write_deo_mat

    src = Dataset.from_tracks(scenes.to_table(scenes.maneuver_scene().columns()))
    write_deo_mat(src, tmp_path / "mat", layout=layout)
    ds = open_dataset(prepare.prepare([tmp_path / "mat"], tmp_path / "ds"))
    assert ds.recordings[0].extra["accel_recorded"] == (layout == "toolbox")
    assert ds.lon_rule()["used"] == rule and ds.lon_rule()["requested"] == "auto"


def test_test_split_puts_every_sample_in_test_but_its_map_vehicles(table, tmp_path):
    """``split=test``: a dataset only evaluated on (a cross-scene set) has no val sample; given a lane map
    no train sample either, else the vehicles its own lane map is made of (data/splits.py)."""
    from trajpool.data.build import PrepareConfig
    from trajpool.data.dataset import open_dataset
    from trajpool.data.prepare import write_dataset

    ds = open_dataset(write_dataset(table, tmp_path / "ds", PrepareConfig(split="test")))
    assert ds.num_samples > 0 and len(ds.split_indices("val")) == 0 and not ds.meta["leaky"]
    assert len(ds.split_indices("test")) + len(ds.split_indices("train")) == ds.num_samples
    mapped = ds.lane_map.save(tmp_path / "map.npz")
    given = open_dataset(write_dataset(table, tmp_path / "given", PrepareConfig(split="test", lane_map=str(mapped))))
    assert len(given.split_indices("test")) == given.num_samples


# ---- memory map, and the output check before any input is read ----------------------------------------

def test_open_dataset_memory_maps_every_array_read_only(tmp_path):
    """Every array of ``open_dataset`` is a read-only ``np.memmap`` (nothing is read until used)."""
    from train_data import make_dataset

    ds = open_dataset(make_dataset(tmp_path / "ds", per_lane=2, frames=120))
    groups = {"tracks": ds.tracks, "track_index": ds.track_index, "samples": ds.samples,
              "neighbours": ds.neighbours, "lane_changes": ds.lane_change_events}
    n = 0
    for g, arrays in groups.items():
        for name, arr in arrays.items():
            assert isinstance(arr, np.memmap), f"{g}/{name} is loaded, not memory-mapped"
            assert not arr.flags.writeable, f"{g}/{name} is writable"
            n += 1
    assert n >= 20
    with pytest.raises(ValueError):
        ds.tracks["x"][0] = 1.0


def test_prepare_refuses_an_unwritable_or_full_output_before_reading(tmp_path, monkeypatch):
    from trajpool import runtime_checks
    from trajpool.data import readers

    raw = tmp_path / "us101-0750-0805.txt"
    raw.write_bytes(b"1 1 1 0 6 100 0 0 15 6 2 40 0 1 0 0 0 0\n" * 10)
    assert runtime_checks.estimated_dataset_bytes([raw]) == 2 * raw.stat().st_size

    def never(*a, **k):
        raise AssertionError("the input was read before the output check")

    monkeypatch.setattr(readers, "read_tracks", never)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(TrajpoolError, match="not a folder"):
        prepare.prepare([raw], blocker / "ds")
    monkeypatch.setattr(runtime_checks, "free_bytes", lambda path: 2**20)
    with pytest.raises(TrajpoolError, match="MiB free"):
        prepare.prepare([raw], tmp_path / "ds")
