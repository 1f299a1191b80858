"""Vehicle (cluster) bootstrap of the RMSE, paired comparisons, seeds and the per-sample error file."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from trajpool.evaluate import metrics as M
from trajpool.evaluate.bootstrap import combine_seeds, paired_difference_ci, rmse_ci, rmse_cis
from trajpool.evaluate.resampling import resample_counts
from trajpool.evaluate.samples import SampleErrors

SUBSETS = ("overall", "keep", "merge", "left", "right")


def correlated(n_vehicles: int, per_vehicle: int = 10, seed: int = 0, scale: float = 1.0) -> SampleErrors:
    """Errors that share a per-vehicle level (a vehicle's samples are alike); 30 % lack the last second."""
    rng = np.random.default_rng(seed)
    level = rng.gamma(2.0, 1.0, n_vehicles) * scale  # (V,) per-vehicle mean squared error
    group = np.repeat(np.arange(n_vehicles), per_vehicle)
    n = len(group)
    sq = level[group, None] * rng.uniform(0.8, 1.2, (n, 25)) * np.arange(1, 26)
    sq[rng.random(n) < 0.3, 20:] = np.nan
    cls = rng.choice(4, n, p=[0.7, 0.1, 0.1, 0.1])
    return SampleErrors(np.arange(n), cls, group, sq.astype(np.float32))


def point_rmse(e: SampleErrors, subset: str = "overall", horizon: str = "deo") -> np.ndarray:
    rows = e.rows(subset)
    sq = e.sq_err[rows].astype(np.float64) * e.weights(subset)[rows, None]
    w = ~np.isnan(e.sq_err[rows]) * e.weights(subset)[rows, None]
    return M.rmse_from_sums(np.nansum(sq, 0), w.sum(0), horizon)


def width(ci: np.ndarray) -> np.ndarray:
    return ci[:, 1] - ci[:, 0]


def test_resample_counts_are_multinomial_draws() -> None:
    counts = resample_counts(7, 500, np.random.default_rng(0))
    assert counts.shape == (500, 7) and (counts.sum(1) == 7).all() and (counts >= 0).all()
    assert abs(counts.mean() - 1.0) < 0.05  # each vehicle drawn once per resample on average


def test_two_vehicles_by_hand() -> None:
    # vehicle A: one sample, squared error 1; vehicle B: three samples, squared error 9.
    # resamples AA → RMSE 1, BB → 3, AB/BA → sqrt((1 + 27) / 4) = sqrt 7, each ≥ 1/4 likely: [1, 3].
    sq = np.array([[1.0], [9.0], [9.0], [9.0]]) * np.ones((1, 25))
    e = SampleErrors(np.arange(4), np.zeros(4), [0, 1, 1, 1], sq)
    ci = rmse_ci(e, "overall", n_boot=2000, seed=1)
    np.testing.assert_allclose(ci, [[1.0, 3.0]] * 5)
    np.testing.assert_allclose(point_rmse(e), math.sqrt(28 / 4))


def test_interval_contains_point_and_shrinks_with_more_vehicles() -> None:
    widths = []
    for v in (20, 80, 320):
        e = correlated(v, seed=v)
        for horizon in ("deo", "bucket"):
            ci = rmse_ci(e, "overall", horizon, n_boot=500)
            p = point_rmse(e, horizon=horizon)
            assert ((ci[:, 0] <= p) & (p <= ci[:, 1])).all()
        widths.append(width(rmse_ci(e, "overall", n_boot=500)))
    assert (widths[0] > widths[1]).all() and (widths[1] > widths[2]).all()
    # about 1/sqrt(V): 16× the vehicles, about a quarter of the width
    assert 2.5 < np.median(widths[0] / widths[2]) < 6


def test_reproducible_for_a_seed_and_independent_of_sample_order() -> None:
    e = correlated(50)
    a, b = rmse_ci(e, "keep", n_boot=300, seed=3), rmse_ci(e, "keep", n_boot=300, seed=3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, rmse_ci(e, "keep", n_boot=300, seed=4))
    order = np.random.default_rng(0).permutation(len(e))  # the same samples, shuffled
    shuffled = SampleErrors(e.index[order], e.cls[order], e.group[order], e.sq_err[order])
    np.testing.assert_array_equal(rmse_ci(shuffled, "keep", n_boot=300, seed=3), a)
    # one subset's interval does not depend on which other subsets were resampled
    np.testing.assert_array_equal(rmse_cis(e, n_boot=300, seed=3)["keep"], a)


def test_cluster_bootstrap_is_wider_than_per_sample_on_correlated_data() -> None:
    e = correlated(40, per_vehicle=25)
    per_sample = SampleErrors(e.index, e.cls, np.arange(len(e)), e.sq_err)  # every sample its own cluster
    cluster, naive = rmse_ci(e, n_boot=500), rmse_ci(per_sample, n_boot=500)
    assert (width(cluster) > 2 * width(naive)).all()


def test_nulls_where_undefined() -> None:
    e = correlated(30)
    assert np.isnan(rmse_ci(e, n_boot=0)).all()  # bootstrap disabled
    one = SampleErrors(np.arange(3), [1, 1, 1], [5, 5, 5], np.ones((3, 25)))
    assert np.isnan(rmse_ci(one, "merge")).all()  # a single vehicle: no spread to estimate
    assert np.isnan(rmse_ci(one, "left")).all()  # no sample at all


def test_keep_weight_in_overall_equals_the_full_split_by_hand() -> None:
    # full split: 10 keep samples (error 1 m) of vehicles 0–9, 2 merge samples (error 2 m) of vehicles 10–11:
    # RMSE sqrt((10·1 + 2·4) / 12) = sqrt(1.5). Thinned: keep samples of vehicles 0–4 with weight 2.
    full = SampleErrors(np.arange(12), [0] * 10 + [1, 1], np.arange(12), np.r_[np.ones(10), [4.0, 4.0]][:, None]
                        * np.ones((1, 25)))
    thin = SampleErrors(np.r_[0:5, 10, 11], [0] * 5 + [1, 1], np.r_[0:5, 10, 11],
                        np.r_[np.ones(5), [4.0, 4.0]][:, None] * np.ones((1, 25)), keep_weight=2.0)
    np.testing.assert_allclose(point_rmse(full), math.sqrt(1.5))
    np.testing.assert_allclose(point_rmse(thin), math.sqrt(1.5))
    unweighted = SampleErrors(thin.index, thin.cls, thin.group, thin.sq_err)
    np.testing.assert_allclose(point_rmse(unweighted), math.sqrt(13 / 7))
    ci = rmse_ci(thin, n_boot=400)
    assert (ci[:, 0] <= math.sqrt(1.5)).all() and (math.sqrt(1.5) <= ci[:, 1]).all()
    # the keep subset alone is unweighted by construction: constant 1 m, no spread
    np.testing.assert_allclose(rmse_ci(thin, "keep", n_boot=100), [[1.0, 1.0]] * 5)


def _scaled(e: SampleErrors, factor: float, noise: float = 0.0, seed: int = 0) -> SampleErrors:
    rng = np.random.default_rng(seed)
    sq = e.sq_err * factor * (1 + noise * rng.standard_normal(e.sq_err.shape)).clip(0.1)
    return SampleErrors(e.index, e.cls, e.group, sq.astype(np.float32), e.keep_weight, e.n_split)


def test_paired_difference_excludes_zero_for_a_clear_margin_and_includes_it_for_identical_models() -> None:
    b = correlated(60)
    a = _scaled(b, 0.7, noise=0.1)  # 30 % lower squared error: RMSE lower by ~16 %
    diff = paired_difference_ci(a, b, "overall", n_boot=500)
    assert (diff[:, 1] < 0).all()
    assert (paired_difference_ci(b, a, "overall", n_boot=500)[:, 0] > 0).all()
    same = paired_difference_ci(b, b, "overall", n_boot=500)
    np.testing.assert_array_equal(same, np.zeros((5, 2)))  # identical on every resample
    # a 5 % better model: the unpaired intervals overlap, the paired one still excludes zero
    close = _scaled(b, 0.9, noise=0.1)
    assert (rmse_ci(close, n_boot=500)[:, 1] > rmse_ci(b, n_boot=500)[:, 0]).all()
    assert (paired_difference_ci(close, b, "overall", n_boot=500)[:, 1] < 0).all()


def test_paired_difference_with_seeds_and_refusal_on_other_samples() -> None:
    b = correlated(60)
    seeds_a = [_scaled(b, 0.7, 0.1, seed=s) for s in range(3)]
    diff = paired_difference_ci(seeds_a, [b, _scaled(b, 1.0, 0.1, seed=9)], "keep", n_boot=400)
    assert (diff[:, 1] < 0).all()
    # the statistic is the mean over seeds of the RMSE: the point lies within its interval
    point = np.mean([point_rmse(s, "keep") for s in seeds_a], 0) - np.mean(
        [point_rmse(b, "keep"), point_rmse(_scaled(b, 1.0, 0.1, seed=9), "keep")], 0)
    assert ((diff[:, 0] <= point) & (point <= diff[:, 1])).all()
    other = correlated(61)
    with pytest.raises(ValueError, match="same samples"):
        paired_difference_ci(b, other)
    with pytest.raises(ValueError, match="same samples"):
        paired_difference_ci([b, other], b)


def _result(e: SampleErrors, rmse: list[float], seed: int) -> dict:
    entry = {"n": len(e), "rmse": rmse, "nll": [1.0 + seed] * 5, "ade": 1.0 + seed, "fde": 2.0, "min_ade": 0.5,
             "min_fde": 1.0, "n_split": len(e), "vehicles": e.vehicles(), "rmse_ci": [None] * 5}
    return {"model": "csp", "horizon": "deo", "split": "test", "stride": 1, "keep_weight": 1.0,
            "subsets": {name: dict(entry) for name in SUBSETS},
            "maneuver_accuracy": {"lat": 0.8 + 0.1 * seed, "lon": 0.5},
            "confusion": {"lat": [[seed, 0, 0], [0, 1, 0], [0, 0, 1]], "lon": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
                          "rows": "true", "columns": "predicted"}, "training": {"phase": "nll", "seed": seed}}


def test_combine_seeds_on_hand_made_results() -> None:
    e0, e1 = correlated(40), _scaled(correlated(40), 2.0)
    r0, r1 = _result(e0, [1.0, 2.0, 3.0, 4.0, 5.0], 0), _result(e1, [3.0, 4.0, 5.0, 6.0, None], 1)
    out = combine_seeds([r0, r1], [e0, e1], [0, 1], n_boot=300)
    ov = out["subsets"]["overall"]
    assert out["seeds"] == [0, 1]
    assert ov["rmse"] == [2.0, 3.0, 4.0, 5.0, None]  # a horizon without value stays null
    np.testing.assert_allclose(ov["rmse_std"][:4], math.sqrt(2))  # values 1 and 3: sd sqrt(2) (ddof 1)
    assert ov["rmse_std"][4] is None
    assert ov["nll"] == [1.5] * 5 and ov["ade"] == 1.5 and ov["n"] == len(e0)
    assert out["maneuver_accuracy"]["lat"] == pytest.approx(0.85)
    assert out["confusion"]["lat"][0][0] == 0.5
    ci = np.array(ov["rmse_ci"][:4])
    np.testing.assert_allclose(ci, rmse_ci([e0, e1], n_boot=300)[:4])  # the seed-mean RMSE's interval
    assert ov["rmse_ci"][4] is None
    assert [p["seed"] for p in out["per_seed"]] == [0, 1]
    assert out["per_seed"][1]["rmse"]["overall"] == r1["subsets"]["overall"]["rmse"]
    assert out["per_seed"][0]["training"] == {"phase": "nll", "seed": 0}
    json.dumps(out, allow_nan=False)
    assert r0["subsets"]["overall"]["rmse"] == [1.0, 2.0, 3.0, 4.0, 5.0]  # the inputs are not modified


def _metrics(recall_left: float | None, ece: float) -> dict:
    head = lambda names: {"precision": {n: 0.5 for n in names}, "recall": {n: 0.5 for n in names},  # noqa: E731
                          "auroc": {n: 0.75 for n in names}, "ece": ece}
    out = {"lat": head(("keep", "left", "right")), "lon": head(("constant", "slowing", "speeding"))}
    out["lat"]["recall"]["left"] = recall_left
    out["lat"]["auroc"]["right"] = 0.6 + ece
    return out


def test_combine_seeds_averages_maneuver_metrics() -> None:
    e0, e1 = correlated(30), _scaled(correlated(30), 2.0)
    r0, r1 = _result(e0, [1.0] * 5, 0), _result(e1, [2.0] * 5, 1)
    r0["maneuver_metrics"], r1["maneuver_metrics"] = _metrics(0.2, 0.1), _metrics(None, 0.3)
    out = combine_seeds([r0, r1], [e0, e1], [0, 1], n_boot=0)
    mm = out["maneuver_metrics"]
    assert mm["lat"]["ece"] == pytest.approx(0.2) and mm["lon"]["ece"] == pytest.approx(0.2)
    assert mm["lat"]["auroc"]["right"] == pytest.approx(0.8) and mm["lon"]["recall"]["slowing"] == 0.5
    assert mm["lat"]["recall"]["left"] is None  # undefined for one seed: undefined for the mean
    assert list(mm["lon"]["auroc"]) == ["constant", "slowing", "speeding"]
    json.dumps(out, allow_nan=False)
    r1["maneuver_metrics"] = None  # a seed without the maneuver module (or an older result)
    assert combine_seeds([r0, r1], [e0, e1], [0, 1], n_boot=0)["maneuver_metrics"] is None
    del r0["maneuver_metrics"], r1["maneuver_metrics"]  # results written before the field: layout unchanged
    assert "maneuver_metrics" not in combine_seeds([r0, r1], [e0, e1], [0, 1], n_boot=0)


def test_combine_one_seed_and_refusals() -> None:
    e = correlated(20)
    r = _result(e, [1.0] * 5, 0)
    assert combine_seeds([r], [e], [7]) == {**r, "seeds": [7]}
    other = correlated(21)
    with pytest.raises(ValueError, match="same samples"):
        combine_seeds([r, _result(other, [1.0] * 5, 1)], [e, other], [0, 1])
    with pytest.raises(ValueError, match="one result and one SampleErrors per seed"):
        combine_seeds([r], [e, e], [0, 1])
    with pytest.raises(ValueError, match="own SampleErrors"):
        combine_seeds([r, r], [e, other], [0, 1])


def test_sample_errors_save_load_round_trip(tmp_path) -> None:
    e = correlated(15)
    e = SampleErrors(e.index * 3, e.cls, e.group + (2 << 32), e.sq_err, keep_weight=4.5, n_split=[900, 20, 30, 40])
    path = e.save(tmp_path / "errors.npz")
    back = SampleErrors.load(path)
    assert back.same_samples(e) and back.keep_weight == 4.5
    np.testing.assert_array_equal(back.sq_err, e.sq_err)  # NaNs in the same places
    np.testing.assert_array_equal(back.n_split, [900, 20, 30, 40])
    assert back.sq_err.dtype == np.float32 and back.index.dtype == np.int64
    with np.load(path, allow_pickle=False) as z:  # plain arrays only
        assert set(z.files) >= {"index", "cls", "group", "sq_err", "keep_weight", "n_split"}
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="unreadable"):
        SampleErrors.load(tmp_path / "bad.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="not a trajpool sample-errors file"):
        SampleErrors.load(tmp_path / "other.npz")


def test_combine_seeds_averages_the_sample_metrics() -> None:
    e0, e1 = correlated(30), _scaled(correlated(30), 2.0)
    r0, r1 = _result(e0, [1.0] * 5, 0), _result(e1, [2.0] * 5, 1)
    for r, v in ((r0, 0.2), (r1, 0.4)):
        for name, entry in r["subsets"].items():
            entry["metrics"] = {"miss_rate_2m": None if name == "merge" and v == 0.4 else v}
    out = combine_seeds([r0, r1], [e0, e1], [0, 1], n_boot=0)
    assert out["subsets"]["overall"]["metrics"]["miss_rate_2m"] == pytest.approx(0.3)
    assert out["subsets"]["merge"]["metrics"]["miss_rate_2m"] is None  # undefined for one seed
    del r1["subsets"]["overall"]["metrics"]  # a result written before the field
    assert "metrics" not in combine_seeds([r0, r1], [e0, e1], [0, 1], n_boot=0)["subsets"]["overall"]


def test_combine_seeds_averages_the_axis_rmse_and_drops_it_when_a_seed_lacks_it() -> None:
    e0, e1 = correlated(30), _scaled(correlated(30), 2.0)
    r0, r1 = _result(e0, [1.0] * 5, 0), _result(e1, [2.0] * 5, 1)
    for r, lat in ((r0, 0.5), (r1, 1.5)):
        for entry in r["subsets"].values():
            entry["rmse_lat"], entry["rmse_lon"] = [lat] * 5, [None] + [2 * lat] * 4
    ov = combine_seeds([r0, r1], [e0, e1], [0, 1], n_boot=0)["subsets"]["overall"]
    assert ov["rmse_lat"] == [1.0] * 5 and ov["rmse_lon"] == [None] + [2.0] * 4
    del r1["subsets"]["overall"]["rmse_lat"]  # a seed evaluated before the field existed
    ov = combine_seeds([r0, r1], [e0, e1], [0, 1], n_boot=0)["subsets"]["overall"]
    assert "rmse_lat" not in ov and ov["rmse_lon"] == [None] + [2.0] * 4


# --- the seed level, p-values and Holm ---------------------------------------------------------------------

def _constant(level: float, n_vehicles: int = 40) -> SampleErrors:
    """Every sample of every vehicle with squared error ``level`` at every step: no vehicle variance."""
    group = np.repeat(np.arange(n_vehicles), 3)
    return SampleErrors(np.arange(len(group)), np.zeros(len(group)), group, np.full((len(group), 25), level))


def test_the_seed_level_by_hand() -> None:
    """Three seeds with RMSE 1, 2, 3 on identical vehicles: the vehicles add nothing, the seed level
    draws 3 of them with replacement, so the seed mean ranges over {1, 4/3, …, 3} with P(1) = P(3) =
    1/27 > 2.5 %: the interval is [1, 3]. A vehicle-only bootstrap would give the point, 2, alone."""
    seeds = [_constant(1.0), _constant(4.0), _constant(9.0)]
    np.testing.assert_allclose(rmse_ci(seeds, n_boot=4000, seed=3), [[1.0, 3.0]] * 5)
    np.testing.assert_allclose(rmse_ci(seeds[1], n_boot=500), [[2.0, 2.0]] * 5)  # one member: vehicles only
    diff = paired_difference_ci(seeds, _constant(4.0), n_boot=4000, seed=3)  # against a deterministic model
    np.testing.assert_allclose(diff, [[-1.0, 1.0]] * 5)


def test_two_trained_models_with_the_same_seeds_are_not_identical_on_every_replicate() -> None:
    b = correlated(60)
    seeds = [_scaled(b, f, 0.05, seed=s) for s, f in enumerate((0.8, 1.0, 1.25))]
    diff = paired_difference_ci(seeds, seeds, "overall", n_boot=800)
    assert (diff[:, 0] < 0).all() and (diff[:, 1] > 0).all()  # a tie, with the seeds' spread as its width
    assert (width(diff) > 0.05).all()


def test_p_values_and_holm_by_hand() -> None:
    from trajpool.evaluate.bootstrap import difference_p_value, holm, resampled_difference

    reps = np.random.default_rng(0).normal(0.0, 1.0, (20000, 5)) * np.array([1.0, 1.0, 2.0, 1.0, 0.0])
    p = difference_p_value(np.array([1.96, 0.0, 1.96, np.nan, 1.0]), reps)
    assert p[0] == pytest.approx(0.05, abs=0.003) and p[1] == pytest.approx(1.0)
    assert p[2] == pytest.approx(2 * 0.1635, abs=0.01)  # 1.96 / 2 standard errors: Φ(−0.98)
    assert math.isnan(p[3]) and p[4] == 0.0  # no spread and a non-zero difference
    # Holm over m = 4: sorted 0.005, 0.01, 0.03, 0.04 → ×4, ×3, ×2, ×1 = 0.02, 0.03, 0.06, 0.04 → monotone 0.06
    np.testing.assert_allclose(holm([0.01, 0.04, 0.03, np.nan, 0.005]), [0.03, 0.06, 0.06, np.nan, 0.02])
    assert holm([]).shape == (0,) and np.isnan(holm([np.nan])).all()
    b = correlated(60)
    point, replicates = resampled_difference(_scaled(b, 0.7, 0.1), b, n_boot=300)
    assert replicates.shape == (300, 5) and (point < 0).all()
