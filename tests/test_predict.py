"""Prediction for users: Predictor on track tables / DataFrames / dicts, files in and out, the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from trajpool.constants import FT
from trajpool.data.readers import read_tracks
from trajpool.data.tracks import COLUMNS, US101_LANE_ROLES, RecordingInfo, TrackTable
from trajpool.errors import CheckpointError, InputError
from trajpool.models import create_model
from trajpool.models.checkpoint import model_state
from trajpool.predict import NoPrediction, Predictor, as_track_table
from trajpool.train.checkpoint import save_checkpoint

LANE = 3.66
N_FRAMES = 80  # 8 s at 10 Hz


def scene_columns() -> dict[str, np.ndarray]:
    """Six vehicles on three lanes at constant speed along +y (straight, so constant velocity is exact)."""
    frames = np.arange(100, 100 + N_FRAMES)
    cols: dict[str, list] = {c: [] for c in COLUMNS}
    specs = [(1, 2, 0.0, 20.0), (2, 2, 25.0, 18.0), (3, 1, 10.0, 22.0), (4, 3, -15.0, 16.0), (5, 1, -20.0, 21.0),
             (6, 3, 12.0, 15.0)]
    for vid, lane, y0, v in specs:
        start = 0 if vid != 6 else 60  # vehicle 6 appears late: no 3 s history at the last frame
        f = frames[start:]
        t = (f - frames[0]) / 10.0
        n = len(f)
        cols["recording"].append(np.zeros(n, int))
        cols["vehicle"].append(np.full(n, vid))
        cols["frame"].append(f)
        cols["x"].append(np.full(n, (lane - 0.5) * LANE))
        cols["y"].append(50.0 + y0 + v * t)
        cols["speed"].append(np.full(n, v))
        cols["accel"].append(np.zeros(n))
        cols["lane"].append(np.full(n, lane))
        cols["length"].append(np.full(n, 4.5))
        cols["width"].append(np.full(n, 1.8))
        cols["vclass"].append(np.full(n, 2))
    return {k: np.concatenate(v) for k, v in cols.items()}


def scene_table() -> TrackTable:
    rec = RecordingInfo(name="toy", source="<test>", location="us101", lane_roles=dict(US101_LANE_ROLES))
    return TrackTable.from_columns(scene_columns(), [rec]).sort()


def write_checkpoint(path, name: str, maneuvers: bool = True, features: dict | None = None, seed: int = 0):
    torch.manual_seed(seed)
    model = create_model(name, maneuvers=maneuvers) if name != "cv" else create_model(name)
    if getattr(model, "trainable", True):
        model.set_normalization(torch.zeros(model.input_dim), torch.full((model.input_dim,), 10.0))
    fc = {"representation": model.representation, "neighbourhood": model.neighbourhood,
          "d_lat": 5.49, "d_lon": 27.432}
    fc.update(features or {})
    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, {"model": model_state(model), "feature_config": fc})
    return model


def test_constant_velocity_predictions_are_exact_in_absolute_metres(tmp_path):
    write_checkpoint(tmp_path / "cv" / "best.pt", "cv")
    pred = Predictor.from_checkpoint(tmp_path / "cv").predict(scene_table())  # run folder → best.pt
    last = 100 + N_FRAMES - 1
    assert sorted(pred.vehicle.tolist()) == [1, 2, 3, 4, 5] and set(pred.frame.tolist()) == {last}  # not 6
    assert pred.probs.shape == (5, 1) and np.allclose(pred.probs, 1.0)
    speeds = {1: 20.0, 2: 18.0, 3: 22.0, 4: 16.0, 5: 21.0}
    table = scene_table()
    for i, vid in enumerate(pred.vehicle):
        row = np.flatnonzero((table.vehicle == vid) & (table.frame == last))[0]
        assert pred.origin[i] == pytest.approx([table.x[row], table.y[row]])
        steps = 0.2 * np.arange(1, 26)
        expected = np.stack((np.full(25, table.x[row]), table.y[row] + speeds[int(vid)] * steps), axis=1)
        assert pred.mean[i, 0] == pytest.approx(expected, abs=1e-3)  # absolute, recording frame
        assert pred.mean_rel[i, 0, :, 1] == pytest.approx(speeds[int(vid)] * steps, abs=1e-3)
    assert np.all(np.linalg.eigvalsh(pred.cov[:, 0]) > 0)


@pytest.mark.parametrize("name", ["csp", "polar_vr"])
def test_batched_call_equals_one_vehicle_at_a_time(tmp_path, name):
    write_checkpoint(tmp_path / f"{name}.pt", name)
    predictor = Predictor.from_checkpoint(tmp_path / f"{name}.pt")
    table = scene_table()
    allp = predictor.predict(table, at=[150, 170])
    assert len(allp) == 10 and allp.probs.shape == (10, 9) and allp.mean.shape == (10, 9, 25, 2)
    assert allp.cov.shape == (10, 9, 25, 2, 2)
    assert np.allclose(allp.probs.sum(1), 1.0)
    for i in (0, 3, 7):
        one = predictor.predict(table, at=int(allp.frame[i]), vehicles=[int(allp.vehicle[i])])
        assert len(one) == 1
        assert np.allclose(one.mean[0], allp.mean[i], atol=1e-4)
        assert np.allclose(one.probs[0], allp.probs[i], atol=1e-5)



@pytest.mark.parametrize("name", ["csp", "polar_vr"])
def test_bf16_prediction_is_close_to_float32(tmp_path, name):
    write_checkpoint(tmp_path / f"{name}.pt", name)
    table = scene_table()
    fp32 = Predictor.from_checkpoint(tmp_path / f"{name}.pt").predict(table, at=[150, 170])
    bf16 = Predictor.from_checkpoint(tmp_path / f"{name}.pt", bf16=True).predict(table, at=[150, 170])
    assert bf16.mean.dtype == np.float64 and bf16.mean.shape == fp32.mean.shape
    assert not np.array_equal(bf16.mean, fp32.mean)  # autocast really ran in bfloat16
    assert np.abs(bf16.mean - fp32.mean).max() < 0.25  # metres
    assert np.abs(bf16.probs - fp32.probs).max() < 0.05
    assert np.all(np.linalg.eigvalsh(bf16.cov) > 0)

def test_dataframe_and_dict_inputs_give_the_same_result(tmp_path):
    pd = pytest.importorskip("pandas")
    write_checkpoint(tmp_path / "m.pt", "polar_vr")
    predictor = Predictor.from_checkpoint(tmp_path / "m.pt")
    ref = predictor.predict(scene_table(), at=160)
    cols = scene_columns()
    frame = pd.DataFrame(cols).sample(frac=1.0, random_state=0)  # any row order
    from_df = predictor.predict(frame, at=160, location="us101", units="m")
    no_speed = {k: v for k, v in cols.items() if k not in ("speed", "recording", "length", "width", "vclass")}
    from_dict = predictor.predict(no_speed, at=160, location="us101", units="m")  # speed estimated from positions
    assert np.array_equal(from_df.vehicle, ref.vehicle)
    assert np.allclose(from_df.mean, ref.mean, atol=1e-4)
    assert np.allclose(from_dict.mean, ref.mean, atol=1e-3)


def test_as_track_table_errors_and_speed_estimate():
    with pytest.raises(InputError, match="missing column"):
        as_track_table({"vehicle": np.array([1]), "frame": np.array([1])}, units="m")
    t = as_track_table({"vehicle": np.array([1, 1, 1]), "frame": np.array([0, 1, 2]), "x": np.zeros(3),
                        "y": np.array([0.0, 2.0, 4.0]), "lane": np.ones(3)}, units="m")
    assert t.speed == pytest.approx([20.0, 20.0, 20.0])
    # causal: each row's speed from the displacement to the row before (a track's first row: to the next)
    y = np.array([0.0, 1.0, 3.0, 6.0, 10.0])
    full = as_track_table({"vehicle": np.ones(5), "frame": np.arange(5), "x": np.zeros(5), "y": y, "lane": np.ones(5)},
                          units="m")
    assert full.speed == pytest.approx([10.0, 10.0, 20.0, 30.0, 40.0])
    cut = as_track_table({"vehicle": np.ones(3), "frame": np.arange(3), "x": np.zeros(3), "y": y[:3],
                          "lane": np.ones(3)}, units="m")
    np.testing.assert_array_equal(cut.speed, full.speed[:3])  # the rows after frame 2 change nothing before


def test_outputs_json_and_parquet(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    write_checkpoint(tmp_path / "m.pt", "csp")
    res = Predictor.from_checkpoint(tmp_path / "m.pt").predict(scene_table(), at=150, vehicles=[1, 3])
    res.write(tmp_path / "p.json")
    obj = json.loads((tmp_path / "p.json").read_text())
    assert [p["vehicle"] for p in obj["predictions"]] == [1, 3]
    modes = obj["predictions"][0]["modes"]
    assert len(modes) == 9 and modes[0]["probability"] >= modes[-1]["probability"]
    assert math.isclose(sum(m["probability"] for m in modes), 1.0, abs_tol=1e-6)
    m0 = modes[0]
    assert np.allclose(np.array(m0["mean"]) - np.array(obj["predictions"][0]["origin"]), m0["mean_rel"], atol=1e-3)
    assert np.array(m0["cov"]).shape == (25, 2, 2) and obj["times_s"][-1] == 5.0
    res.write(tmp_path / "p.parquet")
    tab = pq.read_table(tmp_path / "p.parquet").to_pandas()
    assert len(tab) == 2 * 9 * 25
    sel = tab[(tab.vehicle == 3) & (tab["mode"] == 4) & (tab.step == 25)]
    i = list(res.vehicle).index(3)
    assert sel.x.item() == pytest.approx(res.mean[i, 4, 24, 0])
    assert sel.var_y.item() == pytest.approx(res.cov[i, 4, 24, 1, 1])
    with pytest.raises(InputError, match=r"\.json or \.parquet"):
        res.write(tmp_path / "p.csv")


def test_refuses_incompatible_checkpoint_and_empty_selection(tmp_path):
    write_checkpoint(tmp_path / "bad.pt", "polar_vr", features={"representation": "cartesian"})
    with pytest.raises(CheckpointError, match="cartesian'? features"):
        Predictor.from_checkpoint(tmp_path / "bad.pt")
    with pytest.raises(CheckpointError):
        Predictor.from_checkpoint(tmp_path / "missing")
    model = create_model("csp")
    state = model_state(model)
    state["format_version"] = 99
    save_checkpoint(tmp_path / "future.pt", {"model": state})
    with pytest.raises(CheckpointError, match="newer than this trajpool"):
        Predictor.from_checkpoint(tmp_path / "future.pt")
    write_checkpoint(tmp_path / "ok.pt", "cv")
    with pytest.raises(NoPrediction, match=r"nothing to predict: vehicle 1 at frame 110: 1\.0 s of history") as err:
        Predictor.from_checkpoint(tmp_path / "ok.pt").predict(scene_table(), at=110)
    assert {s["reason"] for s in err.value.skipped} == {"short_history"} and len(err.value.skipped) == 5


def write_ngsim_scene(folder: Path) -> Path:
    """The scene as an NGSIM text file (named like a US-101 recording)."""
    from trajpool.data.writers import write_ngsim_text

    cols = scene_columns()
    n = len(cols["frame"])
    ngsim = {"Vehicle_ID": cols["vehicle"], "Frame_ID": cols["frame"], "Total_Frames": np.full(n, N_FRAMES),
             "Global_Time": cols["frame"] * 100, "Local_X": cols["x"] / FT, "Local_Y": cols["y"] / FT,
             "Global_X": cols["x"] / FT, "Global_Y": cols["y"] / FT, "v_Length": cols["length"] / FT,
             "v_Width": cols["width"] / FT, "v_Class": cols["vclass"], "v_Vel": cols["speed"] / FT,
             "v_Acc": cols["accel"] / FT, "Lane_ID": cols["lane"], "Preceding": np.zeros(n), "Following": np.zeros(n),
             "Space_Headway": np.zeros(n), "Time_Headway": np.zeros(n)}
    path = folder / "trajectories-0750am-0805am.txt"
    write_ngsim_text(path, ngsim)
    return path


def test_cli_predict_reads_an_ngsim_file(tmp_path):
    from trajpool.cli import main

    path = write_ngsim_scene(tmp_path)
    write_checkpoint(tmp_path / "run" / "best.pt", "cv")
    out = tmp_path / "pred.json"
    rc = main(["predict", str(tmp_path / "run"), "--tracks", str(path), "--at", "170", "--vehicles", "2,4",
               "--out", str(out)])
    assert rc == 0
    obj = json.loads(out.read_text())
    assert [p["vehicle"] for p in obj["predictions"]] == [2, 4]
    p = obj["predictions"][0]
    assert obj["units"]["position"] == "ft" and obj["coordinates"] == "source"  # NGSIM's own, by default
    assert p["modes"][0]["mean"][-1][1] - p["origin"][1] == pytest.approx(18.0 * 5.0 / FT, abs=0.1)  # 5 s at 18 m/s
    assert main(["predict", str(tmp_path / "run"), "--tracks", str(path), "--out", str(tmp_path / "x.csv")]) == 2


def test_several_checkpoints_predict_as_their_ensemble(tmp_path):
    """Two runs of one model: the mode probabilities are the members' mean (the Gaussians' moment match
    is tested in test_ensemble.py); one run twice is that run; the command line takes several runs."""
    from trajpool.cli import main

    for k in (0, 1):
        write_checkpoint(tmp_path / f"r{k}" / "best.pt", "polar_vr", seed=k)
    table = scene_table()
    one = [Predictor.from_checkpoint(tmp_path / f"r{k}").predict(table) for k in (0, 1)]
    ens = Predictor.from_checkpoint([tmp_path / "r0", tmp_path / "r1"]).predict(table)
    assert ens.model == "polar_vr_ens2" and ens.probs.shape == one[0].probs.shape
    np.testing.assert_allclose(ens.probs, (one[0].probs + one[1].probs) / 2, rtol=1e-5, atol=1e-7)
    assert not np.allclose(one[0].probs, one[1].probs)  # the members differ
    twice = Predictor.from_checkpoint([tmp_path / "r0", tmp_path / "r0"]).predict(table)
    np.testing.assert_allclose(twice.probs, one[0].probs, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(twice.mean_rel, one[0].mean_rel, rtol=1e-5, atol=1e-4)
    # the command line takes several run folders
    path = write_ngsim_scene(tmp_path)
    assert main(["predict", str(tmp_path / "r0"), str(tmp_path / "r1"), "--tracks", str(path), "--out",
                 str(tmp_path / "p.json")]) == 0
    assert json.loads((tmp_path / "p.json").read_text())["model"] == "polar_vr_ens2"


# ---------------------------------------------------------------- units, frames, sizes, skip reasons, device


def test_ngsim_feet_out_equals_metres_out_over_ft(tmp_path):
    """NGSIM text in, NGSIM's feet, Local_X/Local_Y and Frame_ID out; by hand for vehicle 2 at frame 170."""
    path = write_ngsim_scene(tmp_path)
    write_checkpoint(tmp_path / "cv.pt", "cv")
    predictor = Predictor.from_checkpoint(tmp_path / "cv.pt")
    table = read_tracks([path])
    ft = predictor.predict(table, at=170)  # frame="source" by default
    m = predictor.predict(table, at=170, frame="trajpool")
    assert (ft.coordinates, ft.units, m.coordinates, m.units) == ("source", "ft", "trajpool", "m")
    np.testing.assert_array_equal(ft.frame, m.frame)  # NGSIM's Frame_ID is the 10 Hz frame
    np.testing.assert_allclose(ft.origin, m.origin / FT, rtol=1e-12)
    np.testing.assert_allclose(ft.mean, m.mean / FT, rtol=1e-12)
    np.testing.assert_allclose(ft.mean_rel, m.mean_rel / FT, rtol=1e-12)
    np.testing.assert_allclose(ft.cov, m.cov / FT**2, rtol=1e-12)
    i = list(ft.vehicle).index(2)  # lane 2: x = 1.5 · 3.66 m; y = 50 + 25 + 18 m/s · 7 s = 201 m (3-decimal ft file)
    assert ft.origin[i] == pytest.approx([18.012, 659.449], abs=1e-3)  # Local_X, Local_Y in the file
    assert ft.mean[i, 0, -1] == pytest.approx([18.012, 659.449 + 90 / FT], abs=2e-3)  # 5 s at 18 m/s = 295.28 ft
    out = ft.write(tmp_path / "ft.json")
    obj = json.loads(out.read_text())
    rec = obj["recordings"][0]
    assert obj["schema_version"] == 2 and obj["units"] == {"position": "ft", "covariance": "ft^2", "time": "s"}
    assert (rec["x"], rec["y"], rec["frame"], rec["frame_rate_hz"]) == ("Local_X", "Local_Y", "Frame_ID", 10.0)
    assert "Local_X lateral" in obj["axes"] and obj["coordinates"] == "source"


