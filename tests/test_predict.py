"""Prediction for users: Predictor on track tables / DataFrames / dicts, files in and out, the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from trajpool.constants import FT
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
