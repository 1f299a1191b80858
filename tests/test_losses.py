"""Losses: hand-computed values, masks, the polar → Cartesian density (Jacobian) and the CV baseline."""

import math
from dataclasses import replace

import pytest
import torch
import torch.nn.functional as F
from torch.distributions import MultivariateNormal

from trajpool.data.synthetic import random_batch
from trajpool.features import cart_to_polar, polar_to_cart
from trajpool.models import create_model
from trajpool.models.losses import maneuver_loss, mse_loss, nll_loss, nll_xy
from trajpool.models.prediction import Prediction


pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py: one intra-op thread for tiny tensors


def _pred(rep, mean, tril, log_w=None, lat=None, lon=None):
    b, m = mean.shape[:2]
    return Prediction(rep, mean, tril, torch.zeros(b, m) if log_w is None else log_w, lat, lon)


def _polar_batch_at(points_xy: torch.Tensor) -> "object":
    """A polar batch whose every future step is the given Cartesian point (N, 2) (only the future
    fields have N rows: the losses read nothing else)."""
    n = points_xy.shape[0]
    base = random_batch(1, "polar", seed=0)
    fut_xy = points_xy.unsqueeze(1).expand(n, 25, 2).contiguous()
    return replace(base, fut_xy=fut_xy, fut=cart_to_polar(fut_xy), fut_mask=torch.ones(n, 25, dtype=torch.bool))


def test_polar_cartesian_round_trip_and_origin_heading():
    xy = torch.randn(1000, 2, dtype=torch.float64) * 20
    assert torch.allclose(polar_to_cart(cart_to_polar(xy)), xy, atol=1e-9)
    rphi = cart_to_polar(torch.zeros(3, 2), heading=torch.tensor([0.1, 1.5, -2.0]))
    assert torch.allclose(rphi[:, 1], torch.tensor([0.1, 1.5, -2.0])) and (rphi[:, 0] == 0).all()


def test_nll_xy_of_polar_gaussian_is_change_of_variables_on_a_point():
    mean = torch.tensor([20.0, math.pi / 2]).view(1, 1, 1, 2).expand(1, 1, 25, 2)
    tril = torch.tensor([[1.0, 0.0], [0.01, 0.05]]).expand(1, 1, 25, 2, 2)
    point = torch.tensor([[1.5, 19.0]])
    got = nll_xy(_pred("polar", mean, tril), _polar_batch_at(point))[0, 0]
    r, phi = float(point.norm()), math.atan2(19.0, 1.5)
    ref = MultivariateNormal(mean[0, 0, 0].double(), scale_tril=tril[0, 0, 0].double())
    expected = -(ref.log_prob(torch.tensor([r, phi], dtype=torch.float64)) - math.log(r))
    assert got.item() == pytest.approx(expected.item(), rel=1e-5)


def test_polar_density_in_xy_integrates_to_one():
    """p_xy = p_rφ / r must integrate to 1 over the plane (without the 1/r it would be ~r̄ = 20)."""
    step = 0.08
    xs = torch.arange(-8.0, 8.0, step) + step / 2
    ys = torch.arange(12.0, 28.0, step) + step / 2
    gx, gy = torch.meshgrid(xs, ys, indexing="ij")
    pts = torch.stack((gx.reshape(-1), gy.reshape(-1)), -1)
    mean = torch.tensor([20.0, math.pi / 2]).view(1, 1, 1, 2).expand(pts.shape[0], 1, 25, 2)
    tril = torch.tensor([[1.0, 0.0], [0.02, 0.08]]).expand(pts.shape[0], 1, 25, 2, 2)
    nll = nll_xy(_pred("polar", mean, tril), _polar_batch_at(pts))[:, 0]
    integral = torch.exp(-nll.double()).sum().item() * step * step
    assert integral == pytest.approx(1.0, abs=0.01)