def test_a_table_without_units_is_refused_and_one_in_feet_is_converted(tmp_path):
    pd = pytest.importorskip("pandas")
    write_checkpoint(tmp_path / "m.pt", "csp")
    predictor = Predictor.from_checkpoint(tmp_path / "m.pt")
    cols = scene_columns()
    with pytest.raises(InputError, match=r"no units given: a DataFrame or dict must state them, units='m'.*units='ft'"):
        predictor.predict(pd.DataFrame(cols), at=160)
    with pytest.raises(InputError, match="units='km'"):
        predictor.predict(cols, at=160, units="km")
    feet = pd.DataFrame({k: v / FT if k in ("x", "y", "speed", "accel", "length", "width") else v
                         for k, v in cols.items()})
    ref = predictor.predict(scene_table(), at=160)  # metres in, metres out
    in_m = predictor.predict(feet, at=160, units="ft", location="us101", frame="trajpool")
    in_ft = predictor.predict(feet, at=160, units="ft", location="us101")
    assert in_ft.units == "ft" and in_m.units == "m"
    np.testing.assert_allclose(in_m.mean, ref.mean, atol=1e-6)
    np.testing.assert_allclose(in_ft.mean, ref.mean / FT, atol=1e-5)
    np.testing.assert_allclose(in_ft.cov, ref.cov / FT**2, rtol=1e-6, atol=1e-9)


