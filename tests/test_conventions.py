"""The point conventions beside Deo's (evaluate/conventions.py), on a stand-in with hand-computable errors."""

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from trajpool.evaluate.evaluate import evaluate_model
from trajpool.models.prediction import Prediction

LOG_W = torch.tensor([2.0, 0.0, 0.0, 1.0, 0.5, 0.0, 0.0, 0.0, 1.0])  # the same for every sample
OFFSET_X = torch.arange(9, dtype=torch.float32)  # mode m misses by m metres across the road


class FixedModes(torch.nn.Module):
    """Nine modes, mode m the truth shifted by m m in x; fixed weights (the most probable: mode 0)."""

    representation, neighbourhood, name, maneuvers = "cartesian", "grid", "fixed_modes", True

    def forward(self, batch, modes: str = "all") -> Prediction:
        b = len(batch.fut_xy)
        mean = batch.fut_xy.unsqueeze(1).repeat(1, 9, 1, 1)
        mean[..., 0] += OFFSET_X.view(1, 9, 1)
        logits = torch.zeros(b, 3)
        return Prediction("cartesian", mean, torch.diag_embed(torch.ones_like(mean)), LOG_W.expand(b, 9).clone(),
                          logits, logits)


def test_mixture_mean_and_true_lateral_mode_hand_computed(dataset: Path) -> None:
    from trajpool.data.dataset import open_dataset

    ds = open_dataset(dataset)
    res, err = evaluate_model(FixedModes(), ds, "train", stride=5, bootstrap=0, return_errors=True)
    assert res["subsets"]["overall"]["rmse"] == pytest.approx([0.0] * 5, abs=1e-6)  # Deo's: mode 0
    conv = res["point_conventions"]
    mixture = float((torch.softmax(LOG_W, 0) * OFFSET_X).sum())
    for subset, entry in conv["mixture_mean"].items():
        if res["subsets"][subset]["n"]:
            assert entry["rmse_lat"] == pytest.approx([mixture] * 5, rel=1e-5)
            assert entry["rmse_lon"] == pytest.approx([0.0] * 5, abs=1e-4)  # float32 sums of y
    # within the true lateral maneuver the most probable lon: keep → mode 0, left → 3 (1.0 > 0.5 > 0), right → 8
    offset = np.array([0.0, 3.0, 8.0])[err.lat]
    for subset, rows in (("left", err.cls == 2), ("right", err.cls == 3), ("merge", err.cls == 1)):
        if rows.any():
            rows &= ~np.isnan(err.sq_err[:, 24])  # the samples with a future at 5 s
            want = math.sqrt(float((offset[rows] ** 2).mean()))
            assert conv["true_lateral_mode"][subset]["rmse"][4] == pytest.approx(want, rel=1e-5)
    ok = ~np.isnan(err.sq_err[:, 4])  # the samples with a future at 1 s
    w = err.weights("overall")[ok]
    want = math.sqrt(float((w * offset[ok] ** 2).sum() / w.sum()))
    assert conv["true_lateral_mode"]["overall"]["rmse"][0] == pytest.approx(want, rel=1e-5)


def test_no_conventions_for_a_one_mode_model(dataset: Path) -> None:
    from trajpool.data.dataset import open_dataset
    from trajpool.models import create_model

    res = evaluate_model(create_model("cv"), open_dataset(dataset), "test", bootstrap=0)
    assert res["point_conventions"] is None


def test_mixture_xy_and_mode_xy_agree_with_the_modes() -> None:
    mean = torch.randn(4, 9, 25, 2)
    log_w = torch.log_softmax(torch.randn(4, 9), 1)
    pred = Prediction("cartesian", mean, torch.diag_embed(torch.ones_like(mean)), log_w)
    torch.testing.assert_close(pred.mixture_xy, torch.einsum("bm,bmtd->btd", log_w.exp(), mean))
    mode = torch.tensor([0, 8, 3, 3])
    torch.testing.assert_close(pred.mode_xy(mode), mean[torch.arange(4), mode])
    torch.testing.assert_close(pred.point_xy, mean[torch.arange(4), log_w.argmax(1)])