def test_nll_xy_of_polar_vr_marginalises_vr_and_masks_steps():
    b = random_batch(6, "polar_vr", seed=2)
    mask = b.fut_mask.clone()
    mask[0, 20:] = False
    b = replace(b, fut_mask=mask)
    g = torch.Generator().manual_seed(0)
    mean = b.fut.unsqueeze(1) + 0.3 * torch.randn(6, 1, 25, 3, generator=g)
    tril = torch.tril(torch.randn(6, 1, 25, 3, 3, generator=g) * 0.2) + torch.eye(3)
    nll = nll_xy(_pred("polar_vr", mean, tril), b)
    cov2 = (tril @ tril.transpose(-1, -2))[..., :2, :2]
    ref = -MultivariateNormal(mean[..., :2], covariance_matrix=cov2).log_prob(b.fut[:, None, :, :2])[:, 0]
    ref = ref + torch.log(b.fut[..., 0])
    assert torch.isnan(nll[~b.fut_mask]).all()
    assert torch.allclose(nll[b.fut_mask], ref[b.fut_mask], rtol=1e-4, atol=1e-4)


def test_mse_loss_hand_value_and_mask():
    b = random_batch(2, "cartesian", seed=0)
    mask = torch.zeros(2, 25, dtype=torch.bool)
    mask[0, :10] = True
    fut = torch.zeros(2, 25, 2)
    fut[0, :, 0] = 2.0  # error 2 in x, 0 in y on valid steps → mean over channels = 2
    fut[1] = 1000.0  # masked: must not count
    b = replace(b, fut=fut, fut_xy=fut, fut_mask=mask)
    pred = _pred("cartesian", torch.zeros(2, 1, 25, 2), torch.eye(2).expand(2, 1, 25, 2, 2))
    assert mse_loss(pred, b).item() == pytest.approx(2.0)


def test_nll_loss_is_the_mixture_over_modes_and_ignores_masked_steps():
    b = random_batch(4, "cartesian", seed=1)
    g = torch.Generator().manual_seed(1)
    mean = b.fut.unsqueeze(1) + torch.randn(4, 9, 25, 2, generator=g)
    tril = torch.diag_embed(torch.rand(4, 9, 25, 2, generator=g) + 0.5)
    log_w = torch.log_softmax(torch.randn(4, 9, generator=g), 1)
    pred = _pred("cartesian", mean, tril, log_w)
    comp = MultivariateNormal(mean.double(), scale_tril=tril.double()).log_prob(b.fut.unsqueeze(1).double())
    per_step = -torch.log((torch.exp(comp) * torch.exp(log_w.double()).unsqueeze(-1)).sum(1))
    expected = per_step[b.fut_mask].mean()
    assert nll_loss(pred, b).item() == pytest.approx(expected.item(), rel=1e-5)
    # nll_xy is the same per step (Cartesian: no Jacobian)
    assert torch.allclose(nll_xy(pred, b)[b.fut_mask].double(), per_step[b.fut_mask], rtol=1e-5)
    noisy = replace(b, fut=torch.where(b.fut_mask.unsqueeze(-1), b.fut, torch.full_like(b.fut, 1e9)))
    assert nll_loss(pred, noisy).item() == pytest.approx(nll_loss(pred, b).item())


def test_angle_differences_are_wrapped():
    b = random_batch(1, "polar", seed=0)
    fut = b.fut.clone()
    fut[..., 1] = math.pi - 0.01
    b = replace(b, fut=fut)
    mean = fut.unsqueeze(1).clone()
    mean[..., 1] = -math.pi + 0.01  # 0.02 rad away across the ±π cut, not 2π - 0.02
    pred = _pred("polar", mean, torch.eye(2).expand(1, 1, 25, 2, 2) * 0.1)
    assert mse_loss(pred, b).item() == pytest.approx(0.02 ** 2 / 2, rel=1e-3)


def test_maneuver_loss_is_sum_of_both_cross_entropies_and_zero_without_heads():
    b = random_batch(8, "cartesian", seed=3)
    lat, lon = torch.randn(8, 3), torch.randn(8, 3)
    pred = _pred("cartesian", torch.zeros(8, 1, 25, 2), torch.eye(2).expand(8, 1, 25, 2, 2), lat=lat, lon=lon)
    expected = F.cross_entropy(lat, b.lat) + F.cross_entropy(lon, b.lon)
    assert maneuver_loss(pred, b).item() == pytest.approx(expected.item())
    assert maneuver_loss(replace(pred, lat_logits=None, lon_logits=None), b).item() == 0.0