def _scaled(cols: dict, factor: float, names=("x", "y", "speed", "accel", "length", "width")) -> dict:
    return {k: v * factor if k in names else v for k, v in cols.items()}


IMPLAUSIBLE = {  # table, units → the column and words the error must name
    "feet as metres": (lambda c: _scaled(c, 1 / FT), "m", r"column width: median width 5\.91 m \(values 5\.906 to "
                       r"5\.906 m\); expected 0\.6–3 m.*look like feet: pass units='ft'"),
    "metres as feet": (lambda c: c, "ft", r"column width: median width 0\.549 m \(values 0\.5486 to 0\.5486 m, given "
                       r"as 1\.8 to 1\.8 ft\); expected 0\.6–3 m.*look like metres: pass units='m'"),
    "feet, positions only": (lambda c: {k: v / FT if k in ("x", "y") else v for k, v in c.items()
                                        if k in ("vehicle", "frame", "x", "y", "lane")}, "m",
                             r"column x: lane spacing .* 12 m .*expected 2–6 m.*units='ft'"),
    "speeds over 90 m/s": (lambda c: _scaled(c, 5.0, ("speed",)), "m",
                           r"column speed: 99th percentile of speed 110 m/s \(values 75 to 110 m/s\); expected 0–90"),
    "speed in ft/s, positions in m": (lambda c: _scaled(c, 1 / FT, ("speed",)), "m",
                                      r"column speed: median ratio of speed to the speed of the x, y displacement "
                                      r"3\.28; expected 0\.67–1\.5"),
}


