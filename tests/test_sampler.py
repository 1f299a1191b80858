"""The lane-change oversampler (beyond the paper): unbiased losses, the share it promises, determinism.

The sampler draws N samples per epoch by systematic resampling with a random offset u; the count of
each sample is piecewise constant in u, so its expectation is computed exactly by enumerating the
pieces (no Monte Carlo).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trajpool.data.synthetic import random_batch
from trajpool.train.config import TrainConfig
from trajpool.train.loop import (
    LossOptions,
    epoch_order,
    loss_options,
    oversampled_order,
    oversampling_rates,
    oversampling_weights,
    phase_loss,
    systematic_draw,
    training_order,
)


def exact_expected_counts(p: np.ndarray) -> np.ndarray:
    """E_u[count of each sample] of ``systematic_draw(p, u)``, u ~ U[0, 1), by integrating over the
    pieces of u on which the draw is constant (breakpoints where (u + j)/N meets a cumulative p)."""
    n = len(p)
    cuts = np.unique(np.concatenate(([0.0, 1.0], np.mod(n * np.cumsum(p), 1.0))))
    expected = np.zeros(n)
    for a, b in zip(cuts[:-1], cuts[1:]):
        if b - a > 1e-15:
            expected += (b - a) * np.bincount(systematic_draw(p, (a + b) / 2), minlength=n)
    return expected


@pytest.fixture
def small() -> tuple[np.ndarray, np.ndarray]:
    """Ten training samples, three of them lane changes."""
    lane_change = np.array([0, 1, 0, 0, 1, 0, 0, 0, 1, 0], dtype=bool)
    return np.arange(100, 110), lane_change


def test_systematic_draw_is_unbiased_exactly():
    rng = np.random.default_rng(0)
    for n in (1, 7, 50):
        p = rng.random(n) ** 3
        p /= p.sum()
        np.testing.assert_allclose(exact_expected_counts(p), n * p, atol=1e-9)
        for u in (0.0, 0.3, 0.999999):
            draw = systematic_draw(p, u)
            assert len(draw) == n and np.all(np.diff(draw) >= 0) and draw.max() < n
            counts = np.bincount(draw, minlength=n)
            assert np.all(counts >= np.floor(n * p - 1e-9)) and np.all(counts <= np.ceil(n * p + 1e-9))


@pytest.mark.parametrize("factor", [3.0, 0.5, 1.0])
def test_expected_weighted_loss_equals_the_plain_one(small, factor):
    """E over the draws of Σ_draws w·f equals Σ_samples f for per-sample losses f and for the counts of
    valid steps (the weighted mean's numerator and denominator): exactly, draws enumerated."""
    _, lane_change = small
    p = oversampling_rates(lane_change, factor)
    keep_w, change_w = oversampling_weights(lane_change, factor)
    w = np.where(lane_change, change_w, keep_w)
    rng = np.random.default_rng(1)
    loss, valid = rng.random(10) * 5, rng.integers(1, 26, 10).astype(float)
    expected = exact_expected_counts(p)
    assert float(expected @ (w * loss * valid)) == pytest.approx(float((loss * valid).sum()), rel=1e-12)
    assert float(expected @ (w * valid)) == pytest.approx(float(valid.sum()), rel=1e-12)
    assert float(expected @ w) == pytest.approx(10.0, rel=1e-12)  # the weights average 1 over the draws
    np.testing.assert_allclose(w * p * len(p), 1.0)  # w = 1 / (N p)


def test_the_lane_change_share_rises_by_the_factor(small):
    _, lane_change = small
    for factor in (2.0, 3.0):
        expected = exact_expected_counts(oversampling_rates(lane_change, factor))
        per_change, per_keep = expected[lane_change].mean(), expected[~lane_change].mean()
        assert per_change / per_keep == pytest.approx(factor, rel=1e-12)
    # at scale: a rare class (3 %) drawn 5× as often fills 5·3 / (5·3 + 97) of the epoch, to ±1 sample
    rng = np.random.default_rng(2)
    n = 20_000
    lane_change = rng.random(n) < 0.03
    order = oversampled_order(np.arange(n), lane_change, 5.0, seed=0, epoch=0)
    n_lc = lane_change.sum()
    want = n * 5 * n_lc / (5 * n_lc + (n - n_lc))
    assert abs(int(lane_change[order].sum()) - want) <= 1
    counts = np.bincount(order, minlength=n)
    assert set(np.unique(counts[lane_change])) <= {4, 5, 6} and set(np.unique(counts[~lane_change])) <= {0, 1}


def test_order_is_a_pure_function_of_seed_and_epoch_and_keeps_the_epoch_length(small):
    idx, lane_change = small
    cfg = TrainConfig(oversample_lane_changes=3.0, seed=4)
    a = training_order(idx, lane_change, cfg, epoch=2)
    assert len(a) == len(idx) and set(a) <= set(idx)
    np.testing.assert_array_equal(a, training_order(idx, lane_change, cfg, epoch=2))
    rng = np.random.default_rng(3)
    big = rng.random(2000) < 0.1
    orders = [training_order(np.arange(2000), big, cfg, epoch=e) for e in (0, 1)]
    assert not np.array_equal(orders[0], orders[1])
    other_seed = training_order(np.arange(2000), big, TrainConfig(oversample_lane_changes=3.0, seed=5), epoch=0)
    assert not np.array_equal(orders[0], other_seed)


def test_factor_one_is_the_recipe_order(small):
    idx, lane_change = small
    for epoch in range(3):
        np.testing.assert_array_equal(training_order(idx, lane_change, TrainConfig(seed=7), epoch),
                                      epoch_order(idx, 7, epoch))
    assert loss_options(TrainConfig(), None, lane_change) == LossOptions()


def test_loss_options_weigh_lane_changes_by_the_inverse_rate(small):
    _, lane_change = small
    opt = loss_options(TrainConfig(oversample_lane_changes=3.0), None, lane_change)
    keep_w, change_w = opt.sample_weights
    assert (keep_w, change_w) == pytest.approx((16 / 10, 16 / 30))  # Z = 3·3 + 7 = 16, w = Z / (N·rate)
    lat = torch.tensor([0, 1, 2, 0])
    assert opt.weight(lat).tolist() == pytest.approx([keep_w, change_w, change_w, keep_w])
    assert LossOptions().weight(lat) is None


def test_phase_loss_default_options_are_the_recipe_bit_for_bit():
    from trajpool.models import create_model

    torch.manual_seed(0)
    model = create_model("vlstm", maneuvers=True, enc_dim=16, dec_dim=16)
    batch = random_batch(16, "cartesian", seed=1)
    for phase in ("mse", "nll"):
        assert torch.equal(phase_loss(model, batch, phase, 0.7), phase_loss(model, batch, phase,
                                                                             LossOptions(maneuver_weight=0.7)))
    # the oversampler's weights rescale nothing: a weighted mean, with only their ratio mattering
    lat = batch.lat
    opt = LossOptions(sample_weights=(1.0, 0.25))
    both = LossOptions(sample_weights=(4.0, 1.0))
    assert torch.allclose(phase_loss(model, batch, "nll", opt), phase_loss(model, batch, "nll", both), rtol=1e-6)
    assert (lat != 0).any() and (lat == 0).any()
    assert not torch.allclose(phase_loss(model, batch, "nll", opt), phase_loss(model, batch, "nll", LossOptions()))


def test_maneuvers_in_mse_adds_the_heads_cross_entropy_to_the_mse_phase():
    import torch.nn.functional as F

    from trajpool.models import create_model, losses

    torch.manual_seed(0)
    model = create_model("vlstm", maneuvers=True, enc_dim=16, dec_dim=16)
    batch = random_batch(16, "cartesian", seed=1)
    opt = LossOptions(maneuver_weight=0.5, maneuvers_in_mse=True)
    pred = model(batch, modes="true")
    ce = F.cross_entropy(pred.lat_logits, batch.lat) + F.cross_entropy(pred.lon_logits, batch.lon)
    expected = losses.mse_loss(pred, batch) + 0.5 * ce
    torch.testing.assert_close(phase_loss(model, batch, "mse", opt), expected)
    assert torch.equal(phase_loss(model, batch, "nll", opt), phase_loss(model, batch, "nll", 0.5))  # NLL as before
    assert loss_options(TrainConfig(maneuvers_in_mse=True), None, np.zeros(4, bool)).maneuvers_in_mse


def test_mse_space_reaches_the_mse_phase_and_bad_values_are_refused():
    from trajpool.models import create_model, losses

    torch.manual_seed(0)
    model = create_model("polar", maneuvers=False, enc_dim=16, dec_dim=16)
    batch = random_batch(8, "polar", seed=2)
    opt = loss_options(TrainConfig(mse_space="cartesian"), None, np.zeros(4, bool))
    assert opt.mse_space == "cartesian"
    pred = model(batch, modes="true")
    torch.testing.assert_close(phase_loss(model, batch, "mse", opt), losses.mse_loss(pred, batch, space="cartesian"))
    assert not torch.equal(phase_loss(model, batch, "mse", opt), phase_loss(model, batch, "mse", LossOptions()))
    with pytest.raises(ValueError, match="mse_space"):
        TrainConfig(mse_space="polar").validate()