def test_constant_velocity_extrapolates_exactly_and_has_finite_nll():
    b = random_batch(5, "polar", seed=4)
    hist_xy = torch.zeros(5, 16, 2)
    hist_xy[:, :, 0] = torch.arange(-15, 1) * 0.2 * 0.5  # 0.5 m/s lateral
    hist_xy[:, :, 1] = torch.arange(-15, 1) * 0.2 * 20.0  # 20 m/s
    b = replace(b, hist_xy=hist_xy)
    cv = create_model("cv")
    pred = cv(b, modes="all")
    t = torch.arange(1, 26) * 0.2
    assert pred.num_modes == 1 and pred.representation == "cartesian" and not cv.trainable
    assert torch.allclose(pred.mean[:, 0], torch.stack((0.5 * t, 20.0 * t), -1).expand(5, 25, 2), atol=1e-5)
    nll = nll_xy(pred, b)  # Cartesian prediction on a polar batch: uses fut_xy
    assert torch.isfinite(nll[b.fut_mask]).all()
    sig = pred.scale_tril[0, 0, :, 1, 1]
    assert (sig[1:] > sig[:-1]).all()  # σ grows with the horizon


# --- per-sample weights, class-weighted and focal maneuver losses (beyond the paper) ---------------------

def _heads(b, lat, lon):
    return _pred("cartesian", torch.zeros(len(lat), 1, 25, 2), torch.eye(2).expand(len(lat), 1, 25, 2, 2),
                 lat=lat, lon=lon)


def test_weighted_maneuver_loss_is_cross_entropy_with_class_weights():
    b = random_batch(32, "cartesian", seed=5)
    g = torch.Generator().manual_seed(5)
    lat, lon = torch.randn(32, 3, generator=g), torch.randn(32, 3, generator=g)
    cw = ([0.4, 3.0, 5.0], [0.8, 1.5, 2.0])
    pred = _heads(b, lat, lon)
    expected = (F.cross_entropy(lat, b.lat, weight=torch.tensor(cw[0]))
                + F.cross_entropy(lon, b.lon, weight=torch.tensor(cw[1])))
    got = maneuver_loss(pred, b, kind="weighted", class_weights=cw)
    assert got.item() == pytest.approx(expected.item(), rel=1e-6)
    # with per-sample weights s as well: Σ s·w[y]·CE / Σ s·w[y] per head
    s = torch.rand(32, generator=g) + 0.1
    per = lambda logits, y, w: (s * w[y] * F.cross_entropy(logits, y, reduction="none")).sum() / (s * w[y]).sum()
    expected = per(lat, b.lat, torch.tensor(cw[0])) + per(lon, b.lon, torch.tensor(cw[1]))
    assert maneuver_loss(pred, b, s, kind="weighted", class_weights=cw).item() == pytest.approx(expected.item(),
                                                                                                 rel=1e-6)
    # unit class weights and unit sample weights: the paper's loss
    ones = ([1.0] * 3, [1.0] * 3)
    assert maneuver_loss(pred, b, torch.ones(32), kind="weighted", class_weights=ones).item() == \
        pytest.approx(maneuver_loss(pred, b).item(), rel=1e-6)
    with pytest.raises(ValueError, match="class_weights"):
        maneuver_loss(pred, b, kind="weighted")
    with pytest.raises(ValueError, match="unknown maneuver loss"):
        maneuver_loss(pred, b, kind="hinge")


