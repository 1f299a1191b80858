"""Maneuver recognition metrics under class imbalance on hand-made examples with known
answers: exact AUROC with ties, precision / recall, ECE, the keep weight, the SampleErrors file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from trajpool.evaluate import maneuvers as MM
from trajpool.evaluate.samples import SampleErrors


def test_auroc_hand_computed_with_ties() -> None:
    # positives 0.35, 0.8, 0.4; negatives 0.1, 0.4. Pairs (pos > neg = 1, tie = ½):
    # 0.35: 1 + 0; 0.8: 1 + 1; 0.4: 1 + ½  → 4.5 of 6 pairs
    scores = np.array([0.1, 0.4, 0.35, 0.8, 0.4])
    positive = np.array([0, 0, 1, 1, 1], bool)
    assert MM.auroc(scores, positive) == pytest.approx(0.75)
    # the same by mid-ranks: ranks 1, 3.5, 2, 5, 3.5; U = (2 + 5 + 3.5) − 3·4/2 = 4.5
    assert MM.auroc(scores, positive) == pytest.approx(4.5 / (3 * 2))
    assert MM.auroc([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1]) == pytest.approx(0.75)  # the textbook example


def test_auroc_perfect_constant_reversed_and_undefined() -> None:
    positive = np.array([0, 1, 0, 1, 1, 0], bool)
    assert MM.auroc(np.where(positive, 0.9, 0.2), positive) == 1.0
    assert MM.auroc(np.where(positive, 0.2, 0.9), positive) == 0.0
    assert MM.auroc(np.full(6, 0.4), positive) == 0.5  # every pair a tie
    assert np.isnan(MM.auroc([0.1, 0.2], [False, False]))  # no positive: undefined
    assert np.isnan(MM.auroc([0.1, 0.2], [True, True]))  # no negative: undefined


def test_auroc_weights_equal_repetition() -> None:
    rng = np.random.default_rng(0)
    scores = np.round(rng.random(40), 1)  # many ties
    positive = rng.random(40) < 0.3
    w = rng.integers(1, 4, 40)
    assert MM.auroc(scores, positive, w) == pytest.approx(MM.auroc(np.repeat(scores, w), np.repeat(positive, w)))


def test_precision_recall_on_a_hand_made_confusion() -> None:
    true = np.array([0, 0, 0, 1, 1, 2])
    pred = np.array([0, 0, 1, 1, 2, 2])
    conf = MM.weighted_confusion(true, pred)
    np.testing.assert_array_equal(conf, [[2, 1, 0], [0, 1, 1], [0, 0, 1]])
    precision, recall = MM.precision_recall(conf)
    np.testing.assert_allclose(precision, [1.0, 0.5, 0.5])
    np.testing.assert_allclose(recall, [2 / 3, 0.5, 1.0])
    # a head that always answers class 0 (a head blind to lane changes): no precision for 1 and 2
    precision, recall = MM.precision_recall(MM.weighted_confusion(true, np.zeros(6)))
    assert precision[0] == pytest.approx(0.5) and np.isnan(precision[1:]).all()
    np.testing.assert_allclose(recall, [1.0, 0.0, 0.0])
    _, recall = MM.precision_recall(MM.weighted_confusion([0, 1], [0, 1]))
    assert np.isnan(recall[2])  # a class absent from the samples


def test_ece_hand_computed_and_zero_when_calibrated() -> None:
    prob = np.array([[0.9, 0.05, 0.05],  # bin 9, right
                     [0.9, 0.05, 0.05],  # bin 9, wrong (true 1)
                     [0.2, 0.6, 0.2],  # bin 6, right
                     [0.45, 0.35, 0.2]])  # bin 4, wrong (true 2)
    true = np.array([0, 1, 1, 2])
    # bin 9: |0.5 − 0.9| × 2/4; bin 6: |1 − 0.6| × 1/4; bin 4: |0 − 0.45| × 1/4
    assert MM.expected_calibration_error(prob, true) == pytest.approx((2 * 0.4 + 0.4 + 0.45) / 4)
    calibrated = np.array([[0.75, 0.125, 0.125]] * 4 + [[0.25, 0.25, 0.5]] * 2)  # bins 7 and 5
    assert MM.expected_calibration_error(calibrated, [0, 0, 0, 1, 2, 0]) == pytest.approx(0.0)  # 3/4 and 1/2 right
    assert MM.expected_calibration_error(calibrated, [0, 0, 0, 1, 2, 0], weights=[2, 2, 2, 2, 1, 1]) == \
        pytest.approx(0.0)
    assert MM.expected_calibration_error(np.array([[1.0, 0.0, 0.0]]), [0]) == 0.0  # confidence 1 in the last bin
    assert np.isnan(MM.expected_calibration_error(np.zeros((0, 3)), []))


def _errors(n: int = 60, keep_weight: float = 1.0, seed: int = 0) -> SampleErrors:
    """Samples of every class with noisy probabilities; lateral keep ⇔ evaluation class keep."""
    rng = np.random.default_rng(seed)
    cls = rng.choice(4, n, p=[0.6, 0.1, 0.15, 0.15])
    lat = np.select([cls == 0, cls <= 2, cls == 3], [0, 1, 2])
    lon = rng.choice(3, n)
    def probs(true: np.ndarray) -> np.ndarray:
        logits = rng.normal(size=(len(true), 3)) + 1.5 * np.eye(3)[true]
        e = np.exp(np.round(logits, 1))  # rounded: ties in the scores
        return (e / e.sum(1, keepdims=True)).astype(np.float32)
    return SampleErrors(np.arange(n), cls, np.arange(n) // 3, np.ones((n, 25), np.float32), keep_weight,
                        lat=lat, lon=lon, lat_prob=probs(lat), lon_prob=probs(lon))


def _repeat_keep(e: SampleErrors, k: int) -> SampleErrors:
    """The same samples with every keep sample present ``k`` times, weight 1."""
    reps = np.where(e.cls == 0, k, 1)
    take = lambda a: np.repeat(a, reps, axis=0)  # noqa: E731
    return SampleErrors(np.arange(reps.sum()), take(e.cls), take(e.group), take(e.sq_err), 1.0,
                        lat=take(e.lat), lon=take(e.lon), lat_prob=take(e.lat_prob), lon_prob=take(e.lon_prob))


def _flat(metrics: dict) -> dict:
    return {(h, m, c): v for h, d in metrics.items() for m, x in d.items()
            for c, v in (x.items() if isinstance(x, dict) else [("", x)])}


def test_keep_weight_k_equals_repeating_keep_samples_k_times() -> None:
    weighted = MM.maneuver_metrics(_errors(keep_weight=3.0))
    repeated = MM.maneuver_metrics(_repeat_keep(_errors(), 3))
    unweighted = MM.maneuver_metrics(_errors())
    a, b = _flat(weighted), _flat(repeated)
    assert a.keys() == b.keys()
    for key in a:
        assert (a[key] is None) == (b[key] is None), key
        if a[key] is not None:
            assert a[key] == pytest.approx(b[key], abs=1e-12), key
    assert any(a[k] != pytest.approx(v) for k, v in _flat(unweighted).items() if v is not None)  # weights matter


def test_layout_names_and_strict_json() -> None:
    out = MM.maneuver_metrics(_errors())
    assert set(out) == {"lat", "lon"}
    for head, names in (("lat", ["keep", "left", "right"]), ("lon", ["constant", "slowing", "speeding"])):
        assert set(out[head]) == {"precision", "recall", "auroc", "ece", "balanced", "ece_class", "auroc_ci"}
        for key in ("precision", "recall", "auroc"):
            assert list(out[head][key]) == names
        assert isinstance(out[head]["ece"], float)
    json.dumps(out, allow_nan=False)
    e = _errors()
    only_keep = SampleErrors(e.index, np.zeros(len(e)), e.group, e.sq_err, lat=np.zeros(len(e)), lon=e.lon,
                             lat_prob=e.lat_prob, lon_prob=e.lon_prob)
    lat = MM.maneuver_metrics(only_keep)["lat"]
    assert lat["auroc"] == {"keep": None, "left": None, "right": None}  # one class only: no AUROC at all
    assert lat["recall"]["left"] is None and lat["recall"]["keep"] is not None
    json.dumps(lat, allow_nan=False)
    assert MM.maneuver_metrics(SampleErrors(e.index, e.cls, e.group, e.sq_err)) is None  # no heads


def test_sample_errors_round_trip_with_and_without_probabilities(tmp_path) -> None:
    e = _errors(keep_weight=2.5)
    back = SampleErrors.load(e.save(tmp_path / "with.npz"))
    assert back.has_maneuvers and back.same_samples(e)
    for key in ("lat", "lon", "lat_prob", "lon_prob"):
        np.testing.assert_array_equal(getattr(back, key), getattr(e, key))
    assert back.lat_prob.dtype == np.float32 and back.lat.dtype == np.int8 and back.lat_prob.shape == (len(e), 3)
    assert MM.maneuver_metrics(back) == MM.maneuver_metrics(e)
    plain = SampleErrors(e.index, e.cls, e.group, e.sq_err, 2.5)
    back = SampleErrors.load(plain.save(tmp_path / "without.npz"))
    assert not back.has_maneuvers and back.lat is None and back.lat_prob is None
    with np.load(tmp_path / "without.npz", allow_pickle=False) as z:
        assert not {"lat", "lon", "lat_prob", "lon_prob"} & set(z.files)
    # a file written before the fields existed (format 1, the base arrays only) still loads
    np.savez(tmp_path / "old.npz", format=np.array("trajpool-sample-errors"), format_version=np.array(1),
             index=e.index, cls=e.cls, group=e.group, sq_err=e.sq_err, keep_weight=np.array(2.5), n_split=e.n_split)
    assert not SampleErrors.load(tmp_path / "old.npz").has_maneuvers
    # sorting carries the probabilities with their samples
    order = np.random.default_rng(1).permutation(len(e))
    shuffled = SampleErrors(e.index[order], e.cls[order], e.group[order], e.sq_err[order], 2.5,
                            lat=e.lat[order], lon=e.lon[order], lat_prob=e.lat_prob[order], lon_prob=e.lon_prob[order])
    np.testing.assert_array_equal(shuffled.sorted().lat_prob, e.lat_prob)
    with pytest.raises(ValueError, match="come together"):
        SampleErrors(e.index, e.cls, e.group, e.sq_err, lat=e.lat)
    with pytest.raises(ValueError, match="lat_prob"):
        SampleErrors(e.index, e.cls, e.group, e.sq_err, lat=e.lat, lon=e.lon, lat_prob=e.lat_prob[:, :2],
                     lon_prob=e.lon_prob)


def test_balanced_decision_divides_by_the_class_prior() -> None:
    """8 keep, 1 left, 1 right; every probability favours keep, so the argmax never says left or right,
    but p/π picks the lane changes whose probability beats their prior ratio (hand-computed)."""
    true = np.array([0] * 8 + [1, 2])
    prob = np.tile([0.9, 0.05, 0.05], (10, 1))
    prob[8] = [0.7, 0.25, 0.05]  # left: p/π = 0.875, 2.5, 0.5 → left
    prob[9] = [0.7, 0.05, 0.25]  # right → right
    prob[0] = [0.6, 0.3, 0.1]  # a keep: 0.75, 3.0, 1.0 → left (a false alarm)
    out = MM.head_metrics(prob, true, None, ["keep", "left", "right"])
    assert out["recall"]["left"] == 0 and out["precision"]["left"] is None
    assert out["balanced"]["recall"] == {"keep": pytest.approx(7 / 8), "left": 1.0, "right": 1.0}
    assert out["balanced"]["precision"] == {"keep": 1.0, "left": 0.5, "right": 1.0}
    # weights act as repetitions: the prior is the weighted class frequency
    w = np.ones(10)
    w[:8] = 2.0  # keep prior 16/18: left's prior 1/18 → same decisions here
    rep = MM.head_metrics(np.concatenate([prob[:8], prob]), np.concatenate([true[:8], true]), None,
                          ["keep", "left", "right"])
    assert MM.head_metrics(prob, true, w, ["keep", "left", "right"])["balanced"] == rep["balanced"]


def test_classwise_calibration_by_hand() -> None:
    """p(left) = 0.2 on ten samples, two of them left: calibrated for left (bin 2: frequency 0.2, mean
    0.2); p(keep) = 0.8 with eight keeps: calibrated; p(right) = 0 and no right: calibrated. Then every
    left sample said 0.5 (bin 5, frequency 1 among them) on a copy: |1 − 0.5| · 2/10 = 0.1 in that bin."""
    true = np.array([0] * 8 + [1, 1])
    prob = np.tile([0.8, 0.2, 0.0], (10, 1))
    np.testing.assert_allclose(MM.classwise_calibration_error(prob, true), [0.0, 0.0, 0.0], atol=1e-12)
    prob2 = prob.copy()
    prob2[8:] = [0.5, 0.5, 0.0]
    got = MM.classwise_calibration_error(prob2, true)
    # left: bin 2 holds the 8 keeps at 0.2 with frequency 0 (gap 1.6), bin 5 the 2 lefts at 0.5 (gap 1.0)
    assert got[1] == pytest.approx((1.6 + 1.0) / 10)
    assert MM.head_metrics(prob2, true, None, ["keep", "left", "right"])["ece_class"]["left"] == pytest.approx(0.26)


def test_auroc_intervals_contain_the_auroc_and_include_the_seeds() -> None:
    e = _errors()
    out = MM.maneuver_metrics(e, n_boot=300, seed=1)
    for head in ("lat", "lon"):
        for name, value in out[head]["auroc"].items():
            ci = out[head]["auroc_ci"][name]
            if value is None:
                assert ci is None
                continue
            assert ci[0] <= value <= ci[1] and ci[1] - ci[0] > 0
    assert MM.maneuver_metrics(e)["lat"]["auroc_ci"] == {"keep": None, "left": None, "right": None}  # n_boot 0
    # two "seeds": these heads and uninformative ones; the seed level spreads the seed-mean AUROC
    noise = np.random.default_rng(5).dirichlet(np.ones(3), len(e)).astype(np.float32)
    blind = SampleErrors(e.index, e.cls, e.group, e.sq_err, e.keep_weight, lat=e.lat, lon=e.lon,
                         lat_prob=noise, lon_prob=e.lon_prob)
    one = MM.auroc_intervals([e], 300, 1)["lat"]["left"]
    both = MM.auroc_intervals([e, blind], 300, 1)["lat"]["left"]
    assert both[1] - both[0] > one[1] - one[0]