@pytest.mark.parametrize("case", list(IMPLAUSIBLE))
def test_implausible_values_are_refused_naming_the_column(case):
    make, units, message = IMPLAUSIBLE[case]
    with pytest.raises(InputError, match=message):
        as_track_table(make(scene_columns()), units=units)


def test_top_k_and_point_only_shapes_and_file_sizes(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    write_checkpoint(tmp_path / "m.pt", "csp")
    predictor = Predictor.from_checkpoint(tmp_path / "m.pt")
    full = predictor.predict(scene_table(), at=150)
    top3 = predictor.predict(scene_table(), at=150, top_k=3)
    point = predictor.predict(scene_table(), at=150, point_only=True)
    n = len(full)
    assert full.probs.shape == (n, 9) and top3.probs.shape == (n, 3) and point.probs.shape == (n, 1)
    assert top3.mean_rel.shape == (n, 3, 25, 2) and top3.cov is not None and top3.cov.shape == (n, 3, 25, 2, 2)
    assert point.mean.shape == (n, 1, 25, 2) and point.cov is None
    best = np.argsort(-full.probs, axis=1, kind="stable")[:, :3]
    np.testing.assert_array_equal(top3.modes, best)  # the most probable, most probable first
    np.testing.assert_allclose(top3.probs, np.take_along_axis(full.probs, best, 1))
    np.testing.assert_allclose(point.mean[:, 0], full.mean[np.arange(n), best[:, 0]])
    sizes = {}
    for name, res in (("full", full), ("top3", top3), ("point", point)):
        res.write(tmp_path / f"{name}.json")
        res.write(tmp_path / f"{name}.parquet")
        sizes[name] = (tmp_path / f"{name}.json").stat().st_size
    assert sizes["point"] < sizes["full"] / 10 and sizes["top3"] < sizes["full"] / 2.5
    obj = json.loads((tmp_path / "point.json").read_text())
    assert obj["modes_per_prediction"] == 1 and obj["covariances"] is False
    assert all(len(p["modes"]) == 1 and "cov" not in p["modes"][0] for p in obj["predictions"])
    tab = pq.read_table(tmp_path / "top3.parquet")
    assert tab.num_rows == n * 3 * 25 and "var_x" in tab.column_names
    tab = pq.read_table(tmp_path / "point.parquet")
    assert tab.num_rows == n * 25 and "var_x" not in tab.column_names
    meta = {k.decode(): v.decode() for k, v in tab.schema.metadata.items()}
    assert meta["schema_version"] == "2" and meta["coordinates"] == "source" and meta["covariances"] == "false"


def skip_scene() -> TrackTable:
    """The scene with one case of each skip reason: vehicle 5's rows 168–172 and vehicle 4's rows 150–160
    have an absurd speed (more than cleaning's 3 frames: not filled in); vehicle 3 has no rows 140–149;
    vehicle 6 starts at 160 (its rows 160–179)."""
    cols = scene_columns()
    v, f = cols["vehicle"], cols["frame"]
    bad = ((v == 5) & (f >= 168) & (f <= 172)) | ((v == 4) & (f >= 150) & (f <= 160))
    cols["speed"] = np.where(bad, 150.0, cols["speed"])
    keep = ~((cols["vehicle"] == 3) & (cols["frame"] >= 140) & (cols["frame"] < 150))
    rec = RecordingInfo(name="toy", source="<test>", location="us101", lane_roles=dict(US101_LANE_ROLES))
    return TrackTable.from_columns({k: v[keep] for k, v in cols.items()}, [rec]).sort()


def test_each_skip_reason_is_given(tmp_path, caplog):
    write_checkpoint(tmp_path / "cv.pt", "cv")
    predictor = Predictor.from_checkpoint(tmp_path / "cv.pt")
    with caplog.at_level("WARNING", logger="trajpool.predict"):
        res = predictor.predict(skip_scene(), at=[150, 170], vehicles=[1, 4, 5, 6, 99])
    assert sorted(zip(res.vehicle.tolist(), res.frame.tolist())) == [(1, 150), (1, 170), (5, 150)]  # a filled gap
    got = {(s["vehicle"], s["frame"]): s for s in res.skipped}
    assert {k: s["reason"] for k, s in got.items()} == {
        (4, 150): "dropped_by_cleaning", (6, 150): "not_present", (99, 150): "not_in_file",
        (4, 170): "short_history", (5, 170): "dropped_by_cleaning", (6, 170): "short_history",
        (99, 170): "not_in_file"}
    assert got[4, 150]["rule"] == "absurd_speed" and got[5, 170]["rule"] == "absurd_speed"
    assert got[5, 170]["detail"] == ("its row at this frame was dropped by cleaning (absurd_speed: speed 150 m/s is "
                                     "outside [0, 90] m/s)")
    assert got[6, 150]["detail"] == "not present at this frame (its rows start at frame 160)"
    assert got[6, 170]["history_s"] == 1.0
    assert got[6, 170]["detail"] == "1.0 s of history at this frame, 3 s needed: its track starts at frame 160"
    assert got[4, 170]["history_s"] == 0.9
    assert got[4, 170]["detail"].endswith("11 of its rows before frame 161 were dropped by cleaning (absurd_speed 11)")
    assert got[99, 170]["recording"] is None and got[6, 170]["recording"] == "toy"
    assert "7 asked-for (vehicle, frame) pair(s) without a prediction" in caplog.text
    assert "vehicle 6 at frame 150: not present at this frame (its rows start at frame 160)" in caplog.text
    with pytest.raises(NoPrediction) as gap:  # a track cut by 10 missing frames
        predictor.predict(skip_scene(), at=[145, 155], vehicles=[3])
    got = {s["frame"]: s for s in gap.value.skipped}
    assert got[145]["detail"] == "not present at this frame (a gap in its rows, from frame 139 to 150)"
    assert got[155]["detail"] == ("0.5 s of history at this frame, 3 s needed: its track restarts at frame 150 after "
                                  "1.1 s without rows (gaps of more than 3 frames are not filled)")
    assert "(7 other (vehicle, frame) pair(s) have 3 s of history at those frames)" in str(gap.value)
    with pytest.raises(NoPrediction, match=r"vehicle 1009 at frame 150: not in the tracks [^;]*; and 5 more \(") \
            as many:
        predictor.predict(skip_scene(), at=150, vehicles=range(1000, 1015))  # the message names 10, the error all
    assert len(many.value.skipped) == 15
    every = predictor.predict(skip_scene(), at=170)  # no vehicles given: every vehicle with a row there
    assert {(s["vehicle"], s["reason"]) for s in every.skipped} == {
        (3, "short_history"), (4, "short_history"), (5, "dropped_by_cleaning"), (6, "short_history")}


def test_cli_says_why_in_the_log_and_the_file(tmp_path, capsys, caplog):
    from trajpool.cli import main

    path = write_ngsim_scene(tmp_path)
    write_checkpoint(tmp_path / "run" / "best.pt", "cv")
    out = tmp_path / "p.json"
    assert main(["predict", str(tmp_path / "run"), "--tracks", str(path), "--at", "150,170", "--vehicles", "1,6,1000",
                 "--out", str(out)]) == 0
    log = caplog.text + capsys.readouterr().err  # the log goes to stderr (pytest captures it in caplog)
    assert "vehicle 6 at frame 150: not present at this frame (its rows start at frame 160)" in log
    assert "vehicle 1000 at frame 150: not in the tracks" in log
    skipped = json.loads(out.read_text())["skipped"]
    assert [(s["vehicle"], s["frame"], s["reason"]) for s in skipped] == [
        (6, 150, "not_present"), (1000, 150, "not_in_file"), (6, 170, "short_history"), (1000, 170, "not_in_file")]
    # nothing to predict: exit 2, the reason, and how many vehicles are ready there
    assert main(["predict", str(tmp_path / "run"), "--tracks", str(path), "--at", "150", "--vehicles", "6",
                 "--out", str(tmp_path / "none.json")]) == 2
    err = capsys.readouterr().err
    assert ("nothing to predict: vehicle 6 at frame 150: not present at this frame (its rows start at frame 160) "
            "(5 other vehicle(s) have 3 s of history at that frame)") in err
    assert not (tmp_path / "none.json").exists()


def test_cli_device_top_k_point_only_and_trajpool_frame(tmp_path):
    from trajpool.cli import main

    path = write_ngsim_scene(tmp_path)
    write_checkpoint(tmp_path / "run" / "best.pt", "csp")
    base = ["predict", str(tmp_path / "run"), "--tracks", str(path), "--at", "170"]
    argv = [*base, "--device", "cpu", "--top-k", "2", "--frame", "trajpool", "--out", str(tmp_path / "a.json")]
    assert main(argv) == 0
    obj = json.loads((tmp_path / "a.json").read_text())
    assert obj["units"]["position"] == "m" and obj["coordinates"] == "trajpool" and obj["modes_per_prediction"] == 2
    assert main([*base, "--point-only", "--out", str(tmp_path / "b.json")]) == 0
    assert json.loads((tmp_path / "b.json").read_text())["covariances"] is False
    assert main([*base, "--device", "tpu", "--out", str(tmp_path / "c.json")]) == 2
    if not torch.cuda.is_available():
        assert main([*base, "--device", "cuda", "--out", str(tmp_path / "c.json")]) == 2  # said, not a traceback


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_predict_on_cuda_equals_cpu(tmp_path):
    write_checkpoint(tmp_path / "m.pt", "polar_vr")
    cpu = Predictor.from_checkpoint(tmp_path / "m.pt").predict(scene_table(), at=[150, 170])
    gpu = Predictor.from_checkpoint(tmp_path / "m.pt", device="cuda").predict(scene_table(), at=[150, 170])
    np.testing.assert_allclose(gpu.mean, cpu.mean, atol=1e-3)
    np.testing.assert_allclose(gpu.probs, cpu.probs, atol=1e-4)
