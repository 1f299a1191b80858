"""Evaluation pass: polar predictions converted before the error, subsets partition the split, the
issue's JSON object, the ``evaluate`` command (cv and a run)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from train_data import make_dataset
from trajpool.cli import main as cli_main
from trajpool.evaluate.evaluate import accumulate, evaluate_model
from trajpool.evaluate.metrics import summarise
from trajpool.models.prediction import Prediction

SUBSETS = ("overall", "keep", "merge", "left", "right")
ENTRY_KEYS = {"n", "rmse", "nll", "ade", "fde", "min_ade", "min_fde"}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("eval") / "ds")


class FixedPolar(torch.nn.Module):
    """Predicts the true (r, φ) rotated by +0.1 rad at every step (a stand-in model)."""

    representation = "polar"
    neighbourhood = "distance"
    maneuvers = False
    name = "fixed_polar"

    def forward(self, batch, modes: str = "all") -> Prediction:
        r = batch.fut_xy.norm(dim=-1)
        phi = torch.atan2(batch.fut_xy[..., 1], batch.fut_xy[..., 0]) + 0.1
        mean = torch.stack((r, phi), -1).unsqueeze(1)  # (B, 1, 25, 2)
        tril = torch.diag_embed(torch.ones_like(mean))
        return Prediction("polar", mean, tril, torch.zeros(len(r), 1))


def _batch(b: int = 3):
    from trajpool.data.synthetic import random_batch

    return random_batch(b, representation="polar", neighbourhood="distance", seed=3)


def test_polar_predictions_converted_to_cartesian_before_the_error() -> None:
    batch = _batch()
    sums, _, n = accumulate(FixedPolar(), lambda idx: batch, np.arange(len(batch)), batch_size=len(batch))
    out = summarise(sums)["subsets"]["overall"]
    # a rotation by 0.1 rad at radius r moves the point by the chord 2 r sin(0.05), not by 0.1
    r = batch.fut_xy.norm(dim=-1).double()
    chord2 = (2 * r * math.sin(0.05)) ** 2
    m = batch.fut_mask
    for k in range(5):
        step = 5 * k + 4
        expected = math.sqrt(chord2[m[:, step], step].mean()) if m[:, step].any() else None
        if expected is None:
            assert out["rmse"][k] is None
        else:
            assert out["rmse"][k] == pytest.approx(expected, rel=1e-4)
            assert out["rmse"][k] > 0.5  # far from the (r, φ)-space error of 0.1
    assert n == len(batch)


def test_subsets_partition_the_split_and_json_shape(dataset: Path) -> None:
    from trajpool.data.store import open_dataset
    from trajpool.models import create_model

    ds = open_dataset(dataset)
    res = evaluate_model(create_model("cv"), ds, split="test")
    assert {"model", "horizon", "subsets", "maneuver_accuracy"} <= set(res)
    assert res["model"] == "cv" and res["horizon"] == "deo" and res["maneuver_accuracy"] is None
    assert tuple(res["subsets"]) == SUBSETS
    for name in SUBSETS:
        entry = res["subsets"][name]
        assert set(entry) == ENTRY_KEYS
        assert len(entry["rmse"]) == 5 and len(entry["nll"]) == 5
    test = ds.split_indices("test")
    counts = np.bincount(np.asarray(ds.labels["cls"])[test], minlength=4)
    assert [res["subsets"][c]["n"] for c in SUBSETS[1:]] == counts.tolist()
    assert res["subsets"]["overall"]["n"] == len(test) == counts.sum()
    json.dumps(res, allow_nan=False)
    # the bucket convention differs from Deo's and is reported as such
    bucket = evaluate_model(create_model("cv"), ds, split="test", horizon="bucket")
    assert bucket["horizon"] == "bucket"
    assert bucket["subsets"]["overall"]["rmse"][4] < res["subsets"]["overall"]["rmse"][4]  # errors grow with t


def test_evaluate_command_cv_and_run(dataset: Path, tmp_path: Path, capsys) -> None:
    assert cli_main(["evaluate", "cv", "--data", str(dataset), "--json", "--stride", "2"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["model"] == "cv" and res["stride"] == 2
    rc = cli_main(["train", "--data", str(dataset), "--model", "polar_vr", "--out", str(tmp_path / "run"),
                   "--max-steps", "3", "--stride", "5", "batch_size=32", "threads=1",
                   "model_args.enc_dim=16", "model_args.dec_dim=16"])
    assert rc == 0
    capsys.readouterr()
    assert cli_main(["evaluate", str(tmp_path / "run"), "--data", str(dataset), "--json", "--split", "val",
                     "--out", str(tmp_path / "res.json")]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["model"] == "polar_vr" and set(res["maneuver_accuracy"]) == {"lat", "lon"}
    assert np.asarray(res["confusion"]["lat"]).sum() == res["subsets"]["overall"]["n"]
    assert json.loads((tmp_path / "res.json").read_text())["subsets"] == res["subsets"]
    # errors are one line, exit code 2
    assert cli_main(["evaluate", str(tmp_path / "nothing"), "--data", str(dataset)]) == 2
    assert cli_main(["evaluate", "sgan", "--data", str(dataset)]) == 2  # trainable: needs a run
    assert "must be trained first" in capsys.readouterr().err
