"""Every registered sample metric (``evaluate/sample_metrics``): the checks a new metric gets for free,
plus hand-computed values for the ones we ship."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from trajpool.data.synthetic import random_batch
from trajpool.evaluate.metrics import SubsetSums, summarise
from trajpool.evaluate.sample_metrics import SAMPLE_METRICS, miss_rate
from trajpool.models import create_model
from trajpool.models.prediction import Prediction

NAMES = SAMPLE_METRICS.names()


def _case(seed: int = 0, b: int = 12):
    """A 9-mode Cartesian prediction and a batch whose first two samples have no / a short future."""
    torch.manual_seed(seed)
    batch = random_batch(b, "cartesian", "grid", seed=seed)
    mask = batch.fut_mask.clone()
    mask[0] = False
    mask[1, 8:] = False
    batch = replace(batch, fut_mask=mask)
    model = create_model("csp", maneuvers=True, enc_dim=16, dec_dim=16, embed_dim=8, dyn_dim=8)
    with torch.no_grad():
        pred = model(batch, modes="all")
    return pred, batch


def _translate(pred: Prediction, batch, shift: torch.Tensor):
    return (replace(pred, mean=pred.mean + shift), replace(batch, fut_xy=batch.fut_xy + shift))


def test_registry_lists_the_shipped_metrics() -> None:
    assert "miss_rate_2m" in NAMES
    with pytest.raises(KeyError, match="unknown sample metric"):
        SAMPLE_METRICS.get("nope")


@pytest.mark.parametrize("name", NAMES)
def test_shape_and_nan_exactly_without_future(name: str) -> None:
    pred, batch = _case()
    values = SAMPLE_METRICS.get(name)(pred, batch)
    assert values.shape == (len(batch.fut_mask),) and values.is_floating_point()
    has_future = batch.fut_mask.any(1)
    assert torch.isnan(values[~has_future]).all() and torch.isfinite(values[has_future]).all()


@pytest.mark.parametrize("name", NAMES)
def test_per_sample_and_translation_invariant(name: str) -> None:
    pred, batch = _case(seed=3)
    fn = SAMPLE_METRICS.get(name)
    values = fn(pred, batch)
    perm = torch.randperm(len(values), generator=torch.Generator().manual_seed(1))
    pred_p = replace(pred, mean=pred.mean[perm], scale_tril=pred.scale_tril[perm], log_weights=pred.log_weights[perm],
                     lat_logits=pred.lat_logits[perm], lon_logits=pred.lon_logits[perm])
    batch_p = replace(batch, fut_xy=batch.fut_xy[perm], fut_mask=batch.fut_mask[perm])
    torch.testing.assert_close(fn(pred_p, batch_p), values[perm], equal_nan=True)
    shifted = fn(*_translate(pred, batch, torch.tensor([3.0, -40.0])))
    torch.testing.assert_close(shifted, values, equal_nan=True, atol=1e-4, rtol=0)


def test_miss_rate_hand_computed() -> None:
    """Two modes ending 1.5 m and 3 m from the truth: a hit at 2 m, a miss at 1 m; the short track is
    judged at its last valid step."""
    b = random_batch(2, "cartesian", "grid", seed=0)
    fut = torch.zeros(2, 25, 2)
    mask = torch.ones(2, 25, dtype=torch.bool)
    mask[1, 10:] = False
    mean = torch.zeros(2, 2, 25, 2)
    mean[:, 0, :, 0] = 1.5  # mode 0: 1.5 m off at every step
    mean[:, 1, :, 0] = 3.0
    mean[1, 0, 10:, 0] = 50.0  # beyond sample 1's future: ignored
    pred = Prediction("cartesian", mean, torch.eye(2).expand(2, 2, 25, 2, 2), torch.zeros(2, 2))
    batch = replace(b, fut_xy=fut, fut_mask=mask)
    assert miss_rate(pred, batch, 2.0).tolist() == [0.0, 0.0]
    assert miss_rate(pred, batch, 1.0).tolist() == [1.0, 1.0]


def test_sums_average_per_class_and_reweight_overall() -> None:
    """Class means over finite values only; overall with a keep weight of 3 counts each keep sample 3×."""
    sums = SubsetSums(metric_names=("m",))
    b = 4
    cls = torch.tensor([0, 0, 2, 3])  # keep, keep, left, right
    zeros = torch.zeros(b, 25, 2)
    mask = torch.ones(b, 25, dtype=torch.bool)
    sums.add(point_xy=zeros, modes_xy=zeros.unsqueeze(1), nll=torch.zeros(b, 25), fut_xy=zeros, fut_mask=mask,
             cls=cls, metrics={"m": torch.tensor([1.0, 0.0, float("nan"), 1.0])})
    out = summarise(sums, class_weights=np.array([3.0, 1.0, 1.0, 1.0]))["subsets"]
    assert out["keep"]["metrics"]["m"] == pytest.approx(0.5)
    assert out["left"]["metrics"]["m"] is None  # only a NaN: undefined
    assert out["right"]["metrics"]["m"] == 1.0
    assert out["overall"]["metrics"]["m"] == pytest.approx((3 * 1 + 3 * 0 + 1) / 7)
    merged = sums.merge(sums)
    assert summarise(merged)["subsets"]["keep"]["metrics"]["m"] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="cannot merge"):
        sums.merge(SubsetSums())
    assert "metrics" not in summarise(SubsetSums())["subsets"]["overall"]  # none registered: no key


def test_evaluate_reports_every_registered_metric_per_subset(ds) -> None:
    import json

    from trajpool.evaluate.evaluate import evaluate_model

    res = evaluate_model(create_model("cv"), ds, "train", bootstrap=0)
    json.dumps(res, allow_nan=False)
    for subset in res["subsets"].values():
        assert set(subset["metrics"]) == set(NAMES)
    overall = res["subsets"]["overall"]["metrics"]["miss_rate_2m"]
    assert 0.0 <= overall <= 1.0
