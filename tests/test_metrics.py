"""Metrics on hand-made predictions with known answers (docs/reference.md §7)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from trajpool.evaluate import metrics as M


def _truth(b: int = 2) -> torch.Tensor:
    t = torch.arange(1, 26, dtype=torch.float64)
    return torch.stack((torch.zeros_like(t), 10 * t), -1).expand(b, 25, 2).clone()  # (B, 25, 2)


def test_rmse_deo_constant_offset() -> None:
    y = _truth()
    pred = y.clone()
    pred[0, :, 0] += 3.0
    pred[0, :, 1] += 4.0  # sample 0 off by 5 m everywhere, sample 1 exact
    mask = torch.ones(2, 25, dtype=torch.bool)
    np.testing.assert_allclose(M.rmse(pred, y, mask, "deo"), [math.sqrt(12.5)] * 5)


def test_masked_steps_excluded() -> None:
    y = _truth()
    pred = y.clone()
    pred[0, :, 0] += 5.0
    pred[1, 10:, 0] += 1000.0  # garbage where sample 1 has no future: must not count
    mask = torch.ones(2, 25, dtype=torch.bool)
    mask[1, 10:] = False
    out = M.rmse(pred, y, mask, "deo")
    np.testing.assert_allclose(out, [math.sqrt(12.5), math.sqrt(12.5), 5.0, 5.0, 5.0])


def test_rmse_bucket_vs_deo_growing_error() -> None:
    y = _truth(1)
    pred = y.clone()
    pred[0, :, 0] += torch.arange(1, 26, dtype=torch.float64)  # error at step j (1-based) = j metres
    mask = torch.ones(1, 25, dtype=torch.bool)
    np.testing.assert_allclose(M.rmse(pred, y, mask, "deo"), [5, 10, 15, 20, 25])
    np.testing.assert_allclose(M.rmse(pred, y, mask, "bucket"), [3, 8, 13, 18, 23])


def test_bucket_averages_per_step_rmse_not_pooled_mse() -> None:
    # two samples, step errors 0 and 2 at every step of second 1 → per-step RMSE sqrt(2); bucket = sqrt(2)
    y = _truth()
    pred = y.clone()
    pred[1, :, 1] += 2.0
    mask = torch.ones(2, 25, dtype=torch.bool)
    mask[1, 2:] = False  # sample 1 only at steps 1, 2 → steps 3–5 have RMSE 0
    out = M.rmse(pred, y, mask, "bucket")
    np.testing.assert_allclose(out[0], (math.sqrt(2) * 2 + 0 * 3) / 5)
    np.testing.assert_allclose(out[1:], 0.0)


def test_unknown_horizon() -> None:
    with pytest.raises(ValueError, match="horizon"):
        M.rmse_from_sums(np.zeros(25), np.ones(25), "seconds")


def test_nll_deo_and_bucket_with_nan_masked() -> None:
    nll = torch.arange(25, dtype=torch.float64).expand(2, 25).clone()
    nll[1] += 10.0
    mask = torch.ones(2, 25, dtype=torch.bool)
    mask[1, 5:] = False
    nll[1, 5:] = float("nan")  # nll_xy puts NaN on masked steps
    deo = M.mean_nll(nll, mask, "deo")
    np.testing.assert_allclose(deo, [(4 + 14) / 2, 9, 14, 19, 24])
    bucket = M.mean_nll(nll, mask, "bucket")
    np.testing.assert_allclose(bucket[0], np.mean([(j + j + 10) / 2 for j in range(5)]))
    np.testing.assert_allclose(bucket[1:], [7, 12, 17, 22])


def test_empty_horizon_is_nan() -> None:
    y = _truth(1)
    mask = torch.zeros(1, 25, dtype=torch.bool)
    mask[0, :7] = True  # only 1.4 s of future
    out = M.rmse(y, y, mask, "deo")
    assert out[0] == 0 and np.isnan(out[1:]).all()


def test_ade_fde_last_valid_step_and_min_over_modes() -> None:
    y = _truth()
    disp = torch.zeros(2, 25, dtype=torch.float64)
    disp[0] = torch.arange(25, dtype=torch.float64)  # sample 0: ADE 12, FDE 24
    disp[1, :4] = torch.tensor([1.0, 2.0, 3.0, 6.0])  # sample 1 valid 4 steps: ADE 3, FDE 6
    disp[1, 4:] = 99.0
    mask = torch.ones(2, 25, dtype=torch.bool)
    mask[1, 4:] = False
    ade, fde, valid = M.ade_fde(disp, mask)
    np.testing.assert_allclose(ade, [12, 3])
    np.testing.assert_allclose(fde, [24, 6])
    assert valid.all()
    # per-mode: mode 1 better in ADE, mode 0 better in FDE for sample 0 → minimised separately
    modes = torch.stack((disp, disp.flip(-1) * 0 + 1), 1)  # mode 1: 1 m everywhere
    modes[0, 0, -1] = 0.5
    a, f, _ = M.ade_fde(modes, mask)
    assert a.shape == (2, 2)
    np.testing.assert_allclose(a.min(1).values[0], 1.0)
    np.testing.assert_allclose(f.min(1).values[0], 0.5)
    del y


def test_confusion_matrix() -> None:
    true = torch.tensor([0, 0, 1, 2, 2, 2])
    pred = torch.tensor([0, 1, 1, 2, 0, 2])
    np.testing.assert_array_equal(M.confusion_matrix(true, pred), [[1, 1, 0], [0, 1, 0], [1, 0, 2]])


def _sums_for(cls: torch.Tensor, offsets: torch.Tensor) -> M.SubsetSums:
    b = len(cls)
    y = _truth(b)
    pred = y.clone()
    pred[:, :, 0] += offsets.view(-1, 1)
    modes = torch.stack((pred, y), 1)  # mode 1 is exact → minADE 0
    mask = torch.ones(b, 25, dtype=torch.bool)
    sums = M.SubsetSums()
    sums.add(point_xy=pred, modes_xy=modes, nll=torch.full((b, 25), 2.0), fut_xy=y, fut_mask=mask, cls=cls,
             lat=torch.zeros(b, dtype=torch.long), lon=torch.zeros(b, dtype=torch.long),
             lat_pred=torch.zeros(b, dtype=torch.long), lon_pred=torch.ones(b, dtype=torch.long))
    return sums


def test_summarise_subsets_partition_and_empty_is_null() -> None:
    cls = torch.tensor([0, 0, 2, 3])  # no merge
    offsets = torch.tensor([1.0, 1.0, 2.0, 4.0])
    out = M.summarise(_sums_for(cls, offsets))
    subs = out["subsets"]
    assert [subs[k]["n"] for k in ("overall", "keep", "merge", "left", "right")] == [4, 2, 0, 1, 1]
    assert sum(subs[k]["n"] for k in ("keep", "merge", "left", "right")) == subs["overall"]["n"]
    assert subs["merge"]["rmse"] == [None] * 5 and subs["merge"]["ade"] is None
    np.testing.assert_allclose(subs["overall"]["rmse"], [math.sqrt((1 + 1 + 4 + 16) / 4)] * 5)
    np.testing.assert_allclose(subs["right"]["fde"], 4.0)
    assert subs["overall"]["min_ade"] == 0.0
    assert subs["keep"]["nll"] == [2.0] * 5
    assert out["maneuver_accuracy"] == {"lat": 1.0, "lon": 0.0}
    json.dumps(out, allow_nan=False)  # strict JSON: no NaN anywhere


def test_merge_of_shards_equals_whole() -> None:
    cls = torch.tensor([0, 1, 2, 3, 0, 1])
    off = torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    whole = M.summarise(_sums_for(cls, off))
    parts = _sums_for(cls[:3], off[:3]).merge(_sums_for(cls[3:], off[3:]))
    assert M.summarise(parts) == whole


def test_class_weights_reweight_overall_only_by_hand() -> None:
    # 2 keep samples off by 1 m, 1 left off by 3 m; keep weighted ×3 stands for 6 keep samples
    cls = torch.tensor([0, 0, 2])
    sums = _sums_for(cls, torch.tensor([1.0, 1.0, 3.0]))
    plain, weighted = M.summarise(sums), M.summarise(sums, class_weights=M.keep_class_weights(3.0))
    np.testing.assert_allclose(plain["subsets"]["overall"]["rmse"], [math.sqrt((1 + 1 + 9) / 3)] * 5)
    np.testing.assert_allclose(weighted["subsets"]["overall"]["rmse"], [math.sqrt((6 * 1 + 9) / 7)] * 5)
    assert weighted["subsets"]["overall"]["ade"] == pytest.approx((6 * 1 + 3) / 7)
    assert weighted["subsets"]["overall"]["n"] == 3  # counts stay the evaluated samples
    for name in ("keep", "left"):  # a class on its own is a ratio within the class
        assert weighted["subsets"][name] == plain["subsets"][name]
    with pytest.raises(ValueError, match="class weights"):
        M.summarise(sums, class_weights=[1.0, 2.0])


def test_maneuver_accuracy_weighted_confusion_counts_raw() -> None:
    cls = torch.tensor([0, 0, 2, 3])
    y = _truth(4)
    sums = M.SubsetSums()
    sums.add(point_xy=y, modes_xy=y.unsqueeze(1), nll=torch.zeros(4, 25), fut_xy=y,
             fut_mask=torch.ones(4, 25, dtype=torch.bool), cls=cls,
             lat=torch.tensor([0, 0, 1, 2]), lon=torch.zeros(4, dtype=torch.long),
             lat_pred=torch.tensor([0, 0, 0, 0]), lon_pred=torch.zeros(4, dtype=torch.long))
    assert sums.lat_confusion.shape == (4, 3, 3) and sums.lat_confusion[2, 1, 0] == 1
    out = M.summarise(sums, class_weights=M.keep_class_weights(4.0))
    # keep samples right (weight 4 each), the two lane changes wrong: 8 / 10
    assert out["maneuver_accuracy"]["lat"] == pytest.approx(0.8)
    assert M.summarise(sums)["maneuver_accuracy"]["lat"] == pytest.approx(0.5)
    assert out["confusion"]["lat"] == [[2, 0, 0], [1, 0, 0], [1, 0, 0]]  # raw counts of evaluated samples
    assert out["confusion"]["weighted"]["lat"] == [[8.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]


def test_by_horizon_vectorised_over_leading_axes() -> None:
    per_step = np.arange(50, dtype=np.float64).reshape(2, 25)
    per_step[1, 5:10] = np.nan  # bucket 2 of row 1 has no sample
    deo, bucket = M._by_horizon(per_step, "deo"), M._by_horizon(per_step, "bucket")
    np.testing.assert_array_equal(deo[0], [4, 9, 14, 19, 24])
    np.testing.assert_array_equal(bucket[0], [2, 7, 12, 17, 22])
    assert np.isnan(bucket[1, 1]) and bucket[1, 0] == 27
    np.testing.assert_array_equal(M._by_horizon(per_step[0], "bucket"), bucket[0])


def test_lateral_and_longitudinal_rmse_by_hand_and_they_add_up() -> None:
    # sample 0: 3 m off across the lanes, 4 m along the road; sample 1: exact; sample 2 (left): 1 m along
    y = _truth(3)
    pred = y.clone()
    pred[0, :, 0] += 3.0
    pred[0, :, 1] -= 4.0
    pred[2, :, 1] += 1.0
    mask = torch.ones(3, 25, dtype=torch.bool)
    mask[1, 10:] = False  # sample 1 has no future from 2.2 s on: 3–5 s rest on samples 0 and 2
    sums = M.SubsetSums()
    sums.add(point_xy=pred, modes_xy=pred.unsqueeze(1), nll=torch.zeros(3, 25), fut_xy=y, fut_mask=mask,
             cls=torch.tensor([0, 0, 2]))
    subs = M.summarise(sums)["subsets"]
    np.testing.assert_allclose(subs["keep"]["rmse_lat"], [math.sqrt(9 / 2)] * 2 + [3.0] * 3)
    np.testing.assert_allclose(subs["keep"]["rmse_lon"], [math.sqrt(16 / 2)] * 2 + [4.0] * 3)
    np.testing.assert_allclose(subs["left"]["rmse_lat"], [0.0] * 5)
    np.testing.assert_allclose(subs["left"]["rmse_lon"], [1.0] * 5)
    np.testing.assert_allclose(subs["overall"]["rmse_lon"][2:], [math.sqrt((16 + 1) / 2)] * 3)
    for name in ("overall", "keep", "left"):  # the two axes add up to the RMSE at every horizon
        e = subs[name]
        np.testing.assert_allclose(np.hypot(e["rmse_lat"], e["rmse_lon"]), e["rmse"], rtol=1e-12)
    assert subs["merge"]["rmse_lat"] == [None] * 5  # no merge sample: null, not 0
    weighted = M.summarise(sums, class_weights=M.keep_class_weights(3.0))["subsets"]["overall"]
    np.testing.assert_allclose(weighted["rmse_lat"][2:], [math.sqrt(3 * 9 / 4)] * 3)  # 3 × keep + 1 left
