"""The deep ensemble (models/ensemble.py): the moment match against torch.distributions and by hand,
the weights and logits as probability averages, its error paths, and ``trajpool evaluate`` of several runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from trajpool.cli import main as cli_main
from trajpool.models.ensemble import Ensemble, combine
from trajpool.models.prediction import Prediction

pytestmark = pytest.mark.usefixtures("one_thread")


def _random_prediction(gen: torch.Generator, b: int = 4, m: int = 9, d: int = 2, logits: bool = True) -> Prediction:
    mean = torch.randn(b, m, 25, d, generator=gen)
    a = torch.randn(b, m, 25, d, d, generator=gen) * 0.3
    cov = a @ a.transpose(-1, -2) + 0.5 * torch.eye(d)
    log_w = torch.log_softmax(torch.randn(b, m, generator=gen), dim=1)
    lat = torch.randn(b, 3, generator=gen) if logits else None
    lon = torch.randn(b, 3, generator=gen) if logits else None
    return Prediction("cartesian", mean, torch.linalg.cholesky(cov), log_w, lat, lon)


def test_identical_members_are_the_member() -> None:
    pred = _random_prediction(torch.Generator().manual_seed(0))
    ens = combine([pred, pred, pred])
    torch.testing.assert_close(ens.mean, pred.mean)
    torch.testing.assert_close(ens.covariance, pred.covariance, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(ens.log_weights, pred.log_weights)
    torch.testing.assert_close(torch.softmax(ens.lat_logits, 1), torch.softmax(pred.lat_logits, 1))


def test_moment_match_against_torch_distributions() -> None:
    """Per mode, mean and variance of the members' mixture weighted by their probability of the mode."""
    gen = torch.Generator().manual_seed(1)
    preds = [_random_prediction(gen) for _ in range(3)]
    ens = combine(preds)
    w = torch.stack([p.log_weights.exp() for p in preds], dim=-1)  # (B, M, E): P_e(m)
    mixture = torch.distributions.MixtureSameFamily(
        torch.distributions.Categorical(probs=w.unsqueeze(2).expand(-1, -1, 25, -1)),  # (B, M, 25, E)
        torch.distributions.MultivariateNormal(torch.stack([p.mean for p in preds], dim=3),
                                               scale_tril=torch.stack([p.scale_tril for p in preds], dim=3)))
    torch.testing.assert_close(ens.mean, mixture.mean, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(torch.diagonal(ens.covariance, dim1=-2, dim2=-1), mixture.variance,
                               rtol=1e-4, atol=1e-5)
    # the mode probabilities and the maneuver probabilities are the members' averages
    torch.testing.assert_close(ens.log_weights.exp(), w.mean(dim=-1))
    torch.testing.assert_close(torch.softmax(ens.lon_logits, 1),
                               torch.stack([torch.softmax(p.lon_logits, 1) for p in preds]).mean(0))


def test_two_members_by_hand() -> None:
    """One sample, two modes, 1-D: member 0 believes mode 0 (0.9), member 1 mode 1 (0.8)."""
    def pred(mu0: float, mu1: float, s: float, p0: float) -> Prediction:
        mean = torch.tensor([mu0, mu1]).view(1, 2, 1, 1).expand(1, 2, 25, 1).clone()
        tril = torch.full((1, 2, 25, 1, 1), s)
        return Prediction("cartesian", mean, tril, torch.tensor([[p0, 1 - p0]]).log())

    ens = combine([pred(0.0, 10.0, 1.0, 0.9), pred(2.0, 20.0, 2.0, 0.2)])
    # mode 0: P = (0.9 + 0.2)/2, α = (0.9, 0.2)/1.1; mean 0.4/1.1; var Σα(σ² + (μ − m)²)
    a0, a1 = 0.9 / 1.1, 0.2 / 1.1
    m0 = a1 * 2.0
    v0 = a0 * (1 + m0 ** 2) + a1 * (4 + (2 - m0) ** 2)
    a0b, a1b = 0.1 / 0.9, 0.8 / 0.9  # mode 1
    m1 = a0b * 10 + a1b * 20
    v1 = a0b * (1 + (10 - m1) ** 2) + a1b * (4 + (20 - m1) ** 2)
    assert ens.log_weights.exp()[0].tolist() == pytest.approx([0.55, 0.45])
    assert ens.mean[0, :, 7, 0].tolist() == pytest.approx([m0, m1], rel=1e-6)
    assert ens.covariance[0, :, 7, 0, 0].tolist() == pytest.approx([v0, v1], rel=1e-5)
    assert ens.lat_logits is None and ens.best_mode.item() == 0


def test_errors() -> None:
    gen = torch.Generator().manual_seed(2)
    a, b = _random_prediction(gen), _random_prediction(gen, m=1)
    with pytest.raises(ValueError, match="different shapes"):
        combine([a, b])
    from trajpool.models import create_model

    with pytest.raises(ValueError, match="at least 2 members"):
        Ensemble([create_model("polar_vr")])
    with pytest.raises(ValueError, match="member 1 has representation='cartesian'"):
        Ensemble([create_model("polar_vr"), create_model("csp")])
    with pytest.raises(ValueError, match="member 1 has maneuvers=False"):
        Ensemble([create_model("polar_vr"), create_model("polar_vr", maneuvers=False)])
    # Gaussians in (r, φ) and in metres cannot be averaged
    with pytest.raises(ValueError, match="member 1 has output_space='cartesian', member 0 'native'"):
        Ensemble([create_model("polar"), create_model("polar", output_space="cartesian")])


def test_members_in_metres_predict_in_metres() -> None:
    """An ensemble of polar models predicting in metres reports that space, and predicts in it."""
    from trajpool.data.synthetic import random_batch
    from trajpool.models import create_model

    torch.manual_seed(0)
    members = [create_model("polar", output_space="cartesian", enc_dim=16, dec_dim=16) for _ in range(2)]
    ens = Ensemble(members).eval()
    assert ens.output_space == "cartesian" and ens.representation == "polar"
    assert Ensemble([create_model("polar"), create_model("polar")]).output_space == "native"
    batch = random_batch(3, "polar", members[0].neighbourhood, seed=0)
    with torch.no_grad():
        pred, own = ens(batch), [m.eval()(batch) for m in members]
    assert pred.representation == "cartesian" and pred.mean.shape == own[0].mean.shape
    torch.testing.assert_close(pred.log_weights.exp(), (own[0].log_weights.exp() + own[1].log_weights.exp()) / 2)


def test_evaluate_command_takes_several_runs_as_one_ensemble(dataset: Path, tmp_path: Path, capsys) -> None:
    common = ["--data", str(dataset), "--max-steps", "3", "--stride", "5", "batch_size=32", "threads=1",
              "model_args.enc_dim=16", "model_args.dec_dim=16"]
    for name, model, seed in (("a", "polar_vr", 0), ("b", "polar_vr", 1), ("c", "sgan", 0)):
        assert cli_main(["train", "--model", model, "--out", str(tmp_path / name), *common, f"seed={seed}"]) == 0
    capsys.readouterr()
    ev = ["--data", str(dataset), "--split", "val", "--json", "--bootstrap", "0"]
    assert cli_main(["evaluate", str(tmp_path / "a"), *ev]) == 0
    single = json.loads(capsys.readouterr().out)
    assert single["ensemble"] is None
    assert cli_main(["evaluate", str(tmp_path / "a"), str(tmp_path / "a"), *ev]) == 0
    twice = json.loads(capsys.readouterr().out)  # an ensemble of one run twice is that run
    for subset, s in single["subsets"].items():
        for key, rtol in (("rmse", 1e-5), ("nll", 1e-4)):
            got, want = (np.array(x[key], dtype=float) for x in (twice["subsets"][subset], s))  # None → nan
            np.testing.assert_allclose(got, want, rtol=rtol, atol=1e-4, equal_nan=True)
    assert cli_main(["evaluate", str(tmp_path / "a"), str(tmp_path / "b"), *ev]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["model"] == "polar_vr_ens2" and res["ensemble"] == [str(tmp_path / "a"), str(tmp_path / "b")]
    assert res["checkpoint"] == f"{tmp_path / 'a' / 'best.pt'}, {tmp_path / 'b' / 'best.pt'}"
    assert len(res["training"]["members"]) == 2 and set(res["maneuver_metrics"]) == {"lat", "lon"}
    assert len(res["warnings"]) == 2 and res["warnings"][1].startswith("ensemble member 1: the NLL training phase")
    assert res["subsets"]["overall"]["rmse"] != single["subsets"]["overall"]["rmse"]
    # members that predict differently are refused in one line naming the runs
    assert cli_main(["evaluate", str(tmp_path / "a"), str(tmp_path / "c"), *ev]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "c") in err and "representation" in err
