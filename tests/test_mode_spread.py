"""scripts/mode_spread.py: the lateral modes' positions at 5 s on lane changes."""

import json

import numpy as np
import pytest
import torch

from trajpool.constants import FUT_FRAMES
from trajpool.data.dataset import open_dataset
from trajpool.models import create_model
from trajpool.models.checkpoint import save_model

pytestmark = pytest.mark.usefixtures("one_thread")


def _reaching_5s(ds, rows: np.ndarray) -> np.ndarray:
    """Which track rows have a row of the same vehicle 5 s (FUT_FRAMES) later, from the tracks alone."""
    veh, frame = np.asarray(ds.tracks["vehicle"]), np.asarray(ds.tracks["frame"])
    ahead = np.minimum(rows + FUT_FRAMES, len(veh) - 1)
    return (veh[ahead] == veh[rows]) & (frame[ahead] == frame[rows] + FUT_FRAMES)


def _model(onehot_gain: float):
    """A Cartesian model whose decoder reads the lateral one-hot with weights × ``onehot_gain``
    (0: a decoder that ignores the maneuver)."""
    torch.manual_seed(0)
    model = create_model("csp", maneuvers=True).eval()
    with torch.no_grad():
        lat_cols = slice(model.decoder.input_size - 6, model.decoder.input_size - 3)  # [lat | lon] last
        model.decoder.weight_ih_l0[:, lat_cols] *= onehot_gain
    return model


def test_a_decoder_that_ignores_the_maneuver_has_no_spread_and_one_that_reads_it_has(dataset, load_script):
    mod = load_script("mode_spread")
    ds = open_dataset(dataset)
    idx = ds.split_indices("train")
    lat = np.asarray(ds.samples["lat"])[idx]
    assert 0 < (lat == 1).sum() < 3000 and 0 < (lat == 2).sum() < 3000  # every lane-change sample is used
    blind = mod.mode_spread(_model(0.0), ds, "train")
    for code, cls in ((1, "left"), (2, "right")):
        m = blind[cls]["modes"]
        assert m["left"] == pytest.approx(m["keep"], abs=1e-6) and m["right"] == pytest.approx(m["keep"], abs=1e-6)
        rows = np.asarray(ds.samples["row"])[idx[lat == code]]
        assert blind[cls]["n"] == int(_reaching_5s(ds, rows).sum()) > 0  # only samples with a 5 s future count
        assert sum(b["n"] for b in blind[cls]["bands"]) == blind[cls]["n"]
    reading = mod.mode_spread(_model(20.0), ds, "train")
    assert abs(reading["left"]["modes"]["left"] - reading["left"]["modes"]["keep"]) > 1e-3
    assert reading["left"]["truth"] == pytest.approx(blind["left"]["truth"])  # the truth is the data's


def test_the_truth_is_the_mean_future_x_of_the_class(dataset, load_script):
    """Independently of the batch assembly: x at t + 5 s from the dataset's tracks, about the ego at t."""
    mod = load_script("mode_spread")
    ds = open_dataset(dataset)
    spread = mod.mode_spread(_model(1.0), ds, "train", samples=10**9)
    idx = ds.split_indices("train")
    lat = np.asarray(ds.samples["lat"])[idx]
    rows = np.asarray(ds.samples["row"])[idx[lat == 1]]
    rows = rows[_reaching_5s(ds, rows)]
    x = np.asarray(ds.tracks["x"])
    assert len(rows) and spread["left"]["n"] == len(rows)
    assert spread["left"]["truth"] == pytest.approx(float(np.mean(x[rows + FUT_FRAMES] - x[rows])), abs=1e-3)


def test_the_command_line_writes_the_table_and_json_and_refuses_a_model_without_maneuvers(dataset, tmp_path, capsys,
                                                                                           load_script):
    mod = load_script("mode_spread")
    ckpt = tmp_path / "m.pt"
    save_model(_model(1.0), ckpt)
    assert mod.main([str(ckpt), "--data", str(dataset), "--json", str(tmp_path / "s.json")]) == 0
    out = capsys.readouterr().out
    assert "| left − keep |" in out and "| m.pt | left | all |" in out
    saved = json.loads((tmp_path / "s.json").read_text())
    assert set(saved["runs"][str(ckpt)]) == {"left", "right"}
    with pytest.raises(ValueError, match="no maneuver module"):
        mod.mode_spread(create_model("csp"), open_dataset(dataset), "train")
