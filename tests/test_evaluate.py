"""Evaluation pass: polar predictions converted before the error, subsets partition the split, the
evaluation's JSON object, stratified strides, per-sample errors and their intervals, the ``evaluate`` command
(cv and a run)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from trajpool.cli import main as cli_main
from trajpool.evaluate.evaluate import accumulate, evaluate_model, predictions
from trajpool.evaluate.metrics import summarise
from trajpool.models.prediction import Prediction

SUBSETS = ("overall", "keep", "merge", "left", "right")
ENTRY_KEYS = {"n", "rmse", "nll", "ade", "fde", "min_ade", "min_fde", "rmse_lat", "rmse_lon", "n_split", "vehicles",
              "rmse_ci", "metrics"}


class StandIn(torch.nn.Module):
    """A model without parameters or maneuvers whose one mode is ``mean`` with unit covariance."""

    maneuvers = False

    def one_mode(self, mean: torch.Tensor) -> Prediction:
        mean = mean.unsqueeze(1)  # (B, 1, 25, 2)
        return Prediction(self.representation, mean, torch.diag_embed(torch.ones_like(mean)),
                          torch.zeros(len(mean), 1))


class FixedPolar(StandIn):
    """Predicts the true (r, φ) rotated by +0.1 rad at every step."""

    representation, neighbourhood, name = "polar", "distance", "fixed_polar"

    def forward(self, batch, modes: str = "all") -> Prediction:
        r = batch.fut_xy.norm(dim=-1)
        phi = torch.atan2(batch.fut_xy[..., 1], batch.fut_xy[..., 0]) + 0.1
        return self.one_mode(torch.stack((r, phi), -1))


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


def test_predictions_take_the_chunks_in_order_in_inference_and_eval_mode() -> None:
    batch = _batch(5)
    seen = []

    class Probe(FixedPolar):
        def forward(self, batch, modes: str = "all") -> Prediction:
            seen.append((self.training, torch.is_inference_mode_enabled(), modes))
            return super().forward(batch, modes)

    model = Probe().train()
    out = list(predictions(model, lambda idx: batch, np.arange(7), batch_size=3, modes="true"))
    assert [c.tolist() for c, _, _ in out] == [[0, 1, 2], [3, 4, 5], [6]]
    assert seen == [(False, True, "true")] * 3 and model.training  # eval while predicting, then its own mode
    assert not torch.is_inference_mode_enabled()
    chunks = predictions(model, lambda idx: batch, np.arange(7), batch_size=3)
    next(chunks)
    assert not model.training  # closed early: back in its own mode
    chunks.close()
    assert model.training


def test_subsets_partition_the_split_and_json_shape(dataset: Path) -> None:
    from trajpool.data.dataset import open_dataset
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
    assert [res["subsets"][c]["n_split"] for c in SUBSETS[1:]] == counts.tolist()
    assert res["stride"] == 1 and res["keep_weight"] == 1.0 and res["versions"]["code"]["evaluation"] >= 2
    json.dumps(res, allow_nan=False)
    # the bucket convention differs from Deo's and is reported as such
    bucket = evaluate_model(create_model("cv"), ds, split="test", horizon="bucket")
    assert bucket["horizon"] == "bucket"
    assert bucket["subsets"]["overall"]["rmse"][4] < res["subsets"]["overall"]["rmse"][4]  # errors grow with t


def test_evaluate_command_cv_and_run(dataset: Path, tmp_path: Path, capsys) -> None:
    from trajpool.evaluate.samples import SampleErrors

    assert cli_main(["evaluate", "cv", "--data", str(dataset), "--json", "--stride", "2", "--bootstrap", "50",
                     "--ci-seed", "3", "--errors", str(tmp_path / "cv.npz")]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["model"] == "cv" and res["stride"] == 2 and res["keep_weight"] > 1.5
    assert res["bootstrap"]["resamples"] == 50 and res["bootstrap"]["seed"] == 3
    assert res["training"] is None and res["warnings"] == [] and "versions" in res
    errors = SampleErrors.load(tmp_path / "cv.npz")
    assert len(errors) == res["subsets"]["overall"]["n"] and errors.keep_weight == res["keep_weight"]
    assert res["errors_file"] == str(tmp_path / "cv.npz")
    assert cli_main(["evaluate", "cv", "--data", str(dataset), "--stride", "2", "--bootstrap", "50"]) == 0
    text = capsys.readouterr().out
    assert "stride 2 on keep samples" in text and "RMSE 95 % interval" in text and "warning" not in text
    axis_line = next(line for line in text.splitlines() if line.startswith("overall  ") and "|" in line)
    lat, lon = (np.array(part.split(), float) for part in axis_line[9:].split("|"))
    np.testing.assert_allclose(lat, res["subsets"]["overall"]["rmse_lat"], atol=0.006)  # as printed, 2 decimals
    np.testing.assert_allclose(lon, res["subsets"]["overall"]["rmse_lon"], atol=0.006)
    rc = cli_main(["train", "--data", str(dataset), "--model", "polar_vr", "--out", str(tmp_path / "run"),
                   "--max-steps", "3", "--stride", "5", "batch_size=32", "threads=1",
                   "model_args.enc_dim=16", "model_args.dec_dim=16"])
    assert rc == 0
    capsys.readouterr()
    assert cli_main(["evaluate", str(tmp_path / "run"), "--data", str(dataset), "--json", "--split", "val",
                     "--out", str(tmp_path / "res.json"), "--bootstrap", "0"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["model"] == "polar_vr" and set(res["maneuver_accuracy"]) == {"lat", "lon"}
    assert np.asarray(res["confusion"]["lat"]).sum() == res["subsets"]["overall"]["n"]
    assert set(res["maneuver_metrics"]["lat"]["auroc"]) == {"keep", "left", "right"}
    assert json.loads((tmp_path / "res.json").read_text())["subsets"] == res["subsets"]
    # 3 steps of an 8-epoch recipe: still in the MSE phase, so the maneuver heads never trained
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert res["training"]["phase"] == "mse" and res["training"]["stop_reason"] == summary["stop_reason"]
    assert res["training"]["nll_phase_ran"] in (False, None)
    assert len(res["warnings"]) == 1 and "NLL training phase of this run never ran" in res["warnings"][0]
    assert cli_main(["evaluate", str(tmp_path / "run"), "--data", str(dataset), "--split", "val",
                     "--bootstrap", "0"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("warning: the NLL training phase of this run never ran")
    lateral = next(line for line in text.splitlines() if line.startswith("lateral "))
    assert "recall keep" in lateral and " right " in lateral and "AUROC keep" in lateral and "ECE" in lateral
    assert any(line.startswith("longitudinal recall constant") for line in text.splitlines())
    # errors are one line, exit code 2
    assert cli_main(["evaluate", str(tmp_path / "nothing"), "--data", str(dataset)]) == 2
    assert cli_main(["evaluate", "sgan", "--data", str(dataset)]) == 2  # trainable: needs a run
    assert "must be trained first" in capsys.readouterr().err


def test_training_warnings_rules() -> None:
    from trajpool.commands.evaluate import training_warnings
    from trajpool.models import create_model

    class Learnt:
        trainable, maneuvers = True, True

    ran = {"phase": "nll", "nll_phase_ran": True, "stop_reason": "epochs"}
    assert training_warnings(Learnt(), ran) == []
    assert training_warnings(Learnt(), {**ran, "nll_phase_ran": False, "stop_reason": "max_steps"})[0].startswith(
        "the NLL training phase of this run never ran (stopped: max_steps): its maneuver recognition")
    assert training_warnings(Learnt(), {"phase": "mse", "nll_phase_ran": None, "stop_reason": None})  # older run
    assert training_warnings(Learnt(), {"phase": "nll", "nll_phase_ran": None, "stop_reason": None}) == []
    assert training_warnings(create_model("cv"), {"phase": "mse", "nll_phase_ran": False}) == []  # nothing learnt
    assert training_warnings(Learnt(), None) == []


class ClassOffset(StandIn):
    """Predicts the truth shifted sideways by 1, 2, 3, 4 m for keep, merge, left, right samples."""

    representation, neighbourhood, name = "cartesian", "grid", "class_offset"

    def forward(self, batch, modes: str = "all") -> Prediction:
        shift = (batch.cls.double() + 1).view(-1, 1).to(batch.fut_xy.dtype)
        mean = batch.fut_xy.clone()
        mean[..., 0] += shift
        return self.one_mode(mean)


def test_stratified_stride_keeps_every_lane_change_and_reweights_overall(dataset: Path) -> None:
    from trajpool.data.dataset import open_dataset
    from trajpool.evaluate.samples import stratified_indices

    ds = open_dataset(dataset)
    full = ds.split_indices("train")
    cls = np.asarray(ds.samples["cls"])
    idx, weight = stratified_indices(ds, "train", 5)
    frames = ds.sample_keys(idx)["frame"]
    assert set(full[cls[full] != 0]) <= set(idx)  # every merge, left and right sample
    assert ((cls[idx] != 0) | (frames % 5 == 0)).all()  # keep samples only at t ≡ 0 mod 5
    kept = np.intersect1d(ds.split_indices("train", 5), full[cls[full] == 0])
    np.testing.assert_array_equal(np.sort(idx[cls[idx] == 0]), kept)
    assert weight == pytest.approx((cls[full] == 0).sum() / len(kept))
    assert stratified_indices(ds, "train", 1)[1] == 1.0

    a, ea = evaluate_model(ClassOffset(), ds, "train", bootstrap=0, return_errors=True)
    b, eb = evaluate_model(ClassOffset(), ds, "train", stride=5, bootstrap=200, return_errors=True)
    counts = np.bincount(cls[full], minlength=4)
    assert b["keep_weight"] == pytest.approx(weight) and b["stride"] == 5
    for i, name in enumerate(SUBSETS[1:]):
        assert b["subsets"][name]["n_split"] == counts[i]
        if name != "keep":
            assert b["subsets"][name]["n"] == counts[i] and b["subsets"][name]["rmse"] == a["subsets"][name]["rmse"]
    assert b["subsets"]["keep"]["n"] == len(kept) and b["subsets"]["overall"]["n"] == len(idx)
    # the error is constant per class, so the thinned keep samples are representative: the weighted
    # ADE is exactly the full split's, (Σ_c n_c (c + 1)) / Σ_c n_c; unweighted it would not be
    expected_ade = float((counts * np.arange(1, 5)).sum() / counts.sum())
    assert a["subsets"]["overall"]["ade"] == pytest.approx(expected_ade)
    assert b["subsets"]["overall"]["ade"] == pytest.approx(expected_ade)
    n_eval = np.bincount(cls[idx], minlength=4)
    assert (n_eval * np.arange(1, 5)).sum() / n_eval.sum() > expected_ade + 0.1  # what no weight would give
    # the RMSE at each horizon agrees to the few keep samples whose futures end early
    np.testing.assert_allclose(b["subsets"]["overall"]["rmse"], a["subsets"]["overall"]["rmse"], rtol=0.01)
    assert b["subsets"]["keep"]["rmse"] == pytest.approx([1.0] * 5)
    assert ea.keep_weight == 1.0 and eb.keep_weight == pytest.approx(weight)
    np.testing.assert_array_equal(eb.index, idx)
    for entry in b["subsets"].values():  # constant errors within each class
        for k, ci in enumerate(entry["rmse_ci"]):
            if entry["rmse"][k] is not None and ci is not None:
                assert ci[0] <= entry["rmse"][k] + 1e-6 and entry["rmse"][k] - 1e-6 <= ci[1]


def test_sample_errors_match_the_result_and_intervals(dataset: Path) -> None:
    from trajpool.data.dataset import open_dataset
    from trajpool.evaluate.bootstrap import rmse_ci
    from trajpool.evaluate.metrics import rmse_from_sums
    from trajpool.models import create_model

    ds = open_dataset(dataset)
    res, err = evaluate_model(create_model("cv"), ds, "test", bootstrap=300, ci_seed=5, return_errors=True)
    test = ds.split_indices("test")
    np.testing.assert_array_equal(err.index, test)
    np.testing.assert_array_equal(err.cls, np.asarray(ds.samples["cls"])[test])
    keys = ds.sample_keys(test)
    assert len(np.unique(err.group)) == len({(r, v) for r, v in zip(keys["recording"], keys["vehicle"])})
    assert res["subsets"]["overall"]["vehicles"] == len(np.unique(err.group))
    sq = err.sq_err.astype(np.float64)
    np.testing.assert_allclose(rmse_from_sums(np.nansum(sq, 0), (~np.isnan(sq)).sum(0)),
                               res["subsets"]["overall"]["rmse"], rtol=1e-5)
    ci = np.array(res["subsets"]["overall"]["rmse_ci"])
    np.testing.assert_allclose(ci, rmse_ci(err, "overall", "deo", 300, 5))  # seeded, reproducible
    p = np.array(res["subsets"]["overall"]["rmse"])
    assert ((ci[:, 0] <= p) & (p <= ci[:, 1])).all()
    assert res["bootstrap"] == {"resamples": 300, "seed": 5, "level": 0.95, "unit": "vehicle",
                                "interval": "percentile"}
    assert all(v is None for v in res["subsets"]["left"]["rmse_ci"])  # no left sample in this test split
    off = evaluate_model(create_model("cv"), ds, "test", bootstrap=0)
    assert all(v is None for v in off["subsets"]["overall"]["rmse_ci"])
    assert off["subsets"]["overall"]["rmse"] == res["subsets"]["overall"]["rmse"]
    bucket = evaluate_model(create_model("cv"), ds, "test", "bucket", bootstrap=200)
    b = np.array(bucket["subsets"]["overall"]["rmse"])
    bci = np.array(bucket["subsets"]["overall"]["rmse_ci"])
    assert ((bci[:, 0] <= b) & (b <= bci[:, 1])).all() and not np.allclose(bci, ci[:, :])


class NoisyHeads(torch.nn.Module):
    """Maneuver recognition stand-in: logits leaning to the true maneuver plus a deterministic per-sample
    perturbation (so classes overlap), 9 modes (mode = lat·3 + lon), the truth shifted by 1 m per mode."""

    representation = "cartesian"
    neighbourhood = "grid"
    maneuvers = True
    name = "noisy_heads"

    def forward(self, batch, modes: str = "all") -> Prediction:
        b = len(batch.fut_xy)
        wiggle = batch.fut_xy.nan_to_num()[:, :, 1].sum(1)  # differs per sample
        noise = torch.stack([torch.sin(wiggle * k) for k in (1.7, 2.9, 4.3)], 1) * 1.5
        lat_logits = torch.nn.functional.one_hot(batch.lat, 3).float() + noise
        lon_logits = torch.nn.functional.one_hot(batch.lon, 3).float() + noise.flip(1)
        log_w = (torch.log_softmax(lat_logits, 1)[:, :, None] + torch.log_softmax(lon_logits, 1)[:, None]).reshape(b, 9)
        mean = batch.fut_xy.unsqueeze(1).repeat(1, 9, 1, 1)
        mean[..., 0] += torch.arange(9, dtype=mean.dtype).view(1, 9, 1)
        return Prediction("cartesian", mean, torch.diag_embed(torch.ones_like(mean)), log_w, lat_logits, lon_logits)


def test_maneuver_metrics_end_to_end_layout_weights_and_strict_json(dataset: Path) -> None:
    from trajpool.data.dataset import open_dataset
    from trajpool.evaluate.maneuvers import auroc, maneuver_metrics
    from trajpool.models import create_model

    ds = open_dataset(dataset)
    res, err = evaluate_model(NoisyHeads(), ds, "train", stride=5, bootstrap=0, return_errors=True)
    assert res["keep_weight"] > 1.5
    mm = res["maneuver_metrics"]
    layout = {"lat": ("keep", "left", "right"), "lon": ("constant", "slowing", "speeding")}
    assert set(mm) == set(layout)
    for head, names in layout.items():
        assert set(mm[head]) == ({"precision", "recall", "auroc", "ece", "balanced", "ece_class", "auroc_ci"}
                                 | ({"detection"} if head == "lat" else set()))
        for key in ("precision", "recall", "auroc"):
            assert tuple(mm[head][key]) == names
        assert isinstance(mm[head]["ece"], float) and 0 <= mm[head]["ece"] <= 1
    # the lane-change phases: lateral and longitudinal parts add up to the RMSE; every sample near a change counted once
    near = ~np.isnan(err.lc_tau)
    assert sum(p["n"] for c in res["phases"].values() for p in c.values()) == near.sum() > 0
    for per_phase in res["phases"].values():
        for entry in per_phase.values():
            for r, lat, lon in zip(entry["rmse"], entry["rmse_lat"], entry["rmse_lon"]):
                assert (r is None) or r ** 2 == pytest.approx(lat ** 2 + lon ** 2, rel=1e-5)
    det = mm["lat"]["detection"]
    assert all(v is None or 0 <= v <= 1 for v in det["recall"].values())
    text = json.dumps(res, allow_nan=False)  # strict JSON: no NaN anywhere
    assert json.loads(text)["maneuver_metrics"] == mm
    # the per-sample fields: true labels of the dataset, the heads' softmax, in the order of the samples
    np.testing.assert_array_equal(err.lat, np.asarray(ds.samples["lat"])[err.index])
    np.testing.assert_array_equal(err.lon, np.asarray(ds.samples["lon"])[err.index])
    np.testing.assert_allclose(err.lat_prob.sum(1), 1.0, rtol=1e-5)
    assert mm == maneuver_metrics(err)
    # precision / recall are those of the decision behind the point prediction: the keep-weighted confusion
    for head in layout:
        conf = np.asarray(res["confusion"]["weighted"][head])
        for c, name in enumerate(layout[head]):
            assert mm[head]["recall"][name] == pytest.approx(conf[c, c] / conf[c].sum())
            assert mm[head]["precision"][name] == pytest.approx(conf[c, c] / conf[:, c].sum())
    # weighted like "overall": keep samples count keep_weight times
    w = np.where(err.cls == 0, res["keep_weight"], 1.0)
    assert mm["lat"]["auroc"]["left"] == pytest.approx(auroc(err.lat_prob[:, 1], err.lat == 1, w))
    assert mm["lat"]["auroc"]["left"] != pytest.approx(auroc(err.lat_prob[:, 1], err.lat == 1))
    assert 0.5 < mm["lat"]["auroc"]["keep"] < 1.0  # leaning to the truth, not separating it
    # a class absent from the evaluated samples: AUROC and recall null, still strict JSON
    test_res = evaluate_model(NoisyHeads(), ds, "test", bootstrap=0)
    present = set(np.asarray(ds.samples["lat"])[ds.split_indices("test")].tolist())
    for c, name in enumerate(layout["lat"]):
        assert (test_res["maneuver_metrics"]["lat"]["auroc"][name] is None) == (c not in present or len(present) == 1)
        assert (test_res["maneuver_metrics"]["lat"]["recall"][name] is None) == (c not in present)
    json.dumps(test_res, allow_nan=False)
    # a real model with the maneuver module (untrained, small), and none for a model without it
    small = create_model("csp", maneuvers=True, embed_dim=8, enc_dim=16, dyn_dim=8, dec_dim=16)
    real = evaluate_model(small, ds, "test", stride=5, bootstrap=0)
    assert set(real["maneuver_metrics"]) == {"lat", "lon"} and real["maneuver_accuracy"] is not None
    json.dumps(real, allow_nan=False)
    assert evaluate_model(create_model("cv"), ds, "test", bootstrap=0)["maneuver_metrics"] is None


def test_a_polar_model_in_metres_is_evaluated_like_the_others(dataset: Path) -> None:
    """output_space="cartesian": the JSON says so, and its errors are those of the same point reached
    through the native (r, φ) output (a zero last layer: both predict the speed anchor)."""
    from trajpool.data.dataset import open_dataset
    from trajpool.models import create_model

    ds = open_dataset(dataset)
    results = []
    for space in ("cartesian", "native"):
        model = create_model("polar", maneuvers=True, anchor="speed", output_space=space)
        with torch.no_grad():
            model.out.weight.zero_()
            model.out.bias.zero_()
        results.append(evaluate_model(model, ds, split="test", bootstrap=0))
    metres, native = results
    assert metres["output_space"] == "cartesian" and metres["representation"] == "polar"
    assert native["output_space"] == "native"
    assert all(v is not None and v > 0 for v in metres["subsets"]["overall"]["rmse"])
    np.testing.assert_allclose(metres["subsets"]["overall"]["rmse"], native["subsets"]["overall"]["rmse"],
                               rtol=1e-4)