def test_focal_maneuver_loss_hand_values():
    b = random_batch(2, "cartesian", seed=0)
    b = replace(b, lat=torch.tensor([0, 2]), lon=torch.tensor([1, 1]))
    lat = torch.log(torch.tensor([[0.7, 0.2, 0.1], [0.5, 0.3, 0.2]]))  # p_t = 0.7 and 0.2
    lon = torch.log(torch.tensor([[0.1, 0.9, 0.0001], [0.3, 0.4, 0.3]]))  # p_t = 0.9 (≈) and 0.4
    lon = torch.log_softmax(lon, -1)
    pred = _heads(b, lat, lon)
    fl = lambda p, g: -(1 - p) ** g * math.log(p)
    p_lon = torch.softmax(lon, -1)[[0, 1], [1, 1]].tolist()
    for gamma in (2.0, 0.5):
        expected = (fl(0.7, gamma) + fl(0.2, gamma)) / 2 + (fl(p_lon[0], gamma) + fl(p_lon[1], gamma)) / 2
        assert maneuver_loss(pred, b, kind="focal", gamma=gamma).item() == pytest.approx(expected, rel=1e-5)
    # γ = 0 is the cross-entropy; per-sample weights make a weighted mean
    assert maneuver_loss(pred, b, kind="focal", gamma=0.0).item() == pytest.approx(maneuver_loss(pred, b).item(),
                                                                                   rel=1e-6)
    w = torch.tensor([1.0, 3.0])
    expected = (fl(0.7, 2) + 3 * fl(0.2, 2)) / 4 + (fl(p_lon[0], 2) + 3 * fl(p_lon[1], 2)) / 4
    assert maneuver_loss(pred, b, w, kind="focal").item() == pytest.approx(expected, rel=1e-5)
    # a confidently right sample has a finite gradient for γ < 1 too
    sure = _heads(b, torch.tensor([[60.0, 0.0, 0.0], [0.0, 0.0, 60.0]], requires_grad=True), lon)
    maneuver_loss(sure, b, kind="focal", gamma=0.5).backward()
    assert torch.isfinite(sure.lat_logits.grad).all()


def test_trajectory_losses_take_per_sample_weights():
    b = random_batch(2, "cartesian", seed=0)
    mask = torch.zeros(2, 25, dtype=torch.bool)
    mask[0, :10] = True
    mask[1, :5] = True
    fut = torch.zeros(2, 25, 2)
    fut[0, :, 0] = 2.0  # per-step MSE 2 on sample 0's 10 valid steps
    fut[1, :, 1] = 4.0  # 8 on sample 1's 5
    b = replace(b, fut=fut, fut_xy=fut, fut_mask=mask)
    pred = _pred("cartesian", torch.zeros(2, 1, 25, 2), torch.eye(2).expand(2, 1, 25, 2, 2))
    assert mse_loss(pred, b).item() == pytest.approx((10 * 2 + 5 * 8) / 15)
    w = torch.tensor([1.0, 3.0])
    assert mse_loss(pred, b, w).item() == pytest.approx((10 * 2 + 3 * 5 * 8) / (10 + 3 * 5))
    assert mse_loss(pred, b, torch.ones(2)).item() == pytest.approx(mse_loss(pred, b).item())
    nll = -MultivariateNormal(torch.zeros(2), torch.eye(2)).log_prob(fut[:, :10])  # (2, 10)
    expected = (nll[0, :10].sum() + 3 * nll[1, :5].sum()) / 25
    assert nll_loss(pred, b, w).item() == pytest.approx(expected.item(), rel=1e-6)
    assert nll_loss(pred, b, torch.full((2,), 0.01)).item() == pytest.approx(nll_loss(pred, b).item(), rel=1e-6)


def test_inverse_frequency_weights_hand_values():
    from trajpool.models.losses import inverse_frequency_weights

    w = inverse_frequency_weights([90, 6, 4])
    assert w == pytest.approx([100 / 270, 100 / 18, 100 / 12])
    assert 90 * w[0] + 6 * w[1] + 4 * w[2] == pytest.approx(100)  # mean weight over the samples: 1
    assert inverse_frequency_weights([50, 0, 50]) == pytest.approx([1.0, 1.0, 1.0])  # absent: the largest
    assert inverse_frequency_weights([10, 0, 30]) == pytest.approx([2.0, 2.0, 2 / 3])
    assert inverse_frequency_weights([0, 0, 0]) == [1.0, 1.0, 1.0]
